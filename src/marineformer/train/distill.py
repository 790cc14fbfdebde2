"""``marineformer distill``: DAgger of a sensor-only student from the privileged planner.

    marineformer distill --config configs/mf-dagger.toml --out runs/mf-dagger
    marineformer distill --config configs/mf-dagger.toml --set distill.rounds=3 --out DIR
    marineformer distill --teacher sensor --rounds 4 --out DIR      (no recipe: the defaults)
    marineformer distill --resume DIR [--rounds N ...]

A recipe (TOML, :mod:`marineformer.recipes`) has the tables [run] (arch, test_set, seed,
threads, checkpoint_minutes, device, compile), [distill] (:class:`~marineformer.algos.distill.DistillConfig`), [oracle] (the
labelling planner, :class:`~marineformer.baselines.oracle.OracleConfig`) and [network] (the student,
:class:`~marineformer.nn.marineformer.NetworkConfig`); ``--set TABLE.KEY=VALUE`` overrides one of
its values and an option given on the command line overrides both (the defaults shown below are
those without a recipe). ``[oracle] teacher`` (``--teacher``) picks what the planner knows:
"privileged" (the whole world: the obstacles' recorded future, every static obstacle, the whole
current) or "sensor" (only what the student's sensors show, ``TEACHERS`` of
:mod:`marineformer.algos.distill`), or "mpc" (the sensor-only MPC, planning from the student's
observations alone; the table's other keys are then MPCParams fields); the table's other keys
override the preset's values, e.g. ``--set oracle.clearance=0.6``. ``[distill] chunk_episodes``
collects each round in chunks of that many episodes (saved as each ends, so a killed collection
resumes) and ``label_workers`` runs them on that many Ray workers (``--address`` for a cluster),
with the same labels for any count (:mod:`marineformer.algos.labelling`). Every key is checked (one error naming it), and the checkpoints
record the recipe (its file, the ``--set`` items and the resolved tables). A resumed run keeps
its recipe: ``--resume`` refuses ``--config`` and ``--set``.

Run directory layout::

    DIR/latest.json                     {"checkpoint": "checkpoints/round-0004"}
    DIR/checkpoints/round-0004/
        config.json                     network, env and distill configs, obs shapes, history
        model.safetensors               student weights + input-normaliser statistics
        optimizer.safetensors           Adam moments
    DIR/data/round-0000.npz ...         the labelled steps each round added (plain arrays)
    DIR/data/round-0004.chunks/         a chunked collection under way: chunk-00000.npz + .json, ...

A checkpoint is written after every round (collect + fit) into a temporary
directory renamed into place, then ``latest.json`` is replaced: a killed run
loses at most the round in progress, and ``--resume DIR`` reloads the weights,
the optimizer, and the data of the finished rounds. Every finished round keeps its
checkpoint (any round's student can be evaluated). With ``--fit-checkpoint-steps N``
a checkpoint ``checkpoints/round-0004-step-0002000`` (and a progress line) is also
written every N gradient steps inside a fit, with the round's data: a killed run
then resumes inside the fit and ends as if it had not been stopped. Ctrl-C (SIGINT) stops at
the next gradient step with such a checkpoint of the steps done, or, during a collection
(which cannot be saved midway), keeps the checkpoint of the round's start (``checkpoints/start``
before round 0) and drops the round's labels so far; either way ``--resume DIR`` continues the
run (a second Ctrl-C stops at once, without saving). The student checkpoint
loads like any trained policy (``marineformer eval --method mf-dagger --checkpoint
DIR``) and ``marineformer train --init DIR`` fine-tunes it with PPO. See
:mod:`marineformer.algos.distill` for the method and :mod:`marineformer.baselines.oracle`
for the teacher.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import shutil
import signal
import threading
import time
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file

from marineformer.algos.distill import DistillConfig, Distiller, Stopped, removed_options_in_use
from marineformer.config import EnvConfig, env_config_for
from marineformer.devices import check_compile, cpu_state, new_piece, resolve_device
from marineformer.errors import CheckpointError, ConfigError, RunInterrupted
from marineformer.nn.marineformer import (
    NetworkConfig,
    build_actor_critic,
)
from marineformer.policies.catalog import method_of
from marineformer.policies.checkpoints import (
    atomic_write_text,
    build_from_checkpoint,
    env_layout,
    read_checkpoint,
    resolve_checkpoint,
    write_checkpoint,
)
from marineformer.train.runs import open_run

__all__ = ["distill", "read_round", "round_file", "save_round", "save_student"]


def _atomic_json(path: Path, data: Any) -> None:
    atomic_write_text(path, json.dumps(data, indent=2))


def _optimizer_tensors(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], list[Any]]:
    sd = opt.state_dict()
    tensors = {
        f"optim.{pid}.{name}": torch.as_tensor(val).detach().to("cpu").clone().contiguous()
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


def _save_data(run_dir: Path, d: Distiller, r: int, first: int) -> None:
    data_dir = run_dir / "data"
    data_dir.mkdir(parents=True, exist_ok=True)
    name = f"round-{r:04d}"
    tmp_npz = data_dir / f".{name}.tmp-{os.getpid()}.npz"
    np.savez(tmp_npz, **d.data.block(first, d.data.size))  # type: ignore[arg-type]
    os.replace(tmp_npz, data_dir / f"{name}.npz")


def _chunk_dir(run_dir: Path, r: int) -> Path:
    return run_dir / "data" / f"round-{r:04d}.chunks"


def save_chunk(run_dir: Path, res: Any, settings: dict[str, Any] | None = None) -> None:
    """Write one finished collection chunk (arrays, then its record: a chunk without one is not done);
    ``settings``: the collection's own (``_COLLECT_FIELDS``), recorded so a resume keeps them."""
    folder = _chunk_dir(run_dir, res.spec.round)
    folder.mkdir(parents=True, exist_ok=True)
    name = f"chunk-{res.spec.chunk:05d}"
    tmp = folder / f".{name}.tmp-{os.getpid()}.npz"
    np.savez(tmp, **res.arrays())  # type: ignore[arg-type]
    os.replace(tmp, folder / f"{name}.npz")
    record = {"spec": dataclasses.asdict(res.spec), "outcomes": res.outcomes, "seconds": res.seconds}
    if settings is not None:
        record["settings"] = settings
    _atomic_json(folder / f"{name}.json", record | {"labels": res.size})


def load_chunks(run_dir: Path, r: int, episodes: int) -> list[Any]:
    """The chunks 0, 1, ... of round ``r``'s collection that were saved before a stop (in order, up to
    the first one missing or unreadable: that one and any later are collected again)."""
    from marineformer.algos.labelling import ChunkResult, ChunkSpec

    folder = _chunk_dir(run_dir, r)
    out: list[Any] = []
    while folder.is_dir():
        name = f"chunk-{len(out):05d}"
        try:
            record = json.loads((folder / f"{name}.json").read_text())
            spec = ChunkSpec(**record["spec"])
            with np.load(folder / f"{name}.npz", allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile):
            break
        if spec.round != r or spec.chunk != len(out) or spec.episodes != episodes:
            raise CheckpointError(
                f"{folder / name}.json is chunk {spec.chunk} of round {spec.round} with {spec.episodes} "
                f"episodes, not chunk {len(out)} of round {r} with {episodes}: move {folder} away to collect "
                "the round anew"
            )
        if int(arrays["labels"].shape[0]) != int(record["labels"]):
            break
        out.append(ChunkResult.from_arrays(spec, arrays, record["outcomes"], record["seconds"]))
    return out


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


def save_student(run_dir: Path, d: Distiller, meta: dict[str, Any], name: str) -> Path:
    """Write ``d``'s student, optimiser and run state as ``run_dir/checkpoints/<name>`` with the one
    checkpoint writer (:func:`marineformer.policies.checkpoints.write_checkpoint`: atomic, fsynced).

    ``meta`` joins the config (``test_set``, ``seed``, ``num_envs`` at least: what loading needs);
    ``run_dir/latest.json`` then points at it, and the checkpoints from inside a fit before it go.
    """
    opt_tensors, groups = _optimizer_tensors(d.optimizer)
    config = {
        "algo": "distill",
        "method": method_of("distill", d.policy.cfg.arch),
        "network": d.policy.cfg.to_dict(),
        **env_layout(d.env_cfg),  # the env config and the observation layout it makes
        "distill": d.cfg.to_dict(),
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

    # keep every finished round (a few MB each: any round can be evaluated); drop the checkpoints
    # from inside a fit (and of the start, see distill) that this one supersedes
    def superseded(q: Path) -> bool:
        return q.name == "start" or q.name.startswith("round-") and "-step-" in q.name

    tensors = {"model.safetensors": cpu_state(d.policy), "optimizer.safetensors": opt_tensors}
    return write_checkpoint(run_dir, name, config, tensors, superseded=superseded)


def save_round(
    run_dir: Path, d: Distiller, meta: dict[str, Any], first: int, data_saved: bool = False
) -> Path:
    """Write the round's data slice (unless ``data_saved``) and a checkpoint of the student atomically."""
    if not data_saved:
        _save_data(run_dir, d, d.round - 1, first)
    final = save_student(run_dir, d, meta, f"round-{d.round - 1:04d}")
    shutil.rmtree(_chunk_dir(run_dir, d.round - 1), ignore_errors=True)  # now in the round's file
    return final


def save_inside_fit(run_dir: Path, d: Distiller, meta: dict[str, Any]) -> Path:
    """Checkpoint of the round in progress, inside its fit (its data is written with the first one)."""
    part = d.fit_progress
    assert part is not None
    if not part.get("data_saved"):
        _save_data(run_dir, d, int(part["round"]), int(part["data_from"]))
        part["data_saved"] = True
    final = save_student(run_dir, d, meta, f"round-{int(part['round']):04d}-step-{int(part['step']):07d}")
    shutil.rmtree(_chunk_dir(run_dir, int(part["round"])), ignore_errors=True)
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
    if part is None and d.cfg.chunk_episodes > 0:  # the chunks of the collection under way
        d.have_chunks = load_chunks(run_dir, d.round, d.cfg.chunk_episodes)
    return cfg


# the settings of a fit that a run resumed inside it must keep (its steps, draws and learning rates)
_FIT_FIELDS = (
    "learning_rate",
    "min_learning_rate",
    "lr_schedule",
    "batch",
    "window",
    "max_grad_norm",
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


# the settings of a collection that a run resumed inside it must keep (its saved chunks were made with them)
_COLLECT_FIELDS = ("restart_steps", "agree_threshold")


def _same_collection(run_dir: Path, old: DistillConfig, new: DistillConfig, r: int, chunks: int) -> None:
    """Refuse new settings that would change round ``r``'s collection once ``chunks`` of it are saved
    (made with the settings their records name; chunks saved without: the checkpoint's, ``old``)."""
    if not chunks:
        return
    made = {f: getattr(old, f) for f in _COLLECT_FIELDS}
    try:
        made |= json.loads((_chunk_dir(run_dir, r) / "chunk-00000.json").read_text()).get("settings", {})
    except (OSError, ValueError, AttributeError):
        pass
    changed = [f"{f} {made[f]} -> {getattr(new, f)}" for f in _COLLECT_FIELDS if made[f] != getattr(new, f)]
    if changed:
        raise ConfigError(
            f"the run stopped inside round {r}'s collection ({chunks} chunks saved); {', '.join(changed)} would "
            "change that round midway: resume with its settings (give later rounds theirs once it has ended)"
        )


def distill(
    out: Path | str,
    arch: str = "marineformer",
    test_set: str = "test-2",
    seed: int = 0,
    cfg: DistillConfig | None = None,
    resume: Path | str | None = None,
    overrides: dict[str, Any] | None = None,
    env_cfg: EnvConfig | None = None,
    net_cfg: NetworkConfig | None = None,
    progress: bool = True,
    progress_bar: bool | None = None,
    recipe: dict[str, Any] | None = None,
    address: str | None = None,
    checkpoint_minutes: float = 10.0,
    device: str = "cpu",
    compile: bool = False,
) -> Distiller:
    """Run a distillation in ``out``, or continue it (``resume``: the run directory, ``out`` itself);
    see the module docstring.

    ``recipe``: what the checkpoints record as the run's recipe (:func:`marineformer.train.cli.recipe_record`; a resumed
    run keeps the one it recorded).

    ``device`` (auto, cpu, cuda: :func:`marineformer.devices.resolve_device`) holds the student, its
    optimiser and the fits' batches (the collections run on the CPU); ``compile`` runs the fit's
    forward and loss through ``torch.compile``. Neither is part of what the run computes: a resume
    may pick others. ``address``: the Ray cluster of the label workers (``cfg.label_workers`` > 1; default a local
    Ray instance). ``checkpoint_minutes``: a checkpoint inside a fit also whenever this much wall
    clock passed since the last one (0: only on the step cadence).

    ``progress``: a JSON line per round (and per checkpoint inside a fit) on stdout;
    ``progress_bar`` (default: as ``progress``): a bar of each collection's labelled steps on stderr.
    Called from the main thread, a first Ctrl-C (or SIGTERM) stops at the round's next safe point
    with :class:`~marineformer.errors.RunInterrupted`, as every trainer stops: its message names what
    was saved and how to continue.
    A run made with options since removed from marineformer is not resumed (ConfigError).
    """
    from marineformer.sim.vector_env import MarineNavVectorEnv

    dev = resolve_device(device)
    compile = check_compile(compile, dev)
    out, prior = open_run(out, resume)
    resuming = prior is not None
    if prior is not None:
        _refuse_removed_options(out, prior)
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
    d = Distiller(net, env, env_cfg, cfg, seed=seed, device=dev, compile=compile)
    d.progress = progress if progress_bar is None else progress_bar
    d.runner.address = address
    d.checkpoint_seconds = 60.0 * float(checkpoint_minutes)
    d.on_chunk = lambda res: save_chunk(out, res, {f: getattr(cfg, f) for f in _COLLECT_FIELDS})
    wall = 0.0
    if resuming:
        _restore(d, out)
        if d.fit_progress is not None and prior is not None:
            _same_fit(DistillConfig.from_dict(prior["distill"]), cfg, d.round, int(d.fit_progress["step"]))
        if prior is not None:
            _same_collection(out, DistillConfig.from_dict(prior["distill"]), cfg, d.round, len(d.have_chunks))
        wall = float(prior["wall_clock_s"]) if prior else 0.0
        for group in d.optimizer.param_groups:  # the rounds to come use this run's (maybe new) rate
            group["lr"] = cfg.learning_rate
    meta: dict[str, Any] = {"test_set": test_set, "seed": seed, "num_envs": cfg.num_envs}
    if prior is not None and "recipe" in prior:
        recipe = prior["recipe"]
    if recipe is not None:
        meta["recipe"] = recipe

    def position() -> dict[str, int]:
        part = d.fit_progress
        step = 0 if part is None else int(part["step"])
        return {"round": d.round, "fit_step": step, "labels": d.data.size}

    # every start or resume of the run, with its machine and wall clock (the model card lists them)
    piece = new_piece(position(), dev)
    meta["pieces"] = [*(prior or {}).get("pieces", []), piece]

    def clock() -> None:
        meta["wall_clock_s"] = wall + time.perf_counter() - t0
        piece["wall_clock_s"] = round(time.perf_counter() - t0, 1)
        piece["to"] = position()

    t0 = time.perf_counter()
    if not resuming and not (out / "latest.json").is_file():
        # a checkpoint before round 0, so that a run killed in its first collection resumes its chunks
        clock()
        save_student(out, d, meta, "start")
    last = [0.0, 0]  # fit time and step of the last checkpoint inside a fit (for its progress line)
    data_saved = [-1]  # the round whose data a checkpoint inside its fit has written
    fit_saved: list[Path] = []  # the last checkpoint inside a fit

    def inside_fit(dd: Distiller) -> None:
        assert dd.fit_progress is not None
        part = dd.fit_progress
        clock()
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

    with _stop_on_sigint(d), contextlib.closing(d.runner):
        while d.round < cfg.rounds:
            part = d.fit_progress
            before = d.data.size if part is None else int(part["data_from"])
            last[:] = [0.0, 0] if part is None else [float(part["fit_s"]), int(part["step"])]
            fit_saved.clear()
            try:
                rec = d.run_round(on_fit_checkpoint=inside_fit)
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
                        clock()
                        kept = save_student(out, d, meta, "start")
                    if cfg.chunk_episodes > 0:
                        n = len(load_chunks(out, d.round, cfg.chunk_episodes))
                        stop.detail = (
                            f"in round {d.round}'s collection after {n} chunks (saved in "
                            f"{_chunk_dir(out, d.round)}; the resumed run goes on from there); saved {kept}"
                        )
                    else:
                        stop.detail = (
                            f"in round {d.round}'s collection, which cannot be saved midway (its labels so far "
                            f"are dropped and the resumed run collects them anew); saved {kept}"
                        )
                raise RunInterrupted(f"{stop.detail}; continue with marineformer distill --resume {out}") from stop
            clock()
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
    """Inside: a first Ctrl-C or SIGTERM sets ``d.stop`` (the round stops at its next safe point), a
    second one raises KeyboardInterrupt at once. Only in the main thread under Python's default SIGINT
    handler, or with SIGINT ignored (a job a script started with ``&``: then SIGTERM alone, SIGINT stays
    ignored); outside, :func:`marineformer.train.runs.sigterm_interrupts` makes SIGTERM a Ctrl-C."""
    sigint = signal.getsignal(signal.SIGINT)
    if threading.current_thread() is not threading.main_thread() or (
        sigint is not signal.default_int_handler and sigint != signal.SIG_IGN
    ):
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        if d.stop:
            raise KeyboardInterrupt
        d.stop = True

    old_term = signal.signal(signal.SIGTERM, handler)
    if sigint is signal.default_int_handler:
        signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, sigint)
        signal.signal(signal.SIGTERM, old_term)


def _refuse_removed_options(run: Path, config: dict[str, Any]) -> None:
    """Refuse to resume a run whose checkpoint records an option since removed from marineformer."""
    used = removed_options_in_use(config.get("distill", {}))
    used += [f"{k}={config[k].get('run')!r}" for k in ("data_from", "branched_from") if k in config]
    if used:
        raise ConfigError(
            f"{run} was made with options since removed from marineformer ({'; '.join(used)}): it cannot be "
            "resumed; start a new run"
        )
