"""Node parameters from :mod:`coop_model.schema`: declaration, precedence, run-time
changes, refusal counts.

- :func:`declare_parameters`: every parameter of a node's section declared with its
  descriptor (description, type, range, read-only) and its schema default, then the
  command line's files in command-line order, then its ``-p`` values
  (:class:`coop_model.command_line.CommandLineParameters`), then the
  ``parameter_overrides`` given to the node; each value checked against its
  declaration.
- :func:`guard_parameter_updates`: a run-time change is validated in the on-set
  callback (nothing changes if it is refused) and applied in the post-set callback;
  every refusal, rclpy's own included, is counted.
"""
from __future__ import annotations

import sys
import weakref
from typing import Any, Callable, Generic, Mapping, Sequence, TypeVar

import rclpy
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType,
                                SetParametersResult)
from rclpy.exceptions import ParameterException
from rclpy.node import Node

from coop_model import schema
from coop_model.choices import did_you_mean
from coop_model.command_line import CommandLineParameters, scoped
from coop_model.parameters import ParameterError

__all__ = ["descriptor", "declare_parameters", "check_values", "Rejections",
           "guard_parameter_updates", "register_command_line", "check_hosted_assignments"]

_TYPES = {"double": ParameterType.PARAMETER_DOUBLE, "double_array": ParameterType.PARAMETER_DOUBLE_ARRAY,
          "string": ParameterType.PARAMETER_STRING, "bool": ParameterType.PARAMETER_BOOL,
          "string_array": ParameterType.PARAMETER_STRING_ARRAY,
          "integer": ParameterType.PARAMETER_INTEGER}
_PYTHON = {"double": float, "string": str, "bool": bool, "integer": int}

#: the command-line parameter sources of each context started by coop_ros.runtime.run_nodes,
#: and whether several nodes share them (coop_host: a -p goes to each that declares it)
_COMMAND_LINES: "weakref.WeakKeyDictionary[Any, tuple[CommandLineParameters, bool]]" = \
    weakref.WeakKeyDictionary()


def register_command_line(context: Any, command_line: CommandLineParameters,
                          hosted: bool = False) -> None:
    """The parameter sources of a process's command line, for its nodes in ``context``;
    ``hosted``: several nodes share them (:func:`check_hosted_assignments` was run)."""
    _COMMAND_LINES[context] = (command_line, hosted)


def check_hosted_assignments(command_line: CommandLineParameters, sections: Sequence[str],
                             running: Mapping[str, str]) -> None:
    """A ``-p`` on the command line of several nodes in one process applies to each of
    ``sections`` that declares it: one none of them declares is a ParameterError; a
    ``-p NODE:name`` names one of them by its section or by the name it runs under
    (``running``: section -> name) and must be one of its parameters."""
    section_of = {**{name: section for section, name in running.items()},
                  **{section: section for section in sections}}
    _refuse_foreign(command_line, running)
    known = sorted({p.name for section in sections for p in schema.parameters_of(section)})
    for kind, value in command_line.sources:
        if kind != "param":
            continue
        node, name = scoped(value[0])
        node = section_of.get(node, node)
        if node and schema.unknown_keys(node, [name]):
            raise ParameterError(f"-p {value[0]}: unknown parameter '{name}' of {node}"
                                 f"{did_you_mean(name, [p.name for p in schema.parameters_of(node)])} "
                                 f"(docs/parameters.md)")
        if not node and all(schema.unknown_keys(section, [name]) for section in sections):
            raise ParameterError(f"-p: unknown parameter '{name}': none of the hosted nodes "
                                 f"({', '.join(sections)}) declares it{did_you_mean(name, known)} "
                                 f"(docs/parameters.md)")


def _refuse_foreign(command_line: CommandLineParameters, running: Mapping[str, str]) -> None:
    """A ``-p NODE:name`` for a node this process does not run (``running``: section ->
    the name its node runs under; either name is a node's) is a ParameterError (rcl
    would drop it without a word)."""
    foreign = command_line.foreign([*running, *running.values()])
    if foreign is not None:
        nodes = [name if name == section else f"{name} (section {section})"
                 for section, name in running.items()]
        raise ParameterError(f"-p {foreign}: names node '{scoped(foreign)[0]}', but this "
                             f"process runs only {' and '.join(nodes)}")


def descriptor(parameter: schema.Parameter, section: str) -> ParameterDescriptor:
    """The ROS descriptor of a declared parameter on the node of ``section``."""
    rules = []
    if parameter.choices:
        rules.append(f"one of: {', '.join(parameter.choices)}")
    if parameter.positive:
        rules.append("every value > 0")
    if parameter.size is not None:
        rules.append(f"size: {parameter.size}")
    unit = f" [{parameter.unit}]" if parameter.unit else ""
    result = ParameterDescriptor(name=parameter.name, type=_TYPES[parameter.kind],
                                 description=parameter.description + unit,
                                 read_only=section not in parameter.mutable_on,
                                 additional_constraints="; ".join(rules))
    if parameter.kind == "double" and (parameter.minimum is not None or parameter.maximum is not None):
        result.floating_point_range = [FloatingPointRange(
            from_value=float(parameter.minimum if parameter.minimum is not None else -sys.float_info.max),
            to_value=float(parameter.maximum if parameter.maximum is not None else sys.float_info.max),
            step=0.0)]
    if parameter.kind == "integer" and (parameter.minimum is not None or parameter.maximum is not None):
        result.integer_range = [IntegerRange(
            from_value=int(parameter.minimum if parameter.minimum is not None else -2 ** 63),
            to_value=int(parameter.maximum if parameter.maximum is not None else 2 ** 63 - 1), step=1)]
    return result


def _typed(parameter: schema.Parameter, value: Any, source: str) -> Any:
    """``value`` if its ROS type is the declared one (an integer for a double and a
    list mixing integers and floats are refused, as ROS 2 does), else a
    ParameterError naming the parameter and ``source``."""
    if parameter.kind == "double_array":
        if isinstance(value, (list, tuple)) and all(isinstance(v, float) for v in value):
            return list(value)
        if isinstance(value, (list, tuple)):
            kinds = sorted({type(v).__name__ for v in value})
            raise ParameterError(f"parameter '{parameter.name}' ({source}) must be a list of floats, "
                                 f"got {list(value)!r} ({' and '.join(kinds) or 'empty'}); write every "
                                 f"value with a decimal point, e.g. 25.0")
    elif parameter.kind == "string_array":
        if isinstance(value, (list, tuple)) and value and all(isinstance(v, str) for v in value):
            return list(value)
    elif type(value) is _PYTHON[parameter.kind]:
        return value
    hint = ""
    if parameter.kind == "double" and type(value) is int:
        hint = f", written with a decimal point (e.g. {float(value)!r})"
    elif parameter.kind == "string" and isinstance(value, (int, float)):
        hint = f" (quote it: -p \"{parameter.name}:='{value}'\")"
    elif parameter.kind == "string_array" and parameter.choices:
        hint = f" naming each of {', '.join(parameter.choices)} once"
    kind = parameter.kind.replace('_', ' ')
    raise ParameterError(f"parameter '{parameter.name}' ({source}) must be "
                         f"{'an' if kind[0] in 'aeiou' else 'a'} {kind}{hint}, got {value!r}")


def check_values(section: str, values: Mapping[str, Any], source: str) -> None:
    """Check ``values`` (from ``source``, e.g. a parameter file) as a node of ``section``
    would at start: the ROS type, then the declaration's rules."""
    for parameter in schema.parameters_of(section):
        if parameter.name in values:
            parameter.check(_typed(parameter, values[parameter.name], source), source=source)


def declare_parameters(node: Node, section: str, shared: bool = True) -> dict[str, Any]:
    """Declare every parameter of ``section`` (e.g. ``coop_sim``: named by the node
    class, so that a node renamed with ``-r __node:=...`` keeps its declarations) on
    ``node`` (module docstring for the precedence), the shared ``/**`` ones first
    unless ``shared`` is false (a node that uses none still accepts them in its
    files and ``-p``).  Returns the values in force; a bad one is a ParameterError
    naming it."""
    command_line, hosted = _COMMAND_LINES.get(node.context, (None, False))
    if command_line and not hosted:     # (check_hosted_assignments checks a hosted node's)
        _refuse_foreign(command_line, {section: node.get_name()})
    given = (command_line.resolve(node.get_name(), node.get_namespace(), section)
             if command_line else {})
    if hosted:       # another hosted node's -p (check_hosted_assignments refused the rest)
        given = {name: item for name, item in given.items()
                 if item[1] != "-p" or not schema.unknown_keys(section, [name])}
    unknown = schema.unknown_keys(section, [name for name, (_, source) in given.items() if source == "-p"])
    if unknown:
        raise ParameterError("-p: " + "; ".join(unknown).replace(f" in section '{section}'",
                                                                f" of {section}"))
    if "use_sim_time" in given:
        value, source = given["use_sim_time"]
        if not isinstance(value, bool):
            raise ParameterError(f"parameter 'use_sim_time' ({source}) must be true or false, got {value!r}")
        node.set_parameters([rclpy.parameter.Parameter("use_sim_time", value=value)])
    values: dict[str, Any] = {}
    declared = schema.parameters_of(section) if shared else schema.NODES[section]
    links = len(given.get("arm.link_lengths", ([0.0] * 3,))[0] or [0.0] * 3)
    for parameter in declared:
        value = parameter.default
        if parameter.name in given:
            value = _typed(parameter, *given[parameter.name])
            # the project's rule and message first (rclpy's range refusal reads worse)
            parameter.check(value, links, given[parameter.name][1])
        try:
            value = node.declare_parameter(parameter.name, value, descriptor(parameter, section)).value
        except ParameterException as exc:
            raise ParameterError(f"parameter '{parameter.name}': {exc}") from None
        values[parameter.name] = list(value) if parameter.kind.endswith("_array") else value
    links = len(values.get("arm.link_lengths", [])) or 3
    for parameter in declared:
        parameter.check(values[parameter.name], links)
    return values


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
    described = node.describe_parameter(parameter.name)
    if described.read_only:
        return f"parameter '{parameter.name}' is read-only"
    if parameter.type_.value != described.type:
        return (f"parameter '{parameter.name}' must be of type "
                f"{rclpy.parameter.Parameter.Type(described.type).name}, got {parameter.type_.name}")
    value = parameter.value
    for bounds, kind in [(b, float) for b in described.floating_point_range] + \
            [(b, int) for b in described.integer_range]:
        if type(value) is kind and not bounds.from_value <= value <= bounds.to_value:
            return (f"parameter '{parameter.name}' must lie in [{bounds.from_value:g}, "
                    f"{bounds.to_value:g}], got {value!r}")
    return None


Prepared = TypeVar("Prepared")


class _Pending(Generic[Prepared]):
    """What the on-set callback validated, for the post-set callback to apply."""

    def __init__(self) -> None:
        self.item: tuple[dict[str, Any], Prepared, frozenset[str]] | None = None


def guard_parameter_updates(node: Node, values: dict[str, Any],
                            validate: Callable[[Mapping[str, Any], frozenset[str]], Prepared],
                            adopt: Callable[[Prepared, frozenset[str]], None],
                            on_refusal: Callable[[], None] | None = None) -> Rejections:
    """Validate run-time changes in the on-set callback, apply them in the post-set one.

    ``validate(candidate, changed)`` gets every current value with the requested
    changes on top and the names that changed; it raises ParameterError/ValueError
    (and changes nothing) when the candidate is bad, else returns what ``adopt``
    needs.  ``adopt(prepared, changed)`` applies it once rclpy has stored the values:
    a change rebuilds only what its names touch.  A refused change is logged and
    reported to the caller (``ros2 param set`` prints the reason).  Every refusal,
    rclpy's own (read-only, type, range) included, is counted in the returned
    :class:`Rejections`, and ``on_refusal()`` runs right after it.
    """
    rejections = Rejections()
    pending: _Pending = _Pending()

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

    def on_set(parameters: list) -> SetParametersResult:
        known = [p for p in parameters if p.name in values]
        if not known:
            return SetParametersResult(successful=True)
        candidate = dict(values)
        for parameter in known:
            value = parameter.value
            candidate[parameter.name] = list(value) if isinstance(value, (list, tuple)) or \
                hasattr(value, "tolist") else value
        changed = frozenset(p.name for p in known)
        try:
            prepared = validate(candidate, changed)
        except (ParameterError, ValueError) as exc:
            refuse(str(exc))
            return SetParametersResult(successful=False, reason=str(exc))
        pending.item = (candidate, prepared, changed)
        return SetParametersResult(successful=True)

    def post_set(parameters: list) -> None:
        if pending.item is None:
            return
        candidate, prepared, changed = pending.item
        pending.item = None
        values.update(candidate)
        adopt(prepared, changed)
        for name in sorted(changed):
            node.get_logger().info(f"parameter '{name}' set to {candidate[name]!r}")

    node.add_pre_set_parameters_callback(pre_set)
    node.add_on_set_parameters_callback(on_set)
    node.add_post_set_parameters_callback(post_set)
    return rejections
