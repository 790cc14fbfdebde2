"""marine_nav.policy_core: the policy node's bookkeeping without ROS running (messages are the contract's
types; every time is passed in)."""

from __future__ import annotations

import numpy as np
import pytest

from marineformer.contract import topics
from marineformer.contract.errors import CodecError
from marineformer.policies.deployment import command_from_action, make_node_policy


class Nan:
    """A policy that has gone wrong: a non-finite action."""

    def reset(self, mask: np.ndarray) -> None:
        pass

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return np.full((1, 2), np.nan, np.float32)


def _episode(stamp: int = 1_000_000_000):  # noqa: ANN202
    """val-1 episode 3's first step as the simulator publishes it: the env's observation, its messages."""
    from marine_sim.core import SimCore
    from marine_sim.node_messages import goal_message, step_messages

    sim = SimCore("val-1", start=3, count=1)
    sim.next_episode()
    p = sim.payload()
    return sim, step_messages(p, stamp, sim.cfg), goal_message(p, stamp)


def _core(policy=None, stale_after: float = 0.5):  # noqa: ANN001, ANN202
    from marine_nav.policy_core import PolicyCore

    sim, msgs, goal = _episode()
    pol, name, cfg = make_node_policy("apf", sim.cfg) if policy is None else (policy, "nan", sim.cfg)
    return PolicyCore(pol, name, cfg, stale_after, node_name="/usv1/policy_node"), sim, msgs, goal


def test_a_complete_step_gives_the_command_eval_would_send_stamped_with_the_step():
    core, sim, msgs, goal = _core()
    assert core.add(topics.GOAL, goal, 0.0) is None
    steps = [core.add(name, msg, 0.001 * k) for k, (name, msg) in enumerate(msgs)]
    assert all(s is None for s in steps[:-1]) and steps[-1] is not None  # the last sensor completes it
    clock = iter([10.0, 10.002]).__next__
    cmd = core.act(steps[-1], clock)
    pol, _, _ = make_node_policy("apf", sim.cfg)
    action = pol.act({k: v[None] for k, v in sim.obs.items()})[0]
    assert (cmd.stamp_ns, (cmd.speed, cmd.dtheta)) == (
        1_000_000_000,
        command_from_action(sim.payload().water_speed, action, sim.cfg),
    )
    assert core.inf_ms[-1] == pytest.approx(2.0) and core.steps == 1
    assert core.sent(cmd.stamp_ns, 0.005, now=100.0) is False
    assert core.lat_ms[-1] == pytest.approx(5.0)  # from the step's first message (t = 0) to its command


def test_stale_input_gives_a_slowing_safe_command_on_the_sensors_clock_until_a_step_comes():
    core, _, msgs, goal = _core(stale_after=0.5)
    assert not core.watching() and core.age(5.0) == float("inf")
    core.add(topics.GOAL, goal, 0.0)
    step = [core.add(n, m, 0.0) for n, m in msgs][-1]
    cmd = core.act(step, iter([0.0, 0.0]).__next__)
    core.sent(cmd.stamp_ns, 0.0, now=100.0)
    assert core.watching() and core.age(100.4) == pytest.approx(0.4)
    assert core.freshness(0.4).level == 0 and core.freshness(0.6).level == 1
    safe = core.safe_command(101.0, node_now_ns=7)
    w = core.cfg.world
    assert safe.dtheta == 0.0 and safe.speed == pytest.approx(max(cmd.speed - w.max_delta_v, 0.0))
    assert safe.stamp_ns == 1_000_000_000 + 1_000_000_000  # the last step's stamp + 1 s of steady time
    core.safe_mode = True
    assert core.sent(cmd.stamp_ns, 0.0, now=102.0) is True and not core.safe_mode  # fresh input: safe mode ends
    core.idle()
    assert not core.watching()


def test_rejected_input_and_a_failing_policy_are_counted_and_reported_never_raised_past_the_node():
    core, _, msgs, goal = _core(policy=Nan())
    name, odom = msgs[0]
    odom.pose.pose.position.x = float("nan")
    with pytest.raises(CodecError):
        core.add(name, odom, 0.0)
    status = core.reject(name, "NaN position", now=50.0)
    assert status.level == 2 and status.hardware_id == "/usv1/policy_node" and core.rejected == 1
    diag = {s.name: s for s in core.diagnostics(now=51.0)}
    assert diag["policy_node: input"].level == 2 and "NaN position" in diag["policy_node: input"].message
    core.add(topics.GOAL, goal, 0.0)
    _, fresh, _ = _episode()
    step = [core.add(n, m, 0.0) for n, m in fresh][-1]
    with pytest.raises(ValueError, match="non-finite action"):
        core.act(step, iter([0.0, 0.0]).__next__)
    assert core.steps == 0


def test_an_episode_start_forgets_other_stamps_and_counts_the_episode():
    core, _, msgs, goal = _core()
    core.add(topics.GOAL, goal, 0.0)
    for n, m in msgs[:-1]:
        core.add(n, m, 0.0)  # an old simulator's step, cut short
    assert core.episode_start(5_000_000_000) is None and core.episodes == 1
    _, later, later_goal = _episode(5_000_000_000)
    core.add(topics.GOAL, later_goal, 0.0)
    step = [core.add(n, m, 0.0) for n, m in later][-1]
    assert step is not None and step.stamp_ns == 5_000_000_000


def test_a_step_read_from_its_cdr_bytes_acts_as_from_messages_and_its_stages_are_timed():
    """Issue 55.5: the node's raw subscriptions hand PolicyCore the CDR bytes (read with rosbags): the same
    step and the same command as from rclpy's message objects; the diagnostics break the step's time into
    stages (its messages arriving, the last one to the forward, the forward, the publication)."""
    from rclpy.serialization import serialize_message

    core, _, msgs, goal = _core()
    core.add(topics.GOAL, serialize_message(goal), 0.0)
    steps = [core.add(n, serialize_message(m), 0.001 * k) for k, (n, m) in enumerate(msgs)]
    assert all(s is None for s in steps[:-1]) and steps[-1] is not None
    from_bytes = core.act(steps[-1], iter([0.010, 0.012]).__next__)
    core.sent(from_bytes.stamp_ns, 0.013, now=1.0)
    ref, _, _, _ = _core()
    ref.add(topics.GOAL, goal, 0.0)
    step = [ref.add(n, m, 0.0) for n, m in msgs][-1]
    assert ref.act(step, iter([0.0, 0.0]).__next__) == from_bytes
    assert core.inputs_ms[-1] == pytest.approx(4.0)  # first message at 0, the fifth at 4 ms
    assert core.to_forward_ms[-1] == pytest.approx(6.0) and core.inf_ms[-1] == pytest.approx(2.0)
    assert core.publish_ms[-1] == pytest.approx(1.0) and core.lat_ms[-1] == pytest.approx(13.0)
    lat = next(s for s in core.diagnostics(now=1.0) if s.name == "policy_node: inference")
    assert {"inputs_p99_ms", "to_forward_p99_ms", "publish_p99_ms"} <= set(lat.values)
    with pytest.raises(CodecError):  # bytes that are no such message: refused, never raised past the node
        core.add(topics.ODOM, b"\x00\x01\x00\x00garbage", 0.0)
