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
the optimizer, and the data of the finished rounds. Every finished round keeps its
checkpoint: ``--branch RUN --branch-round R --out NEW`` starts a run that goes on from RUN's
student after round R (its data linked, its history and wall clock carried over) with the
later settings given anew, e.g. a longer last fit. With ``--fit-checkpoint-steps N``
a checkpoint ``checkpoints/round-0004-step-0002000`` (and a progress line) is also
written every N gradient steps inside a fit, with the round's data: a killed run
then resumes inside the fit and ends as if it had not been stopped. Ctrl-C (SIGINT) stops at
the next gradient step with such a checkpoint of the steps done, or, during a collection
(which cannot be saved midway), keeps the checkpoint of the round's start (``checkpoints/start``
before round 0) and drops the round's labels so far; either way ``--resume DIR`` continues the
run (a second Ctrl-C stops at once, without saving). The student checkpoint
loads like any trained policy (``marineformer eval --method mf-dagger --checkpoint
DIR``) and ``marineformer train --init DIR`` fine-tunes it with PPO. See
:mod:`marineformer.algos.distill` for the method and :mod:`marineformer.oracle`
for the teacher.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import shutil
import signal
import sys
import threading
import time
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from marineformer.algos.distill import FIT_PRECISIONS, LR_SCHEDULES, DistillConfig, Distiller, Stopped
from marineformer.config import EnvConfig, env_config_for
from marineformer.errors import CheckpointError, ConfigError
from marineformer.nn.marineformer import (
    NODE_OPTIONS,
    NetworkConfig,
    add_node_options,
    build_actor_critic,
    node_options,
)
from marineformer.oracle import PREDICTIONS
from marineformer.policy import CHECKPOINT_FORMAT, build_from_checkpoint, read_checkpoint, resolve_checkpoint
from marineformer.spaces import obs_shapes

__all__ = ["branch", "distill", "read_round", "register_cli", "round_file", "write_checkpoint"]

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


def _save_data(run_dir: Path, d: Distiller, r: int, data_from: int) -> None:
    data_dir = run_dir / "data"
    data_dir.mkdir(parents=True, exist_ok=True)
    name = f"round-{r:04d}"
    tmp_npz = data_dir / f".{name}.tmp-{os.getpid()}.npz"
    np.savez(tmp_npz, **d.data.block(data_from, d.data.size))  # type: ignore[arg-type]
    os.replace(tmp_npz, data_dir / f"{name}.npz")


def round_file(run_dir: Path, r: int, need: str) -> Path:
    """``run_dir``'s stored labelled steps of round ``r``.

    A missing file raises a CheckpointError that ends in ``need`` (what the file is needed for).
    """
    f = run_dir / "data" / f"round-{r:04d}.npz"
    if not f.is_file():
        raise CheckpointError(f"{f} is missing: {need}")
    return f


def read_round(run_dir: Path, r: int, need: str) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """``run_dir``'s labelled steps of round ``r``: (observations by key, episode starts, labels).

    A missing or unreadable file raises a CheckpointError that ends in ``need``.
    """
    f = round_file(run_dir, r, need)
    try:
        with np.load(f, allow_pickle=False) as z:
            obs = {k[4:]: z[k] for k in z.files if k.startswith("obs.")}
            return obs, z["starts"], z["labels"]
    except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile) as exc:
        raise CheckpointError(f"{f} is unreadable ({exc}): {need}") from exc


def write_checkpoint(run_dir: Path, d: Distiller, meta: dict[str, Any], name: str) -> Path:
    """Write ``d``'s student, optimiser and run state as ``run_dir/checkpoints/<name>`` atomically.

    ``meta`` joins the config (``test_set``, ``seed``, ``num_envs`` at least: what loading needs);
    ``run_dir/latest.json`` then points at it, and the checkpoints from inside a fit before it go.
    """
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
    if d.fit_progress is not None:
        config["fit_progress"] = d.fit_progress
    (tmp / "config.json").write_text(json.dumps(config, indent=2))
    save_file(
        {k: v.detach().contiguous() for k, v in d.policy.state_dict().items()}, str(tmp / "model.safetensors")
    )
    save_file(opt_tensors, str(tmp / "optimizer.safetensors"))
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    _atomic_json(run_dir / "latest.json", {"checkpoint": f"checkpoints/{name}"})
    # keep every finished round (a few MB each: any round can be evaluated or branched from);
    # drop the checkpoints from inside a fit (and of the start, see distill) that this one supersedes
    for q in root.iterdir():
        if (q.name == "start" or q.name.startswith("round-") and "-step-" in q.name) and q != final:
            shutil.rmtree(q, ignore_errors=True)
    return final


def save_round(
    run_dir: Path, d: Distiller, meta: dict[str, Any], data_from: int, data_saved: bool = False
) -> Path:
    """Write the round's data slice (unless ``data_saved``) and a checkpoint of the student atomically."""
    if not data_saved:
        _save_data(run_dir, d, d.round - 1, data_from)
    return write_checkpoint(run_dir, d, meta, f"round-{d.round - 1:04d}")


def save_inside_fit(run_dir: Path, d: Distiller, meta: dict[str, Any]) -> Path:
    """Checkpoint of the round in progress, inside its fit (its data is written with the first one)."""
    part = d.fit_progress
    assert part is not None
    if not part.get("data_saved"):
        _save_data(run_dir, d, int(part["round"]), int(part["data_from"]))
        part["data_saved"] = True
    return write_checkpoint(run_dir, d, meta, f"round-{int(part['round']):04d}-step-{int(part['step']):07d}")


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
    part = cfg.get("fit_progress")
    for r in range(d.round + (part is not None)):  # a checkpoint inside a fit has that round's data too
        d.data.add_block(*read_round(run_dir, r, f"the run's data of round {r} is needed to resume it"))
    if d.data.size != int(cfg["labels"]):
        raise CheckpointError(
            f"{run_dir}/data holds {d.data.size} labelled steps, the checkpoint expects {cfg['labels']}"
        )
    # runs written before this was recorded had folded all their data into the normaliser
    d.normalised = int(cfg.get("normalised", d.data.size))
    d.rng = np.random.default_rng([d.seed, d.round])
    d.fit_progress = part
    return cfg


# the settings of a fit that a run resumed inside it must keep (its steps, draws and learning rates)
_FIT_FIELDS = (
    "learning_rate",
    "min_learning_rate",
    "lr_schedule",
    "batch",
    "window",
    "max_grad_norm",
    "fit_precision",
    "mirror_prob",
    "newest_share",
)


def _same_fit(old: DistillConfig, new: DistillConfig, r: int, step: int) -> None:
    """Refuse new settings that would change the fit a checkpoint is inside of (round ``r``)."""

    changed = [
        f"{f} {getattr(old, f)} -> {getattr(new, f)}"
        for f in _FIT_FIELDS
        if getattr(old, f) != getattr(new, f)
    ]
    n_old, n_new = old.grad_steps_of(r), new.grad_steps_of(r)
    if n_old != n_new:
        changed.insert(0, f"round {r}'s gradient steps {n_old} -> {n_new}")
    if changed:
        raise ConfigError(
            f"the run stopped inside round {r}'s fit (step {step} of {n_old}); {', '.join(changed)} would "
            "change that fit midway: resume with its settings (give later rounds theirs once it has ended)"
        )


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
    data_from: Path | str | None = None,
    data_rounds: int = 0,
    progress_bar: bool | None = None,
) -> Distiller:
    """Run (or ``resume``) a distillation in ``out``; see the module docstring.

    ``progress``: a JSON line per round (and per checkpoint inside a fit) on stdout;
    ``progress_bar`` (default: as ``progress``): a bar of each collection's labelled steps on stderr.
    Called from the main thread, a first Ctrl-C stops at the round's next safe point with
    :class:`marineformer.algos.distill.Stopped`, its ``detail`` naming what was saved.

    ``data_from`` / ``data_rounds`` (a new run): rounds 0..data_rounds-1 take the labelled steps of
    that run's rounds instead of collecting them. Only rounds that the planner or a fixed driver
    drove qualify (their states do not depend on the student), and the new run takes over that
    run's collection settings (planner, driver, envs, seed, scenes), its driver's budget and the
    rounds' recorded collection time: it is the run that would have collected the same labels.
    """
    from marineformer.vector_env import MarineNavVectorEnv

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    prior: dict[str, Any] | None = None
    source: dict[str, Any] | None = None
    if data_from is not None:
        if resume:
            raise ConfigError("data_from starts a new run; a resumed run keeps the data it has")
        data_from = Path(data_from)
        source = _reusable_source(data_from, data_rounds)
        src = DistillConfig.from_dict(source["distill"])
        cfg = dataclasses.replace(cfg or DistillConfig(), **{k: getattr(src, k) for k in _COLLECTION_FIELDS})
        env_cfg = EnvConfig.from_dict(source["env"])
        test_set, seed = source["test_set"], int(source["seed"])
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
    d.progress = progress if progress_bar is None else progress_bar
    wall = 0.0
    if resume:
        _restore(d, out)
        if d.fit_progress is not None and prior is not None:
            _same_fit(DistillConfig.from_dict(prior["distill"]), cfg, d.round, int(d.fit_progress["step"]))
        wall = float(prior["wall_clock_s"]) if prior else 0.0
        for group in d.optimizer.param_groups:  # the rounds to come use this run's (maybe new) rate
            group["lr"] = cfg.learning_rate
    meta: dict[str, Any] = {"test_set": test_set, "seed": seed, "num_envs": cfg.num_envs}
    if prior is not None and "data_from" in prior:
        meta["data_from"] = prior["data_from"]
    elif source is not None:
        meta["data_from"] = {"run": str(data_from), "rounds": data_rounds}
    if prior is not None and "branched_from" in prior:
        meta["branched_from"] = prior["branched_from"]
    if prior is not None and "init" in prior:
        meta["init"] = prior["init"]
    elif source is not None and "init" in source:
        meta["init"] = source["init"]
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
    last = [0.0, 0]  # fit time and step of the last checkpoint inside a fit (for its progress line)
    data_saved = [-1]  # the round whose data a checkpoint inside its fit has written
    fit_saved: list[Path] = []  # the last checkpoint inside a fit

    def inside_fit(dd: Distiller) -> None:
        assert dd.fit_progress is not None
        part = dd.fit_progress
        meta["wall_clock_s"] = wall + time.perf_counter() - t0
        fit_saved[:] = [save_inside_fit(out, dd, meta)]
        data_saved[0] = dd.round
        if progress:
            fit_s, k = float(part["fit_s"]), int(part["step"])
            rate = (k - last[1]) / (fit_s - last[0]) if fit_s > last[0] else math.nan
            line = {"round": dd.round, "fit_step": k, "of": dd.grad_steps_of(dd.round)}
            line |= {"loss": round(part["loss_sum"] / max(1, part["loss_steps"]), 4)}
            print(
                json.dumps(
                    line | {"steps_per_s": round(rate, 2), "wall_clock_s": round(meta["wall_clock_s"], 1)}
                ),
                flush=True,
            )
            last[:] = [fit_s, k]

    with _stop_on_sigint(d):
        while d.round < cfg.rounds:
            part = d.fit_progress
            before = d.data.size if part is None else int(part["data_from"])
            last[:] = [0.0, 0] if part is None else [float(part["fit_s"]), int(part["step"])]
            reuse = None
            if source is not None and d.round < data_rounds and part is None:
                reuse = _reused_round(Path(data_from or ""), source, d.round, out)
                wall += reuse[3]["collect_s"]  # the labels took that run this long to collect
                data_saved[0] = d.round
                if "episodes_started" not in reuse[3]:
                    # a run that did not record its episode count per round: later rounds take new episodes
                    d._episodes_started = max(d._episodes_started, int(source["episodes_started"]))
            fit_saved.clear()
            try:
                rec = d.run_round(on_fit_checkpoint=inside_fit, reuse=reuse)
            except Stopped as stop:
                now = d.fit_progress
                if now is not None and fit_saved:  # inside the fit: the steps done were just saved
                    stop.detail = (
                        f"in round {d.round}'s fit at step {now['step']} of {d.grad_steps_of(d.round)}; "
                        f"saved {fit_saved[-1]}"
                    )
                else:  # inside the collection: the run as it was at the round's start
                    if (out / "latest.json").is_file():
                        kept = resolve_checkpoint(out)
                    else:
                        meta["wall_clock_s"] = wall
                        kept = write_checkpoint(out, d, meta, "start")
                    stop.detail = (
                        f"in round {d.round}'s collection, which cannot be saved midway (its labels so far "
                        f"are dropped and the resumed run collects them anew); saved {kept}"
                    )
                raise
            meta["wall_clock_s"] = wall + time.perf_counter() - t0
            saved = data_saved[0] == d.round - 1 or (part is not None and bool(part.get("data_saved")))
            save_round(out, d, meta, before, data_saved=saved)
            if progress:
                print(
                    json.dumps(
                        {k: round(v, 4) for k, v in rec.items()}
                        | {"wall_clock_s": round(meta["wall_clock_s"], 1)}
                    ),
                    flush=True,
                )
    return d


@contextlib.contextmanager
def _stop_on_sigint(d: Distiller) -> Iterator[None]:
    """Inside: a first Ctrl-C sets ``d.stop`` (the round stops at its next safe point), a second one
    raises KeyboardInterrupt at once. Only in the main thread under Python's default SIGINT handler."""
    if (
        threading.current_thread() is not threading.main_thread()
        or signal.getsignal(signal.SIGINT) is not signal.default_int_handler
    ):
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        if d.stop:
            raise KeyboardInterrupt
        d.stop = True

    signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)


# what decides the states and labels of a round (a run that reuses another's labels takes these)
_COLLECTION_FIELDS = (
    "num_envs",
    "first_round_labels",
    "round_labels",
    "student_noise",
    "effective_labels",
    "oracle",
    "first_driver",
    "first_driver_rounds",
    "label_threads",
)


# the CLI's options (argparse names) that decide how a run collects, refused with --data-from
_RUN_COLLECTION_FLAGS = (
    "test_set",
    "seed",
    "first_labels",
    "num_envs",
    "student_noise",
    "first_driver",
    "round_labels",
    "first_driver_rounds",
    "label_threads",
)


def _reusable_source(run: Path, rounds: int) -> dict[str, Any]:
    """The latest checkpoint config of ``run``, if its rounds 0..rounds-1 can be reused."""
    cfg = read_checkpoint(resolve_checkpoint(run)).config
    if cfg.get("algo") != "distill":
        raise ConfigError(f"--data-from {run}: not a `marineformer distill` run")
    src = DistillConfig.from_dict(cfg["distill"])
    driven = src.first_driver_rounds if src.first_driver is not None else 1
    have = int(cfg["round"])
    if not 1 <= rounds <= min(have, driven):
        raise ConfigError(
            f"--data-rounds {rounds}: {run} has {have} finished rounds, of which rounds 0-{driven - 1} were "
            f"driven by {'its --first-driver' if src.first_driver else 'the planner'} (the student drove the "
            f"rest, so their states depend on that student): give 1..{min(have, driven)}"
        )
    return cfg


def _link(f: Path, dest: Path) -> None:
    """``dest`` as a hard link to ``f`` (the same file, no copy), or a copy where links fail."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    if dest.exists():
        dest.unlink()
    try:
        os.link(f, dest)
    except OSError:
        shutil.copyfile(f, dest)


def branch(run: Path | str, r: int, out: Path | str) -> None:
    """Make ``out`` a copy of ``run`` as it stood after round ``r``, ready for ``distill(out, resume=True)``.

    The round's checkpoint is copied and rounds 0..r's data linked, so the branch goes on from
    that student with the same data, optimiser state, history and wall clock, and the settings a
    resumed run may change (rounds, labels, gradient steps, learning rates) set anew: e.g. a
    longer last fit from a round another run went past. ``run`` is left as it is. A run with
    checkpoints inside its fits (``fit_checkpoint_steps`` > 0) reseeds every round, so its branch
    with unchanged settings repeats it exactly.
    """
    run, out = Path(run), Path(out)
    ckpt = run / "checkpoints" / f"round-{r:04d}"
    if not (ckpt / "config.json").is_file():
        kept = sorted(q.name for q in (run / "checkpoints").glob("round-*") if "-step-" not in q.name)
        raise CheckpointError(
            f"{ckpt} is missing: branch from a round {run} has a checkpoint of: {', '.join(kept) or 'none'} "
            "(runs written before every round was kept have only their last two)"
        )
    cfg = read_checkpoint(ckpt).config
    if cfg.get("algo") != "distill":
        raise CheckpointError(f"{ckpt} was not written by `marineformer distill`")
    if out.exists() and any(out.iterdir()):
        raise ConfigError(f"{out} is not empty: branch into a new directory (or --resume {out})")
    for i in range(int(cfg["round"])):
        _link(
            round_file(run, i, f"the branch needs {run}'s data of rounds 0-{r}"),
            out / "data" / f"round-{i:04d}.npz",
        )
    dest = out / "checkpoints" / ckpt.name
    shutil.copytree(ckpt, dest)
    branched = cfg | {"branched_from": {"run": str(run), "round": r}}
    (dest / "config.json").write_text(json.dumps(branched, indent=2))
    _atomic_json(out / "latest.json", {"checkpoint": f"checkpoints/{ckpt.name}"})


def _reused_round(
    run: Path, source: dict[str, Any], r: int, out: Path
) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, dict[str, float]]:
    """Round r's labelled steps of ``run`` (linked into ``out``'s data) and its record."""
    need = "--data-from needs the data of each reused round"
    f = round_file(run, r, need)
    _link(f, out / "data" / f.name)
    obs, starts, labels = read_round(run, r, need)
    rec = source["history"][r]
    if int(rec["labels"]) != int(labels.shape[0]):
        raise CheckpointError(
            f"{f} holds {labels.shape[0]} steps, its run's record says {int(rec['labels'])}"
        )
    return obs, starts, labels, rec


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
    p.add_argument(
        "--action-bins",
        type=int,
        default=None,
        metavar="K",
        help="the student's actor head: K bins per action dimension, trained by cross-entropy and "
        "decoded at the most likely bin (21 puts every planner manoeuvre on a bin; default 0: a "
        "regression head)",
    )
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
        "--oracle-temperature",
        type=float,
        default=None,
        metavar="T",
        help="label with the softmin average of the planner's candidates' first actions, weighted by "
        "exp(-(cost - best) / T), costs in steps (default 0: the best candidate's first action)",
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
    p.add_argument(
        "--data-from",
        type=Path,
        default=None,
        metavar="RUN",
        help="a new run whose first --data-rounds rounds take RUN's labelled steps instead of collecting "
        "them (rounds the planner or a --first-driver drove); it keeps RUN's planner, driver, envs, seed "
        "and scenes, and counts RUN's collection time and driver in its budget",
    )
    p.add_argument(
        "--data-rounds", type=int, default=None, metavar="N", help="with --data-from: how many rounds"
    )
    p.add_argument("--out", type=Path, help="run directory")
    p.add_argument("--resume", type=Path, help="continue the run in this directory")
    p.add_argument(
        "--branch",
        type=Path,
        default=None,
        metavar="RUN",
        help="with --branch-round R and --out NEW: a new run that goes on from RUN's student after round R "
        "(its data, optimiser, history and wall clock; RUN is left as it is), with the settings below anew",
    )
    p.add_argument("--branch-round", type=int, default=None, metavar="R", help="with --branch: the round")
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
        "--batch",
        type=int,
        default=None,
        metavar="B",
        help=f"windows per gradient step, each from its own random place in the data (default {dc.batch})",
    )
    p.add_argument(
        "--window",
        type=int,
        default=None,
        metavar="W",
        help=f"loss steps per window, after the student's context of --tau - 1 steps (default {dc.window}; "
        "consecutive steps are 0.25 s apart, so a long window adds steps much like the ones before)",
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
    p.add_argument(
        "--fit-checkpoint-steps",
        type=int,
        default=None,
        metavar="N",
        help="also write a checkpoint (and a progress line) every N gradient steps inside a fit, so that "
        "a killed run resumes there (default 0: after each round only)",
    )
    p.add_argument(
        "--fit-precision",
        choices=FIT_PRECISIONS,
        default=None,
        help=f"the fits' arithmetic (default {dc.fit_precision}; bf16: CPU autocast, the matrix products in "
        "bfloat16 on the CPU's BF16/AMX units, weights, optimiser and loss in float32; emulated, and "
        "several times slower, on a CPU without them, where a fit warns; `python bench/distill.py` "
        "times both)",
    )
    p.add_argument(
        "--mirror-prob",
        type=float,
        default=None,
        metavar="P",
        help="replace each window of a fit, with probability P, by its mirror image (the world reflected in "
        "the line that halves the uniform stream's attack-angle range; its labels mirrored with it): "
        f"states the planner never labelled, for free (default {dc.mirror_prob}: off)",
    )
    p.add_argument(
        "--newest-share",
        type=float,
        default=None,
        metavar="F",
        help="draw this share of each fit batch's windows from the newest round's labels alone (the states the "
        f"latest student drove through), the rest from all labels (default {dc.newest_share}: all from all)",
    )
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    p.add_argument(
        "--no-progress",
        action="store_true",
        help="no bar of the labelled steps while collecting (the JSON line of each round is still printed)",
    )
    p.set_defaults(func=_run)


def _int_list(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: give whole numbers separated by commas") from exc


def _run(args: argparse.Namespace) -> int:
    try:
        return _run_distill(args)
    except KeyboardInterrupt as exc:  # one line instead of a traceback (exit status 130, as for SIGINT)
        run = args.resume if args.resume is not None else args.out
        print(f"marineformer distill: {_interrupted(run, exc)}", file=sys.stderr)
        return 130


def _interrupted(run: Path | None, exc: KeyboardInterrupt) -> str:
    """What a Ctrl-C left of the run in ``run`` and how to go on."""
    go_on = f"continue with marineformer distill --resume {run}"
    if isinstance(exc, Stopped) and exc.detail:
        return f"interrupted {exc.detail}; {go_on}"
    try:
        kept = None if run is None else resolve_checkpoint(run)
    except CheckpointError:
        kept = None
    if kept is None:
        return "interrupted before its first checkpoint: nothing was saved; start the run again"
    return f"interrupted at once: the work since {kept} was not saved; {go_on}"


def _run_distill(args: argparse.Namespace) -> int:
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    later = {
        k: v
        for k, v in (
            ("rounds", args.rounds),
            ("round_labels", args.round_labels),
            ("grad_steps", args.grad_steps),
            ("learning_rate", args.lr),
            ("batch", args.batch),
            ("window", args.window),
            ("lr_schedule", args.lr_schedule),
            ("min_learning_rate", args.min_lr),
            ("first_driver_rounds", args.first_driver_rounds),
            ("round_grad_steps", args.round_grad_steps),
            ("label_threads", args.label_threads),
            ("fit_checkpoint_steps", args.fit_checkpoint_steps),
            ("fit_precision", args.fit_precision),
            ("mirror_prob", args.mirror_prob),
            ("newest_share", args.newest_share),
        )
        if v is not None
    }
    if (args.branch is None) != (args.branch_round is None):
        raise ConfigError("--branch RUN and --branch-round R go together: give both or neither")
    if args.branch is not None and (args.resume is not None or args.out is None):
        raise ConfigError("--branch RUN --branch-round R starts a new run: give --out NEW (and no --resume)")
    if args.resume is not None or args.branch is not None:
        if args.resume is not None and args.out is not None and Path(args.out) != Path(args.resume):
            raise ConfigError("--resume continues a run in place: drop --out or give the same directory")
        fixed = [
            name
            for name, v in (
                ("--arch", args.arch),
                *(("--" + k.replace("_", "-"), getattr(args, k)) for k in NODE_OPTIONS),
                ("--action-bins", args.action_bins),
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
                ("--oracle-temperature", args.oracle_temperature),
                ("--data-from", args.data_from),
                ("--data-rounds", args.data_rounds),
            )
            if v is not None
        ]
        if fixed:
            what = "a resumed run" if args.branch is None else "a branch"
            raise ConfigError(
                f"{', '.join(fixed)}: {what} keeps its checkpoint's; drop them (or start a new run)"
            )
        out = args.resume
        if args.branch is not None:
            out = Path(args.out)
            branch(args.branch, args.branch_round, out)
        d = distill(out, resume=True, overrides=later, progress_bar=not args.no_progress)
    else:
        if args.out is None:
            raise ConfigError("give --out DIR (or --resume DIR)")
        new = Path(args.out)
        if new.exists() and (not new.is_dir() or any(new.iterdir())):
            raise ConfigError(
                f"--out {new} exists and is not empty: continue that run with --resume {new}, or choose another --out"
            )
        if (args.data_from is None) != (args.data_rounds is None):
            raise ConfigError("--data-from RUN and --data-rounds N go together: give both or neither")
        if args.data_from is not None:
            taken = [
                f
                for f, v in vars(args).items()
                if v is not None and (f in _RUN_COLLECTION_FLAGS or f.startswith("oracle_"))
            ]
            if taken:
                names = ", ".join("--" + f.replace("_", "-") for f in sorted(taken))
                raise ConfigError(
                    f"{names}: with --data-from the run collects as {args.data_from} did (its planner, "
                    "driver, envs, seed and scenes); drop them"
                )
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
            ("--oracle-temperature", "temperature", False),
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
            data_from=args.data_from,
            data_rounds=args.data_rounds or 0,
            progress_bar=not args.no_progress,
            net_cfg=NetworkConfig(
                arch=args.arch or "marineformer",
                **node_options(args),
                **({} if args.action_bins is None else {"action_bins": args.action_bins}),
            ),
        )
        out = args.out
    print(json.dumps({"out": str(out), "rounds": d.round, "labels": d.data.size, "env_steps": d.env_steps}))
    return 0
