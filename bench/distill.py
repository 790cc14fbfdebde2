"""Distillation throughput: the student's fit step and the labelling rate, in one run.

* ``fit``: gradient steps per second of the default student (models/mf-dagger5's network; a batch
  of 64 windows of 32 + 7 context steps, as ``marineformer distill`` fits) on labelled test-2
  states, at 1 and 2 torch threads, eager and through ``torch.compile`` (``[run] compile``; its
  compile time, the first steps, reported apart), and on CUDA when torch sees a GPU. Keys:
  ``fit.threads_1``, ``fit.threads_2`` (``eager_steps_per_s``, ``compiled_steps_per_s``,
  ``compile_s``), ``fit.compile_ratio`` (compiled / eager at 2 threads), ``fit.cuda`` (or the
  reason it is absent).
* ``label_workers``: labelled steps per second of a DAgger round's collection in chunks
  (:mod:`marineformer.algos.labelling`: models/mf-dagger5 drives, the teacher labels every state)
  with 1 label worker (in this process) and 2 (Ray tasks, local Ray), for each teacher: the
  sensor-level planner of configs/mf-dagger-long.toml and the sensor-only MPC. The two give
  byte-identical labels (checked here). Keys: ``label_workers.<teacher>.{one,two,ratio,
  identical_labels}`` and ``label_workers.ratio`` (the recipe's teacher, sensor).

Usage: ``python bench/distill.py --out results/bench-distill.json`` (about 10 minutes on 2 cores;
other jobs on the machine change the numbers: compare within one invocation only).

``--device cuda`` (scripts/gpu_check.sh runs it) measures the fit alone (``--fit-only`` is implied):
on the GPU eager and through ``torch.compile``, against the same run's CPU figure (eager, 2 threads),
on the same labelled states. Keys: ``fit.device``, ``fit.gpu``, ``fit.cpu_eager_steps_per_s``,
``fit.eager_steps_per_s``, ``fit.compiled_steps_per_s``, ``fit.compile_s``, ``fit.eager_vs_cpu``,
``fit.compiled_vs_eager``, ``fit.compiled_vs_cpu``. ``--device cpu --fit-only`` measures the same on
the CPU (eager is then the CPU figure).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch

from marineformer.algos.distill import Distiller
from marineformer.algos.labelling import ChunkRunner, ChunkSpec, run_chunk
from marineformer.baselines.mpc import MPCParams
from marineformer.config import env_config_for
from marineformer.devices import cpu_state, machine
from marineformer.nn.marineformer import build_actor_critic
from marineformer.recipes import load_recipe
from marineformer.sim.vector_env import MarineNavVectorEnv
from marineformer.train.cli import recipe_configs

REPO = Path(__file__).resolve().parents[1]
RECIPE = REPO / "configs" / "mf-dagger-long.toml"


def _student() -> tuple[dict[str, torch.Tensor], object]:
    from marineformer.policies.checkpoints import build_from_checkpoint, read_checkpoint

    ckpt = read_checkpoint(REPO / "models" / "mf-dagger5")
    return cpu_state(build_from_checkpoint(ckpt)), ckpt.net_cfg


def label_states(cfg, net_cfg, episodes: int = 24):
    """The labelled test-2 states every fit below trains on: ``episodes`` episodes the planner drives."""
    env = env_config_for("test-2")
    return run_chunk(
        env,
        dataclasses.replace(cfg, chunk_episodes=episodes),
        net_cfg,
        None,
        0,
        ChunkSpec(0, 0, episodes, True),
    )


def bench_fit(
    cfg, net_cfg, steps: int, threads: int, compile: bool, device: str = "cpu", data=None
) -> dict[str, float]:
    env = env_config_for("test-2")
    torch.set_num_threads(threads)
    data = label_states(cfg, net_cfg) if data is None else data
    net = build_actor_critic(net_cfg, env, seed=0)
    d = Distiller(net, MarineNavVectorEnv(env, 2, seed=0), env, cfg, seed=0, device=device, compile=compile)
    d.data.add_block(data.obs, data.starts, data.labels)
    t0 = time.perf_counter()
    d.fit(5)  # warm-up (and, compiled, the compile: torch compiles on the first calls)
    warm = time.perf_counter() - t0
    if device != "cpu":
        torch.cuda.synchronize()
    t1 = time.perf_counter()
    d.fit(steps)
    if device != "cpu":
        torch.cuda.synchronize()
    rate = steps / (time.perf_counter() - t1)
    return {"steps_per_s": round(rate, 2), "warm_up_s": round(warm, 1)}


def bench_labels(cfg, net_cfg, state, labels: int, address: str | None) -> dict[str, object]:
    env = env_config_for("test-2")
    out: dict[str, object] = {}
    results = {}
    for workers in (1, 2):
        runner = ChunkRunner(workers, address)
        try:
            # warm-up: the workers import, load the compiled kernels and build their envs once
            runner.run(env, cfg, net_cfg, state, 0, 1, False, 1, [], lambda r: None)
            t0 = time.perf_counter()
            chunks = runner.run(env, cfg, net_cfg, state, 0, 2, False, labels, [], lambda r: None)
            seconds = time.perf_counter() - t0
        finally:
            runner.close()
        n = sum(c.size for c in chunks)
        results[workers] = np.concatenate([c.labels for c in chunks])
        out["one" if workers == 1 else "two"] = round(n / seconds)
    out["ratio"] = round(float(out["two"]) / float(out["one"]), 2)
    out["identical_labels"] = bool(np.array_equal(results[1], results[2]))
    return out


def bench_fit_on(cfg, net_cfg, steps: int, device: str, threads: int = 2) -> dict[str, object]:
    """The fit on ``device``, eager and compiled, against the CPU's eager fit of the same states (torch
    on ``threads`` threads)."""
    t0 = time.perf_counter()
    data = label_states(cfg, net_cfg)
    label_s = time.perf_counter() - t0
    cpu = bench_fit(cfg, net_cfg, steps, threads, False, data=data)
    eager = cpu if device == "cpu" else bench_fit(cfg, net_cfg, steps, threads, False, device, data=data)
    comp = bench_fit(cfg, net_cfg, steps, threads, True, device, data=data)
    e, c, base = eager["steps_per_s"], comp["steps_per_s"], cpu["steps_per_s"]
    return {
        "device": device,
        "gpu": torch.cuda.get_device_name(torch.device(device)) if device.startswith("cuda") else None,
        "steps": steps,
        "labelled_states": int(data.size),
        "labelling_s": round(label_s, 1),
        "cpu_threads": threads,
        "cpu_eager_steps_per_s": base,
        "eager_steps_per_s": e,
        "compiled_steps_per_s": c,
        "compile_s": comp["warm_up_s"],
        "eager_vs_cpu": round(e / base, 2),
        "compiled_vs_eager": round(c / e, 2),
        "compiled_vs_cpu": round(c / base, 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fit-steps", type=int, default=60)
    ap.add_argument("--labels", type=int, default=24_000, help="labelled steps per timed collection")
    ap.add_argument("--address", default=None, help="a Ray cluster for the 2-worker runs (default local)")
    ap.add_argument("--device", default="cpu", help="cpu (default) or cuda / cuda:N: the fit on that device")
    ap.add_argument("--fit-only", action="store_true", help="only the fit (implied by a CUDA --device)")
    ap.add_argument("--threads", type=int, default=2, help="torch threads of the --fit-only fits (default 2)")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    from marineformer.devices import resolve_device
    from marineformer.errors import ConfigError

    try:
        device = str(resolve_device(args.device, "--device"))
    except ConfigError as exc:
        raise SystemExit(f"bench/distill.py: {exc}") from None
    if args.fit_steps < 1 or args.threads < 1:
        raise SystemExit("bench/distill.py: --fit-steps and --threads: give 1 or more")
    _, cfg, _ = recipe_configs(load_recipe(RECIPE))
    cfg = dataclasses.replace(cfg, chunk_episodes=16, label_threads=1)
    state, net_cfg = _student()
    res: dict = {"machine": machine(), "recipe": str(RECIPE.relative_to(REPO))}
    if args.fit_only or device != "cpu":
        res["fit"] = bench_fit_on(cfg, net_cfg, args.fit_steps, device, args.threads)
        _write(res, args.out)
        return
    teachers = {"sensor": cfg, "mpc": dataclasses.replace(cfg, mpc=MPCParams())}
    res["label_workers"] = {
        name: bench_labels(c, net_cfg, state, args.labels, args.address) for name, c in teachers.items()
    }
    res["label_workers"]["ratio"] = res["label_workers"]["sensor"]["ratio"]
    fit: dict = {}
    for threads in (1, 2):
        eager = bench_fit(cfg, net_cfg, args.fit_steps, threads, False)
        comp = bench_fit(cfg, net_cfg, args.fit_steps, threads, True)
        fit[f"threads_{threads}"] = {
            "eager_steps_per_s": eager["steps_per_s"],
            "compiled_steps_per_s": comp["steps_per_s"],
            "compile_s": comp["warm_up_s"],
        }
    fit["compile_ratio"] = round(
        fit["threads_2"]["compiled_steps_per_s"] / fit["threads_2"]["eager_steps_per_s"], 2
    )
    fit["threads_ratio"] = round(
        fit["threads_2"]["eager_steps_per_s"] / fit["threads_1"]["eager_steps_per_s"], 2
    )
    if torch.cuda.is_available():
        e = bench_fit(cfg, net_cfg, args.fit_steps, 2, False, "cuda")
        c = bench_fit(cfg, net_cfg, args.fit_steps, 2, True, "cuda")
        fit["cuda"] = {"gpu": torch.cuda.get_device_name(0), "eager_steps_per_s": e["steps_per_s"],
                       "compiled_steps_per_s": c["steps_per_s"], "compile_s": c["warm_up_s"]}  # fmt: skip
    else:
        fit["cuda"] = "not measured: torch sees no CUDA device on this machine"
    res["fit"] = fit
    _write(res, args.out)


def _write(res: dict, out: Path | None) -> None:
    text = json.dumps(res, indent=2)
    print(text)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text + "\n")


if __name__ == "__main__":
    main()
