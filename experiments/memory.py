"""Remember and predict: what the maps of the water and the traffic forecasts are worth.

    python experiments/memory.py current  [--sets val-1 val-2] [--episodes 100]
    python experiments/memory.py static   [--episodes 100]
    python experiments/memory.py forecast [--episodes 100]
    python experiments/memory.py ceiling  [--episodes 500]
    python experiments/memory.py label-spread [--episodes 100]

Research code kept outside the package; its results go to ``results/memory/``. On the
validation sets only (docs/spec.md §7: choices are made there).

- ``current``: today's MPC drives; at every step its plan's next 15 s (the plan's actions rolled in
  the true current) is where the current matters. The RMSE (m/s) there of today's model (a uniform
  stream plus one vortex-source fitted to the latest flow grid, the grid where that fit is poor)
  and of :class:`marineformer.mapping.current.CurrentMap` (every grid of the episode so far), by
  step of the episode; a figure of that error against steps seen and one scene's true field
  beside its map after 20 / 100 / 300 steps.
- ``static``: the static map against the truth, by steps seen.
- ``forecast``: ADE / FDE of the traffic forecasts at 2, 5 and 15 s.
- ``ceiling``: the MPC told the truth of the current, the static obstacles within 5 m and the
  tracked obstacles' future, one at a time and together (:class:`TruthMPC`).
- ``label-spread``: what part of the MPC teacher's labels no student can fit. The MPC (MPCParams'
  defaults, seed 0) drives; a second one with seed 1 is fed the same observations and told the
  same applied actions, so the two differ only in their noise draws, which a student never sees
  (:class:`ShadowMPC`). Half the mean squared difference of their actions (summed over the two
  action dimensions, the fit's loss) is the loss floor of a student that predicts their mean.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numba
import numpy as np

from marineformer.baselines.mpc import MPC_BEFORE_MAPS, MPCParams, MPCPolicy, fit_singularity
from marineformer.baselines.oracle import obstacle_trajectories
from marineformer.config import EnvConfig, env_config_for
from marineformer.evaluation.episodes import run_episodes, summarise
from marineformer.mapping.current import CurrentMap
from marineformer.mapping.forecaster import load_forecaster
from marineformer.mapping.statics import StaticMap
from marineformer.mapping.tracks import TrackTable, forecast_cv, forecast_orca
from marineformer.sim.flow import flow_at
from marineformer.sim.scenes import Scene, fixed_scene
from marineformer.sim.vector_env import MarineNavVectorEnv
from marineformer.sim.world import WorldParams, flow_from_grid, usv_move, world_params

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "results" / "memory"
# "today" in this study: the MPC before its maps (the maps became MPCParams' defaults after it)
TODAY = MPCParams(**MPC_BEFORE_MAPS)


# -- the MPC told the truth (the ceiling; analysis only) --------------------------------------------
class TruthMPC(MPCPolicy):
    """Today's MPC with pieces of its model replaced by the scene's truth: ``current`` (the whole
    field), ``static`` (the true discs whose surface is within the sonar's range, in place of the
    sonar discs) and ``traffic`` (the tracked obstacles' recorded future, in place of constant
    velocity). ``on_start`` is :func:`run_episodes`' hook."""

    def __init__(
        self,
        cfg: EnvConfig,
        num_envs: int,
        scenes: dict[int, Scene],
        truth: set[str],
        params: MPCParams | None = None,
    ) -> None:
        super().__init__(cfg, num_envs, params or TODAY)
        self.scenes = scenes
        self.truth = truth
        self._scene: list[Scene | None] = [None] * num_envs
        self._traj: list[np.ndarray | None] = [None] * num_envs

    def on_start(self, env: MarineNavVectorEnv, slot: int, index: int) -> None:
        sc = self.scenes[index]
        self._scene[slot] = sc
        self._traj[slot] = obstacle_trajectories(self.cfg, sc) if "traffic" in self.truth else None

    def current_model(self, obs, i, x, y, rot, grid, gpose):  # type: ignore[no-untyped-def]
        sc = self._scene[i]
        if "current" not in self.truth or sc is None:
            return super().current_model(obs, i, x, y, rot, grid, gpose)
        self._reach[i] = self.known_r
        return (sc.flow_uniform, sc.vort_pos, sc.vort_str, sc.src_pos, sc.src_str), self._no_grid

    def static_model(self, obs, i, x, y):  # type: ignore[no-untyped-def]
        sc = self._scene[i]
        if "static" not in self.truth or sc is None:
            return super().static_model(obs, i, x, y)
        d = np.hypot(sc.so_pos[:, 0] - x, sc.so_pos[:, 1] - y) - sc.so_radius
        keep = d <= self.cfg.sensors.sonar_range
        return np.ascontiguousarray(sc.so_pos[keep]), np.ascontiguousarray(sc.so_radius[keep])

    def forecast(self, obs, i, pos, vel):  # type: ignore[no-untyped-def]
        traj = self._traj[i]
        if traj is None:
            return super().forecast(obs, i, pos, vel)
        t = int(self._t[i])
        now = traj[min(t, traj.shape[0] - 1)]
        H = self.p.horizon
        rows = np.minimum(np.arange(t, t + H + 1), traj.shape[0] - 1)
        out = np.empty((H + 1, pos.shape[0], 2))
        for m in range(pos.shape[0]):
            j = int(np.argmin(np.hypot(*(now - pos[m]).T)))
            out[:, m] = traj[rows, j]
        return out


class LocalTruthMPC(TruthMPC):
    """The true current within ``radius`` of the USV, beyond it the current at the nearest point of
    that disc: how much of the current's ceiling lies near the USV, where a map can know it."""

    def __init__(self, *args: Any, radius: float, **kw: Any) -> None:
        super().__init__(*args, **kw)
        self.known_r = radius


def local_current(
    sets: list[str], episodes: int, radii: tuple[float, ...] = (2.5, 5.0, 10.0)
) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in sets:
        cfg = env_config_for(name)
        scenes = {k: fixed_scene(name, k, cfg) for k in range(episodes)}
        out[name] = {}
        for r in radii:
            pol = LocalTruthMPC(cfg, min(64, episodes), scenes, {"current"}, radius=r)
            res = run_episodes(
                pol, cfg, [scenes[k] for k in range(episodes)], num_envs=64, on_start=pol.on_start
            )
            out[name][f"true current within {r:g} m"] = {"summary": summarise(res), "episodes": res}
            print(
                name,
                f"true current within {r:g} m: SR {100 * summarise(res)['success_rate']:.1f} %",
                flush=True,
            )
    return out


def ceiling(sets: list[str], episodes: int, num_envs: int = 64) -> dict[str, Any]:
    rows = {
        "today": set(),
        "current": {"current"},
        "traffic": {"traffic"},
        "static": {"static"},
        "current+traffic": {"current", "traffic"},
        "all three": {"current", "traffic", "static"},
    }
    out: dict[str, Any] = {}
    for name in sets:
        cfg = env_config_for(name)
        scenes = {k: fixed_scene(name, k, cfg) for k in range(episodes)}
        out[name] = {}
        for row, truth in rows.items():
            pol = TruthMPC(cfg, min(num_envs, episodes), scenes, truth)
            res = run_episodes(
                pol, cfg, [scenes[k] for k in range(episodes)], num_envs=num_envs, on_start=pol.on_start
            )
            out[name][row] = {"summary": summarise(res), "episodes": res}
            s = out[name][row]["summary"]
            print(
                f"{name} {row:16s} SR {100 * s['success_rate']:.1f} %  static {100 * s['collision_static_rate']:.1f}"
                f"  dynamic {100 * s['collision_dynamic_rate']:.1f}  timeout {100 * s['timeout_rate']:.1f}",
                flush=True,
            )
    return out


# -- logs of today's MPC driving --------------------------------------------------------------------
class LoggingMPC(MPCPolicy):
    """Today's MPC that keeps, per slot, every observation and plan of the episode it drives."""

    def __init__(self, cfg: EnvConfig, num_envs: int) -> None:
        super().__init__(cfg, num_envs, TODAY)
        self.logs: dict[int, dict[str, list]] = {}
        self.slot_index = [-1] * num_envs

    def on_start(self, env: MarineNavVectorEnv, slot: int, index: int) -> None:
        self.slot_index[slot] = index
        self.logs[index] = {"ego": [], "cf": [], "so": [], "ao": [], "ao_mask": [], "plan": []}

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        out = super().act(obs)
        for i, k in enumerate(self.slot_index):
            if k < 0:
                continue
            log = self.logs[k]
            for key in ("ego", "cf", "so", "ao", "ao_mask"):
                log[key].append(np.array(obs[key][i]))
            log["plan"].append(self._plans[i].copy())
        return out


class ShadowMPC(MPCPolicy):
    """The default MPC (seed 0) that drives, with a second (seed 1) labelling the same steps."""

    def __init__(self, cfg: EnvConfig, num_envs: int) -> None:
        super().__init__(cfg, num_envs, MPCParams(seed=0))
        self.other = MPCPolicy(cfg, num_envs, MPCParams(seed=1))
        self.slot_index = [-1] * num_envs
        self.sq: dict[int, list[float]] = {}

    def on_start(self, env: MarineNavVectorEnv, slot: int, index: int) -> None:
        self.slot_index[slot] = index
        self.sq[index] = []

    def reset(self, env_mask: np.ndarray) -> None:
        super().reset(env_mask)
        self.other.reset(env_mask)

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        out = super().act(obs)
        o = self.other
        o.remember(obs)
        for i, k in enumerate(self.slot_index):
            b = o.plan(obs, i)
            o.applied(i, out[i])  # the step that happened: the driver's action
            if k >= 0:
                self.sq[k].append(float(np.square(np.asarray(b, np.float64) - out[i]).sum()))
        o.step_done()
        return out


def label_spread(sets: list[str], episodes: int, num_envs: int = 32) -> dict[str, Any]:
    res: dict[str, Any] = {}
    for name in sets:
        cfg = env_config_for(name)
        scenes = [fixed_scene(name, k, cfg) for k in range(episodes)]
        pol = ShadowMPC(cfg, min(num_envs, episodes))
        runs = run_episodes(pol, cfg, scenes, num_envs=num_envs, on_start=pol.on_start)
        sq = np.concatenate([np.asarray(pol.sq[r["index"]][: r["steps"]]) for r in runs])
        res[name] = {
            "episodes": episodes,
            "steps": int(sq.size),
            "success_rate": summarise(runs)["success_rate"],
            "mean_sq_difference": float(sq.mean()),
            "loss_floor": float(sq.mean() / 2),
            "steps_that_differ": float(np.mean(sq > 1e-6)),
        }
        print(f"{name}: {sq.size} steps, half the mean squared difference of two seeds' labels "
              f"{sq.mean() / 2:.6f} ({np.mean(sq > 1e-6):.1%} of steps differ)")  # fmt: skip
    return res


def drive_logs(
    name: str, episodes: int, num_envs: int = 32
) -> tuple[EnvConfig, list[Scene], dict[int, dict]]:
    cfg = env_config_for(name)
    scenes = [fixed_scene(name, k, cfg) for k in range(episodes)]
    pol = LoggingMPC(cfg, min(num_envs, episodes))
    res = run_episodes(pol, cfg, scenes, num_envs=num_envs, on_start=pol.on_start)
    logs = {}
    for r in res:
        k = r["index"]
        logs[k] = {key: np.asarray(v[: r["steps"]]) for key, v in pol.logs[k].items()} | {
            "outcome": r["outcome"]
        }
    return cfg, scenes, logs


@numba.njit(cache=False)
def _roll(
    wp: WorldParams,
    x: float,
    y: float,
    th: float,
    v: float,
    plan: np.ndarray,
    fu: np.ndarray,
    vp: np.ndarray,
    vs: np.ndarray,
    sp: np.ndarray,
    ss: np.ndarray,
    out: np.ndarray,
) -> None:
    grid = np.empty((0, 0, 2))
    gpose = np.zeros(4)
    for k in range(plan.shape[0]):
        x, y, th, v, _, _ = usv_move(
            wp, x, y, th, v, plan[k, 0], plan[k, 1], fu, vp, vs, sp, ss, 0.0, 0.0, -1.0, grid, gpose
        )
        out[k, 0] = x
        out[k, 1] = y


@numba.njit(cache=False)
def _grid_at(points: np.ndarray, grid: np.ndarray, gpose: np.ndarray, extent: float, out: np.ndarray) -> None:
    for j in range(points.shape[0]):
        u, w = flow_from_grid(points[j, 0], points[j, 1], grid, gpose, extent)
        out[j, 0] = u
        out[j, 1] = w


def _today(
    cfg: EnvConfig, ego: np.ndarray, cf: np.ndarray, points: np.ndarray, tol: float = 0.5
) -> np.ndarray:
    """Today's MPC model of the current at ``points``: the one-singularity fit, else the grid."""
    x, y = float(ego[0]), float(ego[1])
    c, s = float(ego[7]), float(ego[8])
    n = math.hypot(c, s)
    c, s = c / n, s / n
    rot = np.array([[c, -s], [s, c]])
    G, ext = cfg.sensors.flow_grid, cfg.sensors.flow_extent
    cells = (np.arange(G) + 0.5) * ext / G - 0.5 * ext
    local = np.stack(np.meshgrid(cells, cells, indexing="ij"), axis=-1).reshape(-1, 2)
    grid = np.asarray(cf, np.float64) @ rot.T
    uni, z0, gam, lam, ratio = fit_singularity(np.array([x, y]) + local @ rot.T, grid.reshape(-1, 2))
    if ratio < tol and np.isfinite([*uni, *z0, gam, lam]).all():
        return flow_at(
            points, uni, z0[None], np.array([gam]), z0[None], np.array([lam]), cfg.flow.core_radius
        )
    out = np.empty_like(points)
    _grid_at(np.ascontiguousarray(points), np.ascontiguousarray(grid), np.array([x, y, c, s]), ext, out)
    return out


def current(sets: list[str], episodes: int, fig: bool = True) -> dict[str, Any]:
    """RMSE of the current along the plan's next 15 s, by step of the episode (module docstring)."""
    import time

    bins = [0, 10, 20, 40, 80, 160, 320, 441]
    out: dict[str, Any] = {"bins": bins}
    for name in sets:
        cfg, scenes, logs = drive_logs(name, episodes)
        wp = world_params(cfg)
        sq = {m: np.zeros(len(bins) - 1) for m in ("today", "map", "map+fallback")}
        cnt = np.zeros(len(bins) - 1)
        ahead = [0, 8, 20, 60]  # plan steps: the next 2 s, 2-5 s, 5-15 s
        sq_ahead = {m: np.zeros(len(ahead) - 1) for m in sq}
        cnt_ahead = np.zeros(len(ahead) - 1)
        per_step_ms: list[float] = []
        for k, log in logs.items():
            sc = scenes[k]
            cm = CurrentMap(cfg)
            pts = np.empty((log["plan"].shape[1], 2))
            for t in range(log["ego"].shape[0]):
                e = log["ego"][t].astype(np.float64)
                t0 = time.perf_counter()
                cm.observe(e[0], e[1], e[7], e[8], log["cf"][t])
                per_step_ms.append(1e3 * (time.perf_counter() - t0))
                th = math.atan2(e[8], e[7])
                _roll(
                    wp,
                    e[0],
                    e[1],
                    th,
                    e[6],
                    log["plan"][t],
                    sc.flow_uniform,
                    sc.vort_pos,
                    sc.vort_str,
                    sc.src_pos,
                    sc.src_str,
                    pts,
                )
                true = flow_at(
                    pts,
                    sc.flow_uniform,
                    sc.vort_pos,
                    sc.vort_str,
                    sc.src_pos,
                    sc.src_str,
                    cfg.flow.core_radius,
                )
                today = _today(cfg, e, log["cf"][t], pts)
                mapped = cm.query(pts)
                fb = np.where(cm.supported(pts)[:, None] & cm.trusted, mapped, today)
                b = int(np.searchsorted(bins, t, side="right") - 1)
                cnt[b] += pts.shape[0]
                for m, est in (("today", today), ("map", mapped), ("map+fallback", fb)):
                    e2 = ((est - true) ** 2).sum(1)
                    sq[m][b] += e2.sum()
                    for a in range(len(ahead) - 1):
                        sq_ahead[m][a] += e2[ahead[a] : ahead[a + 1]].sum()
                for a in range(len(ahead) - 1):
                    cnt_ahead[a] += min(ahead[a + 1], pts.shape[0]) - ahead[a]
        out[name] = {
            m: [math.sqrt(v / c) if c else None for v, c in zip(sq[m], cnt, strict=True)] for m in sq
        }
        out[name]["points"] = cnt.tolist()
        out[name]["by_plan_step"] = {"bins": ahead} | {
            m: [math.sqrt(v / c) for v, c in zip(sq_ahead[m], cnt_ahead, strict=True)] for m in sq
        }
        out[name]["all"] = {m: math.sqrt(sq[m].sum() / cnt.sum()) for m in sq}
        out[name]["update_ms"] = {
            "p50": float(np.percentile(per_step_ms, 50)),
            "p99": float(np.percentile(per_step_ms, 99)),
        }
        long = [k for k, log in logs.items() if log["ego"].shape[0] >= 300]
        out[name]["long_episode"] = long[0] if long else None
        if fig and long:
            _map_figure(cfg, scenes[long[0]], logs[long[0]], OUT / f"current-map-{name}.png", name, long[0])
        print(name, json.dumps(out[name]["all"]), out[name]["update_ms"], flush=True)
        for m in sq:
            print(
                f"  {m:14s}",
                " ".join("-" if v is None else f"{v:.3f}" for v in out[name][m]),
                "| ahead 0-2 s, 2-5 s, 5-15 s:",
                " ".join(f"{v:.3f}" for v in out[name]["by_plan_step"][m]),
                flush=True,
            )
    return out


def _map_figure(cfg: EnvConfig, sc: Scene, log: dict, path: Path, name: str, k: int) -> None:
    """The scene's true current beside its map after 20, 100 and 300 steps (speed colour, streamlines)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lim = cfg.world.arena_half + 2
    ax_ = np.linspace(-lim, lim, 120)
    X, Y = np.meshgrid(ax_, ax_)
    pts = np.stack([X, Y], -1).reshape(-1, 2)
    cm = CurrentMap(cfg)
    fields = {
        "true field": flow_at(
            pts, sc.flow_uniform, sc.vort_pos, sc.vort_str, sc.src_pos, sc.src_str, cfg.flow.core_radius
        )
    }
    seen = {}
    for t in range(300):
        e = log["ego"][t].astype(np.float64)
        cm.observe(e[0], e[1], e[7], e[8], log["cf"][t])
        if t + 1 in (20, 100, 300):
            fields[f"map after {t + 1} steps"] = cm.query(pts)
            seen[f"map after {t + 1} steps"] = (log["ego"][: t + 1, 0:2].copy(), cm.n_singularities)
    fig, axes = plt.subplots(1, 4, figsize=(20, 5.4), constrained_layout=True)
    for ax, (title, f) in zip(axes, fields.items(), strict=True):
        U, V = f[:, 0].reshape(X.shape), f[:, 1].reshape(X.shape)
        sp = np.hypot(U, V)
        im = ax.pcolormesh(X, Y, np.minimum(sp, 3.0), cmap="viridis", vmin=0, vmax=3.0, shading="auto")
        ax.streamplot(ax_, ax_, U, V, color="w", density=1.1, linewidth=0.5, arrowsize=0.6)
        ax.plot(*sc.vort_pos.T, "o", mfc="none", mec="tab:red", ms=9, label="true vortices")
        ax.plot(*sc.src_pos.T, "s", mfc="none", mec="tab:orange", ms=9, label="true sources / sinks")
        if title in seen:
            path_xy, ns = seen[title]
            ax.plot(*path_xy.T, "-", color="k", lw=2.5)
            ax.plot(*path_xy.T, "-", color="w", lw=1)
            title += f" ({ns} singularities)"
        ax.set_title(title)
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_aspect("equal")
    axes[0].legend(loc="lower left", fontsize=7)
    fig.colorbar(im, ax=axes, shrink=0.8, label="speed (m/s)")
    fig.suptitle(f"{name} episode {k}: the current and its map from the USV's flow grids (path in white)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _error_figure(res: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bins = res["bins"]
    mid = [0.5 * (a + b) for a, b in zip(bins[:-1], bins[1:], strict=True)]
    fig, ax = plt.subplots(figsize=(7, 4.2), constrained_layout=True)
    for name, ls in (("val-1", "-"), ("val-2", "--")):
        if name not in res:
            continue
        for m, colour in (("today", "tab:grey"), ("map", "tab:blue")):
            ys = res[name][m]
            ax.plot(
                mid,
                ys,
                ls,
                marker="o",
                color=colour,
                label=f"{name}: {'one-singularity fit (today)' if m == 'today' else 'current map'}",
            )
    ax.set_xscale("log")
    ax.set_xlabel("steps seen in the episode")
    ax.set_ylabel("RMSE along the plan's next 15 s (m/s)")
    ax.set_title("The current along the MPC's plan: its map against today's fit", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _world_tracks(
    cfg: EnvConfig, ego: np.ndarray, ao: np.ndarray, mask: np.ndarray
) -> tuple[np.ndarray, ...]:
    """The tracked obstacles of one observation in the world frame: positions, velocities, radii."""
    x, y = float(ego[0]), float(ego[1])
    c, s = float(ego[7]), float(ego[8])
    n = math.hypot(c, s)
    rot = np.array([[c / n, -s / n], [s / n, c / n]])
    a = np.asarray(ao, np.float64)[np.asarray(mask) > 0.5]
    return np.array([x, y]) + a[:, 0:2] @ rot.T, a[:, 2:4] @ rot.T, a[:, -1]


def static(sets: list[str], episodes: int) -> dict[str, Any]:
    """The static map against the truth by steps seen: recall of the obstacles within 5 m, precision
    of the map's discs; today's 8-step sonar discs beside it."""
    bins = [0, 10, 20, 40, 80, 160, 320, 441]
    out: dict[str, Any] = {"bins": bins}
    for name in sets:
        cfg, scenes, logs = drive_logs(name, episodes)
        acc = {
            m: {
                "held": np.zeros(len(bins) - 1),
                "near": np.zeros(len(bins) - 1),
                "real": np.zeros(len(bins) - 1),
                "discs": np.zeros(len(bins) - 1),
            }
            for m in ("today", "map")
        }
        for k, log in logs.items():
            sc = scenes[k]
            sm = StaticMap(cfg)
            today = MPCPolicy(cfg, 1, TODAY)
            for t in range(log["ego"].shape[0]):
                e = log["ego"][t].astype(np.float64)
                sm.observe(e[0], e[1], e[7], e[8], log["so"][t])
                ob = {key: log[key][t][None] for key in ("ego", "so", "ao", "ao_mask", "cf")}
                today.remember(ob)
                b = int(np.searchsorted(bins, t, side="right") - 1)
                near = (
                    np.hypot(sc.so_pos[:, 0] - e[0], sc.so_pos[:, 1] - e[1]) - sc.so_radius
                    <= cfg.sensors.sonar_range
                )
                for m, (cen, _rad) in (("map", sm.discs()), ("today", today.static_model(ob, 0, e[0], e[1]))):
                    if cen.shape[0]:
                        d = np.hypot(
                            cen[:, None, 0] - sc.so_pos[None, :, 0], cen[:, None, 1] - sc.so_pos[None, :, 1]
                        )
                        inside = d <= sc.so_radius[None] + 0.1  # (discs, obstacles)
                    else:
                        inside = np.zeros((0, sc.so_pos.shape[0]), np.bool_)
                    acc[m]["near"][b] += near.sum()
                    acc[m]["held"][b] += (inside.any(0) & near).sum()
                    acc[m]["discs"][b] += inside.shape[0]
                    acc[m]["real"][b] += inside.any(1).sum()
                today.step_done()
        out[name] = {
            m: {
                "recall": (a["held"] / np.maximum(a["near"], 1)).tolist(),
                "precision": (a["real"] / np.maximum(a["discs"], 1)).tolist(),
                "recall_all": float(a["held"].sum() / max(a["near"].sum(), 1)),
                "precision_all": float(a["real"].sum() / max(a["discs"].sum(), 1)),
            }
            for m, a in acc.items()
        }
        for m in acc:
            r = out[name][m]
            print(
                f"{name} {m:6s} recall {r['recall_all']:.3f} precision {r['precision_all']:.3f} | recall by bin",
                " ".join(f"{v:.2f}" for v in r["recall"]),
                flush=True,
            )
    return out


HORIZONS_S = (2.0, 5.0, 15.0)


def forecast(sets: list[str], episodes: int, methods: tuple[str, ...] = ("cv", "orca")) -> dict[str, Any]:
    """ADE / FDE (m) at 2, 5 and 15 s of each forecast of the tracked obstacles."""
    out: dict[str, Any] = {"horizons_s": list(HORIZONS_S)}
    for name in sets:
        cfg, scenes, logs = drive_logs(name, episodes)
        dt = cfg.world.dt
        hs = [int(round(h / dt)) for h in HORIZONS_S]
        H = max(hs)
        err = {m: {h: [] for h in hs} for m in methods}
        for k, log in logs.items():
            sc = scenes[k]
            truth = obstacle_trajectories(cfg, sc)
            fc = Forecaster(cfg, methods)
            for t in range(log["ego"].shape[0]):
                e = log["ego"][t].astype(np.float64)
                pos, vel, rad = _world_tracks(cfg, e, log["ao"][t], log["ao_mask"][t])
                preds = fc.step(t, e, log["so"][t], pos, vel, rad, H)
                if pos.shape[0] == 0 or t + 1 > truth.shape[0] - 1:
                    continue
                j = np.argmin(
                    np.hypot(truth[t][None, :, 0] - pos[:, None, 0], truth[t][None, :, 1] - pos[:, None, 1]),
                    1,
                )
                for h in hs:
                    if t + h > truth.shape[0] - 1:
                        continue
                    fut = truth[t + 1 : t + h + 1][:, j]  # (h, n, 2)
                    for m in methods:
                        d = np.hypot(*(preds[m][1 : h + 1] - fut).transpose(2, 0, 1))  # (h, n)
                        err[m][h].append(np.stack([d.mean(0), d[-1]], 1))
        out[name] = {}
        for m in methods:
            row = {}
            for h, hsec in zip(hs, HORIZONS_S, strict=True):
                a = np.concatenate(err[m][h]) if err[m][h] else np.zeros((0, 2))
                row[f"{hsec:g}s"] = {
                    "ade": float(a[:, 0].mean()),
                    "fde": float(a[:, 1].mean()),
                    "n": int(a.shape[0]),
                }
            out[name][m] = row
            print(
                name,
                f"{m:8s}",
                "  ".join(f"{key}: ADE {v['ade']:.2f} FDE {v['fde']:.2f}" for key, v in row.items()),
                flush=True,
            )
    return out


class Forecaster:
    """One episode's tracks, static map and forecasts, replayed from the observations."""

    learned_model: str | None = None  # the forecaster's directory (None: models/forecaster)
    _learned: Any = None

    def __init__(self, cfg: EnvConfig, methods: tuple[str, ...]) -> None:
        self.cfg = cfg
        self.methods = methods
        self.tracks = TrackTable(cfg)
        self.statics = StaticMap(cfg)
        if "learned" in methods and Forecaster._learned is None:
            Forecaster._learned = load_forecaster(Forecaster.learned_model)

    def step(
        self,
        t: int,
        ego: np.ndarray,
        so: np.ndarray,
        pos: np.ndarray,
        vel: np.ndarray,
        rad: np.ndarray,
        H: int,
    ) -> dict[str, np.ndarray]:
        self.statics.observe(ego[0], ego[1], ego[7], ego[8], so)
        ids = self.tracks.update(t, pos, vel, rad)
        out = {}
        for m in self.methods:
            if m == "cv":
                out[m] = forecast_cv(pos, vel, H, self.cfg.world.dt)
            elif m == "orca":
                tt = self.tracks
                sp = np.clip(tt.top_speed[ids], 0.0, self.cfg.obstacles.pref_speed_range[1])
                dr = tt.free_dir[ids]
                out[m] = forecast_orca(self.cfg, pos, vel, rad, sp, dr, *self.statics.discs(), H)
            elif m == "orca-now":  # at the present speed, along the present velocity
                speed = np.hypot(vel[:, 0], vel[:, 1])
                direction = vel / np.maximum(speed, 1e-9)[:, None]
                out[m] = forecast_orca(self.cfg, pos, vel, rad, speed, direction, *self.statics.discs(), H)
            elif m == "learned":
                out[m] = Forecaster._learned.forecast(
                    self.tracks, ids, pos, vel, rad, H, self.cfg.world.dt, *self.statics.discs()
                )
        return out


TABLE_ROWS = (  # (report tag, what it is, the ceiling row it is measured against)
    ("flow-map", "current map", "current"),
    ("flow-map-reach10", "current map, held beyond 10 m", "current"),
    ("static-map", "static map", "static"),
    ("forecast-orca", "ORCA forecasts", "traffic"),
    ("forecast-learned", "learned forecasts", "traffic"),
    ("flow-map+static-map+forecast-learned", "all three", "all three"),
    ("all-reach10", "all three, current held beyond 10 m", "all three"),
)


def table(sets: list[str]) -> dict[str, Any]:
    """The MPC with each piece on val against today's (paired McNemar) and its ceiling's gain recovered;
    reads results/memory/mpc-TAG-SET.json (scripts/mpc_variants.py --out), results/memory/mpc-before-maps-SET.json
    (today's: the MPC before its maps, as results/val/mpc-SET.json was) and results/memory/ceiling.json."""
    from marineformer.evaluation.episodes import paired_comparison

    ceil = json.loads((OUT / "ceiling.json").read_text())
    out: dict[str, Any] = {}
    lines = [
        "| the MPC's model | "
        + " | ".join(f"{s} SR (p vs today) | {s} share of its ceiling's gain" for s in sets)
        + " |",
        "|---|" + "---|---|" * len(sets),
    ]
    today = {s: json.loads((OUT / f"mpc-before-maps-{s}.json").read_text()) for s in sets}
    cells = ["today (the latest grid's one-singularity fit, 8-step sonar discs, constant velocity)"]
    for s in sets:
        cells += [f"{100 * today[s]['summary']['success_rate']:.1f} %", "—"]
    lines.append("| " + " | ".join(cells) + " |")
    for tag, what, ceiling_row in TABLE_ROWS:
        cells = [what]
        found = False
        for s in sets:
            path = OUT / f"mpc-{tag}-{s}.json"
            if not path.is_file():
                cells += ["not run", "—"]
                continue
            found = True
            rep = json.loads(path.read_text())
            cmp = paired_comparison(today[s], rep)
            sr, sr0 = rep["summary"]["success_rate"], today[s]["summary"]["success_rate"]
            top = ceil[s][ceiling_row]["summary"]["success_rate"]
            share = (sr - sr0) / (top - sr0) if top > sr0 else float("nan")
            out.setdefault(tag, {})[s] = {
                "success_rate": sr,
                "p": cmp["mcnemar_p"],
                "ceiling": top,
                "share": share,
            }
            cells += [
                f"{100 * sr:.1f} % (p = {cmp['mcnemar_p']:.3f})",
                f"{100 * share:.0f} % of {100 * (top - sr0):.1f} points",
            ]
        if found:
            lines.append("| " + " | ".join(cells) + " |")
    cells = ["told the truth of all three (the ceiling)"]
    for s in sets:
        cells += [f"{100 * ceil[s]['all three']['summary']['success_rate']:.1f} %", "—"]
    lines.append("| " + " | ".join(cells) + " |")
    print("\n".join(lines))
    out["markdown"] = "\n".join(lines)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "section", choices=["current", "static", "forecast", "ceiling", "local-current", "table", "label-spread"]
    )
    ap.add_argument("--sets", nargs="+", default=["val-1", "val-2"])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--out", default=None)
    ap.add_argument("--forecaster", default=None, help="forecast: the learned forecaster's directory")
    args = ap.parse_args(argv)
    if args.section == "current":
        res = current(args.sets, args.episodes)
        _error_figure(res, OUT / "current-error.png")
    elif args.section == "static":
        res = static(args.sets, args.episodes)
    elif args.section == "forecast":
        Forecaster.learned_model = args.forecaster
        res = forecast(args.sets, args.episodes, methods=("cv", "orca", "orca-now", "learned"))
    elif args.section == "table":
        res = table(args.sets)
    elif args.section == "local-current":
        res = local_current(args.sets, args.episodes)
    elif args.section == "label-spread":
        res = label_spread(args.sets, args.episodes)
    else:
        res = ceiling(args.sets, args.episodes)
    OUT.mkdir(parents=True, exist_ok=True)
    path = Path(args.out) if args.out else OUT / f"{args.section}.json"
    path.write_text(json.dumps(res, indent=1, default=float) + "\n")
    print("wrote", path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
