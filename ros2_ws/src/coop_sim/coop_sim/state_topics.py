"""The simulator's per-state topics (encoding only, no behaviour): ``joint_states``,
``arm{1,2}/tip_wrench``, ``object/internal_wrench``, ``object/pose``,
``object/twist``, ``clock`` and ``scene/markers`` (:mod:`coop_sim.scene`)."""
from __future__ import annotations

import math

from geometry_msgs.msg import PoseStamped, TwistStamped, WrenchStamped
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from coop_model import cdr
from coop_model.cooperative import JOINT_NAMES
from coop_ros import topics

from .scene import SceneEncoder
from .simulator import ClosedChainSimulator

__all__ = ["StateTopics", "SUBSCRIBER_REFRESH", "FRAME"]

#: steps between two counts of the optional topics' subscribers
SUBSCRIBER_REFRESH = 50
#: the frame of the object pose, its twist and the wrenches
FRAME = "world"


class StateTopics:
    """The publishers of one state.  Everything but ``clock`` goes out as CDR bytes
    (filling and serializing an rclpy message costs more than publishing it):
    ``joint_states``, the pose, the twist and the wrenches written by
    :mod:`coop_model.cdr`, the markers by :class:`coop_sim.scene.SceneEncoder`;
    ``clock``'s message is built once and refilled every step."""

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
        # the 1 kHz geometry topics go out as CDR bytes written in one struct call each
        self._pose_cdr = cdr.StampedEncoder(7, FRAME)
        self._vector6_cdr = cdr.StampedEncoder(6, FRAME)      # TwistStamped, WrenchStamped
        self._scene: SceneEncoder | None = None                # built with the first markers

    def publish(self, sim: ClosedChainSimulator, stamp_ns: int, clock_ns: int, step: int,
                markers: bool) -> None:
        """Publish state ``step`` stamped ``stamp_ns``: the wrist wrenches (before it,
        for a law that uses them), ``joint_states`` (the controller's trigger) at once,
        then the pose, twist, ``clock`` = ``clock_ns`` and, if ``markers``, the scene.
        Topics nobody subscribes to are not published (the pose, the twist, each
        wrench and the markers cost a few us each to encode and publish) and the
        wrenches are not even computed (~20-40 us) when nobody takes them; subscribers are counted every
        ``SUBSCRIBER_REFRESH`` steps (a new one gets its first message within as
        many).  ``joint_states`` and ``clock`` always go out."""
        if step % SUBSCRIBER_REFRESH == 0:
            self._subscribed = {p for p in self._optional if p.get_subscription_count()}
        subscribed = self._subscribed
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        state = sim.state
        if subscribed:
            vector6 = self._vector6_cdr.pack
            tip1, tip2 = self._tips
            if tip1 in subscribed or tip2 in subscribed or self._internal in subscribed:
                outputs = sim.outputs
                for publisher, (fx, fy, mz) in zip(self._tips, outputs.tip_wrenches.tolist()):
                    if publisher in subscribed:
                        publisher.publish(vector6(sec, nanosec, fx, fy, 0.0, 0.0, 0.0, mz))
                if self._internal in subscribed:
                    fx, fy, mz = outputs.internal_wrench.tolist()
                    self._internal.publish(vector6(sec, nanosec, fx, fy, 0.0, 0.0, 0.0, mz))
        self.joints.publish(self._codec.encode(stamp_ns, state.q, state.qd, sim.torque))
        if subscribed:
            if self._pose in subscribed:
                x, y, phi = state.object_pose.tolist()
                self._pose.publish(self._pose_cdr.pack(sec, nanosec, x, y, 0.0, 0.0, 0.0,
                                                       math.sin(0.5 * phi), math.cos(0.5 * phi)))
            if self._twist in subscribed:
                vx, vy, omega = state.object_twist.tolist()
                self._twist.publish(vector6(sec, nanosec, vx, vy, 0.0, 0.0, 0.0, omega))
        self._msg_clock.clock.sec, self._msg_clock.clock.nanosec = divmod(clock_ns, 1_000_000_000)
        self._clock.publish(self._msg_clock)
        if markers and self._markers in subscribed:
            if self._scene is None or self._scene.model is not sim.model:
                self._scene = SceneEncoder(sim.model)
            self._markers.publish(self._scene.encode(state, sim.outputs, sec, nanosec))
