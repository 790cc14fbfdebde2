"""Native vectorised MarineNav environment (:class:`MarineNavVectorEnv`; its docstring is the spec)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

from marineformer.config import EnvConfig, env_config_for
from marineformer.errors import ActionError, ConfigError
from marineformer.sim.scenes import Scene, generate_scene, training_seed
from marineformer.sim.world import COLLISION, SUCCESS, TIMEOUT, World
from marineformer.spaces import action_space, obs_shapes, observation_space

__all__ = ["MarineNavVectorEnv", "check_actions", "memory_features"]

SceneSource = Callable[[int], "Scene | None"]


def memory_features(cfg: EnvConfig, num_envs: int) -> Any:
    """The envs' :class:`~marineformer.mapping.features.MemoryFeatures` where ``cfg.sensors.memory``, else None.

    The one import of ``sim/`` from the layer above it (docs/architecture.md): the env adds the
    maps' features to its own observations, and the maps are built on ``sim/`` (ORCA, the kernels'
    cache). Imported here, when asked for, so an env without memory loads and runs as before.
    """
    if not cfg.sensors.memory:
        return None
    from marineformer.mapping.features import MemoryFeatures

    return MemoryFeatures(cfg, num_envs)


def check_actions(actions: np.ndarray, num_envs: int) -> np.ndarray:
    """Validate a batch of actions; raise ActionError naming the problem."""
    a = np.asarray(actions)
    if a.shape != (num_envs, 2):
        raise ActionError(f"actions must have shape ({num_envs}, 2) (Δv, Δθ per env), got {a.shape}")
    a = a.astype(np.float64, copy=False)
    bad = ~np.isfinite(a).all(axis=1)
    if bad.any():
        raise ActionError(
            f"non-finite action in env(s) {np.flatnonzero(bad).tolist()}: {a[bad][0].tolist()}; "
            "the state was not changed — fix the policy output (NaN/inf)"
        )
    return np.ascontiguousarray(a)


class MarineNavVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` MarineNav USVs stepped together (the scalar env is :class:`marineformer.sim.env.MarineNavEnv`).

    Description
        ``num_envs`` USVs, each in its own scene (potential-flow current, static
        submerged circles, ORCA-driven above-water circles), stepped together by one
        compiled kernel (:mod:`marineformer.sim.world`). Scenes are drawn from one seeded
        generator per slot (training seeds are disjoint from every test seed), or
        handed out by a ``scene_source`` callable (evaluation on a fixed test set).

    Observation
        ``Dict`` of float32 arrays with a leading ``num_envs`` axis, laid out as in
        :mod:`marineformer.spaces` (ego in the world frame; sonar, tracks and flow
        grid in the USV frame; metres, m/s, radians). With ``cfg.sensors.memory`` also
        the ``mem_*`` features of the episode's maps (:mod:`marineformer.mapping.features`),
        computed from this env's own observations since each episode's start.

    Action
        ``(num_envs, 2)`` float32: (Δv m/s, Δθ rad), each clipped to ±0.1. NaN or
        infinite actions raise :class:`~marineformer.errors.ActionError` before any
        state changes.

    Reward
        Paper eq. 8–11 (:mod:`marineformer.sim.reward`): −20 on collision, +10 on the
        goal, else progress + predicted-encroachment + stagnation terms.

    Episode end
        *terminated* on collision or on reaching the goal (< 0.6 m); *truncated*
        after 440 steps (110 s). Autoreset mode ``SAME_STEP``: where an episode
        ended, the returned observation is already the next episode's first one; the
        last observation is in ``info["final_obs"]`` (dict of arrays, rows valid where
        ``info["_final_obs"]``), and ``info["outcome"]`` (0 running, 1 success,
        2 collision, 3 timeout), ``info["episode_return"]``, ``info["episode_length"]``
        and ``info["path_length"]`` (m) describe the finished episode;
        ``info["hit"]`` says what a collision hit (0 nothing, 1 a static obstacle,
        2 a dynamic one). A slot whose
        ``scene_source`` returns ``None`` is parked: it is no longer stepped and
        ``info["live"]`` is False for it.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        cfg: EnvConfig | None = None,
        num_envs: int = 64,
        test_set: str = "test-2",
        seed: int | None = None,
        scene_source: SceneSource | None = None,
    ) -> None:
        if num_envs < 1:
            raise ConfigError(f"num_envs={num_envs} is invalid: allowed >= 1")
        self.cfg = (cfg if cfg is not None else env_config_for(test_set)).validate()
        self.test_set = test_set
        self.num_envs = int(num_envs)
        self.world = World(self.cfg, self.num_envs)
        self.single_observation_space = observation_space(self.cfg)
        self.single_action_space = action_space(self.cfg)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self.scene_source = scene_source
        self._seed = seed
        self._rngs: list[np.random.Generator] = []
        self._obs = {k: np.zeros((self.num_envs, *s), np.float32) for k, s in obs_shapes(self.cfg).items()}
        self.live = np.zeros(self.num_envs, np.bool_)
        self.memory = memory_features(self.cfg, self.num_envs)  # None without sensors.memory

    # -- scenes ------------------------------------------------------------------
    def _seed_streams(self, seed: int | None) -> None:
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0])
        self._seed = seed
        self._rngs = [np.random.default_rng(training_seed(seed, i)) for i in range(self.num_envs)]

    def _next_scene(self, i: int) -> Scene | None:
        if self.scene_source is not None:
            return self.scene_source(i)
        return generate_scene(self.cfg, self._rngs[i])

    def _start(self, i: int) -> bool:
        scene = self._next_scene(i)
        if scene is None:
            self.live[i] = False
            return False
        self.world.load(i, scene)
        self.live[i] = True
        return True

    # -- Gymnasium API -------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        if seed is not None or not self._rngs:
            self._seed_streams(seed if seed is not None else self._seed)
        for i in range(self.num_envs):
            self._start(i)
        for v in self._obs.values():
            v[:] = 0.0
        self.world.observe(self.live, self._obs)
        if self.memory is not None:
            self.memory.reset()
            self.memory.observe(self._obs, self.live, self._obs)
        return self._copy_obs(), {"live": self.live.copy()}

    def step(
        self, actions: np.ndarray
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        a = check_actions(actions, self.num_envs)
        w = self.world
        w.step(a, self.live)
        outcome = w.outcome.copy()
        terminated = (outcome == SUCCESS) | (outcome == COLLISION)
        truncated = outcome == TIMEOUT
        done = terminated | truncated
        reward = w.reward.astype(np.float32)
        w.observe(self.live, self._obs)
        if self.memory is not None:  # the last observation of an ending episode gets its features too
            self.memory.observe(self._obs, self.live, self._obs)
        info: dict[str, Any] = {"outcome": outcome}
        if done.any():
            info["_final_obs"] = done
            info["final_obs"] = {
                k: np.where(self._expand(done, v), v, 0.0).astype(np.float32) for k, v in self._obs.items()
            }
            info["episode_return"] = np.where(done, w.ep_return, 0.0)
            info["episode_length"] = np.where(done, w.steps, 0)
            info["path_length"] = np.where(done, w.path_len, 0.0)
            hit = np.zeros(self.num_envs, np.int8)
            for i in np.flatnonzero(outcome == COLLISION):
                hit[i] = w.hit_kind(int(i))
            info["hit"] = hit
            ended = np.flatnonzero(done)
            restarted = np.zeros(self.num_envs, np.bool_)
            for i in ended:
                restarted[i] = self._start(int(i))
            for v in self._obs.values():
                v[ended] = 0.0
            w.observe(restarted, self._obs)
            if self.memory is not None:
                self.memory.reset(done)
                self.memory.observe(self._obs, restarted, self._obs)
        info["live"] = self.live.copy()
        return self._copy_obs(), reward, terminated, truncated, info

    # -- helpers ---------------------------------------------------------------------
    @staticmethod
    def _expand(mask: np.ndarray, like: np.ndarray) -> np.ndarray:
        return mask.reshape(mask.shape + (1,) * (like.ndim - 1))

    def _copy_obs(self) -> dict[str, np.ndarray]:
        return {k: v.copy() for k, v in self._obs.items()}

    def world_state(self, i: int) -> dict[str, np.ndarray]:
        return self.world.state(i)
