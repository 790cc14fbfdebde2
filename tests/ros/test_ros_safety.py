"""Issue 55: nothing an observer does disturbs the boat, a stopped policy and a silent one leave the boat at
rest, and ``use_sim_time:=true`` on every node is harmless.

Real nodes in separate processes (as tests/ros/test_ros_nodes.py starts them), each in its own process
group, discovery on loopback and this run's ROS_DOMAIN_ID; short episodes, so each test takes seconds.
"""

from __future__ import annotations

import json
import os
import re
import signal
from pathlib import Path

import pytest
import ros_helpers as rh
from test_lifecycle import FINALIZED, _change, _state
from test_ros_nodes import _policy_probe, _probe, _sensor_msgs, _wait_topic

_END = re.compile(
    r"episode (\d+): (\w+) after (\d+) steps, path ([\d.]+) m, (\d+) on their own step's command"
)


def _ends(log: Path) -> list[tuple[int, str, int, str, int]]:
    """(episode, outcome, steps, path length, steps on their own command) of each episode a sim_node log ended."""
    return [(int(k), o, int(n), p, int(own)) for k, o, n, p, own in _END.findall(log.read_text())]


@pytest.mark.slow  # issue 54: 22 s, most of it the killed reader's 20 s DDS lease; -m slow runs it
def test_a_subscriber_killed_mid_run_does_not_disturb_the_episodes(
    ros_install: Path, ros_env: dict[str, str], tmp_path: Path
) -> None:
    """Issue 55.1: a recorder SIGKILLed as the first episode starts stays matched until its DDS lease runs
    out (20 s); the free-running simulator used to wait for its acknowledgement of every episode event,
    stalling each boundary ~2 s, so the policy went stale and steps lost their own command. Now the
    episodes end as marineformer eval ends them, every step on the command stamped for it."""
    from std_msgs.msg import String

    from marine_msgs_py import qos
    from marineformer.contract.topics import topic
    from marineformer.evaluation.episodes import evaluate

    start, n = 7, 3  # test-1 episodes 7-9: apf reaches the goal in 37, 36 and 44 steps
    ref = evaluate("apf", "test-1", episodes=n, start=start, num_envs=n)["episodes"]
    want = [(e["index"], e["outcome"], e["steps"], f"{e['path_length']:.2f}", e["steps"]) for e in ref]
    rec = rh.start_node(
        ros_install, "marine_nav", "recorder_node", ros_env, {"output": tmp_path / "bag"},
        log=tmp_path / "rec.log",
    )  # fmt: skip
    pol = rh.start_node(
        ros_install, "marine_nav", "policy_node", ros_env, {"model": "apf", "test_set": "test-1"},
        log=tmp_path / "policy.log",
    )  # fmt: skip
    sim_params = {"test_set": "test-1", "episode_start": start, "episode_count": n, "rate": 8.0,
                  "wait_for_subscribers": 2, "marker_period": 0}  # fmt: skip
    sim = rh.start_node(ros_install, "marine_sim", "sim_node", ros_env, sim_params, log=tmp_path / "sim.log")
    try:
        with _probe(ros_env) as (node, ex):
            events: list[dict] = []
            node.create_subscription(
                String, topic("episode"), lambda m: events.append(json.loads(m.data)), qos.LATCHED_QOS
            )
            assert _wait_topic(node, ex, lambda: any(e["event"] == "start" for e in events), 120.0), (
                tmp_path / "sim.log"
            ).read_text()[-2000:]
            os.killpg(rec.pid, signal.SIGKILL)
            rec.wait(10)
        assert sim.wait(120) == 0, (tmp_path / "sim.log").read_text()[-2000:]
    finally:
        for p in (sim, pol, rec):
            rh.stop(p)
    assert _ends(tmp_path / "sim.log") == want, (tmp_path / "policy.log").read_text()[-2000:]


def _speeds(node, lock_step: bool) -> list[float]:
    """The boat's steering speed (water_speed linear.x) of every step the probe ``node`` sees."""
    from geometry_msgs.msg import TwistStamped

    from marine_msgs_py import qos
    from marineformer.contract.topics import topic

    speeds: list[float] = []
    node.create_subscription(
        TwistStamped,
        topic("water_speed"),
        lambda m: speeds.append(m.twist.linear.x),
        qos.sensor_qos(lock_step),
    )
    return speeds


def _at_rest(speeds: list[float], steps: int = 5) -> bool:
    return len(speeds) >= steps and all(v == 0.0 for v in speeds[-steps:])


@pytest.mark.parametrize(  # lock-step: slow since issue 54 (7 s; free-running, where a boat meets it, stays)
    "lock_step", [False, pytest.param(True, marks=pytest.mark.slow)], ids=["free-running", "lock-step"]
)
def test_the_simulators_watchdog_brings_the_boat_to_rest_once_commands_stop(
    ros_install: Path, ros_env: dict[str, str], tmp_path: Path, lock_step: bool
) -> None:
    """Issue 55.2: the probe drives the boat at 1.5 m/s, then goes silent; after cmd_timeout the simulator
    warns once and slows the boat to rest (it used to hold the last speed, free-running and lock-step)."""
    from geometry_msgs.msg import TwistStamped

    from marine_msgs_py import qos
    from marineformer.contract import codecs
    from marineformer.contract.topics import topic

    params = {"test_set": "test-2", "episode_start": 1, "episode_count": 1, "lock_step": lock_step,
              "rate": 20.0, "step_timeout": 0.1, "cmd_timeout": 0.5, "wait_for_subscribers": 0,
              "marker_period": 0}  # fmt: skip
    sim = rh.start_node(ros_install, "marine_sim", "sim_node", ros_env, params, log=tmp_path / "sim.log")
    try:
        with _probe(ros_env) as (node, ex):
            cmd = node.create_publisher(TwistStamped, topic("cmd"), qos.CMD_QOS)
            driving = [True]
            speeds: list[float] = []

            def on_step(msg: TwistStamped) -> None:  # answer every step with its own command while driving
                speeds.append(msg.twist.linear.x)
                if driving[0]:
                    cmd.publish(codecs.encode_cmd(codecs.stamp_to_ns(msg.header.stamp), 1.5, 0.0, 0.25))

            node.create_subscription(TwistStamped, topic("water_speed"), on_step, qos.sensor_qos(lock_step))
            assert _wait_topic(node, ex, lambda: len(speeds) >= 25 and speeds[-1] >= 1.4, 120.0), speeds[-5:]
            driving[0] = False
            n = len(speeds)
            assert _wait_topic(node, ex, lambda: _at_rest(speeds), 20.0), speeds[n:]
    finally:
        rh.stop(sim)
    after = speeds[n:]
    assert all(b <= a for a, b in zip(after, after[1:], strict=False)), after  # slowing down, never faster
    text = (tmp_path / "sim.log").read_text()
    silent = text.split("commands again")[-1]  # from the probe's last command on (or from the start)
    assert silent.count("bringing the boat to rest") == 1, text[-2000:]  # warned once


def test_a_deactivated_policy_brings_the_boat_to_rest(
    ros_install: Path, ros_env: dict[str, str], tmp_path: Path
) -> None:
    """Issue 55.2: `ros2 lifecycle set /usv/policy_node deactivate` under a free-running simulator: the policy's
    stop command (steering speed 0, no turning) brings the boat to rest (it used to send one safe command,
    0.1 m/s slower, which the simulator then held: the boat ran on). The simulator's own watchdog is set
    out of the way (cmd_timeout 3600 s): the stop is the policy's."""
    from geometry_msgs.msg import TwistStamped
    from lifecycle_msgs.msg import Transition

    from marine_msgs_py import qos
    from marineformer.contract.topics import topic

    pol = rh.start_node(
        ros_install, "marine_nav", "policy_node", ros_env, {"model": "apf"}, log=tmp_path / "policy.log"
    )
    # test-2 episode 1: apf runs into its time limit, so the boat is under way for the whole test
    params = {"test_set": "test-2", "episode_start": 1, "episode_count": 1, "rate": 10.0,
              "cmd_timeout": 3600.0, "marker_period": 0}  # fmt: skip
    sim = rh.start_node(ros_install, "marine_sim", "sim_node", ros_env, params, log=tmp_path / "sim.log")
    try:
        with _probe(ros_env) as (node, ex):
            cmds: list = []
            node.create_subscription(TwistStamped, topic("cmd"), cmds.append, qos.CMD_QOS)
            speeds = _speeds(node, lock_step=False)
            assert _wait_topic(node, ex, lambda: len(speeds) >= 20 and speeds[-1] > 0.3, 120.0), speeds[-5:]
            assert _change(node, ex, "policy_node", Transition.TRANSITION_DEACTIVATE)
            n = len(speeds)
            assert _wait_topic(node, ex, lambda: _at_rest(speeds), 20.0), speeds[n:]
            last = cmds[-1].twist
            assert (last.linear.x, last.angular.z) == (0.0, 0.0)
    finally:
        for p in (sim, pol):
            rh.stop(p)


@pytest.mark.parametrize(
    "how", ["lifecycle-shutdown", pytest.param("SIGINT", marks=pytest.mark.slow), "SIGTERM"]  # SIGINT: slow, issue 54
)
def test_a_policy_shut_down_or_stopped_sends_the_stop_command(
    ros_install: Path, ros_env: dict[str, str], tmp_path: Path, how: str
) -> None:
    """Issue 55.2: the shutdown transition, Ctrl-C and SIGTERM each end with the stop command on `cmd`
    (steering speed 0, no turning): a SIGINT used to shut the context down before anything could go out."""
    from lifecycle_msgs.msg import Transition

    from marineformer.contract import codecs

    with _policy_probe(ros_install, ros_env, tmp_path, {"model": "apf", "lock_step": True}) as (
        node, ex, cmds, _, pubs, proc,
    ):  # fmt: skip
        for name, msg in _sensor_msgs(5).items():
            pubs[name].publish(msg)
        assert _wait_topic(node, ex, lambda: any(codecs.stamp_to_ns(c.header.stamp) == 5 for c in cmds), 20.0)
        assert cmds[-1].twist.linear.x > 0.5  # under way: a safe command (0.1 m/s slower) is no stop
        n = len(cmds)
        if how == "lifecycle-shutdown":
            assert _change(node, ex, "policy_node", Transition.TRANSITION_ACTIVE_SHUTDOWN)
            assert _state(node, ex, "policy_node") == FINALIZED
        else:
            os.killpg(proc.pid, getattr(signal, how))
            assert proc.wait(30) == 0, (tmp_path / "policy.log").read_text()[-2000:]
        log = (tmp_path / "policy.log").read_text
        assert _wait_topic(node, ex, lambda: len(cmds) > n, 10.0), log()[-2000:]
        stop = cmds[-1].twist
        assert (stop.linear.x, stop.angular.z) == (0.0, 0.0)


@pytest.mark.parametrize(  # free-running: slow since issue 54 (10 s; test_ros_nodes.py's sim-time cases stay)
    "lock_step", [pytest.param(False, marks=pytest.mark.slow), True], ids=["free-running", "lock-step"]
)
def test_use_sim_time_on_every_node_is_harmless(
    ros_install: Path, ros_env: dict[str, str], tmp_path: Path, lock_step: bool
) -> None:
    """Issue 55.3: -p use_sim_time:=true on both nodes (as a launch file sets it for a whole stack): the
    simulator warns once that it ignores it, keeps its own time, publishes /clock and runs its episode
    (its timers waited for a /clock only its own steps publish: it hung, silent)."""
    from marine_msgs_py.runtime import msg_class
    from rosgraph_msgs.msg import Clock

    from marine_msgs_py import qos
    from marineformer.contract.topics import SENSOR_TOPICS, topic
    from marineformer.evaluation.episodes import evaluate

    k = 8  # test-1 episode 8: apf reaches the goal in 36 steps
    ref = evaluate("apf", "test-1", episodes=1, start=k, num_envs=1)["episodes"][0]
    pol = rh.start_node(
        ros_install, "marine_nav", "policy_node", ros_env,
        {"model": "apf", "test_set": "test-1", "lock_step": lock_step, "use_sim_time": True},
        log=tmp_path / "policy.log",
    )  # fmt: skip
    params = {"test_set": "test-1", "episode_start": k, "episode_count": 1, "lock_step": lock_step,
              "rate": 10.0, "use_sim_time": True, "marker_period": 0, "wait_for_subscribers": 2}  # fmt: skip
    sim = None
    try:
        with _probe(ros_env) as (node, ex):
            stamps: list[int] = []
            node.create_subscription(
                Clock, "/clock", lambda m: stamps.append(m.clock.sec * 10**9 + m.clock.nanosec), qos.CLOCK_QOS
            )
            # A lock-step episode of 36 steps ends within a second of its start, and the simulator then
            # exits: a /clock reader it has not matched by then gets nothing (the clock is latched,
            # but only while its publisher lives). So the probe also reads every sensor topic and the
            # simulator waits for two readers of each (the policy's and the probe's): it starts once it
            # has matched the probe, whose /clock reader was announced first.
            for name in SENSOR_TOPICS:
                node.create_subscription(msg_class(name), topic(name), lambda m: None, qos.sensor_qos(lock_step))
            sim = rh.start_node(ros_install, "marine_sim", "sim_node", ros_env, params, log=tmp_path / "sim.log")
            assert _wait_topic(node, ex, lambda: sim.poll() is not None, 120.0), (
                tmp_path / "sim.log"
            ).read_text()[-2000:]
            _wait_topic(node, ex, lambda: len(stamps) > ref["steps"], 5.0)
        assert sim.wait(10) == 0
    finally:
        for p in (sim, pol):
            if p is not None:
                rh.stop(p)
    text = (tmp_path / "sim.log").read_text()
    assert text.count("use_sim_time is true: ignored") == 1, text[-2000:]
    ends = _ends(tmp_path / "sim.log")
    assert [(e[0], e[1]) for e in ends] == [(k, ref["outcome"])], text[-2000:]
    if lock_step:
        assert ends[0][2] == ref["steps"]
    # one tick a step, in order, none skipped, through the episode's end; a /clock reader matched a few ticks
    # late (discovery on a loaded machine, the ticks before are not latched) sees the rest of them
    from marineformer.config import env_config_for

    dt_ns = round(env_config_for("test-1").world.dt * 1e9)
    assert len(stamps) > ref["steps"] // 2, stamps
    assert all(b - a == dt_ns for a, b in zip(stamps, stamps[1:])), stamps
    assert stamps[-1] >= ends[0][2] * dt_ns, (stamps[-1], ends[0][2])  # it runs on past the last step
