"""run_node: a shutdown that lands under a running callback is a normal stop, a real error is not; call_service
sends a query again while its reply is lost."""

from __future__ import annotations

import pytest
import rclpy
from marine_msgs_py.runtime import call_service, run_node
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


_SILENT_NODE = """
import threading, time
import rclpy
from marine_msgs_py.runtime import run_node
from rclpy.node import Node
from std_msgs.msg import String


class Silent(Node):
    def __init__(self):
        super().__init__("runtime_silent_probe")
        self.create_subscription(String, "runtime_silent_probe", lambda m: None, 1)
        threading.Thread(target=self._shut, daemon=True).start()

    def _shut(self):
        time.sleep(0.5)  # the executor is waiting by now
        ctx = rclpy.get_default_context()
        with ctx.handle:
            ctx.handle.shutdown()  # rcl_shutdown alone: what rclpy's signal handler thread does

    def close(self):
        print("closed", flush=True)


run_node(Silent, args=[])
print("returned", flush=True)
"""


def test_the_default_spin_returns_when_the_context_is_shut_down_without_a_wake_up():
    """A signal shuts the context down without waking the wait: a node that receives nothing still stops."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}  # this process's marine_msgs_py
    done = subprocess.run(
        [sys.executable, "-c", _SILENT_NODE], env=env, capture_output=True, text=True, timeout=30
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split() == ["closed", "returned"], done.stdout


def test_collect_between_steps_runs_what_the_collector_is_due_for() -> None:
    """Issue 55.5: with automatic collection off, collect_between_steps() runs the young generation once
    its threshold is passed (and not before), as the collector would have, at the caller's moment."""
    import gc

    from marine_msgs_py.runtime import collect_between_steps

    was = gc.isenabled()
    gc.disable()
    try:
        gc.collect()
        collect_between_steps()
        assert gc.get_count()[0] < gc.get_threshold()[0]  # nothing due: nothing run
        before = gc.get_stats()[0]["collections"]
        keep = [[] for _ in range(gc.get_threshold()[0] + 10)]  # container allocations past the threshold
        assert gc.get_count()[0] >= gc.get_threshold()[0]
        collect_between_steps()
        assert gc.get_stats()[0]["collections"] > before and gc.get_count()[0] < gc.get_threshold()[0]
        del keep
    finally:
        if was:
            gc.enable()


class _LossyClient:
    """A client whose first ``lost`` requests are never answered (their replies dropped), the rest at once."""

    def __init__(self, lost: int) -> None:
        from rclpy.task import Future

        self.Future, self.lost, self.sent, self.pending = Future, lost, [], set()

    def call_async(self, request):  # noqa: ANN001, ANN201
        fut = self.Future()
        self.sent.append(request)
        self.pending.add(fut)
        if len(self.sent) > self.lost:
            fut.set_result(f"answer to #{len(self.sent)}")
        return fut

    def remove_pending_request(self, fut) -> None:  # noqa: ANN001
        self.pending.remove(fut)


def test_call_service_sends_a_query_again_while_its_reply_is_lost_and_gives_up_at_its_timeout() -> None:
    waited: list[float] = []
    cli = _LossyClient(lost=2)
    assert call_service(cli, "q", lambda fut, s: waited.append(s), timeout=10.0, attempt=0.01) == "answer to #3"
    assert cli.sent == ["q", "q", "q"] and len(cli.pending) == 1  # the lost ones forgotten, not left pending
    assert waited and all(s <= 0.01 for s in waited)
    cli = _LossyClient(lost=10**9)
    assert call_service(cli, "q", lambda fut, s: None, timeout=0.05, attempt=0.01) is None
    assert len(cli.sent) >= 2 and not cli.pending
