"""A map of the static obstacles from every sonar return of the episode.

The static obstacles are discs that never move (docs/spec.md §4), so every return the sonar has
had is evidence of one fixed map. :class:`StaticMap` keeps each return in the world frame (the
odometry pose), thinned to one per ``point_cell``, for the whole episode, and groups them into
clusters: static surfaces are at least ``static_gap`` (5 m) apart, so returns closer than a
diameter of the largest radius belong to one obstacle. A cluster of ``min_points`` returns or
more is fitted by a circle of the spec's radius range (Gauss-Newton on the distances of its
returns to the circle), which also keeps clear of every beam that passed the place free (a
free beam inside the circle is a residual, and a fit that a free beam still cuts by more than
``free_tol`` is refused). A fitted cluster is one disc; a cluster without a fit is one disc per
return, of radius ``point_radius`` centred behind the return along its beam (the MPC's sonar
rule, but kept for the whole episode).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numba
import numpy as np

import marineformer.sim._jitcache  # noqa: F401  (numba cache keyed by all kernel sources; before any njit)
from marineformer.config import EnvConfig
from marineformer.errors import ConfigError
from marineformer.mapping.cells import CellSet

__all__ = ["StaticMap", "StaticMapParams"]


@dataclass(frozen=True)
class StaticMapParams:
    point_cell: float = 0.1  # one return kept per cell of this side (m)
    point_radius: float = 0.3  # radius (m) of a return's own disc while its cluster has no circle
    min_points: int = 3  # returns a cluster needs before a circle is fitted
    fit_tol: float = 0.03  # m: RMS distance of the returns to an accepted circle
    free_tol: float = 0.05  # m: how deep a free beam may cut an accepted circle
    max_points: int = 4096  # returns kept; further ones are dropped (counted)
    gn_iters: int = 8  # Gauss-Newton iterations per fit

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not v > 0:
                raise ConfigError(f"StaticMapParams.{f.name}={v!r}: give a finite number > 0")


class _Cluster:
    __slots__ = ("idx", "centre", "radius", "dirty")

    def __init__(self) -> None:
        self.idx: list[int] = []
        self.centre: np.ndarray | None = None  # the fitted circle, when one is accepted
        self.radius = 0.0
        self.dirty = True


def _seg_dist(c: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from point ``c`` (2,) to each segment a[i]-b[i] (n, 2)."""
    ab = b - a
    t = np.clip(((c - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0.0, 1.0)
    q = a + t[:, None] * ab
    return np.hypot(q[:, 0] - c[0], q[:, 1] - c[1])


@numba.njit(cache=True)
def _gn_circle(
    pts: np.ndarray, fa: np.ndarray, fb: np.ndarray, cx: float, cy: float, r: float, r_min: float, r_max: float,
    iters: int,
) -> tuple[np.ndarray, float, float, float]:
    """Gauss-Newton on (centre, radius): each return's distance to the circle, and each free beam
    segment fa[i]-fb[i] that cuts the circle pushed out; r kept in [r_min, r_max]. Returns (centre,
    r, the returns' RMS distance to the circle, the deepest cut of a free beam (-1 without beams))."""
    n, m = pts.shape[0], fa.shape[0]
    for _ in range(iters):
        a = np.zeros((3, 3))
        g = np.zeros(3)
        for i in range(n):
            dx, dy = pts[i, 0] - cx, pts[i, 1] - cy
            d = math.hypot(dx, dy)
            dm = max(d, 1e-9)
            _accumulate(a, g, -dx / dm, -dy / dm, -1.0, d - r)
        for i in range(m):
            qx, qy, sd = _seg_point(cx, cy, fa[i, 0], fa[i, 1], fb[i, 0], fb[i, 1])
            if sd < r:  # a free beam inside the circle: push it out
                sm = max(sd, 1e-9)
                _accumulate(a, g, -(cx - qx) / sm, -(cy - qy) / sm, 1.0, r - sd)
        a[1, 0], a[2, 0], a[2, 1] = a[0, 1], a[0, 2], a[1, 2]
        tr = a[0, 0] + a[1, 1] + a[2, 2]
        for k in range(3):
            a[k, k] += 1e-12 * tr + 1e-15  # the least-squares step, rank-deficient cases kept finite
        s0, s1, s2 = _solve3(a, g)
        cx += s0
        cy += s1
        r = min(max(r + s2, r_min), r_max)
    ss = 0.0
    for i in range(n):
        e = math.hypot(pts[i, 0] - cx, pts[i, 1] - cy) - r
        ss += e * e
    depth = -1.0
    for i in range(m):
        sd = _seg_point(cx, cy, fa[i, 0], fa[i, 1], fb[i, 0], fb[i, 1])[2]
        depth = max(depth, r - sd) if i > 0 else r - sd
    return np.array([cx, cy]), r, math.sqrt(ss / max(n, 1)), depth


@numba.njit(cache=True)
def _accumulate(a: np.ndarray, g: np.ndarray, j0: float, j1: float, j2: float, res: float) -> None:
    """Add one residual with Jacobian row (j0, j1, j2) to the normal equations (upper triangle of a, and g)."""
    a[0, 0] += j0 * j0
    a[0, 1] += j0 * j1
    a[0, 2] += j0 * j2
    a[1, 1] += j1 * j1
    a[1, 2] += j1 * j2
    a[2, 2] += j2 * j2
    g[0] -= j0 * res
    g[1] -= j1 * res
    g[2] -= j2 * res


@numba.njit(cache=True)
def _solve3(a: np.ndarray, g: np.ndarray) -> tuple[float, float, float]:
    """x with a x = g for a symmetric positive-definite 3 x 3 ``a`` (Cholesky)."""
    l00 = math.sqrt(a[0, 0])
    l10 = a[1, 0] / l00
    l20 = a[2, 0] / l00
    l11 = math.sqrt(a[1, 1] - l10 * l10)
    l21 = (a[2, 1] - l20 * l10) / l11
    l22 = math.sqrt(a[2, 2] - l20 * l20 - l21 * l21)
    y0 = g[0] / l00
    y1 = (g[1] - l10 * y0) / l11
    y2 = (g[2] - l20 * y0 - l21 * y1) / l22
    x2 = y2 / l22
    x1 = (y1 - l21 * x2) / l11
    x0 = (y0 - l10 * x1 - l20 * x2) / l00
    return x0, x1, x2


@numba.njit(cache=True)
def _seg_point(cx: float, cy: float, ax: float, ay: float, bx: float, by: float) -> tuple[float, float, float]:
    """The point of segment a-b nearest to c, and its distance."""
    abx, aby = bx - ax, by - ay
    t = min(max(((cx - ax) * abx + (cy - ay) * aby) / max(abx * abx + aby * aby, 1e-12), 0.0), 1.0)
    qx, qy = ax + t * abx, ay + t * aby
    return qx, qy, math.hypot(qx - cx, qy - cy)


class StaticMap:
    """One episode's static-obstacle map (module docstring); :meth:`reset` per episode."""

    def __init__(self, cfg: EnvConfig, params: StaticMapParams | None = None) -> None:
        self.p = params or StaticMapParams()
        self.cfg = cfg
        s = cfg.sensors
        self.r_min, self.r_max = (float(r) for r in cfg.obstacles.static_radius_range)
        self.join = 2.0 * self.r_max + 0.25  # returns this close belong to one obstacle
        self.max_range = float(s.sonar_range)
        self._beam = (
            np.zeros(1)
            if s.n_beams == 1
            else -0.5 * s.sonar_fov + np.arange(s.n_beams) * s.sonar_fov / (s.n_beams - 1)
        )
        cap = int(self.p.max_points)
        self._pts = np.zeros((cap, 2))
        self._dir = np.zeros((cap, 2))  # the beam's unit direction at each return
        self.reset()

    def reset(self) -> None:
        self.n = 0
        self._cells_taken = CellSet(self.p.point_cell, self._pts.shape[0])
        self._clusters: list[_Cluster] = []
        self._free_a: list[np.ndarray] = []  # free beam segments, one (B, 2) array of starts / ends per step
        self._free_b: list[np.ndarray] = []
        self._free_cat: tuple[np.ndarray, np.ndarray] | None = None  # both lists concatenated
        self.rejected = 0  # scans dropped as NaN / out of range
        self.steps = 0

    # -- input ----------------------------------------------------------------------------------
    def add_scan(self, x: float, y: float, c: float, s: float, so: np.ndarray) -> int:
        """Add one sonar scan (B, 2: range, hit flag) taken at pose (x, y, cos θ, sin θ); returns
        the returns kept. A scan with NaN, a negative range or one past the sonar's range is dropped
        whole and counted in ``rejected``."""
        self.steps += 1
        so = np.asarray(so, np.float64)
        n = math.hypot(c, s)
        if (
            so.shape != (self._beam.shape[0], 2)
            or not np.isfinite(so).all()
            or not math.isfinite(x + y)
            or not n > 0
            or (so[:, 0] < 0).any()
            or (so[:, 0] > self.max_range * (1 + 1e-4)).any()
        ):
            self.rejected += 1
            return 0
        th = math.atan2(s / n, c / n) + self._beam
        d = np.stack([np.cos(th), np.sin(th)], axis=1)
        o = np.array([x, y])
        hit = so[:, 1] > 0.5
        ends = o + so[:, 0:1] * d
        # the free part of every beam: up to its return (stopping a little short), or its whole range
        free_len = np.where(hit, np.maximum(so[:, 0] - 0.02, 0.0), self.max_range)
        self._free_a.append(np.repeat(o[None], d.shape[0], 0))
        self._free_b.append(o + free_len[:, None] * d)
        added = 0
        for b in np.flatnonzero(hit):
            if not self._cells_taken.claim(ends[b, 0], ends[b, 1]):
                continue
            self._pts[self.n] = ends[b]
            self._dir[self.n] = d[b]
            self._join(self.n)
            self.n += 1
            added += 1
        return added

    def _join(self, j: int) -> None:
        p = self._pts[j]
        near = [cl for cl in self._clusters if np.hypot(*(self._pts[cl.idx] - p).T).min() < self.join]
        if not near:
            cl = _Cluster()
            self._clusters.append(cl)
        else:
            cl = near[0]
            for other in near[1:]:  # the new return bridges two clusters: one obstacle
                cl.idx += other.idx
                self._clusters.remove(other)
        cl.idx.append(j)
        cl.dirty = True

    # -- fitting --------------------------------------------------------------------------------
    def _free_near(self, centre: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
        if not self._free_a:
            return np.zeros((0, 2)), np.zeros((0, 2))
        if self._free_cat is None or self._free_cat[0].shape[0] != len(self._free_a) * self._beam.shape[0]:
            self._free_cat = (np.concatenate(self._free_a), np.concatenate(self._free_b))  # once per new scan
        a, b = self._free_cat
        keep = _seg_dist(centre, a, b) < reach
        return a[keep], b[keep]

    def _fit(self, cl: _Cluster) -> None:
        cl.dirty = False
        cl.centre = None
        if len(cl.idx) < self.p.min_points:
            return
        pts = self._pts[cl.idx]
        dirs = self._dir[cl.idx]
        r = 0.5 * (self.r_min + self.r_max)
        centre = pts.mean(0) + r * dirs.mean(0) / max(np.linalg.norm(dirs.mean(0)), 1e-9)
        fa, fb = self._free_near(centre, self.r_max + 1.0)
        fa, fb = np.ascontiguousarray(fa, np.float64), np.ascontiguousarray(fb, np.float64)
        centre, r, rms, depth = _gn_circle(
            np.ascontiguousarray(pts, np.float64), fa, fb, centre[0], centre[1], r, self.r_min, self.r_max,
            int(self.p.gn_iters),
        )  # fmt: skip
        if rms <= self.p.fit_tol and depth <= self.p.free_tol and np.isfinite(centre).all():
            cl.centre = centre
            cl.radius = r

    def update(self) -> None:
        """Refit the clusters that got new returns (or new free beams near them) since the last call."""
        for cl in self._clusters:
            if cl.dirty:
                self._fit(cl)

    def observe(self, x: float, y: float, c: float, s: float, so: np.ndarray) -> None:
        """:meth:`add_scan` then :meth:`update`: what a controller calls once per step."""
        self.add_scan(x, y, c, s, so)
        self.update()

    # -- answers --------------------------------------------------------------------------------
    def discs(self) -> tuple[np.ndarray, np.ndarray]:
        """Every disc of the map: centres (S, 2), radii (S,), world frame."""
        cen: list[np.ndarray] = []
        rad: list[np.ndarray] = []
        for cl in self._clusters:
            if cl.centre is not None:
                cen.append(cl.centre[None])
                rad.append(np.array([cl.radius]))
            else:
                idx = cl.idx
                cen.append(self._pts[idx] + self.p.point_radius * self._dir[idx])
                rad.append(np.full(len(idx), self.p.point_radius))
        if not cen:
            return np.zeros((0, 2)), np.zeros(0)
        return np.ascontiguousarray(np.concatenate(cen)), np.ascontiguousarray(np.concatenate(rad))

    @property
    def dropped(self) -> int:
        """Returns refused once ``max_points`` were kept."""
        return self._cells_taken.dropped

    @property
    def n_fitted(self) -> int:
        return sum(cl.centre is not None for cl in self._clusters)

    @property
    def n_clusters(self) -> int:
        return len(self._clusters)
