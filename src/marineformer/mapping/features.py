"""The episode's maps as observation features: what a policy that attends over its last few steps
cannot remember, given to it with each observation (docs/spec.md §8b).

:class:`MemoryFeatures` keeps, per env, the maps of this package (the current map, the static map,
the track table) and the shipped learned forecaster, fed as the MPC
(:class:`~marineformer.baselines.mpc.MPCPolicy`) feeds them: poses from ``ego`` (x, y, cos θ, sin θ), the flow grid, the sonar scan and the tracked
obstacles of every observation of the episode. From them, for each step's observation (the
``SensorConfig.memory_*`` settings; defaults in brackets), in the USV frame of that observation:

- ``mem_cf`` (Gm, Gm, 2) [8] and ``mem_cf_mask`` (Gm, Gm): the current map's flow at the centres of
  a grid of ``memory_extent`` Em [20 m] laid out as ``cf``'s (cell (i, j) at ((i+½)·Em/Gm − Em/2,
  (j+½)·Em/Gm − Em/2), i along the heading), vectors in the USV axes; the mask is 1 where the map
  is trusted (:attr:`CurrentMap.trusted`) and a sample lies near the point
  (:meth:`CurrentMap.supported`), the vector 0 elsewhere;
- ``mem_so`` (D, 3) [8] and ``mem_so_mask`` (D,): the static map's discs whose surface is within
  ``memory_range`` [12 m] of the USV's centre, nearest surface first: (x, y, radius), zero rows beyond;
- ``mem_ao`` (M, 2H): for each slot of ``ao``, the learned forecast of that obstacle's position at each
  of ``memory_horizons`` [1, 2, 4 s], relative to its present position: (x₁, y₁, x₂, y₂, …); zero
  rows where ``ao_mask`` is 0.

Everything is a function of the observations since the env's last reset (:meth:`reset`), the same
for the same observations (the maps and the forecaster are deterministic). NaN or out-of-range
inputs are counted and dropped by the maps; a row that cannot be computed from them is zero.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from marineformer.config import EnvConfig
from marineformer.errors import ConfigError
from marineformer.mapping.current import CurrentMap
from marineformer.mapping.forecaster import LearnedForecaster, load_forecaster
from marineformer.mapping.statics import StaticMap
from marineformer.mapping.tracks import TrackTable
from marineformer.spaces import memory_shapes

__all__ = ["MemoryFeatures"]


class MemoryFeatures:
    """Per-env maps turned into the ``mem_*`` observation arrays (module docstring).

    ``forecaster``: the learned forecaster's directory (default the shipped ``models/forecaster``);
    one that cannot be loaded raises ConfigError (there is no silent constant-velocity fallback).
    """

    def __init__(self, cfg: EnvConfig, num_envs: int, forecaster: str | Path | None = None) -> None:
        self.cfg = cfg
        self.num_envs = int(num_envs)
        s = cfg.sensors
        self.shapes = memory_shapes(cfg)
        E = self.num_envs
        self.current_maps = [CurrentMap(cfg) for _ in range(E)]
        self.static_maps = [StaticMap(cfg) for _ in range(E)]
        self.track_tables = [TrackTable(cfg) for _ in range(E)]
        try:
            self.forecaster: LearnedForecaster = load_forecaster(forecaster)
        except ConfigError:
            raise
        except Exception as exc:  # a malformed config.json or weights file: one clear error, never a fallback
            where = forecaster or "models/forecaster"
            raise ConfigError(
                f"{where}: the memory features' forecaster cannot be loaded ({type(exc).__name__}: {exc}); "
                "restore models/forecaster or turn sensors.memory off"
            ) from exc
        G, ext = s.memory_grid, s.memory_extent
        cells = (np.arange(G) + 0.5) * ext / G - 0.5 * ext
        self._cells = np.stack(np.meshgrid(cells, cells, indexing="ij"), axis=-1).reshape(-1, 2)  # USV frame
        self.dt = float(cfg.world.dt)
        self._steps = np.array([round(h / self.dt) for h in s.memory_horizons], np.int64)  # horizons in steps
        self._t = np.zeros(E, np.int64)  # observations since each env's reset

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget the episode of the envs where ``mask`` (default all): empty maps, no tracks."""
        m = np.ones(self.num_envs, np.bool_) if mask is None else np.asarray(mask, np.bool_)
        for i in map(int, np.flatnonzero(m)):
            self.current_maps[i].reset()
            self.static_maps[i].reset()
            self.track_tables[i].reset()
            self._t[i] = 0

    def zeros(self) -> dict[str, np.ndarray]:
        """All-zero features (E, ...) float32: what an env that was not observed shows."""
        return {k: np.zeros((self.num_envs, *shape), np.float32) for k, shape in self.shapes.items()}

    def observe(
        self,
        obs: dict[str, np.ndarray],
        mask: np.ndarray | None = None,
        out: dict[str, np.ndarray] | None = None,
    ) -> dict[str, np.ndarray]:
        """Fold this step's observation (a batch (E, ...) of :mod:`marineformer.spaces`) of the envs where
        ``mask`` (default all) into their maps and write their features into ``out`` (default a new
        :meth:`zeros`); rows of the other envs are left as they are. Call once per step and env."""
        out = self.zeros() if out is None else out
        m = np.ones(self.num_envs, np.bool_) if mask is None else np.asarray(mask, np.bool_)
        ego = np.asarray(obs["ego"], np.float64)
        for i in map(int, np.flatnonzero(m)):
            for key in self.shapes:
                out[key][i] = 0.0
            e = ego[i]
            x, y, c, s = float(e[0]), float(e[1]), float(e[7]), float(e[8])
            cm, sm, tt = self.current_maps[i], self.static_maps[i], self.track_tables[i]
            cm.observe(x, y, c, s, obs["cf"][i])
            sm.observe(x, y, c, s, obs["so"][i])
            t = int(self._t[i])
            self._t[i] += 1
            n = math.hypot(c, s)
            if not (math.isfinite(x) and math.isfinite(y) and n > 0 and math.isfinite(n)):
                continue  # no pose: the maps dropped the step, and no frame to give features in
            rot = np.array([[c / n, -s / n], [s / n, c / n]])  # world = rot @ USV
            here = np.array([x, y])
            self._current(i, cm, here, rot, out)
            discs = sm.discs()
            self._statics(i, discs, here, rot, out)
            self._tracks(i, tt, t, obs, here, rot, discs, out)
        return out

    # -- the three parts ------------------------------------------------------------------------
    def _current(
        self, i: int, cm: CurrentMap, here: np.ndarray, rot: np.ndarray, out: dict[str, np.ndarray]
    ) -> None:
        if not cm.trusted:
            return
        pts = here + self._cells @ rot.T
        vec = cm.query(pts) @ rot  # world -> USV axes
        ok = cm.supported(pts) & np.isfinite(vec).all(axis=1)
        G = self.cfg.sensors.memory_grid
        out["mem_cf"][i] = np.where(ok[:, None], vec, 0.0).reshape(G, G, 2)
        out["mem_cf_mask"][i] = ok.reshape(G, G)

    def _statics(
        self, i: int, discs: tuple[np.ndarray, np.ndarray], here: np.ndarray, rot: np.ndarray,
        out: dict[str, np.ndarray],
    ) -> None:  # fmt: skip
        centre, radius = discs
        if centre.shape[0] == 0:
            return
        gap = np.hypot(centre[:, 0] - here[0], centre[:, 1] - here[1]) - radius  # to the disc's surface
        near = np.flatnonzero(
            np.isfinite(gap) & np.isfinite(centre).all(axis=1) & (gap <= self.cfg.sensors.memory_range)
        )
        order = near[np.argsort(gap[near], kind="stable")][: self.cfg.sensors.memory_discs]
        k = order.shape[0]
        out["mem_so"][i, :k, 0:2] = (centre[order] - here) @ rot
        out["mem_so"][i, :k, 2] = radius[order]
        out["mem_so_mask"][i, :k] = 1.0

    def _tracks(
        self, i: int, tt: TrackTable, t: int, obs: dict[str, np.ndarray], here: np.ndarray, rot: np.ndarray,
        discs: tuple[np.ndarray, np.ndarray], out: dict[str, np.ndarray],
    ) -> None:  # fmt: skip
        slots = np.flatnonzero(np.asarray(obs["ao_mask"][i]) > 0.5)
        ao = np.asarray(obs["ao"][i], np.float64)[slots]
        pos = here + ao[:, 0:2] @ rot.T
        vel = ao[:, 2:4] @ rot.T
        radius = ao[:, -1]
        ids = tt.update(t, pos, vel, radius)  # every step, so that the tracks see each report
        ok = ids >= 0  # a report dropped as NaN / out of range has no track and no forecast
        if not ok.any():
            return
        traj = self.forecaster.forecast(
            tt, ids[ok], pos[ok], vel[ok], radius[ok], int(self._steps[-1]), self.dt, *discs
        )  # (H + 1, n, 2) world
        rel = (traj[self._steps] - pos[ok][None]) @ rot  # (horizons, n, 2) in the USV axes
        rel = np.where(np.isfinite(rel), rel, 0.0).transpose(1, 0, 2).reshape(-1, self._steps.shape[0] * 2)
        out["mem_ao"][i, slots[ok]] = rel
