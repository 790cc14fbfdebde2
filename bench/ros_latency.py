#!/usr/bin/env python3
"""ROS latency benchmark: sensor messages in -> command out, inference alone, lock-step loop rate.

    python bench/ros_latency.py [--steps 2000] [--model default|apf|mpc|DIR] [--shield mpc]
        [--runs single/eager,events/traced,events/traced/nomaps] [--no-pin] [--baseline-tree DIR] [--note TEXT] [--out FILE.json]

* ``sensor_to_cmd``: this process plays the lock-step simulator (the core env via
  ``marine_sim.core.SimCore``, test-2 episodes in order): it publishes one step's
  five sensor messages and times until the ``policy_node`` (a separate process,
  loopback DDS) answers with the command stamped for that step; p50 / p99 over
  ``--steps`` steps (target p99 <= 3 ms), for each of ``--runs``: an executor (rclpy's
  SingleThreadedExecutor ``single`` or EventsExecutor ``events``, in the node and here) and the
  node's forward (``eager``, or ``traced``: its ``traced`` parameter, marineformer.nn.traced), and
  optionally ``/nomaps`` (the node's ``publish_maps:=false``: no map topics, no maps of its own; the
  default publishes them, issue 52.6).
  The first run is the baseline of the ratios (what the node ran before the traced forward and
  the EventsExecutor became its defaults); the top-level numbers are the node's defaults'.
  With two or more cores the node runs pinned to one core and this process to another
  (``--no-pin``: wherever the OS puts them), as a boat's computer gives the policy its own core.
  ``sensor_to_cmd_p99_vs_forward_p99``: that p99 over the p99 of the bare forward the node acts
  with (``inference`` below, this run; target <= 2x, issue 55). ``in_the_node``: the node's own
  diagnostics, its sensor-to-command time also stage by stage (the step's messages arriving, the last
  one to the forward, the forward, the command's publication), and its maps' work off the command
  path (``map_step_*``: its own maps fed after each command; ``map_job_*``: each marker job).
* ``inference``: the policy's ``act`` alone at batch 1 on one torch thread, over the
  same observations (target p99 <= 2 ms): the node's model, and the MarineFormer
  network (its default config; untrained weights time like trained ones) when the
  node's model is a classical method.
* ``loop_steps_per_second``: lock-step steps per second including the env step (target >= 400).
* ``decision``: the whole decision at batch 1 on one core over the same
  observations for the sensor-only MPC (``model:=mpc``) and for the node's
  policy with the MPC shield (``shield:=mpc``; target p99 <= 20 ms, the control
  period is 250 ms). ``--model``/``--shield`` choose what the timed node runs.

Python's collector runs between steps, outside the timed windows (``collect_between_steps``; the
policy node does the same after each command): a collection of this process's own used to land
inside a timed step, up to an 86 ms one in a 2,000-step run (issue 55.5).

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "scripts"))
for _p in ("marine_msgs_py", "marine_sim", "marine_nav"):
    sys.path.insert(0, str(REPO / _p))

import rosnodes  # noqa: E402


def _pct(x: list[float]) -> dict[str, float]:
    a = np.asarray(x) * 1e3
    return {
        "p50_ms": float(np.percentile(a, 50)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(a.max()),
        "n": int(a.size),
    }


def inference_latency(
    policy, observations: list[dict], repeats: int = 1, starts: frozenset[int] = frozenset()
) -> dict[str, float]:
    """``policy.act`` timed over ``observations``, reset (untimed) at each index in ``starts``: an
    episode's first step, so a policy that keeps maps (the MPC, a memory model) starts them afresh
    as in the node."""
    import torch
    from marine_msgs_py.runtime import collect_between_steps

    torch.set_num_threads(1)
    times = []
    gc.disable()  # the collector between calls, as in the timed lock-step loop
    try:
        for _ in range(repeats):
            for i, obs in enumerate(observations):
                if i == 0 or i in starts:
                    policy.reset(np.ones(1, bool))
                batch = {k: v[None] for k, v in obs.items()}
                t0 = time.perf_counter()
                policy.act(batch)
                times.append(time.perf_counter() - t0)
                collect_between_steps()
    finally:
        gc.enable()
    return _pct(times)


def lockstep_run(
    args: argparse.Namespace, executor: str, forward: str, tree: Path | None = None, maps: bool = True
) -> dict:
    """One lock-step run against a policy_node spinning in ``executor`` (this process spins in the same
    kind) with its ``forward`` ("eager" or "traced") and its map topics (``maps``: ``publish_maps``);
    ``tree``: another checkout whose install/ and src/ the node runs from (``--baseline-tree``: its
    own defaults)."""
    import rclpy
    from geometry_msgs.msg import TwistStamped
    from marine_msgs_py.runtime import EXECUTOR_ENV, collect_between_steps, make_executor
    from marine_sim.core import SimCore
    from marine_sim.node_messages import goal_message, step_messages

    from marine_msgs_py import qos
    from marineformer.contract import codecs, topics
    from marineformer.contract.observation import SensorLayout, StepAssembler, build_observation

    os.environ[EXECUTOR_ENV] = executor
    install = rosnodes.default_install() if tree is None else tree / "install"
    env = rosnodes.node_env(install, int(os.environ["ROS_DOMAIN_ID"]))
    if tree is not None:  # that checkout's core too, ahead of this one's editable install
        env = {**env, "PYTHONPATH": f"{tree / 'src'}:{env.get('PYTHONPATH', '')}".rstrip(":")}
    log = Path("/tmp") / f"ros_latency_policy_{os.getpid()}.log"
    proc = rosnodes.start(
        "marine_nav",
        "policy_node",
        {
            "model": args.model,
            "shield": args.shield,
            "test_set": args.test_set,
            "lock_step": True,
            "traced": forward == "traced",
            **({} if tree is not None else {"publish_maps": maps}),
        },
        env,
        install,
        log,
        prefix=["taskset", "-c", "1"] if args.pin else None,
    )
    if args.pin:
        os.sched_setaffinity(0, {0})
    rclpy.init()
    node = rclpy.create_node("ros_latency_bench")
    ex = make_executor()
    ex.add_node(node)
    got: dict[int, float] = {}
    cmd_msgs: dict[int, TwistStamped] = {}

    def on_cmd(msg: TwistStamped) -> None:
        s = codecs.stamp_to_ns(msg.header.stamp)
        got.setdefault(s, time.perf_counter())
        cmd_msgs.setdefault(s, msg)

    node.create_subscription(TwistStamped, topics.topic(topics.CMD), on_cmd, qos.CMD_QOS)
    from diagnostic_msgs.msg import DiagnosticArray

    node_side: dict[str, float] = {}  # the node's own view (its last "inference" diagnostic)

    def on_diag(msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.name.endswith(("inference", "maps")):  # the maps: their feeding and marker jobs' times
                node_side.update({kv.key: float(kv.value) for kv in st.values if kv.key.endswith("_ms")})

    node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diag, qos.DIAGNOSTICS_QOS)
    pubs = {
        n: node.create_publisher(rosnodes_msg(n), topics.topic(n), qos.LOCKSTEP_SENSOR_QOS)
        for n in topics.SENSOR_TOPICS
    }
    goal_pub = node.create_publisher(rosnodes_msg(topics.GOAL), topics.topic(topics.GOAL), qos.LATCHED_QOS)
    ep_pub = node.create_publisher(
        rosnodes_msg(topics.EPISODE), topics.topic(topics.EPISODE), qos.LATCHED_QOS
    )
    core = SimCore(args.test_set, start=0, count=0)
    layout = SensorLayout.from_config(core.cfg)
    observations: list[dict] = []
    starts: set[int] = set()  # the indices of episodes' first steps in observations
    lat, timeouts = [], 0
    try:
        t_wait = time.monotonic() + 30
        while time.monotonic() < t_wait and not (
            all(p.get_subscription_count() for p in pubs.values())
            and node.count_subscribers(ep_pub.topic_name)
        ):
            ex.spin_once(timeout_sec=0.05)
        time.sleep(0.5)
        stamp = 1_000_000_000
        gc.collect()
        gc.disable()  # this process's collections run between steps, outside the timed window
        t_loop = time.perf_counter()
        steps = 0
        while steps < args.steps:
            if core.done:
                k = core.next_episode()
                ep_pub.publish(codecs.encode_episode({"event": "start", "episode": k, "stamp_ns": stamp}))
                ep_pub.wait_for_all_acked(rclpy.duration.Duration(seconds=1.0))
                goal_pub.publish(goal_message(core.payload(), stamp))
                starts.add(len(observations))
            payload = core.payload()
            msgs = step_messages(payload, stamp, core.cfg)
            if len(observations) < 500:
                asm = StepAssembler(layout)
                asm.add("goal", goal_message(payload, stamp))
                for n, m in msgs:
                    asm.add(n, m)
                observations.append(build_observation(asm.pop_complete(), layout))
            t0 = time.perf_counter()
            for n, m in msgs:
                pubs[n].publish(m)
            deadline = t0 + 2.0
            while stamp not in got and time.perf_counter() < deadline:
                ex.spin_once(timeout_sec=0.01)
            if stamp in got:
                lat.append(got[stamp] - t0)
                _, speed, dth = codecs.decode_cmd(cmd_msgs[stamp], core.cfg.world.dt)
                action = core.action_from_cmd(speed, dth)
            else:
                timeouts += 1
                action = np.zeros(2, np.float32)
            collect_between_steps()
            core.step(action)
            stamp += 250_000_000
            steps += 1
        loop_rate = steps / (time.perf_counter() - t_loop)
        t_diag = time.monotonic() + 3.0  # the node's next diagnostics report covers the last steps
        node_side.clear()
        while not node_side and time.monotonic() < t_diag:
            ex.spin_once(timeout_sec=0.05)
    finally:
        gc.enable()
        node.destroy_node()
        rclpy.try_shutdown()
        rosnodes.stop(proc)
    return {
        "lat": lat,
        "timeouts": timeouts,
        "loop_rate": loop_rate,
        "node_side": dict(node_side),
        "observations": observations,
        "starts": frozenset(starts),
        "core": core,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--model", default="default", help="policy_node model (default: the default policy)")
    ap.add_argument("--shield", default="", help="policy_node shield (mpc; default none)")
    ap.add_argument("--test-set", default="test-2")
    ap.add_argument(
        "--runs",
        default="single/eager,single/traced,events/eager,events/traced",
        help="the lock-step runs, comma-separated EXECUTOR/FORWARD[/nomaps]: executor 'single' (rclpy's "
        "SingleThreadedExecutor) or 'events' (its EventsExecutor), forward 'eager' or 'traced' (the "
        "node's traced parameter), '/nomaps' the node's publish_maps:=false; the first is the baseline "
        "of the ratios",
    )
    ap.add_argument(
        "--pin",
        action=argparse.BooleanOptionalAction,
        default=(os.cpu_count() or 1) >= 2,
        help="the node on core 1, this process on core 0 (default: with two or more cores)",
    )
    ap.add_argument(
        "--baseline-tree",
        type=Path,
        default=None,
        help="a checkout of another commit (git worktree, its ROS packages built into its install/): its "
        "policy_node runs first, events/traced, as the baseline of the ratios (e.g. the node before it "
        "became a lifecycle node)",
    )
    ap.add_argument(
        "--note",
        default="",
        help="how the machine was when it ran (e.g. other jobs sharing its cores): kept in the JSON, shown in "
        "docs/benchmarks.md",
    )
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    runs_wanted = [tuple(r.split("/")) for r in args.runs.split(",")]
    if any(
        len(r) not in (2, 3)
        or r[0] not in ("single", "events")
        or r[1] not in ("eager", "traced")
        or r[2:] not in ((), ("nomaps",))
        for r in runs_wanted
    ):
        ap.error(
            f"--runs {args.runs!r}: give EXECUTOR/FORWARD[/nomaps] items, e.g. single/eager,events/traced/nomaps"
        )

    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ["ROS_DOMAIN_ID"] = str(rosnodes.domain_id())
    from marine_msgs_py.runtime import DEFAULT_EXECUTOR

    from marineformer.policies.deployment import make_node_policy

    runs: dict[str, dict] = {}
    baseline_commit = None
    if args.baseline_tree is not None:
        import subprocess

        baseline_commit = subprocess.run(
            ["git", "-C", str(args.baseline_tree), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
        ).stdout.strip()
        runs[f"{baseline_commit}:events/traced"] = lockstep_run(args, "events", "traced", args.baseline_tree)
    runs |= {"/".join(r): lockstep_run(args, r[0], r[1], maps=r[2:] != ("nomaps",)) for r in runs_wanted}
    base = next(iter(runs))
    # what the node runs by default (a classical model's forward is the same either way)
    top = next((k for k in (f"{DEFAULT_EXECUTOR}/traced", f"{DEFAULT_EXECUTOR}/eager") if k in runs), base)
    core, observations, starts = (runs[base][k] for k in ("core", "observations", "starts"))
    for r in runs.values():
        r["p99"] = float(np.percentile(r["lat"], 99))
    policy, label, cfg = make_node_policy(args.model, core.cfg)
    from marineformer.baselines.mpc import MPCPolicy, ShieldedPolicy
    from marineformer.policies.deployment import MemoryPolicy, with_shield

    decision = {"mpc": inference_latency(MPCPolicy(cfg, 1), observations, starts=starts)}
    if not isinstance(policy, MPCPolicy):
        decision[f"{label} + shield mpc"] = inference_latency(
            ShieldedPolicy(policy, cfg, 1), observations, starts=starts
        )
    if args.shield:
        policy = with_shield(policy, args.shield, cfg, 1)
        label += f" + shield {args.shield}"
    from marineformer.evaluation.episodes import cpu_name

    inference = {label: inference_latency(policy, observations, repeats=4, starts=starts)}
    if hasattr(policy, "trace"):  # the node's default forward (the shield, if any, wraps it)
        traced, _, _ = make_node_policy(args.model, core.cfg)
        inference[f"{label} (traced)"] = inference_latency(traced.trace(), observations, repeats=4, starts=starts)
    if isinstance(policy := make_node_policy(args.model, core.cfg)[0], MemoryPolicy):
        # a memory model: its network's forward alone, on the observations with their features
        from marineformer.mapping.features import MemoryFeatures

        memory, full = MemoryFeatures(core.cfg, 1), []
        for i, obs in enumerate(observations):
            if i == 0 or i in starts:
                memory.reset(np.ones(1, bool))
            batch = {k: np.asarray(v, np.float32)[None] for k, v in obs.items()}
            full.append({k: v[0] for k, v in {**batch, **memory.observe(batch)}.items()})
        inference[f"{label} (traced, network only)"] = inference_latency(
            policy.trace().inner, full, repeats=4, starts=starts
        )

    def forward_p99(run: str) -> float:
        """The bare forward the run's node acts with (its p99, measured in this process, this run)."""
        traced = f"{label} (traced)"
        key = traced if run.split("/")[1] == "traced" and traced in inference else label
        return inference[key]["p99_ms"]

    result = {
        "machine": {"cpu": cpu_name(), "cores": os.cpu_count()},
        "note": args.note,
        "policy": label,
        "steps": args.steps,
        "run": top,
        "pinned": bool(args.pin),
        "baseline": base,
        "baseline_commit": baseline_commit,
        "sensor_to_cmd": _pct(runs[top]["lat"]),
        "cmd_timeouts": runs[top]["timeouts"],
        "loop_steps_per_second": runs[top]["loop_rate"],
        "in_the_node": runs[top]["node_side"],
        # issue 55's yardstick: the whole command path's p99 against the bare forward's, in the same run
        "sensor_to_cmd_p99_vs_forward_p99": 1e3 * runs[top]["p99"] / forward_p99(top),
        "runs": {
            k: {
                "sensor_to_cmd": _pct(r["lat"]),
                "cmd_timeouts": r["timeouts"],
                "loop_steps_per_second": r["loop_rate"],
                "in_the_node": r["node_side"],
                "loop_rate_vs_baseline": r["loop_rate"] / runs[base]["loop_rate"],
                "p99_vs_baseline": r["p99"] / runs[base]["p99"],
                "p99_vs_forward_p99": 1e3 * r["p99"] / forward_p99(k),
            }
            for k, r in runs.items()
        },
        "inference": inference,
        "decision": decision,
        "targets": {
            "sensor_to_cmd_p99_ms": 3.0,
            "sensor_to_cmd_p99_vs_forward_p99": 2.0,
            "loop_steps_per_second": 400.0,
            "inference_p99_ms": 2.0,
            "decision_p99_ms": 20.0,
        },
    }
    if not label.startswith("checkpoint"):
        from marineformer.config import env_config_for
        from marineformer.nn.marineformer import NetworkConfig, build_actor_critic
        from marineformer.policies.checkpoints import MarineBatchPolicy

        cfg = env_config_for(args.test_set)
        net = build_actor_critic(NetworkConfig(), cfg, seed=0)
        result["inference"]["marineformer (default config, untrained)"] = inference_latency(
            MarineBatchPolicy(net, cfg, 1), observations, repeats=4
        )
    text = json.dumps(result, indent=1).replace(f"{REPO}/", "")  # paths relative to the repository
    print(text)
    if args.out:
        args.out.write_text(text)
    return 0


def rosnodes_msg(name: str) -> type:
    import importlib

    from marineformer.contract import topics

    pkg, _, cls = topics.MSG_TYPES[name].split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), cls)


if __name__ == "__main__":
    raise SystemExit(main())
