"""Distillation throughput: the student's training step and the planner's labelling rate.

* ``fit_step``: one gradient step of the DAgger student (MarineFormer with node heads 4,
  node layers 2, MLP head 128; a batch of 64 windows of 32 + 7 context steps, as
  ``marineformer distill`` takes them) on labelled test-2 states, ``--threads`` torch
  threads. ``ours``: the node attention as in the package (keys and values never
  formed, see ``KVAttention``); ``baseline``: the same weights with each head's keys
  and values materialised (``masked_attention`` per head, the textbook form). The
  outputs of the two agree to float precision (checked here); ``ratio`` = baseline
  time / ours.
* ``labels_per_second``: ``models/mf-dagger5`` drives 16 envs and the sensor-only
  planner that labelled it (read from its ``config.json``) labels every state,
  with one planner thread and with
  ``--label-threads`` (per-step seeds: the labels are checked to be identical);
  ``ratio`` = threaded / one thread.

Usage: ``python bench/distill.py --out results/bench-distill.json`` (short: other jobs
may share the CPU; numbers are only comparable within one invocation).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

from marineformer.algos.distill import DistillConfig, Distiller
from marineformer.checkpoints import load_batch_policy
from marineformer.config import env_config_for
from marineformer.evaluation import cpu_name
from marineformer.nn import marineformer as mf
from marineformer.oracle import OracleLabeler
from marineformer.vector_env import MarineNavVectorEnv

REPO = Path(__file__).resolve().parents[1]
# the sensor-only planner that labelled the shipped student's states (per-step seeds)
PLANNER = DistillConfig.from_dict(
    json.loads((REPO / "models" / "mf-dagger5" / "config.json").read_text())["distill"]
).oracle


def _materialised(
    self: mf.KVAttention, q: torch.Tensor, phi: torch.Tensor, mask: torch.Tensor | None
) -> torch.Tensor:
    k, v = self.key(phi), self.value(phi)
    dh = q.shape[-1] // self.heads
    parts = [
        mf.masked_attention(q[:, s : s + dh], k[..., s : s + dh], v[..., s : s + dh], mask)
        for s in range(0, q.shape[-1], dh)
    ]
    return torch.cat(parts, -1)


def drive(num_envs: int, steps: int, threads: int, seed: int) -> tuple[np.ndarray, dict, float]:
    """(labels (steps, E, 2), the last observations, labelled states per second)."""
    cfg = env_config_for("test-2")
    env = MarineNavVectorEnv(cfg, num_envs, test_set="test-2", seed=seed)
    lab = OracleLabeler(env.world, PLANNER, threads=threads)
    driver = load_batch_policy(REPO / "models" / "mf-dagger5", num_envs=num_envs, env_cfg=cfg)
    obs, _ = env.reset(seed=seed)
    for i in range(num_envs):
        lab.start(i, seed=i)
    out, n, started = [], 0, num_envs
    t0 = time.perf_counter()
    for _ in range(steps):
        live = env.live.copy()
        out.append(lab.act(live))
        a = np.asarray(driver.act(obs), np.float32)
        lab.applied(a, live)
        obs, _, term, trunc, _ = env.step(a)
        n += int(live.sum())
        done = (term | trunc) & live
        driver.reset(done)
        for i in np.flatnonzero(done):
            if env.live[i]:
                lab.start(int(i), seed=started)
                started += 1
    return np.stack(out), obs, n / (time.perf_counter() - t0)


def bench_fit(threads: int, steps: int, seed: int) -> dict[str, float]:
    cfg = env_config_for("test-2")
    torch.set_num_threads(1)
    # the states and labels of a short labelled rollout (the planner drives), as distill stores them
    net_cfg = dataclasses.replace(mf.NetworkConfig(), node_heads=4, node_layers=2, head_hidden=128)
    net = mf.build_actor_critic(net_cfg, cfg, seed=seed)
    env = MarineNavVectorEnv(cfg, 16, test_set="test-2", seed=seed)
    d = Distiller(net, env, cfg, DistillConfig(first_round_labels=6_000, rounds=1, oracle=PLANNER), seed=seed)
    d.collect(6_000, oracle_drives=True)
    d.fit(0)  # fold the data into the input normaliser
    torch.set_num_threads(threads)
    obs, starts, _, _ = d._batch()
    with torch.no_grad():
        ours_out = net.actor_mean(net.backbone.sequence(obs, starts))
    original = mf.KVAttention._multi_head
    times = {}
    try:
        for name, impl in (("baseline", _materialised), ("ours", original)):
            mf.KVAttention._multi_head = impl  # type: ignore[method-assign]
            if name == "baseline":
                with torch.no_grad():
                    diff = float((net.actor_mean(net.backbone.sequence(obs, starts)) - ours_out).abs().max())
            d.fit(3)  # warm-up
            t0 = time.perf_counter()
            d.fit(steps)
            times[name] = (time.perf_counter() - t0) / steps
    finally:
        mf.KVAttention._multi_head = original  # type: ignore[method-assign]
    return {
        "ours_ms": round(times["ours"] * 1e3, 1),
        "baseline_ms": round(times["baseline"] * 1e3, 1),
        "ratio": round(times["baseline"] / times["ours"], 2),
        "max_output_difference": diff,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2, help="torch threads of the fit step")
    ap.add_argument("--fit-steps", type=int, default=40)
    ap.add_argument("--label-steps", type=int, default=200, help="env steps of the labelling run (16 envs)")
    ap.add_argument("--label-threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    res: dict = {
        "machine": {
            "cpu": cpu_name(),
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "torch": torch.__version__,
        }
    }
    drive(16, 2, 1, args.seed)  # compile the planner (numba) outside the timings
    one, _, rate1 = drive(16, args.label_steps, 1, args.seed)
    many, _, rate_n = drive(16, args.label_steps, args.label_threads, args.seed)
    res["labels_per_second"] = {
        "one_thread": round(rate1),
        f"{args.label_threads}_threads": round(rate_n),
        "ratio": round(rate_n / rate1, 2),
        "identical_labels": bool(np.array_equal(one, many)),
    }
    res["fit_step"] = {"threads": args.threads, **bench_fit(args.threads, args.fit_steps, args.seed)}
    text = json.dumps(res, indent=2)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
