"""The maps and forecasts the policy node keeps and shows (docs/spec.md §8a, §9), without ROS.

:class:`NodeMaps` holds one boat's current map, static map and track table
(:mod:`marineformer.mapping`), each the model's own when the model keeps it, else the node's:

- ``model:=mpc`` keeps what its ``MPCParams`` use (``flow_model="map"``: the current map,
  ``static_model="map"`` or a forecast other than ``cv``: the static map, a forecast other than ``cv``:
  the track table) and plans with its forecasts; the node shows exactly those (the MPC's
  ``last_forecast``);
- a shield's MPC (``shield:=mpc``) remembers every step, so its current and static maps are shown too;
  it forecasts only on the steps it checks, so the node keeps its own track table beside it;
- everything else (any model) is the node's own, fed with each step's observation after the command
  went out (the cheap part, ~0.3 ms: the samples, the returns, the track association) and refitted
  when the markers are built (:meth:`NodeMaps.view`, at the marker rate; one refit of the current map
  a job, where the MPC refits once a step): never on the command path. Its
  forecasts are those of the ``MPCParams`` the node was given (``mpc_params``; the defaults'
  ``forecast`` otherwise).

With ``publish`` false the node keeps its maps all the same (their counts are its diagnostics) but
builds no view and no forecast of its own.

Every map is reset when an episode starts (the episode topic: a new episode or a restarted
simulator), when the simulator is done, and on a *pose jump*: an odometry position farther than
``pose_jump`` m per step elapsed from where the last step's position and ground velocity put it
(the maps are in the odometry's world frame, so a relocalised pose would misplace all of them). The
maps' own safeguards drop NaN and out-of-range samples (counted), and a track that vanishes comes
back under its old identity within the tracker's gap; the counts since the node started are in
:meth:`NodeMaps.counts`, which the node's diagnostics report.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from marineformer.mapping.current import CurrentMap
from marineformer.mapping.statics import StaticMap, StaticMapParams
from marineformer.mapping.tracks import TrackTable, forecast_cv, forecast_orca

__all__ = ["ARROW_REACH", "ARROW_SPACING", "MapView", "NodeMaps", "world_tracks"]

ARROW_SPACING = 2.0  # m between the current map's arrows (a grid fixed in the map frame)
ARROW_REACH = 6.0  # m: arrows within this distance of the USV, where the map has samples near


@dataclass(frozen=True)
class MapView:
    """What the map markers show, all in the map frame: the step it is of, the current at grid points
    around the USV where the map is supported, the static map's discs, the forecasts (H + 1, n, 2)."""

    stamp_ns: int
    points: np.ndarray  # (n, 2) arrow origins
    current: np.ndarray  # (n, 2) m/s
    trusted: bool  # the current map explains its samples (the MPC plans with it then)
    centres: np.ndarray  # (S, 2)
    radii: np.ndarray  # (S,)
    forecasts: np.ndarray  # (H + 1, n, 2)


def world_tracks(obs: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tracked obstacles of one observation (unbatched) in the world frame, as the MPC reads them:
    positions (n, 2), velocities (n, 2), radii (n,)."""
    ego = np.asarray(obs["ego"], np.float64)
    c, s = ego[7], ego[8]
    n = math.hypot(c, s)
    c, s = (c / n, s / n) if n > 0 else (1.0, 0.0)
    rot = np.array([[c, -s], [s, c]])
    ao = np.asarray(obs["ao"], np.float64)[np.asarray(obs["ao_mask"]) > 0.5]
    return ego[0:2] + ao[:, 0:2] @ rot.T, ao[:, 2:4] @ rot.T, ao[:, -1].copy()


class NodeMaps:
    """One boat's maps and forecasts (module docstring). ``policy``: the node's model (an MPCPolicy, a
    ShieldedPolicy or any other); ``mpc``: the ``MPCParams`` of the node's own forecasts when the model
    is no MPC (None: the defaults)."""

    def __init__(
        self, policy: Any, cfg: Any, publish: bool = True, mpc: Any = None, pose_jump: float = 1.0
    ) -> None:
        from marineformer.baselines.mpc import MPCParams, MPCPolicy

        self.cfg, self.publish, self.pose_jump = cfg, bool(publish), float(pose_jump)
        model = policy if isinstance(policy, MPCPolicy) else None
        shield = getattr(policy, "mpc", None)
        shield = shield if isinstance(shield, MPCPolicy) else None
        self.model_mpc = model
        owner = model or shield
        self.params = owner.p if owner is not None else (mpc or MPCParams())
        self.source: dict[str, str] = {}
        self.current: CurrentMap | None = self._pick(
            "current", owner, "current_maps", lambda: CurrentMap(cfg)
        )
        sp = StaticMapParams(point_radius=self.params.sonar_radius)
        self.statics: StaticMap | None = self._pick(
            "static", owner, "static_maps", lambda: StaticMap(cfg, sp)
        )
        self.tracks: TrackTable | None = self._pick("tracks", model, "track_tables", lambda: TrackTable(cfg))
        self.source["forecasts"] = "model" if model is not None else "node" if publish else "none"
        self.forecaster: Any = None
        if self.source["forecasts"] == "node" and self.params.forecast == "learned":
            self.forecaster = getattr(shield, "forecaster", None)
            if self.forecaster is None:
                from marineformer.mapping.forecaster import load_forecaster

                self.forecaster = load_forecaster(self.params.forecast_model or None)
        self._supported: set[tuple[int, ...]] = set()  # arrow points (lattice indices) with a sample near
        self._unsupported: dict[tuple[int, ...], int] = {}  # the others tested: the map's samples then
        # counts since the node started (the maps' own are per episode: folded in at each reset)
        self.pose_jumps = 0
        self.resets = 0
        self.errors = 0
        self.last_error = ""
        self.error_active = False  # the last map job failed (until one succeeds)
        self._past = {
            "current_rejected": 0,
            "sonar_rejected": 0,
            "tracks_reacquired": 0,
            "tracks_rejected": 0,
        }
        self.job_ms: deque[float] = deque(maxlen=500)  # time of each marker job (view + encode + publish)
        self.step_ms: deque[float] = deque(maxlen=2000)  # time of each step's feeding (after its command)
        self._clear()

    def _pick(self, what: str, owner: Any, attr: str, make: Any) -> Any:
        kept = getattr(owner, attr, None) if owner is not None else None
        if kept is not None:
            self.source[what] = "model"
            return kept[0]
        self.source[what] = "node"
        return make()

    def _own(self, what: str) -> bool:
        return self.source[what] == "node"

    def _clear(self) -> None:
        self._t = 0  # steps since the maps' reset (the node's own track table counts with it)
        self._pending = 0  # steps fed since the last view
        self._stamp = -1  # the stamp of the last step fed
        self._obs: dict[str, np.ndarray] | None = None
        self._ids = np.zeros(0, np.int64)
        self._last: tuple[int, np.ndarray, np.ndarray] | None = None  # (stamp, position, ground velocity)
        self._supported = set()
        self._unsupported = {}

    # -- the episode ---------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget every map (the model's too): a new episode, a restarted or finished simulator, a pose
        jump. Their counts are kept in the totals."""
        if self.current is not None:
            self._past["current_rejected"] += self.current.rejected
            self.current.reset()
        if self.statics is not None:
            self._past["sonar_rejected"] += self.statics.rejected
            self.statics.reset()
        if self.tracks is not None:
            self._past["tracks_reacquired"] += self.tracks.reacquired
            self._past["tracks_rejected"] += self.tracks.rejected
            self.tracks.reset()
        if self.model_mpc is not None:
            self.model_mpc.last_forecast[0] = None
        self.resets += 1
        self._clear()

    # -- each step -------------------------------------------------------------------------------
    def before_step(self, obs: dict[str, np.ndarray], stamp_ns: int) -> bool:
        """Before the policy acts on a step: a pose jump resets the maps (True when it did)."""
        ego = np.asarray(obs["ego"], np.float64)
        pos, vel = ego[0:2].copy(), ego[2:4].copy()
        if not (np.isfinite(pos).all() and np.isfinite(vel).all()):
            return False  # the maps drop what such a step brings (counted there)
        jumped = False
        if self._last is not None and stamp_ns > self._last[0]:
            s0, p0, v0 = self._last
            dt = 1e-9 * (stamp_ns - s0)
            miss = math.hypot(*(pos - (p0 + v0 * dt)))
            if miss > self.pose_jump * max(1.0, dt / float(self.cfg.world.dt)):
                self.pose_jumps += 1
                self.reset()
                jumped = True
        self._last = (int(stamp_ns), pos, vel)
        return jumped

    def after_step(self, obs: dict[str, np.ndarray], stamp_ns: int) -> None:
        """The step's observation into the node's own maps, once its command went out: the flow samples,
        the sonar returns and the track association (the refits wait for :meth:`view`)."""
        e = np.asarray(obs["ego"], np.float64)
        if self.current is not None and self._own("current"):
            self.current.add_grid(e[0], e[1], e[7], e[8], obs["cf"])
        if self.statics is not None and self._own("static"):
            self.statics.add_scan(e[0], e[1], e[7], e[8], obs["so"])
        if self.tracks is not None and self._own("tracks"):
            pos, vel, radius = world_tracks(obs)
            self._ids = self.tracks.update(self._t, pos, vel, radius)
        self._obs, self._stamp = obs, int(stamp_ns)
        self._t += 1
        self._pending += 1

    # -- what the markers show -------------------------------------------------------------------
    def view(self) -> MapView | None:
        """Refit the node's own maps with what came since the last view, and what the markers show; None
        when no step came since (nothing changed)."""
        if self._obs is None or not self._pending:
            return None
        if self.current is not None and self._own("current"):
            self.current.update()  # one refit a job (the MPC refits once a step): ~1 ms, off the step path
        if self.statics is not None and self._own("static"):
            self.statics.update()
        self._pending = 0
        obs = self._obs
        usv = np.asarray(obs["ego"], np.float64)[0:2]
        points, current, trusted = np.zeros((0, 2)), np.zeros((0, 2)), False
        if self.current is not None and self.current.n and np.isfinite(usv).all():
            k = np.arange(
                -math.floor(ARROW_REACH / ARROW_SPACING), math.floor(ARROW_REACH / ARROW_SPACING) + 1
            )
            grid = np.round(usv / ARROW_SPACING) * ARROW_SPACING
            pts = (grid + ARROW_SPACING * np.stack(np.meshgrid(k, k, indexing="ij"), -1)).reshape(-1, 2)
            pts = pts[np.hypot(*(pts - usv).T) <= ARROW_REACH]
            points = pts[self._support(pts)]
            current = self.current.query(points)
            trusted = self.current.trusted
        centres, radii = self.statics.discs() if self.statics is not None else (np.zeros((0, 2)), np.zeros(0))
        return MapView(
            self._stamp, points, current, trusted, centres, radii, self._forecasts(obs, centres, radii)
        )

    def _support(self, pts: np.ndarray) -> np.ndarray:
        """Which grid points (on the ARROW_SPACING lattice) the current map supports. A map keeps every
        sample until its reset, so a supported point stays supported, and one that was not is tested
        again only once samples came since: most jobs test few points or none."""
        assert self.current is not None
        n = self.current.n
        if n < max(self._unsupported.values(), default=0) or (self._supported and n == 0):
            self._supported, self._unsupported = set(), {}  # the map was reset under us (the model's)
        keys = [tuple(k) for k in np.round(pts / ARROW_SPACING).astype(np.int64).tolist()]
        known = np.array([k in self._supported for k in keys], bool)
        fresh = np.array(
            [not known[j] and self._unsupported.get(k, -1) < n for j, k in enumerate(keys)], bool
        )
        if fresh.any():
            idx = np.flatnonzero(fresh)
            hit = self.current.supported(pts[idx])
            for j, h in zip(idx, hit, strict=True):
                if h:
                    self._supported.add(keys[j])
                    self._unsupported.pop(keys[j], None)
                else:
                    self._unsupported[keys[j]] = n
            known[idx[hit]] = True
        return known

    def _forecasts(self, obs: dict[str, np.ndarray], centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
        H, dt = int(self.params.horizon), float(self.cfg.world.dt)
        if self.model_mpc is not None:  # what the MPC planned this step with
            f = self.model_mpc.last_forecast[0]
            return np.zeros((H + 1, 0, 2)) if f is None else f
        if self.source["forecasts"] != "node" or self.tracks is None:
            return np.zeros((H + 1, 0, 2))
        pos, vel, radius = world_tracks(obs)
        ok = self._ids >= 0  # the reports the track table took (NaN / out of range ones are dropped)
        pos, vel, radius, ids = pos[ok], vel[ok], radius[ok], self._ids[ok]
        kind = self.params.forecast
        if kind == "cv" or not pos.shape[0]:
            return forecast_cv(pos, vel, H, dt)
        if kind == "orca":
            speed = np.hypot(vel[:, 0], vel[:, 1])
            direction = vel / np.maximum(speed, 1e-9)[:, None]
            return forecast_orca(self.cfg, pos, vel, radius, speed, direction, centres, radii, H)
        return np.asarray(self.forecaster.forecast(self.tracks, ids, pos, vel, radius, H, dt, centres, radii))

    def failed(self, reason: str) -> None:
        """A map job failed (it is counted and reported; the node goes on)."""
        self.errors += 1
        self.last_error = reason
        self.error_active = True

    def done(self, ms: float) -> None:
        """A map job succeeded in ``ms``."""
        self.job_ms.append(ms)
        self.error_active = False

    def warm_up(self, obs: dict[str, np.ndarray]) -> MapView | None:
        """Feed one made-up step and build its view, then forget it: the maps' kernels (numba) and a
        learned forecaster's first call run before the node's first real step."""
        self.before_step(obs, 1)
        self.after_step(obs, 1)
        v = self.view()
        self.reset()
        self.resets = 0
        return v

    # -- diagnostics -----------------------------------------------------------------------------
    def counts(self) -> dict[str, Any]:
        """The maps now and the counts since the node started (what /diagnostics reports)."""
        c, s, t = self.current, self.statics, self.tracks
        return {
            "current_samples": c.n if c is not None else 0,
            "current_trusted": bool(c is not None and c.trusted),
            "current_rejected_samples": self._past["current_rejected"] + (c.rejected if c is not None else 0),
            "static_discs": int(s.discs()[1].shape[0]) if s is not None else 0,
            "sonar_rejected_scans": self._past["sonar_rejected"] + (s.rejected if s is not None else 0),
            "tracks": t.n_ids if t is not None else 0,
            "tracks_reacquired": self._past["tracks_reacquired"] + (t.reacquired if t is not None else 0),
            "track_reports_rejected": self._past["tracks_rejected"] + (t.rejected if t is not None else 0),
            "pose_jumps": self.pose_jumps,
            "map_resets": self.resets,
            "map_errors": self.errors,
            "steps_in_maps": self._t,
        }
