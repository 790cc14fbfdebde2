"""Sweeps of training runs on Ray: ``marineformer sweep SWEEP.toml --out SWEEP_DIR``.

A sweep trains one recipe (``marineformer train --config``, :mod:`marineformer.recipes`) for
every variant × seed, evaluates each run on fixed eval sets and tabulates the results::

    marineformer sweep configs/sweeps/tiny.toml --out runs/sweep-tiny         # local Ray, all CPUs
    marineformer sweep configs/sweeps/tiny.toml --out runs/sweep-tiny         # again: resumes
    marineformer sweep SWEEP.toml --out /shared/sweeps/x --address auto       # on a Ray cluster node

Ray is an optional extra: ``pip install 'marineformer[sweep]'`` (``scripts/setup.sh`` installs it,
pinned, into ``.venv``). Why the trials are bare Ray tasks rather than Ray Tune trials:
docs/architecture.md.

The sweep file (TOML)::

    [sweep]
    recipe = "tiny-recipe.toml"   # relative to the sweep file's directory (or absolute)
    seeds = [0, 1]                # training seeds (--seed), one trial per variant and seed
    eval_sets = ["val-1"]         # each run is evaluated on these sets (marineformer eval --test-set)
    episodes = 500                # episodes per eval set (default 500, the whole set)
    cpus_per_trial = 1            # Ray CPUs of a trial; also its torch threads (train --threads)
    set = ["run.steps=20000"]     # optional: applied to every variant's recipe, before its own set

    [[variant]]                   # none: one variant "base" with no overrides
    name = "base"                 # letters, digits, '.', '_', '-': names the run directory
    set = []
    [[variant]]
    name = "lr-low"
    set = ["offpolicy.actor_lr=1e-5"]   # train --set TABLE.KEY=VALUE, applied to the recipe

Every variant's recipe is checked (tables, keys, types, ranges) before anything runs; a bad
field is one error naming it (exit status 2). ``run.seed`` and ``run.threads`` are the sweep's
(``seeds``, ``cpus_per_trial``): a variant cannot set them. The recipe's own relative paths
(``run.init``) are taken from the working directory, as for ``marineformer train``.

Each trial is one Ray task (``num_cpus = cpus_per_trial``) that runs, in subprocesses of
``sys.executable -m marineformer`` (a crash or Ctrl-C of a trial stays in it), with
``OMP_NUM_THREADS`` / ``MKL_NUM_THREADS`` set to ``cpus_per_trial``:

1. ``train --config SWEEP_DIR/recipe.toml --set … --seed S --threads C --no-progress --out RUN``
2. ``eval --method M --checkpoint RUN --test-set SET --episodes N --out RUN/eval-SET.json`` per set
   (``M``: the run's method, from its checkpoint's ``config.json``)
3. ``RUN/done.json``, written atomically: the trial's summary (method, steps, SR with its 95 %
   interval, PL, … per eval set).

Directory layout::

    SWEEP_DIR/
      sweep.toml            the sweep file, copied when the sweep started
      recipe.toml           its recipe, copied then: every trial trains from this copy
      sweep.json            the table: every trial, and per variant the mean over its seeds
      logs/<trial>.log      the output of the trial's train and eval commands (appended)
      <variant>-seed<S>/    a run directory of `marineformer train` (checkpoints/, latest.json, tb/)
        eval-<set>.json     `marineformer eval --out` reports
        done.json           the marker of a finished trial
      .aborted/             run directories killed before their first checkpoint, moved aside

Resume: ``--out`` of an existing sweep continues it. A trial with ``done.json`` is never rerun.
A trial with a run directory but no ``done.json`` (the sweep or its machine was killed)
continues with ``marineformer train --resume`` from its latest checkpoint (a run that had
reached its step total is not trained again; eval reports already written for the same set and
episode count are kept), then evaluates and writes ``done.json``. A run directory without any
checkpoint is moved to ``.aborted/`` and the trial starts anew. Trials without a directory
start. The sweep file must be the one the sweep started with (``seeds``, ``eval_sets``,
``episodes``, the variants, and the recipe's content: the copy in ``SWEEP_DIR``); another is
refused in one line (use another ``--out``). Only ``cpus_per_trial`` may change. Ctrl-C stops
the running trials (each saves a checkpoint, as ``train`` does on SIGINT): rerun the command to
resume. At the end the table is printed and written to ``sweep.json``; the exit status is 1
when a trial failed (its log says why), 0 when all are done.

Ray: by default a local Ray instance, ``ray.init(num_cpus=os.cpu_count(),
include_dashboard=False)`` (``--num-cpus`` to use fewer). ``--address ADDR`` joins an existing
cluster instead: ``--address auto`` on a node of the cluster, ``--address ray://HOST:10001``
(Ray Client) from elsewhere. Each worker node needs:

* this repository, installed the same way (``scripts/setup.sh``: the same pinned packages,
  ``ray==2.61.0`` included) with the same Python; start the node's Ray (``ray start``) from
  that ``.venv`` and the repository root, so that ``sys.executable -m marineformer`` works;
* the same working directory layout: a trial runs its commands in the driver's working
  directory when that path exists on the worker, else in the worker's own; relative paths
  (``--out``, the recipe's ``run.init`` such as ``models/…``) are resolved there;
* ``SWEEP_DIR`` on a filesystem shared by all nodes and by the machine that runs
  ``marineformer sweep`` (trials write their runs there and read the recipe copy from there;
  the driver writes the copies and, on Ctrl-C, the stop file ``SWEEP_DIR/.stop`` that the
  trials watch, and reads the ``done.json`` markers). Simplest: run the command on the head node with
  ``--address auto``; with Ray Client (``ray://``) the client must see ``SWEEP_DIR`` too, and
  its Ray and Python versions must be the cluster's.

A trial that a node failure kills is retried by Ray (its ``max_retries``) and resumes from its
run directory like any other; a trial whose command fails is reported (``FAILED: …`` with the
last error line of its log) and rerun by the next ``marineformer sweep`` of the same ``--out``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import os
import platform
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tomllib

from marineformer.errors import ConfigError, RunInterrupted

__all__ = [
    "INSTALL_HINT",
    "SweepConfig",
    "Variant",
    "load_sweep",
    "check_recipe",
    "trial_specs",
    "run_trial",
    "summarize",
    "format_sweep_table",
    "register_cli",
]

INSTALL_HINT = (
    "marineformer sweep needs Ray: pip install 'marineformer[sweep]' "
    "(or run scripts/setup.sh, which installs ray==2.61.0 into .venv)"
)
SWEEP_KEYS = ("recipe", "seeds", "eval_sets", "episodes", "cpus_per_trial", "set")
VARIANT_KEYS = ("name", "set")
DEFAULT_EPISODES = 500  # marineformer eval's default: a whole fixed set
STOP_WAIT_S = 120.0  # how long a stopped trial's train may take to save its checkpoint
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
_ABORTED = ".aborted"
_STOP = ".stop"  # written by the driver on Ctrl-C: the trials stop (a shared file, so on a cluster too)


# --------------------------------------------------------------------------- the sweep file


@dataclass(frozen=True)
class Variant:
    name: str
    sets: tuple[str, ...]


@dataclass(frozen=True)
class SweepConfig:
    path: Path  # the sweep file
    text: str  # its text (copied into SWEEP_DIR/sweep.toml)
    recipe_path: Path  # the recipe, resolved
    recipe_text: str
    recipe: dict[str, Any]  # parsed
    seeds: tuple[int, ...]
    eval_sets: tuple[str, ...]
    episodes: int
    cpus_per_trial: int
    variants: tuple[Variant, ...]

    def identity(self) -> dict[str, Any]:
        """What a resumed sweep must share with the one that started (not the recipe's path, nor CPUs)."""
        return {
            "seeds": list(self.seeds),
            "eval_sets": list(self.eval_sets),
            "episodes": self.episodes,
            "variants": {v.name: list(v.sets) for v in self.variants},
        }

    def trials(self) -> list[tuple[Variant, int]]:
        return [(v, s) for v in self.variants for s in self.seeds]


def trial_name(variant: str, seed: int) -> str:
    return f"{variant}-seed{seed}"


def _int_list(value: Any, field: str) -> list[int]:
    if not isinstance(value, list) or any(isinstance(v, bool) or not isinstance(v, int) for v in value):
        raise ConfigError(f"[sweep] {field} = {value!r} should be a list of integers, e.g. [0, 1]")
    return list(value)


def _str_list(value: Any, field: str) -> list[str]:
    if not isinstance(value, list) or any(not isinstance(v, str) for v in value):
        raise ConfigError(f"{field} = {value!r} should be a list of strings")
    return list(value)


def _positive_int(sw: dict[str, Any], key: str, default: int) -> int:
    value = sw.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f"[sweep] {key} = {value!r} should be an integer >= 1")
    return value


def _parse(raw: dict[str, Any], where: str) -> dict[str, Any]:
    """The checked fields of a parsed sweep file (the recipe not yet loaded)."""
    from marineformer.config import EVAL_SETS

    extra = sorted(set(raw) - {"sweep", "variant"})
    if extra:
        raise ConfigError(f"{where}: unknown tables {extra}; a sweep file has [sweep] and [[variant]] tables")
    sw = raw.get("sweep")
    if not isinstance(sw, dict):
        raise ConfigError(f"{where}: no [sweep] table (recipe, seeds, eval_sets, episodes, cpus_per_trial)")
    unknown = sorted(set(sw) - set(SWEEP_KEYS))
    if unknown:
        raise ConfigError(f"[sweep] has unknown keys {unknown}; known: {list(SWEEP_KEYS)}")
    recipe = sw.get("recipe")
    if not isinstance(recipe, str) or not recipe:
        raise ConfigError(
            f'[sweep] recipe = {recipe!r}: give the recipe file, e.g. recipe = "tiny-recipe.toml"'
        )
    if "seeds" not in sw:
        raise ConfigError("[sweep] seeds is missing: give the training seeds, e.g. seeds = [0, 1]")
    seeds = _int_list(sw["seeds"], "seeds")
    if not seeds:
        raise ConfigError("[sweep] seeds is empty: give at least one training seed, e.g. seeds = [0]")
    if any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise ConfigError(f"[sweep] seeds = {seeds!r} should be distinct integers >= 0")
    if "eval_sets" not in sw:
        raise ConfigError(f"[sweep] eval_sets is missing: give the sets to evaluate on, of {list(EVAL_SETS)}")
    sets = _str_list(sw["eval_sets"], "[sweep] eval_sets")
    if not sets:
        raise ConfigError(f"[sweep] eval_sets is empty: give at least one of {list(EVAL_SETS)}")
    bad = [s for s in sets if s not in EVAL_SETS]
    if bad or len(set(sets)) != len(sets):
        raise ConfigError(
            f"[sweep] eval_sets = {sets!r}: give distinct sets of {list(EVAL_SETS)}"
            + (f" ({bad} are unknown)" if bad else "")
        )
    common = _str_list(sw.get("set", []), "[sweep] set")  # every variant's, before its own
    variants_raw = raw.get("variant", [{"name": "base", "set": []}])
    if not isinstance(variants_raw, list) or not variants_raw:
        raise ConfigError(f"{where}: variants are [[variant]] tables with name and set")
    variants: list[Variant] = []
    for i, v in enumerate(variants_raw):
        if not isinstance(v, dict):
            raise ConfigError(f"{where}: variants are [[variant]] tables with name and set")
        unknown = sorted(set(v) - set(VARIANT_KEYS))
        if unknown:
            raise ConfigError(f"[[variant]] #{i + 1} has unknown keys {unknown}; known: {list(VARIANT_KEYS)}")
        name = v.get("name")
        if not isinstance(name, str) or not _NAME.match(name):
            raise ConfigError(
                f"[[variant]] #{i + 1} name = {name!r}: give a name of letters, digits, '.', '_' and '-' "
                "(it names the run directories)"
            )
        if name in {x.name for x in variants}:
            raise ConfigError(f"[[variant]] name = {name!r} is given twice: variant names must be distinct")
        items = [*common, *_str_list(v.get("set", []), f"[[variant]] {name!r} set")]
        for item in items:
            key = item.partition("=")[0].strip()
            if key in ("run.seed", "run.threads"):
                raise ConfigError(
                    f"[[variant]] {name!r} sets {key}: the sweep sets it ([sweep] "
                    f"{'seeds' if key == 'run.seed' else 'cpus_per_trial'})"
                )
        variants.append(Variant(name, tuple(items)))
    return {
        "recipe": recipe,
        "seeds": tuple(seeds),
        "eval_sets": tuple(sets),
        "episodes": _positive_int(sw, "episodes", DEFAULT_EPISODES),
        "cpus_per_trial": _positive_int(sw, "cpus_per_trial", 1),
        "variants": tuple(variants),
    }


def _read_toml(path: Path, what: str) -> tuple[str, dict[str, Any]]:
    if not path.is_file():
        raise ConfigError(f"{what} {path} does not exist")
    text = path.read_text()
    try:
        return text, tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{what} {path} is not valid TOML: {exc}") from exc


def check_recipe(recipe: dict[str, Any]) -> str:
    """Check a recipe (with a variant's sets applied) as ``marineformer train`` would; its algo."""
    from marineformer.nn.marineformer import NetworkConfig
    from marineformer.recipes import build_dataclass

    run = recipe.get("run", {})
    if not isinstance(run, dict):
        raise ConfigError("[run] should be a table")
    algo = run.get("algo", "ppo")
    if algo in ("sac", "td3"):
        from marineformer.algos.offpolicy import OffPolicyConfig
        from marineformer.train.cli import OFFPOLICY_RUN_DEFAULTS

        table, run_keys = "offpolicy", set(OFFPOLICY_RUN_DEFAULTS)
        dataclass_: type = OffPolicyConfig
        values = {**recipe.get("offpolicy", {}), "algo": algo}
        network = dict(recipe.get("network", {}))
    elif algo == "ppo":
        from marineformer.algos.ppo import PPOConfig
        from marineformer.train.cli import PPO_RUN_KEYS

        table, run_keys = "ppo", set(PPO_RUN_KEYS)
        dataclass_ = PPOConfig
        values = dict(recipe.get("ppo", {}))
        network = {**recipe.get("network", {}), "arch": run.get("arch", "marineformer")}
    else:
        raise ConfigError(f"[run] algo = {algo!r} should be one of ppo, sac, td3")
    from marineformer.recipes import check_layout

    check_layout(recipe, table, run_keys)
    for key in ("steps", "num_envs", "checkpoint_every"):
        if key in run and (isinstance(run[key], bool) or not isinstance(run[key], int) or run[key] < 1):
            raise ConfigError(f"[run] {key}={run[key]!r} should be an integer >= 1")
    build_dataclass(dataclass_, table, values)
    from marineformer.recipes import reward_config, sensor_config

    reward_config(recipe)
    sensor_config(recipe)
    if network:
        build_dataclass(NetworkConfig, "network", network)
    init = run.get("init")
    if init is not None and not Path(str(init)).exists():
        raise ConfigError(
            f"[run] init = {init!r} does not exist (relative paths are taken from the working directory)"
        )
    return str(algo)


def load_sweep(path: Path | str) -> SweepConfig:
    """Parse and check a sweep file and its recipe (every variant's); bad input is one ConfigError."""
    from marineformer.recipes import apply_sets

    p = Path(path)
    text, raw = _read_toml(p, "sweep file")
    f = _parse(raw, str(p))
    recipe_path = Path(f["recipe"])
    if not recipe_path.is_absolute():
        recipe_path = p.parent / recipe_path
    if not recipe_path.is_file():
        raise ConfigError(
            f"[sweep] recipe = {f['recipe']!r}: {recipe_path} does not exist "
            f"(a relative recipe is taken from the sweep file's directory {p.parent})"
        )
    recipe_text, recipe = _read_toml(recipe_path, "recipe")
    for v in f["variants"]:
        try:
            check_recipe(apply_sets(recipe, list(v.sets)))
        except ConfigError as exc:
            raise ConfigError(f"variant {v.name!r} (recipe {recipe_path}): {exc}") from None
    return SweepConfig(
        path=p,
        text=text,
        recipe_path=recipe_path,
        recipe_text=recipe_text,
        recipe=recipe,
        seeds=f["seeds"],
        eval_sets=f["eval_sets"],
        episodes=f["episodes"],
        cpus_per_trial=f["cpus_per_trial"],
        variants=f["variants"],
    )


# --------------------------------------------------------------------------- the sweep directory


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def _differing_keys(a: dict[str, Any], b: dict[str, Any], prefix: str = "") -> list[str]:
    out = []
    for key in sorted(set(a) | set(b)):
        va, vb = a.get(key), b.get(key)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _differing_keys(va, vb, f"{prefix}{key}.")
        elif va != vb:
            out.append(f"{prefix}{key}")
    return out


def prepare_sweep_dir(cfg: SweepConfig, out: Path) -> None:
    """A new sweep: copy the sweep file and recipe into ``out``; an existing one: refuse another config."""
    stored = out / "sweep.toml"
    if not stored.is_file():
        if out.exists() and (
            not out.is_dir() or any(x.name not in (".sweep.lock", _STOP) for x in out.iterdir())
        ):
            raise ConfigError(
                f"--out {out} exists and holds no sweep (no sweep.toml): choose a new or empty directory"
            )
        out.mkdir(parents=True, exist_ok=True)
        _write_atomic(out / "recipe.toml", cfg.recipe_text)
        _write_atomic(stored, cfg.text)  # last: its presence marks a set-up sweep
        return
    _, raw = _read_toml(stored, "stored sweep file")
    try:
        mine = _parse(raw, str(stored))
    except ConfigError as exc:
        raise ConfigError(
            f"--out {out}: its sweep.toml is unreadable ({exc}); choose another --out"
        ) from None
    theirs = {
        "seeds": list(mine["seeds"]),
        "eval_sets": list(mine["eval_sets"]),
        "episodes": mine["episodes"],
        "variants": {v.name: list(v.sets) for v in mine["variants"]},
    }
    given = cfg.identity()
    for key in ("seeds", "eval_sets", "episodes", "variants"):
        if theirs[key] != given[key]:
            raise ConfigError(
                f"--out {out} holds a sweep with {key} = {theirs[key]!r}, but {cfg.path} has "
                f"{given[key]!r}: resume it with its own config ({stored}) or choose another --out"
            )
    _, stored_recipe = _read_toml(out / "recipe.toml", "stored recipe")
    if stored_recipe != cfg.recipe:
        keys = _differing_keys(stored_recipe, cfg.recipe)
        raise ConfigError(
            f"--out {out} was swept with another recipe: {', '.join(keys)} differ between "
            f"{out / 'recipe.toml'} and {cfg.recipe_path}; choose another --out"
        )


class _Lock:
    """An exclusive ``flock`` on ``SWEEP_DIR/.sweep.lock``: one driver per sweep directory."""

    def __init__(self, out: Path) -> None:
        self.path = out / ".sweep.lock"
        self.fd: int | None = None

    def __enter__(self) -> _Lock:
        import fcntl

        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(self.fd)
            self.fd = None
            raise ConfigError(
                f"another marineformer sweep is running on {self.path.parent}: wait for it or stop it"
            ) from None
        return self

    def __exit__(self, *exc: object) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


def trial_specs(cfg: SweepConfig, out: Path) -> list[dict[str, Any]]:
    """The plain description of each trial that its Ray task gets (paths as the driver sees them)."""
    from marineformer.recipes import apply_sets

    specs = []
    for v, seed in cfg.trials():
        run = apply_sets(cfg.recipe, list(v.sets)).get("run", {})
        name = trial_name(v.name, seed)
        specs.append(
            {
                "name": name,
                "variant": v.name,
                "seed": seed,
                "sets": list(v.sets),
                "recipe": str(out / "recipe.toml"),
                "sweep_dir": str(out),
                "run_dir": str(out / name),
                "log": str(out / "logs" / f"{name}.log"),
                "eval_sets": list(cfg.eval_sets),
                "episodes": cfg.episodes,
                "cpus": cfg.cpus_per_trial,
                "checkpoint_every": run.get("checkpoint_every"),
                "cwd": os.getcwd(),
            }
        )
    return specs


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _read_done(run_dir: Path) -> dict[str, Any] | None:
    done = _read_json(run_dir / "done.json")
    return done if done is not None and isinstance(done.get("evals"), dict) else None


def _latest_config(run_dir: Path) -> dict[str, Any] | None:
    """The latest checkpoint's config.json (with its path, relative to the run), or None."""
    latest = _read_json(run_dir / "latest.json")
    if latest is None or not isinstance(latest.get("checkpoint"), str):
        return None
    cfg = _read_json(run_dir / latest["checkpoint"] / "config.json")
    if cfg is not None:
        cfg["_checkpoint"] = latest["checkpoint"]
    return cfg


def _eval_ok(path: Path, test_set: str, episodes: int) -> dict[str, Any] | None:
    report = _read_json(path)
    if report is None or report.get("test_set") != test_set:
        return None
    summary = report.get("summary")
    return summary if isinstance(summary, dict) and summary.get("episodes") == episodes else None


# --------------------------------------------------------------------------- one trial (a Ray task)


def _trial_env(cpus: int) -> dict[str, str]:
    env = dict(os.environ)
    for key in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        env[key] = str(cpus)
    env["PYTHONUNBUFFERED"] = "1"
    return env


class _Stopped(Exception):
    """The driver asked the trials to stop (``SWEEP_DIR/.stop``); the running command saved and exited."""


def _call(cmd: list[str], log: Any, cwd: Path, env: dict[str, str], stop: Path) -> int:
    """Run ``cmd`` with its output appended to ``log``. When ``stop`` appears (the driver's Ctrl-C) or
    this process is interrupted, the command gets one SIGINT, so that ``train`` saves a checkpoint,
    and :class:`_Stopped` (or the interrupt) is raised once it has exited."""
    log.write(f"\n[{time.strftime('%Y-%m-%d %H:%M:%S')}] $ {shlex.join(cmd)}\n")
    log.flush()
    proc = _popen_interruptible(
        cmd,
        cwd=cwd,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,  # a Ctrl-C in the terminal reaches it only through the driver
    )
    try:
        while True:
            try:
                return proc.wait(timeout=0.5)
            except subprocess.TimeoutExpired:
                if stop.exists():
                    _interrupt(proc)
                    raise _Stopped() from None
    except BaseException:
        _interrupt(proc)
        raise


def _popen_interruptible(cmd: list[str], **kwargs: Any) -> subprocess.Popen[Any]:
    """``Popen`` whose child takes SIGINT (train saves a checkpoint on it) though this process may not:
    Ray's workers run with SIGINT blocked, and a blocked (or ignored) signal stays so in a child."""
    restore_handler = None
    if (
        signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        and threading.current_thread() is threading.main_thread()
    ):
        restore_handler = signal.signal(signal.SIGINT, signal.default_int_handler)
    mask = (
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
        if hasattr(signal, "pthread_sigmask")
        else None
    )
    try:
        return subprocess.Popen(cmd, **kwargs)
    finally:
        if mask is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        if restore_handler is not None:
            signal.signal(signal.SIGINT, restore_handler)


def _interrupt(proc: subprocess.Popen[Any]) -> None:
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=STOP_WAIT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _log_tail(path: Path) -> str:
    try:
        lines = [line.strip() for line in path.read_text(errors="replace").splitlines() if line.strip()]
    except OSError:
        return "(no log)"
    errors = [line for line in lines if line.startswith("marineformer ") and ": error: " in line]
    return (errors or lines or ["(empty log)"])[-1]


def _summary_of(summary: dict[str, Any]) -> dict[str, Any]:
    keys = ("episodes", "success_rate", "success_ci95", "collision_rate", "timeout_rate", "path_length")
    return {k: summary.get(k) for k in keys} | {"time_to_goal": summary.get("time_to_goal")}


def run_trial(spec: dict[str, Any]) -> dict[str, Any]:
    """Train (or resume), evaluate and mark one trial done; what happened, as a dict (``status``:
    done, failed or interrupted; ``action``: new, resumed, evaluated or skipped; ``error``).

    Runs on a Ray worker (or anywhere): paths of ``spec`` are relative to its ``cwd`` when that
    exists here, else to this process's working directory.
    """
    t0 = time.time()
    cwd = Path(spec["cwd"]) if Path(spec["cwd"]).is_dir() else Path.cwd()
    run_dir = cwd / spec["run_dir"]
    stop = cwd / spec["sweep_dir"] / _STOP
    result: dict[str, Any] = {"name": spec["name"], "log": spec["log"], "host": platform.node()}
    if _read_done(run_dir) is not None:
        return result | {"status": "done", "action": "skipped", "seconds": 0.0}
    if stop.exists():
        return result | {"status": "interrupted", "action": "skipped", "seconds": 0.0}
    log_path = cwd / spec["log"]
    log_path.parent.mkdir(parents=True, exist_ok=True)
    state = {"action": "new"}
    with open(log_path, "a") as log:
        try:
            outcome = _trial(spec, cwd, run_dir, log, stop, state)
        except _Stopped:
            log.write(f"\n[{time.strftime('%Y-%m-%d %H:%M:%S')}] stopped by the sweep (Ctrl-C)\n")
            outcome = {"status": "interrupted"}
        if outcome["status"] == "failed":
            outcome["error"] = outcome["error"].replace("{log}", _log_tail(log_path))
    return result | outcome | {"action": state["action"], "seconds": round(time.time() - t0, 1)}


def _trial(
    spec: dict[str, Any], cwd: Path, run_dir: Path, log: Any, stop: Path, state: dict[str, str]
) -> dict[str, Any]:
    base = [sys.executable, "-m", "marineformer"]
    env = _trial_env(int(spec["cpus"]))
    threads = ["--threads", str(spec["cpus"]), "--no-progress"]
    ckpt = _latest_config(run_dir)
    if ckpt is None and run_dir.exists() and any(run_dir.iterdir()):
        aside = cwd / spec["sweep_dir"] / _ABORTED / f"{spec['name']}-{time.strftime('%Y%m%d-%H%M%S')}"
        aside.parent.mkdir(parents=True, exist_ok=True)
        os.replace(run_dir, aside)
        log.write(f"\n{run_dir} had no checkpoint: moved to {aside}; starting anew\n")
    if ckpt is None:
        cmd = [*base, "train", "--config", spec["recipe"]]
        for item in spec["sets"]:
            cmd += ["--set", item]
        cmd += ["--seed", str(spec["seed"]), *threads, "--out", spec["run_dir"]]
    elif int(ckpt.get("num_timesteps", 0)) < int(ckpt.get("steps") or 0):
        state["action"] = "resumed"
        cmd = [*base, "train", "--resume", spec["run_dir"], *threads]
        if spec.get("checkpoint_every"):
            cmd += ["--checkpoint-every", str(spec["checkpoint_every"])]
    else:
        state["action"], cmd = "evaluated", []  # trained to its total: only the evaluations are missing
    t_train = time.time()
    if cmd and _call(cmd, log, cwd, env, stop) != 0:
        return {"status": "failed", "error": "train: {log}"}
    train_s = time.time() - t_train
    ckpt = _latest_config(run_dir)
    if ckpt is None or not isinstance(ckpt.get("method"), str):
        return {"status": "failed", "error": f"train left no checkpoint with a method in {spec['run_dir']}"}
    t_eval = time.time()
    evals: dict[str, Any] = {}
    for test_set in spec["eval_sets"]:
        report = run_dir / f"eval-{test_set}.json"
        summary = _eval_ok(report, test_set, int(spec["episodes"]))
        if summary is None:
            part = Path(spec["run_dir"]) / f".eval-{test_set}.json.part"
            cmd = [
                *base, "eval", "--method", ckpt["method"], "--checkpoint", spec["run_dir"],
                "--test-set", test_set, "--episodes", str(spec["episodes"]), "--out", str(part),
            ]  # fmt: skip
            if _call(cmd, log, cwd, env, stop) != 0:
                return {"status": "failed", "error": f"eval {test_set}: {{log}}"}
            os.replace(cwd / part, report)
            summary = _eval_ok(report, test_set, int(spec["episodes"]))
            if summary is None:
                return {"status": "failed", "error": f"{report} is malformed"}
        evals[test_set] = _summary_of(summary)
    done = {
        "format": 1,
        "name": spec["name"],
        "variant": spec["variant"],
        "seed": spec["seed"],
        "set": spec["sets"],
        "algo": ckpt.get("algo"),
        "method": ckpt["method"],
        "checkpoint": ckpt["_checkpoint"],
        "num_timesteps": ckpt.get("num_timesteps"),
        "steps": ckpt.get("steps"),
        "episodes": spec["episodes"],
        "evals": evals,
        "action": state["action"],
        "train_seconds": round(train_s, 1),
        "eval_seconds": round(time.time() - t_eval, 1),
        "host": platform.node(),
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    _write_atomic(run_dir / "done.json", json.dumps(done, indent=1) + "\n")
    log.write(f"\n[{time.strftime('%Y-%m-%d %H:%M:%S')}] done: {run_dir / 'done.json'}\n")
    return {"status": "done"}


# --------------------------------------------------------------------------- the table


def summarize(cfg: SweepConfig, out: Path) -> dict[str, Any]:
    """Every trial's results (from its done.json) and, per variant, the mean over its finished seeds."""
    trials: list[dict[str, Any]] = []
    for v, seed in cfg.trials():
        name = trial_name(v.name, seed)
        done = _read_done(out / name)
        status = "done" if done else ("started" if (out / name).exists() else "pending")
        trials.append(
            {
                "name": name,
                "variant": v.name,
                "seed": seed,
                "status": status,
                "method": done.get("method") if done else None,
                "num_timesteps": done.get("num_timesteps") if done else None,
                "evals": {s: done["evals"].get(s) for s in cfg.eval_sets} if done else {},
            }
        )
    variants: list[dict[str, Any]] = []
    for v in cfg.variants:
        rows = [t for t in trials if t["variant"] == v.name and t["status"] == "done"]
        per_set = {}
        for s in cfg.eval_sets:
            sr = [float(r["evals"][s]["success_rate"]) for r in rows if r["evals"].get(s)]
            pl = [
                float(r["evals"][s]["path_length"])
                for r in rows
                if (r["evals"].get(s) or {}).get("path_length") is not None
            ]
            mean = sum(sr) / len(sr) if sr else None
            sd = (
                math.sqrt(sum((x - mean) ** 2 for x in sr) / (len(sr) - 1))
                if mean is not None and len(sr) > 1
                else None
            )
            per_set[s] = {
                "seeds": len(sr),
                "success_rate_mean": mean,
                "success_rate_sd": sd,
                "path_length_mean": sum(pl) / len(pl) if pl else None,
            }
        variants.append(
            {
                "variant": v.name,
                "set": list(v.sets),
                "seeds_done": [r["seed"] for r in rows],
                "evals": per_set,
            }
        )
    return {
        "format": 1,
        "sweep": {**cfg.identity(), "recipe": "recipe.toml", "cpus_per_trial": cfg.cpus_per_trial},
        "trials": trials,
        "variants": variants,
    }


def _pct(x: float | None, width: int) -> str:
    return f"{'-':>{width}}" if x is None else f"{x * 100:>{width - 1}.1f}%"


def format_sweep_table(summary: dict[str, Any]) -> str:
    """One row per trial (SR with its 95 % interval and PL per eval set), then the means per variant."""
    sets = summary["sweep"]["eval_sets"]
    wv = max([7, *(len(t["variant"]) for t in summary["trials"])])
    cell = 31  # SR (7) + CI (15) + PL (9)
    head1 = f"{'':<{wv}} {'':>6}" + "".join(f" | {s:^{cell}}" for s in sets)
    head2 = f"{'variant':<{wv}} {'seed':>6}" + "".join(
        f" | {'SR':>7}{'95% CI':>15}{'PL (m)':>9}" for _ in sets
    )
    lines = [head1, head2, "-" * len(head2)]
    for t in summary["trials"]:
        row = f"{t['variant']:<{wv}} {t['seed']:>6}"
        for s in sets:
            e = t["evals"].get(s)
            if not e:
                row += f" | {t['status']:^{cell}}"
                continue
            lo, hi = e["success_ci95"]
            pl = e.get("path_length")
            row += f" | {_pct(e['success_rate'], 7)}{f'[{lo * 100:.1f}, {hi * 100:.1f}]':>15}{'-' if pl is None else f'{pl:.2f}':>9}"
        lines.append(row)
    lines += [
        "",
        "mean over seeds",
        head1,
        f"{'variant':<{wv}} {'seeds':>6}" + "".join(f" | {'SR':>7}{'sd':>15}{'PL (m)':>9}" for _ in sets),
    ]
    lines.append("-" * len(head2))
    for v in summary["variants"]:
        row = f"{v['variant']:<{wv}} {len(v['seeds_done']):>6}"
        for s in sets:
            e = v["evals"][s]
            sd = e["success_rate_sd"]
            pl = e["path_length_mean"]
            row += f" | {_pct(e['success_rate_mean'], 7)}{'-' if sd is None else f'{sd * 100:.1f}':>15}{'-' if pl is None else f'{pl:.2f}':>9}"
        lines.append(row)
    lines.append(
        "SR success rate with its 95% Wilson interval; PL (m) mean path length of the successful episodes; "
        "sd the standard deviation of SR over seeds (in % points)"
    )
    return "\n".join(line.rstrip() for line in lines)


# --------------------------------------------------------------------------- the driver


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        return None
    return ray


def _one_line(exc: BaseException) -> str:
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return f"{type(exc).__name__}: {lines[-1] if lines else ''}"


def _run_trials(
    ray: Any, cfg: SweepConfig, specs: list[dict[str, Any]], args: argparse.Namespace
) -> dict[str, dict[str, Any]]:
    if args.address:
        ray.init(
            address=args.address, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING
        )
        total = float(ray.cluster_resources().get("CPU", 0))
        where = f"Ray cluster {args.address}, {total:g} CPUs"
        if total < cfg.cpus_per_trial:
            print(
                f"marineformer sweep: warning: the cluster has {total:g} CPUs, a trial needs {cfg.cpus_per_trial}",
                file=sys.stderr,
            )
    else:
        ray.init(
            num_cpus=args.num_cpus,
            include_dashboard=False,
            log_to_driver=False,
            logging_level=logging.WARNING,
        )
        where = f"local Ray, {args.num_cpus} CPUs"
    print(f"sweep: running {len(specs)} trials on {where} ({cfg.cpus_per_trial} per trial)", flush=True)
    task = ray.remote(num_cpus=cfg.cpus_per_trial)(run_trial)
    refs = {task.remote(spec): spec for spec in specs}
    remaining = list(refs)
    results: dict[str, dict[str, Any]] = {}

    def collect(timeout: float) -> None:
        nonlocal remaining
        # a timeout, so that Ctrl-C is seen while Ray waits
        ready, remaining = ray.wait(remaining, num_returns=len(remaining), timeout=timeout)
        for ref in ready:
            spec = refs[ref]
            try:
                res = ray.get(ref)
            except Exception as exc:  # a Ray error: the worker died, the task could not run, …
                res = {"name": spec["name"], "status": "failed", "error": _one_line(exc), "log": spec["log"]}
            results[spec["name"]] = res
            if res["status"] == "done":
                print(
                    f"sweep: {res['name']}: done ({res.get('action')}, {res.get('seconds', 0):.0f} s)",
                    flush=True,
                )
            elif res["status"] == "failed":
                print(f"sweep: {res['name']}: FAILED: {res.get('error')} (log: {res.get('log')})", flush=True)

    stop = args.out / _STOP
    try:
        while remaining:
            collect(1.0)
    except KeyboardInterrupt:
        print(
            f"sweep: interrupted: stopping {len(remaining)} trials (a running train saves a checkpoint; "
            "Ctrl-C again to leave at once) …",
            file=sys.stderr,
            flush=True,
        )
        _write_atomic(stop, "stop\n")
        deadline = time.monotonic() + STOP_WAIT_S + 30
        try:
            while remaining and time.monotonic() < deadline:
                collect(1.0)
        except KeyboardInterrupt:
            pass
        except Exception as exc:  # Ray itself went down: the trials' run directories are what counts
            print(f"marineformer sweep: warning: {_one_line(exc)}", file=sys.stderr)
        raise RunInterrupted(
            f"{len(remaining) + sum(r['status'] == 'interrupted' for r in results.values())} trials unfinished; "
            f"continue with marineformer sweep {cfg.path} --out {args.out}"
        ) from None
    finally:
        with contextlib.suppress(FileNotFoundError):
            stop.unlink()
        ray.shutdown()
    return results


def _cmd_sweep(args: argparse.Namespace) -> int:
    ray = _import_ray()
    if ray is None:
        print(INSTALL_HINT, file=sys.stderr)
        return 2
    cfg = load_sweep(args.config)
    if args.num_cpus is not None and args.address:
        raise ConfigError("--num-cpus sizes a local Ray instance; with --address the cluster's CPUs are used")
    args.num_cpus = args.num_cpus or os.cpu_count() or 1
    if args.num_cpus < 1:
        raise ConfigError("--num-cpus should be >= 1")
    if not args.address and cfg.cpus_per_trial > args.num_cpus:
        raise ConfigError(
            f"[sweep] cpus_per_trial = {cfg.cpus_per_trial} but the local Ray has {args.num_cpus} CPUs (--num-cpus)"
        )
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} is a file: give a directory")
    with _Lock(out):
        prepare_sweep_dir(cfg, out)
        with contextlib.suppress(FileNotFoundError):
            (out / _STOP).unlink()  # left by a driver that was killed while stopping
        specs = trial_specs(cfg, out)
        done = [s for s in specs if _read_done(Path(s["run_dir"])) is not None]
        todo = [s for s in specs if s not in done]
        started = [s for s in todo if Path(s["run_dir"]).exists()]
        print(
            f"sweep: {len(specs)} trials ({len(cfg.variants)} variants x {len(cfg.seeds)} seeds) in {out}: "
            f"{len(done)} done, {len(started)} to resume, {len(todo) - len(started)} new",
            flush=True,
        )
        try:
            results = _run_trials(ray, cfg, todo, args) if todo else {}
        finally:  # also after Ctrl-C: the table of what is done
            summary = summarize(cfg, out)
            _write_atomic(out / "sweep.json", json.dumps(summary, indent=1) + "\n")
    print(format_sweep_table(summary))
    print(f"wrote {out / 'sweep.json'}")
    failed = [r for r in results.values() if r.get("status") != "done"]
    for r in failed:
        print(
            f"marineformer sweep: trial {r['name']} failed: {r.get('error')} (log: {r.get('log')})",
            file=sys.stderr,
        )
    return 1 if failed else 0


def register_cli(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "sweep",
        help="train and evaluate a recipe for variants x seeds as Ray tasks (resumable; needs marineformer[sweep])",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("config", type=Path, help="the sweep file (TOML: [sweep] and [[variant]] tables)")
    p.add_argument("--out", type=Path, required=True, help="the sweep directory (an existing one resumes)")
    p.add_argument(
        "--address",
        default=None,
        help="an existing Ray cluster: 'auto' on one of its nodes, or ray://HOST:10001 (default: a local Ray)",
    )
    p.add_argument(
        "--num-cpus",
        type=int,
        default=None,
        help="CPUs of the local Ray instance (default: all of this machine's)",
    )
    p.set_defaults(func=_cmd_sweep)
