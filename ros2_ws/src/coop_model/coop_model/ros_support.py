"""ROS-side helpers shared by the project's nodes (the one module of coop_model that
imports rclpy; the rest of the package stays ROS-free).

- :class:`ParameterSpec` and :func:`declare_parameters`: every parameter declared with a
  descriptor (description, type, range, read-only), its default taken from the
  project's parameter file so that ``ros2 run`` works without arguments, overrides
  from ``--params-file`` / ``-p`` applied by rclpy as usual.
- :func:`guard_parameter_updates`: run-time changes validated by the node's own
  builder before anything changes; a rejected change leaves everything as it was.
- :func:`spin_until`: spin an executor in the calling thread until told to stop.
- :class:`PolledSubscription`: a subscription no executor sees, read when its owner
  decides (a bounded cost per read, whatever the message rate).
- :func:`run_node`: the ``main()`` of every executable: a bad parameter at start
  exits non-zero with a message naming it; SIGINT/SIGTERM exit cleanly.

Why ``spin_once`` in a loop rather than ``executor.spin()``: with the Jazzy wheels'
``rclpy.experimental.EventsExecutor``, ``spin()`` keeps the interpreter lock while it
waits, so timers stop firing and Python signal handlers never run (measured here:
a 0.5 s timer fired once, SIGINT and SIGTERM were ignored).  ``spin_once`` with a
timeout returns to Python between events: timers keep a 1 kHz period (p99 1.03 ms)
and Ctrl-C works, for about 15 % more per message than ``spin()``.
"""
from __future__ import annotations

import gc
import signal
import sys
import threading
import time
import weakref
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Mapping, Sequence

import rclpy
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from .parameters import (CommandLineParameters, ParameterError, check_parameter_file,
                         default_parameter_file, load_parameter_file, split_ros_arguments)

__all__ = ["ParameterSpec", "SHARED_PARAMETERS", "declare_parameters", "guard_parameter_updates",
           "run_node", "make_executor", "Rejections", "check_values", "spin_until", "Throttle", "DiagnosticsMessage",
           "PolledSubscription"]

_TYPES = {
    "double": ParameterType.PARAMETER_DOUBLE,
    "double_array": ParameterType.PARAMETER_DOUBLE_ARRAY,
    "string": ParameterType.PARAMETER_STRING,
    "bool": ParameterType.PARAMETER_BOOL,
    "integer": ParameterType.PARAMETER_INTEGER,
}


@dataclass(frozen=True)
class ParameterSpec:
    """One declared parameter: name, meaning, type and (for doubles) range."""

    name: str
    description: str
    kind: str = "double"
    read_only: bool = True
    minimum: float | None = None
    maximum: float | None = None
    choices: tuple[str, ...] = ()

    def descriptor(self) -> ParameterDescriptor:
        constraints = f"one of: {', '.join(self.choices)}" if self.choices else ""
        descriptor = ParameterDescriptor(name=self.name, type=_TYPES[self.kind],
                                         description=self.description, read_only=self.read_only,
                                         additional_constraints=constraints)
        if self.kind == "double" and (self.minimum is not None or self.maximum is not None):
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(self.minimum if self.minimum is not None else -sys.float_info.max),
                to_value=float(self.maximum if self.maximum is not None else sys.float_info.max),
                step=0.0)]
        return descriptor


#: The ``/**`` section every node reads (case-study.md sections 1, 3, 5).
SHARED_PARAMETERS: tuple[ParameterSpec, ...] = (
    ParameterSpec("gravity", "gravitational acceleration g0 along -y [m/s^2]", minimum=0.0),
    ParameterSpec("control_period", "control and simulation period [s]", minimum=1e-6, maximum=1.0),
    ParameterSpec("arm.link_lengths", "link lengths L_k of each arm [m]", "double_array"),
    ParameterSpec("arm.link_com", "joint to centre of mass distances l_ck [m]", "double_array"),
    ParameterSpec("arm.link_mass", "link masses m_k [kg]", "double_array"),
    ParameterSpec("arm.link_inertia", "link inertias I_k about the centre of mass [kg m^2]",
                  "double_array"),
    ParameterSpec("arm1_base", "world position of arm 1's first joint (x, y) [m]", "double_array"),
    ParameterSpec("arm2_base", "world position of arm 2's first joint (x, y) [m]", "double_array"),
    ParameterSpec("object.mass", "object mass m_o [kg]", minimum=0.0),
    ParameterSpec("object.inertia", "object moment of inertia I_o [kg m^2]", minimum=0.0),
    ParameterSpec("object.radius", "nominal object radius, as the IK and controller believe [m]",
                  minimum=0.0),
    ParameterSpec("initial.joint_positions", "nominal initial configuration q(0) [rad]",
                  "double_array"),
    ParameterSpec("initial.object_pose", "initial object pose (x, y, phi) [m, m, rad]",
                  "double_array"),
    ParameterSpec("gains.kp", "joint-space law (10) stiffness diag K_p [N m/rad]", "double_array"),
    ParameterSpec("gains.kd", "damping diag K_D of both laws [N m s/rad]", "double_array"),
    ParameterSpec("gains.k_object", "object-space law (15) stiffness diag K [N/m, N/m, N m/rad]",
                  "double_array"),
    ParameterSpec("gains.kf", "object_space_force law: internal-force proportional gain diag "
                  "(fx, fy, mz) [N/N]", "double_array"),
    ParameterSpec("gains.ki", "object_space_force law: internal-force integral gain diag [1/s]",
                  "double_array"),
    ParameterSpec("gains.force_integral_limit", "object_space_force law: anti-windup clamp of "
                  "the integral (fx, fy, mz) [N, N, N m]", "double_array"),
    ParameterSpec("gains.squeeze", "object_space_force law: desired squeeze, normal force along "
                  "the grasp axis (> 0 compresses) [N]"),
)


#: the command-line parameter sources of each context started by :func:`run_node`
_COMMAND_LINES: "weakref.WeakKeyDictionary[Any, CommandLineParameters]" = weakref.WeakKeyDictionary()


def _coerce(spec: ParameterSpec, value: Any, source: str) -> Any:
    """``value`` as the spec's type, or a ParameterError naming the parameter and the
    source (an integer for a double is refused, as ROS 2 does)."""
    if spec.kind.endswith("_array") and isinstance(value, (list, tuple)):
        items = list(value)
        if spec.kind == "double_array" and all(isinstance(v, float) for v in items):
            return items
        kinds = sorted({type(v).__name__ for v in items})
        raise ParameterError(f"parameter '{spec.name}' ({source}) must be a list of floats, got "
                             f"{items!r} ({' and '.join(kinds) or 'empty'}); write every value "
                             f"with a decimal point, e.g. 25.0")
    expected = {"double": float, "string": str, "bool": bool, "integer": int}.get(spec.kind)
    if expected is None or type(value) is not expected:
        raise ParameterError(f"parameter '{spec.name}' ({source}) must be a "
                             f"{spec.kind.replace('_', ' ')}, got {value!r}")
    return value


def check_values(specs: Iterable[ParameterSpec], values: Mapping[str, Any], source: str) -> None:
    """Check the types of ``values`` (from ``source``, e.g. a parameter file) against
    ``specs`` before they are handed to a node: the same rule and message as at start."""
    by_name = {spec.name: spec for spec in specs}
    for name, value in values.items():
        if name in by_name:
            _coerce(by_name[name], value, source)


def declare_parameters(node: Node, specs: Iterable[ParameterSpec], section: str) -> dict[str, Any]:
    """Declare ``specs`` on ``node``, each with its descriptor.

    Precedence, lowest first (the ROS 2 rule): the project's parameter file (its ``/**``
    section and the node's own ``section``, e.g. ``coop_sim``: named by the node class,
    so that a node renamed with ``-r __node:=...`` still finds its defaults), then the
    command line's ``--params-file`` files and ``-p`` values in command-line order (for
    executables started by :func:`run_node`), then ``parameter_overrides`` given to the
    node's constructor.

    Returns the values in force.  A value of the wrong type, or outside its range, is
    a ParameterError naming the parameter.
    """
    defaults = load_parameter_file(default_parameter_file(), section)
    command_line = _COMMAND_LINES.get(node.context)
    given = command_line.resolve(node.get_name(), node.get_namespace()) if command_line else {}
    if "use_sim_time" in given:
        try:
            node.set_parameters([rclpy.parameter.Parameter("use_sim_time",
                                                           value=_coerce(_USE_SIM_TIME, *given["use_sim_time"]))])
        except ParameterException as exc:
            raise ParameterError(f"parameter 'use_sim_time': {exc}") from None
    values: dict[str, Any] = {}
    for spec in specs:
        if spec.name not in defaults:
            raise ParameterError(f"parameter '{spec.name}' is missing from {default_parameter_file()}")
        value = _coerce(spec, *given[spec.name]) if spec.name in given else defaults[spec.name]
        try:
            value = node.declare_parameter(spec.name, value, spec.descriptor()).value
        except ParameterException as exc:
            raise ParameterError(f"parameter '{spec.name}': {exc}") from None
        values[spec.name] = list(value) if spec.kind.endswith("_array") else value
    return values


_USE_SIM_TIME = ParameterSpec("use_sim_time", "follow /clock", "bool")


class Rejections:
    """Counts of refused inputs of one kind (parameter changes, references, goals) and
    the newest reason, for a node's ``diagnostics``."""

    def __init__(self) -> None:
        self.count = 0
        self.last = ""

    def add(self, reason: str) -> None:
        self.count += 1
        self.last = reason


def _descriptor_refusal(node: Node, parameter: rclpy.parameter.Parameter) -> str | None:
    """Why rclpy will refuse ``parameter`` from its descriptor (read-only, type,
    range) before any callback of ours runs, or None."""
    if not node.has_parameter(parameter.name):
        return None
    descriptor = node.describe_parameter(parameter.name)
    if descriptor.read_only:
        return f"parameter '{parameter.name}' is read-only"
    if parameter.type_.value != descriptor.type:
        return (f"parameter '{parameter.name}' must be of type "
                f"{rclpy.parameter.Parameter.Type(descriptor.type).name}, got {parameter.type_.name}")
    for bounds in descriptor.floating_point_range:
        value = parameter.value
        if isinstance(value, float) and not bounds.from_value <= value <= bounds.to_value:
            return (f"parameter '{parameter.name}' must lie in [{bounds.from_value:g}, "
                    f"{bounds.to_value:g}], got {value!r}")
    return None


def guard_parameter_updates(node: Node, values: dict[str, Any],
                            apply: Callable[[Mapping[str, Any]], None],
                            on_refusal: Callable[[], None] | None = None) -> Rejections:
    """Validate run-time parameter changes before they take effect.

    ``apply(candidate)`` gets every current value with the requested changes on top;
    it must raise ParameterError/ValueError without side effects when the candidate is
    bad, else adopt it.  A rejected change is logged and reported back to the caller
    (``ros2 param set`` prints the reason); nothing changes.  Every refusal, rclpy's
    own (read-only, type, range) included, is counted in the returned
    :class:`Rejections`, and ``on_refusal()`` runs right after it so the node can
    report it.
    """
    rejections = Rejections()

    def refuse(reason: str) -> None:
        node.get_logger().warning(f"rejected parameter change: {reason}")
        rejections.add(reason)
        if on_refusal is not None:
            on_refusal()

    def pre_set(parameters: list) -> list:
        for parameter in parameters:
            reason = _descriptor_refusal(node, parameter)
            if reason is not None:
                refuse(reason)
        return parameters

    def on_set(parameters: Sequence[rclpy.parameter.Parameter]) -> SetParametersResult:
        known = [p for p in parameters if p.name in values]
        if not known:
            return SetParametersResult(successful=True)
        candidate = dict(values)
        for parameter in known:
            value = parameter.value
            candidate[parameter.name] = list(value) if isinstance(value, (list, tuple)) or \
                hasattr(value, "tolist") else value
        try:
            apply(candidate)
        except (ParameterError, ValueError) as exc:
            refuse(str(exc))
            return SetParametersResult(successful=False, reason=str(exc))
        values.update(candidate)
        for parameter in known:
            node.get_logger().info(f"parameter '{parameter.name}' set to {candidate[parameter.name]!r}")
        return SetParametersResult(successful=True)

    node.add_pre_set_parameters_callback(pre_set)
    node.add_on_set_parameters_callback(on_set)
    return rejections


class DiagnosticsMessage:
    """A diagnostic_msgs/DiagnosticArray holding one status, built once and refilled:
    building ~20 KeyValues costs ~150 us, refilling their values a tenth of that,
    which matters every 100 steps of a 1 kHz loop."""

    def __init__(self, name: str, hardware_id: str) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        self._status = DiagnosticStatus(name=name, hardware_id=hardware_id)
        self._array = DiagnosticArray(status=[self._status])
        self._keys: tuple[str, ...] = ()
        self._pairs: list = []

    def fill(self, stamp, level: bytes, message: str, values: Mapping[str, str]):
        """The message with this stamp, level, message and ``values`` as KeyValues."""
        keys = tuple(values)
        if keys != self._keys:
            from diagnostic_msgs.msg import KeyValue
            self._pairs = [KeyValue(key=key) for key in keys]
            self._status.values = self._pairs
            self._keys = keys
        for pair, value in zip(self._pairs, values.values()):
            pair.value = value
        self._status.level, self._status.message = level, message
        self._array.header.stamp = stamp
        return self._array


class Throttle:
    """At most one ``ready()`` per ``period`` wall seconds.  For log lines on hot paths:
    rclpy's own ``throttle_duration_sec`` inspects the caller's source on every call
    (about 0.2 ms here), which a storm of bad messages turns into the bottleneck."""

    def __init__(self, period: float = 1.0) -> None:
        self.period = float(period)
        self._next = 0.0

    def ready(self) -> bool:
        now = time.monotonic()
        if now < self._next:
            return False
        self._next = now + self.period
        return True


class PolledSubscription:
    """A raw subscription drained on demand instead of by an executor.

    An executor pays ~100-200 us of Python per message here, so a topic flooded
    faster than that starves every other callback of its process (a 10 kHz storm on
    ``effort_commands`` stopped the simulator's 1 kHz timer).  This subscription
    lives on a private node that is never added to an executor: DDS keeps the newest
    ``depth`` messages (KEEP_LAST, the older ones are dropped outside Python) and
    :meth:`take_all` returns them, oldest first, at about 10-15 us each (3 us when
    empty).  The reader's cost per call is thus at most ``depth`` takes.

    ``topic`` is resolved by ``owner`` (its namespace and remappings apply); the
    private node is named ``<owner>_<suffix>`` in the owner's namespace.
    """

    def __init__(self, owner: Node, msg_type: type, topic: str, qos, suffix: str) -> None:
        from rclpy.qos import HistoryPolicy
        if qos.history != HistoryPolicy.KEEP_LAST or qos.depth < 1:
            raise ValueError(f"a polled subscription needs KEEP_LAST history with depth >= 1 "
                             f"(its bound per read), got {qos.history.name} depth {qos.depth}")
        resolved = owner.resolve_topic_name(topic)
        # no services on a node that never spins (a call would never be answered)
        self._node = Node(f"{owner.get_name()}_{suffix}", namespace=owner.get_namespace(),
                          context=owner.context, use_global_arguments=False,
                          start_parameter_services=False, enable_rosout=False,
                          parameter_overrides=[rclpy.parameter.Parameter(
                              "start_type_description_service", value=False)])
        self._subscription = self._node.create_subscription(msg_type, resolved, lambda _: None, qos,
                                                            raw=True)
        self.topic = resolved
        self.depth = qos.depth

    def take_all(self) -> list[tuple[bytes, dict]]:
        """Every message received since the last call (at most ``depth``), oldest
        first, as (serialized CDR bytes, message info with ``received_timestamp`` ns)."""
        handle, msg_type = self._subscription.handle, self._subscription.msg_type
        taken = []
        with handle:
            for _ in range(self.depth):
                item = handle.take_message(msg_type, True)
                if item is None:
                    break
                taken.append(item)
        return taken

    def destroy(self) -> None:
        self._node.destroy_node()


def make_executor(context=None):
    """The events executor (about 6x cheaper per message here than the default one)."""
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=context)


def spin_until(executor, stop: Callable[[], bool], context=None, timeout: float = 0.02) -> None:
    """Run callbacks in this thread until ``stop()`` is true or the context shuts down."""
    while not stop() and rclpy.ok(context=context):
        executor.spin_once(timeout_sec=timeout)


def _one_line(exc: BaseException) -> str:
    """An rcl error as one line (its text carries a C backtrace after the message)."""
    text = str(exc).strip().splitlines()
    return text[0].rstrip(",. ") if text else type(exc).__name__


def run_node(factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Create the node, spin it until SIGINT/SIGTERM, shut down cleanly.

    The command line's ``--params-file`` files are checked first (readable, YAML, no
    unknown section or key) and its parameters resolved by the ROS 2 rule
    (:func:`declare_parameters`).  Returns 0 on a clean exit, 1 when the node cannot
    start (a bad parameter, file or ROS argument: one line names it); a node that sets
    its attribute ``exit_code`` (not None) ends the process with that status.
    """
    argv = list(sys.argv if args is None else args)
    try:
        rcl_args, command_line = split_ros_arguments(argv)
        for path in command_line.files:
            check_parameter_file(path)
    except ParameterError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    try:
        rclpy.init(args=rcl_args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # rcl's UnknownROSArgsError / RCLError: bad ROS arguments
        if type(exc).__name__ == "UnknownROSArgsError":
            unknown = [a for a in rcl_args if a.startswith("-") and a in str(exc)]
            print(f"error: unknown ROS argument(s) {', '.join(unknown) or _one_line(exc)} (known: "
                  f"-p name:=value, --params-file FILE, -r from:=to, --log-level LEVEL, "
                  f"-e ENCLAVE)", file=sys.stderr)
        else:
            print(f"error: bad ROS arguments: {_one_line(exc)}", file=sys.stderr)
        return 1
    _COMMAND_LINES[rclpy.get_default_context()] = command_line
    stopping = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stopping.set())
    try:
        try:
            node = factory()
        except (ParameterError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        executor = make_executor()
        executor.add_node(node)
        # what start-up built (~130k objects) is permanent: a full collection walked it
        # in ~40 ms (40 missed 1 kHz periods), after the freeze it costs ~0
        gc.freeze()
        try:
            spin_until(executor, lambda: stopping.is_set() or getattr(node, "exit_code", None) is not None)
        finally:
            executor.remove_node(node)
            node.destroy_node()
    finally:
        rclpy.try_shutdown()
    return int(getattr(node, "exit_code", None) or 0)
