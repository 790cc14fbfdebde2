"""Managed (lifecycle) nodes over the lifecycle_msgs services, and the launch-free lifecycle_manager."""

from __future__ import annotations

import os
import re
import signal
from pathlib import Path

import ros_helpers as rh
from marine_msgs_py.runtime import call_service
from test_ros_nodes import _probe, _query, _sensor_msgs, _wait_topic

UNCONFIGURED, INACTIVE, ACTIVE, FINALIZED = 1, 2, 3, 4


def _clients(node, name: str):
    """The probe's get_state and change_state clients of a node, made together once and kept: a client
    made just before its call can lose its request or its reply while discovery catches up
    (marine_msgs_py.runtime.call_service), and a transition cannot simply be sent again."""
    from lifecycle_msgs.srv import ChangeState, GetState

    made = node.__dict__.setdefault("_lifecycle_clients", {})
    if name not in made:
        made[name] = (
            node.create_client(GetState, f"/usv/{name}/get_state"),
            node.create_client(ChangeState, f"/usv/{name}/change_state"),
        )
    return made[name]


def _state(node, ex, name: str) -> int:
    from lifecycle_msgs.srv import GetState

    cli = _clients(node, name)[0]
    assert cli.wait_for_service(timeout_sec=60.0), f"no /usv/{name}/get_state"
    return int(_query(node, ex, cli, GetState.Request()).current_state.id)  # sent again if its reply is lost


_GOAL = {1: INACTIVE, 2: UNCONFIGURED, 3: ACTIVE, 4: INACTIVE, 5: FINALIZED, 6: FINALIZED, 7: FINALIZED}


def _change(node, ex, name: str, transition: int) -> bool:
    from lifecycle_msgs.srv import ChangeState

    cli = _clients(node, name)[1]
    assert cli.wait_for_service(timeout_sec=60.0)
    _state(node, ex, name)  # answered: the node knows this probe's clients, made with the change client
    req = ChangeState.Request()
    req.transition.id = transition
    res = call_service(cli, req, lambda fut, s: _wait_topic(node, ex, fut.done, s), 60.0, attempt=60.0)
    if res is None:  # its reply lost: the state it left says
        return _state(node, ex, name) == _GOAL[transition]
    return bool(res.success)


def test_policy_node_waits_unconfigured_and_follows_its_transitions(
    ros_install: Path, ros_env: dict[str, str], tmp_path: Path
) -> None:
    """autostart:=false: unconfigured and silent; configure (the model loaded), still silent; activate: it
    answers steps; cleanup is refused while active; deactivate: the stop command (issue 55.2), then
    silence; cleanup and configure again; shutdown: the stop command, finalized, the process lives on."""
    from geometry_msgs.msg import TwistStamped
    from lifecycle_msgs.msg import Transition

    from marine_msgs_py import qos
    from marineformer.contract import codecs
    from marineformer.contract.topics import topic

    params = {"model": "apf", "lock_step": True, "autostart": False}
    proc = rh.start_node(ros_install, "marine_nav", "policy_node", ros_env, params, log=tmp_path / "p.log")
    try:
        with _probe(ros_env) as (node, ex):
            cmds: list = []
            node.create_subscription(TwistStamped, topic("cmd"), cmds.append, qos.CMD_QOS)
            pubs = {
                n: node.create_publisher(type(m), topic(n), qos.LOCKSTEP_SENSOR_QOS)
                for n, m in _sensor_msgs(1).items()
            }
            goal = node.create_publisher(type(codecs.encode_goal(0, [0, 0])), topic("goal"), qos.LATCHED_QOS)
            goal.publish(codecs.encode_goal(0, [10.0, 5.0]))

            def step(stamp: int) -> None:
                for name, msg in _sensor_msgs(stamp).items():
                    pubs[name].publish(msg)

            def answered(stamp: int) -> bool:
                return any(codecs.stamp_to_ns(c.header.stamp) == stamp for c in cmds)

            assert _state(node, ex, "policy_node") == UNCONFIGURED
            step(1_000_000_000)
            assert not _wait_topic(node, ex, lambda: bool(cmds), 1.0)
            assert _change(node, ex, "policy_node", Transition.TRANSITION_CONFIGURE)
            assert _state(node, ex, "policy_node") == INACTIVE
            assert "policy_node: apf" in (tmp_path / "p.log").read_text()
            step(1_250_000_000)
            assert not _wait_topic(node, ex, lambda: bool(cmds), 1.0)
            assert _change(node, ex, "policy_node", Transition.TRANSITION_ACTIVATE)
            assert _wait_topic(node, ex, lambda: all(p.get_subscription_count() for p in pubs.values()), 20.0)
            step(1_500_000_000)
            assert _wait_topic(node, ex, lambda: answered(1_500_000_000), 20.0)
            n = len(cmds)
            assert not _change(node, ex, "policy_node", Transition.TRANSITION_CLEANUP)  # deactivate first
            assert _state(node, ex, "policy_node") == ACTIVE
            assert _change(node, ex, "policy_node", Transition.TRANSITION_DEACTIVATE)
            assert _wait_topic(node, ex, lambda: len(cmds) > n, 5.0)
            stop = cmds[n].twist
            assert (stop.linear.x, stop.angular.z) == (0.0, 0.0)  # the stop command
            step(1_750_000_000)
            _wait_topic(node, ex, lambda: False, 1.5)  # the watchdog's period is 0.25 s
            assert len(cmds) == n + 1, "a deactivated node stays silent"
            assert _change(node, ex, "policy_node", Transition.TRANSITION_CLEANUP)
            assert _state(node, ex, "policy_node") == UNCONFIGURED
            assert _change(node, ex, "policy_node", Transition.TRANSITION_CONFIGURE)
            assert _change(node, ex, "policy_node", Transition.TRANSITION_ACTIVATE)
            goal.publish(codecs.encode_goal(2_000_000_000, [10.0, 5.0]))
            step(2_000_000_000)
            assert _wait_topic(node, ex, lambda: answered(2_000_000_000), 20.0)
            n = len(cmds)
            assert _change(node, ex, "policy_node", Transition.TRANSITION_ACTIVE_SHUTDOWN)
            assert _state(node, ex, "policy_node") == FINALIZED
            assert _wait_topic(node, ex, lambda: len(cmds) > n, 5.0)
            assert (cmds[-1].twist.linear.x, cmds[-1].twist.angular.z) == (0.0, 0.0)
            assert not _change(node, ex, "policy_node", Transition.TRANSITION_CONFIGURE)  # no way back
            assert proc.poll() is None  # finalized, the process stays until it is stopped
    finally:
        rh.stop(proc)


def test_a_failed_configure_leaves_the_node_unconfigured_with_its_reason(
    ros_install: Path, ros_env: dict[str, str], tmp_path: Path
) -> None:
    from lifecycle_msgs.msg import Transition

    params = {"model": "/nonexistent/policy", "autostart": False}
    proc = rh.start_node(ros_install, "marine_nav", "policy_node", ros_env, params, log=tmp_path / "p.log")
    try:
        with _probe(ros_env) as (node, ex):
            assert not _change(node, ex, "policy_node", Transition.TRANSITION_CONFIGURE)
            assert _state(node, ex, "policy_node") == UNCONFIGURED
            assert proc.poll() is None  # the node lives on, waiting for a good configure
        assert "no policy directory" in (tmp_path / "p.log").read_text()
    finally:
        rh.stop(proc)


def test_lifecycle_manager_brings_a_boat_up_in_order_and_down_on_ctrl_c(
    ros_install: Path, ros_env: dict[str, str], tmp_path: Path
) -> None:
    """sim_node and policy_node started unmanaged (autostart:=false); the manager configures and activates
    them; a lock-step episode runs as marineformer eval plays it; Ctrl-C to the manager deactivates and cleans
    both up (they stay, unconfigured) and the manager exits 0."""
    from marineformer.evaluation.episodes import evaluate

    ref = evaluate("apf", "val-1", episodes=1, start=1, num_envs=1)["episodes"][0]
    sim_params = {"test_set": "val-1", "episode_start": 1, "episode_count": 1, "lock_step": True,
                  "shutdown_when_done": False, "autostart": False, "marker_period": 0}  # fmt: skip
    sim = rh.start_node(ros_install, "marine_sim", "sim_node", ros_env, sim_params, log=tmp_path / "sim.log")
    pol = rh.start_node(
        ros_install, "marine_nav", "policy_node", ros_env,
        {"model": "apf", "lock_step": True, "autostart": False}, log=tmp_path / "pol.log",
    )  # fmt: skip
    mgr = rh.start_node(ros_install, "marine_nav", "lifecycle_manager", ros_env, {}, log=tmp_path / "mgr.log")
    try:
        log = tmp_path / "sim.log"
        assert rh.wait_for(lambda: b"all 1 episodes done" in log.read_bytes(), 180.0), log.read_text()[-2000:]
        m = re.search(r"episode (\d+): (\w+) after (\d+) steps", log.read_text())
        assert m is not None and (int(m.group(1)), m.group(2), int(m.group(3))) == (
            1,
            ref["outcome"],
            ref["steps"],
        )
        text = (tmp_path / "mgr.log").read_text()
        order = [text.index(s) for s in ("sim_node: configured", "policy_node: configured",
                                         "sim_node: activated", "policy_node: activated")]  # fmt: skip
        assert order == sorted(order), text
        os.killpg(mgr.pid, signal.SIGINT)
        assert mgr.wait(60) == 0, (tmp_path / "mgr.log").read_text()[-2000:]
        with _probe(ros_env) as (node, ex):
            assert _state(node, ex, "sim_node") == UNCONFIGURED
            assert _state(node, ex, "policy_node") == UNCONFIGURED
        text = (tmp_path / "mgr.log").read_text()
        assert text.index("policy_node: deactivated") < text.index("sim_node: deactivated")
        assert text.index("policy_node: cleaned up") < text.index("sim_node: cleaned up")
        assert "cleanupd" not in text  # issue 55.6
        assert sim.poll() is None and pol.poll() is None
    finally:
        for p in (mgr, pol, sim):
            rh.stop(p)


def test_lifecycle_manager_names_a_node_that_never_comes_up(
    ros_install: Path, ros_env: dict[str, str], tmp_path: Path
) -> None:
    params = {"node_names": "[ghost_node]", "service_timeout": 1.0}
    mgr = rh.start_node(
        ros_install, "marine_nav", "lifecycle_manager", ros_env, params, log=tmp_path / "m.log"
    )
    try:
        assert mgr.wait(60) == 2
    finally:
        rh.stop(mgr)
    lines = [
        ln for ln in (tmp_path / "m.log").read_text().splitlines() if ln.startswith("lifecycle_manager:")
    ]
    assert lines and "ghost_node" in lines[-1] and "within 1 s" in lines[-1], lines


def test_the_readme_says_what_shutdown_and_cleanup_do() -> None:
    """Issue 55.6: marine_nav/README.md's lifecycle text says what the transitions above show: shutdown
    leaves the node finalized (the process lives on), cleanup needs a deactivate first, and deactivate
    and shutdown send the stop command."""
    text = (rh.REPO / "marine_nav" / "README.md").read_text()
    section = text[text.index("### Managed nodes (lifecycle)") :]
    section = section[: section.index("\n### ", 5)]
    assert "finalized" in section and "ros2 lifecycle set /usv/policy_node shutdown" in section
    assert re.search(r"`cleanup`[^.]*`deactivate` first", section), section
    assert "stop command" in section and "one safe command" not in section
