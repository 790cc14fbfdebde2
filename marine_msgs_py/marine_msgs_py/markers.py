"""visualization_msgs/MarkerArray codec of the scene: obstacles, goal, USV and flow arrows (map frame).

:func:`scene_markers` (episode start: clear all, static obstacles, goal) and
:func:`dynamic_markers` (each update: USV arrow, dynamic obstacles, flow arrows of
length ``FLOW_ARROW_SCALE`` m per m/s) build the arrays the simulator publishes, so a
bag opens meaningfully in Foxglove or RViz; :func:`decode_markers` reads them back.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from marineformer.contract import codecs, topics

__all__ = ["FLOW_ARROW_SCALE", "scene_markers", "dynamic_markers", "decode_markers"]

FLOW_ARROW_SCALE = 0.4  # arrow length (m) per m/s of flow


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
