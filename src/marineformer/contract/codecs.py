"""Numpy codecs between the docs/spec.md §9 messages and the core's arrays.

Decoders are pure numpy and duck-typed: they read attributes only, so the same
function decodes an rclpy message, a message deserialised by ``rosbags`` (numpy
arrays for numeric sequences) and one decoded by ``mcap-ros2-support`` (bytes and
lists). Every decoder validates what it reads and raises :class:`CodecError`
naming the field on NaN, a wrong size or a wrong ``PointCloud2`` layout; nothing
else is raised for a malformed message.

Encoders build rclpy messages (imported lazily, so decoding never needs rclpy).
Numeric sequences are filled from bytes (``array.array('f', a.tobytes())``) and read
back with ``np.frombuffer``: element-wise assignment is two orders slower.

Conventions (REP-103/105/117):

* ``odom``: ``header.frame_id = map``, ``child_frame_id = base_link``; pose =
  USV position and yaw = steering heading θ; twist = ground velocity V_ego =
  V_cf + V_steer expressed in ``base_link`` (REP-105: the twist is in the child frame)
  and ``angular.z`` = the heading rate over the last step (rad/s, counter-clockwise
  positive); decoding reads the pose and the linear twist only.
* ``water_speed``: TwistStamped in ``base_link``, ``linear.x`` = steering speed v.
* ``sonar``: LaserScan, beams from ``angle_min = -fov/2`` to ``angle_max = +fov/2``;
  a beam without return is ``+inf``; ``-inf`` (too close, REP-117) reads as a hit at 0.
* ``obstacles``: unorganised PointCloud2 (height 1), one point per tracked
  obstacle, closest first: x, y (relative position), vx, vy (obstacle velocity,
  both in ``base_link``), radius (float32) and id (uint32); optionally the
  tracker's predicted relative positions px1, py1 … pxK, pyK (float32, k·dt ahead).
* ``flow``: organised PointCloud2, height = width = G; the point in row i,
  column j is grid cell (i, j): x, y its centre in ``base_link`` and u, v the flow
  there in ``base_link`` axes (m/s), all float32.
* ``cmd``: TwistStamped, ``linear.x`` = commanded steering speed v + Δv (m/s,
  clipped to [0, v_max] as the env does), ``angular.z`` = Δθ / dt (rad/s).
* ``episode``: std_msgs/String holding a JSON object with an ``event`` key.
"""

from __future__ import annotations

import array
import functools
import json
import math
from typing import Any, NamedTuple

import numpy as np

from marineformer.contract.errors import CodecError
from marineformer.contract.topics import BASE_FRAME, MAP_FRAME

__all__ = [
    "POINTFIELD_FLOAT32",
    "POINTFIELD_UINT32",
    "obstacle_dtype",
    "FLOW_DTYPE",
    "OdomState",
    "stamp_to_ns",
    "ns_to_stamp",
    "yaw_to_quaternion",
    "quaternion_to_yaw",
    "flow_cell_centres",
    "encode_odom",
    "decode_odom",
    "encode_water_speed",
    "decode_water_speed",
    "encode_sonar",
    "decode_sonar",
    "encode_obstacles",
    "decode_obstacles",
    "encode_flow",
    "decode_flow",
    "encode_goal",
    "decode_goal",
    "encode_cmd",
    "decode_cmd",
    "encode_episode",
    "decode_episode",
    "encode_clock",
    "decode_clock",
    "DiagStatus",
    "encode_diagnostics",
    "decode_diagnostics",
]

# sensor_msgs/PointField datatypes
POINTFIELD_UINT32 = 6
POINTFIELD_FLOAT32 = 7
_POINTFIELD_NP = {
    1: "i1",
    2: "u1",
    3: "i2",
    4: "u2",
    5: "i4",
    6: "u4",
    7: "f4",
    8: "f8",
}

OBSTACLE_FIELDS = ("x", "y", "vx", "vy", "radius", "id")
FLOW_FIELDS = ("x", "y", "u", "v")
FLOW_DTYPE = np.dtype({"names": list(FLOW_FIELDS), "formats": ["<f4"] * 4, "offsets": [0, 4, 8, 12]})


class OdomState(NamedTuple):
    """Decoded odometry: stamp (ns), position (2,) and ground velocity (2,) in ``map``, heading."""

    stamp_ns: int
    position: np.ndarray
    theta: float
    velocity: np.ndarray


# ---------------------------------------------------------------------------- helpers


def stamp_to_ns(stamp: Any) -> int:
    """builtin_interfaces/Time (any object with sec, nanosec) -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Any:
    from builtin_interfaces.msg import Time

    ns = int(ns)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _header(ns: int, frame: str) -> Any:
    from std_msgs.msg import Header

    return Header(stamp=ns_to_stamp(ns), frame_id=frame)


def yaw_to_quaternion(theta: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``theta`` about z."""
    half = 0.5 * float(theta)
    return 0.0, 0.0, math.sin(half), math.cos(half)


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rad, in (-π, π]) of a quaternion (ZYX convention)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _finite(name: str, *values: float) -> None:
    for v in values:
        if not math.isfinite(v):
            raise CodecError(f"{name} holds a non-finite value ({v!r}); the message was dropped")


def _f32_sequence(name: str, seq: Any) -> np.ndarray:
    """A float32[] field as a read-only numpy view (array.array, ndarray, bytes or list)."""
    if isinstance(seq, np.ndarray):
        return seq.astype(np.float32, copy=False).reshape(-1)
    try:
        view = memoryview(seq)
    except TypeError:
        return np.asarray(seq, dtype=np.float32).reshape(-1)
    if view.format == "f":
        return np.frombuffer(view, dtype=np.float32)
    if view.format == "d":
        return np.frombuffer(view, dtype=np.float64).astype(np.float32)
    raise CodecError(f"{name} has element format {view.format!r}; expected float32")


def _bytes_of(seq: Any) -> memoryview:
    """A uint8[] field as bytes (array.array('B'), ndarray, bytes or list of ints)."""
    if isinstance(seq, (bytes, bytearray)):
        return memoryview(seq)
    if isinstance(seq, np.ndarray):
        return memoryview(np.ascontiguousarray(seq, dtype=np.uint8))  # type: ignore[arg-type]
    try:
        return memoryview(seq).cast("B")
    except TypeError:
        return memoryview(bytes(seq))


def _rotate(theta: float, x: float, y: float) -> tuple[float, float]:
    c, s = math.cos(theta), math.sin(theta)
    return c * x - s * y, s * x + c * y


# ---------------------------------------------------------------------------- odom


def encode_odom(stamp_ns: int, position: Any, theta: float, velocity: Any, yaw_rate: float = 0.0) -> Any:
    """nav_msgs/Odometry: pose in ``map``; ``velocity`` (world, m/s) goes out in ``base_link``;
    ``yaw_rate`` (rad/s, counter-clockwise positive, REP-103) is ``twist.angular.z``."""
    from nav_msgs.msg import Odometry

    msg = Odometry()
    msg.header = _header(stamp_ns, MAP_FRAME)
    msg.child_frame_id = BASE_FRAME
    p = msg.pose.pose.position
    p.x, p.y = float(position[0]), float(position[1])
    q = msg.pose.pose.orientation
    q.x, q.y, q.z, q.w = yaw_to_quaternion(theta)
    bx, by = _rotate(-float(theta), float(velocity[0]), float(velocity[1]))
    msg.twist.twist.linear.x = bx
    msg.twist.twist.linear.y = by
    msg.twist.twist.angular.z = float(yaw_rate)
    return msg


def decode_odom(msg: Any) -> OdomState:
    p = msg.pose.pose.position
    q = msg.pose.pose.orientation
    t = msg.twist.twist.linear
    px, py = float(p.x), float(p.y)
    qx, qy, qz, qw = float(q.x), float(q.y), float(q.z), float(q.w)
    bx, by = float(t.x), float(t.y)
    _finite("odom.pose", px, py, qx, qy, qz, qw)
    _finite("odom.twist", bx, by)
    if qx * qx + qy * qy + qz * qz + qw * qw < 1e-12:
        raise CodecError("odom.pose.orientation is a zero quaternion; the message was dropped")
    theta = quaternion_to_yaw(qx, qy, qz, qw)
    vx, vy = _rotate(theta, bx, by)
    return OdomState(
        stamp_to_ns(msg.header.stamp),
        np.array([px, py]),
        theta,
        np.array([vx, vy]),
    )


# ---------------------------------------------------------------------------- water speed


def encode_water_speed(stamp_ns: int, speed: float) -> Any:
    """geometry_msgs/TwistStamped in ``base_link``: linear.x = steering speed v (m/s)."""
    from geometry_msgs.msg import TwistStamped

    msg = TwistStamped()
    msg.header = _header(stamp_ns, BASE_FRAME)
    msg.twist.linear.x = float(speed)
    return msg


def decode_water_speed(msg: Any) -> tuple[int, float]:
    v = float(msg.twist.linear.x)
    _finite("water_speed.twist.linear.x", v)
    return stamp_to_ns(msg.header.stamp), v


# ---------------------------------------------------------------------------- sonar


def encode_sonar(stamp_ns: int, so: np.ndarray, sonar_range: float, fov: float, scan_time: float) -> Any:
    """sensor_msgs/LaserScan from the observation's ``so`` (N, 2): range, hit flag."""
    from sensor_msgs.msg import LaserScan

    so = np.asarray(so, dtype=np.float32)
    n = so.shape[0]
    ranges = np.where(so[:, 1] > 0.5, so[:, 0], np.float32(np.inf)).astype(np.float32)
    msg = LaserScan()
    msg.header = _header(stamp_ns, BASE_FRAME)
    msg.angle_min = -0.5 * float(fov)
    msg.angle_max = 0.5 * float(fov)
    msg.angle_increment = float(fov) / (n - 1) if n > 1 else 0.0
    msg.time_increment = 0.0
    msg.scan_time = float(scan_time)
    msg.range_min = 0.0
    msg.range_max = float(sonar_range)
    msg.ranges = array.array("f", ranges.tobytes())
    return msg


def decode_sonar(msg: Any, n_beams: int, sonar_range: float, fov: float) -> tuple[int, np.ndarray]:
    """LaserScan -> ``so`` (N, 2) float32: range (``sonar_range`` when no return), hit flag."""
    r = _f32_sequence("sonar.ranges", msg.ranges)
    if r.shape[0] != n_beams:
        raise CodecError(f"sonar.ranges has {r.shape[0]} beams; the contract has {n_beams}")
    if np.isnan(r).any():
        raise CodecError("sonar.ranges holds NaN; the message was dropped")
    half = 0.5 * fov
    amin, amax = float(msg.angle_min), float(msg.angle_max)
    if not (abs(amin + half) < 1e-4 and abs(amax - half) < 1e-4):
        raise CodecError(
            f"sonar covers [{amin:.4f}, {amax:.4f}] rad; the contract is [{-half:.4f}, {half:.4f}]"
        )
    rng = np.float32(sonar_range)
    hit = r <= rng  # +inf and finite beyond range_max are no return; -inf (too close) is a hit
    so = np.empty((n_beams, 2), dtype=np.float32)
    so[:, 0] = np.where(hit, np.maximum(r, np.float32(0.0)), rng)
    so[:, 1] = hit
    return stamp_to_ns(msg.header.stamp), so


# ---------------------------------------------------------------------------- point clouds


def _point_field(name: str, offset: int, datatype: int) -> Any:
    from sensor_msgs.msg import PointField

    return PointField(name=name, offset=offset, datatype=datatype, count=1)


def _cloud(stamp_ns: int, dtype: np.dtype, points: np.ndarray, height: int, width: int) -> Any:
    from sensor_msgs.msg import PointCloud2

    msg = PointCloud2()
    msg.header = _header(stamp_ns, BASE_FRAME)
    msg.height = height
    msg.width = width
    fields, names = dtype.fields, dtype.names
    assert fields is not None and names is not None  # a structured dtype
    msg.fields = [
        _point_field(
            name,
            int(fields[name][1]),
            POINTFIELD_UINT32 if fields[name][0].kind == "u" else POINTFIELD_FLOAT32,
        )
        for name in names
    ]
    msg.is_bigendian = False
    msg.point_step = dtype.itemsize
    msg.row_step = dtype.itemsize * width
    msg.is_dense = True
    msg.data = array.array("B", points.tobytes())
    return msg


_FieldsSignature = tuple[tuple[str, int, int, int], ...]  # (name, offset, datatype, count) of each field


def _fields_signature(msg: Any) -> _FieldsSignature:
    return tuple((str(f.name), int(f.offset), int(f.datatype), int(f.count)) for f in msg.fields)


@functools.lru_cache(maxsize=64)
def _cloud_layout(
    topic: str, required: tuple[tuple[str, str], ...], fields_sig: _FieldsSignature, point_step: int
) -> tuple[np.dtype, tuple[int, ...] | None]:
    """Check a PointCloud2 layout against the ``required`` (name, numpy type) fields: the structured
    dtype that views its points, and the float32 column of each required field when every one sits
    at a multiple of 4 bytes (None otherwise). Checked once per layout (every message of a topic has
    the same; a refused one raises and is not cached): issue 55.5, the policy node's decoding."""
    fields = {}
    for name, offset, datatype, count in fields_sig:
        dt = _POINTFIELD_NP.get(datatype)
        if dt is None:
            raise CodecError(f"{topic} field {name!r} has unknown datatype {datatype}")
        if count != 1:
            raise CodecError(f"{topic} field {name!r} has count {count}; the contract has 1")
        fields[name] = (offset, dt)
    names = [n for n, _ in required]
    for name, want in required:
        if name not in fields:
            raise CodecError(f"{topic} lacks field {name!r}; the contract has fields {names}")
        if fields[name][1] != want:
            raise CodecError(f"{topic} field {name!r} is {fields[name][1]}; the contract has {want}")
        if fields[name][0] + np.dtype(want).itemsize > point_step:
            raise CodecError(f"{topic} field {name!r} at offset {fields[name][0]} overruns point_step")
    dtype = np.dtype(
        {
            "names": names,
            "formats": ["<" + want for _, want in required],
            "offsets": [fields[n][0] for n in names],
            "itemsize": point_step,
        }
    )
    aligned = point_step % 4 == 0 and all(fields[n][0] % 4 == 0 for n in names)
    return dtype, (tuple(fields[n][0] // 4 for n in names) if aligned else None)


def _cloud_points(
    msg: Any, topic: str, required: dict[str, str], fields_sig: _FieldsSignature | None = None
) -> tuple[np.ndarray, tuple[int, ...] | None]:
    """Validate a PointCloud2's layout and view its points as a structured array; also the float32
    column of each required field when they are 4-byte aligned (:func:`_cloud_layout`)."""
    if bool(msg.is_bigendian):
        raise CodecError(f"{topic} is big-endian; the contract is little-endian")
    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    sig = _fields_signature(msg) if fields_sig is None else fields_sig
    dtype, columns = _cloud_layout(topic, tuple(required.items()), sig, point_step)
    if row_step != point_step * width:
        raise CodecError(f"{topic} row_step {row_step} != point_step {point_step} x width {width}")
    data = _bytes_of(msg.data)
    if len(data) != row_step * height:
        raise CodecError(f"{topic} holds {len(data)} bytes; its layout needs {row_step * height}")
    return np.frombuffer(data, dtype=dtype, count=height * width), columns


def _f32_columns(pts: np.ndarray, columns: tuple[int, ...], picked: list[int]) -> np.ndarray:
    """The points' float32 values of the required fields ``picked`` (indices into the required
    fields), (n, len(picked)): one copy of the cloud's 4-byte words, not one per field."""
    words = pts.view(np.uint8).view(np.float32).reshape(pts.shape[0], -1) if pts.size else None
    if words is None:
        return np.empty((0, len(picked)), dtype=np.float32)
    return words[:, [columns[i] for i in picked]]


def obstacle_dtype(n_predictions: int = 0) -> np.dtype:
    """Point layout of the obstacle cloud: x, y, vx, vy, radius, id, then px1, py1, … pxK, pyK."""
    names = list(OBSTACLE_FIELDS)
    for k in range(1, n_predictions + 1):
        names += [f"px{k}", f"py{k}"]
    formats = ["<f4"] * 5 + ["<u4"] + ["<f4"] * (2 * n_predictions)
    return np.dtype({"names": names, "formats": formats, "offsets": [4 * i for i in range(len(names))]})


def encode_obstacles(
    stamp_ns: int, rows: np.ndarray, ids: np.ndarray | None = None, predictions: np.ndarray | None = None
) -> Any:
    """PointCloud2 of tracked obstacles from rows (n, 5): x, y, vx, vy, radius (base_link).

    ``predictions`` (n, K, 2), optional: the tracker's own constant-velocity predicted
    relative positions at k·dt, k = 1..K, as extra fields ``px{k}``, ``py{k}``.
    Consumers that only know docs/spec.md §9's fields ignore them; the policy node uses them
    when present instead of recomputing x + k·dt·vx from the float32 features, so the
    observation it rebuilds is the simulator's bit for bit.
    """
    rows = np.asarray(rows, dtype=np.float32).reshape(-1, 5)
    n = rows.shape[0]
    k_pred = 0 if predictions is None else int(np.shape(predictions)[1])
    dtype = obstacle_dtype(k_pred)
    pts = np.empty(n, dtype=dtype)
    for k, name in enumerate(OBSTACLE_FIELDS[:5]):
        pts[name] = rows[:, k]
    pts["id"] = np.arange(n, dtype=np.uint32) if ids is None else np.asarray(ids, dtype=np.uint32)
    if predictions is not None:
        pred = np.asarray(predictions, dtype=np.float32).reshape(n, k_pred, 2)
        for k in range(k_pred):
            pts[f"px{k + 1}"] = pred[:, k, 0]
            pts[f"py{k + 1}"] = pred[:, k, 1]
    return _cloud(stamp_ns, dtype, pts, 1, n)


def decode_obstacles(
    msg: Any, n_predictions: int = 0
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray | None]:
    """PointCloud2 -> (stamp, rows (n, 5) float32: x, y, vx, vy, radius; ids (n,) uint32;
    predictions (n, K, 2) float32 when the cloud carries all K ``px{k}``/``py{k}`` fields, else None)."""
    required = {"x": "f4", "y": "f4", "vx": "f4", "vy": "f4", "radius": "f4", "id": "u4"}
    sig = _fields_signature(msg)
    names = {f[0] for f in sig}
    pred_names = [f"p{a}{k}" for k in range(1, n_predictions + 1) for a in "xy"]
    with_pred = n_predictions > 0 and all(p in names for p in pred_names)
    if with_pred:
        required.update({p: "f4" for p in pred_names})
    pts, columns = _cloud_points(msg, "obstacles", required, sig)
    n = pts.shape[0]
    pred = None
    if columns is not None:  # aligned (the contract's layout): one gather of the float words
        rows = _f32_columns(pts, columns, [0, 1, 2, 3, 4])
        if with_pred:
            pred = _f32_columns(pts, columns, list(range(6, 6 + 2 * n_predictions))).reshape(
                n, n_predictions, 2
            )
    else:
        rows = np.empty((n, 5), dtype=np.float32)
        for k, name in enumerate(OBSTACLE_FIELDS[:5]):
            rows[:, k] = pts[name]
        if with_pred:
            pred = np.empty((n, n_predictions, 2), dtype=np.float32)
            for k in range(n_predictions):
                pred[:, k, 0] = pts[f"px{k + 1}"]
                pred[:, k, 1] = pts[f"py{k + 1}"]
    if pred is not None:
        if not np.isfinite(pred).all():
            raise CodecError("obstacles predictions hold NaN or inf; the message was dropped")
    if not np.isfinite(rows).all():
        raise CodecError("obstacles holds NaN or inf; the message was dropped")
    if (rows[:, 4] < 0).any():
        raise CodecError("obstacles holds a negative radius; the message was dropped")
    return stamp_to_ns(msg.header.stamp), rows, np.array(pts["id"], dtype=np.uint32), pred


@functools.lru_cache(maxsize=16)
def flow_cell_centres(grid: int, extent: float) -> np.ndarray:
    """(G,) cell-centre coordinates (i + ½)·E/G − E/2 along one axis of the flow grid (m); read-only
    (computed once per grid)."""
    c = ((np.arange(grid) + 0.5) * (extent / grid) - 0.5 * extent).astype(np.float32)
    c.setflags(write=False)
    return c


def encode_flow(stamp_ns: int, cf: np.ndarray, extent: float) -> Any:
    """Organised G x G PointCloud2 from the observation's ``cf`` (G, G, 2) in base_link axes."""
    cf = np.asarray(cf, dtype=np.float32)
    g = cf.shape[0]
    c = flow_cell_centres(g, extent)
    pts = np.empty((g, g), dtype=FLOW_DTYPE)
    pts["x"] = c[:, None]
    pts["y"] = c[None, :]
    pts["u"] = cf[:, :, 0]
    pts["v"] = cf[:, :, 1]
    return _cloud(stamp_ns, FLOW_DTYPE, pts, g, g)


def decode_flow(msg: Any, grid: int, extent: float) -> tuple[int, np.ndarray]:
    """Organised PointCloud2 -> ``cf`` (G, G, 2) float32; checks the grid geometry."""
    if int(msg.height) != grid or int(msg.width) != grid:
        raise CodecError(f"flow is {msg.height} x {msg.width}; the contract is an organised {grid} x {grid}")
    pts, columns = _cloud_points(msg, "flow", {"x": "f4", "y": "f4", "u": "f4", "v": "f4"})
    if columns is not None:  # aligned (the contract's layout): one gather of the float words
        xyuv = _f32_columns(pts, columns, [0, 1, 2, 3]).reshape(grid, grid, 4)
        x, y, cf = xyuv[:, :, 0], xyuv[:, :, 1], np.ascontiguousarray(xyuv[:, :, 2:])
    else:
        pts = pts.reshape(grid, grid)
        x, y = pts["x"], pts["y"]
        cf = np.empty((grid, grid, 2), dtype=np.float32)
        cf[:, :, 0] = pts["u"]
        cf[:, :, 1] = pts["v"]
    c = flow_cell_centres(grid, extent)
    tol = 1e-3 * extent
    if not (np.abs(x - c[:, None]) < tol).all() or not (np.abs(y - c[None, :]) < tol).all():
        raise CodecError("flow points are not at the grid's cell centres (row i along x, column j along y)")
    if not np.isfinite(cf).all():
        raise CodecError("flow holds NaN or inf; the message was dropped")
    return stamp_to_ns(msg.header.stamp), cf


# ---------------------------------------------------------------------------- goal, cmd, events


def encode_goal(stamp_ns: int, goal: Any) -> Any:
    from geometry_msgs.msg import PoseStamped

    msg = PoseStamped()
    msg.header = _header(stamp_ns, MAP_FRAME)
    msg.pose.position.x = float(goal[0])
    msg.pose.position.y = float(goal[1])
    msg.pose.orientation.w = 1.0
    return msg


def decode_goal(msg: Any) -> tuple[int, np.ndarray]:
    gx, gy = float(msg.pose.position.x), float(msg.pose.position.y)
    _finite("goal.pose.position", gx, gy)
    return stamp_to_ns(msg.header.stamp), np.array([gx, gy])


def encode_cmd(stamp_ns: int, speed: float, dtheta: float, dt: float) -> Any:
    """TwistStamped: linear.x = commanded steering speed (m/s), angular.z = Δθ/dt (rad/s)."""
    from geometry_msgs.msg import TwistStamped

    msg = TwistStamped()
    msg.header = _header(stamp_ns, BASE_FRAME)
    msg.twist.linear.x = float(speed)
    msg.twist.angular.z = float(dtheta) / float(dt)
    return msg


def decode_cmd(msg: Any, dt: float) -> tuple[int, float, float]:
    """TwistStamped -> (stamp, commanded steering speed, Δθ = angular.z · dt)."""
    speed = float(msg.twist.linear.x)
    rate = float(msg.twist.angular.z)
    _finite("cmd.twist", speed, rate)
    return stamp_to_ns(msg.header.stamp), speed, rate * float(dt)


def encode_episode(event: dict[str, Any]) -> Any:
    from std_msgs.msg import String

    return String(data=json.dumps(event, sort_keys=True, allow_nan=False))


def decode_episode(msg: Any) -> dict[str, Any]:
    try:
        event = json.loads(str(msg.data))
    except ValueError as exc:
        raise CodecError(f"episode.data is not JSON: {exc}") from None
    if not isinstance(event, dict) or "event" not in event:
        raise CodecError("episode.data must be a JSON object with an 'event' key")
    return event


def encode_clock(stamp_ns: int) -> Any:
    from rosgraph_msgs.msg import Clock

    return Clock(clock=ns_to_stamp(stamp_ns))


def decode_clock(msg: Any) -> int:
    return stamp_to_ns(msg.clock)


class DiagStatus(NamedTuple):
    """One diagnostic_msgs/DiagnosticStatus: level 0 OK, 1 WARN, 2 ERROR, 3 STALE."""

    name: str
    level: int
    message: str
    hardware_id: str
    values: dict[str, str]


def encode_diagnostics(stamp_ns: int, statuses: list[DiagStatus]) -> Any:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    arr = DiagnosticArray()
    arr.header = _header(stamp_ns, "")
    for s in statuses:
        if not 0 <= int(s.level) <= 3:
            raise CodecError(f"diagnostic level {s.level} of {s.name!r} is invalid: use 0..3")
        st = DiagnosticStatus(
            level=bytes([int(s.level)]), name=s.name, message=s.message, hardware_id=s.hardware_id
        )
        st.values = [KeyValue(key=str(k), value=str(v)) for k, v in s.values.items()]
        arr.status.append(st)
    return arr


def decode_diagnostics(msg: Any) -> tuple[int, list[DiagStatus]]:
    out = []
    for st in msg.status:
        level = st.level
        level = level[0] if isinstance(level, (bytes, bytearray)) else int(level)
        out.append(
            DiagStatus(
                str(st.name),
                int(level),
                str(st.message),
                str(st.hardware_id),
                {str(kv.key): str(kv.value) for kv in st.values},
            )
        )
    return stamp_to_ns(msg.header.stamp), out
