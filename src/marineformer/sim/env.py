"""Single (scalar) Gymnasium MarineNav environment.

A one-slot :class:`~marineformer.sim.world.World`: the same compiled kernels as
:class:`~marineformer.sim.vector_env.MarineNavVectorEnv`, so the two produce
identical trajectories from the same scene. Registered as
``MarineNav-Test1-v0`` and ``MarineNav-Test2-v0`` (the obstacle densities of
the two fixed test sets).

``reset(seed=s)`` draws the scene from ``default_rng(s)``; ``reset(options={"episode": k})``
loads episode ``k`` of the env's test set (equivalently,
``reset(seed=episode_seed(test_set, k))``); ``options={"scene": scene}`` loads a
given :class:`~marineformer.sim.scenes.Scene`. :class:`MarineNavEnv`'s docstring is the spec
(Gymnasium's sections: action and observation spaces, rewards, starting state, episode end).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from marineformer.config import EnvConfig, env_config_for
from marineformer.errors import ActionError
from marineformer.sim.flow import flow_at
from marineformer.sim.scenes import Scene, episode_seed, generate_scene
from marineformer.sim.vector_env import check_actions, memory_features
from marineformer.sim.world import COLLISION, HIT_NAMES, OUTCOME_NAMES, SUCCESS, TIMEOUT, World
from marineformer.spaces import action_space, obs_shapes, observation_space

__all__ = ["MarineNavEnv"]


class MarineNavEnv(gym.Env[dict[str, np.ndarray], np.ndarray]):
    """One USV crossing a 40 m × 40 m arena in a potential-flow current, among static and moving obstacles.

    ## Description
    The USV starts on the 20 m circle around the arena's centre and must reach its goal. The
    current is a uniform stream plus vortices and sources (docs/spec.md §3); submerged static
    circles are seen by an 11-beam forward sonar, above-water circles moving by ORCA (they ignore
    the USV) by a tracker within 5 m; a 5 m × 5 m grid measures the current around the USV.

    ## Action Space
    ``Box(-0.1, 0.1, (2,), float32)``: (Δv m/s, Δθ rad), the change of the steering speed
    (kept in [0, 2] m/s) and of the heading per 0.25 s step. NaN or infinite actions raise
    :class:`~marineformer.errors.ActionError` before the state changes.

    ## Observation Space
    ``Dict`` of float32 arrays (:mod:`marineformer.spaces` has the layout): ``ego`` (9,) world
    frame (position, velocity over ground, goal, steering speed, cos θ, sin θ); ``so`` (11, 2)
    sonar range and hit flag per beam; ``ao`` (30, 15) tracked obstacles closest first (relative
    position, velocity, five predicted positions, radius) with ``ao_mask`` (30,); ``cf`` (8, 8, 2)
    the flow grid; ``so``, ``ao`` and ``cf`` in the USV frame (x along the heading, y to its left).
    With ``cfg.sensors.memory`` also the ``mem_*`` features of the episode's maps (docs/spec.md §8b).

    ## Rewards
    Paper eq. 8-11 (:mod:`marineformer.sim.reward`): −20 on a collision, +10 at the goal, else the
    progress toward the goal, a penalty for predicted encroachment on a tracked obstacle and one
    for stagnation.

    ## Starting State
    The scene's start, heading and zero steering speed; scenes are drawn under docs/spec.md §5's
    placement rules (``reset(seed=...)``) or taken from a fixed set (``options={"episode": k}``).

    ## Episode End
    *terminated* on a collision (``info["hit"]``: "static" or "dynamic") or within 0.6 m of the
    goal; *truncated* after 440 steps (110 s). ``info["outcome"]`` is "success", "collision" or
    "timeout" at the end, with ``path_length`` (m) and ``steps``.

    ## Arguments
    ``MarineNavEnv(cfg=None, test_set="test-2", render_mode=None)``: ``cfg`` an
    :class:`~marineformer.config.EnvConfig` (default the test set's), ``render_mode`` "rgb_array".
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self, cfg: EnvConfig | None = None, test_set: str = "test-2", render_mode: str | None = None
    ) -> None:
        self.cfg = (cfg if cfg is not None else env_config_for(test_set)).validate()
        self.test_set = test_set
        self.render_mode = render_mode
        self.world = World(self.cfg, 1)
        self.observation_space = observation_space(self.cfg)  # type: ignore[assignment]
        self.action_space = action_space(self.cfg)
        self._obs = {k: np.zeros((1, *s), np.float32) for k, s in obs_shapes(self.cfg).items()}
        self._live = np.ones(1, np.bool_)
        self.memory = memory_features(self.cfg, 1)  # the mem_* features (cfg.sensors.memory), else None
        self._done = True
        self.scene: Scene | None = None
        self.trajectory: list[np.ndarray] = []

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        options = options or {}
        if "episode" in options:
            seed = episode_seed(self.test_set, int(options["episode"]))
        super().reset(seed=seed)
        scene = options.get("scene")
        if scene is None:
            scene = generate_scene(self.cfg, self.np_random)
        self.scene = scene
        self.world.load(0, scene)
        self._done = False
        self.trajectory = [self.world.usv_pos[0].copy()]
        self.world.observe(self._live, self._obs)
        if self.memory is not None:
            self.memory.reset()
            self.memory.observe(self._obs, None, self._obs)
        return self._single_obs(), {"outcome": OUTCOME_NAMES[0]}

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if self._done:
            raise ActionError("step() called on a finished episode: call reset() first")
        a = check_actions(np.asarray(action).reshape(1, -1) if np.ndim(action) == 1 else action, 1)
        w = self.world
        w.step(a, self._live)
        w.observe(self._live, self._obs)
        if self.memory is not None:
            self.memory.observe(self._obs, None, self._obs)
        out = int(w.outcome[0])
        terminated = out in (SUCCESS, COLLISION)
        truncated = out == TIMEOUT
        self._done = terminated or truncated
        self.trajectory.append(w.usv_pos[0].copy())
        info = {
            "outcome": OUTCOME_NAMES[out],
            "is_success": out == SUCCESS,
            "path_length": float(w.path_len[0]),
            "steps": int(w.steps[0]),
        }
        if out == COLLISION:
            info["hit"] = HIT_NAMES[w.hit_kind(0)]  # "static" or "dynamic"
        return self._single_obs(), float(w.reward[0]), terminated, truncated, info

    def _single_obs(self) -> dict[str, np.ndarray]:
        return {k: v[0].copy() for k, v in self._obs.items()}

    # -- access for the ROS simulator and plots --------------------------------------
    def world_state(self) -> dict[str, np.ndarray]:
        return self.world.state(0)

    def flow_at(self, points: np.ndarray) -> np.ndarray:
        """Flow (m/s, world frame) at world points (..., 2) in the current scene."""
        w = self.world
        return flow_at(
            points,
            w.flow_u[0],
            w.vort_pos[0],
            w.vort_str[0],
            w.src_pos[0],
            w.src_str[0],
            self.cfg.flow.core_radius,
        )

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        if self.render_mode != "rgb_array" or self.scene is None:
            return None
        from marineformer.sim.render import render_frame  # matplotlib: imported only to render

        return render_frame(self.scene, self.cfg, self.world_state()["ao_pos"], np.array(self.trajectory))
