"""Codec round trips (rclpy messages and rosbags-deserialised CDR) and observation fidelity.

No nodes are started here: messages are built, serialised with rclpy, read back
with rosbags (the duck-typed decoders must accept both) and compared.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from rosbags.typesys import Stores, get_typestore

from marineformer.contract import codecs, topics
from marineformer.contract.errors import CodecError
from marineformer.contract.observation import SensorLayout, StepAssembler, build_observation

TS = get_typestore(Stores.ROS2_JAZZY)
LAYOUT = SensorLayout()
RNG = np.random.default_rng(7)


def via_bag(msg, msgtype: str):
    """rclpy message -> CDR -> rosbags message (what a bag reader hands out)."""
    return TS.deserialize_cdr(serialize_message(msg), msgtype)


def both(msg, msgtype: str):
    return [msg, via_bag(msg, msgtype)]


def test_odom_round_trip() -> None:
    pos, theta, vel = np.array([3.25, -17.5]), 2.9, np.array([0.7, -1.3])
    msg = codecs.encode_odom(1_250_000_000, pos, theta, vel)
    assert msg.header.frame_id == topics.MAP_FRAME and msg.child_frame_id == topics.BASE_FRAME
    for m in both(msg, topics.MSG_TYPES[topics.ODOM]):
        od = codecs.decode_odom(m)
        assert od.stamp_ns == 1_250_000_000
        np.testing.assert_array_equal(od.position, pos)
        assert od.theta == pytest.approx(theta, abs=1e-15)
        np.testing.assert_allclose(od.velocity, vel, rtol=0, atol=1e-15)
    # REP-105: twist in base_link; at θ = π/2 a north-going USV moves along +x of base_link
    m = codecs.encode_odom(0, pos, math.pi / 2, np.array([0.0, 1.0]))
    assert m.twist.twist.linear.x == pytest.approx(1.0) and abs(m.twist.twist.linear.y) < 1e-15


def test_water_speed_goal_cmd_clock_episode_round_trip() -> None:
    for m in both(codecs.encode_water_speed(5, 1.375), topics.MSG_TYPES[topics.WATER_SPEED]):
        assert codecs.decode_water_speed(m) == (5, 1.375)
    for m in both(codecs.encode_goal(7, [4.5, -2.0]), topics.MSG_TYPES[topics.GOAL]):
        stamp, g = codecs.decode_goal(m)
        assert stamp == 7 and list(g) == [4.5, -2.0]
    dth = np.float32(-0.0625)
    for m in both(codecs.encode_cmd(9, 1.9, float(dth), 0.25), topics.MSG_TYPES[topics.CMD]):
        stamp, speed, d = codecs.decode_cmd(m, 0.25)
        assert (stamp, speed) == (9, 1.9) and np.float32(d) == dth
    for m in both(codecs.encode_clock(3_000_000_123), topics.MSG_TYPES[topics.CLOCK]):
        assert codecs.decode_clock(m) == 3_000_000_123
    ev = {"event": "end", "episode": 3, "outcome": "success", "path_length": 40.5}
    for m in both(codecs.encode_episode(ev), topics.MSG_TYPES[topics.EPISODE]):
        assert codecs.decode_episode(m) == ev


def test_sonar_round_trip_and_no_return_is_inf() -> None:
    so = np.zeros((11, 2), np.float32)
    so[:, 0] = 5.0
    so[[2, 5, 9], 0] = [1.5, 0.0, 4.999]
    so[[2, 5, 9], 1] = 1.0
    msg = codecs.encode_sonar(11, so, 5.0, math.pi, 0.25)
    r = np.frombuffer(msg.ranges, np.float32)
    assert np.isinf(r[0]) and r[0] > 0 and r[2] == np.float32(1.5)
    assert msg.angle_min == pytest.approx(-math.pi / 2) and msg.angle_max == pytest.approx(math.pi / 2)
    for m in both(msg, topics.MSG_TYPES[topics.SONAR]):
        stamp, got = codecs.decode_sonar(m, 11, 5.0, math.pi)
        assert stamp == 11
        np.testing.assert_array_equal(got, so)


def test_obstacles_round_trip() -> None:
    rows = RNG.normal(size=(7, 5)).astype(np.float32)
    rows[:, 4] = 0.3
    ids = np.arange(10, 17, dtype=np.uint32)
    msg = codecs.encode_obstacles(13, rows, ids)
    assert [f.name for f in msg.fields] == ["x", "y", "vx", "vy", "radius", "id"]
    assert msg.point_step == 24 and msg.height == 1 and msg.width == 7
    for m in both(msg, topics.MSG_TYPES[topics.OBSTACLES]):
        stamp, got, got_ids, pred = codecs.decode_obstacles(m, 5)
        assert stamp == 13 and pred is None
        np.testing.assert_array_equal(got, rows)
        np.testing.assert_array_equal(got_ids, ids)
    stamp, got, _, _ = codecs.decode_obstacles(codecs.encode_obstacles(1, np.zeros((0, 5))))
    assert got.shape == (0, 5)
    # with the tracker's own predictions as extra fields
    preds = RNG.normal(size=(7, 5, 2)).astype(np.float32)
    msg = codecs.encode_obstacles(13, rows, ids, preds)
    assert msg.point_step == 64 and [f.name for f in msg.fields][6:8] == ["px1", "py1"]
    for m in both(msg, topics.MSG_TYPES[topics.OBSTACLES]):
        _, got, _, pred = codecs.decode_obstacles(m, 5)
        np.testing.assert_array_equal(got, rows)
        np.testing.assert_array_equal(pred, preds)
        assert codecs.decode_obstacles(m, 0)[3] is None


def test_flow_round_trip_is_organised_grid() -> None:
    cf = RNG.normal(size=(8, 8, 2)).astype(np.float32)
    msg = codecs.encode_flow(17, cf, 5.0)
    assert (msg.height, msg.width, msg.point_step) == (8, 8, 16)
    for m in both(msg, topics.MSG_TYPES[topics.FLOW]):
        stamp, got = codecs.decode_flow(m, 8, 5.0)
        assert stamp == 17
        np.testing.assert_array_equal(got, cf)
    pts = np.frombuffer(msg.data, codecs.FLOW_DTYPE).reshape(8, 8)
    assert pts["x"][0, 3] == pytest.approx(-2.1875) and pts["y"][0, 3] == pytest.approx(-0.3125)


@pytest.mark.parametrize(
    "case",
    [
        "sonar_nan",
        "sonar_size",
        "sonar_angles",
        "obst_nan",
        "obst_field",
        "obst_type",
        "obst_short",
        "flow_size",
        "flow_transposed",
        "odom_nan",
        "cmd_inf",
        "episode_json",
    ],
)
def test_malformed_messages_raise_codec_error(case: str) -> None:
    so = np.zeros((11, 2), np.float32)
    rows = np.ones((3, 5), np.float32)
    cf = np.zeros((8, 8, 2), np.float32)
    if case.startswith("sonar"):
        m = codecs.encode_sonar(0, so, 5.0, math.pi, 0.25)
        if case == "sonar_nan":
            r = np.frombuffer(m.ranges, np.float32).copy()
            r[3] = np.nan
            m.ranges = r.tolist()
        elif case == "sonar_size":
            m.ranges = [1.0] * 10
        else:
            m.angle_min = -1.0
        fn = lambda: codecs.decode_sonar(m, 11, 5.0, math.pi)  # noqa: E731
    elif case.startswith("obst"):
        m = codecs.encode_obstacles(0, rows)
        if case == "obst_nan":
            rows[1, 2] = np.nan
            m = codecs.encode_obstacles(0, rows)
        elif case == "obst_field":
            m.fields = [f for f in m.fields if f.name != "radius"]
        elif case == "obst_type":
            m.fields[0].datatype = 8
        else:
            m.data = bytes(m.data)[:-4]
        fn = lambda: codecs.decode_obstacles(m)  # noqa: E731
    elif case.startswith("flow"):
        if case == "flow_size":
            m = codecs.encode_flow(0, np.zeros((4, 4, 2), np.float32), 5.0)
        else:
            m = codecs.encode_flow(0, cf, 5.0)
            pts = np.frombuffer(bytes(m.data), codecs.FLOW_DTYPE).reshape(8, 8)
            m.data = pts.T.copy().tobytes()
        fn = lambda: codecs.decode_flow(m, 8, 5.0)  # noqa: E731
    elif case == "odom_nan":
        m = codecs.encode_odom(0, [np.nan, 0.0], 0.0, [0.0, 0.0])
        fn = lambda: codecs.decode_odom(m)  # noqa: E731
    elif case == "cmd_inf":
        m = codecs.encode_cmd(0, math.inf, 0.0, 0.25)
        fn = lambda: codecs.decode_cmd(m, 0.25)  # noqa: E731
    else:
        from std_msgs.msg import String

        m = String(data="{not json")
        fn = lambda: codecs.decode_episode(m)  # noqa: E731
    with pytest.raises(CodecError):
        fn()


def _publish_step(core, stamp: int) -> list[tuple[str, object]]:
    """The sensor messages the simulator node sends for the current step."""
    from marine_sim.node_messages import goal_message, step_messages

    msgs = step_messages(core.payload(), stamp, core.cfg)
    return [(topics.GOAL, goal_message(core.payload(), stamp)), *msgs]


@pytest.mark.parametrize("test_set,episode", [("test-2", 0), ("test-1", 2)])
def test_rebuilt_observation_equals_env_observation(test_set: str, episode: int) -> None:
    """The policy node's observation from the simulator's messages is the env's, bit for bit."""
    from marine_sim.core import SimCore

    from marineformer.policies.registry import make_policy

    core = SimCore(test_set, start=episode, count=1)
    core.next_episode()
    policy = make_policy("apf", core.cfg, 1)
    layout = SensorLayout.from_config(core.cfg)
    asm = StepAssembler(layout)
    steps = 0
    n_tracked = 0
    while not core.done and steps < 120:
        stamp = (steps + 1) * 250_000_000
        for name, msg in _publish_step(core, stamp):
            m = via_bag(msg, topics.MSG_TYPES[name]) if steps % 2 else msg
            asm.add(name, m)
        step = asm.pop_complete()
        assert step is not None and step.stamp_ns == stamp
        got = build_observation(step, layout)
        for key, want in core.obs.items():
            assert got[key].dtype == np.float32 and got[key].shape == want.shape, key
            np.testing.assert_array_equal(got[key], want, err_msg=f"{key} at step {steps}")
        n_tracked += int(core.obs["ao_mask"].sum())
        action = policy.act({k: v[None] for k, v in got.items()})[0]
        v, vmax = step.water_speed, core.cfg.world.max_steer_speed
        speed = min(max(v + float(action[0]), 0.0), vmax)
        a = core.action_from_cmd(speed, float(action[1]))
        # the env reaches the same steering speed and heading from the recovered action
        assert min(max(v + float(a[0]), 0.0), vmax) == speed
        assert a[1] == action[1]
        core.step(a)
        steps += 1
    assert n_tracked > 0, "the scene should exercise the obstacle tracker"


def test_diagnostics_round_trip() -> None:
    sts = [
        codecs.DiagStatus(
            "policy_node: input freshness", 1, "input stale", "/usv/policy_node", {"age_s": "0.9"}
        ),
        codecs.DiagStatus("policy_node: inference latency", 0, "ok", "/usv/policy_node", {"p99_ms": "1.2"}),
    ]
    msg = codecs.encode_diagnostics(123_456_789, sts)
    for m in both(msg, "diagnostic_msgs/msg/DiagnosticArray"):
        stamp, out = codecs.decode_diagnostics(m)
        assert stamp == 123_456_789 and out == sts
    with pytest.raises(CodecError, match="level 7"):
        codecs.encode_diagnostics(0, [codecs.DiagStatus("x", 7, "", "", {})])


def test_markers_round_trip_scene_usv_obstacles_and_flow() -> None:
    from marine_msgs_py.markers import FLOW_ARROW_SCALE, decode_markers, dynamic_markers, scene_markers

    from marineformer.sim.env import MarineNavEnv

    env = MarineNavEnv()
    obs, _ = env.reset(options={"episode": 4})
    for _ in range(5):
        obs, *_ = env.step(np.array([0.1, 0.05], np.float32))
    st = env.world_state()
    scene = scene_markers(st, 10**9)
    dyn = dynamic_markers(st, 10**9, obs["cf"], env.cfg.sensors.flow_extent, env.cfg.obstacles.dynamic_radius)
    for m in both(scene, "visualization_msgs/msg/MarkerArray"):
        d = decode_markers(m)
        so = sorted(d["static_obstacles"], key=lambda x: x["id"])
        np.testing.assert_allclose([x["position"][:2] for x in so], st["so_pos"])
        np.testing.assert_allclose([x["scale"][0] / 2 for x in so], st["so_radius"])
        np.testing.assert_allclose(d["goal"][0]["position"][:2], st["goal"])
    for m in both(dyn, "visualization_msgs/msg/MarkerArray"):
        d = decode_markers(m)
        usv = d["usv"][0]
        np.testing.assert_allclose(usv["position"][:2], st["usv_pos"])
        assert math.isclose(usv["yaw"], float(st["usv_theta"]), abs_tol=1e-9)
        np.testing.assert_allclose(d["dynamic_obstacles"][0]["points"][:, :2], st["ao_pos"])
        seg = d["flow"][0]["points"][:, :2].reshape(-1, 2, 2)
        world = (seg[:, 1] - seg[:, 0]) / FLOW_ARROW_SCALE
        c, s = math.cos(st["usv_theta"]), math.sin(st["usv_theta"])
        usv_axes = np.stack([c * world[:, 0] + s * world[:, 1], -s * world[:, 0] + c * world[:, 1]], 1)
        np.testing.assert_allclose(usv_axes.reshape(obs["cf"].shape), obs["cf"], atol=1e-5)


def test_map_markers_are_arrows_cylinders_and_line_strips_in_map_that_rclpy_reads() -> None:
    """Issue 52.6: the policy node's map topics (serialized by rosbags, published as bytes) read back with
    rclpy's deserializer and with rosbags: a DELETEALL first, then one marker per arrow, disc or track;
    arrows FLOW_ARROW_SCALE m per m/s and capped; non-finite rows left out."""
    from marine_msgs_py.markers import (
        FLOW_ARROW_SCALE,
        current_map_markers,
        decode_markers,
        forecast_markers,
        static_map_markers,
    )
    from rclpy.serialization import deserialize_message
    from visualization_msgs.msg import Marker, MarkerArray

    stamp = 12_250_000_000
    pts = np.array([[0.0, 0.0], [2.0, -2.0], [4.0, 0.0], [np.nan, 1.0]])
    cur = np.array([[1.0, 0.0], [0.0, -0.5], [10.0, 0.0], [1.0, 1.0]])
    centres, radii = np.array([[3.0, 4.0], [-1.0, 2.5], [np.inf, 0.0]]), np.array([0.3, 1.2, 0.3])
    fc = np.stack([np.stack([[k * 0.25, 1.0], [5.0, k * 0.5], [np.nan, 0.0]]) for k in range(61)])
    msgs = {
        "current_map": current_map_markers(stamp, pts, cur, trusted=True),
        "static_map": static_map_markers(stamp, centres, radii),
        "forecasts": forecast_markers(stamp, fc),
    }
    for ns, raw in msgs.items():
        assert isinstance(raw, bytes)
        for m in (
            deserialize_message(raw, MarkerArray),
            TS.deserialize_cdr(raw, "visualization_msgs/msg/MarkerArray"),
        ):
            assert m.markers[0].action == Marker.DELETEALL
            assert {k.header.frame_id for k in m.markers} == {topics.MAP_FRAME}
            assert {codecs.stamp_to_ns(k.header.stamp) for k in m.markers[1:]} == {stamp}
            d = decode_markers(m)[ns]
            if ns == "current_map":
                assert [x["type"] for x in d] == [Marker.ARROW] * 3
                seg = np.array([x["points"][:, :2] for x in d])
                np.testing.assert_allclose(seg[:, 0], pts[:3])
                np.testing.assert_allclose(seg[:2, 1] - seg[:2, 0], FLOW_ARROW_SCALE * cur[:2])
                np.testing.assert_allclose(seg[2, 1] - seg[2, 0], [2.0, 0.0])  # 4 m capped at 2 m
            elif ns == "static_map":
                assert [x["type"] for x in d] == [Marker.CYLINDER] * 2
                np.testing.assert_allclose([x["position"][:2] for x in d], centres[:2])
                np.testing.assert_allclose([x["scale"][0] / 2 for x in d], radii[:2])
            else:
                assert [x["type"] for x in d] == [Marker.LINE_STRIP] * 2
                np.testing.assert_allclose(
                    d[0]["points"][:, :2], fc[0:61:4, 0]
                )  # every 4th step, the 60th last
                np.testing.assert_allclose(d[1]["points"][-1, :2], fc[60, 1])
    empty = deserialize_message(forecast_markers(stamp, np.zeros((61, 0, 2))), MarkerArray)
    assert [k.action for k in empty.markers] == [Marker.DELETEALL]


@pytest.mark.parametrize("n_points", [0, 2, 16])
def test_map_markers_copied_with_numpy_are_rosbags_serialization_byte_for_byte(n_points: int) -> None:
    """The map topics' fast path (a two-marker array serialized once, copied, fields written in with
    numpy) gives the bytes rosbags gives for the whole array, for any count, namespace and stamp."""
    from marine_msgs_py.markers import _markers_cdr

    for n in (0, 1, 2, 3, 4, 7, 40):
        for ns in ("current_map", "static_map", "forecasts", "", "x"):
            stamp = int(RNG.integers(0, 2**60))
            rgba = tuple(float(c) for c in RNG.uniform(size=4))
            args = (RNG.normal(size=(n, 3)), RNG.uniform(size=(n, 3)), RNG.normal(size=(n, n_points, 3)))
            fast = _markers_cdr(stamp, ns, 4, rgba, *args)
            assert fast == _markers_cdr(stamp, ns, 4, rgba, *args, fast=False), (n, ns)


def test_node_namespace_follows_ros_namespace(monkeypatch) -> None:
    from marineformer.contract import topics

    monkeypatch.delenv("ROS_NAMESPACE", raising=False)
    assert topics.node_namespace() == "/usv"
    monkeypatch.setenv("ROS_NAMESPACE", "/boat2")
    assert topics.node_namespace() == "/boat2"


def _step_msgs(stamp: int) -> dict:
    so = np.zeros((11, 2), np.float32)
    so[:, 0] = 5.0
    return {
        topics.ODOM: codecs.encode_odom(stamp, [0.0, 0.0], 0.3, [0.5, 0.1]),
        topics.WATER_SPEED: codecs.encode_water_speed(stamp, 1.0),
        topics.SONAR: codecs.encode_sonar(stamp, so, 5.0, math.pi, 0.25),
        topics.OBSTACLES: codecs.encode_obstacles(stamp, np.zeros((0, 5), np.float32)),
        topics.FLOW: codecs.encode_flow(stamp, np.zeros((8, 8, 2), np.float32), 5.0),
    }


def test_a_restarted_simulators_goal_does_not_complete_the_old_simulators_last_step() -> None:
    """Issue 42.1: the old simulator's last step was handed out; the restarted one starts at a lower
    stamp and publishes start, goal, then its sensors. The goal must not complete the old step (which
    put the last handed-out stamp back above every step of the new episode), and the new steps go out."""
    asm = StepAssembler(LAYOUT)
    old, new = 90_000_000_000, 1_000_000_000
    asm.add("goal", codecs.encode_goal(old - 15_000_000_000, [10.0, 5.0]))
    for name, msg in _step_msgs(old).items():
        asm.add(name, msg)
    assert asm.pop_complete().stamp_ns == old
    asm.episode_start(new)
    asm.add("goal", codecs.encode_goal(new, [3.0, 4.0]))
    assert asm.pop_complete() is None  # the old step is not handed out again
    for name, msg in _step_msgs(new).items():
        asm.add(name, msg)
    step = asm.pop_complete()
    assert step is not None and step.stamp_ns == new and list(step.goal) == [3.0, 4.0]
    for name, msg in _step_msgs(new + 250_000_000).items():
        asm.add(name, msg)
    assert asm.pop_complete().stamp_ns == new + 250_000_000


def test_an_episodes_first_step_that_arrives_before_its_start_event_is_kept() -> None:
    asm = StepAssembler(LAYOUT)
    asm.add("goal", codecs.encode_goal(5_000_000_000, [10.0, 5.0]))
    for name, msg in _step_msgs(9_000_000_000).items():
        asm.add(name, msg)
    assert asm.pop_complete() is not None
    new = 1_000_000_000
    asm.add("goal", codecs.encode_goal(new, [3.0, 4.0]))
    for name, msg in _step_msgs(new).items():  # the new episode's first step, then its start event
        asm.add(name, msg)
    assert asm.pop_complete() is None
    asm.episode_start(new)
    step = asm.pop_complete()
    assert step is not None and step.stamp_ns == new and list(step.goal) == [3.0, 4.0]
    asm.episode_start(2 * new)  # an old goal is dropped: no step completes until the new goal comes
    for name, msg in _step_msgs(2 * new).items():
        asm.add(name, msg)
    assert asm.pop_complete() is None
