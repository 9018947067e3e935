"""Every parameter of the project, declared once (the one source of truth).

Each :class:`Parameter` gives its name, type, unit, default, range or choices, the
nodes on which it may change at run time, and its description.  From this table
come the shipped parameter file (:func:`parameter_file_text`, checked against
``coop_bringup/config/case_study.yaml`` by a test), the node declarations (the
descriptors of ``coop_ros.parameters``), the validation (:func:`validate`, also
behind every ``from_parameters`` builder) and the parameter reference
(:func:`reference_markdown`, checked against ``docs/parameters.md``).

Sections follow ROS 2 parameter files: ``/**`` holds what every node reads (the
two-arm system, the nominal object, the gains; docs/theory.md), each node section
its own parameters.  Units are SI, angles in radians.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

from .choices import did_you_mean
from .joints import JOINT_NAMES

__all__ = ["Parameter", "SHARED", "NODES", "SECTIONS", "RENAMED", "parameters_of", "lookup",
           "defaults", "validate", "unknown_keys", "parameter_file_text", "reference_markdown"]

KINDS = ("double", "double_array", "string", "string_array", "bool", "integer")
MODES = ("lock_step", "real_time")
#: a ROS 2 topic name, absolute, relative or private (rcl's rules)
_TOPIC = re.compile(r"(/|~/)?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*")
#: how the simulator takes its commands (coop_sim ``command_interface``)
COMMAND_INTERFACES = ("joint_state", "group")


@dataclass(frozen=True)
class Parameter:
    """One declared parameter.

    ``minimum``/``maximum`` bound every value (inclusive); ``positive`` asks for
    every value > 0; ``choices`` of a string are its allowed values, of a string
    array the names it must order (each once).  ``size`` of an array: a number, ``"links"`` (one per link of
    an arm) or ``"joints"`` (one per joint of both arms).  ``mutable_on``: the
    nodes that accept a change at run time (elsewhere it is read-only).
    """

    name: str
    kind: str
    default: Any
    unit: str
    description: str
    minimum: float | None = None
    maximum: float | None = None
    positive: bool = False
    size: int | str | None = None
    choices: tuple[str, ...] = ()
    mutable_on: tuple[str, ...] = ()
    #: a string that names a ROS topic (empty: none)
    topic: bool = False
    #: a string that lists cores of this machine (a Linux CPU list; empty: none)
    cpus: bool = False

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"parameter {self.name}: unknown kind {self.kind!r}")

    def expected_size(self, links: int) -> int | None:
        """The array length for arms of ``links`` links (None: any non-empty length)."""
        if self.size == "links":
            return links
        if self.size == "joints":
            return 2 * links
        return self.size

    def check(self, value: Any, links: int = 3, source: str = "") -> Any:
        """``value`` if it fits this declaration (as float, list of floats, str or
        bool), else a ParameterError naming the parameter, the rule and the value."""
        from .parameters import ParameterError
        where = f" ({source})" if source else ""
        label = f"parameter '{self.name}'{where}"
        if self.kind == "bool":
            if not isinstance(value, bool):
                raise ParameterError(f"{label} must be true or false, got {value!r}")
            return value
        if self.kind == "string":
            if not isinstance(value, str):
                raise ParameterError(f"{label} must be a string, got {value!r}")
            if self.choices and value not in self.choices:
                raise ParameterError(f"{label} must be one of {', '.join(self.choices)}; got {value!r}")
            if self.topic and value and not _TOPIC.fullmatch(value):
                raise ParameterError(f"{label} must be a ROS topic name (tokens of letters, digits "
                                     f"and _, not starting with a digit, separated by /), got {value!r}")
            if self.cpus:
                _check_cpus(value, label)
            return value
        if self.kind == "string_array":
            if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") \
                    or not all(isinstance(v, str) for v in value):
                raise ParameterError(f"{label} must be a list of strings, got {value!r}")
            items = list(value)
            if self.choices and sorted(items) != sorted(self.choices):
                raise ParameterError(f"{label} must name each of {', '.join(self.choices)} once, "
                                     f"in any order; got {items!r}")
            return items
        if self.kind == "double":
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParameterError(f"{label} must be a number, got {value!r}")
            self._check_numbers([float(value)], label, value)
            return float(value)
        if self.kind == "integer":
            if isinstance(value, bool) or not isinstance(value, int):
                raise ParameterError(f"{label} must be an integer, got {value!r}")
            self._check_numbers([float(value)], label, value)
            return int(value)
        if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
            raise ParameterError(f"{label} must be a list of numbers, got {value!r}")
        items = list(value)
        size = self.expected_size(links)
        if size is not None and len(items) != size:
            per = {"links": " (one per link of 'arm.link_lengths')",
                   "joints": " (one per joint of both arms)"}.get(str(self.size), "")
            raise ParameterError(f"{label} must have {size} values{per}, got {len(items)}: {items!r}")
        if not items:
            raise ParameterError(f"{label} must be a non-empty list of numbers")
        if any(isinstance(v, bool) or not isinstance(v, (int, float)) and not hasattr(v, "dtype")
               for v in items):
            raise ParameterError(f"{label} must hold numbers only, got {items!r}")
        numbers = [float(v) for v in items]
        self._check_numbers(numbers, label, items)
        return numbers

    def _check_numbers(self, numbers: list[float], label: str, shown: Any) -> None:
        from .parameters import ParameterError
        if not all(math.isfinite(v) for v in numbers):
            raise ParameterError(f"{label} must be finite, got {shown!r}")
        if self.positive and any(v <= 0.0 for v in numbers):
            raise ParameterError(f"{label} must be positive, got {shown!r}")
        low = -math.inf if self.minimum is None else self.minimum
        high = math.inf if self.maximum is None else self.maximum
        if any(not low <= v <= high for v in numbers):
            raise ParameterError(f"{label} must lie in [{low:g}, {high:g}], got {shown!r}")


def _check_cpus(value: str, label: str) -> None:
    """A ParameterError unless ``value`` is a CPU list of cores this machine has."""
    from .loop_settings import format_cpu_list, machine_cpus, parse_cpu_list
    from .parameters import ParameterError
    try:
        cores = parse_cpu_list(value)
    except ValueError as exc:
        raise ParameterError(f"{label} must list cores such as '0', '0,1' or '0-1': {exc}") from None
    missing = sorted(set(cores) - set(machine_cpus()))
    if missing:
        raise ParameterError(f"{label} names core(s) {format_cpu_list(missing)} that this machine "
                             f"does not have (it has {format_cpu_list(machine_cpus())}), got {value!r}")


def _p(name: str, kind: str, default: Any, unit: str, description: str, **rules: Any) -> Parameter:
    return Parameter(name, kind, default, unit, description, **rules)


_GAINS_ON = ("coop_controller",)
_Q0 = [math.pi / 2, -math.pi / 2, 0.0, math.pi / 2, math.pi / 2, 0.0]

#: the ``/**`` section: what every node reads
SHARED: tuple[Parameter, ...] = (
    _p("gravity", "double", 9.81, "m/s^2", "gravitational acceleration g0, along -y",
       positive=True),
    _p("control_period", "double", 0.001, "s", "control and simulation period T",
       minimum=1e-6, maximum=1.0, positive=True),
    _p("arm.link_lengths", "double_array", [0.5, 0.3, 0.1], "m", "link lengths L_k of each arm",
       positive=True, size="links"),
    _p("arm.link_com", "double_array", [0.25, 0.15, 0.05], "m",
       "joint to centre of mass distances l_ck (at most L_k)", positive=True, size="links"),
    _p("arm.link_mass", "double_array", [3.0, 2.0, 1.0], "kg", "link masses m_k",
       positive=True, size="links"),
    _p("arm.link_inertia", "double_array", [0.0625, 0.015, 0.0008333333333333334], "kg m^2",
       "link inertias I_k about the centre of mass", positive=True, size="links"),
    _p("arm1_base", "double_array", [0.0, 0.0], "m", "world position (x, y) of arm 1's first joint",
       size=2),
    _p("arm2_base", "double_array", [1.0, 0.0], "m", "world position (x, y) of arm 2's first joint",
       size=2),
    _p("object.mass", "double", 1.0, "kg", "object mass m_o", positive=True),
    _p("object.inertia", "double", 0.05, "kg m^2", "object moment of inertia I_o about its centre",
       positive=True),
    _p("object.radius", "double", 0.1, "m", "nominal object radius: what the IK and the "
       "controller believe", positive=True),
    _p("initial.joint_positions", "double_array", _Q0, "rad",
       "nominal initial configuration q(0) = (q_1, q_2)", size="joints"),
    _p("initial.object_pose", "double_array", [0.5, 0.5, 0.0], "m, m, rad",
       "initial object pose (x, y, phi)", size=3),
    _p("gains.kp", "double_array", [12000.0, 9000.0, 5000.0] * 2, "N m/rad",
       "joint-space law (10): stiffness diag K_p", positive=True, size="joints", mutable_on=_GAINS_ON),
    _p("gains.kd", "double_array", [25.0, 20.0, 15.0] * 2, "N m s/rad",
       "damping diag K_D of laws (10) and (15)", positive=True, size="joints", mutable_on=_GAINS_ON),
    _p("gains.k_object", "double_array", [10000.0] * 3, "N/m, N/m, N m/rad",
       "object-space law (15): stiffness diag K", positive=True, size=3, mutable_on=_GAINS_ON),
    _p("gains.kf", "double_array", [0.2] * 3, "N/N", "object_space_force law: internal-force "
       "proportional gain diag (fx, fy, mz); stable while kf + ki T / 2 < 1", positive=True,
       size=3, mutable_on=_GAINS_ON),
    _p("gains.ki", "double_array", [300.0] * 3, "1/s",
       "object_space_force law: internal-force integral gain diag (fx, fy, mz)", positive=True,
       size=3, mutable_on=_GAINS_ON),
    _p("gains.force_integral_limit", "double_array", [50.0, 50.0, 5.0], "N, N, N m",
       "object_space_force law: anti-windup clamp of the integral (fx, fy, mz)", positive=True,
       size=3, mutable_on=_GAINS_ON),
    _p("gains.squeeze", "double", 0.0, "N", "object_space_force law: desired normal force "
       "along the grasp axis (> 0 compresses)", mutable_on=_GAINS_ON),
    _p("group_command_topic", "string", "", "", "ros2_control's group interface: the controller "
       "also publishes each command as std_msgs/Float64MultiArray here (a "
       "JointGroupEffortController's /<controller_name>/commands), the simulator with "
       "command_interface group takes it (empty: off)", topic=True),
    _p("joints", "string_array", list(JOINT_NAMES), "", "joint order of the group commands (the "
       "JointGroupEffortController's joints)", choices=JOINT_NAMES),
)

#: the loop settings of a node process (coop_model.loop_settings, applied by
#: coop_ros.runtime.run_node before it spins; ros2_control's controller manager's names)
LOOP_SETTINGS: tuple[Parameter, ...] = (
    _p("thread_priority", "integer", 0, "", "SCHED_FIFO priority (1-99) of the node's spinning "
       "thread, in its own process (ros2_control's controller manager uses 50); 0: the default "
       "policy; where the system does not permit it, a warning and normal priority",
       minimum=0, maximum=99),
    _p("lock_memory", "bool", False, "", "lock the node process's memory (mlockall, current and "
       "future pages) so that no page fault stalls its loop; where not permitted, a warning"),
    _p("cpu_affinity", "string", "", "", "cores the node's spinning thread runs on, a CPU list of "
       "this machine: '0', '0,1' or '0-1' (quote a single core on the command line: "
       "-p \"cpu_affinity:='1'\"); empty: any core", cpus=True),
)

#: each node's own section
NODES: dict[str, tuple[Parameter, ...]] = {
    "coop_sim": (
        _p("true_radius", "double", 0.105, "m", "radius of the simulated (true) object",
           positive=True, maximum=10.0),
        _p("mode", "string", "lock_step", "", "lock_step: the simulator owns time and waits for "
           "each answer; real_time: it steps on a wall-clock timer (set the controller's too)",
           choices=MODES),
        _p("duration", "double", 0.0, "s", "simulated seconds to run, then stop (0: until stopped)",
           minimum=0.0, maximum=1e6),
        _p("autostart", "bool", True, "", "start stepping at once (false: wait for ~/start)"),
        _p("wait_for_controller", "bool", True, "", "before its first command, wait for a "
           "controller (on effort_commands, holding a joint_reference) instead of stepping on "
           "the fallback (in real time too: the first state goes out once it is there)"),
        _p("command_interface", "string", "joint_state", "", "joint_state: stamped "
           "sensor_msgs/JointState on effort_commands; group: ros2_control's Float64MultiArray "
           "on group_command_topic (real_time only: it carries no stamp)",
           choices=COMMAND_INTERFACES),
        _p("exit_on_finish", "bool", True, "", "at the end of a run with a duration, print a "
           "summary line and end the process with status 0 (false: stay up)"),
        _p("command_timeout", "double", 1.0, "s", "lock-step: wall seconds to wait for a command "
           "before the fallback", minimum=1e-4, maximum=60.0, positive=True, mutable_on=("coop_sim",)),
        _p("hold_timeout", "double", 0.05, "s", "simulated seconds the last command is held when "
           "commands stop, before braking", minimum=0.0, maximum=10.0, mutable_on=("coop_sim",)),
        _p("brake_damping", "double_array", [25.0, 20.0, 15.0] * 2, "N m s/rad",
           "damping B of the braking fallback, per joint", positive=True, size="joints",
           mutable_on=("coop_sim",)),
        _p("effort_limit", "double_array", [1000.0] * 6, "N m",
           "largest torque magnitude applied per joint (commands are clipped)", positive=True,
           size="joints", mutable_on=("coop_sim",)),
        _p("marker_period", "double", 0.033, "s", "simulated seconds between scene/markers messages",
           minimum=1e-3, maximum=3600.0),
        _p("diagnostics_period", "double", 0.1, "s", "simulated seconds between diagnostics messages",
           minimum=1e-3, maximum=3600.0),
        *LOOP_SETTINGS,
    ),
    "coop_ik": (
        _p("k_clik", "double", 500.0, "1/s", "CLIK gain K_clik (k_clik T < 2.785, RK4's limit)",
           minimum=1e-3, maximum=1e5, mutable_on=("coop_ik",)),
        _p("goal_pose", "double_array", [0.3, 0.3, math.pi / 4], "m, m, rad",
           "object goal (x, y, phi) of the task planned at start", size=3),
        _p("motion_duration", "double", 0.5, "s", "duration of a planned motion (fifth-order "
           "timing law)", minimum=1e-3, maximum=3600.0, mutable_on=("coop_ik",)),
        _p("motion_hold", "double", 1.5, "s", "seconds the CLIK keeps tracking the goal after "
           "each motion (the reference's tail)", minimum=0.0, maximum=3600.0, mutable_on=("coop_ik",)),
        _p("start_delay", "double", 0.0, "s", "delay from start-up to the motion's start",
           minimum=0.0, maximum=3600.0),
    ),
    "coop_controller": (
        _p("control_law", "string", "joint_space", "", "the control law: joint_space (10), "
           "object_space (14)-(15), object_space_force, or any law installed in the "
           "coop_control.laws entry-point group", mutable_on=("coop_controller",)),
        _p("mode", "string", "lock_step", "", "lock_step: answer each state, wrench laws wait for "
           "the state's wrenches; real_time: answer at once (set the simulator's too)",
           choices=MODES),
        _p("soft_start_threshold", "double", 0.02, "rad", "largest joint error taken without a "
           "soft start when the controller takes (back) control", minimum=0.0,
           mutable_on=("coop_controller",)),
        _p("soft_start_time", "double", 0.5, "s", "time over which a soft start's reference shift "
           "dies out", minimum=1e-3, maximum=60.0, mutable_on=("coop_controller",)),
        *LOOP_SETTINGS,
    ),
    # the Foxglove bridge (coop_foxglove): declares only these, not the shared ones
    "coop_foxglove": (
        _p("host", "string", "127.0.0.1", "", "address the Foxglove WebSocket server binds to; "
           "anything but a loopback address (127.x.x.x, ::1, localhost) needs allow_remote"),
        _p("port", "integer", 8765, "", "TCP port of the WebSocket server (0: any free port)",
           minimum=0, maximum=65535),
        _p("allow_remote", "bool", False, "", "allow a host that is not a loopback address: the "
           "graph's topics, parameters and services are then open to the network"),
        _p("sim_time", "bool", True, "", "log times and the server time from /clock (simulated "
           "time, as in the recorded bags); false: the wall-clock receive time"),
        _p("parameter_nodes", "string", "coop_controller", "", "comma-separated nodes whose "
           "parameters the parameter panel shows and sets, through each node's own validation"),
        _p("relay_period", "double", 0.02, "s", "wall seconds between two relays of the subscribed "
           "topics (read in batches, off the executor)", minimum=1e-3, maximum=1.0),
        _p("max_rate", "double", 0.0, "Hz", "most messages per second relayed per topic, the "
           "newest when due and at most one per relay_period (DDS drops the others), except on "
           "/diagnostics, /rosout, /parameter_events and latched topics: a live view of the 1 kHz "
           "topics that slows a lock-step run less; 0: every message", minimum=0.0, maximum=1000.0),
    ),
}

SECTIONS = ("/**",) + tuple(NODES)
#: old names still refused with the new one: (section, old) -> new
RENAMED: dict[tuple[str, str], str] = {("coop_ik", "duration"): "motion_duration",
                                       ("coop_ik", "hold"): "motion_hold"}
#: parameters rclpy declares on every node
ROS_BUILTIN = ("use_sim_time", "start_type_description_service")


def parameters_of(section: str) -> tuple[Parameter, ...]:
    """The parameters a node (or ``/**``) declares: the shared ones, then its own."""
    if section == "/**":
        return SHARED
    if section not in NODES:
        raise KeyError(f"unknown section {section!r}; known: {', '.join(SECTIONS)}")
    return SHARED + NODES[section]


def lookup(section: str, name: str) -> Parameter:
    """The declaration of ``name`` in ``section`` (KeyError if there is none)."""
    for parameter in parameters_of(section):
        if parameter.name == name:
            return parameter
    raise KeyError(name)


def defaults(section: str) -> dict[str, Any]:
    """The shipped values of a section's parameters (flattened names)."""
    return {p.name: (list(p.default) if isinstance(p.default, list) else p.default)
            for p in parameters_of(section)}


def _links(values: Mapping[str, Any]) -> int:
    lengths = values.get("arm.link_lengths", SHARED[2].default)
    try:
        return max(1, len(lengths))
    except TypeError:
        return 3


def validate(section: str, values: Mapping[str, Any], source: str = "",
             *, complete: bool = True, links: int | None = None) -> dict[str, Any]:
    """The section's parameters from ``values``, each checked against its
    declaration (a ParameterError names the first bad one).  ``complete``: every
    declared parameter must be there; else the missing ones are left out.  Array
    sizes follow ``links`` links per arm (default: ``arm.link_lengths`` of
    ``values``, else the shipped arms)."""
    from .parameters import ParameterError
    links = _links(values) if links is None else links
    checked: dict[str, Any] = {}
    for parameter in parameters_of(section):
        if parameter.name not in values:
            if complete:
                raise ParameterError(f"parameter '{parameter.name}' is missing")
            continue
        checked[parameter.name] = parameter.check(values[parameter.name], links, source)
    return checked


def unknown_keys(section: str, keys: Iterable[str]) -> list[str]:
    """One sentence per key of ``section`` that no node declares there, with the
    new name of a renamed one or the nearest known name."""
    if section == "/**":
        known = {p.name for s in SECTIONS for p in parameters_of(s)}
    else:
        known = {p.name for p in parameters_of(section)}
    known |= set(ROS_BUILTIN)
    problems = []
    for key in keys:
        if key in known or key.startswith("qos_overrides."):
            continue
        renamed = RENAMED.get((section, key)) or (section == "/**" and next(
            (new for (_, old), new in RENAMED.items() if old == key), None))
        if renamed:
            problems.append(f"parameter '{key}' in section '{section}' is now called '{renamed}'")
            continue
        problems.append(f"unknown parameter '{key}' in section '{section}'"
                        f"{did_you_mean(key, sorted(known))}")
    return problems


def _yaml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        text = repr(value)
        return text.replace("e", ".0e", 1) if "e" in text and "." not in text else text
    if isinstance(value, list):
        return "[" + ", ".join(_yaml_value(v) for v in value) + "]"
    if isinstance(value, str) and (not value or value.strip() != value or value[0] in "'\"[{&*!|>%@`#"
                                   or ": " in value):
        return "'" + value.replace("'", "''") + "'"
    return str(value)


def parameter_file_text() -> str:
    """The shipped parameter file, generated from this table (ROS 2 layout)."""
    lines = ["# Parameters of the cooperative two-arm case study: generated from",
             "# coop_model/schema.py (python -m coop_model.schema --yaml); do not edit by hand.",
             "# The `/**` section is shared by every node; a node's own section adds to it.",
             "# SI units, radians.  Reference: docs/parameters.md."]
    for section in SECTIONS:
        lines += [f"{section}:", "  ros__parameters:"]
        groups: list[str] = []
        for parameter in parameters_of(section) if section == "/**" else NODES[section]:
            depth = 2
            if "." in parameter.name:
                group, leaf = parameter.name.split(".", 1)
                if group not in groups:
                    groups.append(group)
                    lines.append(f"    {group}:")
                depth = 3
            else:
                leaf = parameter.name
            unit = f" [{parameter.unit}]" if parameter.unit else ""
            lines.append(f"{'  ' * depth}# {parameter.description}{unit}")
            lines.append(f"{'  ' * depth}{leaf}: {_yaml_value(parameter.default)}")
        lines.append("")
    return "\n".join(lines)


def reference_markdown() -> str:
    """The parameter reference (docs/parameters.md), generated from this table."""
    out = ["# Parameter reference", "",
           "Generated from `coop_model/schema.py` (`python -m coop_model.schema --markdown`); "
           "a test checks that this page, the shipped `config/case_study.yaml`, the nodes' "
           "declarations and their validation agree.", "",
           "Precedence: these defaults, then `--params-file` files in command-line order, "
           "then every `-p name:=value`, wherever it stands.", ""]
    for section in SECTIONS:
        title = "Shared by every node (`/**`)" if section == "/**" else f"`{section}`"
        out += [f"## {title}", "",
                "| parameter | type | default | unit | allowed | run-time change | meaning |",
                "|---|---|---|---|---|---|---|"]
        for parameter in SHARED if section == "/**" else NODES[section]:
            rules = []
            if parameter.choices:
                rules.append(("each once, any order: " if parameter.kind == "string_array" else "one of ")
                             + ", ".join(f"`{c}`" for c in parameter.choices))
            if parameter.topic:
                rules.append("a topic name, or empty")
            if parameter.cpus:
                rules.append("cores of this machine, or empty")
            if parameter.positive:
                rules.append("> 0")
            if parameter.minimum is not None or parameter.maximum is not None:
                low = "-inf" if parameter.minimum is None else f"{parameter.minimum:g}"
                high = "inf" if parameter.maximum is None else f"{parameter.maximum:g}"
                rules.append(f"[{low}, {high}]")
            if parameter.size is not None:
                rules.append({"links": "one per link", "joints": "one per joint (6)"}.get(
                    str(parameter.size), f"{parameter.size} values"))
            mutable = ", ".join(f"`{n}`" for n in parameter.mutable_on) or "no"
            out.append(f"| `{parameter.name}` | {parameter.kind.replace('_', ' ')} | "
                       f"`{_yaml_value(parameter.default)}` | {parameter.unit} | "
                       f"{'; '.join(rules) or 'any'} | {mutable} | {parameter.description} |")
        out.append("")
    out += ["Renamed (the old names are refused with the new one): " +
            ", ".join(f"`{s}` `{old}` -> `{new}`" for (s, old), new in RENAMED.items()) + ".", ""]
    return "\n".join(out)


if __name__ == "__main__":
    import sys
    print(reference_markdown() if sys.argv[1:] == ["--markdown"] else parameter_file_text(), end="")
