"""run_node: a shutdown that lands under a running callback is a normal stop, a real error is not."""

from __future__ import annotations

import pytest
import rclpy
from marine_msgs_py.runtime import run_node
from std_msgs.msg import String


def _node_that(fail_while_running: bool):  # noqa: ANN202
    from rclpy.node import Node

    class Ticker(Node):
        def __init__(self) -> None:
            super().__init__("runtime_probe")
            self.pub = self.create_publisher(String, "runtime_probe", 1)
            self.timer = self.create_timer(0.01, self._tick)
            self.closed = False

        def _tick(self) -> None:
            if fail_while_running:
                raise RuntimeError("a bug in a callback")
            rclpy.shutdown()  # what the SIGINT handler does, at the worst moment
            self.pub.publish(String(data="after shutdown"))  # raises: the context is invalid

        def close(self) -> None:
            self.closed = True

    return Ticker


def test_shutdown_under_a_publishing_callback_ends_quietly():
    made = []

    def make():  # noqa: ANN202
        n = _node_that(False)()
        made.append(n)
        return n

    run_node(make, args=[])
    assert made and made[0].closed
    assert not rclpy.ok()


def test_a_callback_error_while_running_still_raises():
    with pytest.raises(RuntimeError, match="a bug in a callback"):
        run_node(lambda: _node_that(True)(), args=[])
    assert not rclpy.ok()
