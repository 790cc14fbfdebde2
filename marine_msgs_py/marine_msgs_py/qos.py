"""QoS profiles of the interface (docs/spec.md §9, STYLE "ROS 2 Jazzy idioms").

* sensors, free-running (REP-2003 "Sensor Driver Quality of Service"): the simulator,
  standing in for the sensor drivers, publishes reliable, volatile, keep last 10
  (``SENSOR_PUB_QOS``: REP-2003's SystemDefaultsQoS, spelled out so the RMW's defaults
  do not decide), which matches best-effort and reliable subscribers alike; consumers
  (policy node, recorder) subscribe with the sensor-data profile (``SENSOR_QOS`` =
  ``qos_profile_sensor_data``: best effort, keep last 5);
* sensors, lock-step: reliable keep-last (depth 200) on both ends, where every step
  must be delivered (a deliberate departure from REP-2003's best-effort consumers);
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
    "SENSOR_PUB_QOS",
    "LOCKSTEP_SENSOR_QOS",
    "CMD_QOS",
    "LATCHED_QOS",
    "CLOCK_QOS",
    "DIAGNOSTICS_QOS",
    "MARKER_QOS",
    "sensor_qos",
    "sensor_publisher_qos",
]

SENSOR_QOS: QoSProfile = qos_profile_sensor_data
# REP-2003: a sensor driver publishes reliable and volatile, so best-effort (SENSOR_QOS) and
# reliable subscribers (RViz's default, a reliable `ros2 topic echo`) both match
SENSOR_PUB_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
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
    """The sensor topics' subscription profile: reliable keep-last in lock-step, sensor-data otherwise."""
    return LOCKSTEP_SENSOR_QOS if lock_step else SENSOR_QOS


def sensor_publisher_qos(lock_step: bool) -> QoSProfile:
    """The sensor topics' publisher profile (the simulator): reliable keep-last 200 in lock-step,
    REP-2003's reliable, volatile sensor-driver profile otherwise."""
    return LOCKSTEP_SENSOR_QOS if lock_step else SENSOR_PUB_QOS
