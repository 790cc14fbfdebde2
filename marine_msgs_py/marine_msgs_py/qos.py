"""QoS profiles of the interface (docs/spec.md §9, STYLE "ROS 2 Jazzy idioms").

* sensors: the sensor-data profile (best effort, keep last 5) when the simulator
  runs free; reliable keep-last (depth 200) when it runs in lock-step, where every
  step must be delivered;
* command: reliable keep-last 10;
* goal and episode events: reliable, transient-local, depth 1 (late joiners get
  the current goal and the latest event);
* /clock: reliable, transient-local, keep-last 200 on the publisher: a subscriber matched
  after the first steps (the recorder) still gets them; rclpy's time source subscribes
  best effort and volatile, which matches.
"""

from __future__ import annotations

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

__all__ = [
    "SENSOR_QOS",
    "LOCKSTEP_SENSOR_QOS",
    "CMD_QOS",
    "LATCHED_QOS",
    "CLOCK_QOS",
    "DIAGNOSTICS_QOS",
    "MARKER_QOS",
    "sensor_qos",
]

SENSOR_QOS: QoSProfile = qos_profile_sensor_data
# lock-step: a deep history gives a slower reader (the recorder) slack to catch up
# with the loop without the writer dropping unacknowledged steps
LOCKSTEP_SENSOR_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=200,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
CMD_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
CLOCK_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=200,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10)
MARKER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2)


def sensor_qos(lock_step: bool) -> QoSProfile:
    """The sensor topics' profile: reliable keep-last in lock-step, sensor-data otherwise."""
    return LOCKSTEP_SENSOR_QOS if lock_step else SENSOR_QOS
