"""Pictures of episodes (paper Fig. 1(c, d)) and the ``marineformer plot-episode`` CLI.

:func:`record_episode` runs one test-set episode with a method and keeps the
USV and obstacle positions of every step; :func:`plot_episode` draws the flow
as streamlines coloured by speed, the static obstacles (filled circles), the
dynamic obstacles' tracks and final positions, start, goal and the USV path,
and on a collision a red X where the USV hit and what it hit;
:func:`animate_episode` writes the same scene as a GIF. :func:`draw_episode` returns the
figure that :func:`plot_episode` saves: a legend entry for each kind of thing drawn and a
colour bar of the current's speed. :func:`draw_episodes` draws several episodes with the
same function, one panel each, under one colour bar (``scripts/run_episodes.py`` draws a
ROS bag's episodes with it).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import Normalize  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from marineformer.config import EVAL_SETS, EnvConfig, env_config_for  # noqa: E402
from marineformer.errors import ConfigError  # noqa: E402
from marineformer.policies.registry import make_policy  # noqa: E402
from marineformer.sim.render import (  # noqa: E402
    MAX_SPEED_COLOUR,
    Layout,
    draw_flow,
    draw_layout,
    draw_scene,
    flow_grid,
    scene_flow,
)

if TYPE_CHECKING:
    from marineformer.sim.env import MarineNavEnv

__all__ = [
    "OUT_SUFFIXES",
    "EpisodeRecord",
    "record_episode",
    "collision_label",
    "draw_episodes",
    "draw_episode",
    "plot_episode",
    "animate_episode",
    "register_cli",
]

OUT_SUFFIXES = (".png", ".gif")  # what ``plot-episode --out`` writes: a picture, or an animation
MAX_COLUMNS = 3  # panels per row of a multi-episode figure


@dataclass
class EpisodeRecord:
    """One episode to draw: its scene and what moved in it.

    ``env`` holds the scene (reset to it): the flow and the :class:`Layout` are drawn from it.
    Without one (``env=None``: e.g. a bag of training scenes) ``layout`` and ``cfg`` stand for the
    scene and no flow is drawn; ``note`` then says so under the title.
    """

    env: MarineNavEnv | None
    usv: np.ndarray  # (T+1, 2)
    ao: np.ndarray  # (T+1, n, 2); n = 0: no dynamic obstacle drawn
    outcome: str
    path_length: float
    method: str  # "" leaves it out of the title
    test_set: str
    episode: int
    hit: str | None = None  # on a collision: "static", "dynamic", or None (not known)
    layout: Layout | None = None  # default: the layout of env.scene
    cfg: EnvConfig | None = None  # default: env.cfg
    note: str = ""  # a line under the title

    @property
    def config(self) -> EnvConfig:
        if self.cfg is not None:
            return self.cfg
        assert self.env is not None, "an EpisodeRecord needs an env or a cfg"
        return self.env.cfg

    @property
    def scene_layout(self) -> Layout:
        if self.layout is not None:
            return self.layout
        assert self.env is not None and self.env.scene is not None, (
            "an EpisodeRecord needs an env or a layout"
        )
        return Layout.of(self.env.scene, self.env.cfg.world.goal_tolerance)

    def scene_env(self) -> MarineNavEnv:
        if self.env is None:
            raise ConfigError(
                f"{self.test_set} episode {self.episode}: no scene to animate (drawn from a layout)"
            )
        return self.env


def record_episode(
    method: str, test_set: str, episode: int, checkpoint: str | Path | None = None
) -> EpisodeRecord:
    cfg = env_config_for(test_set)
    from marineformer.sim.env import MarineNavEnv

    env = MarineNavEnv(cfg, test_set=test_set)
    policy = make_policy(method, cfg, 1, checkpoint)
    obs, _ = env.reset(options={"episode": episode})
    policy.reset(np.ones(1, np.bool_))
    usv = [env.world_state()["usv_pos"]]
    ao = [env.world_state()["ao_pos"]]
    info: dict[str, Any] = {"outcome": "running", "path_length": 0.0}
    while True:
        batch = {k: v[None] for k, v in obs.items()}
        obs, _, term, trunc, info = env.step(policy.act(batch)[0])
        st = env.world_state()
        usv.append(st["usv_pos"])
        ao.append(st["ao_pos"])
        if term or trunc:
            break
    return EpisodeRecord(
        env,
        np.array(usv),
        np.array(ao),
        info["outcome"],
        info["path_length"],
        method,
        test_set,
        episode,
        hit=info.get("hit"),
    )


def collision_label(hit: str | None) -> str:
    """The legend entry of a collision mark: what the USV hit (``hit`` None: not known)."""
    return f"collision with a {hit} obstacle" if hit else "collision (what it hit was not recorded)"


# ------------------------------------------------------------------ drawing


def _limit(rec: EpisodeRecord) -> float:
    """Half-width of the panel: the arena and a margin, wider when the USV left it (at most 3x)."""
    half = rec.config.world.arena_half
    far = float(np.max(np.abs(rec.usv))) + 1 if len(rec.usv) else 0.0
    return min(max(half + 2, far), 3 * half)


def _title(rec: EpisodeRecord) -> str:
    who = f"{rec.method} · " if rec.method else ""
    title = (
        f"{who}{rec.test_set} episode {rec.episode}: {rec.outcome}, "
        f"PL {rec.path_length:.1f} m, {max(len(rec.usv) - 1, 0)} steps"
    )
    return f"{title}\n{rec.note}" if rec.note else title


def _draw_panel(ax: Any, rec: EpisodeRecord, grid: Any, norm: Normalize | None) -> Any:
    """One episode on ``ax``: flow (``grid`` from its env, or None), layout, dynamic obstacles, USV
    path, the collision mark and the title. Returns the streamplot, or None without a flow."""
    lim = _limit(rec)
    stream = draw_flow(ax, grid, norm) if grid is not None else None
    draw_layout(ax, rec.scene_layout, lim)
    r_ao = rec.config.obstacles.dynamic_radius
    for j in range(rec.ao.shape[1]):
        first = j == 0
        ax.plot(
            rec.ao[:, j, 0],
            rec.ao[:, j, 1],
            color="tab:red",
            alpha=0.25,
            lw=0.8,
            label="dynamic obstacle track" if first else None,
        )
        ax.add_patch(
            Circle(
                rec.ao[-1, j],
                r_ao,
                color="tab:red",
                alpha=0.8,
                zorder=4,
                label="dynamic obstacle (at the end)" if first else None,
            )
        )
    if len(rec.usv):
        ax.plot(rec.usv[:, 0], rec.usv[:, 1], color="tab:purple", lw=2.0, zorder=6, label="USV path")
        if rec.outcome == "collision":
            ax.plot(
                *rec.usv[-1],
                marker="X",
                ls="none",
                color="red",
                mec="k",
                mew=1.0,
                ms=15,
                zorder=8,
                label=collision_label(rec.hit),
            )
    ax.set_title(_title(rec), fontsize=10)
    return stream


def draw_episodes(recs: Sequence[EpisodeRecord], title: str = "", rows: int | None = None) -> Figure:
    """One panel per episode (at most three a row, or in ``rows`` rows), each drawn as
    :func:`draw_episode` draws one, under one colour bar of the current's speed (the same colours in
    every panel); ``title``: the figure's. One episode: its legend on its panel; several: one legend
    of everything drawn below them. Close it with ``plt.close``."""
    if not recs:
        raise ConfigError("no episode to draw")
    n = len(recs)
    if rows is not None and not 1 <= rows <= n:
        raise ConfigError(f"rows={rows} for {n} episodes: give 1..{n}")
    cols = min(n, MAX_COLUMNS) if rows is None else math.ceil(n / rows)
    rows = math.ceil(n / cols)
    grids = [
        flow_grid(scene_flow(r.env.scene, r.env.cfg), _limit(r))
        if r.env is not None and r.env.scene is not None
        else None
        for r in recs
    ]
    fastest = max((float(g[3].max()) for g in grids if g is not None), default=0.0)
    norm = Normalize(0.0, max(min(fastest, MAX_SPEED_COLOUR), 1e-6))
    legend_h = 0.0 if n == 1 else 0.9
    fig, axes = plt.subplots(
        rows,
        cols,
        figsize=(1.4 + 6.4 * cols, 6.6 * rows + legend_h + (0.4 if title else 0.0)),
        dpi=110,
        squeeze=False,
        layout="constrained",
    )
    streams = [_draw_panel(ax, r, g, norm) for ax, r, g in zip(axes.flat, recs, grids, strict=False)]
    for ax in list(axes.flat)[n:]:
        ax.remove()
    used = list(axes.flat)[:n]
    if title:
        fig.suptitle(title, fontsize=12)
    if n == 1:
        used[0].legend(loc="upper right", fontsize=8)
    else:
        seen: dict[str, Any] = {}
        for ax in used:
            for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
                seen.setdefault(label, handle)
        fig.legend(
            seen.values(), seen.keys(), loc="outside lower center", ncols=min(len(seen), 5), fontsize=9
        )
    stream = next((s for s in streams if s is not None), None)
    if stream is not None:
        fig.colorbar(
            stream.lines,
            ax=used,
            shrink=0.8,
            label="current speed (m/s)",
            extend="max" if fastest > MAX_SPEED_COLOUR else "neither",  # faster: the top colour
        )
    return fig


def draw_episode(rec: EpisodeRecord) -> Figure:
    """The figure of ``rec`` that :func:`plot_episode` saves (close it with ``plt.close``).

    The flow's streamlines are coloured by the current's speed (its colour bar in m/s); the
    legend names the start, the goal and its tolerance, the static obstacles, the dynamic
    obstacles' tracks and final positions, the USV's path and, on a collision, the red X at
    the USV's last position with what it hit.
    """
    return draw_episodes([rec])


def plot_episode(rec: EpisodeRecord, out: str | Path) -> Path:
    """Save :func:`draw_episode`'s figure of ``rec`` as ``out`` (its suffix picks the format)."""
    fig = draw_episode(rec)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out


def animate_episode(rec: EpisodeRecord, out: str | Path, stride: int = 2, fps: int = 10) -> Path:
    from matplotlib.animation import FuncAnimation, PillowWriter

    env = rec.scene_env()
    lim = env.cfg.world.arena_half + 2
    fig, ax = plt.subplots(figsize=(5.5, 5.5), dpi=80)
    assert env.scene is not None
    draw_scene(ax, env.scene, env.cfg, lim)
    r_ao = env.cfg.obstacles.dynamic_radius
    (path,) = ax.plot([], [], color="tab:purple", lw=2, zorder=6)
    discs = [Circle((0, 0), r_ao, color="tab:red", zorder=4) for _ in range(rec.ao.shape[1])]
    for d in discs:
        ax.add_patch(d)
    frames = list(range(0, len(rec.usv), stride)) + [len(rec.usv) - 1]

    def draw(t: int) -> list[Any]:
        path.set_data(rec.usv[: t + 1, 0], rec.usv[: t + 1, 1])
        for j, d in enumerate(discs):
            d.set_center((float(rec.ao[t, j, 0]), float(rec.ao[t, j, 1])))
        ax.set_title(f"{rec.method} · {rec.test_set} #{rec.episode}  t = {t * env.cfg.world.dt:.1f} s")
        return [path, *discs]

    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    anim.save(out, writer=PillowWriter(fps=fps))
    plt.close(fig)
    return out


def _check_out(out: str, gif: bool) -> bool:
    """Refuse an ``--out`` that plot-episode cannot write; True: it names an animation (.gif)."""
    from marineformer.evaluation.episodes import check_output_file

    suffix = Path(out).suffix.lower()
    if suffix not in OUT_SUFFIXES:
        raise ConfigError(
            f"--out {out}: plot-episode writes {' or '.join(OUT_SUFFIXES)} (a picture or an animation), "
            f"not {suffix or 'a file without a suffix'}: give e.g. --out {Path(out).with_suffix('.png')}"
        )
    if gif and suffix != ".gif":
        raise ConfigError(
            f"--out {out}: --gif writes an animation, give --out {Path(out).with_suffix('.gif')}"
        )
    check_output_file(out)
    return suffix == ".gif"


def _cmd_plot(args: argparse.Namespace) -> int:
    gif = _check_out(args.out, args.gif)  # before the episode runs
    rec = record_episode(args.method, args.test_set, args.episode, args.checkpoint)
    if gif:
        out = animate_episode(rec, args.out)
    else:
        out = plot_episode(rec, args.out)
    print(
        f"{args.method} {args.test_set} episode {args.episode}: {rec.outcome}, path {rec.path_length:.2f} m; wrote {out}"
    )
    return 0


def register_cli(sub: Any) -> None:
    p = sub.add_parser("plot-episode", help="draw one test-set episode (flow, obstacles, trajectory)")
    p.add_argument("--method", required=True)
    p.add_argument("--test-set", required=True, choices=list(EVAL_SETS))
    p.add_argument("--episode", type=int, required=True)
    p.add_argument("--checkpoint", default=None)
    p.add_argument(
        "--out", required=True, help="file to write: NAME.png (a picture) or NAME.gif (an animation)"
    )
    p.add_argument("--gif", action="store_true", help="write an animation of the episode (--out NAME.gif)")
    p.set_defaults(func=_cmd_plot)
