"""``ros2 run marine_sim sim_node``: the core simulator on the docs/spec.md §9 topics.

Publishes, per control step and all with the step's simulated stamp: /clock,
``odom``, ``water_speed``, ``sonar``, ``obstacles``, ``flow``; per episode: ``goal``
and ``episode`` start/end events (transient-local); ``markers`` for RViz.
Subscribes to ``cmd`` (TwistStamped: commanded steering speed, heading rate).

Modes
    free-running (default): steps at ``rate`` Hz of wall time with the latest
    command (a command older than two periods turns nothing: Δθ = 0, speed held);
    lock-step (``lock_step:=true``): publishes a step, waits for the command
    stamped with it, steps, and so on; after ``step_timeout`` s without one it
    applies a zero change (Δv = Δθ = 0) and warns. Lock-step reproduces the core
    env (and so ``marineformer eval``) exactly.

Command watchdog (issue 55): after ``cmd_timeout`` s (steady time) without any command, the
simulator warns once and brings the boat to rest by itself, as a boat's autopilot does: every step
turns nothing and slows down by the largest Δv (to steering speed 0: the boat then drifts with the
current) until a command comes again.

Nothing a subscriber does blocks the steps (issue 55): the episode events are transient-local with
depth 1, so the next episode starts once every reader has acknowledged the end event, polled without
blocking and given up on after ``EVENT_ACK_WAIT_S`` (a killed reader stays matched until its DDS lease
runs out, 20 s).

Time: the simulator is the /clock source and counts its stamps itself; its timers run on a steady
clock, so ``use_sim_time:=true`` (a launch file that sets it on every node) changes nothing here but
a warning that it is ignored.

Parameters (defaults from ``marineformer.config``): test_set, seed (-1 = the fixed
test-set episodes, >= 0 = training-distribution scenes from that seed),
episode_start, episode_count (0 = all), rate, lock_step, step_timeout, cmd_timeout (s without a command
before the boat is brought to rest),
publish_clock (default true: one simulator per domain publishes /clock; a second boat's in the
same domain sets it false), wait_for_subscribers (sensor subscribers to wait for before the first step, and then a
command publisher; a lock-step simulator always waits for a command publisher; free-running,
the first step then also waits up to step_timeout for its command before the clock runs), marker_period (steps; 0 = no markers), shutdown_when_done.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from typing import Any

import marine_msgs_py.qos as qos
import numpy as np
import rclpy
from marine_msgs_py.lifecycle import ManagedNode
from marine_msgs_py.markers import dynamic_markers, scene_markers
from marine_msgs_py.runtime import SPIN_PERIOD_S, declare, msg_class, run_node
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor

from marine_sim.core import SimCore
from marine_sim.node_messages import goal_message, step_messages
from marineformer.config import EVAL_SETS, WorldConfig, env_config_for
from marineformer.contract import codecs, topics
from marineformer.contract.errors import CodecError

__all__ = ["SimNode", "main"]

_T0_NS = 1_000_000_000  # first simulated stamp (t = 1 s; t = 0 reads as "unset" in ROS)
EVENT_ACK_WAIT_S = 0.2
"""Longest wait (steady s) for every reader to acknowledge an episode event before the next one goes out
(and with it the next episode); a killed reader costs each episode boundary this long, never a step."""
_ACK_POLL_S = 0.001  # how often a pending event's acknowledgement is polled
_NO_WAIT = Duration(seconds=0)


class SimNode(ManagedNode):
    def __init__(self, **kwargs: Any) -> None:
        kwargs.setdefault("namespace", topics.node_namespace())
        super().__init__("sim_node", **kwargs)
        world = WorldConfig()
        declare(
            self, "test_set", "test-2", "the set of fixed episodes (test-1, test-2, val-1, val-2, density-*)"
        )
        declare(self, "seed", -1, "-1: the set's fixed episodes; >= 0: training-distribution scenes of that seed",
                low=-1, high=2**31 - 1)  # fmt: skip
        declare(self, "episode_start", 0, "first episode of the set", low=0, high=10**9)
        declare(self, "episode_count", 0, "episodes to run (0 = all of the set)", low=0, high=10**9)
        declare(self, "rate", 1.0 / world.dt, "Hz of a free-running simulator", low=0.01, high=10_000.0)
        declare(self, "lock_step", False, "step only when the policy's command for the last step has arrived")
        declare(self, "step_timeout", 1.0, "s a lock-step waits for a command before a zero change (free-running: the first step's wait)",
                read_only=False, low=0.001, high=3600.0)  # fmt: skip
        declare(self, "wait_for_subscribers", 1, "sensor subscribers to wait for before the first step",
                read_only=False, low=0, high=1000)  # fmt: skip
        declare(self, "cmd_timeout", 2.0, "s (steady time) without any command before the simulator warns and "
                "brings the boat to rest by itself (no turning, slowing by the largest Δv per step)",
                read_only=False, low=0.01, high=3600.0)  # fmt: skip
        declare(
            self,
            "marker_period",
            4,
            "steps between scene markers (0 = none)",
            read_only=False,
            low=0,
            high=10**6,
        )
        declare(self, "shutdown_when_done", True, "exit after the last episode (false: stay up, idle)")
        declare(self, "publish_clock", True, "publish /clock (one simulator per ROS domain may: a second "
                "boat's simulator in the same domain sets it false)")  # fmt: skip
        bad = self._validate(self._parameters)
        if bad:
            raise ValueError(bad)
        self.add_on_set_parameters_callback(self._on_set_parameters)  # check
        self.add_post_set_parameters_callback(self._after_set_parameters)  # apply
        p = self.get_parameter
        self.step_timeout = float(p("step_timeout").value)
        self.cmd_timeout = float(p("cmd_timeout").value)
        self.wait_subs = int(p("wait_for_subscribers").value)
        self.marker_period = int(p("marker_period").value)
        self.shutdown_when_done = bool(p("shutdown_when_done").value)
        self.finished = False
        self.timer: Any = None
        self.ack_timer: Any = None
        self.sub_cmd: Any = None
        # every timer on a steady clock: the simulator makes the simulated time, and a timer on it would
        # wait for a /clock that only its own steps publish (use_sim_time:=true hung it, issue 55)
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._outbox: deque[dict[str, Any] | Callable[[], None]] = deque()
        self._unacked_since: float | None = None  # steady time the last event went out, until acknowledged
        self.events_delivered = True  # nothing left in the outbox (the spin loop ends only then)
        self.said_sim_time = False
        self._warn_sim_time(bool(p("use_sim_time").value))
        self.start()

    # -- lifecycle (marine_msgs_py.lifecycle) ---------------------------------------------------
    def configure(self) -> None:
        """Build the world of the set's episodes and the publishers; the episodes start on activate."""
        p = self.get_parameter
        self.test_set = str(p("test_set").value)
        self.cfg = env_config_for(self.test_set)
        self.dt = self.cfg.world.dt
        self.dt_ns = int(round(self.dt * 1e9))
        self.lock_step = bool(p("lock_step").value)
        self.core = SimCore(
            self.test_set,
            start=int(p("episode_start").value),
            count=int(p("episode_count").value),
            seed=int(p("seed").value),
            cfg=self.cfg,
        )
        sq = qos.sensor_publisher_qos(self.lock_step)  # REP-2003: the sensor driver publishes reliable
        pub = self.create_lifecycle_publisher
        self.pub = {name: pub(msg_class(name), name, sq) for name in topics.SENSOR_TOPICS}
        self.pub_goal = pub(msg_class(topics.GOAL), topics.GOAL, qos.LATCHED_QOS)
        self.pub_episode = pub(msg_class(topics.EPISODE), topics.EPISODE, qos.LATCHED_QOS)
        self.pub_markers = pub(msg_class(topics.MARKERS), topics.MARKERS, qos.MARKER_QOS)
        # /clock is one per domain: two simulators would interleave their times (a use_sim_time node
        # then sees time jump at every episode boundary), so a second boat's simulator publishes none
        self.pub_clock = (
            pub(msg_class(topics.CLOCK), topics.CLOCK, qos.CLOCK_QOS)
            if bool(p("publish_clock").value)
            else None
        )
        self.stamp_ns = _T0_NS
        self.waiting_ns: int | None = None  # lock-step: the stamp whose command we wait for
        self.wait_since = 0.0
        self.latest_cmd: tuple[float, float, float] | None = None  # speed, dtheta, wall time
        self.latest_cmd_ns = -1  # its stamp
        self.last_cmd_wall = time.monotonic()  # the watchdog's: the last command, or the clock's start
        self.resting = False  # the watchdog brings the boat to rest (no command for cmd_timeout)
        # free-running with wait_for_subscribers: the first step waits (up to step_timeout) for its
        # command before the clock runs, so a policy whose first commands are still in transit (a new
        # DDS connection delays them) drives the episode from its first step
        self.await_first = not self.lock_step and self.wait_subs > 0
        self.started = False
        self.said_waiting = False
        self.finished = False
        self.results: list[dict[str, Any]] = []
        self.timeouts = 0
        self.own_cmd_steps = 0  # this episode's steps driven by the command stamped for them
        mode = "lock-step" if self.lock_step else f"free-running at {p('rate').value} Hz"
        self.get_logger().info(
            f"sim_node: {self.test_set}, episodes from {self.core.start}"
            f" ({'all' if self.core.stop is None else self.core.stop - self.core.start}), {mode}"
        )

    def activate(self) -> None:
        """Subscribe to the commands and run the step timer (the first episode starts once ready)."""
        self.sub_cmd = self.create_subscription(msg_class(topics.CMD), topics.CMD, self._on_cmd, qos.CMD_QOS)
        period = 0.005 if self.lock_step else 1.0 / float(self.get_parameter("rate").value)
        self.timer = self.create_timer(period, self._on_timer, clock=self.steady)
        self.ack_timer = self.create_timer(
            _ACK_POLL_S, self._flush_events, clock=self.steady, autostart=False
        )
        if self._outbox:
            self.ack_timer.reset()
        self.wait_since = time.monotonic()  # a step under way waits afresh
        self.last_cmd_wall = time.monotonic()  # and the watchdog too

    def deactivate(self) -> None:
        """Pause: no more steps and no commands taken (activate goes on from the same step)."""
        for timer in (self.timer, self.ack_timer):
            if timer is not None:
                self.destroy_timer(timer)
        if self.sub_cmd is not None:
            self.destroy_subscription(self.sub_cmd)
        self.timer = self.ack_timer = self.sub_cmd = None

    def cleanup(self) -> None:
        """Release the world and the publishers (a configure after it starts the episodes afresh)."""
        for p in [*getattr(self, "pub", {}).values(), getattr(self, "pub_goal", None),
                  getattr(self, "pub_episode", None), getattr(self, "pub_markers", None),
                  getattr(self, "pub_clock", None)]:  # fmt: skip
            if p is not None:
                self.destroy_lifecycle_publisher(p)
        self.pub, self.pub_goal, self.pub_episode, self.pub_markers, self.pub_clock = (
            {},
            None,
            None,
            None,
            None,
        )
        self.core = None  # type: ignore[assignment]

    # -- parameters ------------------------------------------------------------------
    @staticmethod
    def _validate(params: dict[str, Any]) -> str:
        def val(name: str) -> Any:
            v = params.get(name)
            return getattr(v, "value", v)

        sets = sorted(EVAL_SETS)
        if val("test_set") is not None and val("test_set") not in sets:
            return f"test_set must be one of {sets}, got {val('test_set')!r}"
        if val("rate") is not None and not float(val("rate")) > 0:
            return f"rate must be > 0 Hz, got {val('rate')}"
        if val("step_timeout") is not None and not float(val("step_timeout")) > 0:
            return f"step_timeout must be > 0 s, got {val('step_timeout')}"
        if val("cmd_timeout") is not None and not float(val("cmd_timeout")) > 0:
            return f"cmd_timeout must be > 0 s, got {val('cmd_timeout')}"
        if val("episode_start") is not None and int(val("episode_start")) < 0:
            return f"episode_start must be >= 0, got {val('episode_start')}"
        if val("marker_period") is not None and int(val("marker_period")) < 0:
            return f"marker_period must be >= 0 steps, got {val('marker_period')}"
        return ""

    def _on_set_parameters(self, params: list[Any]) -> SetParametersResult:
        fixed = {"test_set", "seed", "episode_start", "episode_count", "lock_step", "rate", "publish_clock"}
        for prm in params:
            if prm.name in fixed:
                return SetParametersResult(successful=False, reason=f"{prm.name} is fixed at start-up")
        bad = self._validate({prm.name: prm.value for prm in params})
        if bad:
            return SetParametersResult(successful=False, reason=bad)
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, params: list[Any]) -> None:
        """Apply accepted parameters (rclpy's post-set callback: only what the check above let through)."""
        for prm in params:
            if prm.name == "step_timeout":
                self.step_timeout = float(prm.value)
            elif prm.name == "marker_period":
                self.marker_period = int(prm.value)
            elif prm.name == "wait_for_subscribers":
                self.wait_subs = int(prm.value)
            elif prm.name == "cmd_timeout":
                self.cmd_timeout = float(prm.value)
            elif prm.name == "use_sim_time":
                self._warn_sim_time(bool(prm.value))

    def _warn_sim_time(self, on: bool) -> None:
        """use_sim_time:=true is harmless here (a launch file may set it on every node): say so, once."""
        if on and not self.said_sim_time:
            self.said_sim_time = True
            self.get_logger().warn(
                "use_sim_time is true: ignored, sim_node is the /clock source; it keeps its own simulated "
                "time (publish_clock) and steps on a steady clock"
            )

    # -- episode flow ----------------------------------------------------------------
    def _ready(self) -> bool:
        if self.wait_subs > 0 and any(p.get_subscription_count() < self.wait_subs for p in self.pub.values()):
            return False
        # for a policy: its command publisher matched with this subscription too (discovered in the
        # graph is not enough: an unmatched subscription drops the first commands)
        waits = self.lock_step or self.wait_subs > 0
        return not waits or self.sub_cmd.get_publisher_count() > 0

    def _begin_episode(self) -> None:
        """The next episode's start event, goal and first step (called once the last event is delivered)."""
        k = self.core.next_episode()
        if k is None:
            self._finish()
            return
        state = self.core.world_state()
        self.own_cmd_steps = 0
        self._event(
            {
                "event": "start",
                "episode": k,
                "test_set": self.test_set,
                "seed": self.core.seed,
                "stamp_ns": self.stamp_ns,
            }
        )
        self.pub_goal.publish(goal_message(self.core.payload(), self.stamp_ns))
        if self.marker_period:
            self.pub_markers.publish(scene_markers(state, self.stamp_ns))
        self._publish_step()
        if not self.lock_step and self.timer is not None:
            self.timer.reset()  # a full period for the first step's command, however long the boundary took

    def _publish_step(self) -> None:
        payload = self.core.payload()
        if self.pub_clock is not None:
            self.pub_clock.publish(codecs.encode_clock(self.stamp_ns))
        for name, msg in step_messages(payload, self.stamp_ns, self.cfg):
            self.pub[name].publish(msg)
        if self.marker_period and payload.step % self.marker_period == 0:
            state = self.core.world_state()
            self.pub_markers.publish(
                dynamic_markers(
                    state,
                    self.stamp_ns,
                    payload.cf,
                    self.cfg.sensors.flow_extent,
                    self.cfg.obstacles.dynamic_radius,
                )
            )
        if self.lock_step and not self.core.done:
            self.waiting_ns = self.stamp_ns
        self.wait_since = time.monotonic()

    def _advance(self, action: np.ndarray, own: bool) -> None:
        """One step with ``action``; ``own``: it is the command stamped for this step (not a held,
        stale, safe or missing one)."""
        self.waiting_ns = None
        self.own_cmd_steps += int(own)
        self.core.step(action)
        self.stamp_ns += self.dt_ns
        self._publish_step()  # the new state (the terminal one when the episode ended)
        if self.core.done:
            info = self.core.last_info
            result = {
                "event": "end",
                "episode": self.core.episode,
                "test_set": self.test_set,
                "outcome": info.get("outcome", "timeout"),
                "hit": info.get("hit"),  # on a collision "static" or "dynamic", else None (JSON null)
                "path_length": float(info.get("path_length", 0.0)),
                "steps": int(info.get("steps", 0)),
                "commanded_steps": self.own_cmd_steps,
                "return": float(self.core.env.world.ep_return[0]),
                "stamp_ns": self.stamp_ns,
            }
            self.results.append(result)
            self.get_logger().info(
                f"episode {result['episode']}: {result['outcome']} after {result['steps']} steps, "
                f"path {result['path_length']:.2f} m, {result['commanded_steps']} on their own step's command"
            )
            self._event(result)
            self.stamp_ns += self.dt_ns
            self._after_events(self._begin_episode)

    # -- episode events: never a blocking wait on the step path (issue 55) ------------------------
    def _event(self, event: dict[str, Any]) -> None:
        """Publish ``event`` once every reader has the one before (at once when it has)."""
        self._outbox.append(event)
        self._flush_events()

    def _after_events(self, then: Callable[[], None]) -> None:
        """Run ``then`` once every reader has the events published so far (at once when it has)."""
        self._outbox.append(then)
        self._flush_events()

    def _flush_events(self) -> None:
        """Publish the queued events in order and run what waits for them. The episode topic keeps only
        its latest event (transient-local, depth 1), so each event goes out only when every matched reader
        acknowledged the one before, or after EVENT_ACK_WAIT_S: polled (a zero-timeout
        wait_for_all_acked, every _ACK_POLL_S on the ack timer), never waited for."""
        self.events_delivered = False
        while self._outbox:
            if self._unacked_since is not None:
                acked = self.pub_episode.wait_for_all_acked(_NO_WAIT)
                if not acked and time.monotonic() - self._unacked_since < EVENT_ACK_WAIT_S:
                    if self.ack_timer is not None and self.ack_timer.is_canceled():
                        self.ack_timer.reset()
                    return
                self._unacked_since = None
            item = self._outbox.popleft()
            if callable(item):
                item()  # may queue (and publish) events itself
            else:
                self.pub_episode.publish(codecs.encode_episode(item))
                self._unacked_since = time.monotonic()
        if self.ack_timer is not None:
            self.ack_timer.cancel()
        self.events_delivered = True

    def _finish(self) -> None:
        if self.finished:
            return
        self.finished = True
        self._event(
            {
                "event": "done",
                "episodes": len(self.results),
                "stamp_ns": self.stamp_ns,
                "step_timeouts": self.timeouts,
            }
        )
        self._after_events(lambda: None)  # the spin loop ends once the done event is delivered too
        self.get_logger().info(f"all {len(self.results)} episodes done")

    # -- callbacks -------------------------------------------------------------------
    def _on_cmd(self, msg: Any) -> None:
        try:
            stamp, speed, dtheta = codecs.decode_cmd(msg, self.dt)
        except CodecError as exc:
            self.get_logger().warn(f"cmd dropped: {exc}", throttle_duration_sec=1.0)
            return
        self.last_cmd_wall = time.monotonic()
        if self.resting:
            self.resting = False
            self.get_logger().info("commands again: the watchdog hands the boat back")
        if self.lock_step:
            if self.waiting_ns is not None and stamp == self.waiting_ns:
                self._advance(self.core.action_from_cmd(speed, dtheta), own=True)
        else:
            self.latest_cmd = (speed, dtheta, time.monotonic())
            self.latest_cmd_ns = stamp

    def _watchdog(self) -> bool:
        """True while no command came for cmd_timeout s: the boat is brought to rest (warned once)."""
        idle = time.monotonic() - self.last_cmd_wall
        if idle > self.cmd_timeout and not self.resting:
            self.resting = True
            self.get_logger().warn(
                f"no command for {idle:.2f} s (cmd_timeout {self.cmd_timeout:g} s): bringing the boat to rest "
                "(no turning, slowing by the largest Δv per step) until commands come again"
            )
        return self.resting

    def _rest(self) -> np.ndarray:
        """The watchdog's action: turn nothing, slow down by the largest Δv (to steering speed 0)."""
        return self.core.action_from_cmd(0.0, 0.0)

    def _on_timer(self) -> None:
        if self.finished or (self.started and self.core.done):
            return  # done, or between episodes (the next one starts once its events are delivered)
        if not self.started:
            if not self._ready():
                if not self.said_waiting:
                    self.said_waiting = True
                    self.get_logger().info(
                        f"waiting for a policy: {self.wait_subs} subscriber(s) of each sensor topic and a cmd "
                        "publisher (e.g. ros2 run marine_nav policy_node; -p wait_for_subscribers:=0 starts now)"
                    )
                return
            self.started = True
            self.last_cmd_wall = time.monotonic()  # the watchdog counts from the first step
            self._begin_episode()
            return
        if self.lock_step:
            if self.waiting_ns is not None and time.monotonic() - self.wait_since > self.step_timeout:
                self.timeouts += 1
                rest = self._watchdog()
                self.get_logger().warn(
                    f"no command for step stamp {self.waiting_ns} within {self.step_timeout} s: "
                    + ("the watchdog's rest step" if rest else "applying a zero change (Δv = Δθ = 0)")
                )
                self._advance(self._rest() if rest else np.zeros(2, np.float32), own=False)
            return
        if self.await_first:
            if self.latest_cmd_ns != self.stamp_ns:
                if time.monotonic() - self.wait_since <= self.step_timeout:
                    return
                self.get_logger().warn(
                    f"no command for the first step within {self.step_timeout} s: free-running without it"
                )
            self.await_first = False
        cmd = self.latest_cmd
        fresh = cmd is not None and time.monotonic() - cmd[2] <= 2.0 * self.timer.timer_period_ns * 1e-9
        rest = self._watchdog()
        own = fresh and not rest and self.latest_cmd_ns == self.stamp_ns
        if rest:
            action = self._rest()
        elif cmd is not None and fresh:
            action = self.core.action_from_cmd(cmd[0], cmd[1])
        elif cmd is not None:  # stale: hold the commanded speed, stop turning
            action = self.core.action_from_cmd(cmd[0], 0.0)
        else:
            action = np.zeros(2, np.float32)
        self._advance(action, own)


def _spin_until_done(node: SimNode) -> None:
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    while rclpy.ok() and not (node.finished and node.shutdown_when_done and node.events_delivered):
        executor.spin_once(timeout_sec=SPIN_PERIOD_S)


def main(args: list[str] | None = None) -> None:
    run_node(SimNode, _spin_until_done, args=args)


if __name__ == "__main__":
    main()
