#!/usr/bin/env python3
"""The README's main job: the simulator and the default policy over ROS 2, recorded and evaluated.

    scripts/build_ros.sh && python scripts/demo.py

Runs a few lock-step test-2 episodes with sim_node + policy_node (the default
policy, ``default``: models/mf-dagger-long, APF only if that directory is missing) +
recorder_node, each its own process, and writes under bags/: the MCAP bag, its
evaluation JSON (``marineformer bag-eval``) and a PNG with one panel per episode,
drawn as ``marineformer plot-episode`` draws one (current, obstacles and their
tracks, start, goal, the path, and where and with what the USV collided).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import rosnodes  # noqa: E402
import run_episodes  # noqa: E402

from marineformer.evaluation.bag_eval import format_episodes  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--policy",
        default="",
        help="checkpoint dir, method, or default (default: the default policy, models/mf-dagger-long, else apf)",
    )
    ap.add_argument("--test-set", default="test-2")
    ap.add_argument("--start", type=int, default=2)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--name", default="demo", help="bags/<name>, bags/<name>.json, bags/<name>.png")
    ap.add_argument("--force", action="store_true", help="replace an existing bags/<name>")
    args = ap.parse_args(argv)
    bags = rosnodes.REPO / "bags"
    bag = bags / args.name
    if bag.exists():
        if not args.force:
            print(f"{bag} exists: pass --force to replace it", file=sys.stderr)
            return 2
        shutil.rmtree(bag)
    logs = Path("/tmp") / f"marineformer-demo-logs-{args.name}"
    report = run_episodes.run(args.test_set, args.start, args.episodes, args.policy, bag, logs)
    from marineformer.config import env_config_for
    from marineformer.policies.deployment import make_node_policy

    report["policy"] = make_node_policy(args.policy, env_config_for(args.test_set))[1]
    report["bag"] = str(bag.relative_to(rosnodes.REPO))  # the report names no path of this machine
    (bags / f"{args.name}.json").write_text(json.dumps(report, indent=1))
    png = run_episodes.plot_bag(bag, bags / f"{args.name}.png", policy=report["policy"])
    print(
        f"policy {report['policy']}, {args.test_set} episodes {args.start}..{args.start + args.episodes - 1}"
    )
    print(format_episodes(report["episodes"]))
    size = sum(f.stat().st_size for f in bag.iterdir()) / 1e6
    print(f"bag {bag} ({size:.1f} MB)\nreport {bags / (args.name + '.json')}\nplot {png}")
    return 1 if report["errors"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
