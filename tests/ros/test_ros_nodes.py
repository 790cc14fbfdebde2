"""Real nodes in separate processes: install layout, lock-step fidelity, safety, recording, bag-eval.

Every node runs from a colcon install built for this session (what ``ros2 run``
starts), in its own process group, with loopback-only discovery and this run's
ROS_DOMAIN_ID; each is stopped by signalling its group.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import ros_helpers as rh

EXECUTABLES = {
    "marine_msgs_py": [],
    "marine_sim": ["sim_node"],
    "marine_nav": ["policy_node", "trainer_node", "recorder_node", "bag_eval", "lifecycle_manager"],
}


def test_the_ros_build_prints_no_warning(ros_install: Path) -> None:
    """Issue 42.7: scripts/build_ros.sh (what scripts/setup.sh runs) builds without colcon's warning that the
    venv on AMENT_PREFIX_PATH holds no local_setup.* (the venv is no colcon prefix)."""
    out = rh.BUILD_OUTPUT.get(str(ros_install), "")
    assert "Finished <<<" in out or "built into" in out, out[-2000:]
    assert "WARNING" not in out, [ln for ln in out.splitlines() if "WARNING" in ln]


def test_install_has_what_ros2_run_needs(ros_install: Path, ros_env: dict[str, str]) -> None:
    for pkg, exes in EXECUTABLES.items():
        assert (ros_install / pkg / "share" / "ament_index" / "resource_index" / "packages" / pkg).is_file()
        assert (ros_install / pkg / "share" / pkg / "package.xml").is_file()
        for exe in exes:
            path = ros_install / pkg / "lib" / pkg / exe
            assert path.is_file() and path.stat().st_mode & 0o111, path
    # ament_index finds the packages and the venv's rclpy once install/setup.bash is sourced
    code = (
        "from ament_index_python.packages import get_package_prefix as g;"
        "print(g('marine_nav'), g('marine_sim'), g('rclpy'))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=ros_env, capture_output=True, text=True, check=True
    )
    nav, sim, rclpy_prefix = out.stdout.split()
    assert nav == str(ros_install / "marine_nav") and sim == str(ros_install / "marine_sim")
    assert Path(rclpy_prefix) == Path(sys.prefix)


def _run_episodes(
    ros_install: Path,
    ros_env: dict[str, str],
    tmp: Path,
    start: int,
    n: int,
    policy: str = "apf",
    shield: str = "",
    test_set: str = "test-2",
) -> tuple[Path, dict]:
    sys.path.insert(0, str(rh.REPO / "scripts"))
    import run_episodes

    bag = tmp / "bag"
    report = run_episodes.run(
        test_set, start, n, policy, bag, tmp / "logs", install=ros_install, timeout=180.0, shield=shield
    )
    return bag, report


# model:=mpc alone: slow since issue 54 (the shield's case, which plans with the MPC too, stays)
@pytest.mark.parametrize(
    ("policy", "shield"), [pytest.param("mpc", "", marks=pytest.mark.slow), ("apf", "mpc")]
)
def test_lockstep_mpc_and_shield_reproduce_marineformer_eval(
    ros_install: Path, domain_id: int, tmp_path: Path, policy: str, shield: str
) -> None:
    """model:=mpc and shield:=mpc in the lock-step orchestration: the same outcomes as marineformer eval."""
    import run_episodes

    env = rh.node_env(ros_install, domain_id)
    # val-1 episodes 4-5: obstacles come near, so the shield checks (and the MPC plans around them)
    _, report = _run_episodes(
        ros_install, env, tmp_path, start=4, n=2, policy=policy, shield=shield, test_set="val-1"
    )
    assert report["errors"] == []
    want, got = run_episodes.check_against_eval(report, "val-1", 4, 2, policy, shield)
    assert got == want and len(got) == 2


@pytest.mark.parametrize(
    ("policy", "shield", "precision"),
    [
        ("default", "", "float32"),
        pytest.param("models/mf-dagger5", "mpc", "float32", marks=pytest.mark.slow),  # slow: issue 54
        pytest.param("default", "", "float64", marks=pytest.mark.slow),
    ],
    ids=["default-traced", "default-shield", "default-float64"],
)
def test_run_episodes_check_holds_for_a_learned_policy(
    ros_install: Path, domain_id: int, tmp_path: Path, policy: str, shield: str, precision: str
) -> None:
    """Issue 42.2: --check compares like with like (the node's forward, precision and shield, batch 1,
    one thread): test-2 episodes 0-1 of the default student, where the traced node and an eager eval
    on every core used to end episode 1 two steps apart. In float64 the node's episodes are also
    marineformer eval --precision float64's (the same on any CPU)."""
    import run_episodes

    from marineformer.evaluation.episodes import evaluate

    bag, logs = tmp_path / "bag", tmp_path / "logs"
    report = run_episodes.run(
        "test-2",
        0,
        2,
        policy,
        bag,
        logs,
        install=ros_install,
        timeout=300.0,
        shield=shield,
        precision=precision,
    )
    assert report["errors"] == []
    want, got = run_episodes.check_against_eval(report, "test-2", 0, 2, policy, shield, precision)
    assert got == want and len(got) == 2
    if precision == "float64":
        ref = evaluate("mf-dagger", "test-2", episodes=2, precision="float64", num_envs=1)["episodes"]
        assert got == [(e["index"], e["outcome"], e["steps"]) for e in ref]


def test_run_episodes_writes_its_bag_outside_the_repository_and_says_where(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    """Issue 55.6: without --bag, scripts/run_episodes.py records into a new folder of the temporary
    directory (it used to write bags/run-<time> into the repository) and prints where, first thing."""
    import tempfile

    import run_episodes

    calls: list[Path] = []

    def fake_run(test_set, start, episodes, policy, bag, logs, *a, **k):  # noqa: ANN001, ANN002, ANN003
        calls.append(bag)
        bag.parent.mkdir(parents=True, exist_ok=True)  # as the real run makes it
        summary = {"success_rate": 1.0, "collision_rate": 0.0, "timeout_rate": 0.0, "path_length": 1.0}
        return {"episodes": [], "summary": summary, "errors": []}

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    monkeypatch.setattr(run_episodes, "run", fake_run)
    monkeypatch.setattr(run_episodes, "plot_bag", lambda bag, png, policy=None: png)
    assert run_episodes.main(["--episodes", "1", "--policy", "apf"]) == 0
    (bag,) = calls
    assert bag.is_relative_to(tmp_path) and not bag.resolve().is_relative_to(rh.REPO), bag
    out = capsys.readouterr().out
    assert out.startswith(f"recording to {bag}") and f"bag {bag}" in out
    assert (bag.parent / f"{bag.name}.json").is_file()  # the report beside it, not in the repository


@pytest.fixture(scope="module")
def lockstep_run(ros_install: Path, domain_id: int, tmp_path_factory: pytest.TempPathFactory):
    import os

    os.environ["ROS_DOMAIN_ID"] = str(domain_id)
    tmp = tmp_path_factory.mktemp("lockstep")
    env = rh.node_env(ros_install, domain_id)
    return _run_episodes(ros_install, env, tmp, start=0, n=3)


def test_lockstep_reproduces_marineformer_eval(lockstep_run) -> None:
    from marineformer.evaluation.episodes import evaluate

    _, report = lockstep_run
    assert report["errors"] == []
    ref = evaluate("apf", "test-2", episodes=3, start=0, num_envs=3)
    want = [(e["index"], e["outcome"], e["steps"], e["path_length"]) for e in ref["episodes"]]
    got = [(e["index"], e["outcome"], e["steps"], e["path_length"]) for e in report["episodes"]]
    assert got == want
    assert report["summary"]["success_rate"] == ref["summary"]["success_rate"]


def test_bag_readable_by_rosbags_and_mcap_ros2(lockstep_run) -> None:
    from mcap_ros2.reader import read_ros2_messages
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    bag, _ = lockstep_run
    ts = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics["/usv/odom"] == "nav_msgs/msg/Odometry"
        assert {
            "/clock",
            "/usv/sonar",
            "/usv/obstacles",
            "/usv/flow",
            "/usv/cmd",
            "/usv/episode",
            "/usv/goal",
            "/usv/water_speed",
        } <= set(topics)
        conns = [c for c in reader.connections if c.topic == "/usv/sonar"]
        _, _, raw = next(reader.messages(connections=conns))
        scan = ts.deserialize_cdr(raw, "sensor_msgs/msg/LaserScan")
        assert len(scan.ranges) == 11 and scan.range_max == 5.0
    mcap_file = next(bag.glob("*.mcap"))
    n_odom, events, odom_stamps, clock_stamps = 0, [], set(), set()
    for m in read_ros2_messages(str(mcap_file), topics=["/usv/odom", "/usv/episode", "/clock"]):
        if m.channel.topic == "/usv/odom":
            n_odom += 1
            assert m.ros_msg.child_frame_id == "base_link"
            odom_stamps.add((m.ros_msg.header.stamp.sec, m.ros_msg.header.stamp.nanosec))
        elif m.channel.topic == "/clock":
            clock_stamps.add((m.ros_msg.clock.sec, m.ros_msg.clock.nanosec))
        else:
            events.append(json.loads(m.ros_msg.data)["event"])
    assert n_odom > 10 and events.count("end") == 3
    # the recording has the clock of every step, the first ones included
    assert sorted(odom_stamps - clock_stamps) == []


def test_bag_eval_cli_and_replay(
    lockstep_run, ros_install: Path, ros_env: dict[str, str], tmp_path: Path
) -> None:
    bag, report = lockstep_run
    out = tmp_path / "eval.json"
    res = subprocess.run(
        [
            str(ros_install / "marine_nav" / "lib" / "marine_nav" / "bag_eval"),
            str(bag),
            "--policy",
            "apf",
            "--out",
            str(out),
        ],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    data = json.loads(out.read_text())
    assert [e["outcome"] for e in data["episodes"]] == [e["outcome"] for e in report["episodes"]]
    assert data["replay"]["summary"]["identical_fraction"] == 1.0


def test_truncated_bag_gives_error_and_complete_episodes(lockstep_run, tmp_path: Path) -> None:
    from marineformer.evaluation.bag_eval import evaluate_bag, main

    bag, report = lockstep_run
    data = next(bag.glob("*.mcap")).read_bytes()
    for cut in (0.6, 0.97):
        trunc = tmp_path / f"cut{cut}.mcap"
        trunc.write_bytes(data[: int(len(data) * cut)])
        r = evaluate_bag(trunc)
        assert r["warnings"] and r["errors"] == [] and not r["complete"]
        n = len(r["episodes"])
        assert r["episodes"] == report["episodes"][:n]
        # a recovery is exit 0 (1: no complete episode in it), the partial episode named
        assert main([str(trunc)]) == (0 if n else 1)
        assert r["partial_episodes"] == ([n] if n < 3 else [])
    foreign = tmp_path / "foreign.mcap"
    foreign.write_bytes(b"not a bag at all")
    assert main([str(foreign)]) == 2


def test_a_foreign_bag_gets_its_error_and_no_empty_summary(tmp_path: Path, capsys) -> None:
    """A valid MCAP bag of another project: the error alone, not "0 complete episodes: SR 0.0 %" first."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from marineformer.evaluation.bag_eval import main

    ts = get_typestore(Stores.ROS2_JAZZY)
    bag = tmp_path / "chatter"
    with Writer(bag, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/chatter", "std_msgs/msg/String", typestore=ts)
        msg = ts.types["std_msgs/msg/String"](data="hello")
        w.write(conn, 1, ts.serialize_cdr(msg, "std_msgs/msg/String"))
    assert main([str(bag)]) == 2  # bad input: not a marine_nav recording
    out, err = capsys.readouterr()
    assert "complete episode" not in out + err and "SR" not in out
    assert "no MarineFormer episode topic" in err
    assert all(line.startswith("bag_eval: ") for line in err.strip().splitlines())  # one program name


@pytest.mark.parametrize("cut", ["after-header", "inside-the-chunk"])
def test_a_bag_cut_before_its_first_message_is_called_truncated(tmp_path: Path, capsys, cut: str) -> None:
    """Issue 55.4: a recorder's bag cut after its header (killed before its first flush), and a
    bag-reindex output (one chunk) cut inside that chunk, hold no complete message: bag-eval and
    bag-reindex say the file is truncated at byte N of M and nothing could be read (bag-eval used to
    call it foreign: "not a marine_nav recording (found no topics)")."""
    import struct

    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from marineformer.contract.bags import BagError, reindex_bag
    from marineformer.evaluation.bag_eval import main

    ts = get_typestore(Stores.ROS2_JAZZY)
    whole = tmp_path / "whole"
    with Writer(whole, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/usv/episode", "std_msgs/msg/String", typestore=ts)
        for t, ev in enumerate(({"event": "start", "episode": 0, "stamp_ns": 1_000_000_000},
                                {"event": "end", "episode": 0, "outcome": "success", "steps": 1,
                                 "stamp_ns": 1_250_000_000})):  # fmt: skip
            msg = ts.types["std_msgs/msg/String"](data=json.dumps(ev))
            w.write(conn, t + 1, ts.serialize_cdr(msg, "std_msgs/msg/String"))
    data = (whole / "whole.mcap").read_bytes()
    header_end = 8 + 9 + struct.unpack_from("<Q", data, 9)[0]  # magic, then the header record
    assert data[header_end] == 0x06  # the one chunk follows the header
    chunk_len = 9 + struct.unpack_from("<Q", data, header_end + 1)[0]
    size = header_end if cut == "after-header" else header_end + chunk_len // 2
    bag = tmp_path / "cut"
    bag.mkdir()
    (bag / "cut.mcap").write_bytes(data[:size])
    assert main([str(bag)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bag_eval: error: "), err
    assert f"truncated at byte {header_end:,} of {size:,}" in err[0] and "nothing could be read" in err[0]
    assert "not a marine_nav recording" not in err[0]
    with pytest.raises(BagError, match=f"truncated at byte {header_end:,} of {size:,}"):
        reindex_bag(bag)


def _wait_topic(node, executor, pred, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
        if pred():
            return True
    return False


def _query(node, ex, client, request, timeout: float = 20.0):
    """A service's answer to a query, sent again while a reply is lost (marine_msgs_py.runtime.call_service)."""
    from marine_msgs_py.runtime import call_service

    res = call_service(client, request, lambda fut, s: _wait_topic(node, ex, fut.done, s), timeout)
    assert res is not None, f"{client.srv_name} did not answer within {timeout:g} s"
    return res


@contextmanager
def _probe(ros_env: dict[str, str]):
    """A probe node in its own context on the nodes' domain: yields (node, executor)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(ros_env["ROS_DOMAIN_ID"]))
    node = rclpy.create_node("probe", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    try:
        yield node, ex
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


@contextmanager
def _policy_probe(
    ros_install: Path,
    ros_env: dict[str, str],
    tmp_path: Path,
    params: dict,
    wait: float = 20.0,
    goal: bool = True,
):
    """A policy_node with ``params`` and a probe node: yields (probe, executor, cmds, diags, sensor and
    goal publishers, the node's process) once the node subscribes to every input topic, with a goal
    published unless ``goal`` is false."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import TwistStamped

    from marine_msgs_py import qos
    from marineformer.contract import codecs
    from marineformer.contract.topics import topic

    proc = rh.start_node(
        ros_install, "marine_nav", "policy_node", ros_env, params, log=tmp_path / "policy.log"
    )
    try:
        with _probe(ros_env) as (node, ex):
            cmds: list = []
            diags: list = []
            node.create_subscription(TwistStamped, topic("cmd"), cmds.append, qos.CMD_QOS)
            node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, qos.DIAGNOSTICS_QOS)
            pubs = {
                name: node.create_publisher(type(msg), topic(name), qos.LOCKSTEP_SENSOR_QOS)
                for name, msg in _sensor_msgs(1).items()
            }
            goal_pub = node.create_publisher(
                type(codecs.encode_goal(0, [0, 0])), topic("goal"), qos.LATCHED_QOS
            )
            everyone = [*pubs.values(), goal_pub]
            assert _wait_topic(node, ex, lambda: all(p.get_subscription_count() for p in everyone), wait)
            if goal:
                goal_pub.publish(codecs.encode_goal(0, [10.0, 5.0]))
            pubs["goal"] = goal_pub
            yield node, ex, cmds, diags, pubs, proc
    finally:
        assert rh.stop(proc) in (0, -2, 130), (tmp_path / "policy.log").read_text()[-2000:]


def test_policy_node_rejects_malformed_input_and_goes_safe_when_stale(
    ros_install: Path, ros_env: dict[str, str], tmp_path: Path
) -> None:
    from marineformer.contract import codecs

    with _policy_probe(ros_install, ros_env, tmp_path, {"model": "apf", "lock_step": True}) as (
        node, ex, cmds, diags, pubs, proc,
    ):  # fmt: skip
        # a malformed flow cloud (4 x 4) and a NaN sonar are rejected with a diagnostic
        bad = _sensor_msgs(2)
        bad["flow"] = codecs.encode_flow(2, np.zeros((4, 4, 2), np.float32), 5.0)
        for name, msg in bad.items():
            pubs[name].publish(msg)
        nan_scan = _sensor_msgs(3)["sonar"]
        nan_scan.ranges = [math.nan] * 11
        pubs["sonar"].publish(nan_scan)

        def rejected(text: str) -> bool:
            return any(st.level == b"\x02" and text in st.message for d in diags for st in d.status)

        assert _wait_topic(node, ex, lambda: rejected("flow") and rejected("sonar"), 10.0)
        assert proc.poll() is None, "the node must survive malformed input"
        # a complete, valid step gets a command with its stamp
        for name, msg in _sensor_msgs(5).items():
            pubs[name].publish(msg)
        assert _wait_topic(node, ex, lambda: any(codecs.stamp_to_ns(c.header.stamp) == 5 for c in cmds), 10.0)
        speed = next(c for c in cmds if codecs.stamp_to_ns(c.header.stamp) == 5).twist.linear.x
        # valid input again: the periodic "input" status returns to OK, the count of rejections stays
        n_diag = len(diags)

        def input_ok() -> bool:
            return any(
                st.name == "policy_node: input"
                and st.level == b"\x00"
                and {kv.key: kv.value for kv in st.values}.get("rejected_total") == "2"
                for d in diags[n_diag:]
                for st in d.status
            )

        assert _wait_topic(node, ex, input_ok, 5.0)
        # then silence: safe commands (no turning, slowing down) and a WARN diagnostic
        n0 = len(cmds)

        def stale() -> bool:
            return any(st.level == b"\x01" and "stale" in st.message for d in diags for st in d.status)

        assert _wait_topic(node, ex, lambda: stale() and len(cmds) >= n0 + 2, 10.0)
        safe = cmds[n0:]
        assert all(c.twist.angular.z == 0.0 for c in safe)
        assert safe[-1].twist.linear.x < speed or speed == 0.0
        assert proc.poll() is None


def test_policy_node_shield_reports_its_activity_in_diagnostics(
    ros_install: Path, ros_env: dict[str, str], tmp_path: Path
) -> None:
    from marineformer.contract import codecs

    params = {"model": "apf", "shield": "mpc", "lock_step": True, "diagnostics_period": 0.2}
    with _policy_probe(ros_install, ros_env, tmp_path, params, wait=60.0) as (node, ex, cmds, diags, pubs, _):
        for name, msg in _sensor_msgs(5).items():  # a tracked obstacle 1.6 m away: the shield checks
            pubs[name].publish(msg)
        # the first plan may compile the planner's kernels (numba's cache is cold on a fresh clone)
        assert _wait_topic(node, ex, lambda: any(codecs.stamp_to_ns(c.header.stamp) == 5 for c in cmds), 90.0)

        def shield_status() -> dict | None:
            for d in reversed(diags):
                for st in d.status:
                    if st.name == "policy_node: shield":
                        return {kv.key: kv.value for kv in st.values}
            return None

        assert _wait_topic(node, ex, lambda: (shield_status() or {}).get("checked_steps") == "1", 10.0)
        got = shield_status()
        assert got is not None and got["replaced_steps"] in ("0", "1") and float(got["shield_p99_ms"]) >= 0
        assert any("+ shield mpc" in st.message for d in diags for st in d.status)


def test_policy_node_goes_safe_with_sim_time_when_the_clock_stops(
    ros_install: Path, ros_env: dict[str, str], tmp_path: Path
) -> None:
    """use_sim_time:=true and no /clock after one step: the watchdog still fires (a steady clock), and
    the safe commands and diagnostics carry the sensors' clock, like every command."""
    from marineformer.contract import codecs

    params = {"model": "apf", "lock_step": True, "use_sim_time": True, "diagnostics_period": 0.5}
    with _policy_probe(ros_install, ros_env, tmp_path, params) as (node, ex, cmds, diags, pubs, proc):
        stamp = 7_000_000_000  # 7 s of simulated time
        for name, msg in _sensor_msgs(stamp).items():
            pubs[name].publish(msg)
        assert _wait_topic(
            node, ex, lambda: any(codecs.stamp_to_ns(c.header.stamp) == stamp for c in cmds), 10.0
        )
        n0 = len(cmds)
        assert _wait_topic(node, ex, lambda: len(cmds) >= n0 + 3, 10.0), "no safe command on a frozen /clock"
        safe = [codecs.stamp_to_ns(c.header.stamp) for c in cmds[n0:]]
        assert all(stamp < t < stamp + 60_000_000_000 for t in safe), (
            safe
        )  # the sensors' clock, not wall time
        assert safe == sorted(safe)
        assert _wait_topic(node, ex, lambda: len(diags) > 0, 5.0)
        d_stamps = [codecs.stamp_to_ns(d.header.stamp) for d in diags]
        assert all(t < stamp + 60_000_000_000 for t in d_stamps), d_stamps
        assert proc.poll() is None


def test_policy_node_model_reports_what_it_resolved(
    ros_install: Path, ros_env: dict[str, str], tmp_path: Path
) -> None:
    """model:=mf-ppo is the shipped MF-PPO (never an untrained network), and the parameter says so."""
    from rcl_interfaces.srv import GetParameters

    with _policy_probe(ros_install, ros_env, tmp_path, {"model": "mf-ppo", "lock_step": True}) as (
        node, ex, *_,
    ):  # fmt: skip
        cli = node.create_client(GetParameters, "/usv/policy_node/get_parameters")
        assert cli.wait_for_service(timeout_sec=10.0)
        res = _query(node, ex, cli, GetParameters.Request(names=["model"]))
        assert res.values[0].string_value == "models/mf-ppo"
        assert "checkpoint models/mf-ppo (traced)" in (tmp_path / "policy.log").read_text()  # its forward
        # what `ros2 param describe` shows: a description for each, read-only start-up ones, ranges
        from rcl_interfaces.srv import DescribeParameters, ListParameters

        lst = node.create_client(ListParameters, "/usv/policy_node/list_parameters")
        desc = node.create_client(DescribeParameters, "/usv/policy_node/describe_parameters")
        assert lst.wait_for_service(timeout_sec=10.0) and desc.wait_for_service(timeout_sec=10.0)
        names = [n for n in _query(node, ex, lst, ListParameters.Request()).result.names if n != "use_sim_time"]
        got = {d.name: d for d in _query(node, ex, desc, DescribeParameters.Request(names=names)).descriptors}
        want = {"model", "shield", "test_set", "control_rate", "stale_periods", "threads", "traced"}
        assert want <= set(got)
        assert got["traced"].read_only
        assert all(d.description for d in got.values()), [n for n, d in got.items() if not d.description]
        assert (
            got["test_set"].read_only and got["control_rate"].read_only and not got["stale_periods"].read_only
        )
        assert got["control_rate"].floating_point_range[0].from_value > 0
        assert got["threads"].integer_range[0].from_value == 1
        assert "fixed after start-up" in got["model"].additional_constraints  # issue 42.7


@pytest.mark.parametrize(("pkg", "exe"), [("marine_nav", "policy_node"), ("marine_sim", "sim_node")])
def test_a_nodes_help_prints_its_parameters_and_exits(
    ros_install: Path, ros_env: dict[str, str], pkg, exe
) -> None:
    """Issue 42.7: EXE --help prints every parameter (its params file's lines) and exits 0, starting no node."""
    import yaml

    out = subprocess.run(
        [str(ros_install / pkg / "lib" / pkg / exe), "--help"],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    params = yaml.safe_load((rh.REPO / pkg / "config" / f"{exe}.yaml").read_text())[f"/**/{exe}"][
        "ros__parameters"
    ]
    for name in params:
        assert f"\n  {name}: " in out.stdout, name
    assert f"ros2 run {pkg} {exe}" in out.stdout and "[INFO]" not in out.stdout + out.stderr


@pytest.mark.parametrize(
    ("pkg", "exe", "params", "says"),
    [
        ("marine_nav", "policy_node", {"model": "/nonexistent"}, "no policy directory"),
        ("marine_nav", "policy_node", {"model": "mlp-ppo"}, "no shipped policy"),
        ("marine_nav", "policy_node", {"control_rate": -1.0}, "control_rate out of range"),
        ("marine_nav", "policy_node", {"test_set": "bogus"}, "unknown test set"),
        (
            "marine_nav",
            "policy_node",
            {"model": "mpc", "mpc_params": "flow=map"},
            "'flow' is no MPCParams field",
        ),
        ("marine_nav", "policy_node", {"map_rate": 0.0}, "map_rate out of range"),
        ("marine_nav", "recorder_node", {"output": str(rh.REPO / "bags" / "demo")}, "exists already"),
        ("marine_nav", "trainer_node", {"mode": "bogus"}, "mode must be"),
        ("marine_sim", "sim_node", {"test_set": "bogus"}, "test_set must be one of"),
    ],
)
def test_a_node_with_bad_start_up_parameters_ends_with_one_line(
    ros_install: Path, ros_env: dict[str, str], tmp_path: Path, pkg: str, exe: str, params: dict, says: str
) -> None:
    cmd = [str(ros_install / pkg / "lib" / pkg / exe), "--ros-args"]
    for k, v in params.items():
        cmd += ["-p", f"{k}:={v}"]
    out = subprocess.run(cmd, env=ros_env, capture_output=True, text=True, timeout=120)
    lines = [ln for ln in (out.stdout + out.stderr).splitlines() if ln.strip()]
    assert out.returncode == 2, out
    assert len(lines) == 1 and lines[0].startswith(f"{exe}: ") and says in lines[0], lines
    assert "Traceback" not in out.stderr


def test_policy_node_answers_a_restarted_simulator(
    ros_install: Path, ros_env: dict[str, str], tmp_path: Path
) -> None:
    """A simulator restarted mid-run starts its clock afresh: after its episode start the policy answers
    steps stamped below the last one it acted on (it used to skip them as stale)."""
    from marine_msgs_py import qos
    from marineformer.contract import codecs
    from marineformer.contract.topics import topic

    with _policy_probe(ros_install, ros_env, tmp_path, {"model": "apf", "lock_step": True}) as (
        node, ex, cmds, _, pubs, _,
    ):  # fmt: skip
        ep = node.create_publisher(
            type(codecs.encode_episode({"event": "start"})), topic("episode"), qos.LATCHED_QOS
        )

        def answered(stamp: int) -> bool:
            return any(codecs.stamp_to_ns(c.header.stamp) == stamp for c in cmds)

        late = 90_000_000_000  # as a simulator publishes an episode: start, goal, then the sensors
        ep.publish(codecs.encode_episode({"event": "start", "episode": 3, "stamp_ns": late}))
        pubs["goal"].publish(codecs.encode_goal(late, [10.0, 5.0]))
        for name, msg in _sensor_msgs(late).items():
            pubs[name].publish(msg)
        assert _wait_topic(node, ex, lambda: answered(late), 10.0)
        early = 1_000_000_000  # the restarted simulator's first step
        ep.publish(codecs.encode_episode({"event": "start", "episode": 4, "stamp_ns": early}))
        _wait_topic(node, ex, lambda: False, 0.5)  # the event first, as a simulator publishes it
        pubs["goal"].publish(codecs.encode_goal(early, [10.0, 5.0]))
        for name, msg in _sensor_msgs(early).items():
            pubs[name].publish(msg)
        assert _wait_topic(node, ex, lambda: answered(early), 10.0)


# free-running: slow since issue 54 (about 40 s: two simulators in real time); lock-step stays
@pytest.mark.parametrize(
    "lock_step", [True, pytest.param(False, marks=pytest.mark.slow)], ids=["lock-step", "free-running"]
)
def test_a_restarted_simulator_is_driven_from_its_first_step(
    ros_install: Path, ros_env: dict[str, str], tmp_path: Path, lock_step: bool
) -> None:
    """Issue 42.1: with policy_node left running, a simulator started a second time is driven at once.
    Lock-step: its episode ends exactly as the first simulator's did and as marineformer eval's.
    Free-running: its steps are driven by the policy's command for each step (the bug gave safe
    commands for the whole episode); a step whose command came after the tick holds the previous one,
    so the episode ends as eval's exactly when every step had its own command, and otherwise with eval's
    outcome and at least 90 % of its steps on their own command (the timing of a busy machine is not
    the test's to fix)."""
    import re

    from marineformer.evaluation.episodes import evaluate

    k = 1  # val-1 episode 1: apf reaches the goal in a few dozen steps
    ref = evaluate("apf", "val-1", episodes=1, start=k, num_envs=1)["episodes"][0]
    policy = rh.start_node(
        ros_install, "marine_nav", "policy_node", ros_env, {"model": "apf", "lock_step": lock_step},
        log=tmp_path / "policy.log",
    )  # fmt: skip
    ends = []
    try:
        for run in range(2):
            params: dict[str, object] = {
                "test_set": "val-1", "episode_start": k, "episode_count": 1, "lock_step": lock_step,
                "shutdown_when_done": True, "wait_for_subscribers": 1, "marker_period": 0,
            }  # fmt: skip
            if not lock_step:
                params["rate"] = (
                    10.0  # 100 ms a step: time enough for the node's command, on a busy machine too
                )
            log = tmp_path / f"sim-{run}.log"
            sim = rh.start_node(ros_install, "marine_sim", "sim_node", ros_env, params, log=log)
            try:
                assert sim.wait(120) == 0, log.read_text()[-2000:]
            finally:
                rh.stop(sim)
            text = log.read_text()
            assert "no command for step" not in text, text[-2000:]
            m = re.search(
                r"episode (\d+): (\w+) after (\d+) steps, .*, (\d+) on their own step's command", text
            )
            assert m is not None, text[-2000:]
            ends.append((int(m.group(1)), m.group(2), int(m.group(3)), int(m.group(4))))
    finally:
        rh.stop(policy)
    for episode, outcome, steps, own in ends:
        assert (episode, outcome) == (k, ref["outcome"]), ends
        if lock_step or own == steps:
            assert (steps, own) == (ref["steps"], ref["steps"]), ends
        else:  # a few late commands on a busy machine; the bug drove none of the steps. One held
            # command can move the rest of the path (110 steps against eval's 152 in a fresh-clone
            # run), so then only the outcome is eval's, not the length
            assert own >= 0.9 * steps, ends


@pytest.mark.slow  # issue 54: the two boats' namespaces stay in the default tier
def test_two_boats_under_use_sim_time_see_one_clock(
    ros_install: Path, ros_env: dict[str, str], tmp_path: Path
) -> None:
    """Issue 42.3: two boats' simulators in one domain, the second with publish_clock:=false: /clock has
    one publisher, and a use_sim_time node's time never runs backwards across both boats' episodes."""
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock

    from marine_msgs_py import qos

    sims = []
    try:
        for ns, clock in (("/usv1", True), ("/usv2", False)):
            params = {"test_set": "val-1", "rate": 80.0, "wait_for_subscribers": 0, "marker_period": 0,
                      "episode_count": 3, "publish_clock": clock}  # fmt: skip
            sims.append(
                rh.start_node(ros_install, "marine_sim", "sim_node", ros_env, params,
                              log=tmp_path / f"sim{ns[-1]}.log", args=["--ros-args", "-r", f"__ns:={ns}"])
            )  # fmt: skip
        with _probe(ros_env) as (node, ex):
            node.set_parameters([Parameter("use_sim_time", Parameter.Type.BOOL, True)])
            stamps: list[int] = []
            node.create_subscription(
                Clock, "/clock", lambda m: stamps.append(m.clock.sec * 10**9 + m.clock.nanosec), qos.CLOCK_QOS
            )
            seen: list[int] = []
            t_end = time.monotonic() + 8.0
            while time.monotonic() < t_end:
                ex.spin_once(timeout_sec=0.01)
                seen.append(node.get_clock().now().nanoseconds)
            assert node.count_publishers("/clock") == 1
    finally:
        for p in sims:
            rh.stop(p)
    assert len(stamps) > 100
    assert all(b >= a for a, b in zip(stamps, stamps[1:], strict=False)), "a /clock jump back"
    assert all(b >= a for a, b in zip(seen, seen[1:], strict=False)), "sim time ran backwards"


def test_a_goal_that_arrives_after_its_steps_sensors_completes_the_step(
    ros_install: Path, ros_env: dict[str, str], tmp_path: Path
) -> None:
    """Discovery may deliver the latched goal after a step's sensors: the node acts on that step then
    (it used to wait for the next step, which a lock-step simulator never sends)."""
    from marineformer.contract import codecs

    with _policy_probe(ros_install, ros_env, tmp_path, {"model": "apf", "lock_step": True}, goal=False) as (
        node,
        ex,
        cmds,
        _,
        pubs,
        _,
    ):
        stamp = 2_000_000_000

        def answered() -> bool:
            return any(codecs.stamp_to_ns(c.header.stamp) == stamp for c in cmds)

        for name, msg in _sensor_msgs(stamp).items():
            pubs[name].publish(msg)
        assert not _wait_topic(node, ex, answered, 1.0)  # no goal: nothing to steer for
        pubs["goal"].publish(codecs.encode_goal(0, [10.0, 5.0]))
        assert _wait_topic(node, ex, answered, 10.0)


def _sensor_msgs(stamp: int) -> dict:
    from marineformer.contract import codecs

    so = np.zeros((11, 2), np.float32)
    so[:, 0] = 5.0
    return {
        "odom": codecs.encode_odom(stamp, [0.0, 0.0], 0.3, [0.5, 0.1]),
        "water_speed": codecs.encode_water_speed(stamp, 1.0),
        "sonar": codecs.encode_sonar(stamp, so, 5.0, math.pi, 0.25),
        "obstacles": codecs.encode_obstacles(stamp, np.array([[2.0, 1.0, 0.1, 0.0, 0.3]], np.float32)),
        "flow": codecs.encode_flow(stamp, np.zeros((8, 8, 2), np.float32), 5.0),
    }


def test_recorder_closes_bag_on_sigterm(ros_install: Path, ros_env: dict[str, str], tmp_path: Path) -> None:
    import signal

    from rosbags.rosbag2 import Reader

    bag = tmp_path / "free"
    rec = rh.start_node(
        ros_install, "marine_nav", "recorder_node", ros_env, {"output": bag}, log=tmp_path / "rec.log"
    )
    sim = rh.start_node(
        ros_install,
        "marine_sim",
        "sim_node",
        ros_env,
        {"episode_count": 1, "rate": 40.0, "marker_period": 8, "wait_for_subscribers": 0},
        log=tmp_path / "sim.log",
    )
    try:
        # wait for the simulator to be up (imports and compiled kernels load slowly on a busy
        # machine), then let it publish for a while at 40 Hz
        log = tmp_path / "sim.log"
        assert rh.wait_for(lambda: log.exists() and b"sim_node:" in log.read_bytes(), 60.0), log.read_text()
        time.sleep(5.0)
    finally:
        rh.stop(sim)
        import os

        os.killpg(rec.pid, signal.SIGTERM)
        rec.wait(15)
    assert (bag / "metadata.yaml").is_file(), (tmp_path / "rec.log").read_text()[-2000:]
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts["/usv/odom"] > 5 and counts["/clock"] > 5 and counts["/usv/markers"] >= 1


@pytest.mark.slow  # issue 54: the recorder's clean close on SIGTERM stays in the default tier
def test_recorder_killed_outright_loses_at_most_a_second(
    ros_install: Path, ros_env: dict[str, str], tmp_path: Path
) -> None:
    """SIGKILL the recorder (no close, no metadata.yaml): bag-eval still recovers every episode that
    ended more than a second before the kill, as marineformer eval plays them."""
    import os
    import signal

    from marineformer.evaluation.bag_eval import evaluate_bag
    from marineformer.evaluation.episodes import evaluate

    bag = tmp_path / "killed"
    rec = rh.start_node(
        ros_install, "marine_nav", "recorder_node", ros_env, {"output": bag, "lock_step": True},
        log=tmp_path / "rec.log",
    )  # fmt: skip
    pol = rh.start_node(
        ros_install, "marine_nav", "policy_node", ros_env, {"model": "apf", "lock_step": True},
        log=tmp_path / "policy.log",
    )  # fmt: skip
    sim_params = {
        "episode_count": 4, "lock_step": True, "wait_for_subscribers": 2, "shutdown_when_done": True,
        "step_timeout": 2.0,
    }  # fmt: skip
    sim = rh.start_node(ros_install, "marine_sim", "sim_node", ros_env, sim_params, log=tmp_path / "sim.log")
    try:
        assert sim.wait(180) == 0, (tmp_path / "sim.log").read_text()[-2000:]
        time.sleep(1.5)  # every episode ended more than a second ago
        os.killpg(rec.pid, signal.SIGKILL)
        rec.wait(10)
    finally:
        rh.stop(pol)
        if rec.poll() is None:
            rh.stop(rec)
    assert not (bag / "metadata.yaml").exists()  # it really was not closed
    report = evaluate_bag(bag)
    assert report["errors"] == [] and "metadata.yaml" in report["warnings"][0] and not report["complete"]
    ref = evaluate("apf", "test-2", episodes=4, start=0, num_envs=1)
    want = [(e["index"], e["outcome"], e["steps"]) for e in ref["episodes"]]
    assert [(e["index"], e["outcome"], e["steps"]) for e in report["episodes"]] == want
    # issue 42.4: a recovery is a warning and exit 0; bag-reindex makes the bag readable by rosbags and mcap
    from rosbags.rosbag2 import Reader

    from marineformer.contract.bags import reindex_bag
    from marineformer.evaluation.bag_eval import main

    assert main([str(bag)]) == 0
    with pytest.raises(Exception):  # noqa: B017, PT011 - rosbags cannot read it as it is
        with Reader(bag) as reader:
            list(reader.messages())
    done = reindex_bag(bag)
    assert done["reindexed"] and Path(done["original"]).is_file() and (bag / "metadata.yaml").is_file()
    with Reader(bag) as reader:
        assert reader.message_count == done["messages"] > 0
    from mcap.reader import make_reader

    mcap_file = next(bag.glob("*.mcap"))
    with open(mcap_file, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count == done["messages"]
    again = evaluate_bag(bag)
    assert again["warnings"] == [] and again["complete"]
    assert [(e["index"], e["outcome"], e["steps"]) for e in again["episodes"]] == want
    assert reindex_bag(bag)["reindexed"] is False  # readable now: nothing to do


def test_two_boats_in_one_domain_under_two_namespaces(
    ros_install: Path, domain_id: int, tmp_path: Path
) -> None:
    """-r __ns:=/boat1 and /boat2 move every topic of every node: two lock-step runs side by side in one
    ROS domain, each reproducing marineformer eval, each bag holding its own boat's topics only."""
    from concurrent.futures import ThreadPoolExecutor

    import run_episodes
    from rosbags.rosbag2 import Reader

    rh.node_env(ros_install, domain_id)
    runs = {"/boat1": 0, "/boat2": 2}

    def one(ns: str) -> dict:
        out = tmp_path / ns.strip("/")
        return run_episodes.run(
            "test-2", runs[ns], 2, "apf", out / "bag", out / "logs", install=ros_install, timeout=180.0,
            namespace=ns,
        )  # fmt: skip

    with ThreadPoolExecutor(2) as pool:
        reports = dict(zip(runs, pool.map(one, runs), strict=True))
    for ns, start in runs.items():
        rep = reports[ns]
        assert rep["errors"] == [] and rep["namespace"] == ns
        want, got = run_episodes.check_against_eval(rep, "test-2", start, 2, "apf")
        assert got == want and len(got) == 2
        with Reader(tmp_path / ns.strip("/") / "bag") as reader:
            names = {c.topic for c in reader.connections}
        assert f"{ns}/odom" in names and f"{ns}/cmd" in names
        assert all(n.startswith(ns + "/") or n in ("/clock", "/diagnostics") for n in names), names


@pytest.mark.parametrize(
    ("pkg", "exe"),
    [("marine_nav", "policy_node"), ("marine_nav", "recorder_node"), ("marine_sim", "sim_node")],
)
def test_shipped_params_files_start_their_nodes(
    ros_install: Path, ros_env: dict[str, str], tmp_path: Path, pkg: str, exe: str
) -> None:
    """--ros-args --params-file <pkg>/config/<exe>.yaml (as installed) is accepted and its values applied
    (a copy of it with one value changed: the shipped file spells out the defaults)."""
    import yaml as pyyaml
    from rcl_interfaces.srv import GetParameters

    shipped = ros_install / pkg / "share" / pkg / "config" / f"{exe}.yaml"
    assert shipped.is_file()
    params = (
        {"output": tmp_path / "bag"}
        if exe == "recorder_node"
        else {"model": "apf"}
        if exe == "policy_node"
        else {}
    )
    name = {"policy_node": "stale_periods", "recorder_node": "flush_period", "sim_node": "episode_count"}[exe]
    want = {"policy_node": 3.0, "recorder_node": 0.75, "sim_node": 5}[exe]
    doc = pyyaml.safe_load(shipped.read_text())
    doc[f"/**/{exe}"]["ros__parameters"][name] = want
    yaml = tmp_path / f"{exe}.yaml"
    yaml.write_text(pyyaml.safe_dump(doc))
    proc = rh.start_node(
        ros_install, pkg, exe, ros_env, params, log=tmp_path / "node.log",
        args=["--ros-args", "--params-file", str(yaml)],
    )  # fmt: skip
    try:
        with _probe(ros_env) as (node, ex):
            cli = node.create_client(GetParameters, f"/usv/{exe}/get_parameters")
            assert cli.wait_for_service(timeout_sec=60.0), (tmp_path / "node.log").read_text()[-2000:]
            v = _query(node, ex, cli, GetParameters.Request(names=[name])).values[0]
            assert (v.double_value if isinstance(want, float) else v.integer_value) == want
            assert proc.poll() is None
    finally:
        rh.stop(proc)


def test_bag_eval_help_names_itself(ros_install: Path, ros_env: dict[str, str]) -> None:
    exe = ros_install / "marine_nav" / "lib" / "marine_nav" / "bag_eval"
    out = subprocess.run([str(exe), "--help"], env=ros_env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.startswith("usage: bag_eval [-h]"), out.stdout[:200]
