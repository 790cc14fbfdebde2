"""Node plumbing shared by every MarineFormer node (needs rclpy).

* :func:`msg_class` — the Python class of a ``pkg/msg/Type`` name (or a topic key of
  :data:`marineformer.contract.topics.MSG_TYPES`).
* :func:`collect_between_steps` — Python's collector, run where a node says (after a command
  went out) instead of wherever an allocation trips it, inside a step.
* :func:`run_node` — the Jazzy ``main`` idiom: ``rclpy.init`` → work (by default spin, in
  waits of at most :data:`SPIN_PERIOD_S`, until the context is shut down)
  → ``KeyboardInterrupt`` / ``ExternalShutdownException`` end it quietly, and so does an
  error raised by a callback that ran while the context was being shut down (rclpy's
  signal handler invalidates the context before the executor stops, so a timer that
  publishes at that moment raises "publisher's context is invalid") → the node's
  ``close()`` if it has one, ``destroy_node()`` and ``rclpy.try_shutdown()``.
  A node that cannot start (a bad parameter, a missing or wrong checkpoint, an existing
  output) ends with one line on stderr, ``<executable>: <what to fix>``, and exit status 2:
  no traceback. With ``own_signals`` SIGINT and SIGTERM raise ``KeyboardInterrupt`` in the main
  thread instead, the context stays valid, and ``close()`` can still publish (policy_node's stop
  command).
"""

from __future__ import annotations

import gc
import importlib
import os
import signal
import sys
import time
from collections.abc import Callable
from typing import Any

from marineformer.contract import topics

__all__ = [
    "SPIN_PERIOD_S", "START_FAILED", "call_service", "collect_between_steps", "declare", "msg_class", "run_node",
]  # fmt: skip

START_FAILED = 2
"""Exit status of a node that could not start (its one-line reason is on stderr)."""

SPIN_PERIOD_S = 0.1
"""Longest wait of the default spin: how late a node notices that a signal shut its context down."""


def collect_between_steps() -> None:
    """Run the collection Python's collector is due for (the same generation its thresholds pick), now.

    A process that calls ``gc.disable()`` and then this between steps (policy_node after each command,
    bench/ros_latency.py outside its timed window) keeps the collections off the step path: the
    policy node's young-generation collections took 0.1 ms, its middle-generation ones 1.5 ms, and
    they landed inside a step wherever an allocation tripped them (issue 55.5)."""
    c0, c1, c2 = gc.get_count()
    t0, t1, t2 = gc.get_threshold()
    if c0 >= t0:
        gc.collect(2 if c1 >= t1 and c2 >= t2 else 1 if c1 >= t1 else 0)


def call_service(
    client: Any,
    request: Any,
    spin_until: Callable[[Any, float], object],
    timeout: float,
    attempt: float = 2.0,
) -> Any:
    """The answer of ``client`` to ``request``, sent again every ``attempt`` s that it goes unanswered,
    until ``timeout`` s have passed (then None). Only for a request that may be sent twice (a query).

    A client made just before its call can be told the service is ready (its request is matched) while
    the server does not yet know the client's reply reader; the DDS drops that reply and the future
    never completes (ros2/rmw_fastrtps#390, ros2/rmw_cyclonedds#187: more often on a loaded machine,
    where discovery is slow). A second request, once discovery is through, is answered.
    ``spin_until(future, seconds)`` spins the client's node until the future is done or the time is up.
    """
    end = time.monotonic() + timeout
    while (left := end - time.monotonic()) > 0:
        future = client.call_async(request)
        spin_until(future, min(attempt, left))
        if future.done() and future.result() is not None:
            return future.result()
        client.remove_pending_request(future)
    return None


def msg_class(name: str) -> type:
    """``"sensor_msgs/msg/LaserScan"`` (or a topic key such as ``topics.SONAR``) → the class."""
    type_name = topics.MSG_TYPES.get(name, name)
    pkg, _, cls = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), cls)


def declare(
    node: Any,
    name: str,
    default: Any,
    description: str,
    *,
    read_only: bool = True,
    low: float | None = None,
    high: float | None = None,
    constraints: str = "",
) -> Any:
    """Declare a parameter with its ``ParameterDescriptor`` (what ``ros2 param describe`` shows: the
    description, ``read_only`` for start-up-only ones, a range for numbers, ``constraints`` in words);
    returns its value."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    d = ParameterDescriptor(description=description, read_only=read_only, additional_constraints=constraints)
    if low is not None and high is not None:
        if isinstance(default, float):
            d.floating_point_range = [
                FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)
            ]
        elif isinstance(default, int) and not isinstance(default, bool):
            d.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=1)]
    return node.declare_parameter(name, default, d).value


EXECUTOR_ENV = "MARINE_ROS_EXECUTOR"  # "single": rclpy's SingleThreadedExecutor; "events": its EventsExecutor
EXECUTORS = ("single", "events")
DEFAULT_EXECUTOR = "events"


def make_executor() -> Any:
    """The executor the nodes spin in, chosen by ``$MARINE_ROS_EXECUTOR`` (default DEFAULT_EXECUTOR)."""
    kind = os.environ.get(EXECUTOR_ENV, DEFAULT_EXECUTOR) or DEFAULT_EXECUTOR
    if kind not in EXECUTORS:
        raise ValueError(f"{EXECUTOR_ENV}={kind!r} is invalid: allowed {', '.join(EXECUTORS)}")
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor()


def node_help(make_node: Any) -> str:
    """``EXE --help``: the node's docstring and its parameters as its params file lists them (every
    declared parameter with its default and what it does; tested), without starting the node."""
    module = importlib.import_module(make_node.__module__)
    pkg = make_node.__module__.split(".")[0]
    exe = make_node.__module__.split(".")[-1]
    doc = (module.__doc__ or "").strip()
    try:
        from ament_index_python.packages import get_package_share_directory

        params = os.path.join(get_package_share_directory(pkg), "config", f"{exe}.yaml")
    except Exception:  # noqa: BLE001 - not installed: the source tree's file
        params = os.path.join(os.path.dirname(module.__file__ or ""), "..", "config", f"{exe}.yaml")
    lines = [doc, ""]
    if os.path.isfile(params):
        body = [ln for ln in open(params).read().splitlines() if ln.startswith("    ") and ":" in ln]
        lines += [f"Parameters (the defaults; -p NAME:=VALUE, or --params-file {os.path.normpath(params)}):"]
        lines += ["  " + ln.strip() for ln in body]
    lines += ["", f"usage: ros2 run {pkg} {exe} [--ros-args -p NAME:=VALUE ... | --params-file FILE]"]
    return "\n".join(lines)


def _wants_help(args: list[str] | None) -> bool:
    """``-h`` / ``--help`` among the program's own arguments (those before any ``--ros-args``)."""
    argv = sys.argv[1:] if args is None else list(args)
    own = argv[: argv.index("--ros-args")] if "--ros-args" in argv else argv
    return any(a in ("-h", "--help") for a in own)


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def run_node(
    make_node: Callable[[], Any],
    work: Callable[[Any], None] | None = None,
    args: list[str] | None = None,
    own_signals: bool = False,
) -> None:
    """Create the node with ``make_node()`` and run ``work(node)`` (default: spin until shutdown).
    ``-h`` / ``--help`` prints :func:`node_help` and exits without starting the node. ``own_signals``:
    SIGINT and SIGTERM end the spin as a ``KeyboardInterrupt`` with the context still up (not rclpy's
    handler, which shuts it down at once), so the node's ``close()`` may still publish."""
    import rclpy
    from rclpy.exceptions import NameValidationException, ParameterException
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    if _wants_help(args):
        print(node_help(make_node))
        raise SystemExit(0)
    if own_signals:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        signal.signal(signal.SIGINT, _raise_interrupt)
        signal.signal(signal.SIGTERM, _raise_interrupt)
    else:
        rclpy.init(args=args)
    node = None
    try:
        try:
            node = make_node()
            executor = make_executor() if work is None else None
        except (ValueError, OSError, ParameterException, NameValidationException) as exc:
            # bad input at start-up (the core's errors are ValueErrors): one line that says what to fix
            prog = os.path.basename(sys.argv[0]) or "node"
            print(f"{prog}: {type(exc).__name__}: {exc}".replace("\n", " "), file=sys.stderr)
            raise SystemExit(START_FAILED) from None
        if executor is not None:
            executor.add_node(node)
            # spin_once with a timeout, not spin(): rclpy's SIGINT/SIGTERM handler shuts the
            # rcl context down from its own thread without waking a wait that has already
            # begun, so spin() of a node that receives nothing more (the recorder after the
            # simulator stopped) can block forever; the timeout bounds the stop to SPIN_PERIOD_S
            while executor.context.ok():
                executor.spin_once(timeout_sec=SPIN_PERIOD_S)
        else:
            assert work is not None
            work(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():  # a real failure while running
            raise
        # the context was shut down (SIGINT / SIGTERM) under a running callback: a normal stop
    finally:
        if node is not None:
            try:
                close_node(node)
            except KeyboardInterrupt:  # a second Ctrl-C while closing: leave at once
                pass
        rclpy.try_shutdown()


def close_node(node: Any) -> None:
    """The node's own ``close()`` (a recorder closes its bag), then ``destroy_node()``."""
    close = getattr(node, "close", None)
    if callable(close):
        close()
    node.destroy_node()
