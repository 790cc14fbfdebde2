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
        scale: Any = (1.0, 1.0, 1.0),
        position: Any = (0.0, 0.0, 0.0),
        points: list[Any] | None = None,
        action: int = 0,
        ns: str | None = None,
    ) -> Any:
        t = self.t
        return t["visualization_msgs/msg/Marker"](
            header=self.header,
            ns=self.ns if ns is None else ns,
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

    def cdr(self, markers: list[Any]) -> bytes:
        """DELETEALL (every namespace of the topic, as the simulator's scene markers clear), then
        ``markers``: the MarkerArray's CDR."""
        clear = self.marker(0, self.ARROW, (0.0, 0.0, 0.0, 0.0), action=self.DELETEALL, ns="")
        msg = self.t[_MARKER_ARRAY](markers=[clear, *markers])
        return bytes(_typestore().serialize_cdr(msg, _MARKER_ARRAY))


def _align(pos: int, n: int) -> int:
    return pos + (-pos) % n


def _field_offsets(start: int, ns: str, n_points: int) -> tuple[int, int, int, int]:
    """Offsets, from a Marker's first byte at CDR stream offset ``start``, of its id, pose.position,
    scale and first point (XCDR1 alignment: every primitive at a multiple of its size from the stream's
    origin, after the 4-byte encapsulation header)."""
    pos = _align(start, 4) + 8  # header.stamp (int32 sec, uint32 nanosec)
    pos = _align(pos, 4) + 4 + len(topics.MAP_FRAME) + 1  # header.frame_id (length, bytes, NUL)
    pos = _align(pos, 4) + 4 + len(ns.encode()) + 1  # ns
    o_id = _align(pos, 4)
    pos = o_id + 12  # id, type, action
    o_pose = _align(pos, 8)
    o_scale = o_pose + 56  # pose: position (3 float64), orientation (4 float64)
    pos = o_scale + 24 + 16 + 8 + 1  # scale (3 float64), color (4 float32), lifetime, frame_locked
    o_points = _align(_align(pos, 4) + 4, 8) if n_points else 0  # points: count, then 3 float64 each
    return o_id - start, o_pose - start, o_scale - start, o_points - start


_Layout = tuple[np.ndarray, int, int, int, tuple[int, int]]
_LAYOUTS: dict[tuple[str, int, int], _Layout] = {}


def _layout(ns: str, mtype: int, n_points: int) -> _Layout:
    """A MarkerArray of DELETEALL and two markers of this namespace, type and number of points, as
    rosbags serializes it, with where markers 0, 1 and 2 start (stream offsets) and the two markers'
    sizes (made once per kind)."""
    key = (ns, mtype, n_points)
    if key not in _LAYOUTS:
        mk = _Maker(0, ns)

        def one(k: int) -> Any:
            return mk.marker(k, mtype, (0.0, 0.0, 0.0, 0.0), points=[mk.point(0.0, 0.0)] * n_points)

        head, first, pair = mk.cdr([]), mk.cdr([one(0)]), mk.cdr([one(0), one(1)])
        s0, s1, s2 = (_align(len(b) - 4, 4) for b in (head, first, pair))
        sizes = (len(first) - 4 - s0, len(pair) - 4 - s1)
        _LAYOUTS[key] = (np.frombuffer(pair, np.uint8), s0, s1, s2, sizes)
    return _LAYOUTS[key]


def _markers_cdr(
    stamp_ns: int,
    ns: str,
    mtype: int,
    rgba: tuple[float, float, float, float],
    positions: np.ndarray,
    scales: np.ndarray,
    points: np.ndarray,
    fast: bool = True,
) -> bytes:
    """The CDR of a MarkerArray: DELETEALL, then markers 0 .. n - 1 of one namespace and type, all
    stamped ``stamp_ns``, marker k at ``positions[k]`` (3,) with ``scales[k]`` (3,) and ``points[k]``
    (P, 3) (P the same for all).

    ``fast``: copies of a two-marker array rosbags serialized once for this kind (:func:`_layout`), with
    each marker's stamp, id, position, scale, colour and points written in with numpy. The markers
    share one layout (the same strings, P points) and start 4-aligned, so their offsets modulo 8
    repeat every two markers, and with them every padding byte: the result is rosbags' serialization
    of the whole array byte for byte (tested), at well under a microsecond a marker instead of ~20."""
    n = positions.shape[0]
    if not fast or n < 2:
        mk = _Maker(stamp_ns, ns)
        return mk.cdr(
            [
                mk.marker(k, mtype, rgba, scales[k], positions[k], [mk.point(*q) for q in points[k]])
                for k in range(n)
            ]
        )
    pair, s0, s1, s2, sizes = _layout(ns, mtype, points.shape[1])
    period = s2 - s0
    assert period % 8 == 0, period  # two 4-aligned markers: back at the same offset modulo 8
    npairs = -(-n // 2)
    out = np.zeros(4 + s0 + npairs * period, np.uint8)
    out[: 4 + s0] = pair[: 4 + s0]
    out[4:8] = np.frombuffer(np.array([n + 1], "<u4").tobytes(), np.uint8)  # the sequence's length
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    stamp = np.frombuffer(np.array([sec], "<i4").tobytes() + np.array([nsec], "<u4").tobytes(), np.uint8)
    out[8:16] = stamp  # the DELETEALL's header.stamp: it opens the stream's first marker
    block = out[4 + s0 :].reshape(npairs, period)
    block[:] = np.concatenate([pair[4 + s0 :], np.zeros(4 + s0 + period - pair.shape[0], np.uint8)])
    color = np.frombuffer(np.array(rgba, "<f4").tobytes(), np.uint8)
    for parity, start in ((0, s0), (1, s1)):
        k = np.arange(parity, n, 2)
        base = start - s0
        o_id, o_pose, o_scale, o_points = (base + o for o in _field_offsets(start, ns, points.shape[1]))
        rows = block[: k.shape[0]]

        def put(
            offset: int, values: np.ndarray, dtype: str, rows: np.ndarray = rows, m: int = k.shape[0]
        ) -> None:
            raw = np.ascontiguousarray(values, dtype).reshape(m, -1).view(np.uint8)
            rows[:, offset : offset + raw.shape[1]] = raw

        rows[:, base : base + 8] = stamp  # header.stamp: each marker's first field
        put(o_id, k, "<i4")
        put(o_pose, positions[k], "<f8")
        put(o_scale, scales[k], "<f8")
        rows[:, o_scale + 24 : o_scale + 40] = color  # after the scale's 3 float64
        if points.shape[1]:
            put(o_points, points[k], "<f8")
    last = n - 1
    end = 4 + s0 + (last // 2) * period + (s1 - s0) * (last % 2) + sizes[last % 2]
    return out[:end].tobytes()


def current_map_markers(
    stamp_ns: int, points: np.ndarray, current: np.ndarray, trusted: bool, max_length: float = 2.0
) -> bytes:
    """The current map: an arrow from each point (n, 2) along its current (n, 2, m/s, map frame),
    ``FLOW_ARROW_SCALE`` m per m/s up to ``max_length`` m; teal while the map is trusted (it explains
    its samples), grey before. Non-finite rows are left out."""
    pts, vec = np.asarray(points, np.float64).reshape(-1, 2), np.asarray(current, np.float64).reshape(-1, 2)
    ok = np.isfinite(pts).all(1) & np.isfinite(vec).all(1)
    pts, vec = pts[ok], vec[ok]
    length = np.hypot(vec[:, 0], vec[:, 1]) * FLOW_ARROW_SCALE
    ends = pts + vec * (FLOW_ARROW_SCALE * np.minimum(1.0, max_length / np.maximum(length, 1e-12)))[:, None]
    seg = np.zeros((pts.shape[0], 2, 3))
    seg[:, 0, :2], seg[:, 1, :2] = pts, ends
    n = pts.shape[0]
    rgba = (0.0, 0.6, 0.7, 0.9) if trusted else (0.6, 0.6, 0.6, 0.7)
    scales = np.tile([0.05, 0.14, 0.14], (n, 1))  # shaft diameter, head diameter, head length
    return _markers_cdr(stamp_ns, "current_map", _Maker.ARROW, rgba, np.zeros((n, 3)), scales, seg)


def static_map_markers(stamp_ns: int, centres: np.ndarray, radii: np.ndarray) -> bytes:
    """The static map: a cylinder per disc (centres (S, 2), radii (S,), map frame), semi-transparent
    orange beside the simulator's brown ``static_obstacles``. Non-finite discs are left out."""
    c, r = np.asarray(centres, np.float64).reshape(-1, 2), np.asarray(radii, np.float64).reshape(-1)
    ok = np.isfinite(c).all(1) & np.isfinite(r) & (r > 0)
    c, r = c[ok], r[ok]
    n = c.shape[0]
    positions = np.concatenate([c, np.full((n, 1), -0.3)], 1)
    scales = np.stack([2 * r, 2 * r, np.full(n, 0.6)], 1)
    return _markers_cdr(
        stamp_ns, "static_map", _Maker.CYLINDER, (1.0, 0.55, 0.1, 0.6), positions, scales, np.zeros((n, 0, 3))
    )


def forecast_markers(stamp_ns: int, forecasts: np.ndarray, stride: int = FORECAST_STRIDE) -> bytes:
    """The forecasts: a line strip per tracked obstacle through its forecast positions (H + 1, n, 2,
    map frame) every ``stride`` steps and at the horizon. A track with a non-finite position is left
    out."""
    f = np.asarray(forecasts, np.float64)
    f = f.reshape(f.shape[0], -1, 2) if f.size else np.zeros((0, 0, 2))
    if f.shape[0]:
        f = f[sorted({*range(0, f.shape[0], max(int(stride), 1)), f.shape[0] - 1})]
    f = f[:, np.isfinite(f).all(axis=(0, 2))]
    n = f.shape[1]
    strips = np.zeros((n, f.shape[0], 3))
    strips[:, :, :2] = f.transpose(1, 0, 2)
    scales = np.tile([0.05, 0.0, 0.0], (n, 1))  # the line's width
    return _markers_cdr(
        stamp_ns, "forecasts", _Maker.LINE_STRIP, (0.85, 0.2, 0.85, 0.9), np.zeros((n, 3)), scales, strips
    )
