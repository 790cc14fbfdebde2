"""Behaviour cloning from recorded bags (ROS-free part of ``trainer_node mode:=bags``).

The bags' (observation, action) sequences (:func:`marineformer.bag_eval.episode_sequences`)
train the actor of a MarineFormer / GRU / MLP actor-critic by regression of its
deterministic action (the Gaussian mean, in the pre-scaling space) on the recorded
action, whole episodes at a time through the temporal backbone (history reset at
each episode start, as when acting). The result is written with
:func:`marineformer.training.save_checkpoint`, so ``marineformer.load_policy`` and
``policy_node -p model:=DIR`` load it like any trained checkpoint.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from marineformer.algos.common.distributions import unscale_action
from marineformer.bag_eval import episode_sequences
from marineformer.config import env_config_for

__all__ = ["behaviour_clone"]


def behaviour_clone(
    bags: list[Path],
    out: Path,
    arch: str = "marineformer",
    epochs: int = 20,
    lr: float = 3e-4,
    seed: int = 0,
    progress: Callable[[dict[str, Any]], None] | None = None,
) -> Path:
    """Fit a policy to the bags' recorded commands; returns the checkpoint directory."""
    from marineformer.algos.ppo import PPO
    from marineformer.nn.marineformer import NetworkConfig
    from marineformer.training import save_checkpoint
    from marineformer.vector_env import MarineNavVectorEnv

    seqs = [s for b in bags for s in episode_sequences(b)]
    if not seqs:
        raise ValueError(f"no complete episodes with commands in {[str(b) for b in bags]}")
    test_set = str(seqs[0]["test_set"] or "test-2")
    env_cfg = env_config_for(test_set)
    torch.manual_seed(seed)
    env = MarineNavVectorEnv(env_cfg, num_envs=1, seed=seed)
    ppo = PPO(env, None, NetworkConfig(arch=arch), env_cfg, seed=seed)
    net = ppo.policy
    low, high = ppo.action_low, ppo.action_high
    data = []
    for s in seqs:
        obs = {k: torch.as_tensor(v[:, None]) for k, v in s["obs"].items()}  # (T, 1, ...)
        starts = torch.zeros(len(s["actions"]), 1, dtype=torch.bool)
        starts[0] = True
        target = torch.as_tensor(unscale_action(s["actions"], low, high))[:, None]
        net.backbone.update_normalizer({k: v[:, 0] for k, v in obs.items()})
        data.append((obs, starts, target))
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    n = sum(len(d[2]) for d in data)
    rng = np.random.default_rng(seed)
    for epoch in range(epochs):
        total = 0.0
        for i in rng.permutation(len(data)):
            obs, starts, target = data[i]
            feat = net.backbone.sequence(obs, starts)
            mean, _ = net.heads(feat)
            loss = torch.mean((mean - target) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(target)
        if progress is not None:
            progress({"mode": "bags", "epoch": epoch + 1, "epochs": epochs, "loss": total / n, "samples": n})
    ppo.num_timesteps = n
    ckpt = save_checkpoint(
        out,
        ppo,
        env_cfg,
        {
            "test_set": test_set,
            "seed": seed,
            "num_envs": 1,
            "source": "behaviour-cloning",
            "bags": [str(b) for b in bags],
            "episodes": len(seqs),
        },
    )
    env.close()
    return ckpt
