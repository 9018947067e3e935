"""Parameter values between ROS 2 (rcl_interfaces) and the Foxglove protocol.

Foxglove names a node's parameter ``/node.name`` (``/coop_controller.gains.kp``), as
foxglove_bridge does.  JSON does not tell ``5000`` from ``5000.0``: a value sent for
a parameter is given the parameter's declared type when it fits (an integer for a
double, or a list of them, becomes floats), else its own type, so that the node
refuses it with its own reason, as it would refuse ``ros2 param set``."""
from __future__ import annotations

from typing import Any

import foxglove
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rclpy.parameter import Parameter

__all__ = ["split_name", "full_name", "to_foxglove", "parameter_message", "NotAParameterValue"]

_ARRAYS = {ParameterType.PARAMETER_BYTE_ARRAY, ParameterType.PARAMETER_BOOL_ARRAY,
           ParameterType.PARAMETER_INTEGER_ARRAY, ParameterType.PARAMETER_DOUBLE_ARRAY,
           ParameterType.PARAMETER_STRING_ARRAY}


class NotAParameterValue(ValueError):
    """A value no ROS 2 parameter can hold (a mapping, a mixed list)."""


def full_name(node: str, name: str) -> str:
    """``/coop_controller`` + ``control_law`` -> ``/coop_controller.control_law``."""
    return f"{node}.{name}"


def split_name(name: str) -> tuple[str, str] | None:
    """(node, parameter) of ``/node.parameter``, or None for another form (node
    names hold no dots, parameter names may)."""
    node, dot, parameter = name.partition(".")
    if not dot or not node.startswith("/") or not parameter:
        return None
    return node, parameter


def to_foxglove(name: str, value: ParameterValue) -> foxglove.Parameter:
    """A ROS 2 parameter value as a Foxglove parameter (doubles keep their type on the
    wire, byte arrays go as bytes; an unset parameter has no value)."""
    kind = value.type
    if kind == ParameterType.PARAMETER_NOT_SET:
        return foxglove.Parameter(name)
    if kind == ParameterType.PARAMETER_BOOL:
        return foxglove.Parameter(name, value=bool(value.bool_value))
    if kind == ParameterType.PARAMETER_INTEGER:
        return foxglove.Parameter(name, value=int(value.integer_value))
    if kind == ParameterType.PARAMETER_DOUBLE:
        return foxglove.Parameter(name, value=float(value.double_value), type=foxglove.ParameterType.Float64)
    if kind == ParameterType.PARAMETER_STRING:
        return foxglove.Parameter(name, value=str(value.string_value))
    if kind == ParameterType.PARAMETER_BYTE_ARRAY:
        return foxglove.Parameter(name, value=b"".join(bytes(b) for b in value.byte_array_value),
                                  type=foxglove.ParameterType.ByteArray)
    if kind == ParameterType.PARAMETER_BOOL_ARRAY:
        return foxglove.Parameter(name, value=[bool(v) for v in value.bool_array_value])
    if kind == ParameterType.PARAMETER_INTEGER_ARRAY:
        return foxglove.Parameter(name, value=[int(v) for v in value.integer_array_value])
    if kind == ParameterType.PARAMETER_DOUBLE_ARRAY:
        return foxglove.Parameter(name, value=[float(v) for v in value.double_array_value],
                                  type=foxglove.ParameterType.Float64Array)
    if kind == ParameterType.PARAMETER_STRING_ARRAY:
        return foxglove.Parameter(name, value=[str(v) for v in value.string_array_value])
    return foxglove.Parameter(name)


def _as_declared(value: Any, declared: int) -> Any:
    """``value`` in the representation of ``declared`` where JSON blurs it."""
    number = (int, float)
    if declared == ParameterType.PARAMETER_DOUBLE and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if declared == ParameterType.PARAMETER_INTEGER and isinstance(value, float) and value.is_integer():
        return int(value)
    if isinstance(value, (list, tuple)):
        if declared == ParameterType.PARAMETER_DOUBLE_ARRAY and all(
                isinstance(v, number) and not isinstance(v, bool) for v in value):
            return [float(v) for v in value]
        if declared == ParameterType.PARAMETER_INTEGER_ARRAY and all(
                isinstance(v, int) and not isinstance(v, bool) or isinstance(v, float) and v.is_integer()
                for v in value):
            return [int(v) for v in value]
        return list(value)
    if declared == ParameterType.PARAMETER_BYTE_ARRAY and isinstance(value, (bytes, bytearray)):
        return [bytes([b]) for b in value]
    return value


def parameter_message(name: str, value: Any, declared: int | None) -> ParameterMsg:
    """The rcl_interfaces/Parameter setting ``name`` (the node's own name for it) to
    ``value`` from a client: in the declared type when the value fits it, else in
    the value's own type (the node then refuses it, giving its reason);
    NotAParameterValue when no ROS 2 type holds it."""
    if value is None:
        raise NotAParameterValue(f"parameter '{name}': removing a parameter is not supported")
    if declared is not None and declared != ParameterType.PARAMETER_NOT_SET:
        candidate = _as_declared(value, declared)
        try:
            return Parameter(name, Parameter.Type(declared), candidate).to_parameter_msg()
        except (TypeError, ValueError):
            pass
    if isinstance(value, (bytes, bytearray)):
        value = [bytes([b]) for b in value]
    if isinstance(value, tuple):
        value = list(value)
    try:
        kind = Parameter.Type.from_parameter_value(value)
        if kind == Parameter.Type.BYTE_ARRAY and value == [] and declared in _ARRAYS:
            kind = Parameter.Type(declared)
        return Parameter(name, kind, value).to_parameter_msg()
    except (TypeError, ValueError):
        raise NotAParameterValue(f"parameter '{name}': {value!r} is not a ROS 2 parameter value") from None
