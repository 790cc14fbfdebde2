"""Pictures of episodes (paper Fig. 1(c, d)) and the ``marineformer plot-episode`` CLI.

:func:`record_episode` runs one test-set episode with a method and keeps the
USV and obstacle positions of every step; :func:`plot_episode` draws the flow
as streamlines coloured by speed, the static obstacles (filled circles), the
dynamic obstacles' tracks and final positions, start, goal and the USV path;
:func:`animate_episode` writes the same scene as a GIF. :func:`draw_episode` returns the
figure that :func:`plot_episode` saves: a legend entry for each kind of thing drawn and a
colour bar of the current's speed.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from marineformer.config import EVAL_SETS, env_config_for  # noqa: E402
from marineformer.errors import ConfigError  # noqa: E402
from marineformer.registry import make_policy  # noqa: E402

if TYPE_CHECKING:  # env.render() draws with this module: it imports the env only where it builds one
    from marineformer.env import MarineNavEnv

__all__ = [
    "OUT_SUFFIXES",
    "EpisodeRecord",
    "record_episode",
    "draw_episode",
    "plot_episode",
    "animate_episode",
    "render_frame",
    "register_cli",
]

OUT_SUFFIXES = (".png", ".gif")  # what ``plot-episode --out`` writes: a picture, or an animation
MAX_SPEED_COLOUR = 4.0  # m/s: faster currents take the colour of this speed


@dataclass
class EpisodeRecord:
    env: MarineNavEnv
    usv: np.ndarray  # (T+1, 2)
    ao: np.ndarray  # (T+1, n, 2)
    outcome: str
    path_length: float
    method: str
    test_set: str
    episode: int


def record_episode(
    method: str, test_set: str, episode: int, checkpoint: str | Path | None = None
) -> EpisodeRecord:
    cfg = env_config_for(test_set)
    from marineformer.env import MarineNavEnv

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
        env, np.array(usv), np.array(ao), info["outcome"], info["path_length"], method, test_set, episode
    )


def _draw_scene(ax: Any, env: MarineNavEnv, lim: float) -> tuple[Any, float]:
    """Flow, static obstacles, start and goal on ``ax``, labelled for a legend.

    Returns the streamplot (its lines for a colour bar) and the fastest current drawn (m/s).
    """
    n = 120
    xs = np.linspace(-lim, lim, n)
    gx, gy = np.meshgrid(xs, xs)
    v = env.flow_at(np.stack([gx, gy], axis=-1))
    speed = np.linalg.norm(v, axis=-1)
    stream = ax.streamplot(
        gx,
        gy,
        v[..., 0],
        v[..., 1],
        color=np.clip(speed, 0, MAX_SPEED_COLOUR),
        cmap="Blues",
        density=1.4,
        linewidth=0.7,
        arrowsize=0.7,
    )
    st = env.world_state()
    for k, (c, r) in enumerate(zip(st["so_pos"], st["so_radius"])):
        label = "static obstacle" if k == 0 else None
        ax.add_patch(Circle(c, r, color="saddlebrown", alpha=0.9, zorder=3, label=label))
    scene = env.scene
    assert scene is not None
    ax.plot(*scene.start, marker="o", color="green", ms=9, zorder=5, label="start")
    ax.add_patch(
        Circle(
            (float(scene.goal[0]), float(scene.goal[1])),
            env.cfg.world.goal_tolerance,
            color="gold",
            ec="k",
            zorder=5,
            label=f"goal tolerance ({env.cfg.world.goal_tolerance:g} m)",
        )
    )
    ax.plot(*scene.goal, marker="*", color="k", ms=10, zorder=6, label="goal")
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    return stream, float(speed.max())


def draw_episode(rec: EpisodeRecord) -> Figure:
    """The figure of ``rec`` that :func:`plot_episode` saves (close it with ``plt.close``).

    The flow's streamlines are coloured by the current's speed (its colour bar in m/s); the
    legend names the start, the goal and its tolerance, the static obstacles, the dynamic
    obstacles' tracks and final positions, and the USV's path.
    """
    lim = max(rec.env.cfg.world.arena_half + 2, float(np.max(np.abs(rec.usv))) + 1)
    lim = min(lim, 3 * rec.env.cfg.world.arena_half)
    fig, ax = plt.subplots(figsize=(7.8, 7), dpi=110)
    stream, fastest = _draw_scene(ax, rec.env, lim)
    r_ao = rec.env.cfg.obstacles.dynamic_radius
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
    ax.plot(rec.usv[:, 0], rec.usv[:, 1], color="tab:purple", lw=2.0, zorder=6, label="USV path")
    ax.set_title(
        f"{rec.method} · {rec.test_set} episode {rec.episode}: {rec.outcome}, "
        f"PL {rec.path_length:.1f} m, {len(rec.usv) - 1} steps"
    )
    ax.legend(loc="upper right", fontsize=8)
    fig.colorbar(
        stream.lines,
        ax=ax,
        shrink=0.8,
        label="current speed (m/s)",
        extend="max" if fastest > MAX_SPEED_COLOUR else "neither",  # faster: the top colour
    )
    fig.tight_layout()
    return fig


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

    lim = rec.env.cfg.world.arena_half + 2
    fig, ax = plt.subplots(figsize=(5.5, 5.5), dpi=80)
    _draw_scene(ax, rec.env, lim)
    r_ao = rec.env.cfg.obstacles.dynamic_radius
    (path,) = ax.plot([], [], color="tab:purple", lw=2, zorder=6)
    discs = [Circle((0, 0), r_ao, color="tab:red", zorder=4) for _ in range(rec.ao.shape[1])]
    for d in discs:
        ax.add_patch(d)
    frames = list(range(0, len(rec.usv), stride)) + [len(rec.usv) - 1]

    def draw(t: int) -> list[Any]:
        path.set_data(rec.usv[: t + 1, 0], rec.usv[: t + 1, 1])
        for j, d in enumerate(discs):
            d.set_center((float(rec.ao[t, j, 0]), float(rec.ao[t, j, 1])))
        ax.set_title(f"{rec.method} · {rec.test_set} #{rec.episode}  t = {t * rec.env.cfg.world.dt:.1f} s")
        return [path, *discs]

    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    anim.save(out, writer=PillowWriter(fps=fps))
    plt.close(fig)
    return out


def render_frame(env: MarineNavEnv) -> np.ndarray:
    """RGB image (H, W, 3) of the env's current state (``render_mode="rgb_array"``)."""
    fig, ax = plt.subplots(figsize=(5, 5), dpi=80)
    _draw_scene(ax, env, env.cfg.world.arena_half + 2)
    st = env.world_state()
    for c in st["ao_pos"]:
        ax.add_patch(Circle(c, env.cfg.obstacles.dynamic_radius, color="tab:red", zorder=4))
    traj = np.array(env.trajectory)
    ax.plot(traj[:, 0], traj[:, 1], color="tab:purple", lw=2, zorder=6)
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()  # type: ignore[attr-defined]
    plt.close(fig)
    return img


def _check_out(out: str, gif: bool) -> bool:
    """Refuse an ``--out`` that plot-episode cannot write; True: it names an animation (.gif)."""
    from marineformer.evaluation import check_output_file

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
