"""Drawing a world state: the current as streamlines coloured by speed, the static obstacles, start and
goal (:func:`draw_scene`), and the env's ``render_mode="rgb_array"`` frame (:func:`render_frame`).
:mod:`marineformer.evaluation.plots` draws whole episodes with the same functions.

A world state here is a :class:`~marineformer.sim.scenes.Scene` (its current, static obstacles, start
and goal) with the dynamic obstacles' positions and the USV's path: this module draws it without the
env (which imports it to render), so the two form no import circle (issue 54)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import Normalize  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from marineformer.sim.flow import flow_at  # noqa: E402

if TYPE_CHECKING:
    from marineformer.config import EnvConfig
    from marineformer.sim.scenes import Scene

__all__ = [
    "MAX_SPEED_COLOUR",
    "FlowField",
    "Layout",
    "scene_flow",
    "flow_grid",
    "draw_flow",
    "draw_layout",
    "draw_scene",
    "render_frame",
]


MAX_SPEED_COLOUR = 4.0  # m/s: faster currents take the colour of this speed


FLOW_GRID = 120  # streamplot grid points per side

FlowField = Callable[[np.ndarray], np.ndarray]  # world points (..., 2) -> the current there (..., 2), m/s


def scene_flow(scene: Scene, cfg: EnvConfig) -> FlowField:
    """The current of ``scene`` (docs/spec.md §3) as a function of world points, as the env evaluates it."""
    f = (scene.flow_uniform, scene.vort_pos, scene.vort_str, scene.src_pos, scene.src_str)
    return lambda points: flow_at(points, *f, cfg.flow.core_radius)


@dataclass
class Layout:
    """The still part of a scene: static obstacles, start, goal and the goal's tolerance (world m)."""

    statics: np.ndarray  # (S, 3): x, y, radius
    start: np.ndarray | None  # (2,)
    goal: np.ndarray | None  # (2,)
    goal_tolerance: float

    @classmethod
    def of(cls, scene: Scene, goal_tolerance: float) -> Layout:
        """The still part of ``scene`` (static obstacles do not move: the scene's are the world's)."""
        statics = np.column_stack([scene.so_pos, scene.so_radius]).reshape(-1, 3)
        return cls(statics, scene.start, scene.goal, goal_tolerance)


def flow_grid(flow: FlowField, lim: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Grid x, y (n, n) over [-lim, lim]², the flow there (n, n, 2) and its speed (n, n)."""
    xs = np.linspace(-lim, lim, FLOW_GRID)
    gx, gy = np.meshgrid(xs, xs)
    v = flow(np.stack([gx, gy], axis=-1))
    return gx, gy, v, np.linalg.norm(v, axis=-1)


def draw_flow(
    ax: Any, grid: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], norm: Normalize | None = None
) -> Any:
    gx, gy, v, speed = grid
    return ax.streamplot(
        gx,
        gy,
        v[..., 0],
        v[..., 1],
        color=np.clip(speed, 0, MAX_SPEED_COLOUR),
        cmap="Blues",
        norm=norm,
        density=1.4,
        linewidth=0.7,
        arrowsize=0.7,
    )


def draw_layout(ax: Any, layout: Layout, lim: float) -> None:
    """Static obstacles, start, goal and its tolerance on ``ax`` (labelled for a legend), and the frame."""
    for k, (x, y, r) in enumerate(layout.statics):
        label = "static obstacle" if k == 0 else None
        ax.add_patch(Circle((x, y), r, color="saddlebrown", alpha=0.9, zorder=3, label=label))
    if layout.start is not None:
        ax.plot(*layout.start, marker="o", color="green", ms=9, zorder=5, label="start")
    if layout.goal is not None:
        tol = layout.goal_tolerance
        ax.add_patch(
            Circle(
                (float(layout.goal[0]), float(layout.goal[1])),
                tol,
                color="gold",
                ec="k",
                zorder=5,
                label=f"goal tolerance ({tol:g} m)",
            )
        )
        ax.plot(*layout.goal, marker="*", color="k", ms=10, zorder=6, label="goal")
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def draw_scene(ax: Any, scene: Scene, cfg: EnvConfig, lim: float) -> tuple[Any, float]:
    """Flow, static obstacles, start and goal of ``scene`` on ``ax``, labelled for a legend.

    Returns the streamplot (its lines for a colour bar) and the fastest current drawn (m/s).
    """
    grid = flow_grid(scene_flow(scene, cfg), lim)
    stream = draw_flow(ax, grid)
    draw_layout(ax, Layout.of(scene, cfg.world.goal_tolerance), lim)
    return stream, float(grid[3].max())


def render_frame(scene: Scene, cfg: EnvConfig, ao_pos: np.ndarray, path: np.ndarray) -> np.ndarray:
    """RGB image (H, W, 3) of a world state (the env's ``render_mode="rgb_array"``): ``scene`` with the
    dynamic obstacles at ``ao_pos`` (n, 2) and the USV's ``path`` so far (T, 2), world metres."""
    fig, ax = plt.subplots(figsize=(5, 5), dpi=80)
    draw_scene(ax, scene, cfg, cfg.world.arena_half + 2)
    for c in ao_pos:
        ax.add_patch(Circle(c, cfg.obstacles.dynamic_radius, color="tab:red", zorder=4))
    traj = np.asarray(path).reshape(-1, 2)
    ax.plot(traj[:, 0], traj[:, 1], color="tab:purple", lw=2, zorder=6)
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()  # type: ignore[attr-defined]
    plt.close(fig)
    return img
