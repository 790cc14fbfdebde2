#!/usr/bin/env python3
"""The README's main job: the simulator and a policy over ROS 2, recorded and evaluated.

    scripts/build_ros.sh && python scripts/demo.py [--policy NAME] [--shield mpc]

Runs the first six lock-step episodes of test-2 (episodes 0..5: no picking, so the picture
is the policy as it is) with sim_node + policy_node (the default policy, ``default``:
models/mf-dagger-long, APF only if that directory is missing; ``--policy`` any method, the
MPC included, or a checkpoint directory; ``--shield mpc`` the MPC's shield around it) +
recorder_node, each its own process, and writes under bags/: the MCAP bag, its evaluation
JSON (``marineformer bag-eval``) and a PNG with one panel per episode in two rows, drawn as
``marineformer plot-episode`` draws one (current, obstacles and their tracks, start, goal,
the path, and where and with what the USV collided). One line puts these episodes beside
the policy's success rate on the whole set, read from its evaluation report (a shipped
policy's model card, ``models/NAME/eval-SET.json``, or Table I's ``results/NAME-SET.json``),
e.g. ``4 of 6 reached the goal; models/mf-dagger-long solves 78.0 % of test-2 (500 episodes)``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import make_tables  # noqa: E402
import rosnodes  # noqa: E402
import run_episodes  # noqa: E402

from marineformer.evaluation.bag_eval import format_episodes  # noqa: E402

EPISODES = 6  # the set's first six: two rows of three panels


def whole_set(resolved: str, shield: str, test_set: str) -> dict[str, Any] | None:
    """The policy's success rate on the whole of ``test_set`` from the report that Table I and its model
    card show (:func:`make_tables.result_path`): ``resolved`` is what the policy node resolved the policy
    to (a method, or a checkpoint directory under the repository); None when no report of that policy
    (and shield) on that set is here."""
    path = Path(resolved)
    is_dir = (rosnodes.REPO / path).is_dir() or path.is_dir()
    method, ckpt = ("", resolved) if is_dir else (resolved, None)
    report = make_tables.result_path(method, ckpt, test_set, shield or None)
    if not report.is_file():
        return None
    rep = json.loads(report.read_text())
    same = (rep.get("checkpoint") == ckpt if ckpt else rep.get("method") == method) and (
        (rep.get("shield") or "") == shield
    )
    if not same or rep.get("test_set") != test_set:
        return None  # a report of another policy under that name: not this one's rate
    s = rep["summary"]
    return {
        "report": str(report.relative_to(rosnodes.REPO)),
        "success_rate": s["success_rate"],
        "episodes": s["episodes"],
    }


def summary_line(episodes: list[dict[str, Any]], who: str, test_set: str, rate: dict[str, Any] | None) -> str:
    """``k of n reached the goal; WHO solves SR % of SET (N episodes)`` (or says that no report is here)."""
    k = sum(e["outcome"] == "success" for e in episodes)
    head = f"{k} of {len(episodes)} reached the goal"
    if rate is None:
        return (
            f"{head}; no whole-set evaluation of {who} on {test_set} is here "
            f"(marineformer eval --test-set {test_set} --episodes 500 gives one)"
        )
    return (
        f"{head}; {who} solves {rate['success_rate'] * 100:.1f} % of {test_set} ({rate['episodes']} episodes)"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--policy",
        default="",
        help="a method (apf, orca, mpc, mf-ppo, ...), a checkpoint dir, or default (default: the default "
        "policy, models/mf-dagger-long, else apf)",
    )
    ap.add_argument(
        "--shield", default="", choices=("mpc",), help="the policy node's safety shield (default: none)"
    )
    ap.add_argument("--test-set", default="test-2")
    ap.add_argument(
        "--episodes", type=int, default=EPISODES, help=f"the set's first N episodes (default {EPISODES})"
    )
    ap.add_argument("--name", default="demo", help="bags/<name>, bags/<name>.json, bags/<name>.png")
    ap.add_argument("--force", action="store_true", help="replace an existing bags/<name>")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error(f"--episodes {args.episodes}: give 1 or more")
    from marineformer.config import env_config_for
    from marineformer.errors import MarineFormerError
    from marineformer.policies.deployment import make_node_policy

    try:  # a bad --policy or --test-set: one line before any node starts
        cfg = env_config_for(args.test_set)
        label = make_node_policy(args.policy, cfg)[1]
    except MarineFormerError as exc:
        print(f"demo: {exc}", file=sys.stderr)
        return 2
    bags = rosnodes.REPO / "bags"
    bag = bags / args.name
    if bag.exists():
        if not args.force:
            print(f"{bag} exists: pass --force to replace it", file=sys.stderr)
            return 2
        shutil.rmtree(bag)
    logs = Path("/tmp") / f"marineformer-demo-logs-{args.name}"
    report = run_episodes.run(args.test_set, 0, args.episodes, args.policy, bag, logs, shield=args.shield)
    resolved = label.removeprefix("checkpoint ")
    who = resolved + (f" + shield {args.shield}" if args.shield else "")
    report["policy"] = label + (f" + shield {args.shield}" if args.shield else "")
    report["whole_set"] = whole_set(resolved, args.shield, args.test_set)
    line = summary_line(report["episodes"], who, args.test_set, report["whole_set"])
    report["summary_line"] = line
    report["bag"] = str(bag.relative_to(rosnodes.REPO))  # the report names no path of this machine
    (bags / f"{args.name}.json").write_text(json.dumps(report, indent=1))
    png = run_episodes.plot_bag(
        bag, bags / f"{args.name}.png", policy=f"{report['policy']}\n{line}", rows=min(2, args.episodes)
    )
    print(f"policy {report['policy']}, {args.test_set} episodes 0..{args.episodes - 1} (the set's first)")
    print(format_episodes(report["episodes"]))
    print(line + (f" ({report['whole_set']['report']})" if report["whole_set"] else ""))
    size = sum(f.stat().st_size for f in bag.iterdir()) / 1e6
    print(f"bag {bag} ({size:.1f} MB)\nreport {bags / (args.name + '.json')}\nplot {png}")
    return 1 if report["errors"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
