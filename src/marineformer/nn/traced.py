"""A traced (TorchScript) streaming forward for acting at a fixed batch size: the ROS policy node's path.

At batch 1 the eager forward of the MarineFormer spends most of its ~1.5 ms in Python (module
calls, argument checks, small tensors); :func:`trace_step` records the step once with
``torch.jit.trace``, freezes the weights into the graph and lets torch fuse what it can
(``torch.jit.optimize_for_inference``), which runs the same arithmetic in about 0.6 ms
(``bench/ros_latency.py`` prints both).

The trace is taken with the encoder's data-dependent shortcut off (``all_slots``: every obstacle
slot, masked, instead of the batch's used ones; the masked slots contribute exact zeros) and
checked against the eager forward over a short synthetic rollout before it is used: a network
whose trace differs by more than ``TOLERANCE`` in any action is refused (TraceError), so a caller
never acts on a wrong trace.

TorchScript is deprecated in torch 2.x (``torch.compile`` / ``torch.export`` are its successors) but
works in the pinned torch 2.13. Measured here (2026-12-23, batch 1, one thread): ``torch.compile``
(inductor) runs this step about as fast as the trace (0.58 ms) but compiles for about 70 s on a cold
cache, too long for a node's start-up; ``torch.export``'s module runs slower than the eager forward.
"""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor, nn

from marineformer.config import EnvConfig
from marineformer.errors import ConfigError
from marineformer.nn.marineformer import ActorCritic
from marineformer.nn.temporal import MemoryState
from marineformer.spaces import observation_space

__all__ = ["TOLERANCE", "TraceError", "TracedStep", "trace_step"]

TOLERANCE = 1e-4  # the largest |traced - eager| of a pre-scaling action the check accepts


class TraceError(ConfigError):
    """The traced forward does not reproduce the eager one (or cannot be traced)."""


class _Step(nn.Module):
    """One streaming step with tensors in and out: (obs, starts, memory) -> (action mean, memory)."""

    def __init__(self, net: ActorCritic) -> None:
        super().__init__()
        self.net = net

    def forward(
        self, obs: dict[str, Tensor], starts: Tensor, tokens: Tensor, valid: Tensor, hidden: Tensor
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        feat, state = self.net.backbone.step(obs, starts, MemoryState(tokens, valid, hidden))
        mean, _ = self.net.heads(feat)
        return mean, state.tokens, state.valid, state.hidden


class TracedStep:
    """The traced step of ``net`` at batch ``num_envs``: ``step(obs, starts, state) -> (mean, state)``."""

    def __init__(self, module: Any) -> None:
        self.module = module

    def __call__(
        self, obs: dict[str, Tensor], starts: Tensor, state: MemoryState
    ) -> tuple[Tensor, MemoryState]:
        mean, tokens, valid, hidden = self.module(obs, starts, *state)
        return mean, MemoryState(tokens, valid, hidden)


def _synthetic_rollout(env_cfg: EnvConfig, num_envs: int, steps: int, seed: int) -> list[dict[str, Tensor]]:
    """Observations in the space's ranges, with obstacle slots filled at random (some steps none)."""
    space = observation_space(env_cfg)
    rng = np.random.default_rng(seed)
    out = []
    for t in range(steps):
        obs = {}
        for key, box in space.spaces.items():
            assert isinstance(box, gym.spaces.Box)
            lo = np.maximum(box.low, -5.0)
            hi = np.minimum(box.high, 5.0)
            obs[key] = rng.uniform(lo, hi, (num_envs, *box.shape)).astype(np.float32)
        if "ao_mask" in obs:
            filled = 0 if t % 4 == 0 else int(rng.integers(1, obs["ao_mask"].shape[1] + 1))
            obs["ao_mask"][:] = 0.0
            obs["ao_mask"][:, :filled] = 1.0
            obs["ao"][:, filled:] = 0.0
        out.append({k: torch.as_tensor(v) for k, v in obs.items()})
    return out


def trace_step(net: ActorCritic, env_cfg: EnvConfig, num_envs: int = 1, check_steps: int = 24) -> TracedStep:
    """Trace ``net``'s deterministic streaming step at batch ``num_envs`` (float32, eval mode) and check
    it against the eager step over ``check_steps`` synthetic steps (an episode start among them)."""
    net = net.eval()
    encoder: Any = net.backbone.encoder
    had = getattr(encoder, "all_slots", None)
    rollout = _synthetic_rollout(env_cfg, num_envs, check_steps, seed=0)
    wrapper = _Step(net).eval()
    state0 = net.backbone.initial_state(num_envs)
    starts = torch.ones(num_envs, dtype=torch.bool)
    try:
        if had is not None:
            encoder.all_slots = True
        with torch.inference_mode(), warnings.catch_warnings():
            warnings.simplefilter("ignore", torch.jit.TracerWarning)  # the check below is what counts
            traced = torch.jit.trace(wrapper, (rollout[0], starts, *state0), strict=False, check_trace=False)
        traced = torch.jit.optimize_for_inference(torch.jit.freeze(traced.eval()))
    except Exception as exc:  # a network the tracer cannot record: the caller keeps the eager step
        raise TraceError(f"cannot trace the {net.cfg.arch} network: {type(exc).__name__}: {exc}") from exc
    finally:
        if had is not None:
            encoder.all_slots = had
    step = TracedStep(traced)
    worst = 0.0
    s_eager, s_traced = state0, state0
    with torch.inference_mode():
        for t, obs in enumerate(rollout):
            first = torch.full((num_envs,), t in (0, check_steps // 2), dtype=torch.bool)
            feat, s_eager = net.backbone.step(obs, first, s_eager)
            m_eager = net.heads(feat)[0]
            m_traced, s_traced = step(obs, first, s_traced)
            worst = max(worst, float((m_eager - m_traced).abs().max()))
    if not worst <= TOLERANCE:
        raise TraceError(
            f"the traced {net.cfg.arch} step differs from the eager one by {worst:.2e} (> {TOLERANCE:g}): "
            "act with the eager forward"
        )
    return step
