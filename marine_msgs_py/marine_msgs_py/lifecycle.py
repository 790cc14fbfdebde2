"""Managed (lifecycle) nodes: what ``policy_node`` and ``sim_node`` share (needs rclpy).

A :class:`ManagedNode` is an rclpy ``LifecycleNode`` (REP-2000's managed node, as nav2 runs
them) whose subclass says what each transition does:

- ``configure()``: load and build (the policy and its traced forward, the world), make the
  publishers; a bad parameter or file raises, and the node stays *unconfigured*;
- ``activate()``: subscribe and start the timers (the lifecycle publishers publish from here);
- ``deactivate()``: stop acting (the policy first publishes the stop command: steering speed 0, no
  turning), then silence;
- ``cleanup()``: release what ``configure()`` made.

A transition the current state does not have (``cleanup`` of an active node, say) is refused with
``success: false`` and a warning, as rclcpp's lifecycle nodes refuse it (rclpy's change_state service
raised, and the exception ended the node).

``autostart`` (default true) runs configure and activate at start-up, so ``ros2 run`` behaves
as an unmanaged node does (a failed configure ends the process with its one-line reason);
with ``-p autostart:=false`` the node waits *unconfigured* for ``ros2 lifecycle set NODE
configure`` / ``activate`` or for ``marine_nav lifecycle_manager``. Start-up-only parameters may
change while the node is unconfigured, and are refused after.
"""

from __future__ import annotations

from typing import Any

from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from marine_msgs_py.runtime import declare

__all__ = ["ManagedNode"]


class ManagedNode(LifecycleNode):
    """A lifecycle node with ``autostart`` (module docstring); subclasses override the four hooks."""

    def __init__(self, node_name: str, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        declare(self, "autostart", True, "configure and activate at start-up; false: wait unconfigured for "
                "ros2 lifecycle set / marine_nav lifecycle_manager")  # fmt: skip
        self.configured = False
        self.active = False
        self._failure: BaseException | None = None
        self._starting = False
        self._refuse_unknown_transitions()

    def _refuse_unknown_transitions(self) -> None:
        """Wrap rclpy's change_state service callback: a transition the current state does not have
        answers ``success: false`` (the service's own callback raises RCLError for one given by id)."""
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        srv = getattr(self, "_service_change_state", None)
        if srv is None:
            return
        inner = srv.callback

        def change_state(req: Any, resp: Any) -> Any:
            try:
                return inner(req, resp)
            except _rclpy.RCLError:
                state = self._state_machine.current_state[1]
                self.get_logger().warn(
                    f"transition {req.transition.id} {req.transition.label!r} refused: {state} has no such "
                    "transition (cleanup needs a deactivate first; shutdown leaves the node finalized)"
                )
                resp.success = False
                return resp

        srv.callback = change_state

    # -- what a subclass does -----------------------------------------------------------
    def configure(self) -> None:
        """Load and build; raise with a one-line reason on bad input."""

    def activate(self) -> None:
        """Subscribe and start the timers."""

    def deactivate(self) -> None:
        """Stop acting: destroy the subscriptions and timers ``activate`` made."""

    def cleanup(self) -> None:
        """Release what ``configure`` made."""

    # -- start-up ---------------------------------------------------------------------------
    def start(self) -> None:
        """Call at the end of ``__init__``: with ``autostart``, configure and activate now (a failure
        raises what the transition raised, for the node's one-line start-up error)."""
        if not bool(self.get_parameter("autostart").value):
            self.get_logger().info("unconfigured: waiting for configure (autostart is false)")
            return
        self._starting = True  # a failure is the one-line start-up error, not also a log line
        try:
            for trigger in (self.trigger_configure, self.trigger_activate):
                if trigger() != TransitionCallbackReturn.SUCCESS:
                    failure = self._failure or RuntimeError(f"{trigger.__name__} failed")
                    raise failure
        finally:
            self._starting = False

    def _guarded(self, hook: Any, what: str) -> TransitionCallbackReturn:
        self._failure = None
        try:
            hook()
        except Exception as exc:  # noqa: BLE001 - a failed transition is reported, the node lives on
            self._failure = exc
            if not self._starting:
                self.get_logger().error(f"{what} failed: {type(exc).__name__}: {exc}")
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    # -- rclpy's transition callbacks ---------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        ret = self._guarded(self.configure, "configure")
        if ret == TransitionCallbackReturn.SUCCESS:
            self.configured = True
            return super().on_configure(state)
        failure = self._failure
        self._guarded(self.cleanup, "cleanup after a failed configure")
        self._failure = failure
        return ret

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        ret = super().on_activate(state)  # the lifecycle publishers first: the first callbacks publish
        if ret != TransitionCallbackReturn.SUCCESS:
            return ret
        ret = self._guarded(self.activate, "activate")
        self.active = ret == TransitionCallbackReturn.SUCCESS
        return ret

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        ret = self._guarded(self.deactivate, "deactivate")  # publishers still on: a last safe command
        self.active = False
        return super().on_deactivate(state) if ret == TransitionCallbackReturn.SUCCESS else ret

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        ret = self._guarded(self.cleanup, "cleanup")
        self.configured = False
        return super().on_cleanup(state) if ret == TransitionCallbackReturn.SUCCESS else ret

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.active:
            self._guarded(self.deactivate, "deactivate")
            self.active = False
        if self.configured:
            self._guarded(self.cleanup, "cleanup")
            self.configured = False
        return TransitionCallbackReturn.SUCCESS
