"""A map of the current: every flow-grid sample of the episode, fitted by the field model.

The current of a scene is steady (docs/spec.md §3: a uniform stream plus vortices and sources
with Rankine cores, no time term), so every 8 × 8 flow grid the USV senses measures one fixed
field. :class:`CurrentMap` keeps the episode's samples in the world frame (the odometry pose the
observation reports), thinned to one per cell of ``cell`` metres, and fits the model of
docs/spec.md to all of them. In complex form, with w = u - iv the conjugate velocity at z = x + iy,

    w(z) = U + Σ_k c_k b(z - z_k),   b(d) = conj(d) / max(|d|², r_core²)   (= 1 / d outside the core)

with c_k = (Λ_k - iΓ_k) / 2π (a vortex, a source, or both at one centre z_k). The fit:

- *discovery* (matching pursuit over a dictionary): the candidate centres of a ``grid_step`` grid
  around the USV are scored by how much of the residual one singularity there explains (the
  uniform part projected out), on a strided subset of the samples; the best is tried with the
  linear least-squares strengths of all singularities at their centres, and kept when it cuts the
  residual by ``accept_gain``;
- *refinement*: Levenberg-Marquardt over every parameter (U, each c_k and z_k) on all samples,
  warm-started from the last step's fit, ``lm_iters`` iterations per step;
- at most ``max_singularities`` (the scenes draw 4 + 4), strengths within the spec's range.

The cost per step is bounded: samples at most ``max_samples``, candidates those within
``search_radius`` of the USV, one trial and a few LM iterations per step.

:meth:`CurrentMap.query` answers the current anywhere from the fitted field; where no sample lies
within ``support_radius`` it reports the point as unsupported (``supported``), and a caller that
wants the local grid there (the MPC's fallback) asks :meth:`CurrentMap.trusted` first.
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

__all__ = ["CurrentMap", "CurrentMapParams", "MapField"]

MapField = tuple[
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray
]  # uniform, vort pos/str, src pos/str


def _rms_of(r: np.ndarray) -> float:
    return float(math.sqrt((r * r).sum() / max(r.shape[0], 1)))


@dataclass(frozen=True)
class CurrentMapParams:
    cell: float = 0.5  # one sample kept per cell of this side (m)
    max_samples: int = 1024  # samples kept; further ones are dropped once full
    max_singularities: int = 8  # the scenes draw 4 vortices + 4 sources
    grid_step: float = 1.0  # spacing (m) of the candidate centres
    search_radius: float = 12.0  # candidates within this distance (m) of the USV
    score_samples: int = 256  # at most this many samples (strided) score the candidates
    accept_gain: float = 0.85  # a new singularity is kept when the RMS residual falls below this share
    min_rms: float = 2e-3  # m/s: below this RMS residual no singularity is added
    lm_iters: int = 2  # Levenberg-Marquardt iterations per step ...
    fit_samples: int = 384  # ... each on at most this many samples (strided, the offset turning each step)
    support_radius: float = 3.0  # a point is supported when a sample lies this close (m)
    max_speed: float = 50.0  # m/s: a sample faster than this is out of range and dropped
    max_strength: float = 12.0 * math.pi  # |Γ|, |Λ| bound of a fitted singularity (the spec draws ≤ 10π)
    trust_rms: float = 0.05  # m/s: the map is trusted when its RMS residual is below this

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"CurrentMapParams.{f.name}={v!r}: give a finite number >= 0")
        for name in ("cell", "grid_step", "max_samples", "score_samples", "fit_samples", "max_strength"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"CurrentMapParams.{name}={getattr(self, name)!r}: must be > 0")
        if not 0 < self.accept_gain < 1:
            raise ConfigError(f"CurrentMapParams.accept_gain={self.accept_gain!r}: give a share in (0, 1)")


@numba.njit(cache=True)
def _score_candidates(
    cand: np.ndarray, pts: np.ndarray, res: np.ndarray, core_sq: float, out: np.ndarray
) -> None:
    """out[c] = the residual energy one singularity at cand[c] removes (uniform part projected out)."""
    n = pts.shape[0]
    for c in range(cand.shape[0]):
        sr = 0.0
        si = 0.0
        mr = 0.0
        mi = 0.0
        nb = 0.0
        for j in range(n):
            dx = pts[j, 0] - cand[c, 0]
            dy = pts[j, 1] - cand[c, 1]
            q = 1.0 / max(dx * dx + dy * dy, core_sq)
            br = dx * q  # b = conj(d) / max(|d|², core²)
            bi = -dy * q
            # conj(b) * r
            sr += br * res[j, 0] + bi * res[j, 1]
            si += br * res[j, 1] - bi * res[j, 0]
            mr += br
            mi += bi
            nb += br * br + bi * bi
        nb -= (mr * mr + mi * mi) / n
        out[c] = (sr * sr + si * si) / nb if nb > 1e-12 else 0.0


@numba.njit(cache=True)
def _lm_system(
    pts: np.ndarray, w: np.ndarray, theta: np.ndarray, core_sq: float, jtj: np.ndarray, jtr: np.ndarray
) -> float:
    """Normal equations of the model at ``theta`` = [Re U, Im U, (Re c, Im c, x, y) per singularity];
    returns the residual's sum of squares. ``w`` (N, 2): (Re, Im) of the conjugate velocities."""
    n = pts.shape[0]
    P = theta.shape[0]
    K = (P - 2) // 4
    jr = np.empty(P)
    ji = np.empty(P)
    jtj[:] = 0.0
    jtr[:] = 0.0
    ss = 0.0
    for j in range(n):
        mr = theta[0]
        mi = theta[1]
        jr[0] = 1.0
        ji[0] = 0.0
        jr[1] = 0.0
        ji[1] = 1.0
        for k in range(K):
            o = 2 + 4 * k
            cr = theta[o]
            ci = theta[o + 1]
            dx = pts[j, 0] - theta[o + 2]
            dy = pts[j, 1] - theta[o + 3]
            r2 = dx * dx + dy * dy
            if r2 > core_sq:
                q = 1.0 / r2
                br = dx * q
                bi = -dy * q
                # db/dx_k = 1 / d² = b², db/dy_k = i b²
                b2r = br * br - bi * bi
                b2i = 2.0 * br * bi
                dxr = b2r
                dxi = b2i
                dyr = -b2i
                dyi = b2r
            else:
                br = dx / core_sq
                bi = -dy / core_sq
                dxr = -1.0 / core_sq
                dxi = 0.0
                dyr = 0.0
                dyi = 1.0 / core_sq
            mr += cr * br - ci * bi
            mi += cr * bi + ci * br
            jr[o] = br
            ji[o] = bi
            jr[o + 1] = -bi
            ji[o + 1] = br
            # c * db/dx_k, c * db/dy_k
            jr[o + 2] = cr * dxr - ci * dxi
            ji[o + 2] = cr * dxi + ci * dxr
            jr[o + 3] = cr * dyr - ci * dyi
            ji[o + 3] = cr * dyi + ci * dyr
        rr = w[j, 0] - mr
        ri = w[j, 1] - mi
        ss += rr * rr + ri * ri
        for a in range(P):
            jtr[a] += jr[a] * rr + ji[a] * ri
            for b in range(a, P):
                jtj[a, b] += jr[a] * jr[b] + ji[a] * ji[b]
    for a in range(P):
        for b in range(a):
            jtj[a, b] = jtj[b, a]
    return ss


@numba.njit(cache=True)
def _model(pts: np.ndarray, theta: np.ndarray, core_sq: float, out: np.ndarray) -> None:
    """(Re, Im) of the model's conjugate velocity at ``pts`` into ``out`` (N, 2)."""
    K = (theta.shape[0] - 2) // 4
    for j in range(pts.shape[0]):
        mr = theta[0]
        mi = theta[1]
        for k in range(K):
            o = 2 + 4 * k
            dx = pts[j, 0] - theta[o + 2]
            dy = pts[j, 1] - theta[o + 3]
            q = 1.0 / max(dx * dx + dy * dy, core_sq)
            br = dx * q
            bi = -dy * q
            mr += theta[o] * br - theta[o + 1] * bi
            mi += theta[o] * bi + theta[o + 1] * br
        out[j, 0] = mr
        out[j, 1] = mi


@numba.njit(cache=True)
def _any_within(q: np.ndarray, pts: np.ndarray, r_sq: float, out: np.ndarray) -> None:
    """out[j] = whether some row of ``pts`` (N, 2) lies within sqrt(r_sq) of q[j] (the same squared
    distances as NumPy's, compared alike; each query stops at its first sample near enough)."""
    for j in range(q.shape[0]):
        hit = False
        for k in range(pts.shape[0]):
            dx = q[j, 0] - pts[k, 0]
            dy = q[j, 1] - pts[k, 1]
            if dx * dx + dy * dy <= r_sq:
                hit = True
                break
        out[j] = hit


class CurrentMap:
    """One episode's map of the current (module docstring); :meth:`reset` per episode."""

    def __init__(self, cfg: EnvConfig, params: CurrentMapParams | None = None) -> None:
        self.p = params or CurrentMapParams()
        self.cfg = cfg
        self.core_sq = float(cfg.flow.core_radius) ** 2
        G, ext = cfg.sensors.flow_grid, cfg.sensors.flow_extent
        cells = (np.arange(G) + 0.5) * ext / G - 0.5 * ext
        self._cells = np.stack(np.meshgrid(cells, cells, indexing="ij"), axis=-1).reshape(-1, 2)  # USV frame
        half = cfg.world.arena_half + 1.0
        ax = np.arange(-half, half + 1e-9, self.p.grid_step)
        self._cand = np.stack(np.meshgrid(ax, ax, indexing="ij"), axis=-1).reshape(-1, 2)
        cap = int(self.p.max_samples)
        self._pts = np.zeros((cap, 2))
        self._w = np.zeros((cap, 2))  # (u, -v): the conjugate velocity's (Re, Im)
        self._jtj_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.reset()

    # -- state ----------------------------------------------------------------------------------
    def reset(self) -> None:
        self.n = 0
        self._cells_taken = CellSet(self.p.cell, self._pts.shape[0])
        self.theta = np.zeros(2)
        self.rms = math.inf  # RMS residual (m/s) of the fit on the kept samples
        self.lam = 1e-3
        self.rejected = 0  # samples dropped as NaN / out of range
        self.steps = 0
        self._stall = 0  # steps to wait before the next discovery after a failed one
        self._last = np.zeros(2)

    @property
    def dropped(self) -> int:
        """Samples refused once ``max_samples`` were kept."""
        return self._cells_taken.dropped

    @property
    def n_singularities(self) -> int:
        return (self.theta.shape[0] - 2) // 4

    def add_grid(self, x: float, y: float, c: float, s: float, grid: np.ndarray) -> int:
        """Add one flow grid (G, G, 2) in USV axes sensed at pose (x, y, cos θ, sin θ); returns the
        samples kept. NaN or out-of-range values are dropped and counted in ``rejected``."""
        pose = np.array([x, y, c, s], np.float64)
        g = np.asarray(grid, np.float64).reshape(-1, 2)
        if not np.isfinite(pose).all() or g.shape[0] != self._cells.shape[0]:
            self.rejected += g.shape[0]
            return 0
        nrm = math.hypot(c, s)
        if not nrm > 0:
            self.rejected += g.shape[0]
            return 0
        c, s = c / nrm, s / nrm
        rot = np.array([[c, -s], [s, c]])
        pts = np.array([x, y]) + self._cells @ rot.T
        vec = g @ rot.T
        ok = np.isfinite(vec).all(axis=1) & (np.hypot(vec[:, 0], vec[:, 1]) <= self.p.max_speed)
        self.rejected += int((~ok).sum())
        self._last = np.array([x, y])
        added = 0
        for j in np.flatnonzero(ok):
            if not self._cells_taken.claim(pts[j, 0], pts[j, 1]):
                continue
            self._pts[self.n] = pts[j]
            self._w[self.n, 0] = vec[j, 0]
            self._w[self.n, 1] = -vec[j, 1]
            self.n += 1
            added += 1
        return added

    # -- fitting --------------------------------------------------------------------------------
    def _residual(self, theta: np.ndarray, idx: np.ndarray | slice | None = None) -> np.ndarray:
        sel = slice(0, self.n) if idx is None else idx
        pts = np.ascontiguousarray(self._pts[: self.n][sel])
        out = np.empty_like(pts)
        _model(pts, theta, self.core_sq, out)
        return self._w[: self.n][sel] - out

    def _subset(self, cap: int) -> np.ndarray | slice:
        """A strided subset of at most ``cap`` samples, its offset turning with the step."""
        stride = -(-self.n // cap)
        if stride <= 1:
            return slice(0, self.n)
        return np.arange(self.steps % stride, self.n, stride)

    def _linear_strengths(self, centres: np.ndarray, idx: np.ndarray | slice | None = None) -> np.ndarray:
        """theta with the least-squares U and c_k for these centres (K, 2)."""
        sel = slice(0, self.n) if idx is None else idx
        pts = self._pts[: self.n][sel]
        z = pts[:, 0] + 1j * pts[:, 1]
        f = self._w[: self.n][sel, 0] + 1j * self._w[: self.n][sel, 1]
        cols = [np.ones(z.shape[0], np.complex128)]
        for cx, cy in centres:
            d = z - (cx + 1j * cy)
            cols.append(np.conj(d) / np.maximum(np.abs(d) ** 2, self.core_sq))
        a = np.stack(cols, axis=1)
        sol, *_ = np.linalg.lstsq(a, f, rcond=None)
        theta = np.empty(2 + 4 * centres.shape[0])
        theta[0], theta[1] = sol[0].real, sol[0].imag
        for k, (cx, cy) in enumerate(centres):
            theta[2 + 4 * k : 6 + 4 * k] = (sol[k + 1].real, sol[k + 1].imag, cx, cy)
        return self._clip(theta)

    def _clip(self, theta: np.ndarray) -> np.ndarray:
        cmax = self.p.max_strength / (2 * math.pi)
        K = (theta.shape[0] - 2) // 4
        for k in range(K):
            o = 2 + 4 * k
            m = math.hypot(theta[o], theta[o + 1])
            if m > cmax:
                theta[o : o + 2] *= cmax / m
        return theta

    def _rms(self, theta: np.ndarray, idx: np.ndarray | slice | None = None) -> float:
        return _rms_of(self._residual(theta, idx))

    def _rms_at(self, theta: np.ndarray, pts: np.ndarray, w: np.ndarray) -> float:
        """The RMS residual of ``theta`` on samples already gathered (``pts``, ``w`` contiguous)."""
        out = np.empty_like(pts)
        _model(pts, theta, self.core_sq, out)
        return _rms_of(w - out)

    def _lm(self, iters: int) -> None:
        P = self.theta.shape[0]
        jtj = np.empty((P, P))
        jtr = np.empty(P)
        idx = self._subset(int(self.p.fit_samples))
        pts = np.ascontiguousarray(self._pts[: self.n][idx])
        w = np.ascontiguousarray(self._w[: self.n][idx])
        for _ in range(iters):
            ss = _lm_system(pts, w, self.theta, self.core_sq, jtj, jtr)
            self.rms = math.sqrt(ss / pts.shape[0])
            diag = np.diag(jtj).copy() + 1e-9
            for _try in range(4):
                a = jtj + self.lam * np.diag(diag)
                try:
                    step = np.linalg.solve(a, jtr)
                except np.linalg.LinAlgError:
                    self.lam *= 10
                    continue
                cand = self._clip(self.theta + step)
                r = self._rms_at(cand, pts, w)
                if r < self.rms:
                    self.theta = cand
                    self.rms = r
                    self.lam = max(self.lam * 0.3, 1e-7)
                    break
                self.lam = min(self.lam * 10, 1e6)

    def _discover(self) -> None:
        K = self.n_singularities
        if K >= self.p.max_singularities or self.rms < self.p.min_rms or self._stall > 0:
            self._stall = max(self._stall - 1, 0)
            return
        near = np.hypot(*(self._cand - self._last).T) <= self.p.search_radius
        cand = self._cand[near]
        for k in range(K):  # not on top of a centre already fitted
            o = 2 + 4 * k
            cand = cand[
                np.hypot(cand[:, 0] - self.theta[o + 2], cand[:, 1] - self.theta[o + 3]) > self.p.grid_step
            ]
        if cand.shape[0] == 0:
            return
        idx = self._subset(int(self.p.score_samples))
        res = self._residual(self.theta, idx)
        rms_now = _rms_of(res)
        res -= res.mean(axis=0)
        score = np.empty(cand.shape[0])
        _score_candidates(
            cand, np.ascontiguousarray(self._pts[idx]), np.ascontiguousarray(res), self.core_sq, score
        )
        best = cand[int(np.argmax(score))]
        centres = np.array([self.theta[4 + 4 * k : 6 + 4 * k] for k in range(K)] + [best]).reshape(-1, 2)
        trial = self._linear_strengths(centres, self._subset(int(self.p.fit_samples)))
        r = self._rms(trial, idx)
        if r < self.p.accept_gain * rms_now:
            self.theta = trial
            self.rms = r
            self.lam = 1e-3
        else:
            self._stall = 4  # the data do not ask for another one yet

    def update(self) -> None:
        """One step's bounded refit: a discovery trial and ``lm_iters`` LM iterations."""
        self.steps += 1
        if self.n == 0:
            return
        if self.n_singularities == 0 and not math.isfinite(self.rms):
            self.theta = self._linear_strengths(np.zeros((0, 2)), self._subset(int(self.p.fit_samples)))
            self.rms = self._rms(self.theta, self._subset(int(self.p.fit_samples)))
        self._lm(int(self.p.lm_iters))
        self._discover()

    def observe(self, x: float, y: float, c: float, s: float, grid: np.ndarray) -> None:
        """:meth:`add_grid` then :meth:`update`: what a controller calls once per step."""
        self.add_grid(x, y, c, s, grid)
        self.update()

    # -- answers --------------------------------------------------------------------------------
    def field(self) -> MapField:
        """The fitted field as the kernels take it: (uniform, vortex centres, Γ, source centres, Λ)."""
        th = self.theta
        K = self.n_singularities
        cen = np.array([th[4 + 4 * k : 6 + 4 * k] for k in range(K)]).reshape(K, 2)
        cre = np.array([th[2 + 4 * k] for k in range(K)])
        cim = np.array([th[3 + 4 * k] for k in range(K)])
        uniform = np.array([th[0], -th[1]])
        return uniform, cen.copy(), -2 * math.pi * cim, cen.copy(), 2 * math.pi * cre

    @property
    def trusted(self) -> bool:
        """Whether the fit explains the samples kept (RMS residual below ``trust_rms``)."""
        return self.n > 0 and self.rms < self.p.trust_rms

    def supported(self, points: np.ndarray) -> np.ndarray:
        """Whether a sample lies within ``support_radius`` of each point (..., 2)."""
        q = np.asarray(points, np.float64)
        flat = q.reshape(-1, 2)
        if self.n == 0:
            return np.zeros(flat.shape[0], np.bool_).reshape(q.shape[:-1])
        out = np.empty(flat.shape[0], np.bool_)
        _any_within(np.ascontiguousarray(flat), self._pts[: self.n], float(self.p.support_radius) ** 2, out)
        return out.reshape(q.shape[:-1])

    def query(self, points: np.ndarray) -> np.ndarray:
        """The mapped current (m/s, world frame) at ``points`` (..., 2)."""
        q = np.asarray(points, np.float64)
        flat = np.ascontiguousarray(q.reshape(-1, 2))
        out = np.empty_like(flat)
        _model(flat, self.theta, self.core_sq, out)
        out[:, 1] = -out[:, 1]
        return out.reshape(q.shape)
