"""``marineformer train --algo sac|td3``: off-policy training with demonstrations and checkpoints.

Stages of a run, each resumable, their wall clock recorded in every checkpoint's config:

1. *demonstrations* (``offpolicy.demo_episodes`` > 0): the sensor-only MPC
   (:mod:`marineformer.baselines.mpc`) drives that many training-seed episodes; they are
   written once to ``DIR/demos.safetensors`` and reused by a resumed run;
2. *critic pre-training* (``offpolicy.critic_pretrain_steps``): the critics learn the starting
   actor's values on the demonstrations;
3. *RL*: collection and updates until ``steps`` env steps.

Run directory (``--out DIR``), the layout of ``marineformer train`` (:mod:`marineformer.train.ppo`)::

    DIR/latest.json, DIR/checkpoints/step-N/{config.json, model.safetensors (the actor),
        train_state.safetensors (critics, targets, optimisers, RNG), train_state.json}
    DIR/demos.safetensors, DIR/demos.json   the demonstrations (if any)
    DIR/tb/                                 TensorBoard

The online replay is *not* saved (a few GB): a resumed run rebuilds it, collecting
``learning_starts`` env steps with the resumed actor before its updates go on. ``--resume DIR``
keeps the run's recorded ``steps`` unless ``--steps`` is given.

Checkpoints come every ``checkpoint_every`` env steps and, besides, whenever
``checkpoint_minutes`` (``[run]``, ``--checkpoint-minutes``; default 10, 0: off) of wall clock
passed since the last one, checked after each collection-and-update phase of the RL stage and
after each critic pre-training step: a SIGKILL loses at most that long plus one phase.

A resumed run is *not* bit-identical to one never stopped: its replay starts empty and refills
(``learning_starts`` steps of the resumed actor, with no updates meanwhile), its env starts fresh
episodes from a seed of (seed, env steps) and the unfinished episodes are dropped, and the
recent-episode statistics start empty. The networks, targets, optimisers, the SAC temperature,
the counters and the torch and numpy generators continue exactly. A run on another device or
compiled computes in another floating-point order, so it is not bit-identical to a CPU run either.

``[run] device`` / ``--device`` (auto, cpu, cuda, cuda:N; default cpu) and ``[run] compile`` /
``--compile`` (the update's forward passes and losses through ``torch.compile``): see
:mod:`marineformer.algos.offpolicy`. A resumed run uses the options it is given (default cpu,
not compiled), whatever device its checkpoint's run used; the checkpoints hold CPU tensors.

Every checkpoint's config lists the run's ``pieces`` (one per start or resume, its machine,
device, wall clock and the env steps it went from and to; see :mod:`marineformer.train.ppo`); a
resumed run continues the list of its checkpoint. A checkpoint written before pieces were
recorded has none: the list of a run resumed from it starts at that resume. A piece's env steps
do not move during the critic pre-training.
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file

from marineformer.algos.offpolicy import OffPolicy, OffPolicyConfig
from marineformer.config import EnvConfig, env_config_for
from marineformer.errors import CheckpointError, RunInterrupted
from marineformer.nn.marineformer import NetworkConfig
from marineformer.policies.catalog import method_of
from marineformer.policies.checkpoints import env_layout, read_checkpoint, resolve_checkpoint
from marineformer.train.demonstrations import run_demonstrations
from marineformer.train.runs import (
    Cadence,
    env_seed,
    open_run,
    report_progress,
    run_settings,
    start_piece,
)

__all__ = ["train_offpolicy"]


def _learner_class(algo: str) -> type[OffPolicy]:
    if algo == "sac":
        from marineformer.algos.sac import SAC

        return SAC
    if algo in ("dqn", "iqn"):
        from marineformer.algos.value import ValueLearner

        return ValueLearner
    if algo == "aciqn":
        from marineformer.algos.aciqn import ACIQN

        return ACIQN
    from marineformer.algos.td3 import TD3

    return TD3


# --------------------------------------------------------------------------- checkpoints


def save_offpolicy_checkpoint(
    run_dir: Path, learner: OffPolicy, env_cfg: EnvConfig, meta: dict[str, Any]
) -> Path:
    from marineformer.policies.checkpoints import write_checkpoint

    tensors, train_meta = learner.train_state()
    config = {
        "algo": learner.algo,
        "method": method_of(learner.algo, learner.net_cfg.arch, learner.net_cfg.no_flow),
        "network": learner.net_cfg.to_dict(),
        **env_layout(env_cfg),  # the env config and the observation layout it makes
        "offpolicy": learner.cfg.to_dict(),
        "action_dim": learner.action_dim,
        "num_timesteps": learner.num_timesteps,
        "env_steps": learner.num_timesteps,
        "n_updates": learner.n_updates,
        "num_parameters": learner.actor.num_parameters(),
        **meta,
    }
    return write_checkpoint(
        run_dir,
        learner.num_timesteps + learner.pretrain_done,
        config,
        {"model.safetensors": learner.actor.state_dict(), "train_state.safetensors": tensors},
        {"train_state.json": train_meta},
    )


def _load_offpolicy_state(learner: OffPolicy, ckpt_dir: Path) -> dict[str, Any]:
    from marineformer.policies.checkpoints import build_from_checkpoint

    ckpt = read_checkpoint(ckpt_dir)
    learner.actor.load_state_dict(build_from_checkpoint(ckpt).state_dict())
    try:
        tensors = load_file(str(ckpt.path / "train_state.safetensors"))
        meta = json.loads((ckpt.path / "train_state.json").read_text())
        learner.load_train_state(tensors, meta)
    except (OSError, ValueError, KeyError, RuntimeError) as exc:
        raise CheckpointError(
            f"{ckpt.path}: training state unreadable ({exc}); resume from an older checkpoint"
        ) from exc
    return ckpt.config


# --------------------------------------------------------------------------- the run


def train_offpolicy(
    out: Path | str,
    algo: str = "sac",
    test_set: str = "test-2",
    steps: int = 500_000,
    seed: int = 0,
    num_envs: int = 16,
    cfg: OffPolicyConfig | None = None,
    net_cfg: NetworkConfig | None = None,
    init: Path | str | None = None,
    resume: Path | str | None = None,
    checkpoint_every: int = 50_000,
    progress: bool = True,
    tensorboard: bool = True,
    env_factory: Any = None,
    recipe: dict[str, Any] | None = None,
    max_phases: int | None = None,
    reward: Any = None,
    sensors: Any = None,
    device: torch.device | str = "cpu",
    compile: bool = False,
    checkpoint_minutes: float = 10.0,
) -> OffPolicy:
    """Train (or with ``resume`` continue, in ``out``) an off-policy run until ``steps`` env steps.

    ``device``, ``compile``, ``checkpoint_minutes``: as :func:`marineformer.train.ppo.train`'s.
    ``reward``, ``sensors``: a new run's RewardConfig and SensorConfig (the recipe's [reward] and
    [sensors] tables; None: the test set's).
    """
    from tqdm import tqdm

    t_call = time.perf_counter()  # this piece of the run (its set-up and demonstrations included)
    dev, compile, checkpoint_minutes = run_settings(device, compile, checkpoint_minutes)

    out, start_cfg = open_run(out, resume)
    resuming = start_cfg is not None
    if start_cfg is not None:
        algo = start_cfg["algo"]
        cfg = OffPolicyConfig.from_dict(start_cfg["offpolicy"])
        net_cfg = NetworkConfig.from_dict(start_cfg["network"])
        env_cfg = EnvConfig.from_dict(start_cfg["env"])
        test_set, seed, num_envs = start_cfg["test_set"], int(start_cfg["seed"]), int(start_cfg["num_envs"])
        recipe = start_cfg.get("recipe", recipe)
    else:
        env_cfg = env_config_for(test_set)
        if reward is not None:  # the recipe's [reward] table (ablations of the reward terms)
            env_cfg = env_cfg.replace(reward=reward).validate()
        if sensors is not None:  # the recipe's [sensors] table (the memory features)
            env_cfg = env_cfg.replace(sensors=sensors).validate()
    cfg = (cfg or OffPolicyConfig(algo=algo)).validate()
    if cfg.algo != algo:
        cfg = OffPolicyConfig.from_dict({**cfg.to_dict(), "algo": algo})
    actor = None
    init_meta: dict[str, Any] | None = start_cfg.get("init") if start_cfg else None
    if init is not None and not resuming:
        from marineformer.policies.checkpoints import build_from_checkpoint, check_obs_layout

        ck = read_checkpoint(resolve_checkpoint(init))
        check_obs_layout(ck, env_cfg)
        actor = build_from_checkpoint(ck)
        net_cfg = ck.net_cfg
        init_meta = {
            "checkpoint": str(init),
            "algo": ck.config.get("algo"),
            "method": ck.config.get("method"),
            "env_steps": int(ck.config.get("env_steps", ck.config.get("num_timesteps", 0))),
            "wall_clock_s": ck.config.get("wall_clock_s"),
        }
    elif resuming and init_meta is not None:
        from marineformer.nn.marineformer import build_actor_critic

        actor = build_actor_critic(
            net_cfg or NetworkConfig(), env_cfg, seed=seed
        )  # weights from the checkpoint
    if env_factory is None:
        from marineformer.sim.vector_env import MarineNavVectorEnv

        env_factory = MarineNavVectorEnv
    seed_of_env = env_seed(seed, int(start_cfg["num_timesteps"]) if start_cfg else 0)
    env = env_factory(env_cfg, num_envs, test_set, seed_of_env)
    stages: dict[str, float] = dict(start_cfg.get("stages", {})) if start_cfg else {}
    demos, demo_meta = None, None
    if cfg.demo_episodes > 0:
        demos, demo_meta, collected = run_demonstrations(
            out, env_cfg, test_set, cfg.demo_episodes, seed, progress
        )
        if collected:
            stages["demonstrations_s"] = stages.get("demonstrations_s", 0.0) + float(demo_meta["seconds"])
    learner = _learner_class(algo)(
        env, cfg, net_cfg, env_cfg, seed=seed, actor=actor, demos=demos, device=dev, compile=compile
    )
    learner.env_seed = seed_of_env
    if resuming:
        _load_offpolicy_state(learner, resolve_checkpoint(out))
    meta: dict[str, Any] = {
        "test_set": test_set,
        "seed": seed,
        "num_envs": num_envs,
        "steps": steps,
        "init": init_meta,
        "demonstrations": demo_meta,
        "stages": stages,
        "device": str(dev),  # where this run trained (since its start or its last resume)
        "compile": compile,
        "machine": {
            "cpu": platform.processor() or platform.machine(),
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
        },
    }
    if recipe is not None:
        meta["recipe"] = recipe
    # every start and resume of the run, with its machine and wall clock (the model card lists them)
    piece_clock = start_piece(meta, start_cfg, lambda: {"steps": learner.num_timesteps}, dev, t_call)

    writer = None
    if tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(out / "tb"), purge_step=learner.num_timesteps or None)
    cadence = Cadence(checkpoint_every, checkpoint_minutes, learner.num_timesteps)
    saved_at: tuple[int, int, int] | None = None  # (env steps, pre-training steps, updates) of the last one

    def progress_of(lrn: OffPolicy) -> tuple[int, int, int]:
        return lrn.num_timesteps, lrn.pretrain_done, lrn.n_updates

    def save(lrn: OffPolicy) -> Path:
        nonlocal saved_at
        piece_clock()
        path = save_offpolicy_checkpoint(out, lrn, env_cfg, meta)
        saved_at = progress_of(lrn)
        cadence.clock.saved()
        return path

    try:
        if learner.pretrain_done < cfg.critic_pretrain_steps:
            t0 = time.perf_counter()
            pre_before = stages.get("critic_pretrain_s", 0.0)
            bar = tqdm(
                total=cfg.critic_pretrain_steps,
                initial=learner.pretrain_done,
                unit="grad",
                desc="critic pre-training",
                disable=not progress,
                dynamic_ncols=True,
            )

            def on_pre(k: int, stats: dict[str, float]) -> None:
                bar.update(1)
                if writer is not None and k % 50 == 0:
                    for name, v in stats.items():
                        writer.add_scalar(f"pretrain/{name}", v, k)
                if cadence.clock.due() and k < cfg.critic_pretrain_steps:  # a resume continues the pre-training
                    stages["critic_pretrain_s"] = pre_before + time.perf_counter() - t0
                    save(learner)

            learner.pretrain_critic(cfg.critic_pretrain_steps, on_pre)
            bar.close()
            stages["critic_pretrain_s"] = pre_before + time.perf_counter() - t0
            save(learner)

        bar = tqdm(
            total=steps, initial=learner.num_timesteps, unit="step", disable=not progress, dynamic_ncols=True
        )
        t_rl, steps0 = time.perf_counter(), learner.num_timesteps
        phases = 0
        rl_before = stages.get("rl_s", 0.0)

        def on_phase(lrn: OffPolicy, stats: dict[str, float], seconds: float) -> bool:
            nonlocal phases
            phases += 1
            bar.update(min(lrn.num_envs * cfg.rollout_steps, max(0, steps - bar.n)))
            elapsed = time.perf_counter() - t_rl
            stages["rl_s"] = rl_before + elapsed
            sps = (lrn.num_timesteps - steps0) / max(elapsed, 1e-9)
            report_progress(bar, writer if phases % 25 == 0 else None, lrn, sps, stats)
            if cadence.due(lrn.num_timesteps):
                save(lrn)
            return max_phases is None or phases < max_phases

        try:
            learner.learn(steps, on_phase)
        except KeyboardInterrupt:
            bar.close()
            saved = save(learner)
            raise RunInterrupted(
                f"saved {saved} at {learner.num_timesteps} env steps; continue with "
                f"marineformer train --resume {out}"
            ) from None
        bar.close()
        if saved_at != progress_of(learner) or not (out / "latest.json").exists():
            save(learner)
    finally:
        if writer is not None:
            writer.close()
    return learner


# --------------------------------------------------------------------------- CLI (train --algo sac|td3)
