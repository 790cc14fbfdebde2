#!/usr/bin/env python3
"""The policy node's input work per control step, in process: reading and decoding its five messages.

    python bench/ros_decode.py [--repeat 3000] [--out FILE.json]

For each sensor topic (one step of test-2 episode 0, as sim_node publishes it, serialized by rclpy):
the time to turn the CDR bytes into a message object, with rclpy (``deserialize_message``, what a
typed subscription does) and with rosbags' generated reader (what ``policy_node``'s raw
subscriptions use, :class:`marine_nav.policy_core.PolicyCore`), and the time the contract's codecs
take to decode it (:class:`marineformer.contract.observation.StepAssembler`); and, the sender's
side, the time rclpy takes to serialize the message object sim_node publishes. Medians over
``--repeat`` calls after a warm-up, on one core (the last one) when the machine has two or more,
as bench/ros_latency.py pins the node. Issue 55.5: a step's five messages cost more to read through
rclpy than the traced forward took on an idle machine.

Prints one JSON object (microseconds).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
for _p in ("marine_msgs_py", "marine_sim", "marine_nav"):
    sys.path.insert(0, str(REPO / _p))


def _median_us(f: Callable[[], object], repeat: int) -> float:
    for _ in range(min(200, repeat)):
        f()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e6)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3000)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    cores = os.cpu_count() or 1
    if cores >= 2:
        os.sched_setaffinity(0, {cores - 1})
    from marine_sim.core import SimCore
    from marine_sim.node_messages import goal_message, step_messages
    from rclpy.serialization import deserialize_message, serialize_message
    from rosbags.typesys import Stores, get_typestore

    from marineformer.contract import topics
    from marineformer.contract.observation import SensorLayout, StepAssembler
    from marineformer.evaluation.episodes import cpu_name

    store = get_typestore(Stores.ROS2_JAZZY)
    sim = SimCore("test-2", start=0, count=1)
    sim.next_episode()
    payload = sim.payload()
    asm = StepAssembler(SensorLayout.from_config(sim.cfg))
    asm.add(topics.GOAL, goal_message(payload, 1_000_000_000))
    rows = {}
    for name, msg in step_messages(payload, 1_000_000_000, sim.cfg):
        raw, msgtype, cls = serialize_message(msg), topics.MSG_TYPES[name], type(msg)
        by_rclpy, by_rosbags = deserialize_message(raw, cls), store.deserialize_cdr(raw, msgtype)
        rows[name] = {
            "bytes": len(raw),
            "serialize_rclpy_us": _median_us(lambda: serialize_message(msg), args.repeat),  # noqa: B023
            "read_rclpy_us": _median_us(lambda: deserialize_message(raw, cls), args.repeat),  # noqa: B023
            "read_rosbags_us": _median_us(lambda: store.deserialize_cdr(raw, msgtype), args.repeat),  # noqa: B023
            "decode_rclpy_msg_us": _median_us(lambda: asm.add(name, by_rclpy), args.repeat),  # noqa: B023
            "decode_rosbags_msg_us": _median_us(lambda: asm.add(name, by_rosbags), args.repeat),  # noqa: B023
        }
    total = {k: sum(r[k] for r in rows.values()) for k in next(iter(rows.values())) if k != "bytes"}
    total = {k: v for k, v in total.items() if k != "serialize_rclpy_us"} | {
        "sender_serialize_rclpy_us": total["serialize_rclpy_us"]
    }
    result = {
        "machine": {"cpu": cpu_name(), "cores": cores, "pinned_to": cores - 1 if cores >= 2 else None},
        "repeat": args.repeat,
        "topics": rows,
        "step": total,
        "step_rclpy_us": total["read_rclpy_us"] + total["decode_rclpy_msg_us"],
        "step_rosbags_us": total["read_rosbags_us"] + total["decode_rosbags_msg_us"],
    }
    text = json.dumps(result, indent=1)
    print(text)
    if args.out:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
