"""The training commands above every trainer: ``marineformer train`` (PPO and the off-policy
algorithms, by ``[run] algo`` / ``--algo``) and ``marineformer distill``.

Each parses its recipe (``--config`` / ``--set``, :mod:`marineformer.recipes`) and options into the
trainer's configs and hands them to it: :func:`marineformer.train.ppo.train`,
:func:`marineformer.train.offpolicy.train_offpolicy`, :func:`marineformer.train.distill.distill`. The
run layer they share (run directories, checkpoints on wall clock, pieces, SIGTERM, resume) is
:mod:`marineformer.train.runs`. The trainers' module docstrings are the commands' help.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Any

import torch

from marineformer.algos.distill import DistillConfig
from marineformer.algos.offpolicy import ALGOS, OffPolicyConfig
from marineformer.algos.ppo import PPOConfig
from marineformer.errors import CheckpointError, ConfigError, RunInterrupted
from marineformer.nn.marineformer import NetworkConfig
from marineformer.policies.catalog import DISTILL_METHODS, PPO_METHODS
from marineformer.policies.checkpoints import (
    read_checkpoint,
    resolve_checkpoint,
)
from marineformer.recipes import add_config_options, add_recipe_options
from marineformer.train.distill import __doc__ as _DISTILL_DOC
from marineformer.train.distill import distill
from marineformer.train.offpolicy import train_offpolicy
from marineformer.train.ppo import train
from marineformer.train.runs import CHECKPOINT_MINUTES, check_out, check_run, run_settings, sigterm_interrupts

__all__ = ["NODE_OPTIONS", "add_node_options", "node_options", "recipe_configs", "recipe_record", "register_cli"]


# the network options of a command that builds a new network (--d-model, ...: [network] keys)
NODE_OPTIONS = ("node_heads", "node_layers", "head_hidden", "d_model", "node_hidden", "tau", "d_ff")


# --------------------------------------------------------------------------- distill: recipes and the CLI

# a distill recipe's [run] keys and their defaults
DISTILL_RUN_DEFAULTS: dict[str, Any] = {
    "arch": "marineformer",
    "test_set": "test-2",
    "seed": 0,
    "threads": 0,
    "checkpoint_minutes": 10.0,
    "device": "cpu",
    "compile": False,
}


def recipe_configs(recipe: dict[str, Any]) -> tuple[dict[str, Any], DistillConfig, NetworkConfig]:
    """A distill recipe's [run] settings (over :data:`DISTILL_RUN_DEFAULTS`), its DistillConfig (the planner
    from [oracle]: :func:`~marineformer.algos.distill.teacher_oracle`) and the student's NetworkConfig.

    Every key is checked: an unknown table or key, a wrong type or a value out of range is one
    ConfigError naming it. A recipe that sets ``distill.label_threads`` gets per-step seeds
    (``oracle.per_step_seeds = true``, its labels the same for any thread count) unless [oracle]
    says otherwise.
    """
    from marineformer.algos.distill import teacher_configs
    from marineformer.recipes import build_dataclass, check_layout

    run = check_layout(
        recipe, "distill", set(DISTILL_RUN_DEFAULTS), other_tables=("oracle", "network", "sensors")
    )
    for table in ("distill", "oracle", "network", "sensors"):
        if not isinstance(recipe.get(table, {}), dict):
            raise ConfigError(f"[{table}] should be a table")
    settings = {**DISTILL_RUN_DEFAULTS, **run}
    check_run(settings)  # every type and range
    arch = settings["arch"]
    if arch not in DISTILL_METHODS:
        raise ConfigError(f"run.arch={arch!r} is invalid: allowed {', '.join(sorted(DISTILL_METHODS))}")
    values = dict(recipe.get("distill", {}))
    for key in ("oracle", "mpc"):
        if key in values:
            raise ConfigError(
                f'distill.{key}: give the teacher\'s settings as the [oracle] table (teacher = "...")'
            )
    oracle_values = dict(recipe.get("oracle", {}))
    if "label_threads" in values and oracle_values.get("teacher") != "mpc":
        oracle_values.setdefault("per_step_seeds", True)
    oracle, mpc = teacher_configs(oracle_values)
    cfg: DistillConfig = build_dataclass(
        DistillConfig, "distill", values, base=DistillConfig(oracle=oracle, mpc=mpc)
    )
    net_values = dict(recipe.get("network", {}))
    if net_values.get("arch", arch) != arch:
        raise ConfigError(
            f"network.arch={net_values['arch']!r} but run.arch={arch!r}: give the student's architecture "
            "once, as run.arch (or --arch)"
        )
    net_cfg: NetworkConfig = build_dataclass(NetworkConfig, "network", {**net_values, "arch": arch})
    return settings, cfg, net_cfg


def recipe_record(
    file: Path | str | None,
    sets: list[str],
    settings: dict[str, Any],
    cfg: DistillConfig,
    net_cfg: NetworkConfig,
    teacher: str,
) -> dict[str, Any]:
    """What a run's checkpoints record of its recipe: the file, the ``--set`` items and the resolved
    tables (a recipe of their own: :func:`recipe_configs` of them builds the same configs)."""
    distill_values = cfg.to_dict()
    oracle = distill_values.pop("oracle")
    mpc = distill_values.pop("mpc")
    if mpc is not None:  # the MPC teacher's table holds its settings
        oracle = {k: v for k, v in mpc.items() if not k.startswith("shield_")}
    network = {k: v for k, v in net_cfg.to_dict().items() if k != "arch"}  # arch is run.arch
    return {
        "file": str(file) if file is not None else None,
        "set": list(sets),
        "run": dict(settings),
        "distill": distill_values,
        "oracle": {"teacher": teacher, **oracle},
        "network": network,
    }


# (option dest, recipe table, key) of the options a new run takes; a resumed run keeps its own
_NEW_RUN_OPTIONS: tuple[tuple[str, str, str], ...] = (
    ("arch", "run", "arch"),
    ("test_set", "run", "test_set"),
    ("seed", "run", "seed"),
    ("teacher", "oracle", "teacher"),
    ("first_labels", "distill", "first_round_labels"),
    ("num_envs", "distill", "num_envs"),
    ("chunk_episodes", "distill", "chunk_episodes"),
    *((k, "network", k) for k in NODE_OPTIONS),
)
# (option dest, [distill] key) of the options that also apply to the rounds a resumed run has still to do
_LATER_OPTIONS: tuple[tuple[str, str], ...] = (
    ("rounds", "rounds"),
    ("round_labels", "round_labels"),
    ("grad_steps", "grad_steps"),
    ("lr", "learning_rate"),
    ("batch", "batch"),
    ("window", "window"),
    ("lr_schedule", "lr_schedule"),
    ("min_lr", "min_learning_rate"),
    ("round_grad_steps", "round_grad_steps"),
    ("label_threads", "label_threads"),
    ("label_workers", "label_workers"),
    ("fit_checkpoint_steps", "fit_checkpoint_steps"),
    ("restart_steps", "restart_steps"),
    ("agree_threshold", "agree_threshold"),
)

# option dest -> [distill] key of the generated DistillConfig options
_OPTION_DESTS = {
    **{d: k for d, t, k in _NEW_RUN_OPTIONS if t == "distill"},
    **dict(_LATER_OPTIONS),
}


def register_distill_cli(subparsers: argparse._SubParsersAction) -> None:
    from marineformer.algos.distill import MPC_TEACHER, TEACHERS
    from marineformer.recipes import add_config_options, add_recipe_options

    p = subparsers.add_parser(
        "distill",
        help="DAgger of a sensor-only student from the privileged planner (recipes, checkpoints, resume)",
        description=_DISTILL_DOC,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_recipe_options(
        p,
        "a recipe (TOML, e.g. configs/mf-dagger.toml): tables [run], [distill], [oracle], [network]; "
        "the options below override it (default: none, the defaults shown here)",
        "--set oracle.clearance=0.6 or --set distill.rounds=3",
    )
    # new-run settings (a resumed run keeps its checkpoint's)
    p.add_argument(
        "--teacher",
        choices=sorted([*TEACHERS, MPC_TEACHER]),
        default=None,
        help="who labels (oracle.teacher): the planner knowing privileged, the whole world, or sensor, "
        "only what the student's sensors show; mpc, the sensor-only MPC planning from the observations "
        "alone (default privileged)",
    )
    p.add_argument(
        "--arch", choices=sorted(DISTILL_METHODS), default=None, help="the student (default marineformer)"
    )
    add_node_options(p)
    p.add_argument("--test-set", default=None, help="scene distribution (training seeds) (default test-2)")
    p.add_argument("--seed", type=int, default=None, help="seed of the run (default 0)")
    p.add_argument("--out", type=Path, default=None, help="run directory of a new run (default: none)")
    p.add_argument(
        "--resume", type=Path, default=None, help="continue the run in this directory (default: none)"
    )
    # generated from DistillConfig's fields (their comments are the help): the first two set up a new
    # run, the others also apply to the rounds a resumed run has still to do
    group = p.add_argument_group("distillation (the [distill] table of a recipe)")
    add_config_options(
        group,
        DistillConfig,
        "distill",
        list(_OPTION_DESTS.values()),
        aliases={k: "--" + d.replace("_", "-") for d, k in _OPTION_DESTS.items() if d != k},
        dests={k: d for d, k in _OPTION_DESTS.items()},
    )
    p.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch CPU threads (default 0: torch's default; a resumed run: its recipe's)",
    )
    p.add_argument(
        "--device",
        default=None,
        help="where the student's fits run (run.device): cpu, cuda, cuda:N or auto (CUDA when torch sees "
        "one); collections stay on the CPU (default cpu; a resumed run: its recipe's)",
    )
    p.add_argument(
        "--compile",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="run the fit's forward and loss through torch.compile (run.compile; default off; a resumed "
        "run: its recipe's)",
    )
    p.add_argument(
        "--address",
        default=None,
        help="Ray cluster of the label workers (distill.label_workers > 1), e.g. auto or HOST:6379 "
        "(default: a local Ray instance)",
    )
    p.add_argument(
        "--no-progress",
        action="store_true",
        help="no bar of the labelled steps while collecting (the JSON line of each round is still printed; "
        "default: the bar)",
    )
    p.set_defaults(func=_distill_main)


def _distill_main(args: argparse.Namespace) -> int:
    """``marineformer distill``; SIGTERM stops it like Ctrl-C: at the next safe point, the run saved,
    :class:`~marineformer.errors.RunInterrupted` naming what (one line, exit status 130)."""
    try:
        with sigterm_interrupts():
            return _run_distill(args)
    except KeyboardInterrupt:  # not deferred (a second Ctrl-C, or before the run's loop): say what is kept
        run = args.resume if args.resume is not None else args.out
        try:
            kept = None if run is None else resolve_checkpoint(run)
        except CheckpointError:
            kept = None
        if kept is None:
            raise  # nothing was saved
        raise RunInterrupted(
            f"at once: the work since {kept} was not saved{_chunks_kept(Path(run))}; continue with marineformer "
            f"distill --resume {run}"
        ) from None


def _chunks_kept(run: Path) -> str:
    """", except N chunks of round R's collection" where a chunked collection had saved some (a chunk
    is done once its record is written, after its arrays)."""
    folders = sorted((run / "data").glob("round-*.chunks"))
    if not folders:
        return ""
    n = 0
    while (folders[-1] / f"chunk-{n:05d}.json").is_file():
        n += 1
    r = int(folders[-1].name[len("round-") : -len(".chunks")])
    return f", except the {n} finished chunks of round {r}'s collection (kept: not collected again)" if n else ""


def recorded_run(run: Path) -> dict[str, Any]:
    """The [run] table a run's latest checkpoint records of its recipe ({} for runs before recipes)."""
    recorded = read_checkpoint(resolve_checkpoint(run)).config.get("recipe") or {}
    return dict(recorded.get("run", {}))


def _run_distill(args: argparse.Namespace) -> int:
    """``marineformer distill``: a new run from recipe < --set < options, or ``--resume`` of one."""
    later = {key: getattr(args, dest) for dest, key in _LATER_OPTIONS if getattr(args, dest) is not None}
    if args.resume is not None:
        if args.config is not None or args.set:
            raise ConfigError(
                "a resumed run keeps its recorded recipe: drop --config / --set (options such as --rounds "
                "may change the rounds still to do)"
            )
        if args.out is not None and Path(args.out) != Path(args.resume):
            raise ConfigError("--resume continues a run in place: drop --out or give the same directory")
        fixed = [
            "--" + dest.replace("_", "-")
            for dest, _, _ in _NEW_RUN_OPTIONS
            if getattr(args, dest) is not None
        ]
        if fixed:
            raise ConfigError(
                f"{', '.join(fixed)}: a resumed run keeps its checkpoint's; drop them (or start a new run)"
            )
        out = args.resume
        recorded = recorded_run(out)
        threads = args.threads
        if threads is None:  # the recorded recipe's (runs written before recipes: torch's default)
            threads = int(recorded.get("threads", 0))
        if threads > 0:
            torch.set_num_threads(threads)
        d = distill(
            out,
            resume=out,
            overrides=later,
            progress_bar=not args.no_progress,
            address=args.address,
            checkpoint_minutes=float(recorded.get("checkpoint_minutes", 10.0)),
            device=args.device if args.device is not None else recorded.get("device", "cpu"),
            compile=args.compile if args.compile is not None else bool(recorded.get("compile", False)),
        )
    else:
        from marineformer.recipes import apply_sets, load_recipe

        new = check_out(args.out, None)
        recipe = apply_sets(load_recipe(args.config) if args.config is not None else {}, list(args.set))
        given = [(t, k, getattr(args, dest)) for dest, t, k in _NEW_RUN_OPTIONS]
        given += [("distill", key, value) for key, value in later.items()]
        given += [("run", "threads", args.threads), ("run", "device", args.device)]
        given += [("run", "compile", args.compile)]
        for table, key, value in given:  # the options given override the recipe and its --set
            if value is None:
                continue
            values = recipe.get(table, {})
            if not isinstance(values, dict):
                raise ConfigError(f"[{table}] should be a table")
            recipe[table] = {**values, key: value}
        settings, cfg, net_cfg = recipe_configs(recipe)
        teacher = str(recipe.get("oracle", {}).get("teacher", "privileged"))
        from marineformer.recipes import sensor_config

        sensors = sensor_config(recipe)  # [sensors] (the memory features); the test set's env otherwise
        env_cfg = None
        if sensors is not None:
            from marineformer.config import env_config_for

            env_cfg = env_config_for(settings["test_set"]).replace(sensors=sensors).validate()
        if settings["threads"] > 0:
            torch.set_num_threads(settings["threads"])
        d = distill(
            new,
            arch=settings["arch"],
            test_set=settings["test_set"],
            seed=settings["seed"],
            cfg=cfg,
            net_cfg=net_cfg,
            progress_bar=not args.no_progress,
            address=args.address,
            checkpoint_minutes=float(settings["checkpoint_minutes"]),
            device=settings["device"],
            compile=settings["compile"],
            env_cfg=env_cfg,
            recipe=recipe_record(args.config, list(args.set), settings, cfg, net_cfg, teacher)
            | ({"sensors": dict(recipe["sensors"])} if sensors is not None else {}),
        )
        out = new
    print(json.dumps({"out": str(out), "rounds": d.round, "labels": d.data.size, "env_steps": d.env_steps}))
    return 0


# --------------------------------------------------------------------------- train: PPO and off-policy


def register_train_cli(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "train",
        help="train a policy: PPO, or off-policy SAC, TD3, DQN, IQN, AC-IQN (recipes, checkpoints, resume)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--algo",
        choices=["ppo", *ALGOS],
        default=None,
        help="ppo (default), or off-policy: sac / td3, and dqn / iqn / aciqn (Lin et al.'s agents, "
        "with --arch lin) (marineformer.train.offpolicy)",
    )
    add_recipe_options(
        p,
        "a recipe of configs/ (TOML): its [run] table and config tables; options given here override it",
        "--set offpolicy.batch=64 (off-policy runs)",
    )
    p.add_argument(
        "--arch",
        choices=sorted(PPO_METHODS),
        default=None,
        help="default marineformer (or the resumed run's)",
    )
    p.add_argument("--test-set", default=None, help="scene distribution to train on (default test-2)")
    p.add_argument(
        "--steps",
        type=int,
        default=None,
        help="total env steps, incl. a resumed run's (default 1,000,000; a resumed run: its recorded total)",
    )
    p.add_argument("--seed", type=int, default=None, help="training seed (default 0)")
    p.add_argument("--out", type=Path, help="run directory (default: the --resume directory)")
    p.add_argument("--resume", type=Path, help="continue from this run directory's latest checkpoint")
    p.add_argument("--num-envs", type=int, default=None, help="parallel envs (default 64 or the resumed)")
    p.add_argument(
        "--checkpoint-every", type=int, default=None, help="env steps between checkpoints (default 100,000)"
    )
    add_node_options(p)
    # PPO's settings of a new run, one option per PPOConfig field (a resumed run keeps its checkpoint's)
    ppo_opts = p.add_argument_group("PPO (the [ppo] table of a recipe; a resumed run keeps its own)")
    add_config_options(ppo_opts, PPOConfig, "ppo", aliases=PPO_ALIASES)
    p.add_argument(
        "--init",
        type=Path,
        help="new run starting from this checkpoint's weights (e.g. `marineformer distill`)",
    )
    p.add_argument(
        "--init-log-std", type=float, default=None, help="with --init: the actor's starting log-std"
    )
    p.add_argument(
        "--demo-episodes",
        type=int,
        default=None,
        help="episodes of the sensor-only MPC collected as demonstrations (PPO: for --bc-coef; default 0)",
    )
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    add_run_device_options(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run_train)


def add_run_device_options(p: argparse.ArgumentParser) -> None:
    """``--device``, ``--compile`` and ``--checkpoint-minutes`` (the [run] keys device, compile and
    checkpoint_minutes of every algorithm's recipe)."""
    p.add_argument(
        "--device",
        default=None,
        metavar="DEVICE",
        help="where the networks train: auto (CUDA when torch sees a GPU, else the CPU), cpu, cuda or "
        "cuda:N; the world always runs on the CPU (run.device; default cpu; a resumed run uses this "
        "option, not the device it was recorded with)",
    )
    p.add_argument(
        "--compile",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="run the update step's forward and loss through torch.compile (run.compile; default "
        "false; on the CPU it needs a C++ compiler; compiling takes a while at the first updates)",
    )
    p.add_argument(
        "--checkpoint-minutes",
        type=float,
        default=None,
        metavar="X",
        help=f"also write a checkpoint whenever X minutes of wall clock passed since the last one "
        f"(run.checkpoint_minutes; default {CHECKPOINT_MINUTES:g}; 0: only every --checkpoint-every steps)",
    )


def _run_train(args: argparse.Namespace) -> int:
    """``marineformer train``; SIGTERM (``kill PID``) stops it like Ctrl-C: a checkpoint, then one line."""
    with sigterm_interrupts():
        return _train_command(args)


def _train_command(args: argparse.Namespace) -> int:
    """The recipe (recipe < --set) and a resumed run's checkpoint config are read here, once, and
    handed to the PPO or the off-policy path."""
    resumed_cfg = read_checkpoint(resolve_checkpoint(args.resume)).config if args.resume is not None else None
    resumed = None if resumed_cfg is None else str(resumed_cfg.get("algo", "ppo"))
    if args.algo is not None and resumed is not None and args.algo != resumed:
        raise ConfigError(f"--algo {args.algo} but the run in {args.resume} is a {resumed} run: drop --algo")
    args.algo = args.algo or resumed
    recipe: dict[str, Any] = {}
    if args.config is not None or args.set:
        from marineformer.recipes import apply_sets, load_recipe

        recipe = apply_sets(load_recipe(args.config) if args.config is not None else {}, list(args.set))
        args.algo = args.algo or recipe.get("run", {}).get("algo")
    if (args.algo or "ppo") != "ppo":
        return _offpolicy_command(args, recipe, resumed_cfg)
    if recipe:
        _recipe_into_args(recipe, args)
    if args.steps is None and resumed_cfg is not None:  # the run's recorded total (and so its schedule)
        recorded = resumed_cfg.get("steps")
        if recorded is None:
            raise ConfigError(
                f"the run in {args.resume} records no total step count (an older run): give --steps N"
            )
        args.steps = int(recorded)
    if args.steps is None:
        args.steps = 1_000_000
    args.test_set = args.test_set or "test-2"
    args.checkpoint_every = args.checkpoint_every or 100_000
    out = check_out(args.out, args.resume)
    check_run(  # every type and range of the run's settings, from the recipe or the options
        {k: getattr(args, k, None) for k in PPO_RUN_KEYS} | {"init": str(args.init) if args.init else None}
    )
    device, compile, checkpoint_minutes = run_settings(
        "cpu" if args.device is None else args.device,
        False if args.compile is None else args.compile,
        CHECKPOINT_MINUTES if args.checkpoint_minutes is None else args.checkpoint_minutes,
    )
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    args.seed = 0 if args.seed is None else args.seed
    from marineformer.recipes import build_dataclass, config_options

    overrides = config_options(args, "ppo", [f.name for f in dataclasses.fields(PPOConfig)])
    if args.resume and overrides:
        raise ConfigError(
            f"{', '.join('ppo.' + k for k in overrides)}: a resumed run keeps its checkpoint's PPO settings; "
            "drop these options (or start a new run with --out)"
        )
    if args.init_log_std is not None and args.init is None:
        raise ConfigError("--init-log-std needs --init")

    ppo_cfg = build_dataclass(PPOConfig, "ppo", {**recipe.get("ppo", {}), **overrides})
    net_cfg = build_dataclass(
        NetworkConfig,
        "network",
        {**recipe.get("network", {}), "arch": args.arch or "marineformer", **node_options(args)},
    )
    if ppo_cfg.bc_coef > 0 and not args.demo_episodes and args.resume is None:
        raise ConfigError("ppo.bc_coef > 0 clones demonstrations: give --demo-episodes N (run.demo_episodes)")
    from marineformer.recipes import reward_config, sensor_config

    reward, sensors = reward_config(recipe), sensor_config(recipe)
    env_cfg = None
    if (reward is not None or sensors is not None) and args.resume is None:
        from marineformer.config import env_config_for as _env_for

        env_cfg = _env_for(args.test_set)
        if reward is not None:  # the recipe's [reward] table (ablations of the reward terms)
            env_cfg = env_cfg.replace(reward=reward)
        if sensors is not None:  # the recipe's [sensors] table (the memory features)
            env_cfg = env_cfg.replace(sensors=sensors)
        env_cfg = env_cfg.validate()
    ppo = train(
        out,
        env_cfg=env_cfg,
        arch=args.arch,
        test_set=args.test_set,
        steps=args.steps,
        seed=args.seed,
        num_envs=args.num_envs,
        checkpoint_every=args.checkpoint_every,
        resume=args.resume,
        ppo_cfg=None if args.resume else ppo_cfg,
        net_cfg=None if (args.resume or args.init) else net_cfg,
        progress=not args.no_progress,
        init=args.init,
        init_log_std=args.init_log_std,
        demo_episodes=args.demo_episodes or 0,
        recipe={"file": str(args.config) if args.config else None, "set": list(args.set)} if recipe else None,
        device=device,
        compile=compile,
        checkpoint_minutes=checkpoint_minutes,
    )
    print(json.dumps({"out": str(out), "num_timesteps": ppo.num_timesteps, "n_updates": ppo.n_updates}))
    return 0


# the short forms the PPO options had before they were generated from PPOConfig (still accepted)
PPO_ALIASES = {
    "learning_rate": "--lr",
    "n_steps": "--rollout-steps",
    "critic_warmup_updates": "--critic-warmup",
}


PPO_RUN_KEYS = {
    "algo", "arch", "test_set", "steps", "seed", "num_envs", "checkpoint_every", "init",
    "init_log_std", "threads", "demo_episodes", "device", "compile", "checkpoint_minutes",
}  # fmt: skip


# [run] keys whose command-line option is unset only when None (false and 0 are values of theirs)
_NONE_UNSET = {"device", "compile", "checkpoint_minutes"}


def _recipe_into_args(recipe: dict[str, Any], args: argparse.Namespace) -> None:
    """A PPO recipe's [run] values where the command line gave none (options override the recipe)."""
    from marineformer.recipes import check_layout

    run = check_layout(recipe, "ppo", PPO_RUN_KEYS)
    for key, value in run.items():
        if key == "algo":
            continue
        if key in ("init",):
            value = Path(value)
        current = getattr(args, key, None)
        if current is None or (key not in _NONE_UNSET and current == 0):
            setattr(args, key, value)


OFFPOLICY_RUN_DEFAULTS: dict[str, Any] = {
    "algo": "sac",
    "test_set": "test-2",
    "steps": 500_000,
    "seed": 0,
    "num_envs": 16,
    "init": None,
    "checkpoint_every": 50_000,
    "threads": 0,
    "device": "cpu",
    "compile": False,
    "checkpoint_minutes": 10.0,
}


def _offpolicy_command(
    args: argparse.Namespace, recipe: dict[str, Any], resumed_cfg: dict[str, Any] | None
) -> int:
    """``marineformer train`` of an off-policy algorithm: ``recipe`` (recipe < --set) < options."""
    from marineformer.recipes import build_dataclass, check_layout

    run = check_layout(recipe, "offpolicy", set(OFFPOLICY_RUN_DEFAULTS))
    given = {
        "algo": args.algo,
        "test_set": args.test_set,
        "steps": args.steps,
        "seed": args.seed,
        "num_envs": args.num_envs,
        "init": str(args.init) if args.init is not None else None,
        "checkpoint_every": args.checkpoint_every,
        "threads": args.threads or None,
        "device": args.device,
        "compile": args.compile,
        "checkpoint_minutes": args.checkpoint_minutes,
    }
    settings = {**OFFPOLICY_RUN_DEFAULTS, **run, **{k: v for k, v in given.items() if v is not None}}
    if settings["algo"] not in ALGOS:
        raise ConfigError(
            f"[run] algo={settings['algo']!r} is not an off-policy algorithm {ALGOS}; PPO recipes run through "
            'marineformer train --config with [run] algo = "ppo"'
        )
    check_run(settings)  # every type and range
    from marineformer.train.ppo import run_settings

    device, compile, checkpoint_minutes = run_settings(
        settings["device"], settings["compile"], settings["checkpoint_minutes"]
    )
    resume = args.resume is not None
    out = check_out(args.out, args.resume)
    if resume and (args.config is not None or args.set):
        raise ConfigError(
            "a resumed run keeps its recorded recipe: drop --config / --set (--steps may extend it)"
        )
    if settings["threads"]:
        torch.set_num_threads(int(settings["threads"]))
    cfg = build_dataclass(
        OffPolicyConfig, "offpolicy", {**recipe.get("offpolicy", {}), "algo": settings["algo"]}
    )
    net_values = dict(recipe.get("network", {}))
    net_values.update({k: v for k, v in node_options(args).items() if v is not None})
    if args.arch is not None:
        net_values["arch"] = args.arch
    net_cfg = build_dataclass(NetworkConfig, "network", net_values) if net_values else None
    steps = settings["steps"]
    if resumed_cfg is not None and args.steps is None:
        steps = int(resumed_cfg.get("steps", steps))
    from marineformer.recipes import reward_config, sensor_config

    learner = train_offpolicy(
        out,
        reward=reward_config(recipe),
        sensors=sensor_config(recipe),
        algo=settings["algo"],
        test_set=settings["test_set"],
        steps=steps,
        seed=settings["seed"],
        num_envs=settings["num_envs"],
        cfg=cfg,
        net_cfg=net_cfg,
        init=settings["init"],
        resume=args.resume,
        checkpoint_every=settings["checkpoint_every"],
        device=device,
        compile=compile,
        checkpoint_minutes=checkpoint_minutes,
        progress=not args.no_progress,
        recipe={
            "file": str(args.config) if args.config else None,
            "set": list(args.set),
            "run": settings,
            "offpolicy": cfg.to_dict(),
            "network": (net_cfg.to_dict() if net_cfg else None),
        },
    )
    print(
        json.dumps({"out": str(out), "num_timesteps": learner.num_timesteps, "n_updates": learner.n_updates})
    )
    return 0


def register_cli(subparsers: argparse._SubParsersAction) -> None:
    """``marineformer train`` and ``marineformer distill``."""
    register_train_cli(subparsers)
    register_distill_cli(subparsers)




def add_node_options(parser: Any) -> None:
    """``--node-heads / --node-layers / --head-hidden / --d-model / --node-hidden / --tau / --d-ff`` for a
    CLI that builds a new network (generated from the fields: their comments are the help)."""
    group = parser.add_argument_group("network (the [network] table of a recipe; a new run only)")
    add_config_options(group, NetworkConfig, "network", NODE_OPTIONS, dests={k: k for k in NODE_OPTIONS})


def node_options(args: Any) -> dict[str, Any]:
    """The node options given on the command line (for ``NetworkConfig(**...)``)."""
    return {k: getattr(args, k) for k in NODE_OPTIONS if getattr(args, k) is not None}
