"""Distillation throughput: the student's training step and the planner's labelling rate.

* ``fit_step``: one gradient step of the DAgger student (MarineFormer with node heads 4,
  node layers 2, MLP head 128; a batch of 64 windows of 32 + 7 context steps, as
  ``marineformer distill`` takes them) on labelled test-2 states, ``--threads`` torch
  threads. ``ours``: the node attention as in the package (keys and values never
  formed, see ``KVAttention``); ``baseline``: the same weights with each head's keys
  and values materialised (``masked_attention`` per head, the textbook form). The
  outputs of the two agree to float precision (checked here); ``ratio`` = baseline
  time / ours.
* ``fit_precision``: the same gradient step in float32 and in bfloat16 autocast
  (``--fit-precision bf16``), for the shipped student's network (``models/mf-dagger5``) and a
  2.9x larger one (d_model 160, node_hidden 96, head_hidden 512, d_ff 256), each timed in
  alternating blocks (the median block counts); ``ratio`` = float32 time / bfloat16, and the
  relative difference of one batch's loss at the same weights (after the timed steps).
* ``labels_per_second``: ``models/mf-dagger`` drives 16 envs and the sensor-only
  planner that labelled ``models/mf-dagger2`` (read from its ``config.json``) labels every state,
  with one planner thread and with
  ``--label-threads`` (per-step seeds: the labels are checked to be identical);
  ``ratio`` = threaded / one thread.

* ``sonar_node``: the sonar node's forward + backward on one such fit batch (the shipped
  student's network, ``models/mf-dagger6``), in the dense form that acting uses (``dense``:
  φ of every beam of every step) and in the form the fits use (``ours``: each no-return
  beam's φ once, ``KVAttention.shared_keys``), alternating blocks (median); ``ratio`` =
  dense / ours, with the share of beams without a return in the batch and the largest
  difference of the two outputs; and the whole fit step with each form (``fit_step_*``).

* ``collect``: a round's collection as ``marineformer distill`` runs it when the student drives
  (``models/mf-dagger6`` drives 16 envs, the planner labels every state on ``--label-threads``),
  one after the other (``sequential``) and with the planner labelling in a thread while the
  student acts (``overlap``, ``Distiller.overlap``), alternating blocks (median); ``ratio`` =
  overlap / sequential labels per second, and whether the labels are identical.

Usage: ``python bench/distill.py --out results/bench-distill.json`` (short: other jobs
may share the CPU; numbers are only comparable within one invocation);
``--only-precision --out results/bench-distill-precision-NAME.json`` times only
``fit_precision`` (another CPU's float32 / bf16 ratio, listed beside the first);
``--only-sonar --out results/bench-distill-sonar.json`` times only ``sonar_node``,
``--only-collect --out results/bench-distill-collect.json`` only ``collect``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from marineformer.algos.distill import DistillConfig, Distiller, cpu_bf16_units
from marineformer.config import env_config_for
from marineformer.evaluation import cpu_name
from marineformer.nn import marineformer as mf
from marineformer.oracle import OracleLabeler
from marineformer.policy import build_from_checkpoint, load_batch_policy, read_checkpoint
from marineformer.vector_env import MarineNavVectorEnv

REPO = Path(__file__).resolve().parents[1]
# the sensor-only planner that labelled the shipped student's states (per-step seeds)
PLANNER = DistillConfig.from_dict(
    json.loads((REPO / "models" / "mf-dagger2" / "config.json").read_text())["distill"]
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
    driver = load_batch_policy(REPO / "models" / "mf-dagger", num_envs=num_envs, env_cfg=cfg)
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


def bench_sonar_node(threads: int, steps: int, seed: int, blocks: int = 5) -> dict[str, float]:
    """The sonar node's forward + backward on one fit batch: the dense form against training's."""
    cfg = env_config_for("test-2")
    torch.set_num_threads(1)
    shipped = json.loads((REPO / "models" / "mf-dagger6" / "config.json").read_text())["network"]
    net = mf.build_actor_critic(mf.NetworkConfig.from_dict(shipped), cfg, seed=seed)
    env = MarineNavVectorEnv(cfg, 16, test_set="test-2", seed=seed)
    d = Distiller(net, env, cfg, DistillConfig(first_round_labels=6_000, rounds=1, oracle=PLANNER), seed=seed)
    d.collect(6_000, oracle_drives=True)
    torch.set_num_threads(threads)
    obs, _, _, _ = d._batch()
    so = obs["so"].flatten(0, 1)  # (T * E, beams, 2), as the encoder sees a fit batch
    enc = net.backbone.encoder
    q = torch.randn(so.shape[0], enc.so_q.out_features, generator=torch.Generator().manual_seed(seed))
    q.requires_grad_(True)
    forms = {"dense": enc._sonar_dense, "ours": enc._sonar_sparse}
    diff = float((forms["dense"](so, q) - forms["ours"](so, q)).abs().max())
    times: dict[str, list[float]] = {k: [] for k in forms}
    for _ in range(blocks):
        for name, form in forms.items():
            form(so, q).square().sum().backward()  # warm-up
            t0 = time.perf_counter()
            for _ in range(steps):
                form(so, q).square().sum().backward()
            times[name].append((time.perf_counter() - t0) / steps)
    ours, dense = float(np.median(times["ours"])), float(np.median(times["dense"]))
    # the whole fit step with each form (the dense one patched in for training)
    steps_t: dict[str, list[float]] = {"dense": [], "ours": []}
    sparse = mf.MarineEncoder._sonar_sparse
    try:
        for _ in range(blocks):
            for name in steps_t:
                mf.MarineEncoder._sonar_sparse = mf.MarineEncoder._sonar_dense if name == "dense" else sparse  # type: ignore[method-assign]
                d.fit(2)  # warm-up
                t0 = time.perf_counter()
                d.fit(steps)
                steps_t[name].append((time.perf_counter() - t0) / steps)
    finally:
        mf.MarineEncoder._sonar_sparse = sparse  # type: ignore[method-assign]
    step_ours, step_dense = float(np.median(steps_t["ours"])), float(np.median(steps_t["dense"]))
    return {
        "batch_steps": int(so.shape[0]),
        "beams_without_return": round(float(((so[..., 0] == cfg.sensors.sonar_range) & (so[..., 1] == 0)).float().mean()), 4),
        "ours_ms": round(ours * 1e3, 2),
        "dense_ms": round(dense * 1e3, 2),
        "ratio": round(dense / ours, 2),
        "max_output_difference": diff,
        "fit_step_ours_ms": round(step_ours * 1e3, 1),
        "fit_step_dense_ms": round(step_dense * 1e3, 1),
        "fit_step_ratio": round(step_dense / step_ours, 2),
    }  # fmt: skip


def bench_collect(label_threads: int, labels: int, seed: int, blocks: int = 3) -> dict[str, float]:
    """A student-driven collection (models/mf-dagger6 drives, the planner labels): one after the other
    against the planner labelling in a thread while the student acts (``Distiller.overlap``)."""
    cfg = env_config_for("test-2")
    torch.set_num_threads(2)
    times: dict[str, list[float]] = {"sequential": [], "overlap": []}
    data = {}
    for b in range(blocks):
        for name in times:
            net = build_from_checkpoint(read_checkpoint(REPO / "models" / "mf-dagger6"))
            env = MarineNavVectorEnv(cfg, 16, test_set="test-2", seed=seed)
            dc = DistillConfig(
                first_round_labels=labels, rounds=1, oracle=PLANNER, label_threads=label_threads
            )
            d = Distiller(net, env, cfg, dc, seed=seed)
            d.overlap = name == "overlap"
            if b == 0:
                d.collect(16 * 4, oracle_drives=False)  # compile the planner (numba) outside the timings
            t0 = time.perf_counter()
            got = d.collect(labels, oracle_drives=False)["labels"]
            times[name].append(got / (time.perf_counter() - t0))
            data[name] = d.data.labels[: d.data.size].copy()
    seq, ovl = float(np.median(times["sequential"])), float(np.median(times["overlap"]))
    return {
        "label_threads": label_threads,
        "labels": labels,
        "sequential_labels_per_s": round(seq),
        "overlap_labels_per_s": round(ovl),
        "ratio": round(ovl / seq, 2),
        "identical_labels": bool(np.array_equal(data["sequential"], data["overlap"])),
    }


def _loss(d: Distiller, batch: tuple, bf16: bool) -> float:
    obs, starts, y, mask = batch
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        mean = d.policy.actor_mean(d.policy.backbone.sequence(obs, starts))
    err = (mean.float().clamp(-1.0, 1.0) - y).square().sum(-1)
    return float((err * mask).sum() / mask.sum())


def bench_precision(threads: int, steps: int, seed: int, blocks: int = 5) -> dict[str, dict[str, float]]:
    cfg = env_config_for("test-2")
    shipped = json.loads((REPO / "models" / "mf-dagger5" / "config.json").read_text())["network"]
    nets = {
        "shipped": mf.NetworkConfig.from_dict(shipped),
        "large": mf.NetworkConfig.from_dict({**shipped, "d_model": 160, "node_hidden": 96, "head_hidden": 512, "d_ff": 256}),
    }  # fmt: skip
    out = {}
    for name, net_cfg in nets.items():
        torch.set_num_threads(1)
        net = mf.build_actor_critic(net_cfg, cfg, seed=seed)
        env = MarineNavVectorEnv(cfg, 16, test_set="test-2", seed=seed)
        dc = DistillConfig(first_round_labels=6_000, rounds=1, oracle=PLANNER)
        d = Distiller(net, env, cfg, dc, seed=seed)
        d.collect(6_000, oracle_drives=True)
        d.fit(0)
        torch.set_num_threads(threads)
        times: dict[str, list[float]] = {"fp32": [], "bf16": []}
        for _ in range(blocks):
            for precision in ("fp32", "bf16"):
                d.cfg = dataclasses.replace(dc, fit_precision=precision)
                d.fit(3)  # warm-up
                t0 = time.perf_counter()
                d.fit(steps)
                times[precision].append((time.perf_counter() - t0) / steps)
        batch = d._batch()  # after the timed steps, so that the student's actions are no longer ~0
        diff = abs(_loss(d, batch, True) / _loss(d, batch, False) - 1.0)
        t32, t16 = float(np.median(times["fp32"])), float(np.median(times["bf16"]))
        out[name] = {
            "parameters": sum(p.numel() for p in net.parameters()),
            "fp32_ms": round(t32 * 1e3, 1),
            "bf16_ms": round(t16 * 1e3, 1),
            "ratio": round(t32 / t16, 2),
            "loss_relative_difference": float(f"{diff:.2e}"),
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2, help="torch threads of the fit step")
    ap.add_argument("--fit-steps", type=int, default=40)
    ap.add_argument("--label-steps", type=int, default=200, help="env steps of the labelling run (16 envs)")
    ap.add_argument("--label-threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--only-precision",
        action="store_true",
        help="time only fit_precision (float32 against bf16 on another CPU: write it to "
        "results/bench-distill-precision-NAME.json, which the README lists beside bench-distill.json's)",
    )
    ap.add_argument(
        "--only-sonar",
        action="store_true",
        help="time only sonar_node (write it to results/bench-distill-sonar.json, which the README cites)",
    )
    ap.add_argument(
        "--only-collect",
        action="store_true",
        help="time only collect (write it to results/bench-distill-collect.json, which the README cites)",
    )
    ap.add_argument("--collect-labels", type=int, default=20_000, help="labels of each timed collection")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    res: dict = {
        "machine": {
            "cpu": cpu_name(),
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "torch": torch.__version__,
            "bf16_units": cpu_bf16_units() or [],
        }
    }
    everything = not (args.only_precision or args.only_sonar or args.only_collect)
    if everything:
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
    if everything or args.only_collect:
        res["collect"] = bench_collect(args.label_threads, args.collect_labels, args.seed)
    if everything or args.only_sonar:
        res["sonar_node"] = {
            "threads": args.threads,
            **bench_sonar_node(args.threads, args.fit_steps, args.seed),
        }
    if everything or args.only_precision:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # the slow-bf16 warning: timing it is the point
            res["fit_precision"] = {
                "threads": args.threads,
                **bench_precision(args.threads, args.fit_steps, args.seed),
            }
    text = json.dumps(res, indent=2)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
