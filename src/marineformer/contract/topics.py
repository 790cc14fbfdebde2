"""Topic names, frames and message types of the MarineFormer interface (docs/spec.md §9).

All USV topics live under the node's namespace (default ``/usv``; ``-r __ns:=/boat2``
or ``ROS_NAMESPACE=/boat2`` moves every topic of every node, so several boats share
a domain); the nodes use the relative names below. ``/clock`` and ``/diagnostics``
are global. Frames follow REP-103/105: ``map`` is the world
frame of the core (x east, y north, z up), ``base_link`` the USV frame (x along
the steering heading θ, y to its left).

``/usv/water_speed`` is the one topic beyond docs/spec.md §9's table: the observation's
steering speed v (speed through water along the heading) is not carried by any
standard field of Odometry, whose twist is the ground velocity V_ego = V_cf +
V_steer expressed in ``base_link`` (REP-105). It is a ``geometry_msgs/TwistStamped``
in ``base_link`` with ``linear.x = v`` and every other component 0: the USV's
velocity relative to the water.

The policy node's maps (docs/spec.md §8a) go out as ``visualization_msgs/MarkerArray`` in ``map``,
one topic each under its namespace (:data:`MAP_TOPICS`): ``current_map`` (arrows of the mapped
current around the USV), ``static_map`` (a cylinder per disc of the static map), ``forecasts`` (a
line strip per tracked obstacle's forecast).
"""

from __future__ import annotations

__all__ = [
    "DEFAULT_NAMESPACE",
    "MAP_FRAME",
    "BASE_FRAME",
    "ODOM",
    "WATER_SPEED",
    "SONAR",
    "OBSTACLES",
    "FLOW",
    "GOAL",
    "CMD",
    "EPISODE",
    "MARKERS",
    "CURRENT_MAP",
    "STATIC_MAP",
    "FORECASTS",
    "MAP_TOPICS",
    "CLOCK",
    "DIAGNOSTICS",
    "SENSOR_TOPICS",
    "MSG_TYPES",
    "topic",
    "recorded_topics",
    "node_namespace",
]

DEFAULT_NAMESPACE = "/usv"
MAP_FRAME = "map"
BASE_FRAME = "base_link"

# relative names, resolved against the namespace by :func:`topic`
ODOM = "odom"
WATER_SPEED = "water_speed"
SONAR = "sonar"
OBSTACLES = "obstacles"
FLOW = "flow"
GOAL = "goal"
CMD = "cmd"
EPISODE = "episode"
MARKERS = "markers"
CURRENT_MAP = "current_map"  # the policy node's current map: arrows (m/s) around the USV
STATIC_MAP = "static_map"  # its static-obstacle map: one cylinder per disc
FORECASTS = "forecasts"  # the tracked obstacles' forecasts: one line strip each
# global names
CLOCK = "/clock"
DIAGNOSTICS = "/diagnostics"

#: the per-step observation topics; one control step is complete when all carry its stamp
SENSOR_TOPICS = (ODOM, WATER_SPEED, SONAR, OBSTACLES, FLOW)
#: the policy node's map topics (MarkerArray, ``map`` frame)
MAP_TOPICS = (CURRENT_MAP, STATIC_MAP, FORECASTS)

#: ROS 2 type names (``pkg/msg/Type``, the schema names rosbag2 uses)
MSG_TYPES: dict[str, str] = {
    ODOM: "nav_msgs/msg/Odometry",
    WATER_SPEED: "geometry_msgs/msg/TwistStamped",
    SONAR: "sensor_msgs/msg/LaserScan",
    OBSTACLES: "sensor_msgs/msg/PointCloud2",
    FLOW: "sensor_msgs/msg/PointCloud2",
    GOAL: "geometry_msgs/msg/PoseStamped",
    CMD: "geometry_msgs/msg/TwistStamped",
    EPISODE: "std_msgs/msg/String",
    MARKERS: "visualization_msgs/msg/MarkerArray",
    CURRENT_MAP: "visualization_msgs/msg/MarkerArray",
    STATIC_MAP: "visualization_msgs/msg/MarkerArray",
    FORECASTS: "visualization_msgs/msg/MarkerArray",
    CLOCK: "rosgraph_msgs/msg/Clock",
    DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
}


def node_namespace() -> str:
    """The namespace a node is created in unless ``-r __ns:=…`` says otherwise: ``ROS_NAMESPACE`` if set,
    else :data:`DEFAULT_NAMESPACE`."""
    import os

    ns = os.environ.get("ROS_NAMESPACE", "").strip()
    return ns if ns else DEFAULT_NAMESPACE


def topic(name: str, namespace: str = DEFAULT_NAMESPACE) -> str:
    """Fully qualified topic name: global names pass through, others join the namespace."""
    if name.startswith("/"):
        return name
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return f"{ns}/{name}"


def recorded_topics(
    namespace: str = DEFAULT_NAMESPACE, diagnostics: bool = True, maps: bool = True
) -> dict[str, str]:
    """Fully qualified name -> type name of what the recorder writes: every USV topic and /clock (the
    policy node's map topics unless ``maps`` is false)."""
    names = [ODOM, WATER_SPEED, SONAR, OBSTACLES, FLOW, GOAL, CMD, EPISODE, MARKERS, CLOCK]
    if maps:
        names += list(MAP_TOPICS)
    if diagnostics:
        names.append(DIAGNOSTICS)
    return {topic(n, namespace): MSG_TYPES[n] for n in names}
