"""ROS-free part of the policy node: a step's messages in, a command out, and the bookkeeping.

:class:`PolicyCore` takes the decoded-on-arrival messages of the docs/spec.md §9 topics
(:class:`marineformer.contract.observation.StepAssembler` collects one control step), rebuilds the
core's observation, runs the policy and returns the ``cmd`` to publish. It also keeps what the
node reports and how it stays safe: input freshness on a steady clock (the safe command: hold the
heading, slow down by the largest Δv of one period), the rejected messages, the inference and
sensor-to-command latencies (and where a step's time goes: its messages arriving, the last one to
the forward, the forward, the command's publication), the shield's work, the maps and forecasts (:class:`marine_nav.node_maps.NodeMaps`: fed before
the policy acts, for a pose jump, and after the command went out) and the diagnostic statuses built
from them.
Every time is passed in (``time.monotonic()`` / ``time.perf_counter()`` values), so the whole
core is tested without ROS and without waiting (tests/ros/test_policy_core.py).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from marineformer.contract import codecs, topics
from marineformer.contract.errors import CodecError
from marineformer.contract.observation import SensorLayout, StepAssembler, StepData, build_observation
from marineformer.policies.deployment import command_from_action

__all__ = ["OK", "WARN", "ERROR", "Command", "PolicyCore"]

OK, WARN, ERROR = 0, 1, 2  # diagnostic_msgs/DiagnosticStatus levels


@dataclass(frozen=True)
class Command:
    """A ``cmd`` to publish: its stamp (the sensors' clock), the steering speed and the heading rate."""

    stamp_ns: int
    speed: float
    dtheta: float


class PolicyCore:
    """One policy acting on one boat's topics; ``node_name`` (the node's fully qualified name) labels
    the diagnostics."""

    def __init__(
        self,
        policy: Any,
        policy_name: str,
        cfg: Any,
        stale_after: float,
        shield: Any = None,
        node_name: str = "policy_node",
        maps: Any = None,
    ) -> None:
        self.policy, self.policy_name, self.cfg, self.node_name = policy, policy_name, cfg, node_name
        self.stale_after = stale_after  # s without a complete step before the safe command
        self.shield = shield  # the ShieldedPolicy (policy itself) when one is on, for its diagnostics
        self.maps = maps  # the NodeMaps, or None
        self.map_rate = 0.0  # Hz the node publishes the maps at (0: it does not)
        self._fed: tuple[dict[str, np.ndarray], int] | None = None  # the last acted step, for the maps
        self.layout = SensorLayout.from_config(cfg)
        self.asm = StepAssembler(self.layout)
        from rosbags.typesys import Stores, get_typestore

        self.typestore = get_typestore(Stores.ROS2_JAZZY)  # reads the CDR of raw subscriptions
        self.first_rx: dict[int, float] = {}  # stamp -> perf_counter of its first message
        self.last_rx = 0.0  # perf_counter of the message that completed the last step
        self.fwd_end = 0.0  # perf_counter when the last step's forward returned
        self.last_stamp_ns: int | None = None  # the stamp (the sensors' clock) of the last acted step
        self.last_step_wall = 0.0  # monotonic time of the last acted step (0: none yet)
        self.last_speed = 0.0
        self.safe_mode = False
        self.rejected = 0
        self.last_rejection = ""
        self.last_rejection_wall = 0.0
        self.steps = 0
        self.episodes = 0
        self.lat_ms: deque[float] = deque(maxlen=2000)
        self.inf_ms: deque[float] = deque(maxlen=2000)
        self.shield_ms: deque[float] = deque(maxlen=2000)
        # a step's time, stage by stage (issue 55.5): first message -> last, last -> forward, -> published
        self.inputs_ms: deque[float] = deque(maxlen=2000)
        self.to_forward_ms: deque[float] = deque(maxlen=2000)
        self.publish_ms: deque[float] = deque(maxlen=2000)

    # -- input ---------------------------------------------------------------------------------
    def add(self, name: str, msg: Any, t_rx: float) -> StepData | None:
        """Take one message (received at ``t_rx``, perf_counter), a message object or its serialized CDR
        (``bytes``, from a ``raw=True`` subscription); the step it completes, if any. A message the
        contract refuses raises CodecError (a malformed one, of the right type, too)."""
        try:
            if isinstance(msg, bytes):  # rosbags' generated CDR reader: 2-4x faster than rclpy's
                msg = self.typestore.deserialize_cdr(msg, topics.MSG_TYPES[name])
            stamp = self.asm.add(name, msg)
        except CodecError:
            raise
        except Exception as exc:  # a message of the right type but unusable
            raise CodecError(f"{type(exc).__name__}: {exc}") from exc
        if name != topics.GOAL:  # a goal that arrives after its step's sensors completes that step
            self.first_rx.setdefault(stamp, t_rx)
        step = self.asm.pop_complete()
        if step is not None:
            self.last_rx = t_rx
        return step

    def reject(self, name: str, reason: str, now: float) -> codecs.DiagStatus:
        """Count a rejected message (or a failed policy call); the ERROR status to publish at once."""
        self.rejected += 1
        self.last_rejection = f"{name}: {reason}"
        self.last_rejection_wall = now
        return self.status(
            ERROR,
            "input",
            f"rejected {name} message: {reason}",
            {"topic": name, "rejected_total": self.rejected},
        )

    def episode_start(self, stamp_ns: int) -> StepData | None:
        """An episode ``start`` event: forget other stamps' messages (a restarted simulator's clock too)
        and the policy's history; the episode's first step when all of it came before the event."""
        self.asm.episode_start(stamp_ns)
        self.forget_maps()  # before the policy's reset, which resets an MPC's maps (their counts kept)
        self.policy.reset(np.ones(1, bool))
        self.episodes += 1
        return self.asm.pop_complete()

    def idle(self) -> None:
        """The simulator is done (or the node deactivated): no input to watch until some comes again."""
        self.asm.clear()
        self.last_step_wall = 0.0
        self.safe_mode = False
        self.forget_maps()

    def forget_maps(self) -> None:
        """Reset the maps (an episode starts, the simulator is done, the node deactivates)."""
        self._fed = None
        if self.maps is not None:
            self.maps.reset()

    # -- acting --------------------------------------------------------------------------------
    def act(self, step: StepData, clock: Any) -> Command:
        """The command for ``step``; ``clock()`` is perf_counter (the latencies are measured with it).
        A policy that fails or returns a non-finite action raises ValueError naming it."""
        obs = build_observation(step, self.layout)
        if self.maps is not None:
            try:
                self.maps.before_step(obs, step.stamp_ns)  # a pose jump resets them, before the model maps
            except Exception as exc:  # noqa: BLE001 - the maps must never take the command down
                self.maps.failed(f"pose check: {type(exc).__name__}: {exc}")
            self._fed = (obs, step.stamp_ns)
        t0 = clock()
        try:
            action = np.asarray(self.policy.act({k: v[None] for k, v in obs.items()}), np.float32)[0]
        except Exception as exc:  # a policy failure must not take the node down
            raise ValueError(f"{type(exc).__name__}: {exc}") from exc
        t1 = clock()
        if self.last_rx:
            self.to_forward_ms.append(1e3 * (t0 - self.last_rx))
        self.fwd_end = t1
        if self.shield is not None:
            self.shield_ms.append(1e3 * float(self.shield.last_seconds[0]))
        if not np.isfinite(action).all():
            raise ValueError(f"non-finite action {action.tolist()}")
        speed, dtheta = command_from_action(step.water_speed, action, self.cfg)
        self.inf_ms.append(1e3 * (t1 - t0))
        self.last_speed = speed
        self.last_stamp_ns = step.stamp_ns
        self.steps += 1
        return Command(step.stamp_ns, speed, dtheta)

    def sent(self, stamp_ns: int, t_sent: float, now: float) -> bool:
        """The command of ``stamp_ns`` went out at ``t_sent`` (perf_counter; ``now`` monotonic): record
        its sensor-to-command latency. True when this left safe mode."""
        t_rx = self.first_rx.pop(stamp_ns, t_sent)
        self.lat_ms.append(1e3 * (t_sent - t_rx))
        if self.last_rx >= t_rx:
            self.inputs_ms.append(1e3 * (self.last_rx - t_rx))
        self.publish_ms.append(1e3 * (t_sent - self.fwd_end))
        for s in [s for s in self.first_rx if s < stamp_ns]:
            del self.first_rx[s]
        self.last_step_wall = now
        left, self.safe_mode = self.safe_mode, False
        return left

    def after_command(self, clock: Any) -> None:
        """The last acted step into the node's own maps (call once its command went out: off the command
        path; ``clock()`` is perf_counter, it times the work); a failure is counted in the maps'
        diagnostics, never raised."""
        if self.maps is None or self._fed is None:
            return
        obs, stamp = self._fed
        self._fed = None
        t0 = clock()
        try:
            self.maps.after_step(obs, stamp)
        except Exception as exc:  # noqa: BLE001 - the maps must never take the node down
            self.maps.failed(f"update: {type(exc).__name__}: {exc}")
        self.maps.step_ms.append(1e3 * (clock() - t0))

    def step_in_progress(self) -> bool:
        """Whether messages of a step not acted on yet have arrived (work now would delay its command)."""
        return bool(self.first_rx)

    # -- staying safe --------------------------------------------------------------------------
    def watching(self) -> bool:
        """Whether the watchdog has input to watch (none before the first message)."""
        return self.last_step_wall != 0.0 or bool(self.asm.latest)

    def age(self, now: float) -> float:
        """Seconds since the last acted step (inf before any)."""
        return now - self.last_step_wall if self.last_step_wall else float("inf")

    def safe_command(self, now: float, node_now_ns: int) -> Command:
        """Hold the heading and slow down by the largest Δv of one period."""
        w = self.cfg.world
        self.last_speed = max(self.last_speed - w.max_delta_v, 0.0)
        return Command(self.now_ns(now, node_now_ns), self.last_speed, 0.0)

    def stop_command(self, now: float, node_now_ns: int) -> Command:
        """Steering speed 0 and no turning (deactivate, shutdown): a simulator that holds it brings the
        boat to rest by the largest Δv per step."""
        self.last_speed = 0.0
        return Command(self.now_ns(now, node_now_ns), 0.0, 0.0)

    def now_ns(self, now: float, node_now_ns: int) -> int:
        """Now on the sensors' clock, which stamps every step and command: the last step's stamp plus the
        steady time since it arrived (simulated time in lock-step, frozen /clock or not); before any
        step, the node's clock (``node_now_ns``)."""
        if self.last_stamp_ns is None:
            return node_now_ns
        return self.last_stamp_ns + int(1e9 * (now - self.last_step_wall))

    # -- diagnostics ---------------------------------------------------------------------------
    def status(self, level: int, what: str, message: str, values: dict[str, Any]) -> codecs.DiagStatus:
        return codecs.DiagStatus(
            f"policy_node: {what}", level, message, self.node_name, {k: str(v) for k, v in values.items()}
        )

    def freshness(self, age: float) -> codecs.DiagStatus:
        stale = age > self.stale_after
        return self.status(
            WARN if stale else OK,
            "input freshness",
            "input stale: safe command (hold heading, slow down)" if stale else "input fresh",
            {"age_s": f"{age:.3f}", "stale_after_s": f"{self.stale_after:.3f}", "safe_mode": self.safe_mode},
        )

    def diagnostics(self, now: float) -> list[codecs.DiagStatus]:
        """The periodic report: freshness, inference and latency, rejected input, safe mode, the shield."""

        def pct(d: deque[float], q: float) -> str:
            return f"{np.percentile(np.fromiter(d, float), q):.3f}" if d else "nan"

        lat = self.status(
            OK,
            "inference",
            f"{self.policy_name}: {self.steps} steps",
            {
                "inference_p50_ms": pct(self.inf_ms, 50),
                "inference_p99_ms": pct(self.inf_ms, 99),
                "sensor_to_cmd_p50_ms": pct(self.lat_ms, 50),
                "sensor_to_cmd_p99_ms": pct(self.lat_ms, 99),
                # the same, stage by stage: the step's messages arriving (first to last), the last one
                # to the forward (its decoding, the observation), then the command's publication
                "inputs_p50_ms": pct(self.inputs_ms, 50),
                "inputs_p99_ms": pct(self.inputs_ms, 99),
                "to_forward_p50_ms": pct(self.to_forward_ms, 50),
                "to_forward_p99_ms": pct(self.to_forward_ms, 99),
                "publish_p50_ms": pct(self.publish_ms, 50),
                "publish_p99_ms": pct(self.publish_ms, 99),
                "steps": self.steps,
                "episodes": self.episodes,
            },
        )
        # ERROR only while the last rejection is newer than the last step acted on: the count stays
        bad = self.rejected > 0 and self.last_rejection_wall >= self.last_step_wall
        inp = self.status(
            ERROR if bad else OK,
            "input",
            f"{self.rejected} messages rejected" + (f"; last {self.last_rejection}" if self.rejected else ""),
            {"rejected_total": self.rejected},
        )
        safe = self.status(
            WARN if self.safe_mode else OK,
            "safe mode",
            "active: holding heading, slowing down" if self.safe_mode else "inactive",
            {"active": self.safe_mode},
        )
        statuses = [self.freshness(self.age(now)), lat, inp, safe]
        if self.maps is not None:
            statuses.append(self.maps_status(pct))
        if self.shield is not None:
            sh = self.shield
            statuses.append(
                self.status(
                    OK,
                    "shield",
                    f"mpc: replaced {int(sh.replaced[0])} of {int(sh.near[0])} checked steps this episode",
                    {
                        "checked_steps": int(sh.near[0]),
                        "replaced_steps": int(sh.replaced[0]),
                        "replaced_last_step": bool(sh.last_replaced[0]),
                        "shield_p50_ms": pct(self.shield_ms, 50),
                        "shield_p99_ms": pct(self.shield_ms, 99),
                    },
                )
            )
        return statuses

    def maps_status(self, pct: Any) -> codecs.DiagStatus:
        """The maps: where each comes from (the model's, the node's, none), what they hold, and the counts
        since the node started (rejected samples, reacquired tracks, pose jumps, resets, failed jobs)."""
        m = self.maps
        src = m.source
        c = m.counts()
        shown = f"published at {self.map_rate:g} Hz" if self.map_rate > 0 else "not published"
        msg = (
            f"current {src['current']} ({c['current_samples']} samples, "
            f"{'trusted' if c['current_trusted'] else 'not trusted yet'}), static {src['static']} "
            f"({c['static_discs']} discs), tracks {src['tracks']} ({c['tracks']}), forecasts {src['forecasts']} "
            f"({m.params.forecast}); {shown}"
        )
        if m.error_active:
            msg += f"; last map job failed: {m.last_error}"
        values = {f"{k}_source": v for k, v in src.items()} | c
        values |= {
            "forecast": m.params.forecast,
            # the node's own maps fed after each command, and each marker job (refit, encode, publish)
            "map_step_p50_ms": pct(m.step_ms, 50),
            "map_step_p99_ms": pct(m.step_ms, 99),
            "map_job_p50_ms": pct(m.job_ms, 50),
            "map_job_p99_ms": pct(m.job_ms, 99),
        }
        return self.status(WARN if m.error_active else OK, "maps", msg, values)
