"""Tracks of the dynamic obstacles from step to step, and their forecasts.

The tracker (docs/spec.md §5) reports, each step, the obstacles whose surface is within 5 m,
closest first, with no identity. :class:`TrackTable` associates them from step to step: each
track's position is predicted at its last velocity to the present step, and reports are matched
to the nearest prediction within ``gate`` (greedily, nearest pair first); a track unseen for up
to ``max_gap`` steps is still matched when it comes back (counted in ``reacquired``), and is
forgotten after that. Each track keeps its last ``history`` steps.

Forecasts of the tracked obstacles over a horizon of H steps, (H + 1, n, 2), row 0 now:

- ``"cv"``: constant velocity (what the tracker's own predictions and today's MPC assume);
- ``"orca"``: the obstacles move by ORCA (docs/spec.md §4) among themselves and the mapped static
  obstacles, each towards a goal inferred from its track: along its latest unobstructed velocity
  (the last one at about its preferred speed, the fastest speed it has shown), at the arena's edge,
  at that preferred speed. Goal switches (every 5 s with p = ½) are not foreseen.
- ``"learned"``: :mod:`marineformer.mapping.forecaster`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numba
import numpy as np

import marineformer.sim._jitcache  # noqa: F401  (numba cache keyed by all kernel sources; before any njit)
from marineformer.config import EnvConfig
from marineformer.errors import ConfigError
from marineformer.sim.orca import circles_to_polygons, empty_obstacles, orca_new_velocities

__all__ = ["FORECASTS", "TrackParams", "TrackTable", "forecast_cv", "forecast_orca"]

FORECASTS = ("cv", "orca", "learned")


@dataclass(frozen=True)
class TrackParams:
    gate: float = 0.6  # m: a report farther than this from every prediction starts a new track
    max_gap: int = 12  # steps a track may go unseen and still be matched when it comes back
    history: int = 16  # steps of history kept per track
    unobstructed: float = 0.9  # a velocity at this share of the track's top speed counts as unobstructed

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not v > 0:
                raise ConfigError(f"TrackParams.{f.name}={v!r}: give a finite number > 0")


class TrackTable:
    """Identities for the tracker's reports (module docstring); :meth:`reset` per episode."""

    def __init__(self, cfg: EnvConfig, params: TrackParams | None = None) -> None:
        self.p = params or TrackParams()
        self.dt = float(cfg.world.dt)
        L = int(self.p.history)
        self.cap = 256
        self.pos = np.zeros((self.cap, 2))  # last seen position, velocity, step
        self.vel = np.zeros((self.cap, 2))
        self.radius = np.zeros(self.cap)
        self.last = np.full(self.cap, -(10**9), np.int64)
        self.top_speed = np.zeros(self.cap)
        self.free_dir = np.zeros((self.cap, 2))  # direction of the latest unobstructed velocity
        self.hist = np.full((self.cap, L, 5), np.nan)  # (step, x, y, vx, vy), a ring
        self.reset()

    def reset(self) -> None:
        self.n_ids = 0
        self.last[:] = -(10**9)
        self.hist[:] = np.nan
        self.top_speed[:] = 0.0
        self.free_dir[:] = 0.0
        self.reacquired = 0  # tracks matched again after steps unseen
        self.rejected = 0  # reports dropped as NaN / out of range
        self.t = -1

    def _alive(self, t: int) -> np.ndarray:
        return np.flatnonzero((t - self.last[: self.n_ids]) <= self.p.max_gap)

    def update(self, t: int, pos: np.ndarray, vel: np.ndarray, radius: np.ndarray) -> np.ndarray:
        """Associate this step's reports (world frame: positions (n, 2), velocities (n, 2), radii
        (n,)) with the tracks; returns each report's track id (-1 for a report dropped as NaN).
        ``t`` is the step since the episode's start and must grow."""
        pos = np.asarray(pos, np.float64).reshape(-1, 2)
        vel = np.asarray(vel, np.float64).reshape(-1, 2)
        radius = np.asarray(radius, np.float64).reshape(-1)
        n = pos.shape[0]
        ids = np.full(n, -1, np.int64)
        ok = (
            np.isfinite(pos).all(1)
            & np.isfinite(vel).all(1)
            & np.isfinite(radius)
            & (np.hypot(*vel.T) < 50.0)
        )
        self.rejected += int((~ok).sum())
        self.t = t
        alive = self._alive(t)
        if alive.size and ok.any():
            gap = (t - self.last[alive]).astype(np.float64)
            pred = self.pos[alive] + self.vel[alive] * (gap * self.dt)[:, None]
            d = np.hypot(pred[None, :, 0] - pos[:, None, 0], pred[None, :, 1] - pos[:, None, 1])  # (n, a)
            gate = self.p.gate * np.sqrt(gap)[None, :]
            d = np.where(ok[:, None] & (d <= gate), d, np.inf)
            taken = np.zeros(alive.size, np.bool_)
            for flat in np.argsort(d, axis=None):
                row, a = divmod(int(flat), alive.size)
                i = int(row)
                if not np.isfinite(d[i, a]):
                    break
                if ids[i] >= 0 or taken[a]:
                    continue
                ids[i] = alive[a]
                taken[a] = True
                if gap[a] > 1:
                    self.reacquired += 1
        for i in map(int, np.flatnonzero(ok & (ids < 0))):
            if self.n_ids >= self.cap:
                self._grow()
            ids[i] = self.n_ids
            self.n_ids += 1
        L = self.hist.shape[1]
        for i in map(int, np.flatnonzero(ids >= 0)):
            j = int(ids[i])
            self.pos[j], self.vel[j], self.radius[j], self.last[j] = pos[i], vel[i], radius[i], t
            self.hist[j, t % L] = (t, pos[i, 0], pos[i, 1], vel[i, 0], vel[i, 1])
            sp = math.hypot(vel[i, 0], vel[i, 1])
            self.top_speed[j] = max(self.top_speed[j], sp)
            if sp > 0 and sp >= self.p.unobstructed * self.top_speed[j]:
                self.free_dir[j] = vel[i] / sp
        return ids

    def _grow(self) -> None:
        self.cap *= 2
        for name in ("pos", "vel", "radius", "last", "top_speed", "free_dir", "hist"):
            a = getattr(self, name)
            pad = np.zeros((a.shape[0],) + a.shape[1:], a.dtype)
            if name == "last":
                pad[:] = -(10**9)
            if name == "hist":
                pad[:] = np.nan
            setattr(self, name, np.concatenate([a, pad]))

    def history(self, j: int) -> np.ndarray:
        """Track ``j``'s kept history (L, 5): rows (step, x, y, vx, vy) oldest first, NaN where unseen."""
        return self.histories(np.array([j]))[0]

    def histories(self, ids: np.ndarray) -> np.ndarray:
        """:meth:`history` of each track in ``ids`` (n, L, 5); an id < 0 gives all NaN."""
        L = self.hist.shape[1]
        steps = self.t - (L - 1 - np.arange(L))
        ids = np.asarray(ids, np.int64)
        rows = self.hist[np.maximum(ids, 0)][:, steps % L]  # (n, L, 5)
        ok = (steps >= 0)[None] & (rows[..., 0] == steps[None]) & (ids >= 0)[:, None]
        return np.where(ok[..., None], rows, np.nan)


def forecast_cv(pos: np.ndarray, vel: np.ndarray, horizon: int, dt: float) -> np.ndarray:
    """Constant velocity: (H + 1, n, 2)."""
    k = np.arange(horizon + 1, dtype=np.float64)[:, None, None] * dt
    return np.asarray(pos, np.float64)[None] + k * np.asarray(vel, np.float64)[None]


@numba.njit(cache=True)
def _orca_roll(
    pos: np.ndarray,
    vel: np.ndarray,
    goal: np.ndarray,
    speed: np.ndarray,
    radius: np.ndarray,
    op: np.ndarray,
    od: np.ndarray,
    onx: np.ndarray,
    opv: np.ndarray,
    ocv: np.ndarray,
    neighbor_dist: float,
    max_neighbors: int,
    time_horizon: float,
    time_horizon_obst: float,
    dt: float,
    out: np.ndarray,
) -> None:
    n = pos.shape[0]
    p = pos.copy()
    v = vel.copy()
    pref = np.empty((n, 2))
    nv = np.empty((n, 2))
    active = np.ones(n, np.bool_)
    out[0] = p
    for k in range(1, out.shape[0]):
        for j in range(n):
            gx = goal[j, 0] - p[j, 0]
            gy = goal[j, 1] - p[j, 1]
            d = math.sqrt(gx * gx + gy * gy)
            sp = min(speed[j], d / dt)
            if d > 0.0:
                pref[j, 0] = gx / d * sp
                pref[j, 1] = gy / d * sp
            else:
                pref[j, 0] = 0.0
                pref[j, 1] = 0.0
        orca_new_velocities(
            p, v, pref, radius, speed, active, op, od, onx, opv, ocv,
            neighbor_dist, max_neighbors, time_horizon, time_horizon_obst, dt, nv,
        )  # fmt: skip
        for j in range(n):
            v[j, 0] = nv[j, 0]
            v[j, 1] = nv[j, 1]
            p[j, 0] += dt * nv[j, 0]
            p[j, 1] += dt * nv[j, 1]
        out[k] = p


def _edge_goal(pos: np.ndarray, direction: np.ndarray, half: float) -> np.ndarray:
    """Where the ray from ``pos`` along ``direction`` leaves the arena [-half, half]² (pos itself when
    it is outside or the direction is zero)."""
    out = pos.copy()
    for j in range(pos.shape[0]):
        dx, dy = direction[j]
        ts = []
        for c, dc in ((pos[j, 0], dx), (pos[j, 1], dy)):
            if dc > 1e-9:
                ts.append((half - c) / dc)
            elif dc < -1e-9:
                ts.append((-half - c) / dc)
        t = min(ts) if ts else 0.0
        out[j] = pos[j] + max(t, 0.0) * np.array([dx, dy])
    return out


def forecast_orca(
    cfg: EnvConfig,
    pos: np.ndarray,
    vel: np.ndarray,
    radius: np.ndarray,
    speed: np.ndarray,
    direction: np.ndarray,
    static_pos: np.ndarray,
    static_r: np.ndarray,
    horizon: int,
) -> np.ndarray:
    """ORCA roll-forward (module docstring): (H + 1, n, 2). ``speed`` (n,) the preferred speeds,
    ``direction`` (n, 2) unit vectors towards the inferred goals (zero: stays put)."""
    pos = np.ascontiguousarray(pos, np.float64).reshape(-1, 2)
    n = pos.shape[0]
    out = np.empty((horizon + 1, n, 2))
    if n == 0:
        return out
    o = cfg.obstacles.orca
    keep = np.asarray(static_r) > 0
    obst = (
        circles_to_polygons(np.asarray(static_pos)[keep], np.asarray(static_r)[keep], o.polygon_sides)
        if keep.any()
        else empty_obstacles()
    )
    goal = _edge_goal(pos, np.asarray(direction, np.float64).reshape(-1, 2), float(cfg.world.arena_half))
    _orca_roll(
        pos, np.ascontiguousarray(vel, np.float64).reshape(-1, 2), goal,
        np.ascontiguousarray(speed, np.float64).reshape(-1), np.ascontiguousarray(radius, np.float64).reshape(-1),
        obst.point, obst.direction, obst.next, obst.prev, obst.convex,
        float(o.neighbor_dist), int(o.max_neighbors), float(o.time_horizon), float(o.time_horizon_obst),
        float(cfg.world.dt), out,
    )  # fmt: skip
    return out
