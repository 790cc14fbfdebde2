"""``ros2 run marine_nav policy_node``: a MarineFormer (or classical) policy on the docs/spec.md §9 topics.

Collects the sensor messages of each control step (odom, water_speed, sonar,
obstacles, flow with one stamp, plus the latest goal), rebuilds the core's
observation exactly (:mod:`marineformer.contract.observation`), runs the policy and
publishes ``cmd`` stamped with the step: ``linear.x`` = clip(v + Δv, 0, v_max),
``angular.z`` = Δθ/dt. The policy's temporal history is cleared on every
episode ``start`` event.

Safety: a malformed message (NaN, wrong size, wrong PointCloud2 layout) is
dropped with an ERROR diagnostic and never crashes the node; when no complete
step has arrived for ``stale_periods`` control periods the node publishes a safe
command (hold the heading, slow down by the largest Δv per period) and a WARN
diagnostic until fresh input returns. /diagnostics also carries the inference
latency (p50/p99) and the sensor-in -> command-out latency. Deactivated, shut down
(``ros2 lifecycle set … shutdown``) or stopped (SIGINT, SIGTERM), the node first
publishes a stop command (steering speed 0, no turning), as nav2's controller
server stops its robot; a simulator holds it until the boat is at rest.

With ``shield:=mpc`` the sensor-only MPC checks the policy's action while an
obstacle is near and replaces it when the held action collides in its model
(:class:`marineformer.baselines.mpc.ShieldedPolicy`); /diagnostics then carries
a "shield" status: how many steps it checked and replaced, and its latency.

The command path (issue 55.5): the input subscriptions are ``raw`` (the CDR bytes, read by
:class:`marine_nav.policy_core.PolicyCore` with rosbags' generated reader, 2-4x faster than rclpy's
conversion to Python messages), and Python's collector runs between steps (after each command and
on the watchdog's timer), never inside one. /diagnostics' "inference" status also breaks the
sensor-to-command time into stages.

The maps (issue 52.6, :mod:`marine_nav.node_maps`): the node keeps the current map, the static map
and the tracked obstacles' forecasts (the model's own when it keeps them: ``model:=mpc`` with the
maps among its ``MPCParams``, a shield's MPC; otherwise its own) and publishes them as MarkerArrays in
``map`` on ``current_map`` (arrows), ``static_map`` (cylinders) and ``forecasts`` (line strips) at
``map_rate`` Hz, between steps (a marker job that falls due while a step's messages are arriving waits
for its command); ``publish_maps:=false`` turns the topics off (the maps are kept for the diagnostics).
An episode start, a finished simulator and a pose jump reset them; /diagnostics' "maps" status says
where each comes from, what it holds and counts rejected samples, reacquired tracks, pose jumps and
resets.

Input staleness is judged on a steady wall clock whatever ``use_sim_time`` says (a
stopped simulator freezes /clock), and everything the node publishes is stamped on
the sensors' clock: a command with its step's stamp, safe commands and diagnostics
with the last step's stamp plus the steady time since it arrived.

Parameters: model ("" or "default" = the default shipped policy, models/<DEFAULT_POLICY> of
marineformer.policies.methods (the best MarineFormer on the validation sets) if present,
else apf; a checkpoint directory; or a method name: apf, orca, mpc, or a learned one
such as mf-ppo, which stands for its shipped policy and is refused if it has none;
after start-up the parameter reads what the node resolved it to), shield
("" = none, or mpc), test_set (the
env config whose sensor layout and limits to use; a checkpoint brings its own),
lock_step (reliable sensor QoS), control_rate (Hz), stale_periods,
diagnostics_period (s), threads (torch threads, default 1), traced (a learned model acts with its
traced forward, :mod:`marineformer.nn.traced`; default true), precision (float32, or float64:
eager, the same episodes on every CPU), mpc_params (``MPCParams`` overrides for model:=mpc and
shield:=mpc, e.g. ``flow_model=map,static_model=map,forecast=learned``; "" = its defaults),
publish_maps (default true), map_rate (Hz, default 2), pose_jump (m per step, default 1).
"""

from __future__ import annotations

import gc
import time
from typing import Any

import marine_msgs_py.qos as qos
import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from marine_msgs_py.lifecycle import ManagedNode
from marine_msgs_py.runtime import collect_between_steps, declare, msg_class, run_node
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.parameter import Parameter

from marine_nav.node_maps import NodeMaps
from marine_nav.policy_core import Command, PolicyCore
from marineformer.config import WorldConfig, env_config_for
from marineformer.contract import codecs, topics
from marineformer.contract.errors import CodecError
from marineformer.contract.observation import StepData
from marineformer.policies.deployment import mpc_params, node_policy

__all__ = ["PolicyNode", "main"]


class PolicyNode(ManagedNode):
    def __init__(self, **kwargs: Any) -> None:
        kwargs.setdefault("namespace", topics.node_namespace())
        super().__init__("policy_node", **kwargs)
        world = WorldConfig()
        # model is refused after start-up by _on_set_parameters, not read_only: it is set once to what it resolved to
        declare(self, "model", "", "'' or 'default' (the default shipped policy), a checkpoint directory, or a method "
                "(apf, orca, mpc; a learned one such as mf-ppo is its shipped policy); after start-up: what it "
                "resolved to", read_only=False,
                constraints="fixed after start-up: set it with -p model:=... or a params file; a later set is "
                "refused")  # fmt: skip
        declare(
            self,
            "shield",
            "",
            "'' (none) or mpc: the sensor-only MPC checks the model's action near obstacles",
        )
        declare(
            self, "test_set", "test-2", "the env config (sensor layout, limits) when the model brings none"
        )
        declare(
            self, "lock_step", False, "reliable sensor subscriptions, as the lock-step simulator publishes"
        )
        declare(
            self,
            "control_rate",
            1.0 / world.dt,
            "Hz of the watchdog (the control rate)",
            low=0.1,
            high=1000.0,
        )
        declare(self, "stale_periods", 2.0, "control periods without a complete step before the safe command",
                read_only=False, low=0.5, high=1000.0)  # fmt: skip
        declare(self, "diagnostics_period", 1.0, "s between /diagnostics reports", low=0.01, high=3600.0)
        declare(self, "threads", 1, "torch threads of a learned model", low=1, high=256)
        declare(self, "traced", True, "a learned model acts with its traced forward (marineformer.nn.traced: the "
                "same actions up to float rounding, ~2.5x faster); false: the eager forward")  # fmt: skip
        declare(self, "precision", "float32", "a learned model's arithmetic: float32 (as trained), or float64 "
                "(eager; the same episodes on every CPU, as marineformer eval --precision float64)")  # fmt: skip
        declare(self, "mpc_params", "", "MPCParams overrides for model:=mpc and shield:=mpc (and the forecasts "
                "the node shows for another model), comma-separated key=value, e.g. "
                "flow_model=map,static_model=map,forecast=learned; '' = its defaults")  # fmt: skip
        declare(self, "publish_maps", True, "publish the current map (current_map), the static map (static_map) "
                "and the forecasts (forecasts) as MarkerArrays in map; false: none (the maps are kept for the "
                "maps diagnostic)")  # fmt: skip
        declare(self, "map_rate", 2.0, "Hz of the map markers (built between steps, never inside one)",
                low=0.01, high=100.0)  # fmt: skip
        declare(self, "pose_jump", 1.0, "m per step elapsed: an odometry position this far from where the last "
                "step's position and ground velocity put it is a pose jump (counted; the maps reset)",
                low=0.01, high=1000.0)  # fmt: skip
        self.add_on_set_parameters_callback(self._on_set_parameters)  # check
        self.add_post_set_parameters_callback(self._after_set_parameters)  # apply
        self._resolving = False
        self.policy: Any = None
        self.period = 1.0 / float(self.get_parameter("control_rate").value)
        self.core: Any = None  # the PolicyCore, made by configure
        self.start()

    # -- lifecycle (marine_msgs_py.lifecycle) ---------------------------------------------------
    def configure(self) -> None:
        """Resolve and load the model (its traced forward, its shield), warm it up; make the publishers."""
        p = self.get_parameter
        for name in ("control_rate", "stale_periods", "diagnostics_period", "map_rate", "pose_jump"):
            if not float(p(name).value) > 0:
                raise ValueError(f"{name} must be > 0, got {p(name).value}")

        import torch

        torch.set_num_threads(max(1, int(p("threads").value)))
        cfg = env_config_for(str(p("test_set").value))
        shield = str(p("shield").value).strip()
        mpc = str(p("mpc_params").value)
        made = node_policy(
            str(p("model").value), cfg, bool(p("traced").value), str(p("precision").value), shield, mpc
        )
        self.policy, self.policy_name, self.cfg = made.policy, made.name, made.cfg
        for w in made.warnings:
            self.get_logger().warn(w)
        # the parameter reads what the node runs: the checkpoint or method the model resolved to
        self._resolving = True
        try:
            self.set_parameters([Parameter("model", Parameter.Type.STRING, made.resolved)])
        finally:
            self._resolving = False
        _warm_up(self.policy, self.cfg)
        publish_maps = bool(p("publish_maps").value)
        maps = NodeMaps(self.policy, self.cfg, publish_maps, mpc_params(mpc), float(p("pose_jump").value))
        view = maps.warm_up(_warm_up_observation(self.cfg))
        if view is not None and publish_maps:
            _map_messages(view)  # the encoders' first use, too
        gc.collect()
        gc.freeze()  # what start-up made (torch, the network) leaves the collector's scans: shorter pauses
        gc.disable()  # and the collections run between steps (collect_between_steps), never inside one
        self.period = 1.0 / float(p("control_rate").value)
        self.core = PolicyCore(
            self.policy,
            self.policy_name,
            self.cfg,
            float(p("stale_periods").value) * self.period,
            shield=self.policy if shield else None,  # the ShieldedPolicy, for its diagnostics
            node_name=self.get_fully_qualified_name(),
            maps=maps,
        )
        self.core.map_rate = float(p("map_rate").value) if publish_maps else 0.0
        self._maps_due = False  # a marker job waits for the command of the step arriving
        self.pub_maps = (
            {
                name: self.create_lifecycle_publisher(msg_class(name), name, qos.MARKER_QOS)
                for name in topics.MAP_TOPICS
            }
            if publish_maps
            else {}
        )
        self.pub_cmd = self.create_lifecycle_publisher(msg_class(topics.CMD), topics.CMD, qos.CMD_QOS)
        self.pub_diag = self.create_lifecycle_publisher(
            DiagnosticArray, topics.DIAGNOSTICS, qos.DIAGNOSTICS_QOS
        )
        # the watchdog and the diagnostics run on a steady wall clock whatever use_sim_time says: with
        # simulated time a stopped simulator freezes /clock, and timers on it would never fire again
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.get_logger().info(
            f"policy_node: {self.policy_name}, {1 / self.period:.2f} Hz, namespace {self.get_namespace()}"
        )

    def activate(self) -> None:
        """Subscribe to the episode, goal and sensor topics; start the watchdog and the diagnostics."""
        p = self.get_parameter
        # the episode subscription first: when it and a sensor are ready together, it runs first
        self.subs = [
            self.create_subscription(
                msg_class(topics.EPISODE), topics.EPISODE, self._on_episode, qos.LATCHED_QOS
            ),
            self.create_subscription(
                msg_class(topics.GOAL),
                topics.GOAL,
                lambda m: self._on_input(topics.GOAL, m),
                qos.LATCHED_QOS,
                raw=True,
            ),
        ]
        sq = qos.sensor_qos(bool(p("lock_step").value))
        for name in topics.SENSOR_TOPICS:
            # raw: the CDR bytes, read by PolicyCore (rclpy's conversion to Python messages cost more
            # than the forward, issue 55.5)
            self.subs.append(
                self.create_subscription(msg_class(name), name, self._input_cb(name), sq, raw=True)
            )
        self.timers_ = [
            self.create_timer(self.period, self._on_control_timer, clock=self.steady),
            self.create_timer(
                float(p("diagnostics_period").value), self._publish_diagnostics, clock=self.steady
            ),
        ]
        if self.pub_maps:
            self.timers_.append(
                self.create_timer(1.0 / self.core.map_rate, self._on_map_timer, clock=self.steady)
            )

    def deactivate(self) -> None:
        """The stop command (steering speed 0, no turning), then silence: no subscription, no timer."""
        self._stop_command()
        for sub in self.subs:
            self.destroy_subscription(sub)
        for timer in self.timers_:
            self.destroy_timer(timer)
        self.subs, self.timers_ = [], []
        self.core.idle()
        self.policy.reset(np.ones(1, bool))

    def close(self) -> None:
        """The process stops (SIGINT, SIGTERM) while active: the stop command first, delivered before the
        node goes (bounded: a reader that does not acknowledge within 1 s is not waited for)."""
        if self.active and getattr(self, "pub_cmd", None) is not None:
            self._stop_command()
            self.pub_cmd.wait_for_all_acked(Duration(seconds=1.0))
            self.get_logger().info("stopped: published the stop command (steering speed 0, no turning)")

    def cleanup(self) -> None:
        """Release the model and the publishers."""
        for name in ("pub_cmd", "pub_diag"):
            pub = getattr(self, name, None)
            if pub is not None:
                self.destroy_lifecycle_publisher(pub)
                setattr(self, name, None)
        for pub in getattr(self, "pub_maps", {}).values():
            self.destroy_lifecycle_publisher(pub)
        self.pub_maps = {}
        self.policy = None
        self.core = None
        gc.unfreeze()
        gc.enable()
        gc.collect()

    def _on_set_parameters(self, params: list[Any]) -> SetParametersResult:
        for prm in params:
            if prm.name == "model" and (self._resolving or not self.configured):
                continue  # the node itself, or a model for the next configure
            if prm.name in (
                "model",
                "shield",
                "test_set",
                "lock_step",
                "control_rate",
                "threads",
                "traced",
                "precision",
                "mpc_params",
                "publish_maps",
                "map_rate",
                "pose_jump",
            ):
                return SetParametersResult(successful=False, reason=f"{prm.name} is fixed at start-up")
            if prm.name in ("stale_periods", "diagnostics_period") and not float(prm.value) > 0:
                return SetParametersResult(successful=False, reason=f"{prm.name} must be > 0")
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, params: list[Any]) -> None:
        """Apply accepted parameters (rclpy's post-set callback: only what the check above let through)."""
        for prm in params:
            if prm.name == "stale_periods" and self.core is not None:
                self.core.stale_after = float(prm.value) * self.period

    # -- input -----------------------------------------------------------------------
    def _input_cb(self, name: str):  # noqa: ANN202
        return lambda msg: self._on_input(name, msg)

    def _on_input(self, name: str, msg: Any) -> None:
        try:
            step = self.core.add(name, msg, time.perf_counter())
        except CodecError as exc:  # malformed, or of the right type but unusable: never crash
            self._reject(name, str(exc))
            return
        if step is not None:
            self._act(step)

    def _reject(self, name: str, reason: str) -> None:
        self.get_logger().warn(f"rejected {name} message: {reason}", throttle_duration_sec=1.0)
        self._publish_status([self.core.reject(name, reason, time.monotonic())])

    def _on_episode(self, msg: Any) -> None:
        try:
            event = codecs.decode_episode(msg)
        except CodecError as exc:
            self._reject(topics.EPISODE, str(exc))
            return
        if event.get("event") == "start":
            step = self.core.episode_start(int(event.get("stamp_ns", 0)))  # a restarted simulator's too
            if step is not None:  # its first step, when all of it came before the event
                self._act(step)
        elif event.get("event") == "done":  # the simulator ran its last episode: no more input to watch
            self.core.idle()
            self.get_logger().info(
                f"simulator done after {event.get('episodes', '?')} episodes: idle until input comes again"
            )

    # -- acting ----------------------------------------------------------------------
    def _act(self, step: StepData) -> None:
        try:
            cmd = self.core.act(step, time.perf_counter)
        except ValueError as exc:  # a policy failure must not take the node down
            self._reject("policy", str(exc))
            return
        self.pub_cmd.publish(codecs.encode_cmd(cmd.stamp_ns, cmd.speed, cmd.dtheta, self.cfg.world.dt))
        if self.core.sent(cmd.stamp_ns, time.perf_counter(), time.monotonic()):
            self.get_logger().info("fresh input again: leaving safe mode")
        self.core.after_command(time.perf_counter)  # the command is out: the step into the node's own maps
        if self._maps_due:
            self._publish_maps()
        collect_between_steps()  # and the collector's turn, until the next step comes

    def _on_control_timer(self) -> None:
        """Freshness watchdog: a safe command and a WARN while input is stale."""
        collect_between_steps()  # also while no step comes (rejected input, an idle simulator)
        if not self.core.watching():
            return  # no input yet: stay silent
        age = self.core.age(time.monotonic())
        if age <= self.core.stale_after:
            return
        self._safe_command()
        if not self.core.safe_mode:
            self.core.safe_mode = True
            self.get_logger().warn(
                f"input stale ({age:.2f} s > {self.core.stale_after:.2f} s): safe command (hold heading, slow down)"
            )
        self._publish_status([self.core.freshness(age)])

    def _safe_command(self) -> None:
        """Hold the heading and slow down by the largest Δv of one period."""
        self._publish_cmd(self.core.safe_command(time.monotonic(), int(self.get_clock().now().nanoseconds)))

    def _stop_command(self) -> None:
        """Steering speed 0 and no turning: what deactivate and shutdown leave the boat with."""
        self._publish_cmd(self.core.stop_command(time.monotonic(), int(self.get_clock().now().nanoseconds)))

    def _publish_cmd(self, cmd: Command) -> None:
        self.pub_cmd.publish(codecs.encode_cmd(cmd.stamp_ns, cmd.speed, cmd.dtheta, self.cfg.world.dt))

    # -- maps ------------------------------------------------------------------------
    def _on_map_timer(self) -> None:
        """The marker job, now, or after the command of a step whose messages are arriving (at most one
        period late: a step that never completes does not hold the maps back)."""
        if self.core.step_in_progress() and not self._maps_due:
            self._maps_due = True
            return
        self._publish_maps()

    def _publish_maps(self) -> None:
        """Build the map markers (what changed since the last job) and publish them; a failure is counted
        in the "maps" diagnostics and logged, never raised."""
        self._maps_due = False
        maps = self.core.maps
        t0 = time.perf_counter()
        try:
            view = maps.view()
            if view is None:
                return  # no step since the last job: the markers out there are current
            for name, data in _map_messages(view).items():
                self.pub_maps[name].publish(data)
        except Exception as exc:  # noqa: BLE001 - the maps must never take the node down
            maps.failed(f"{type(exc).__name__}: {exc}")
            self.get_logger().warn(
                f"map markers failed: {type(exc).__name__}: {exc}", throttle_duration_sec=5.0
            )
            return
        maps.done(1e3 * (time.perf_counter() - t0))

    # -- diagnostics -----------------------------------------------------------------
    def _publish_status(self, statuses: list[codecs.DiagStatus]) -> None:
        now_ns = self.core.now_ns(time.monotonic(), int(self.get_clock().now().nanoseconds))
        self.pub_diag.publish(codecs.encode_diagnostics(now_ns, statuses))

    def _publish_diagnostics(self) -> None:
        self._publish_status(self.core.diagnostics(time.monotonic()))


def _map_messages(view: Any) -> dict[str, bytes]:
    """The three map topics' MarkerArrays (serialized) of a :class:`marine_nav.node_maps.MapView`."""
    from marine_msgs_py.markers import current_map_markers, forecast_markers, static_map_markers

    return {
        topics.CURRENT_MAP: current_map_markers(view.stamp_ns, view.points, view.current, view.trusted),
        topics.STATIC_MAP: static_map_markers(view.stamp_ns, view.centres, view.radii),
        topics.FORECASTS: forecast_markers(view.stamp_ns, view.forecasts),
    }


def _warm_up_observation(cfg: Any) -> dict[str, np.ndarray]:
    """A made-up observation (unbatched): heading east, a goal 10 m ahead, an obstacle 1 m ahead, a
    sonar return 2 m ahead, a 0.5 m/s current."""
    from marineformer.spaces import obs_shapes

    obs = {k: np.zeros(s, np.float32) for k, s in obs_shapes(cfg).items()}
    obs["ego"][4] = 10.0  # a goal 10 m ahead
    obs["ego"][7] = 1.0  # heading east
    obs["so"][:, 0] = cfg.sensors.sonar_range
    obs["so"][obs["so"].shape[0] // 2] = (2.0, 1.0)
    obs["ao"][0, 0] = 1.0
    obs["ao"][0, 2] = 0.5
    obs["ao"][0, -1] = 0.3
    obs["ao_mask"][0] = 1.0
    obs["cf"][..., 0] = 0.5
    return obs


def _warm_up(policy: Any, cfg: Any) -> None:
    """Act once on a made-up observation (:func:`_warm_up_observation`), then forget it: the planner's kernels
    are compiled (numba, on a machine whose cache is cold: seconds) and torch's first call is made before
    the node takes its first real step, where a lock-step simulator would not wait for them."""
    obs = {k: v[None] for k, v in _warm_up_observation(cfg).items()}
    policy.act(obs)
    shield_mpc = getattr(policy, "mpc", None)  # a shield plans only when it acts: make it plan once too
    if shield_mpc is not None:
        shield_mpc.plan(obs, 0)
    policy.reset(np.ones(1, bool))


def main(args: list[str] | None = None) -> None:
    # own signal handling: a SIGINT / SIGTERM ends the spin with the context still valid, so close()
    # can publish the stop command (rclpy's handler would shut the context down first)
    run_node(PolicyNode, args=args, own_signals=True)


if __name__ == "__main__":
    main()
