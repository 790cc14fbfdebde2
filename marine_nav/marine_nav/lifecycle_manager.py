"""``ros2 run marine_nav lifecycle_manager``: bring a boat's managed nodes up in order, and down on Ctrl-C.

As nav2's lifecycle manager does, over the ``lifecycle_msgs`` services of each node in
``node_names`` (relative names: the manager's namespace places them, ``/usv`` by default):
configure every node in order, then activate every node in order; on Ctrl-C (SIGINT) or
SIGTERM deactivate them in reverse order, then clean them up, and exit 0. Start the nodes with
``-p autostart:=false`` so that the manager drives their transitions::

    ros2 run marine_sim sim_node --ros-args -p autostart:=false
    ros2 run marine_nav policy_node --ros-args -p autostart:=false
    ros2 run marine_nav lifecycle_manager

A node that is not up within ``service_timeout`` s, or a transition that fails, ends the manager
with one line and exit status 2 (the nodes it already brought up are taken down first).

Parameters: node_names (default [sim_node, policy_node]), autostart (bring them up at start,
default true), service_timeout (s, default 30).
"""

from __future__ import annotations

import signal
import sys
from typing import Any

import rclpy
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from marine_msgs_py.runtime import START_FAILED, _raise_interrupt, call_service, declare
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from marineformer.contract import topics

__all__ = ["LifecycleManager", "main"]

_UP = ((Transition.TRANSITION_CONFIGURE, State.PRIMARY_STATE_INACTIVE, "configure"),
       (Transition.TRANSITION_ACTIVATE, State.PRIMARY_STATE_ACTIVE, "activate"))  # fmt: skip
_DOWN = ((Transition.TRANSITION_DEACTIVATE, State.PRIMARY_STATE_INACTIVE, "deactivate"),
         (Transition.TRANSITION_CLEANUP, State.PRIMARY_STATE_UNCONFIGURED, "cleanup"))  # fmt: skip
_DONE = {"configure": "configured", "activate": "activated", "deactivate": "deactivated",
         "cleanup": "cleaned up"}  # fmt: skip


class ManagerError(RuntimeError):
    """A node did not come up or a transition failed (the message says which)."""


class LifecycleManager(Node):
    def __init__(self, **kwargs: Any) -> None:
        kwargs.setdefault("namespace", topics.node_namespace())
        super().__init__("lifecycle_manager", **kwargs)
        declare(
            self, "node_names", ["sim_node", "policy_node"], "the managed nodes, in the order they come up"
        )
        declare(self, "autostart", True, "bring the nodes up at start")
        declare(
            self, "service_timeout", 30.0, "s to wait for a node's lifecycle services", low=0.1, high=3600.0
        )
        self.names = [str(n) for n in self.get_parameter("node_names").value]
        if not self.names or any(not n for n in self.names):
            raise ValueError(f"node_names must name one or more nodes, got {self.names}")
        self.timeout = float(self.get_parameter("service_timeout").value)
        self.executor_ = SingleThreadedExecutor(context=self.context)
        self.executor_.add_node(self)
        self.change = {n: self.create_client(ChangeState, f"{n}/change_state") for n in self.names}
        self.get = {n: self.create_client(GetState, f"{n}/get_state") for n in self.names}
        self.up: list[str] = []  # the nodes brought to active, in order

    def _call(self, client: Any, request: Any, what: str, again: bool = True) -> Any:
        """The node's answer; ``again``: the request may be sent again while unanswered (a query)."""
        if not client.wait_for_service(timeout_sec=self.timeout):
            raise ManagerError(
                f"{what}: no {client.srv_name} within {self.timeout:g} s (is the node running?)"
            )

        def spin(future: Any, seconds: float) -> None:
            self.executor_.spin_until_future_complete(future, timeout_sec=seconds)

        attempt = 2.0 if again else self.timeout  # a transition is sent once
        return call_service(client, request, spin, self.timeout, attempt=attempt)

    def state(self, name: str) -> int:
        res = self._call(self.get[name], GetState.Request(), f"{name}: get_state")
        if res is None:
            raise ManagerError(f"{name}: {self.get[name].srv_name} did not answer within {self.timeout:g} s")
        return int(res.current_state.id)

    def _transition(self, name: str, transition: int, goal: int, label: str) -> None:
        req = ChangeState.Request()
        req.transition.id = transition
        res = self._call(self.change[name], req, f"{name}: {label}", again=False)
        # an unanswered transition (its reply lost, call_service) is judged by the state it left
        if (res is not None and not res.success) or self.state(name) != goal:
            raise ManagerError(f"{name}: {label} failed (see its log)")
        self.get_logger().info(f"{name}: {_DONE[label]}")

    def bring_up(self) -> None:
        """Configure every node in order, then activate every node in order (as nav2 does)."""
        for transition, goal, label in _UP:
            for name in self.names:
                if self.state(name) == goal:
                    continue
                self._transition(name, transition, goal, label)
                if label == "activate":
                    self.up.append(name)
        self.get_logger().info(f"active: {', '.join(self.names)}")

    def bring_down(self) -> None:
        """Deactivate, then clean up, in reverse order; a node that is gone is skipped."""
        for transition, goal, label in _DOWN:
            for name in reversed(self.names):
                try:
                    now = self.state(name)
                    wanted_from = (
                        State.PRIMARY_STATE_ACTIVE if label == "deactivate" else State.PRIMARY_STATE_INACTIVE
                    )
                    if now == wanted_from:
                        self._transition(name, transition, goal, label)
                except ManagerError as exc:
                    self.get_logger().warn(str(exc))
        self.up.clear()


def main(args: list[str] | None = None) -> None:
    from marine_msgs_py.runtime import _wants_help, node_help

    if _wants_help(args):
        print(node_help(LifecycleManager))
        raise SystemExit(0)
    # our own signal handling: rclpy's would shut the context down before the nodes are taken down
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGTERM, _raise_interrupt)
    manager: LifecycleManager | None = None
    code = 0
    try:
        try:
            manager = LifecycleManager()
        except ValueError as exc:
            print(f"lifecycle_manager: {exc}", file=sys.stderr)
            raise SystemExit(START_FAILED) from None
        try:
            if bool(manager.get_parameter("autostart").value):
                manager.bring_up()
            while rclpy.ok():
                manager.executor_.spin_once(timeout_sec=0.1)
        except ManagerError as exc:
            print(f"lifecycle_manager: {exc}", file=sys.stderr)
            code = START_FAILED
        except KeyboardInterrupt:
            manager.get_logger().info("stopping: taking the nodes down")
        try:
            manager.bring_down()
        except KeyboardInterrupt:  # a second Ctrl-C: leave the rest as it is
            code = 130
    finally:
        if manager is not None:
            manager.destroy_node()
        rclpy.try_shutdown()
    raise SystemExit(code)


if __name__ == "__main__":
    main()
