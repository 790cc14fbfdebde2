"""Evaluate recorded MCAP bags: ``marineformer bag-eval BAG [--policy P] [--out FILE.json]``.

ROS-free: bags are read by :mod:`marineformer.contract.bags` (``rosbags`` only), messages
decoded by the duck-typed codecs of :mod:`marineformer.contract` (the message contract,
pure numpy). A bag is a rosbag2 directory (``metadata.yaml`` + ``*.mcap``) or a
bare ``.mcap`` file, as written by ``marine_nav recorder_node``.

* Per-episode outcomes (from the simulator's ``episode`` end events), path
  length (reported, and re-measured from ``odom``), steps and the docs/spec.md §7
  summary (SR with its Wilson interval, collision / timeout rates, PL over the
  successes) of every *complete* episode (a start and an end event).
* ``--policy P`` (a checkpoint directory or a method name) replays the recorded
  observations open-loop through P (history reset at each episode start) and
  reports how its commands differ from the recorded ones, step by step;
  ``--mpc-params`` gives ``--policy mpc`` the policy node's ``mpc_params`` (its maps
  and forecasts are rebuilt from the recorded observations, as the node built them).
* A truncated bag (recorder killed: no MCAP summary or no ``metadata.yaml``) is
  scanned record by record up to the damage: a warning says what was recovered,
  the complete episodes it holds are evaluated and the partial ones named;
  ``marineformer bag-reindex DIR`` rewrites it as a readable bag. A file cut before
  its first complete message is "truncated at byte N of M and holds no complete
  message" (nothing could be read), not a foreign bag. A bag without the
  MarineFormer topics is refused. Exit status: 0 evaluated, 1 no complete
  episode, 2 bad input.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from marineformer.config import EnvConfig
from marineformer.contract import codecs
from marineformer.contract import observation as obs_mod
from marineformer.contract.bags import (
    BagError,
    EpisodeRecord,
    bag_episodes,
    episode_env_config,
    partial_episodes,
    read_bag,
    reindex_bag,
    step_observations,
)
from marineformer.errors import MarineFormerError
from marineformer.policies.deployment import command_from_action, make_node_policy, mpc_params

__all__ = ["evaluate_bag", "format_episodes", "register_cli", "main"]


# ------------------------------------------------------------------ episodes


def _odom_path_length(ep: EpisodeRecord) -> float:
    pts = [
        (float(m["odom"].pose.pose.position.x), float(m["odom"].pose.pose.position.y))
        for _, m in sorted(ep.steps.items())
        if "odom" in m
    ]
    if len(pts) < 2:
        return 0.0
    p = np.asarray(pts)
    return float(np.sum(np.hypot(*np.diff(p, axis=0).T)))


def evaluate_bag(path: Path | str, policy: str | None = None, mpc: str = "") -> dict[str, Any]:
    """Per-episode outcomes and the summary of a bag; with ``policy``, the open-loop replay (``mpc``: the
    MPCParams overrides of ``policy`` mpc, as the node's ``mpc_params``)."""
    from marineformer.evaluation.episodes import summarise

    contents = read_bag(path)
    errors = list(contents.errors)
    partial: list[int] = []
    try:
        episodes, ns = bag_episodes(contents)
        partial = partial_episodes(contents, ns, episodes)
    except BagError as exc:
        errors.append(str(exc))
        episodes, ns = [], ""
    rows = []
    replay_rows = []
    for ep in episodes:
        cfg = episode_env_config(ep)
        steps = int(ep.end.get("steps", max(len(ep.steps) - 1, 0)))
        rows.append(
            {
                "index": int(ep.end["episode"]),
                "test_set": ep.start.get("test_set"),
                "outcome": str(ep.end.get("outcome")),
                "path_length": float(ep.end.get("path_length", _odom_path_length(ep))),
                "path_length_odom": _odom_path_length(ep),
                "steps": steps,
                "time": steps * cfg.world.dt,
                "return": ep.end.get("return"),
                "recorded_steps": len(ep.steps),
                "recorded_cmds": len(ep.cmds),
            }
        )
    report: dict[str, Any] = {
        "bag": str(path),
        "namespace": ns,
        "complete": not errors and not contents.warnings and not partial,
        "errors": errors,
        "warnings": list(contents.warnings),
        "partial_episodes": partial,
        "summary": summarise(rows),
        "episodes": rows,
    }
    if policy is not None and episodes:
        label = policy
        params = mpc_params(mpc)
        for ep in episodes:
            cfg = episode_env_config(ep)
            pol, label, pcfg = make_node_policy(policy, cfg, params)
            replay_rows.append(_replay(ep, pol, pcfg))
        report["replay"] = {"policy": label, "episodes": replay_rows, "summary": _replay_summary(replay_rows)}
    return report


def _replay(ep: EpisodeRecord, policy: Any, cfg: EnvConfig) -> dict[str, Any]:
    layout = obs_mod.SensorLayout.from_config(cfg)
    policy.reset(np.ones(1, bool))
    d_speed, d_rate, same = [], [], 0
    for stamp, obs, step in step_observations(ep, layout):
        if stamp >= int(ep.end["stamp_ns"]):
            break  # the terminal state: nothing was commanded from it
        action = np.asarray(policy.act({k: v[None] for k, v in obs.items()}), np.float32)[0]
        speed, dth = command_from_action(step.water_speed, action, cfg)
        rec = ep.cmds.get(stamp)
        if rec is None:
            continue
        _, r_speed, r_dth = codecs.decode_cmd(rec, cfg.world.dt)
        ds, dr = abs(speed - r_speed), abs(dth - r_dth)
        d_speed.append(ds)
        d_rate.append(dr)
        same += int(ds < 1e-6 and dr < 1e-6)
    n = len(d_speed)
    return {
        "index": int(ep.end["episode"]),
        "compared_steps": n,
        "identical_fraction": same / n if n else None,
        "speed_abs_diff_mean": float(np.mean(d_speed)) if n else None,
        "speed_abs_diff_max": float(np.max(d_speed)) if n else None,
        "dtheta_abs_diff_mean": float(np.mean(d_rate)) if n else None,
        "dtheta_abs_diff_max": float(np.max(d_rate)) if n else None,
    }


def _replay_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    n = sum(r["compared_steps"] for r in rows)
    if not n:
        return {"compared_steps": 0}
    w = [r["compared_steps"] for r in rows]

    def wmean(key: str) -> float:
        return float(sum(r[key] * k for r, k in zip(rows, w, strict=True) if r[key] is not None) / n)

    return {
        "compared_steps": n,
        "identical_fraction": wmean("identical_fraction"),
        "speed_abs_diff_mean": wmean("speed_abs_diff_mean"),
        "speed_abs_diff_max": max(r["speed_abs_diff_max"] or 0.0 for r in rows),
        "dtheta_abs_diff_mean": wmean("dtheta_abs_diff_mean"),
        "dtheta_abs_diff_max": max(r["dtheta_abs_diff_max"] or 0.0 for r in rows),
    }


# ------------------------------------------------------------------ offline learning data


# ------------------------------------------------------------------ CLI


def format_episodes(rows: list[dict[str, Any]]) -> str:
    """Per-episode table: index, outcome, steps, path length (as ``run_episodes`` prints it)."""
    lines = [f"{'episode':>7} {'outcome':<10} {'steps':>5} {'PL (m)':>8}"]
    for e in rows:
        lines.append(f"{e['index']:>7} {e['outcome']:<10} {e['steps']:>5} {e['path_length']:>8.2f}")
    return "\n".join(lines)


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def _cmd_bag_eval(args: argparse.Namespace, prog: str = "marineformer bag-eval") -> int:
    """The command; exit status 0 (episodes evaluated, a recovered bag included: its warnings on
    stderr), 1 (no complete episode in the bag), 2 (bad input: no bag, or not a marine_nav recording)."""
    report = evaluate_bag(args.bag, policy=args.policy, mpc=args.mpc_params)
    s = report["summary"]
    for warn in report["warnings"]:
        print(f"{prog}: warning: {warn}", file=sys.stderr)
    if report["errors"]:  # nothing to summarise: only what is wrong
        for err in report["errors"]:
            print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    partial = report["partial_episodes"]
    dropped = (
        f"; {_plural(len(partial), 'partial episode')} dropped ({', '.join(map(str, partial))})"
        if partial
        else ""
    )
    if not report["episodes"]:
        print(f"{prog}: error: {args.bag} holds no complete episode{dropped}", file=sys.stderr)
        return 1
    print(format_episodes(report["episodes"]))
    pl = "-" if s["path_length"] is None else f"{s['path_length']:.2f} m"
    print(
        f"{_plural(s['episodes'], 'complete episode')}: SR {s['success_rate'] * 100:.1f}% "
        f"[{s['success_ci95'][0] * 100:.1f}, {s['success_ci95'][1] * 100:.1f}], "
        f"collision {s['collision_rate'] * 100:.1f}%, timeout {s['timeout_rate'] * 100:.1f}%, PL {pl}{dropped}"
    )
    if "replay" in report:
        r = report["replay"]["summary"]
        if r["compared_steps"]:
            print(
                f"replay through {report['replay']['policy']}: {r['compared_steps']} steps, "
                f"{r['identical_fraction'] * 100:.1f}% identical commands, |Δspeed| mean "
                f"{r['speed_abs_diff_mean']:.4f} m/s, |Δθ| mean {r['dtheta_abs_diff_mean']:.4f} rad"
            )
    if args.out:
        from marineformer.evaluation.episodes import write_report

        write_report(args.out, report)
    return 0


def _cmd_bag_reindex(args: argparse.Namespace) -> int:
    done = reindex_bag(args.bag)
    if not done["reindexed"]:
        print(f"{args.bag}: {done['reason']} ({done['messages']:,} messages); nothing to do")
        return 0
    print(
        f"{args.bag}: wrote metadata.yaml and an indexed MCAP file of {done['messages']:,} messages on "
        f"{done['topics']} topics; the original is {done['original']}"
    )
    return 0


def _bag_eval_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", type=Path, help="rosbag2 directory or .mcap file (marine_nav recorder_node)")
    p.add_argument(
        "--policy", default=None, help="replay the bag open-loop through this checkpoint or method"
    )
    p.add_argument(
        "--mpc-params",
        default="",
        help="with --policy mpc: MPCParams overrides, as the policy node's mpc_params (e.g. "
        "flow_model=map,static_model=map,forecast=learned; default: the MPC's defaults)",
    )
    p.add_argument("--out", default=None, help="write the JSON report here")


def register_cli(sub: Any) -> None:
    p = sub.add_parser(
        "bag-eval",
        help="per-episode outcomes and SR / PL from a recorded MCAP bag (exit 0: evaluated, a recovered "
        "bag too; 1: no complete episode; 2: bad input)",
    )
    _bag_eval_arguments(p)
    p.set_defaults(func=_cmd_bag_eval)
    r = sub.add_parser(
        "bag-reindex",
        help="make a bag the recorder did not close (killed) readable by rosbags, mcap and Foxglove, as "
        "ros2 bag reindex does (the original file is kept)",
    )
    r.add_argument("bag", type=Path, help="the recorder's bag directory")
    r.set_defaults(func=_cmd_bag_reindex)


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry point (``ros2 run marine_nav bag_eval BAG``)."""
    parser = argparse.ArgumentParser(
        prog="bag_eval",
        description="per-episode outcomes and SR / PL from a recorded MCAP bag (marineformer bag-eval)",
    )
    _bag_eval_arguments(parser)
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        return _cmd_bag_eval(args, prog="bag_eval")
    except MarineFormerError as exc:
        print(f"bag_eval: error: {exc}", file=sys.stderr)
        return 2
