"""Fixed-label checks of a ``marineformer distill`` run: how well its students fit its labels.

    python scripts/fit_check.py loss --run RUN --checkpoint CKPT [CKPT ...] [--rounds R ...]
    python scripts/fit_check.py fit --run RUN --rounds R --steps N [--batch B --window W] --out DIR

``loss``: the imitation loss of each checkpoint (the fit's own: Δv and Δθ in units of their limits,
squared and summed) on the labels of RUN's rounds, over random windows drawn as the fit draws them,
overall and by the nearest obstacle the observation shows (a tracked obstacle's surface, a sonar
return). A round the checkpoint was not fitted on (a later one: the states its own student drove
through) says how well the fit carries over to the states that student reaches.

``fit``: a fresh student with RUN's network, fitted on the labels of RUN's first R rounds by
:meth:`marineformer.algos.distill.Distiller.fit` (the same loss, input normaliser, Adam, gradient
clipping and learning-rate schedule as ``marineformer distill``), for N gradient steps of B windows of
W loss steps (the node options, e.g. ``--d-model 160``, change the fresh student's network from
RUN's; ``--lr``, ``--min-lr`` and ``--max-grad-norm`` change RUN's learning rates and clipping,
``--near-weight`` / ``--near-radius`` how often windows near obstacles are drawn (critical states), saved
with the fit's other distill settings; the options since removed from ``distill`` that an older RUN
used are named on stderr and left out); written as ``DIR/checkpoints/fit`` (``marineformer eval --method
mf-dagger --checkpoint DIR`` loads it). It labels nothing and drives nothing, so its time is no training budget: it compares fits on the same
labels.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from marineformer.algos.distill import DistillConfig, Distiller, removed_options_in_use, sample_windows
from marineformer.config import EnvConfig
from marineformer.errors import CheckpointError, ConfigError
from marineformer.nn.marineformer import NetworkConfig, build_actor_critic
from marineformer.policies.checkpoints import build_from_checkpoint, read_checkpoint, resolve_checkpoint
from marineformer.sim.sensors import nearest_obstacle_distances
from marineformer.sim.vector_env import MarineNavVectorEnv
from marineformer.train.cli import add_node_options, node_options
from marineformer.train.distill import read_round, round_file, save_student

# nearest obstacle seen (m): a tracked obstacle's surface (ao) or a sonar return (so)
GROUPS = ("ao < 1 m", "ao 1-3 m", "so < 1.5 m", "so 1.5-3 m", "nothing within 3 m", "all")


Round = tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]  # observations by key, episode starts, labels


def _need(run: Path, r: int) -> str:
    return f"{run} has no labels of round {r}"


def _read(run: Path, r: int) -> Round:
    return read_round(run, r, _need(run, r))


def _groups(obs: dict[str, np.ndarray], usv_r: float) -> dict[str, np.ndarray]:
    d_ao, d_so = nearest_obstacle_distances(obs, usv_r)
    return {
        "ao < 1 m": d_ao < 1.0,
        "ao 1-3 m": (d_ao >= 1.0) & (d_ao < 3.0),
        "so < 1.5 m": d_so < 1.5,
        "so 1.5-3 m": (d_so >= 1.5) & (d_so < 3.0),
        "nothing within 3 m": (d_ao >= 3.0) & (d_so >= 3.0),
        "all": np.ones(len(d_ao), bool),
    }


@torch.no_grad()
def step_losses(ckpt_path: Path, data: Round, batches: int, seed: int) -> np.ndarray:
    """Per labelled step, the checkpoint's mean loss over the windows that scored it (NaN: none did)."""
    ckpt = read_checkpoint(ckpt_path)
    pol = build_from_checkpoint(ckpt)
    bb = pol.backbone
    window = int(ckpt.config.get("distill", {}).get("window", DistillConfig.window))
    ctx = bb.context_len
    W = ctx + window
    obs_np, ep_starts, labels = data
    n = len(labels)
    if n <= W:
        raise CheckpointError(f"{n} labelled steps are too few for windows of {W}")
    total, count = np.zeros(n), np.zeros(n)
    rng = np.random.default_rng(seed)
    for _ in range(batches):
        idx, starts, mask = sample_windows(ep_starts, ctx, window, 64, rng)
        feat = bb.sequence({k: torch.from_numpy(v[idx]) for k, v in obs_np.items()}, torch.from_numpy(starts))
        err = (pol.actor_mean(feat).clamp(-1.0, 1.0) - torch.from_numpy(labels[idx])).square().sum(-1)
        np.add.at(total, idx[mask], err.numpy()[mask])
        np.add.at(count, idx[mask], 1.0)
    with np.errstate(invalid="ignore"):
        return total / count


def cmd_loss(args: argparse.Namespace) -> dict:
    run = Path(args.run)
    usv_r = EnvConfig.from_dict(read_checkpoint(resolve_checkpoint(run)).config["env"]).world.usv_radius
    out: dict = {"run": str(run), "batches": args.batches, "rounds": {}}
    print("| checkpoint | labels of round | " + " | ".join(GROUPS) + " |")
    print("|---|---|" + "---|" * len(GROUPS))
    for r in args.rounds:
        data = _read(run, r)
        groups = _groups(data[0], usv_r)
        shares = {g: float(s.mean()) for g, s in groups.items()}
        out["rounds"][str(r)] = {"labels": int(len(data[2])), "shares": shares, "loss": {}}
        print(
            f"| (share of round {r}'s states) | {r} | "
            + " | ".join(f"{shares[g] * 100:.1f} %" for g in GROUPS)
            + " |"
        )
        for ck in args.checkpoint:
            loss = step_losses(Path(ck), data, args.batches, seed=r)
            scored = ~np.isnan(loss)
            row = {g: float(loss[s & scored].mean()) for g, s in groups.items()}
            out["rounds"][str(r)]["loss"][ck] = row
            print(f"| {ck} | {r} | " + " | ".join(f"{row[g]:.4f}" for g in GROUPS) + " |")
    return out


def cmd_fit(args: argparse.Namespace) -> dict:
    run = Path(args.run)
    src = read_checkpoint(resolve_checkpoint(run)).config
    if src.get("algo") != "distill":
        raise CheckpointError(f"{run} is not a `marineformer distill` run")
    env_cfg = EnvConfig.from_dict(src["env"])
    net_opts = node_options(args)  # the fresh student's network: RUN's, with these changed
    net_cfg = NetworkConfig.from_dict({**src["network"], **net_opts})
    run_cfg = DistillConfig.from_dict(src["distill"])
    dropped = removed_options_in_use(src["distill"])
    if dropped:
        print(f"fit_check: {run} used options since removed ({', '.join(dropped)}): fitting without them",
              file=sys.stderr)  # fmt: skip
    n = 0
    for r in range(args.rounds):
        with np.load(round_file(run, r, _need(run, r)), allow_pickle=False) as z:
            n += len(z["labels"])  # the labels alone: the round's observations are read below
    cfg = dataclasses.replace(
        run_cfg,
        num_envs=1,
        first_round_labels=n,
        rounds=1,
        batch=args.batch,
        window=args.window,
        round_grad_steps=(args.steps,),
        fit_checkpoint_steps=0,
        learning_rate=run_cfg.learning_rate if args.lr is None else args.lr,
        min_learning_rate=run_cfg.min_learning_rate if args.min_lr is None else args.min_lr,
        max_grad_norm=run_cfg.max_grad_norm if args.max_grad_norm is None else args.max_grad_norm,
        near_weight=run_cfg.near_weight if args.near_weight is None else args.near_weight,
        near_radius=run_cfg.near_radius if args.near_radius is None else args.near_radius,
        label_threads=1,
    ).validate()
    seed = int(src["seed"]) if args.seed is None else args.seed
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    env = MarineNavVectorEnv(env_cfg, 1, test_set=src["test_set"], seed=seed)
    d = Distiller(build_actor_critic(net_cfg, env_cfg, seed=seed), env, env_cfg, cfg, seed=seed)
    for r in range(args.rounds):  # one round at a time: the data is held once
        d.data.add_block(*_read(run, r))
    t0 = time.perf_counter()
    res = d.fit(args.steps)
    fit_s = time.perf_counter() - t0
    d.round = 1
    d.history = [{"round": 0.0, "labels": float(n), "grad_steps": float(args.steps), "loss": res["loss"],
                  "fit_s": fit_s}]  # fmt: skip
    meta = {
        "test_set": src["test_set"],
        "seed": seed,
        "num_envs": 1,
        "fit_check": {
            "run": str(run),
            "rounds": args.rounds,
            "steps": args.steps,
            "batch": args.batch,
            "window": args.window,
            "near_weight": cfg.near_weight,
            "near_radius": cfg.near_radius,
            "fit_s": fit_s,
            "threads": torch.get_num_threads(),
            "network": net_opts,
            "num_parameters": sum(p.numel() for p in d.policy.parameters()),
        },  # fmt: skip
    }
    path = save_student(Path(args.out), d, meta, "fit")
    params = meta["fit_check"]["num_parameters"]
    print(f"fit: {params:,} parameters, {n} labels, {args.steps} steps of {args.batch} x {args.window}, mean loss {res['loss']:.4f}, "
          f"{fit_s:.0f} s ({args.steps / fit_s:.2f} steps/s) -> {path}")  # fmt: skip
    return meta["fit_check"] | {"labels": n, "mean_loss": res["loss"]}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    lo = sub.add_parser("loss", help="the loss of checkpoints on a run's labels, by nearest obstacle")
    lo.add_argument("--run", required=True)
    lo.add_argument("--checkpoint", nargs="+", required=True)
    lo.add_argument("--rounds", type=int, nargs="+", required=True, help="rounds whose labels to score")
    lo.add_argument("--batches", type=int, default=80, help="batches of 64 windows per round (default 80)")
    lo.add_argument("--out", type=Path, default=None, help="also write the table as JSON")
    fi = sub.add_parser("fit", help="fit a fresh student on a run's first rounds of labels")
    fi.add_argument("--run", required=True)
    fi.add_argument("--rounds", type=int, required=True, help="fit on the labels of rounds 0..R-1")
    fi.add_argument("--steps", type=int, required=True)
    fi.add_argument("--batch", type=int, default=DistillConfig.batch)
    fi.add_argument("--window", type=int, default=DistillConfig.window)
    fi.add_argument("--seed", type=int, default=None, help="default: the run's")
    fi.add_argument("--lr", type=float, default=None, help="peak learning rate (default: the run's)")
    fi.add_argument("--min-lr", type=float, default=None, help="cosine schedule's end (default: the run's)")
    fi.add_argument(
        "--max-grad-norm", type=float, default=None, help="gradient clipping (default: the run's)"
    )
    fi.add_argument(
        "--near-weight",
        type=float,
        default=None,
        help="draw windows with an obstacle within --near-radius this many times as often (default: the run's)",
    )
    fi.add_argument("--near-radius", type=float, default=None, help="m (default: the run's)")
    fi.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    fi.add_argument("--out", required=True)
    add_node_options(fi)
    args = ap.parse_args(argv)
    try:
        run_command(args)
    except (CheckpointError, ConfigError) as exc:
        ap.exit(2, f"fit_check: error: {exc}\n")


def run_command(args: argparse.Namespace) -> None:
    if args.cmd == "loss":
        report = cmd_loss(args)
        if args.out is not None:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(report, indent=1))
    else:
        cmd_fit(args)


if __name__ == "__main__":
    main()
