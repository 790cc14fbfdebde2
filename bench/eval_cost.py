"""What a 500-episode evaluation costs: the default policy, the same under the MPC shield, and the MPC.

Each is ``marineformer eval`` on the same set and episodes (deterministic actions, one torch
thread, one process), timed by its report's ``wall_seconds``, in one invocation so that the ratios
compare runs of one machine in one state. Keys per set: ``<set>.<name>.{wall_seconds,
success_rate}`` for ``default``, ``default+shield-mpc`` and ``mpc``, and ``<set>.ratio`` (the MPC's
seconds over the default policy's; issue 41's target: at least 10) and ``<set>.shield_ratio``.

Usage: ``python bench/eval_cost.py --out results/bench-eval.json`` (about 6 minutes on one core for
val-1 and val-2; other jobs on the machine change the seconds: compare within one invocation only);
``--policy DIR`` times another checkpoint as "default" (e.g. one with the memory features, whose
env keeps the episode's maps: issue 53).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from marineformer.devices import machine
from marineformer.evaluation.episodes import evaluate
from marineformer.policies.catalog import DEFAULT_POLICY, MODELS_DIR


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sets", default="val-1,val-2", help="comma-separated sets (default: val-1,val-2)")
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--out", type=Path, help="write the JSON here")
    ap.add_argument("--policy", type=Path, default=None, help="a checkpoint directory (default: the default policy)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    policy = args.policy or MODELS_DIR / DEFAULT_POLICY
    name = str(args.policy) if args.policy else f"models/{DEFAULT_POLICY}"
    res: dict = {"policy": name, "episodes": args.episodes, "machine": machine()}
    for s in args.sets.split(","):
        runs = {
            "default": evaluate("mf-dagger", s, episodes=args.episodes, checkpoint=policy),
            "default+shield-mpc": evaluate(
                "mf-dagger", s, episodes=args.episodes, checkpoint=policy, shield="mpc"
            ),
            "mpc": evaluate("mpc", s, episodes=args.episodes),
        }
        row = {
            k: {"wall_seconds": r["wall_seconds"], "success_rate": r["summary"]["success_rate"]}
            for k, r in runs.items()
        }
        row["ratio"] = row["mpc"]["wall_seconds"] / row["default"]["wall_seconds"]
        row["shield_ratio"] = row["mpc"]["wall_seconds"] / row["default+shield-mpc"]["wall_seconds"]
        res[s] = row
        print(
            f"{s}, {args.episodes} episodes: {res['policy']} {row['default']['wall_seconds']:.1f} s, "
            f"+ shield mpc {row['default+shield-mpc']['wall_seconds']:.1f} s, mpc {row['mpc']['wall_seconds']:.1f} s: "
            f"ratio {row['ratio']:.1f}x (shielded {row['shield_ratio']:.1f}x)"
        )
    if args.out:
        args.out.write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
