"""The simulator's per-state topics (encoding only, no behaviour): ``joint_states``,
``arm{1,2}/tip_wrench``, ``object/internal_wrench``, ``object/pose``,
``object/twist``, ``clock`` and ``scene/markers`` (:mod:`coop_sim.scene`); the
optional ones from a worker thread (:mod:`coop_sim.deferred_streams`)."""
from __future__ import annotations

import numpy as np

from geometry_msgs.msg import PoseStamped, TwistStamped, WrenchStamped
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from coop_model import cdr
from coop_model.cooperative import JOINT_NAMES, CooperativeModel
from coop_ros import topics

from .deferred_streams import MARKERS, STREAMS, DeferredStreams
from .simulator import ClosedChainSimulator

__all__ = ["StateTopics", "SUBSCRIBER_REFRESH", "FRAME"]

#: steps between two counts of the optional topics' subscribers
SUBSCRIBER_REFRESH = 50
#: the frame of the object pose, its twist and the wrenches
FRAME = "world"


class StateTopics:
    """The publishers of one state.  Everything but ``clock`` goes out as CDR bytes
    (filling and serializing an rclpy message costs more than publishing it):
    ``joint_states`` written by :mod:`coop_model.cdr`, the pose, the twist, the
    wrenches and the markers (:mod:`coop_sim.scene`) by
    :class:`~coop_sim.deferred_streams.DeferredStreams` from its thread, but the tip
    wrenches while ``controller`` (a node name) subscribes to them: those go out here,
    before the state, as a law that uses them needs (:meth:`publish`).  ``clock``'s
    message is built once and refilled every step.  :meth:`flush` sends what the
    worker still holds; :meth:`close` stops it."""

    def __init__(self, node: Node, controller: str, model: CooperativeModel) -> None:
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
        self._node, self._controller = node, controller
        #: the tip wrench publishers the controller subscribes to (published here)
        self._controller_tips: set = set()
        self._deferred_publishers = (self._pose, self._twist, *self._tips, self._internal, self._markers)
        # its kernels compiled now, not in the middle of the run that first needs them
        self._deferred: DeferredStreams | None = DeferredStreams(self._deferred_publishers, model, FRAME)
        self._wanted = self._with_markers = np.zeros(STREAMS, dtype=bool)
        self._msg_clock = Clock()
        # the 1 kHz geometry topics go out as CDR bytes written in one struct call each
        self._vector6_cdr = cdr.StampedEncoder(6, FRAME)      # the controller's tip wrenches

    def publish(self, sim: ClosedChainSimulator, stamp_ns: int, clock_ns: int, step: int,
                markers: bool) -> None:
        """Publish state ``step`` stamped ``stamp_ns``: the tip wrenches the controller
        takes (before it), ``joint_states`` (the controller's trigger) at once, the
        pose, the twist, the other wrenches and, if ``markers``, the scene to the
        worker, and ``clock`` = ``clock_ns``.  Topics nobody subscribes to are not published,
        and the wrenches are not even computed when nobody takes them; subscribers
        are counted every ``SUBSCRIBER_REFRESH`` steps (a new one gets its first
        message within as many).  ``joint_states`` and ``clock`` always go out."""
        if step % SUBSCRIBER_REFRESH == 0:
            self._refresh(sim)
        state = sim.state
        if self._controller_tips:
            sec, nanosec = divmod(stamp_ns, 1_000_000_000)
            vector6 = self._vector6_cdr.pack
            for publisher, (fx, fy, mz) in zip(self._tips, sim.outputs.tip_wrenches.tolist()):
                if publisher in self._controller_tips:
                    publisher.publish(vector6(sec, nanosec, fx, fy, 0.0, 0.0, 0.0, mz))
        self.joints.publish(self._codec.encode(stamp_ns, state.q, state.qd, sim.torque))
        wanted = self._with_markers if markers else self._wanted
        if wanted.any():
            x, tau = sim.wrench_inputs()
            self._deferred.push(stamp_ns, x, tau, wanted)
        self._msg_clock.clock.sec, self._msg_clock.clock.nanosec = divmod(clock_ns, 1_000_000_000)
        self._clock.publish(self._msg_clock)

    def _refresh(self, sim: ClosedChainSimulator) -> None:
        """Count the optional topics' subscribers; which tip wrenches the controller takes."""
        self._subscribed = {p for p in self._optional if p.get_subscription_count()}
        self._controller_tips = {
            p for p in self._tips if p in self._subscribed and any(
                e.node_name == self._controller for e in self._node.get_subscriptions_info_by_topic(p.topic_name))}
        deferred = self._deferred_publishers
        wanted = [p in self._subscribed and p not in self._controller_tips for p in deferred]
        if any(wanted) and (self._deferred is None or self._deferred.model is not sim.model):
            self.close()
            self._deferred = DeferredStreams(deferred, sim.model, FRAME)
        self._with_markers = np.array(wanted, dtype=bool)       # a state that carries the scene
        self._wanted = self._with_markers.copy()
        self._wanted[MARKERS] = False

    def flush(self) -> None:
        """Send every deferred message of the states published so far."""
        if self._deferred is not None:
            self._deferred.flush()

    def close(self) -> None:
        """Send what is deferred and stop the worker (before the publishers go)."""
        if self._deferred is not None:
            self._deferred.close()
            self._deferred = None
