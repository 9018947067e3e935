"""The simulator's per-state topics (message filling only, no behaviour): ``joint_states``,
``arm{1,2}/tip_wrench``, ``object/internal_wrench``, ``object/pose``,
``object/twist``, ``clock`` and ``scene/markers`` (:mod:`coop_sim.scene`)."""
from __future__ import annotations

import math

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, TwistStamped, WrenchStamped
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from coop_model import cdr
from coop_model.cooperative import JOINT_NAMES
from coop_ros import topics

from .scene import scene_markers
from .simulator import ClosedChainSimulator

__all__ = ["StateTopics", "SUBSCRIBER_REFRESH"]

#: steps between two counts of the optional topics' subscribers
SUBSCRIBER_REFRESH = 50


class StateTopics:
    """The publishers of one state and their messages, built once and refilled every
    step (building rclpy messages costs more than publishing them)."""

    def __init__(self, node: Node) -> None:
        qos = topics.STREAM_QOS
        self._codec = cdr.JointStateCodec(JOINT_NAMES)
        self.joints = node.create_publisher(JointState, topics.JOINT_STATES, qos)
        self._tips = [node.create_publisher(WrenchStamped, name, qos) for name in topics.TIP_WRENCHES]
        self._internal = node.create_publisher(WrenchStamped, topics.INTERNAL_WRENCH, qos)
        self._pose = node.create_publisher(PoseStamped, topics.OBJECT_POSE, qos)
        self._twist = node.create_publisher(TwistStamped, topics.OBJECT_TWIST, qos)
        self._clock = node.create_publisher(Clock, topics.CLOCK, qos)
        self._markers = node.create_publisher(MarkerArray, topics.SCENE_MARKERS, qos)
        self._optional = (*self._tips, self._internal, self._pose, self._twist, self._markers)
        self._subscribed: set = set()
        self._msg_clock = Clock()
        self._msg_pose = PoseStamped()
        self._msg_twist = TwistStamped()
        self._msg_tips = [WrenchStamped(), WrenchStamped()]
        self._msg_internal = WrenchStamped()
        for msg in (self._msg_pose, self._msg_twist, self._msg_internal, *self._msg_tips):
            msg.header.frame_id = "world"

    def publish(self, sim: ClosedChainSimulator, stamp_ns: int, clock_ns: int, step: int,
                markers: bool) -> None:
        """Publish state ``step`` stamped ``stamp_ns``: the wrist wrenches (before it,
        for a law that uses them), ``joint_states`` (the controller's trigger) at once,
        then the pose, twist, ``clock`` = ``clock_ns`` and, if ``markers``, the scene.
        Topics nobody subscribes to are not filled nor serialized (about 40 us each
        per step, 0.5 ms for the markers) and the wrenches are not even computed
        (~100 us) when nobody takes them; subscribers are counted every
        ``SUBSCRIBER_REFRESH`` steps (a new one gets its first message within as
        many).  ``joint_states`` and ``clock`` always go out."""
        if step % SUBSCRIBER_REFRESH == 0:
            self._subscribed = {p for p in self._optional if p.get_subscription_count()}
        subscribed = self._subscribed
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        state = sim.state
        wrenches = ((self._tips[0], self._msg_tips[0], lambda out: out.tip_wrenches[0]),
                    (self._tips[1], self._msg_tips[1], lambda out: out.tip_wrenches[1]),
                    (self._internal, self._msg_internal, lambda out: out.internal_wrench))
        for publisher, msg, pick in wrenches:
            if publisher in subscribed:
                wrench = pick(sim.outputs)
                msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
                force, torque = msg.wrench.force, msg.wrench.torque
                force.x, force.y, torque.z = float(wrench[0]), float(wrench[1]), float(wrench[2])
                publisher.publish(msg)
        self.joints.publish(self._codec.encode(stamp_ns, state.q, state.qd, sim.torque))
        if self._pose in subscribed:
            pose = self._msg_pose
            pose.header.stamp.sec, pose.header.stamp.nanosec = sec, nanosec
            x, y, phi = state.object_pose.tolist()
            pose.pose.position.x, pose.pose.position.y = x, y
            pose.pose.orientation.z, pose.pose.orientation.w = math.sin(0.5 * phi), math.cos(0.5 * phi)
            self._pose.publish(pose)
        if self._twist in subscribed:
            twist = self._msg_twist
            twist.header.stamp.sec, twist.header.stamp.nanosec = sec, nanosec
            vx, vy, omega = state.object_twist.tolist()
            twist.twist.linear.x, twist.twist.linear.y, twist.twist.angular.z = vx, vy, omega
            self._twist.publish(twist)
        self._msg_clock.clock.sec, self._msg_clock.clock.nanosec = divmod(clock_ns, 1_000_000_000)
        self._clock.publish(self._msg_clock)
        if markers and self._markers in subscribed:
            self._markers.publish(scene_markers(sim.model, state, sim.outputs,
                                                Time(sec=sec, nanosec=nanosec)))
