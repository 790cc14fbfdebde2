"""Training throughput: our MF-PPO vs stable-baselines3 PPO with the same network.

Both learners train the default MarineFormer network (d = 64, τ = 8) on the native
``MarineNavVectorEnv`` (test-2 scenes) for the same number of env steps with the
same PPO hyperparameters (rollout 64 steps x E envs, 5 epochs, 2 minibatches).
SB3 sees the temporal policy through :class:`marineformer.sb3.HistoryStack`
windows (τ stacked frames) and :class:`marineformer.sb3.MarineFormerExtractor`.

Printed JSON (env steps per second, wall clock, end to end incl. env stepping):
``env_random`` (env alone, random actions), ``policy_only`` (streaming policy forward
alone on fixed observations), ``ours.acting`` (rollout collection: policy + env),
``ours.train_e2e``, ``sb3.train_e2e`` and ``ratio`` = ours / sb3.

Usage: ``python bench/train.py --steps 16384 --threads 2`` (short: other jobs may
share the CPU; numbers are only comparable within one invocation).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np
import torch

from marineformer.algos import PPO, PPOConfig
from marineformer.config import env_config_for
from marineformer.nn import NetworkConfig, build_actor_critic
from marineformer.vector_env import MarineNavVectorEnv


def bench_env(num_envs: int, steps: int, seed: int) -> float:
    env = MarineNavVectorEnv(env_config_for("test-2"), num_envs=num_envs, seed=seed)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    n = max(1, steps // num_envs)
    acts = rng.uniform(-0.1, 0.1, size=(n, num_envs, 2)).astype(np.float32)
    t0 = time.perf_counter()
    for a in acts:
        env.step(a)
    return n * num_envs / (time.perf_counter() - t0)


def bench_policy_only(num_envs: int, net_cfg: NetworkConfig, steps: int, seed: int) -> float:
    """Streaming policy forward alone (inference mode) on real observations, env steps/s.

    Measured with one torch thread, as PPO acts (see ``PPO.act_threads``).
    """
    from marineformer.policy import MarineBatchPolicy

    env_cfg = env_config_for("test-2")
    env = MarineNavVectorEnv(env_cfg, num_envs=num_envs, seed=seed)
    obs, _ = env.reset(seed=seed)
    policy = MarineBatchPolicy(build_actor_critic(net_cfg, env_cfg, seed=seed), env_cfg, num_envs)
    for _ in range(5):
        policy.act(obs)
    n = max(1, steps // num_envs)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    for _ in range(n):
        policy.act(obs)
    sps = n * num_envs / (time.perf_counter() - t0)
    torch.set_num_threads(threads)
    return sps


def bench_ours(args: argparse.Namespace, ppo_cfg: PPOConfig, net_cfg: NetworkConfig) -> dict[str, float]:
    env_cfg = env_config_for("test-2")
    env = MarineNavVectorEnv(env_cfg, num_envs=args.num_envs, seed=args.seed)
    ppo = PPO(env, ppo_cfg, net_cfg, env_cfg, seed=args.seed)
    ppo.collect_rollouts()  # warm-up (numba compile, allocator), not timed
    ppo.train()
    ppo.num_timesteps = 0
    rollout_s = train_s = 0.0
    t0 = time.perf_counter()
    while ppo.num_timesteps < args.steps:
        t1 = time.perf_counter()
        ppo.collect_rollouts()
        t2 = time.perf_counter()
        ppo.train(1.0 - ppo.num_timesteps / args.steps)
        rollout_s += t2 - t1
        train_s += time.perf_counter() - t2
    total = time.perf_counter() - t0
    n = ppo.num_timesteps
    return {
        "steps": n,
        "seconds": total,
        "train_e2e_sps": n / total,
        "acting_sps": n / rollout_s,  # policy forward + env step + buffer writes
        "update_sps": n / train_s,  # gradient phase only
        "num_parameters": ppo.policy.num_parameters(),
    }


def bench_sb3(args: argparse.Namespace, ppo_cfg: PPOConfig, net_cfg: NetworkConfig) -> dict[str, float]:
    from stable_baselines3 import PPO as SB3PPO

    from marineformer.sb3 import HistoryStack, MarineFormerExtractor, SB3VecEnv

    env_cfg = env_config_for("test-2")
    venv = HistoryStack(
        SB3VecEnv(MarineNavVectorEnv(env_cfg, num_envs=args.num_envs, seed=args.seed)), net_cfg.tau
    )
    batch = ppo_cfg.n_steps * args.num_envs // ppo_cfg.n_minibatches
    model = SB3PPO(
        "MultiInputPolicy",
        venv,
        n_steps=ppo_cfg.n_steps,
        batch_size=batch,
        n_epochs=ppo_cfg.n_epochs,
        learning_rate=ppo_cfg.learning_rate,
        gamma=ppo_cfg.gamma,
        gae_lambda=ppo_cfg.gae_lambda,
        clip_range=ppo_cfg.clip_range,
        ent_coef=ppo_cfg.ent_coef,
        vf_coef=ppo_cfg.vf_coef,
        max_grad_norm=ppo_cfg.max_grad_norm,
        policy_kwargs=dict(
            features_extractor_class=MarineFormerExtractor,
            features_extractor_kwargs=dict(net_cfg=net_cfg, env_cfg=env_cfg),
            net_arch=dict(pi=[], vf=[]),
            log_std_init=net_cfg.log_std_init,
        ),
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    steps = ppo_cfg.n_steps * args.num_envs * max(1, round(args.steps / (ppo_cfg.n_steps * args.num_envs)))
    t0 = time.perf_counter()
    model.learn(steps)
    total = time.perf_counter() - t0
    return {"steps": int(model.num_timesteps), "seconds": total, "train_e2e_sps": model.num_timesteps / total}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=16384, help="env steps per learner (rounded to updates)")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads for both learners")
    p.add_argument("--arch", default="marineformer", choices=["marineformer", "gru", "mlp"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--skip-sb3", action="store_true")
    p.add_argument("--out", default=None, help="also write the JSON here")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    ppo_cfg = PPOConfig()
    net_cfg = NetworkConfig(arch=args.arch)
    result: dict[str, object] = {
        "machine": {
            "cpus": os.cpu_count(),
            "torch_threads": args.threads,
            "python": platform.python_version(),
        },
        "env": "MarineNavVectorEnv test-2",
        "num_envs": args.num_envs,
        "arch": args.arch,
        "ppo": {
            "n_steps": ppo_cfg.n_steps,
            "n_epochs": ppo_cfg.n_epochs,
            "n_minibatches": ppo_cfg.n_minibatches,
        },
        "env_random_sps": bench_env(args.num_envs, 8192, args.seed),
        "policy_only_sps": bench_policy_only(args.num_envs, net_cfg, 8192, args.seed),
        "ours": bench_ours(args, ppo_cfg, net_cfg),
    }
    if not args.skip_sb3:
        result["sb3"] = bench_sb3(args, ppo_cfg, net_cfg)
        result["ratio"] = result["ours"]["train_e2e_sps"] / result["sb3"]["train_e2e_sps"]  # type: ignore[index]
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
