"""``marineformer distill``: DAgger of a sensor-only student from the privileged planner.

    marineformer distill --arch marineformer --test-set test-2 --out DIR [--resume DIR]

Run directory layout::

    DIR/latest.json                     {"checkpoint": "checkpoints/round-0004"}
    DIR/checkpoints/round-0004/
        config.json                     network, env and distill configs, obs shapes, history
        model.safetensors               student weights + input-normaliser statistics
        optimizer.safetensors           Adam moments
    DIR/data/round-0000.npz ...         the labelled steps each round added (plain arrays)

A checkpoint is written after every round (collect + fit) into a temporary
directory renamed into place, then ``latest.json`` is replaced: a killed run
loses at most the round in progress, and ``--resume DIR`` reloads the weights,
the optimizer, and the data of the finished rounds. The student checkpoint
loads like any trained policy (``marineformer eval --method mf-dagger --checkpoint
DIR``) and ``marineformer train --init DIR`` fine-tunes it with PPO. See
:mod:`marineformer.algos.distill` for the method and :mod:`marineformer.oracle`
for the teacher.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from marineformer.algos.distill import LR_SCHEDULES, DistillConfig, Distiller
from marineformer.config import EnvConfig, env_config_for
from marineformer.errors import CheckpointError, ConfigError
from marineformer.nn.marineformer import NetworkConfig, add_node_options, build_actor_critic, node_options
from marineformer.oracle import PREDICTIONS
from marineformer.policy import CHECKPOINT_FORMAT, build_from_checkpoint, read_checkpoint, resolve_checkpoint
from marineformer.spaces import obs_shapes

__all__ = ["distill", "register_cli"]

_METHOD_OF_ARCH = {"marineformer": "mf-dagger", "gru": "gru-dagger", "mlp": "mlp-dagger"}


def _atomic_json(path: Path, data: Any) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)


def _optimizer_tensors(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], list[Any]]:
    sd = opt.state_dict()
    tensors = {
        f"optim.{pid}.{name}": torch.as_tensor(val).detach().clone().contiguous()
        for pid, st in sd["state"].items()
        for name, val in st.items()
    }
    return tensors, sd["param_groups"]


def _load_optimizer(opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], groups: list[Any]) -> None:
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, val in tensors.items():
        _, pid, name = key.split(".", 2)
        state.setdefault(int(pid), {})[name] = val
    opt.load_state_dict({"state": state, "param_groups": groups})


def save_round(run_dir: Path, d: Distiller, meta: dict[str, Any], data_from: int) -> Path:
    """Write the round's data slice and a checkpoint of the student atomically; return its directory."""
    data_dir = run_dir / "data"
    data_dir.mkdir(parents=True, exist_ok=True)
    name = f"round-{d.round - 1:04d}"
    tmp_npz = data_dir / f".{name}.tmp-{os.getpid()}.npz"
    np.savez(tmp_npz, **d.data.block(data_from, d.data.size))  # type: ignore[arg-type]
    os.replace(tmp_npz, data_dir / f"{name}.npz")
    root = run_dir / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    final, tmp = root / name, root / f".tmp-{name}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    opt_tensors, groups = _optimizer_tensors(d.optimizer)
    config = {
        "format": CHECKPOINT_FORMAT,
        "algo": "distill",
        "method": _METHOD_OF_ARCH[d.policy.cfg.arch],
        "network": d.policy.cfg.to_dict(),
        "env": d.env_cfg.to_dict(),
        "distill": d.cfg.to_dict(),
        "obs_shapes": {k: list(v) for k, v in obs_shapes(d.env_cfg).items()},
        "action_dim": 2,
        "num_parameters": d.policy.num_parameters(),
        "round": d.round,
        "env_steps": d.env_steps,
        "labels": d.data.size,
        "normalised": d.normalised,
        "episodes_started": d._episodes_started,
        "history": d.history,
        "optimizer_param_groups": groups,
        **meta,
    }
    (tmp / "config.json").write_text(json.dumps(config, indent=2))
    save_file(
        {k: v.detach().contiguous() for k, v in d.policy.state_dict().items()}, str(tmp / "model.safetensors")
    )
    save_file(opt_tensors, str(tmp / "optimizer.safetensors"))
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    _atomic_json(run_dir / "latest.json", {"checkpoint": f"checkpoints/{name}"})
    for p in sorted(q for q in root.iterdir() if q.name.startswith("round-") and q != final)[:-1]:
        shutil.rmtree(p, ignore_errors=True)
    return final


def _restore(d: Distiller, run_dir: Path) -> dict[str, Any]:
    ckpt = read_checkpoint(resolve_checkpoint(run_dir))
    cfg = ckpt.config
    if cfg.get("algo") != "distill":
        raise CheckpointError(
            f"{ckpt.path} was not written by `marineformer distill`; resume it with its own command"
        )
    d.policy.load_state_dict(build_from_checkpoint(ckpt).state_dict())
    try:
        _load_optimizer(
            d.optimizer, load_file(str(ckpt.path / "optimizer.safetensors")), cfg["optimizer_param_groups"]
        )
    except (OSError, ValueError, KeyError) as exc:
        raise CheckpointError(
            f"{ckpt.path}: optimizer state unreadable ({exc}); resume from an older run"
        ) from exc
    d.round = int(cfg["round"])
    d.env_steps = int(cfg["env_steps"])
    d._episodes_started = int(cfg["episodes_started"])
    d.history = list(cfg["history"])
    for r in range(d.round):
        f = run_dir / "data" / f"round-{r:04d}.npz"
        if not f.is_file():
            raise CheckpointError(f"{f} is missing: the run's data of round {r} is needed to resume it")
        with np.load(f, allow_pickle=False) as z:
            obs = {k[4:]: z[k] for k in z.files if k.startswith("obs.")}
            d.data.add_block(obs, z["starts"], z["labels"])
    if d.data.size != int(cfg["labels"]):
        raise CheckpointError(
            f"{run_dir}/data holds {d.data.size} labelled steps, the checkpoint expects {cfg['labels']}"
        )
    # runs written before this was recorded had folded all their data into the normaliser
    d.normalised = int(cfg.get("normalised", d.data.size))
    d.rng = np.random.default_rng([d.seed, d.round])
    return cfg


def distill(
    out: Path | str,
    arch: str = "marineformer",
    test_set: str = "test-2",
    seed: int = 0,
    cfg: DistillConfig | None = None,
    resume: bool = False,
    overrides: dict[str, Any] | None = None,
    env_cfg: EnvConfig | None = None,
    net_cfg: NetworkConfig | None = None,
    progress: bool = True,
) -> Distiller:
    from marineformer.vector_env import MarineNavVectorEnv

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    prior: dict[str, Any] | None = None
    if resume:
        prior = read_checkpoint(resolve_checkpoint(out)).config
        cfg = DistillConfig.from_dict(prior["distill"])
        net_cfg = NetworkConfig.from_dict(prior["network"])
        env_cfg = EnvConfig.from_dict(prior["env"])
        test_set, seed = prior["test_set"], int(prior["seed"])
    cfg = cfg or DistillConfig()
    if overrides:  # rounds / labels / steps / learning rates / threads of the rounds still to do
        cfg = dataclasses.replace(cfg, **overrides)  # type: ignore[arg-type]
    cfg = cfg.validate()
    net_cfg = (net_cfg or NetworkConfig(arch=arch)).validate()
    env_cfg = env_cfg or env_config_for(test_set)
    env = MarineNavVectorEnv(env_cfg, cfg.num_envs, test_set=test_set, seed=seed)
    net = build_actor_critic(net_cfg, env_cfg, seed=seed)
    d = Distiller(net, env, env_cfg, cfg, seed=seed)
    wall = 0.0
    if resume:
        _restore(d, out)
        wall = float(prior["wall_clock_s"]) if prior else 0.0
        for group in d.optimizer.param_groups:  # the rounds to come use this run's (maybe new) rate
            group["lr"] = cfg.learning_rate
    meta: dict[str, Any] = {"test_set": test_set, "seed": seed, "num_envs": cfg.num_envs}
    if prior is not None and "init" in prior:
        meta["init"] = prior["init"]
    elif cfg.first_driver is not None:
        # the driver's own training is part of this student's budget (ship_policy lists it as a stage)
        c = read_checkpoint(resolve_checkpoint(cfg.first_driver)).config
        meta["init"] = {
            "checkpoint": str(cfg.first_driver),
            "algo": c.get("algo"),
            "env_steps": int(c.get("env_steps", c.get("num_timesteps", 0))),
            "wall_clock_s": c.get("wall_clock_s"),
            "role": "round-0 driver"
            if cfg.first_driver_rounds == 1
            else f"driver of rounds 0-{cfg.first_driver_rounds - 1}",
        }
    t0 = time.perf_counter()
    while d.round < cfg.rounds:
        before = d.data.size
        rec = d.run_round()
        meta["wall_clock_s"] = wall + time.perf_counter() - t0
        save_round(out, d, meta, before)
        if progress:
            print(
                json.dumps(
                    {k: round(v, 4) for k, v in rec.items()}
                    | {"wall_clock_s": round(meta["wall_clock_s"], 1)}
                ),
                flush=True,
            )
    return d


def register_cli(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "distill",
        help="DAgger of a sensor-only student from the privileged planner (checkpoints, resume)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    dc = DistillConfig()
    # new-run settings (a resumed run keeps its checkpoint's)
    p.add_argument("--arch", choices=sorted(_METHOD_OF_ARCH), default=None, help="default marineformer")
    add_node_options(p)
    p.add_argument("--test-set", default=None, help="scene distribution (training seeds), default test-2")
    p.add_argument("--seed", type=int, default=None, help="default 0")
    p.add_argument(
        "--first-labels",
        type=int,
        default=None,
        help=f"steps of round 0, the oracle drives (default {dc.first_round_labels})",
    )
    p.add_argument("--num-envs", type=int, default=None, help=f"parallel envs (default {dc.num_envs})")
    p.add_argument(
        "--first-driver",
        default=None,
        metavar="CHECKPOINT",
        help="a policy checkpoint (directory) that drives round 0 instead of the planner (default: the planner)",
    )
    p.add_argument(
        "--oracle-sense-radius",
        type=float,
        default=None,
        help="the planner labels around the dynamic obstacles within this many metres only (default: all)",
    )
    p.add_argument(
        "--oracle-predict",
        choices=PREDICTIONS,
        default=None,
        help="how the planner knows the dynamic obstacles' future (default exact; constant_velocity: "
        "what the tracker predicts, so the labels follow from the student's own observation)",
    )
    p.add_argument(
        "--oracle-static-sense-radius",
        type=float,
        default=None,
        help="the planner plans around the static obstacles within this many metres only (default: all)",
    )
    p.add_argument(
        "--oracle-static-sonar-memory",
        type=int,
        default=None,
        metavar="STEPS",
        help="the planner plans around a static obstacle only if a sonar beam returned from it within "
        "the last STEPS steps (0: at this step; default: no such rule)",
    )
    p.add_argument(
        "--oracle-smoothness",
        type=float,
        default=None,
        help="the planner's cost per squared change of its limit-scaled action per step "
        f"(default {dc.oracle.smoothness}; smoother labels are easier to imitate)",
    )
    p.add_argument(
        "--oracle-flow-radius",
        type=float,
        default=None,
        help="the planner knows the current only within this many metres of the USV (beyond: the current "
        "at the nearest point of that disc; default: the whole field; 2.5 is about what the flow grid shows)",
    )
    p.add_argument(
        "--oracle-no-warm-start",
        action="store_true",
        default=None,
        help="the planner searches afresh every step instead of from its last plan, so that each label "
        "follows from the present state and the last action, not from the planner's own past",
    )
    p.add_argument(
        "--oracle-clearance",
        type=float,
        default=None,
        help=f"the planner's soft margin around obstacles, metres (default {dc.oracle.clearance})",
    )
    p.add_argument(
        "--student-noise",
        type=float,
        default=None,
        help="std of the noise added to the student's actions while it drives, in units of the action "
        f"limit (default {dc.student_noise}): it visits, and is labelled in, states off its own path",
    )
    p.add_argument("--out", type=Path, help="run directory")
    p.add_argument("--resume", type=Path, help="continue the run in this directory")
    # these also apply to the rounds a resumed run has still to do
    p.add_argument(
        "--rounds", type=int, default=None, help=f"rounds in all, round 0 included (default {dc.rounds})"
    )
    p.add_argument(
        "--round-labels",
        type=int,
        default=None,
        help=f"steps of each later round (default {dc.round_labels})",
    )
    p.add_argument(
        "--grad-steps",
        type=int,
        default=None,
        help=f"gradient steps after each round (default {dc.grad_steps})",
    )
    p.add_argument(
        "--lr", type=float, default=None, help=f"Adam learning rate of the fits (default {dc.learning_rate})"
    )
    p.add_argument(
        "--lr-schedule",
        choices=LR_SCHEDULES,
        default=None,
        help=f"learning rate within each round's fit (default {dc.lr_schedule}; cosine: from --lr down to "
        "--min-lr over the round's steps)",
    )
    p.add_argument(
        "--min-lr",
        type=float,
        default=None,
        help=f"end of the cosine schedule (default {dc.min_learning_rate})",
    )
    p.add_argument(
        "--first-driver-rounds",
        type=int,
        default=None,
        help=f"rounds the --first-driver drives, from round 0 (default {dc.first_driver_rounds})",
    )
    p.add_argument(
        "--round-grad-steps",
        type=_int_list,
        default=None,
        metavar="N,N,...",
        help="gradient steps of rounds 0, 1, ... (then --grad-steps): 0,0,0,16000 gathers four rounds and "
        "fits once on all of them",
    )
    p.add_argument(
        "--label-threads",
        type=int,
        default=None,
        help="threads that run the planner (default 1). A new run given this flag seeds each plan from its "
        "episode and step, so its labels are the same for any thread count",
    )
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    p.set_defaults(func=_run)


def _int_list(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: give whole numbers separated by commas") from exc


def _run(args: argparse.Namespace) -> int:
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    later = {
        k: v
        for k, v in (
            ("rounds", args.rounds),
            ("round_labels", args.round_labels),
            ("grad_steps", args.grad_steps),
            ("learning_rate", args.lr),
            ("lr_schedule", args.lr_schedule),
            ("min_learning_rate", args.min_lr),
            ("first_driver_rounds", args.first_driver_rounds),
            ("round_grad_steps", args.round_grad_steps),
            ("label_threads", args.label_threads),
        )
        if v is not None
    }
    if args.resume is not None:
        if args.out is not None and Path(args.out) != Path(args.resume):
            raise ConfigError("--resume continues a run in place: drop --out or give the same directory")
        fixed = [
            name
            for name, v in (
                ("--arch", args.arch),
                ("--node-heads", args.node_heads),
                ("--node-layers", args.node_layers),
                ("--head-hidden", args.head_hidden),
                ("--test-set", args.test_set),
                ("--seed", args.seed),
                ("--first-labels", args.first_labels),
                ("--num-envs", args.num_envs),
                ("--student-noise", args.student_noise),
                ("--first-driver", args.first_driver),
                ("--oracle-sense-radius", args.oracle_sense_radius),
                ("--oracle-predict", args.oracle_predict),
                ("--oracle-static-sense-radius", args.oracle_static_sense_radius),
                ("--oracle-static-sonar-memory", args.oracle_static_sonar_memory),
                ("--oracle-smoothness", args.oracle_smoothness),
                ("--oracle-no-warm-start", args.oracle_no_warm_start),
                ("--oracle-flow-radius", args.oracle_flow_radius),
                ("--oracle-clearance", args.oracle_clearance),
            )
            if v is not None
        ]
        if fixed:
            raise ConfigError(
                f"{', '.join(fixed)}: a resumed run keeps its checkpoint's; drop them (or start a new run)"
            )
        d = distill(args.resume, resume=True, overrides=later)
        out = args.resume
    else:
        if args.out is None:
            raise ConfigError("give --out DIR (or --resume DIR)")
        cfg = dataclasses.replace(
            DistillConfig(),
            **later,
            **{
                k: v
                for k, v in (
                    ("first_round_labels", args.first_labels),
                    ("num_envs", args.num_envs),
                    ("student_noise", args.student_noise),
                    ("first_driver", args.first_driver),
                )
                if v is not None
            },
        )
        oracle: dict[str, Any] = {}
        for flag, key, positive in (
            ("--oracle-sense-radius", "sense_radius", True),
            ("--oracle-static-sense-radius", "static_sense_radius", True),
            ("--oracle-clearance", "clearance", False),
            ("--oracle-smoothness", "smoothness", False),
            ("--oracle-flow-radius", "flow_radius", False),
        ):
            v = getattr(args, flag[2:].replace("-", "_"))
            if v is None:
                continue
            if not (v > 0 if positive else v >= 0):
                raise ConfigError(f"{flag} {v}: give a value {'> 0' if positive else '>= 0'}")
            oracle[key] = float(v)
        if args.oracle_static_sonar_memory is not None:  # OracleConfig checks it
            oracle["static_sonar_memory"] = int(args.oracle_static_sonar_memory)
        if args.oracle_no_warm_start:
            oracle["warm_start"] = False
        if args.oracle_predict is not None:
            oracle["predict"] = args.oracle_predict
        if args.label_threads is not None:
            oracle["per_step_seeds"] = True
        if oracle:
            cfg = dataclasses.replace(cfg, oracle=dataclasses.replace(cfg.oracle, **oracle))
        d = distill(
            args.out,
            arch=args.arch or "marineformer",
            test_set=args.test_set or "test-2",
            seed=args.seed or 0,
            cfg=cfg,
            net_cfg=NetworkConfig(arch=args.arch or "marineformer", **node_options(args)),
        )
        out = args.out
    print(json.dumps({"out": str(out), "rounds": d.round, "labels": d.data.size, "env_steps": d.env_steps}))
    return 0
