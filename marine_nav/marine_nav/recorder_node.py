"""``ros2 run marine_nav recorder_node -p output:=bags/run``: rosbag2-compatible MCAP of the USV topics.

Records every topic of the interface (``<ns>/…`` and /clock, /diagnostics by
default) with ``rosbags``: ``Writer(path, version=9, storage_plugin=MCAP)`` and the
``Stores.ROS2_JAZZY`` type store, messages as the serialized CDR that arrives
(``raw=True`` subscriptions: nothing is deserialised), stamped with the receive
time (ns). SIGINT or SIGTERM closes the bag (MCAP summary and metadata.yaml), so
it is readable by rosbags, ``ros2 bag`` and mcap tools.

Crash safety: every ``flush_period`` seconds (default 0.5) the pending MCAP chunk is
closed, written and fsynced, so a recorder killed outright (SIGKILL, power loss)
loses at most the last ``flush_period`` of messages; ``marineformer bag-eval`` and
the replay read every complete chunk of such an unclosed file and say how much was
unreadable. (rosbags' writer alone keeps up to 1 MiB in memory and closes a chunk
only when it is full: a killed recorder left an empty file.)

Parameters: output (bag directory, must not exist; default bags/rec-<time>), flush_period (s),
lock_step (reliable sensor subscriptions, as the lock-step simulator
publishes; otherwise best effort), diagnostics (also record /diagnostics),
markers (also record <ns>/markers), maps (also record the policy node's map topics
<ns>/current_map, <ns>/static_map, <ns>/forecasts).
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Any

import marine_msgs_py.qos as qos
from marine_msgs_py.runtime import declare, msg_class, run_node
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from marineformer.contract import topics

__all__ = ["RecorderNode", "main"]

_LATCHED_RX = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)


class RecorderNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        kwargs.setdefault("namespace", topics.node_namespace())
        super().__init__("recorder_node", **kwargs)
        declare(self, "output", "", "bag directory to create (must not exist); '' = bags/rec-<time>")
        declare(
            self, "lock_step", False, "reliable sensor subscriptions, as the lock-step simulator publishes"
        )
        declare(self, "diagnostics", True, "also record /diagnostics")
        declare(self, "markers", True, "also record <ns>/markers")
        declare(
            self, "maps", True, "also record the policy node's maps (<ns>/current_map, static_map, forecasts)"
        )
        declare(
            self,
            "flush_period",
            0.5,
            "s between chunk flushes: what a killed recorder can lose",
            low=0.01,
            high=60.0,
        )
        p = self.get_parameter
        self.flush_period = float(p("flush_period").value)
        if not self.flush_period > 0:
            raise ValueError(f"flush_period must be > 0 s, got {self.flush_period}")
        out = str(p("output").value) or f"bags/rec-{time.strftime('%Y%m%d-%H%M%S')}"
        self.path = Path(out)
        if self.path.exists():
            raise FileExistsError(f"bag {self.path} exists already: choose another -p output:=…")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        ns = self.get_namespace()  # record this namespace's topics (and the global ones)
        wanted = topics.recorded_topics(
            ns, diagnostics=bool(p("diagnostics").value), maps=bool(p("maps").value)
        )
        if not bool(p("markers").value):
            wanted.pop(topics.topic(topics.MARKERS, ns))
        self.typestore = get_typestore(Stores.ROS2_JAZZY)
        writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        self.writer: Writer | None = writer
        self.count = 0
        self._last_flush = time.monotonic()
        sensor_rx = qos.sensor_qos(bool(p("lock_step").value))
        rel = {topics.topic(n, ns) for n in (topics.GOAL, topics.EPISODE)}
        sensors = {topics.topic(n, ns) for n in topics.SENSOR_TOPICS}
        for name, msgtype in wanted.items():
            conn = writer.add_connection(name, msgtype, typestore=self.typestore)
            if name == topics.CLOCK:  # transient-local: the steps before this subscription matched too
                profile = qos.CLOCK_QOS
            else:
                profile = _LATCHED_RX if name in rel else sensor_rx if name in sensors else qos.CMD_QOS
            self.create_subscription(msg_class(msgtype), name, self._writer_cb(conn), profile, raw=True)
        # also when nothing arrives: what is pending reaches the disk within a period (a steady clock,
        # as a frozen /clock must not stop it)
        self.create_timer(self.flush_period, self.flush, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"recording {len(wanted)} topics to {self.path}")

    def _writer_cb(self, conn: Any):  # noqa: ANN202
        def cb(raw: bytes) -> None:
            if self.writer is None:  # closed (shutting down): nothing more is written
                return
            self.writer.write(conn, time.time_ns(), raw)
            self.count += 1
            if time.monotonic() - self._last_flush >= self.flush_period:
                self.flush()

        return cb

    def flush(self) -> None:
        """Close the pending MCAP chunk and put it on disk (rosbags' McapWriter, rosbags pinned)."""
        storage = getattr(self.writer, "storage", None) if self.writer is not None else None
        if storage is not None and storage.chunk.bio.tell():
            storage.close_chunk()
            storage.bio.flush()
            os.fsync(storage.bio.fileno())
        self._last_flush = time.monotonic()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None
            # the ROS context may already be shut down (signal): report on stderr
            print(f"recorder_node: closed {self.path} ({self.count} messages)", file=sys.stderr, flush=True)


def main(args: list[str] | None = None) -> None:
    run_node(RecorderNode, args=args)


if __name__ == "__main__":
    main()
