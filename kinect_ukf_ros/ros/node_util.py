"""What every node of this package shares: the main loop, parameter declaration, QoS."""

from __future__ import annotations

import inspect
import os
import signal
import sys
from collections.abc import Callable
from contextlib import contextmanager
from typing import Any

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from . import param_checks
from .param_checks import Spec

#: Per-frame topics: reliable, deep enough for a calibration burst at up to 6x real time (a chain releases its
#: whole calibration window, 1 s of input, at once) and for a slow subscriber to catch up; the chain states,
#: which every frame must cross, are deeper (STATE_QOS).
FRAME_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=200,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
#: The chains' states (kinect_ukf/<chain>/state, filter -> merger): as FRAME_QOS but 1000 deep. A filter
#: releases its calibration window (1 s of input) at once: 30 states at 30 Hz, 300 in a replay at 10x, which
#: overflowed 200 before the merger took the first one (lost uncounted: before the first state taken, a loss
#: looks like a late join). 1000 holds 3 s of input at 10x.
STATE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1000,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
#: The input skeleton stream: sensor data QoS (best effort, REP-2003), which matches reliable and
#: best-effort publishers alike; as deep as FRAME_QOS, so a loaded machine or a bag played fast loses no
#: frame to the queue (30 deep lost 9 of 154 frames at 2x under load 21). After a burst the filter then works
#: through up to 200 old frames (2.45 s after a burst of 2000; 0.90 s with depth 30): the depth, reliability
#: and history are parameters (qos_overrides./<topic>.subscription.*).
SENSOR_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=200,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)
#: Services: a request queue deep enough that many concurrent callers are all answered (the
#: default depth of 10 answered 10-12 of 100 concurrent ~/reset calls).
SERVICE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1000,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
#: Status topics: the latest one is kept for late joiners.
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)


class StartupError(Exception):
    """A node cannot start; ``str()`` is the one-line reason it logs before exiting with ``code``
    (1: something outside is missing; 2: a bad parameter)."""

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.code = code


#: Names rclpy declares on every node itself (checked by rclpy, not by a Spec here).
_RCLPY_OWN = ("use_sim_time", "start_type_description_service", "qos_overrides.")


def declare(node: Node, name: str, default: Any, description: str, spec: Spec | None = None, **descriptor: Any) -> Any:
    """Declare a parameter with a described ParameterDescriptor (ranges from ``spec``); return its value.

    ``spec`` is kept on the node for :func:`refusal` (run-time changes) and checked here against the
    starting value (a parameter file or ``-p``): a bad one raises :class:`StartupError` (exit 2).
    """
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

    d = ParameterDescriptor(name=name, description=description, **descriptor)
    if spec is not None:
        if spec.kind is float and spec.lo is not None:
            d.floating_point_range = [FloatingPointRange(from_value=float(spec.lo), to_value=float(spec.hi), step=0.0)]
        elif spec.kind is int and spec.lo is not None:
            d.integer_range = [IntegerRange(from_value=int(spec.lo), to_value=int(spec.hi), step=1)]
        if spec.choices is not None:
            d.additional_constraints = "one of: " + ", ".join(repr(c) for c in spec.choices)
        if not hasattr(node, "_param_specs"):
            node._param_specs = {}
        node._param_specs[name] = spec
    try:
        node.declare_parameter(name, default, d)
    except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
        raise StartupError(f"parameter {name}: {exc}", code=2) from None
    value = node.get_parameter(name).value
    reason = param_checks.check(name, value, spec) if spec is not None else None
    if reason:
        raise StartupError(f"parameter {reason}", code=2)
    return value


def declare_drop_log_period(node: Node) -> float:
    """Declare ``drop_log_period_s``, the parameter of each node that logs its dropped messages
    (:class:`.drops.DropLog`); return its value."""
    return declare(
        node,
        "drop_log_period_s",
        10.0,
        "Repeated drops of one reason are logged at most once per this period (s), with their count.",
        param_checks.number(0.0, 86400.0),
        read_only=True,
    )


def refusal(node: Node, params) -> str | None:
    """Why a SetParameters change of ``params`` must be refused (first reason), or None.

    Checks each parameter's name (no empty or undeclared name "succeeds") and its value against the
    Spec it was declared with; profile values are left to the node (param_checks.check_profile_value).
    """
    specs = getattr(node, "_param_specs", {})
    for p in params:
        if not p.name:
            return "a parameter needs a name (got an empty one)"
        if p.name in specs:
            reason = param_checks.check(p.name, p.value, specs[p.name])
            if reason:
                return reason
        elif (
            not p.name.startswith(_RCLPY_OWN) and not p.name.startswith("profiles.") and not node.has_parameter(p.name)
        ):
            return f"no parameter named {p.name!r} on this node"
    return None


#: Environment variable naming the executor every node spins (:data:`EXECUTORS`); unset or empty:
#: :data:`DEFAULT_EXECUTOR`.
EXECUTOR_ENV = "KINECT_UKF_EXECUTOR"
#: ``events``: rclpy.experimental.EventsExecutor; ``single``: rclpy's SingleThreadedExecutor.
EXECUTORS = ("events", "single")
#: The EventsExecutor: about a quarter less CPU per frame for the graph (docs/speed.md, docs/decisions.md).
DEFAULT_EXECUTOR = "events"


def executor_name(environ=None) -> str:
    """The executor named by :data:`EXECUTOR_ENV` in ``environ`` (default ``os.environ``); a
    :class:`StartupError` (exit 2) for a name not in :data:`EXECUTORS`."""
    import os

    name = (os.environ if environ is None else environ).get(EXECUTOR_ENV, "") or DEFAULT_EXECUTOR
    if name not in EXECUTORS:
        raise StartupError(f"{EXECUTOR_ENV}={name!r}: expected one of {', '.join(EXECUTORS)}", code=2)
    return name


def make_executor(name: str = DEFAULT_EXECUTOR, context=None):
    """The executor of a node on ``context`` (None: rclpy's default): ``single`` (rclpy's
    SingleThreadedExecutor) or ``events`` (rclpy's experimental EventsExecutor; see docs/decisions.md)."""
    if name == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor(context=context)


#: Environment variable naming a folder: each node (and the driver's replay thread) then runs under
#: cProfile with the thread's CPU clock and writes ``<folder>/<label>.<pid>.prof`` as it stops (a developer
#: tool, docs/speed.md; unset or empty: no profiler).
PROFILE_ENV = "KINECT_UKF_PROFILE"


@contextmanager
def profiled(label: str, environ=None):
    """Profile the calling thread while inside, when :data:`PROFILE_ENV` names a folder (in ``environ``,
    default ``os.environ``): cProfile timed by ``time.thread_time`` (CPU, so waiting costs nothing),
    the stats written on leaving to ``<folder>/<label>.<pid>.prof`` (``pstats`` reads them)."""
    folder = (os.environ if environ is None else environ).get(PROFILE_ENV, "")
    if not folder:
        yield
        return
    import cProfile
    import time

    prof = cProfile.Profile(time.thread_time)
    prof.enable()
    try:
        yield
    finally:
        prof.disable()
        os.makedirs(folder, exist_ok=True)
        prof.dump_stats(os.path.join(folder, f"{label}.{os.getpid()}.prof"))


def with_message_info(callback: Callable[[Any, Any], None]) -> Callable[..., None]:
    """``callback(msg, info)`` as a subscription callback that every executor calls with the message
    info: rclpy's stock executors call it as ``(msg, info)``, the EventsExecutor of rclpy 7.1 (Jazzy)
    with one ``(msg, info)`` tuple (a plain two-argument function then fails in it with SystemError)."""

    def on_message(msg, info=None, /):
        if info is None and type(msg) is tuple:
            msg, info = msg
        callback(msg, info)

    # rclpy passes the info to a callback that cannot be called with one argument only.
    on_message.__signature__ = inspect.Signature(
        [inspect.Parameter(n, inspect.Parameter.POSITIONAL_ONLY) for n in ("msg", "info")]
    )
    return on_message


def run(node_factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Init rclpy, build the node, spin until Ctrl-C / SIGTERM or ``node.done``, shut down.

    Returns the exit code: 0 on a clean shutdown, else ``node.exit_code`` (a node that cannot
    start logs one error line, sets ``done`` and ``exit_code`` 2). A stop signal at any moment
    of the node's life is a clean stop: rclpy's handlers cover only the time between its init
    and its shutdown, so a SIGINT before them (during rcl_init) or after them (the node ending
    by itself, e.g. a replay's end, as the launcher stops the graph) is caught here, and once
    the node has shut down, further SIGINT/SIGTERM are ignored while the process exits.
    """
    try:
        return _run(node_factory, args)
    except KeyboardInterrupt:
        return 0
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)


#: Seconds between two looks at ``node.done`` while spinning.
DONE_POLL_S = 0.1


def _spin(executor, kind: str, node: Node) -> None:
    """Spin until the node's context shuts down or ``node.done``. The EventsExecutor runs every callback due
    within each :data:`DONE_POLL_S` in one call (its ``spin_once`` returns to Python after each one);
    the SingleThreadedExecutor has no such call and is spun once at a time."""
    if kind == "events":
        from rclpy.task import Future

        never = Future()  # never done: spin_until_future_complete is then "spin for timeout_sec"
        while node.context.ok() and not getattr(node, "done", False):
            executor.spin_until_future_complete(never, timeout_sec=DONE_POLL_S)
        return
    while node.context.ok() and not getattr(node, "done", False):
        executor.spin_once(timeout_sec=DONE_POLL_S)


def _run(node_factory: Callable[[], Node], args: list[str] | None) -> int:
    rclpy.init(args=sys.argv if args is None else args)
    node = executor = None
    code = 0
    try:
        executor_kind = executor_name()
        node = node_factory()
        executor = make_executor(executor_kind)
        executor.add_node(node)
        with profiled(node.get_name()):
            _spin(executor, executor_kind, node)
        code = int(getattr(node, "exit_code", 0))
    except StartupError as exc:
        rclpy.logging.get_logger("kinect_ukf").error(str(exc))
        code = exc.code
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 0
    except Exception:
        # SIGINT/SIGTERM shut the context down from rclpy's signal thread; a callback running at that
        # moment fails on its next publish ("context is invalid"). That is a clean stop, not a crash.
        if rclpy.ok():
            raise
        code = 0
    finally:
        # Stopping now: a further stop signal must not land in the executor's teardown (in the
        # EventsExecutor that is C++, which a KeyboardInterrupt aborts). The executor lets go of the
        # node's entities before they are destroyed, and is gone before rclpy's own handlers go.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        if executor is not None:
            executor.shutdown()
            del executor
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code
