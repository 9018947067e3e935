"""The topic contract of the cooperative graph (architecture.md): names, types, QoS.

The recorder subscribes to these from the start (no discovery race for the first
messages); any other topic seen in the graph is added when it appears.
"""
from __future__ import annotations

from dataclasses import dataclass

from .errors import BagError

__all__ = ["GraphTopic", "GRAPH_TOPICS", "absolute_topic", "valid_topic"]


@dataclass(frozen=True)
class GraphTopic:
    """One topic of the graph: absolute name, type ``pkg/msg/Type``, latched or not."""

    name: str
    type_name: str
    transient_local: bool = False


GRAPH_TOPICS: tuple[GraphTopic, ...] = (
    GraphTopic("/joint_states", "sensor_msgs/msg/JointState"),
    GraphTopic("/effort_commands", "sensor_msgs/msg/JointState"),
    GraphTopic("/joint_reference", "trajectory_msgs/msg/JointTrajectory", transient_local=True),
    GraphTopic("/object/pose", "geometry_msgs/msg/PoseStamped"),
    GraphTopic("/object/twist", "geometry_msgs/msg/TwistStamped"),
    GraphTopic("/object/goal", "geometry_msgs/msg/PoseStamped"),
    GraphTopic("/arm1/tip_wrench", "geometry_msgs/msg/WrenchStamped"),
    GraphTopic("/arm2/tip_wrench", "geometry_msgs/msg/WrenchStamped"),
    GraphTopic("/object/internal_wrench", "geometry_msgs/msg/WrenchStamped"),
    GraphTopic("/controller/object_space_error", "geometry_msgs/msg/Vector3Stamped"),
    GraphTopic("/clock", "rosgraph_msgs/msg/Clock"),
    GraphTopic("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray"),
    GraphTopic("/scene/markers", "visualization_msgs/msg/MarkerArray"),
)


def absolute_topic(name: str) -> str:
    """``name`` resolved in the root namespace (``object/pose`` -> ``/object/pose``)."""
    name = name.strip()
    return name if name.startswith("/") else "/" + name


def valid_topic(name: str, what: str = "topic") -> str:
    """``name`` resolved in the root namespace, or BagError when it is no valid ROS 2
    topic name (``what`` says where it came from: ``--remap /a:=/b``, ...)."""
    from rclpy.exceptions import InvalidTopicNameException
    from rclpy.validate_full_topic_name import validate_full_topic_name

    full = absolute_topic(name)
    try:
        validate_full_topic_name(full)
    except InvalidTopicNameException as exc:
        reason = str(exc).split("\n")[0].removeprefix("Invalid topic name: ").rstrip(":")
        raise BagError(f"{what}: {name!r} is not a valid ROS topic name ({reason})") from None
    return full
