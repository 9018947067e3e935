"""The graph's topics and QoS profiles (docs/architecture.md): one place for every
node, the recorder, the runner and the tests.

Names are relative (a node's namespace and remappings apply).  Every stream is
reliable with a deep queue, so bursts at 1 kHz are buffered, not dropped; the
reference is latched (transient local, depth 1), so a controller started late
still gets it.
"""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

__all__ = ["JOINT_STATES", "EFFORT_COMMANDS", "JOINT_REFERENCE", "OBJECT_POSE", "OBJECT_TWIST",
           "OBJECT_GOAL", "TIP_WRENCHES", "INTERNAL_WRENCH", "OBJECT_SPACE_ERROR", "CLOCK",
           "DIAGNOSTICS", "SCENE_MARKERS", "STREAM_QOS", "REFERENCE_QOS", "COMMAND_DEPTH",
           "command_qos"]

JOINT_STATES = "joint_states"
EFFORT_COMMANDS = "effort_commands"
JOINT_REFERENCE = "joint_reference"
OBJECT_POSE = "object/pose"
OBJECT_TWIST = "object/twist"
OBJECT_GOAL = "object/goal"
TIP_WRENCHES = ("arm1/tip_wrench", "arm2/tip_wrench")
INTERNAL_WRENCH = "object/internal_wrench"
OBJECT_SPACE_ERROR = "controller/object_space_error"
CLOCK = "clock"
DIAGNOSTICS = "diagnostics"
SCENE_MARKERS = "scene/markers"

#: every 1 kHz stream and the diagnostics
STREAM_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
#: ``joint_reference``: the whole plan in one latched message
REFERENCE_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: real time: commands kept between two simulator ticks (a 10 kHz storm brings ~10 a tick)
COMMAND_DEPTH = 50


def command_qos() -> QoSProfile:
    """The simulator's polled ``effort_commands`` reader in real time (newest kept)."""
    return QoSProfile(depth=COMMAND_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
