"""The topic contract of the cooperative graph (docs/architecture.md): names, types, QoS.

The recorder subscribes to these from the start (no discovery race for the first
messages); any other topic seen in the graph is added when it appears.
"""
from __future__ import annotations

from dataclasses import dataclass

from coop_ros import topics

from .errors import BagError

__all__ = ["GraphTopic", "GRAPH_TOPICS", "absolute_topic", "valid_topic"]


@dataclass(frozen=True)
class GraphTopic:
    """One topic of the graph: absolute name, type ``pkg/msg/Type``, latched or not."""

    name: str
    type_name: str
    transient_local: bool = False


GRAPH_TOPICS: tuple[GraphTopic, ...] = (
    GraphTopic("/" + topics.JOINT_STATES, "sensor_msgs/msg/JointState"),
    GraphTopic("/" + topics.EFFORT_COMMANDS, "sensor_msgs/msg/JointState"),
    GraphTopic("/" + topics.JOINT_REFERENCE, "trajectory_msgs/msg/JointTrajectory", transient_local=True),
    GraphTopic("/" + topics.OBJECT_POSE, "geometry_msgs/msg/PoseStamped"),
    GraphTopic("/" + topics.OBJECT_TWIST, "geometry_msgs/msg/TwistStamped"),
    GraphTopic("/" + topics.OBJECT_GOAL, "geometry_msgs/msg/PoseStamped"),
    *(GraphTopic("/" + name, "geometry_msgs/msg/WrenchStamped") for name in topics.TIP_WRENCHES),
    GraphTopic("/" + topics.INTERNAL_WRENCH, "geometry_msgs/msg/WrenchStamped"),
    GraphTopic("/" + topics.OBJECT_SPACE_ERROR, "geometry_msgs/msg/Vector3Stamped"),
    GraphTopic("/" + topics.CLOCK, "rosgraph_msgs/msg/Clock"),
    GraphTopic("/" + topics.DIAGNOSTICS, "diagnostic_msgs/msg/DiagnosticArray"),
    GraphTopic("/" + topics.SCENE_MARKERS, "visualization_msgs/msg/MarkerArray"),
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
