"""visualization_msgs/MarkerArray codec of the scene and of the policy node's maps (map frame).

:func:`scene_markers` (episode start: clear all, static obstacles, goal) and
:func:`dynamic_markers` (each update: USV arrow, dynamic obstacles, flow arrows of
length ``FLOW_ARROW_SCALE`` m per m/s) build the arrays the simulator publishes, so a
bag opens meaningfully in Foxglove or RViz; :func:`decode_markers` reads them back.

:func:`current_map_markers` (an arrow per point), :func:`static_map_markers` (a cylinder per disc) and
:func:`forecast_markers` (a line strip per tracked obstacle) build the policy node's map topics
(docs/spec.md §9), each array a DELETEALL first and then the whole map, as serialized CDR for a
``publish(bytes)``: built with rosbags' generated classes and serializer, they cost about a tenth of
rclpy's message objects (whose field setters check every value), and the node builds them between
steps.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from marineformer.contract import codecs, topics

__all__ = [
    "FLOW_ARROW_SCALE",
    "FORECAST_STRIDE",
    "scene_markers",
    "dynamic_markers",
    "decode_markers",
    "current_map_markers",
    "static_map_markers",
    "forecast_markers",
]

FLOW_ARROW_SCALE = 0.4  # arrow length (m) per m/s of flow
FORECAST_STRIDE = 4  # a forecast's line strip has a point every this many steps (1 s), and its last


def _marker(ns: str, mid: int, mtype: int, stamp_ns: int, rgba: tuple[float, float, float, float]) -> Any:
    from visualization_msgs.msg import Marker

    m = Marker()
    m.header.frame_id = topics.MAP_FRAME
    m.header.stamp = codecs.ns_to_stamp(stamp_ns)
    m.ns, m.id, m.type, m.action = ns, mid, mtype, Marker.ADD
    m.pose.orientation.w = 1.0
    m.color.r, m.color.g, m.color.b, m.color.a = rgba
    return m


def _point(x: float, y: float, z: float = 0.0) -> Any:
    from geometry_msgs.msg import Point

    return Point(x=float(x), y=float(y), z=float(z))


def scene_markers(state: dict[str, np.ndarray], stamp_ns: int) -> Any:
    """Episode-start markers: clear all, then static obstacles and the goal (persistent)."""
    from visualization_msgs.msg import Marker, MarkerArray

    arr = MarkerArray()
    clear = Marker()
    clear.header.frame_id = topics.MAP_FRAME
    clear.action = Marker.DELETEALL
    arr.markers.append(clear)
    for i, (p, r) in enumerate(zip(state["so_pos"], state["so_radius"], strict=True)):
        m = _marker("static_obstacles", i, Marker.CYLINDER, stamp_ns, (0.45, 0.3, 0.15, 0.9))
        m.pose.position = _point(p[0], p[1], -0.25)
        m.scale.x = m.scale.y = 2.0 * float(r)
        m.scale.z = 0.5
        arr.markers.append(m)
    g = _marker("goal", 0, Marker.CYLINDER, stamp_ns, (0.1, 0.8, 0.2, 0.8))
    g.pose.position = _point(state["goal"][0], state["goal"][1])
    g.scale.x = g.scale.y = 1.2  # d_tgt = 0.6 m
    g.scale.z = 0.1
    arr.markers.append(g)
    return arr


def dynamic_markers(
    state: dict[str, np.ndarray], stamp_ns: int, cf: np.ndarray, extent: float, ao_radius: float
) -> Any:
    """Per-update markers: USV arrow, dynamic obstacles (sphere list), flow arrows (line list)."""
    from visualization_msgs.msg import Marker, MarkerArray

    arr = MarkerArray()
    th = float(state["usv_theta"])
    u = _marker("usv", 0, Marker.ARROW, stamp_ns, (0.1, 0.3, 1.0, 1.0))
    u.pose.position = _point(state["usv_pos"][0], state["usv_pos"][1])
    q = codecs.yaw_to_quaternion(th)
    u.pose.orientation.z, u.pose.orientation.w = q[2], q[3]
    u.scale.x, u.scale.y, u.scale.z = 1.0, 0.3, 0.3
    arr.markers.append(u)
    ao = _marker("dynamic_obstacles", 0, Marker.SPHERE_LIST, stamp_ns, (0.9, 0.2, 0.1, 0.9))
    ao.scale.x = ao.scale.y = ao.scale.z = 2.0 * float(ao_radius)
    ao.points = [_point(p[0], p[1]) for p in state["ao_pos"]]
    arr.markers.append(ao)
    # flow arrows at the grid cells, rotated from the USV axes into map
    g = cf.shape[0]
    c = codecs.flow_cell_centres(g, extent).astype(np.float64)
    ct, st = math.cos(th), math.sin(th)
    px, py = float(state["usv_pos"][0]), float(state["usv_pos"][1])
    fl = _marker("flow", 0, Marker.LINE_LIST, stamp_ns, (0.2, 0.6, 0.9, 0.8))
    fl.scale.x = 0.04
    scale = FLOW_ARROW_SCALE
    pts = []
    for i in range(g):
        for j in range(g):
            wx, wy = px + ct * c[i] - st * c[j], py + st * c[i] + ct * c[j]
            fu, fv = float(cf[i, j, 0]), float(cf[i, j, 1])
            du, dv = ct * fu - st * fv, st * fu + ct * fv
            pts += [_point(wx, wy), _point(wx + scale * du, wy + scale * dv)]
    fl.points = pts
    arr.markers.append(fl)
    return arr


def decode_markers(msg: Any) -> dict[str, list[dict[str, Any]]]:
    """MarkerArray -> per namespace, its markers as dicts: id, type, action, position (3,),
    yaw (rad), scale (3,), points (n, 3) — float64 arrays in the marker's frame."""
    out: dict[str, list[dict[str, Any]]] = {}
    for m in msg.markers:
        p, o, s = m.pose.position, m.pose.orientation, m.scale
        out.setdefault(str(m.ns), []).append(
            {
                "id": int(m.id),
                "type": int(m.type),
                "action": int(m.action),
                "frame": str(m.header.frame_id),
                "position": np.array([p.x, p.y, p.z], np.float64),
                "yaw": codecs.quaternion_to_yaw(o.x, o.y, o.z, o.w),
                "scale": np.array([s.x, s.y, s.z], np.float64),
                "points": np.array([[q.x, q.y, q.z] for q in m.points], np.float64).reshape(-1, 3),
            }
        )
    return out


# ---------------------------------------------------------------------------- the policy node's maps

_MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
_TYPES: Any = None  # rosbags' Jazzy type store, made on first use


def _typestore() -> Any:
    global _TYPES
    if _TYPES is None:
        from rosbags.typesys import Stores, get_typestore

        _TYPES = get_typestore(Stores.ROS2_JAZZY)
    return _TYPES


class _Maker:
    """Markers of one namespace as rosbags message classes, sharing the parts that never change."""

    ARROW, CYLINDER, LINE_STRIP, ADD, DELETEALL = 0, 3, 4, 0, 3  # visualization_msgs/Marker constants

    def __init__(self, stamp_ns: int, ns: str) -> None:
        t = _typestore().types
        self.t, self.ns = t, ns
        sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
        self.header = t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=topics.MAP_FRAME
        )
        empty = np.zeros(0, np.uint8)
        self.image = t["sensor_msgs/msg/CompressedImage"](
            header=t["std_msgs/msg/Header"](
                stamp=t["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=""
            ),
            format="",
            data=empty,
        )
        self.mesh = t["visualization_msgs/msg/MeshFile"](filename="", data=empty)
        self.forever = t["builtin_interfaces/msg/Duration"](sec=0, nanosec=0)
        self.upright = t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)

    def point(self, x: float, y: float, z: float = 0.0) -> Any:
        return self.t["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=float(z))

    def marker(
        self,
        mid: int,
        mtype: int,
        rgba: tuple[float, float, float, float],
        scale: tuple[float, float, float] = (1.0, 1.0, 1.0),
        position: tuple[float, float, float] = (0.0, 0.0, 0.0),
        points: list[Any] | None = None,
        action: int = 0,
    ) -> Any:
        t = self.t
        return t["visualization_msgs/msg/Marker"](
            header=self.header,
            ns=self.ns,
            id=int(mid),
            type=mtype,
            action=action,
            pose=t["geometry_msgs/msg/Pose"](position=self.point(*position), orientation=self.upright),
            scale=t["geometry_msgs/msg/Vector3"](x=float(scale[0]), y=float(scale[1]), z=float(scale[2])),
            color=t["std_msgs/msg/ColorRGBA"](r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
            lifetime=self.forever,
            frame_locked=False,
            points=points or [],
            colors=[],
            texture_resource="",
            texture=self.image,
            uv_coordinates=[],
            text="",
            mesh_resource="",
            mesh_file=self.mesh,
            mesh_use_embedded_materials=False,
        )

    def array(self, markers: list[Any]) -> bytes:
        """DELETEALL (the previous map goes), then ``markers``: the MarkerArray's CDR."""
        clear = self.marker(0, self.ARROW, (0.0, 0.0, 0.0, 0.0), action=self.DELETEALL)
        clear.ns = ""  # as the simulator's scene markers clear: every namespace of the topic
        msg = self.t[_MARKER_ARRAY](markers=[clear, *markers])
        return bytes(_typestore().serialize_cdr(msg, _MARKER_ARRAY))


def current_map_markers(
    stamp_ns: int, points: np.ndarray, current: np.ndarray, trusted: bool, max_length: float = 2.0
) -> bytes:
    """The current map: an arrow from each point (n, 2) along its current (n, 2, m/s, map frame),
    ``FLOW_ARROW_SCALE`` m per m/s up to ``max_length`` m; teal while the map is trusted (it explains
    its samples), grey before. Non-finite rows are left out."""
    mk = _Maker(stamp_ns, "current_map")
    rgba = (0.0, 0.6, 0.7, 0.9) if trusted else (0.6, 0.6, 0.6, 0.7)
    pts, vec = np.asarray(points, np.float64).reshape(-1, 2), np.asarray(current, np.float64).reshape(-1, 2)
    ok = np.isfinite(pts).all(1) & np.isfinite(vec).all(1)
    pts, vec = pts[ok], vec[ok]
    length = np.hypot(vec[:, 0], vec[:, 1]) * FLOW_ARROW_SCALE
    ends = pts + vec * (FLOW_ARROW_SCALE * np.minimum(1.0, max_length / np.maximum(length, 1e-12)))[:, None]
    out = [
        mk.marker(k, mk.ARROW, rgba, (0.05, 0.14, 0.14), points=[mk.point(*a), mk.point(*b)])
        for k, (a, b) in enumerate(zip(pts, ends, strict=True))
    ]
    return mk.array(out)


def static_map_markers(stamp_ns: int, centres: np.ndarray, radii: np.ndarray) -> bytes:
    """The static map: a cylinder per disc (centres (S, 2), radii (S,), map frame), semi-transparent
    orange beside the simulator's brown ``static_obstacles``. Non-finite discs are left out."""
    mk = _Maker(stamp_ns, "static_map")
    c, r = np.asarray(centres, np.float64).reshape(-1, 2), np.asarray(radii, np.float64).reshape(-1)
    ok = np.isfinite(c).all(1) & np.isfinite(r) & (r > 0)
    rgba = (1.0, 0.55, 0.1, 0.6)
    out = [
        mk.marker(k, mk.CYLINDER, rgba, (2 * rk, 2 * rk, 0.6), position=(ck[0], ck[1], -0.3))
        for k, (ck, rk) in enumerate(zip(c[ok], r[ok], strict=True))
    ]
    return mk.array(out)


def forecast_markers(stamp_ns: int, forecasts: np.ndarray, stride: int = FORECAST_STRIDE) -> bytes:
    """The forecasts: a line strip per tracked obstacle through its forecast positions (H + 1, n, 2,
    map frame) every ``stride`` steps and at the horizon. A track with a non-finite position is left
    out."""
    mk = _Maker(stamp_ns, "forecasts")
    f = np.asarray(forecasts, np.float64)
    f = f.reshape(f.shape[0], -1, 2) if f.size else np.zeros((0, 0, 2))
    if f.shape[0]:
        keep = sorted({*range(0, f.shape[0], max(int(stride), 1)), f.shape[0] - 1})
        f = f[keep]
    rgba = (0.85, 0.2, 0.85, 0.9)
    out = [
        mk.marker(j, mk.LINE_STRIP, rgba, (0.05, 0.0, 0.0), points=[mk.point(*q) for q in f[:, j]])
        for j in range(f.shape[1])
        if np.isfinite(f[:, j]).all()
    ]
    return mk.array(out)
