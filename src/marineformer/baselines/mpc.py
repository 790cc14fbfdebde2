"""A sensor-only MPC (docs/spec.md §8 row "MPC") and the safety shield built on it (row "… + shield").

:class:`MPCPolicy` plans from the observation alone, the same dict the learned
policies get (:mod:`marineformer.spaces`), never from the simulator:

- *dynamic obstacles*: the tracked ones at their reported positions, velocities
  and radii, predicted at constant velocity over the horizon (as the tracker's
  own predictions are);
- *static obstacles*: every sonar return is a disc of radius ``sonar_radius``
  whose surface passes through the return point, centred behind it along the
  beam; returns are kept for ``sonar_memory`` steps in the odometry frame (the
  ego position and heading the observation reports), so what a beam saw a
  moment ago is still avoided after the USV turned away from it;
- *the current*: from the 8 × 8 flow grid, frozen at the pose where it was
  sensed: a uniform stream plus one vortex-source singularity fitted to the
  grid by linear least squares (:func:`fit_singularity`), which carries a nearby
  sink's or vortex's 1/r field beyond the grid; where that fit is poor, the
  grid itself, bilinear between its cell centres and its edge value beyond
  (:func:`marineformer.sim.world.flow_from_grid`; ``flow_model="grid"`` always);
- *the USV*: docs/spec.md §2's kinematics, through the same ``usv_move`` the world
  kernel steps with.

Planning is the privileged planner's receding-horizon random shooting
(:func:`marineformer.baselines.oracle.plan_shooting`: fixed manoeuvres "hold (Δv, Δθ) for m steps,
then steer for the goal" plus noisy copies of the previous plan, scored by
simulating the model), so there is no second simulator. Each plan's random
draws are seeded from (``seed``, steps since the episode's reset), so the MPC
is deterministic for a seed, the same in ``marineformer eval`` and in the ROS
policy node.

:class:`ShieldedPolicy` lets a learned policy drive and the MPC watch: while the
observation shows an obstacle near (a tracked obstacle's surface within
``shield_track_m`` or a sonar return within ``shield_sonar_m``), it rolls the
policy's action, held, over ``shield_horizon`` steps in the MPC's model (every
obstacle grown by ``shield_margin``) and substitutes the MPC's action when that
rollout collides.

Defaults: the sensor-level planner of ``experiments/failure_analysis.py`` section 4
(horizon 60, 24 noisy plans, 0.6 m soft margin, smoothness 1, planned afresh each
step). Chosen on the validation sets (``docs/experiments.md``, 2026-12-18): the
shield's 16-step (4 s) check and its 0.6 m margin; and (2026-12-25, issue 52) the
episode's maps of :mod:`marineformer.mapping` in place of the last moments of sensing
above: the current map (``flow_model="map"``, its field held at the 10 m circle
beyond, ``map_reach=10.0``; the one-singularity fit until the map is trusted), the
static map (``static_model="map"``) and the learned forecaster (``forecast="learned"``,
models/forecaster). :data:`MPC_BEFORE_MAPS` gives the MPC as it was before them (the
demonstrations and teacher of the recipes shipped before, and the benchmark's baseline).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any

import numpy as np

from marineformer.baselines.common import beam_angles
from marineformer.baselines.oracle import COLLIDE_COST, plan_shooting, rollout_cost, seed_kernels
from marineformer.config import EnvConfig
from marineformer.errors import ConfigError
from marineformer.mapping.current import CurrentMap
from marineformer.mapping.statics import StaticMap, StaticMapParams
from marineformer.mapping.tracks import FORECASTS, TrackTable, forecast_cv, forecast_orca

if TYPE_CHECKING:
    from marineformer.protocols import BatchPolicy
from marineformer.sim.sensors import nearest_obstacle_distances
from marineformer.sim.world import NO_GRID, world_params

__all__ = [
    "FLOW_MODELS", "FORECASTS", "MPC_BEFORE_MAPS", "STATIC_MODELS", "MPCParams", "MPCPolicy", "ShieldedPolicy",
    "fit_singularity",
]  # fmt: skip

FLOW_MODELS = ("grid", "fit", "map")
STATIC_MODELS = ("sonar", "map")
_EMPTY_FIELD = (
    np.zeros(2),
    np.zeros((0, 2)),
    np.zeros(0),
    np.zeros((0, 2)),
    np.zeros(0),
)  # unused by a grid model


@dataclass(frozen=True)
class MPCParams:
    horizon: int = 60  # planning horizon (control steps; 15 s)
    n_noisy: int = 24  # noisy copies of the previous best plan per step
    noise: tuple[float, float, float] = (0.02, 0.05, 0.1)  # their per-step action noise (σ), cycled
    clearance: float = 0.6  # soft margin (m) around every obstacle of the model
    smoothness: float = 1.0  # cost (steps) per unit squared change of the limit-scaled action
    sonar_radius: float = 0.3  # radius (m) of the disc standing for one sonar return
    sonar_memory: int = 8  # steps a sonar return is kept (0: this step's returns only)
    seed: int = 0
    # the shield
    shield_track_m: float = 3.0  # act when a tracked obstacle's surface is this close (m) ...
    shield_sonar_m: float = 2.5  # ... or a sonar return is
    shield_horizon: int = 16  # steps the policy's action is held in the check rollout
    shield_margin: float = 0.6  # the check counts a pass closer than contact + this (m) as a collision
    # the current's model: "grid" (the flow grid interpolated, its edge value beyond) or "fit" (a uniform
    # stream plus one vortex-source singularity fitted to the grid by linear least squares, which
    # extrapolates a nearby vortex's or sink's 1/r field beyond the grid; the grid where it fits badly)
    # "map": the episode's current map (marineformer.mapping.current), "fit" where it does not yet explain its samples
    flow_model: str = "map"
    fit_tolerance: float = 0.5  # "fit" is used when its residual is below this share of a uniform stream's
    # the static obstacles: "sonar" (each return a disc for sonar_memory steps) or "map" (the episode's static map)
    static_model: str = "map"
    # the tracked obstacles' future: "cv" (constant velocity), "orca" (ORCA among themselves and the static
    # map), "learned" (the forecaster of forecast_model) (marineformer.mapping.tracks)
    forecast: str = "learned"
    forecast_model: str = ""  # the learned forecaster's directory (forecast="learned"; "" the shipped one)
    map_reach: float = 10.0  # flow_model="map": beyond this distance (m) of the USV, the map's current at that circle (< 0: none)

    def __post_init__(self) -> None:
        for name, allowed in (("flow_model", FLOW_MODELS), ("static_model", STATIC_MODELS), ("forecast", FORECASTS)):
            if getattr(self, name) not in allowed:
                raise ConfigError(f"MPCParams.{name}={getattr(self, name)!r}: allowed {', '.join(allowed)}")
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("flow_model", "static_model", "forecast", "forecast_model"):
                continue
            if f.name == "noise":
                if len(v) == 0 or not all(isinstance(x, (int, float)) and x >= 0 for x in v):
                    raise ConfigError(f"MPCParams.noise={v!r}: give one or more standard deviations >= 0")
                continue
            want_int = f.type in ("int", int)
            if want_int and (isinstance(v, bool) or not isinstance(v, int)):
                raise ConfigError(f"MPCParams.{f.name}={v!r}: give an int")
            if not want_int and (
                isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)
            ):
                raise ConfigError(f"MPCParams.{f.name}={v!r}: give a finite number")
        positive = ("horizon", "shield_horizon", "sonar_radius")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"MPCParams.{name}={getattr(self, name)!r}: must be > 0")
        for name in (
            "n_noisy",
            "clearance",
            "smoothness",
            "sonar_memory",
            "shield_track_m",
            "shield_sonar_m",
            "shield_margin",
            "fit_tolerance",
        ):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"MPCParams.{name}={getattr(self, name)!r}: must be >= 0")
        if self.shield_horizon > self.horizon:
            raise ConfigError(
                f"MPCParams.shield_horizon={self.shield_horizon}: at most the planning horizon ({self.horizon} steps)"
            )


# The MPC before the maps (before 2026-12-25): its current from this step's flow grid (one fitted
# singularity), sonar discs for 8 steps, constant-velocity forecasts; MPCParams(**MPC_BEFORE_MAPS).
MPC_BEFORE_MAPS: dict[str, Any] = {"flow_model": "fit", "static_model": "sonar", "forecast": "cv", "map_reach": -1.0}


def fit_singularity(
    points: np.ndarray, flow: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float, float, float]:
    """Fit u - iv = U + c / (z - z0) to flow samples (N, 2) at world points (N, 2).

    A uniform stream plus a point vortex and a source at one place z0 (c = (Λ - iΓ) / 2π, the
    potential flow of docs/spec.md §3) satisfies (u - iv) z = z0 (u - iv) + U z + (c - U z0):
    linear in (z0, U, c - U z0), solved by least squares. Returns (uniform (2,), z0 (2,), Γ, Λ,
    residual / the residual of the best uniform stream alone).
    """
    z = points[:, 0] + 1j * points[:, 1]
    f = flow[:, 0] - 1j * flow[:, 1]
    a = np.stack([f, z, np.ones_like(z)], axis=1)
    (z0, u, k), *_ = np.linalg.lstsq(a, f * z, rcond=None)
    c = k + u * z0
    with np.errstate(divide="ignore", invalid="ignore"):
        res = np.linalg.norm(f - (u + c / (z - z0)))
    base = np.linalg.norm(f - f.mean())
    ratio = float(res / base) if base > 0 and np.isfinite(res) else float("inf")
    return (
        np.array([u.real, -u.imag]),
        np.array([z0.real, z0.imag]),
        float(-2 * math.pi * c.imag),
        float(2 * math.pi * c.real),
        ratio,
    )


class MPCPolicy:
    """Batched sensor-only MPC (module docstring); keeps each env's sonar memory and last action."""

    def __init__(self, cfg: EnvConfig, num_envs: int, params: MPCParams | None = None) -> None:
        self.cfg = cfg
        self.num_envs = num_envs
        self.p = params or MPCParams()
        self.wp = world_params(cfg)
        self._beam = beam_angles(cfg)
        self._noise = np.asarray(self.p.noise, np.float64)
        E, B, M = num_envs, cfg.sensors.n_beams, self.p.sonar_memory + 1
        self._mem_pts = np.zeros((E, M, B, 2))  # sonar disc centres (odometry frame), a ring of steps
        self._mem_ok = np.zeros((E, M, B), np.bool_)
        self._t = np.zeros(E, np.int64)  # steps since the env's reset
        self._plans = np.zeros((E, self.p.horizon, 2))  # row 0: the action last taken
        self._labels = np.zeros((E, 2))
        self._ids: list[np.ndarray] = [np.zeros(0, np.int64)] * E  # this step's track ids per env
        self.last_forecast: list[np.ndarray | None] = [None] * E  # each env's last forecast (H + 1, n, 2)
        self._reach = np.full(E, self.known_r)  # the known_r each env's current model plans with
        self.cost = np.zeros(E)
        G, ext = cfg.sensors.flow_grid, cfg.sensors.flow_extent
        cells = (np.arange(G) + 0.5) * ext / G - 0.5 * ext
        self._cells = np.stack(np.meshgrid(cells, cells, indexing="ij"), axis=-1).reshape(-1, 2)  # USV frame
        # the episode's memory, per env, kept only where a model part uses it
        p = self.p
        self.current_maps = [CurrentMap(cfg) for _ in range(E)] if p.flow_model == "map" else None
        need_static = p.static_model == "map" or p.forecast != "cv"
        sparams = StaticMapParams(point_radius=p.sonar_radius)
        self.static_maps = [StaticMap(cfg, sparams) for _ in range(E)] if need_static else None
        self.track_tables = [TrackTable(cfg) for _ in range(E)] if p.forecast != "cv" else None
        self.forecaster = None
        if p.forecast == "learned":
            from marineformer.mapping.forecaster import load_forecaster

            self.forecaster = load_forecaster(p.forecast_model or None)

    def reset(self, env_mask: np.ndarray) -> None:
        m = np.asarray(env_mask, np.bool_)
        self._mem_ok[m] = False
        self._t[m] = 0
        self._plans[m] = 0.0
        for maps in (self.current_maps, self.static_maps, self.track_tables):
            if maps is not None:
                for i in np.flatnonzero(m):
                    maps[i].reset()
        for i in np.flatnonzero(m):
            self.last_forecast[i] = None

    # -- the model from one observation --------------------------------------------------
    def remember(self, obs: dict[str, np.ndarray]) -> None:
        """Store this step's sonar returns (every env); call once per step, before planning."""
        ego = np.asarray(obs["ego"], np.float64)
        so = np.asarray(obs["so"], np.float64)
        th = np.arctan2(ego[:, 8], ego[:, 7])[:, None] + self._beam[None]  # (E, B) world beam angles
        d = np.stack([np.cos(th), np.sin(th)], axis=-1)
        centre = ego[:, None, 0:2] + (so[..., 0:1] + self.p.sonar_radius) * d
        slot = self._t % self._mem_pts.shape[1]
        rows = np.arange(self.num_envs)
        self._mem_pts[rows, slot] = centre
        self._mem_ok[rows, slot] = so[..., 1] > 0.5
        for i in range(self.num_envs):
            e = ego[i]
            if self.current_maps is not None:
                self.current_maps[i].observe(e[0], e[1], e[7], e[8], obs["cf"][i])
            if self.static_maps is not None:
                self.static_maps[i].observe(e[0], e[1], e[7], e[8], so[i])

    def model(self, obs: dict[str, np.ndarray], i: int) -> tuple[Any, ...]:
        """Env ``i``'s planning model: (state, goal, the current (the field's five arrays, grid, grid
        pose), static centres, static radii, the tracks' predicted positions (H + 1, n, 2) and radii),
        all from the observation."""
        ego = np.asarray(obs["ego"][i], np.float64)
        x, y, v = ego[0], ego[1], ego[6]
        c, s = ego[7], ego[8]
        n = math.hypot(c, s)
        c, s = (c / n, s / n) if n > 0 else (1.0, 0.0)
        th = math.atan2(s, c)
        rot = np.array([[c, -s], [s, c]])
        cf = np.asarray(obs["cf"][i], np.float64)
        grid = np.ascontiguousarray(cf @ rot.T)  # world-frame vectors at the sensed cells
        gpose = np.array([x, y, c, s])
        so_pos, so_r = self.static_model(obs, i, x, y)
        mask = np.asarray(obs["ao_mask"][i]) > 0.5
        ao = np.asarray(obs["ao"][i], np.float64)[mask]
        pos = np.array([x, y]) + ao[:, 0:2] @ rot.T
        vel = ao[:, 2:4] @ rot.T
        traj = np.ascontiguousarray(self.forecast(obs, i, pos, vel))
        self.last_forecast[i] = traj  # what it plans with (the ROS policy node shows it)
        ao_r = np.ascontiguousarray(ao[:, -1])
        state = np.array([x, y, th, v])
        field, grid = self.current_model(obs, i, x, y, rot, grid, gpose)
        return state, np.array(ego[4:6]), field, grid, gpose, so_pos, so_r, traj, ao_r

    # -- the model's three parts (a subclass may replace each) -----------------------------------
    _no_grid = NO_GRID
    known_r = -1.0  # the field is the current everywhere (< 0), or only within this radius of the USV

    def current_model(
        self, obs: dict[str, np.ndarray], i: int, x: float, y: float, rot: np.ndarray, grid: np.ndarray,
        gpose: np.ndarray,
    ) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
        """The current: (the field's five arrays, a grid with cells or ``NO_GRID``); ``grid`` is this
        step's flow grid in the world frame, sensed at ``gpose``."""
        self._reach[i] = self.known_r
        if self.current_maps is not None and self.current_maps[i].trusted:
            if self.p.map_reach >= 0:
                self._reach[i] = self.p.map_reach
            return self.current_maps[i].field(), NO_GRID
        if self.p.flow_model in ("fit", "map"):
            pts = np.array([x, y]) + self._cells @ rot.T
            uni, z0, gam, lam, ratio = fit_singularity(pts, grid.reshape(-1, 2))
            if ratio < self.p.fit_tolerance and np.isfinite([*uni, *z0, gam, lam]).all():
                return (uni, z0[None], np.array([gam]), z0[None], np.array([lam])), NO_GRID
        return _EMPTY_FIELD, grid

    def static_model(self, obs: dict[str, np.ndarray], i: int, x: float, y: float) -> tuple[np.ndarray, np.ndarray]:
        """The static obstacles: (centres (S, 2), radii (S,)) in the world frame."""
        if self.p.static_model == "map" and self.static_maps is not None:
            return self.static_maps[i].discs()
        pts = self._mem_pts[i][self._mem_ok[i]]
        so_pos = np.ascontiguousarray(pts.reshape(-1, 2))
        return so_pos, np.full(so_pos.shape[0], self.p.sonar_radius)

    def forecast(self, obs: dict[str, np.ndarray], i: int, pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """The tracked obstacles' positions over the horizon, (H + 1, n, 2) from their world positions
        and velocities now (``MPCParams.forecast``)."""
        H, dt = self.p.horizon, self.cfg.world.dt
        if self.track_tables is None:
            return forecast_cv(pos, vel, H, dt)
        radius = np.asarray(obs["ao"][i], np.float64)[np.asarray(obs["ao_mask"][i]) > 0.5, -1]
        tracks = self.track_tables[i]
        if tracks.t < int(self._t[i]):  # once per step (the shield may build the model twice)
            ids = tracks.update(int(self._t[i]), pos, vel, radius)
        else:
            ids = self._ids[i]
        self._ids[i] = ids
        if self.p.forecast == "orca":
            assert self.static_maps is not None
            speed = np.hypot(vel[:, 0], vel[:, 1])
            direction = vel / np.maximum(speed, 1e-9)[:, None]
            return forecast_orca(self.cfg, pos, vel, radius, speed, direction, *self.static_maps[i].discs(), H)
        assert self.forecaster is not None and self.static_maps is not None
        return self.forecaster.forecast(tracks, ids, pos, vel, radius, H, dt, *self.static_maps[i].discs())

    def _seed_of(self, i: int) -> int:
        return (int(self.p.seed) * 1_000_003 + int(self._t[i])) % (2**32)

    def plan(self, obs: dict[str, np.ndarray], i: int, model: tuple[Any, ...] | None = None) -> np.ndarray:
        """The MPC's action (2,) for env ``i`` (after :meth:`remember` of this step; ``model``: this
        step's :meth:`model` of it when already built)."""
        p, wp = self.p, self.wp
        state, goal, field, grid, gpose, so_pos, so_r, traj, ao_r = model or self.model(obs, i)
        plan = self._plans[i]
        plan[1:] = 0.0  # planned afresh each step; row 0 (the action last taken) feeds the smoothness cost
        seed_kernels(self._seed_of(i))
        self.cost[i] = plan_shooting(  # type: ignore[call-arg]
            wp, state[0], state[1], state[2], state[3], 0, plan, goal, *field, float(self._reach[i]), grid, gpose,
            so_pos, so_r, so_r.shape[0], traj, ao_r, ao_r.shape[0], float(p.clearance), float(p.smoothness),
            int(p.n_noisy), self._noise, plan, 0.0, self._labels[i],
        )  # fmt: skip
        return self._labels[i].copy()

    def collides(
        self,
        obs: dict[str, np.ndarray],
        i: int,
        action: np.ndarray,
        steps: int,
        margin: float = 0.0,
        model: tuple[Any, ...] | None = None,
    ) -> bool:
        """Whether holding ``action`` for ``steps`` steps collides in env ``i``'s model, every obstacle
        grown by ``margin`` (m)."""
        wp = self.wp
        state, goal, field, grid, gpose, so_pos, so_r, traj, ao_r = model or self.model(obs, i)
        held = np.tile(np.asarray(action, np.float64), (steps, 1))
        out = np.empty((steps, 2))
        cost = rollout_cost(  # type: ignore[call-arg]
            wp, state[0], state[1], state[2], state[3], 0, held, steps, goal, *field, float(self._reach[i]), grid, gpose,
            so_pos, so_r + margin, so_r.shape[0], traj[: steps + 1], ao_r + margin, ao_r.shape[0], 0.0, 0.0, 0.0,
            0.0, out,
        )  # fmt: skip
        return bool(cost >= COLLIDE_COST - steps)

    def applied(self, i: int, action: np.ndarray) -> None:
        """Record the action env ``i`` was given (its next plan's smoothness starts there); one step on."""
        lim = np.array([self.wp.dv_max, self.wp.dth_max])
        self._plans[i, 0] = np.clip(action, -lim, lim)

    def step_done(self) -> None:
        self._t += 1

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        self.remember(obs)
        out = np.zeros((self.num_envs, 2), np.float32)
        for i in range(self.num_envs):
            a = self.plan(obs, i)
            self.applied(i, a)
            out[i] = a
        self.step_done()
        return out


class ShieldedPolicy:
    """A learned policy that drives, with the sensor-only MPC as its safety shield (module docstring).

    Per env since its reset: ``near`` (steps the check ran), ``replaced`` (steps the MPC's action
    replaced the policy's) and ``seconds`` (time in the shield); :meth:`episode_info` reports them.
    """

    def __init__(self, inner: BatchPolicy, cfg: EnvConfig, num_envs: int, params: MPCParams | None = None):
        self.inner = inner
        self.mpc = MPCPolicy(cfg, num_envs, params)
        self.p = self.mpc.p
        self.usv_radius = float(cfg.world.usv_radius)
        self.near = np.zeros(num_envs, np.int64)
        self.replaced = np.zeros(num_envs, np.int64)
        self.seconds = np.zeros(num_envs)
        self.last_seconds = np.zeros(num_envs)  # the shield's time on each env's last step
        self.last_replaced = np.zeros(num_envs, np.bool_)

    def reset(self, env_mask: np.ndarray) -> None:
        m = np.asarray(env_mask, np.bool_)
        self.inner.reset(m)
        self.mpc.reset(m)
        self.near[m] = 0
        self.replaced[m] = 0
        self.seconds[m] = 0.0

    def episode_info(self, i: int) -> dict[str, float]:
        return {
            "shield_near_steps": int(self.near[i]),
            "shield_steps": int(self.replaced[i]),
            "shield_seconds": float(self.seconds[i]),
        }

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        actions = np.asarray(self.inner.act(obs), np.float32).copy()
        self.mpc.remember(obs)
        d_ao, d_so = nearest_obstacle_distances(obs, self.usv_radius)
        near = (d_ao <= self.p.shield_track_m) | (d_so <= self.p.shield_sonar_m)
        self.last_replaced[:] = False
        for i in range(actions.shape[0]):
            t0 = time.perf_counter()
            if near[i]:
                self.near[i] += 1
                model = self.mpc.model(obs, i)  # once for the check and the plan
                if self.mpc.collides(obs, i, actions[i], self.p.shield_horizon, self.p.shield_margin, model):
                    actions[i] = self.mpc.plan(obs, i, model)
                    self.last_replaced[i] = True
                    self.replaced[i] += 1
            self.mpc.applied(i, actions[i])
            self.last_seconds[i] = time.perf_counter() - t0
            self.seconds[i] += self.last_seconds[i]
        self.mpc.step_done()
        return actions
