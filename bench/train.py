"""Training throughput: our MF-PPO / MF-SAC / MF-TD3 vs stable-baselines3 with the same network.

``--algo ppo`` (default)
-----------------------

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

``--algo sac`` / ``--algo td3``
-------------------------------
Our off-policy trainer (:class:`marineformer.algos.sac.SAC` / :class:`~marineformer.algos.td3.TD3`,
sequence replay) vs stable-baselines3's ``SAC`` / ``TD3`` in one process, on the native
``MarineNavVectorEnv`` (test-2 scenes, default E = 16 envs as ``configs/mf-*.toml``), the same
number of env steps each. SB3 gets the same MarineFormer network (default ``NetworkConfig``) as a
features extractor over τ-frame :class:`marineformer.sb3.HistoryStack` windows
(:class:`marineformer.sb3.MarineFormerExtractor`), exactly as for PPO, with separate extractors
for actor, critic and targets (SB3's default, as ours: actor, critic and target backbones), no
hidden layer in the actor head (``net_arch.pi = []``, as our linear ``actor_mean``) and twin Q
heads of ``[256, 256]`` (ours: ``OffPolicyConfig.critic_hidden`` = 256).

Matched: E; updates per env step (ours: ``rollout_steps`` steps per env, then
``updates_per_rollout`` gradient steps; SB3: ``train_freq = (rollout_steps, "step")``,
``gradient_steps = updates_per_rollout``); uniform random actions for the first
``learning_starts`` env steps and no updates before (SB3 gets ``learning_starts - 1``: it trains
only once ``num_timesteps > learning_starts``, ours at ``>=``); gamma, Polyak tau, learning rate
(ours: actor_lr = critic_lr), SAC's starting temperature (``ent_coef = "auto_<init_alpha>"``) and
target entropy (-action_dim), TD3's policy delay, target noise, its clip and the acting noise;
and the trained samples per gradient step: SB3's ``batch_size`` = ours ``batch x segment``.

Trained samples = transitions whose loss is computed per gradient step x gradient steps.
Ours: ``batch`` segments of ``context + segment + n_step`` rows, ``segment`` of them trained
per segment nominally, so ``batch x segment`` per step, *counted from the config*. Not exact:
the replay's mask (:meth:`marineformer.algos.replay.SequenceReplay.sample`) also trains rows of
the context part that follow an episode start inside the segment (up to ``context + segment``
rows), and no row after an episode's end or before its start; ``trained_rows_masked`` is the
exact count of loss rows, for reference (within about 1% of the config count on this env).
SB3: ``batch_size``.

What differs (by design of each library):

- SB3 encodes all τ stacked frames of every sampled transition, for every forward: SAC runs
  the actor on the observation and the next one, the target critic on the next one and the
  critic twice on the observation (critic loss, actor loss); TD3 the target actor and target
  critic on the next observation, the critic (and, every ``policy_delay`` steps, the actor and
  critic again) on the observation: each is τ frames per transition. Ours encodes each row of
  a segment once per network (actor, critic, target critic; TD3 also the target actor), the
  next observation being the next row, and reuses the critic's features (detached) in the
  actor loss: about ``(context + segment + n_step) / segment`` = 1.5 frames per trained row
  per network with the defaults, vs τ = 8.
- SB3's replay holds stacked windows for the observation and the next one (2τ frames per
  transition) and copies them on sampling; ours holds each frame once, in whole episodes,
  stored when they end (so ours cannot update before the first episodes finish).
- SB3 acts with the windowed forward (τ frames per env step, none during the random start);
  ours streams (``Backbone.step``, one frame, also during the random start).
- Ours clips gradient norms (``max_grad_norm``) and scales rewards in its targets; SB3's SAC and
  TD3 do neither. These do not change the cost of a step materially.

Printed JSON: for ``ours`` and ``sb3``: ``env_steps_per_s``, ``updates_per_s`` and
``trained_samples_per_s`` over the whole run (wall clock, collection + updates), the same for
the update phases alone (``update_phase_*``: replay sampling + gradient steps), and
``ratio`` = ours / SB3 of each; ``env_random_sps`` (env alone, random actions).

Usage: ``python bench/train.py --algo sac --steps 4096 --threads 1`` (or ``--algo td3``).
Defaults: E = 16, ``--rollout-steps 4 --updates-per-rollout 2`` (as ``configs/mf-*.toml``),
``--learning-starts 1024``, ``--batch 32 --segment 16`` (SB3 ``batch_size`` 512);
``results/bench-train-{sac,td3}.json``: ``--steps 10240 --threads 1`` (290 gradient steps each).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from marineformer.algos import PPO, PPOConfig
from marineformer.config import env_config_for
from marineformer.nn import NetworkConfig, build_actor_critic
from marineformer.sim.vector_env import MarineNavVectorEnv


def _no_log_folder(model) -> None:  # noqa: ANN001
    """SB3 logs nothing here, but without a logger of its own ``learn`` makes an empty SB3-<time>
    folder in the temporary directory on every call; give it one without a folder."""
    from stable_baselines3.common.logger import Logger

    model.set_logger(Logger(folder=None, output_formats=[]))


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
    from marineformer.policies.checkpoints import MarineBatchPolicy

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
    _no_log_folder(model)
    t0 = time.perf_counter()
    model.learn(steps)
    total = time.perf_counter() - t0
    return {"steps": int(model.num_timesteps), "seconds": total, "train_e2e_sps": model.num_timesteps / total}


def _timed(obj: Any, name: str, acc: dict[str, float], after: Callable[[Any], None] | None = None) -> None:
    """Wrap the bound method ``obj.name`` so its wall clock adds up in ``acc[name]``."""
    orig = getattr(obj, name)
    acc.setdefault(name, 0.0)

    def wrapper(*a: Any, **kw: Any) -> Any:
        t0 = time.perf_counter()
        try:
            out = orig(*a, **kw)
        finally:
            acc[name] += time.perf_counter() - t0
        if after is not None:
            after(out)
        return out

    setattr(obj, name, wrapper)


def _offpolicy_steps(args: argparse.Namespace) -> int:
    """``--steps`` rounded to whole collection phases (rollout_steps x E env steps)."""
    phase = args.rollout_steps * args.num_envs
    return phase * max(1, round(args.steps / phase))


def offpolicy_config(args: argparse.Namespace) -> Any:
    from marineformer.algos.offpolicy import OffPolicyConfig

    return OffPolicyConfig(
        algo=args.algo,
        learning_starts=args.learning_starts,
        rollout_steps=args.rollout_steps,
        updates_per_rollout=args.updates_per_rollout,
        batch=args.batch,
        segment=args.segment,
    ).validate()


def _rates(steps: int, updates: int, per_update: int, total_s: float, update_s: float) -> dict[str, float]:
    samples = updates * per_update
    return {
        "env_steps_per_s": steps / total_s,
        "updates_per_s": updates / total_s,
        "trained_samples_per_s": samples / total_s,
        "update_phase_updates_per_s": updates / update_s if update_s > 0 else 0.0,
        "update_phase_trained_samples_per_s": samples / update_s if update_s > 0 else 0.0,
    }


def bench_offpolicy_ours(args: argparse.Namespace, op_cfg: Any, net_cfg: NetworkConfig) -> dict[str, Any]:
    from marineformer.algos.sac import SAC
    from marineformer.algos.td3 import TD3

    env_cfg = env_config_for("test-2")
    env = MarineNavVectorEnv(env_cfg, num_envs=args.num_envs, seed=args.seed)
    learner = (SAC if op_cfg.algo == "sac" else TD3)(env, op_cfg, net_cfg, env_cfg, seed=args.seed)
    acc: dict[str, float] = {}
    masked = [0]

    def count_rows(segs: Any) -> None:
        masked[0] += int(segs.train.sum())

    _timed(learner, "collect", acc)
    _timed(learner, "sample", acc, after=count_rows)
    _timed(learner, "gradient_step", acc)
    steps = _offpolicy_steps(args)
    t0 = time.perf_counter()
    learner.learn(steps, lambda _learner, _stats, _seconds: True)
    total = time.perf_counter() - t0
    per_update = op_cfg.batch * op_cfg.segment
    update_s = acc["sample"] + acc["gradient_step"]
    n_params = sum(
        p.numel()
        for m in (learner.actor.backbone, learner.actor.actor_mean, learner.actor_extra, learner.critic)
        for p in m.parameters()
    )
    return {
        "steps": int(learner.num_timesteps),
        "seconds": total,
        "gradient_steps": int(learner.n_updates),
        "trained_samples_per_update": per_update,
        "trained_samples": int(learner.n_updates) * per_update,
        "trained_rows_masked": masked[0],
        "rows_encoded_per_update_per_network": op_cfg.batch
        * (learner.context + op_cfg.segment + op_cfg.n_step),
        "collect_s": acc["collect"],
        "update_s": update_s,
        **_rates(int(learner.num_timesteps), int(learner.n_updates), per_update, total, update_s),
        "num_parameters": n_params,  # trained: actor backbone + head (+ SAC log-std head), critic
    }


def sb3_offpolicy_kwargs(args: argparse.Namespace, op_cfg: Any) -> dict[str, Any]:
    """SB3 SAC / TD3 settings matched to ``op_cfg`` (module docstring)."""
    kw: dict[str, Any] = {
        "buffer_size": _offpolicy_steps(args) + args.num_envs,
        "learning_starts": max(0, op_cfg.learning_starts - 1),
        "batch_size": op_cfg.batch * op_cfg.segment,
        "tau": op_cfg.tau,
        "gamma": op_cfg.gamma,
        "train_freq": (op_cfg.rollout_steps, "step"),
        "gradient_steps": op_cfg.updates_per_rollout,
        "learning_rate": op_cfg.critic_lr,
    }
    if op_cfg.algo == "sac":
        kw["ent_coef"] = f"auto_{op_cfg.init_alpha}" if op_cfg.learn_alpha else op_cfg.init_alpha
        kw["target_entropy"] = "auto" if op_cfg.target_entropy is None else op_cfg.target_entropy
    else:
        kw["policy_delay"] = op_cfg.policy_delay
        kw["target_policy_noise"] = op_cfg.policy_noise
        kw["target_noise_clip"] = op_cfg.noise_clip
    return kw


def bench_offpolicy_sb3(args: argparse.Namespace, op_cfg: Any, net_cfg: NetworkConfig) -> dict[str, Any]:
    from stable_baselines3 import SAC as SB3SAC
    from stable_baselines3 import TD3 as SB3TD3
    from stable_baselines3.common.noise import NormalActionNoise

    from marineformer.sb3 import HistoryStack, MarineFormerExtractor, SB3VecEnv

    env_cfg = env_config_for("test-2")
    venv = HistoryStack(
        SB3VecEnv(MarineNavVectorEnv(env_cfg, num_envs=args.num_envs, seed=args.seed)), net_cfg.tau
    )
    kw = sb3_offpolicy_kwargs(args, op_cfg)
    policy_kwargs = dict(
        features_extractor_class=MarineFormerExtractor,
        features_extractor_kwargs=dict(net_cfg=net_cfg, env_cfg=env_cfg),
        net_arch=dict(pi=[], qf=[op_cfg.critic_hidden, op_cfg.critic_hidden]),
    )
    if op_cfg.algo == "sac":
        model: Any = SB3SAC(
            "MultiInputPolicy",
            venv,
            policy_kwargs=policy_kwargs,
            seed=args.seed,
            device="cpu",
            verbose=0,
            **kw,
        )
    else:
        shape = venv.action_space.shape
        assert shape is not None
        dim = int(np.prod(shape))
        noise = NormalActionNoise(np.zeros(dim), op_cfg.exploration_noise * np.ones(dim))
        model = SB3TD3(
            "MultiInputPolicy",
            venv,
            action_noise=noise,
            policy_kwargs=policy_kwargs,
            seed=args.seed,
            device="cpu",
            verbose=0,
            **kw,
        )
    acc: dict[str, float] = {}
    _timed(model, "collect_rollouts", acc)
    _timed(model, "train", acc)
    steps = _offpolicy_steps(args)
    _no_log_folder(model)
    t0 = time.perf_counter()
    model.learn(steps)
    total = time.perf_counter() - t0
    n = int(model.num_timesteps)
    updates = int(model._n_updates)
    per_update = int(kw["batch_size"])
    n_params = sum(p.numel() for m in (model.actor, model.critic) for p in m.parameters())
    settings = {k: (list(v) if isinstance(v, tuple) else v) for k, v in kw.items()}
    return {
        "steps": n,
        "seconds": total,
        "gradient_steps": updates,
        "trained_samples_per_update": per_update,
        "trained_samples": updates * per_update,
        "frames_encoded_per_update_per_forward": per_update * net_cfg.tau,
        "collect_s": acc["collect_rollouts"],
        "update_s": acc["train"],
        **_rates(n, updates, per_update, total, acc["train"]),
        "num_parameters": n_params,  # trained: actor, critic (extractors included)
        "settings": settings,
    }


def machine_info(threads: int) -> dict[str, Any]:
    return {
        "processor": platform.processor(),
        "cpus": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": threads,
        "python": platform.python_version(),
    }


RATIO_KEYS = (
    "env_steps_per_s",
    "updates_per_s",
    "trained_samples_per_s",
    "update_phase_updates_per_s",
    "update_phase_trained_samples_per_s",
)


def run_offpolicy(args: argparse.Namespace) -> dict[str, Any]:
    """The ``--algo sac|td3`` benchmark (module docstring) as a JSON-ready dict."""
    op_cfg = offpolicy_config(args)
    net_cfg = NetworkConfig(arch=args.arch)
    result: dict[str, Any] = {
        "machine": machine_info(args.threads),
        "env": "MarineNavVectorEnv test-2",
        "algo": args.algo,
        "num_envs": args.num_envs,
        "arch": args.arch,
        "offpolicy": {
            k: getattr(op_cfg, k)
            for k in (
                "batch",
                "segment",
                "n_step",
                "rollout_steps",
                "updates_per_rollout",
                "learning_starts",
                "critic_hidden",
            )
        },
        # also warms the env's numba kernels up before either learner
        "env_random_sps": bench_env(args.num_envs, 4096, args.seed),
        "ours": bench_offpolicy_ours(args, op_cfg, net_cfg),
    }
    if not args.skip_sb3:
        result["sb3"] = bench_offpolicy_sb3(args, op_cfg, net_cfg)
        result["ratio"] = {
            k: (result["ours"][k] / result["sb3"][k] if result["sb3"][k] > 0 else None) for k in RATIO_KEYS
        }
    return result


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algo", default="ppo", choices=["ppo", "sac", "td3"])
    p.add_argument(
        "--steps",
        type=int,
        default=None,
        help="env steps per learner (rounded to updates; default 16384 ppo, 8192 sac/td3)",
    )
    p.add_argument("--num-envs", type=int, default=None, help="default 64 (ppo), 16 (sac/td3)")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads for both learners")
    p.add_argument("--arch", default="marineformer", choices=["marineformer", "gru", "mlp"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--skip-sb3", action="store_true")
    p.add_argument("--out", default=None, help="also write the JSON here")
    g = p.add_argument_group("sac / td3")
    g.add_argument("--learning-starts", type=int, default=1024, help="random-action env steps before updates")
    g.add_argument("--rollout-steps", type=int, default=4, help="steps per env between update phases")
    g.add_argument("--updates-per-rollout", type=int, default=2, help="gradient steps per phase")
    g.add_argument("--batch", type=int, default=32, help="ours: segments per gradient step")
    g.add_argument(
        "--segment",
        type=int,
        default=16,
        help="ours: trained steps per segment (SB3 batch_size: batch x segment)",
    )
    args = p.parse_args()
    offpolicy = args.algo != "ppo"
    if args.steps is None:
        args.steps = 8192 if offpolicy else 16384
    if args.num_envs is None:
        args.num_envs = 16 if offpolicy else 64
    torch.set_num_threads(args.threads)
    if offpolicy:
        _emit(run_offpolicy(args), args.out)
        return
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
    _emit(result, args.out)


def _emit(result: dict[str, Any], out: str | None) -> None:
    text = json.dumps(result, indent=2)
    print(text)
    if out:
        with open(out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
