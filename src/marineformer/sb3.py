"""stable-baselines3 adapters: the native vector env as an SB3 ``VecEnv``, history stacking,
and the MarineFormer backbone as an SB3 features extractor.

SB3's PPO has no notion of a temporal policy with per-episode memory, so the
comparison in ``bench/train.py`` gives it the same network over *stacked history
windows*: :class:`HistoryStack` keeps the last τ observations of each env (cleared
at episode start, with a validity mask) and :class:`MarineFormerExtractor` runs the
MarineFormer encoder over all τ frames and the causal transformer's last step
(:meth:`marineformer.nn.marineformer.Backbone.window`): the same function as our
streaming forward, at τ times the encoder cost per step.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

from marineformer.config import EnvConfig
from marineformer.nn.marineformer import Backbone, NetworkConfig
from marineformer.spaces import obs_shapes
from marineformer.spaces import observation_space as marine_observation_space

__all__ = ["SB3VecEnv", "HistoryStack", "MarineFormerExtractor", "HIST_VALID"]

HIST_VALID = "hist_valid"


class SB3VecEnv(VecEnv):
    """SB3 ``VecEnv`` over a Gymnasium 1.x vector env in SAME_STEP autoreset mode.

    ``done = terminated | truncated``; for an ended episode the info holds
    ``terminal_observation`` (its last observation), ``TimeLimit.truncated`` (SB3
    bootstraps from the terminal observation's value then), ``episode`` ({"r", "l"})
    and, when the env reports an outcome, ``is_success``.
    """

    def __init__(self, venv: gym.vector.VectorEnv) -> None:
        self.venv = venv
        super().__init__(int(venv.num_envs), venv.single_observation_space, venv.single_action_space)
        self._actions: np.ndarray | None = None
        self._ep_return = np.zeros(self.num_envs)
        self._ep_len = np.zeros(self.num_envs, dtype=np.int64)

    def reset(self) -> VecEnvObs:
        seed = self._seeds[0] if self._seeds and self._seeds[0] is not None else None
        obs, _ = self.venv.reset(seed=seed)
        self._reset_seeds()
        self._ep_return[:] = 0
        self._ep_len[:] = 0
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float32)

    def step_wait(self) -> VecEnvStepReturn:
        assert self._actions is not None, "step_async first"
        obs, reward, terminated, truncated, info = self.venv.step(self._actions)
        terminated = np.asarray(terminated, bool)
        truncated = np.asarray(truncated, bool)
        dones = terminated | truncated
        reward = np.asarray(reward, np.float32)
        self._ep_return += reward
        self._ep_len += 1
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if dones.any():
            from marineformer.algos.common.buffers import final_obs_rows

            idx = np.flatnonzero(dones)
            final = final_obs_rows(info, idx)
            outcome = info.get("outcome")
            for j, i in enumerate(idx):
                term_obs = {k: v[j] for k, v in final.items()} if isinstance(final, dict) else final[j]
                infos[i] = {
                    "terminal_observation": term_obs,
                    "TimeLimit.truncated": bool(truncated[i] and not terminated[i]),
                    "episode": {"r": float(self._ep_return[i]), "l": int(self._ep_len[i])},
                }
                if outcome is not None:
                    infos[i]["is_success"] = bool(outcome[i] == 1)
            self._ep_return[dones] = 0.0
            self._ep_len[dones] = 0
        return obs, reward, dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self.venv, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(
        self, method_name: str, *args: Any, indices: VecEnvIndices = None, **kwargs: Any
    ) -> list[Any]:
        return [getattr(self.venv, method_name)(*args, **kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def _get_indices(self, indices: VecEnvIndices) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return list(indices)


class HistoryStack(VecEnvWrapper):
    """Stack the last ``tau`` dict observations per env: each key gets a leading window
    axis (oldest first, newest last) and ``hist_valid`` (tau,) marks frames of the
    current episode (the rest are zeros). The terminal observation of an ended episode
    is stacked with that episode's history, as the policy would have seen it."""

    def __init__(self, venv: VecEnv, tau: int) -> None:
        space = venv.observation_space
        assert isinstance(space, gym.spaces.Dict)
        stacked: dict[str, gym.Space] = {
            k: gym.spaces.Box(-np.inf, np.inf, (tau, *(sp.shape or ())), np.float32)
            for k, sp in space.spaces.items()
        }
        stacked[HIST_VALID] = gym.spaces.Box(0.0, 1.0, (tau,), np.float32)
        super().__init__(venv, observation_space=gym.spaces.Dict(stacked))
        self.tau = tau
        n = venv.num_envs
        self._hist = {k: np.zeros((n, tau, *(sp.shape or ())), np.float32) for k, sp in space.spaces.items()}
        self._valid = np.zeros((n, tau), np.float32)

    def _push(self, obs: dict[str, np.ndarray]) -> None:
        for k, h in self._hist.items():
            h[:, :-1] = h[:, 1:]
            h[:, -1] = obs[k]
        self._valid[:, :-1] = self._valid[:, 1:]
        self._valid[:, -1] = 1.0

    def _obs(self) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {k: h.copy() for k, h in self._hist.items()}
        out[HIST_VALID] = self._valid.copy()
        return out

    def reset(self) -> VecEnvObs:
        obs = self.venv.reset()
        assert isinstance(obs, dict)
        for h in self._hist.values():
            h[:] = 0.0
        self._valid[:] = 0.0
        self._push(obs)
        return self._obs()

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        assert isinstance(obs, dict)
        for i in np.flatnonzero(dones):
            term = infos[i].get("terminal_observation")
            if term is not None:
                stacked = {
                    k: np.concatenate([h[i, 1:], np.asarray(term[k])[None]], 0) for k, h in self._hist.items()
                }
                stacked[HIST_VALID] = np.concatenate([self._valid[i, 1:], [1.0]]).astype(np.float32)
                infos[i]["terminal_observation"] = stacked
            for h in self._hist.values():
                h[i] = 0.0
            self._valid[i] = 0.0
        self._push(obs)
        return self._obs(), rewards, dones, infos


class MarineFormerExtractor(BaseFeaturesExtractor):
    """SB3 features extractor: a :class:`Backbone` over :class:`HistoryStack` windows."""

    def __init__(
        self,
        observation_space: gym.spaces.Dict,
        net_cfg: NetworkConfig | None = None,
        env_cfg: EnvConfig | None = None,
    ) -> None:
        net_cfg = net_cfg or NetworkConfig()
        env_cfg = env_cfg or EnvConfig()
        backbone = Backbone(net_cfg, marine_observation_space(env_cfg), env_cfg)
        super().__init__(observation_space, features_dim=backbone.out_dim)
        self.backbone = backbone
        self.keys = tuple(obs_shapes(env_cfg))  # OBS_KEYS, and the memory features' with sensors.memory

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        obs = {k: observations[k] for k in self.keys}
        return self.backbone.window(obs, observations[HIST_VALID] > 0.5)
