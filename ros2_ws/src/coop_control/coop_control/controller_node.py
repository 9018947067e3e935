"""``coop_controller``: the controller node, a thin wrapper of
:class:`~coop_control.controller_core.ControllerCore`.

Subscribes ``joint_states`` and ``joint_reference`` (and ``arm{1,2}/tip_wrench`` while
the law uses wrist sensors) and ``diagnostics`` (the simulator's ``mode``), publishes
``effort_commands`` (JointState with names and effort, stamped with the joint state it
answers), ``controller/object_space_error`` (r of (14), when the law has one and
someone subscribes) and ``diagnostics``.

Where each behaviour lives:

- the core (:mod:`coop_control.controller_core`): the reference and its bounds, the
  sample for a state, the soft start (:mod:`coop_control.soft_start`), the
  in-control check, the lock-step wait for the wrist wrenches, the law call and its
  refusal of a failing law or a non-finite torque, the counters;
- the laws (:mod:`coop_control.laws`, :func:`~coop_control.laws.available_laws`), and
  the law of the parameters, tried once (:mod:`coop_control.config`);
- this node: parameters (``control_law``, gains and soft-start settings changeable
  while running: a change takes effect at the next state, is logged and shows on
  ``diagnostics``; an invalid value is rejected with the reason and changes
  nothing), messages to arrays and back (``joint_states`` and ``effort_commands`` as
  CDR bytes, :class:`coop_model.cdr.JointStateCodec`: the 1 kHz path builds no
  message objects), matching the wrist wrenches to the state by stamp, publishing,
  and diagnostics;
- the agreement of ``mode`` with the simulator's: :mod:`coop_ros.peer_mode`.

Every state is answered as it arrives, in both modes (on an independent 1 kHz timer
the two clocks would beat).  Refused inputs change nothing and are counted on
``diagnostics`` (level WARN from the first one on, ``last_rejection`` the newest
reason): references (``rejected_references``: wrong joints or sizes, or what the core
refuses; the previous reference stays in force), states (``rejected_states``:
undecodable, other joints or order, wrong sizes, non-finite, a non-finite wrist
wrench, or refused by the core: not answered) and parameter changes
(``rejected_parameters``).  A simulator in another mode makes the level ERROR.
"""
from __future__ import annotations

import math
import struct
import time
from typing import Any, Mapping, NamedTuple

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Vector3Stamped, WrenchStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory as JointTrajectoryMsg

from coop_model import cdr
from coop_model.cooperative import JOINT_NAMES, CooperativeModel
from coop_model.group_interface import GroupOrder
from coop_model import schema
from coop_model.rolling import RollingSamples
from coop_ros import topics
from coop_ros.diagnostics import DiagnosticsMessage, Throttle, heartbeat
from coop_ros.parameters import Rejections, declare_parameters, guard_parameter_updates
from coop_ros.peer_mode import PeerMode
from coop_ros.runtime import run_node

from .config import law_from_parameters
from .controller_core import REFUSED, ControllerCore, JointReference
from .laws import ControlLaw
from .soft_start import SoftStart

__all__ = ["ControllerNode", "main"]

#: commands between two diagnostics messages
DIAGNOSTICS_EVERY = 100


def _stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def _time(stamp_ns: int) -> Time:
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


_NAMES_REASON = f"joint_states must name each of {', '.join(JOINT_NAMES)} once (in any order)"


class _State(NamedTuple):
    """A received joint state (decoded from its CDR bytes, no message object)."""

    stamp_ns: int
    q: np.ndarray
    qd: np.ndarray
    effort: np.ndarray      # the torque the simulator applied before this state


def reference_from_msg(msg: JointTrajectoryMsg) -> JointReference:
    """The plan of a ``joint_reference`` message; ValueError for other joints, a point
    short of values (naming it) or what :class:`JointReference` refuses."""
    if list(msg.joint_names) != list(JOINT_NAMES):
        raise ValueError(f"joint_reference names {list(msg.joint_names)} are not {list(JOINT_NAMES)}")
    n = len(JOINT_NAMES)
    for k, p in enumerate(msg.points):
        sizes = (len(p.positions), len(p.velocities), len(p.accelerations))
        if sizes != (n, n, n):
            raise ValueError(f"joint_reference point {k} carries {sizes[0]} positions, {sizes[1]} "
                             f"velocities and {sizes[2]} accelerations; every point needs {n} of each")
    start = _stamp_ns(msg.header.stamp)
    return JointReference.from_times([start + _stamp_ns(p.time_from_start) for p in msg.points],
                                     [p.positions for p in msg.points],
                                     [p.velocities for p in msg.points],
                                     [p.accelerations for p in msg.points])


class ControllerNode(Node):
    """The controller node (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("coop_controller", **kwargs)
        self._values = declare_parameters(self, "coop_controller")
        self._mode = self._values["mode"]
        self._warn = Throttle(1.0)
        self._model: CooperativeModel | None = None
        self.core = ControllerCore(self._build_law(self._values),
                                   SoftStart(self._values["soft_start_time"],
                                             self._values["soft_start_threshold"]),
                                   lock_step=self._mode == "lock_step")
        self._rejected_parameters = guard_parameter_updates(
            self, self._values, self._validate, self._adopt, on_refusal=self._on_parameter_refusal)
        self._rejected_references = Rejections()
        self._rejected_inputs = Rejections()   # states refused here (the core counts its own)
        self._last_rejection = ""      # the newest refusal of any kind, with its kind
        self._state: _State | None = None
        #: the newest wrist wrench of each arm: (stamp ns, (fx, fy, tz))
        self._wrenches: list[tuple[int, tuple[float, float, float]] | None] = [None, None]
        self._compute_us = RollingSamples(1000)
        self._diagnostics = DiagnosticsMessage("coop_controller", "controller")
        self._codec = cdr.JointStateCodec(JOINT_NAMES)    # joint_states in, effort_commands out

        reliable = topics.STREAM_QOS
        self._pub_effort = self.create_publisher(JointState, topics.EFFORT_COMMANDS, reliable)
        self._pub_error = self.create_publisher(Vector3Stamped, topics.OBJECT_SPACE_ERROR, reliable)
        self._group = self._group_publisher(self._values["group_command_topic"], self._values["joints"])
        self._pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, reliable)
        self.create_subscription(JointState, topics.JOINT_STATES, self._on_state, reliable, raw=True)
        self.create_subscription(JointTrajectoryMsg, topics.JOINT_REFERENCE, self._on_reference,
                                 topics.REFERENCE_QOS)
        self._peer = PeerMode(self, "coop_controller", self._mode, "coop_sim",
                              lambda: self._publish_diagnostics(self._stamp()))
        self._reliable = reliable
        self._wrench_subscriptions: list = []
        self._subscribe_wrenches(self.core.law)
        self._error = cdr.StampedEncoder(3, "world")      # r of (14), as CDR bytes
        self._clock_reported = False      # the reference's clock mismatch was reported
        self._heartbeat = heartbeat(self, lambda: self._publish_diagnostics(self._stamp()))
        self.get_logger().info(f"{self._mode} controller, law {self.core.law.name}")

    def _group_publisher(self, topic: str, joints: list[str]) -> tuple[Any, GroupOrder, Float64MultiArray] | None:
        """ros2_control's group interface (:mod:`coop_model.group_interface`): a
        Float64MultiArray publisher on ``topic`` in ``joints`` order, or None (no topic)."""
        if not topic.strip():
            return None
        publisher = self.create_publisher(Float64MultiArray, topic, topics.STREAM_QOS)
        self.get_logger().info(f"group commands on {publisher.topic_name}, joints {', '.join(joints)}")
        return publisher, GroupOrder(joints), Float64MultiArray()

    # ----------------------------------------------------------------- parameters
    def _build_law(self, values: Mapping[str, Any]) -> ControlLaw:
        """The law of ``values`` (:func:`~coop_control.config.law_from_parameters`), on
        the nominal model built once."""
        law = law_from_parameters(values, self._model)
        self._model = law.model
        return law

    def _subscribe_wrenches(self, law: ControlLaw) -> None:
        """Wrist wrenches are only taken (and paid for) while a law uses them, as CDR
        bytes (decoded far cheaper than rclpy deserializes them)."""
        if law.uses_tip_wrenches and not self._wrench_subscriptions:
            self._wrench_subscriptions = [
                self.create_subscription(WrenchStamped, name,
                                         lambda data, j=j: self._on_wrench(j, data), self._reliable,
                                         raw=True)
                for j, name in enumerate(topics.TIP_WRENCHES)]
        elif not law.uses_tip_wrenches and self._wrench_subscriptions:
            for subscription in self._wrench_subscriptions:
                self.destroy_subscription(subscription)
            self._wrench_subscriptions, self._wrenches = [], [None, None]

    def _on_parameter_refusal(self) -> None:
        self._last_rejection = f"parameter change: {self._rejected_parameters.last}"
        self._publish_diagnostics(self._stamp())

    def _validate(self, candidate: Mapping[str, Any], changed: frozenset[str]) -> ControlLaw:
        """The law for ``candidate``: a new one only when the law or its gains change
        (a soft-start setting leaves the running law, and its state, alone)."""
        schema.validate("coop_controller", candidate, complete=False)
        if "control_law" in changed or any(name.startswith("gains.") for name in changed):
            return self._build_law(candidate)
        return self.core.law

    def _adopt(self, law: ControlLaw, changed: frozenset[str]) -> None:
        self.core.set_soft_start(self._values["soft_start_time"], self._values["soft_start_threshold"])
        self._subscribe_wrenches(law)
        previous = self.core.law
        if law is not previous:
            self.core.set_law(law)
        if law.name != previous.name:
            self.get_logger().info(f"control law switched: {previous.name} -> {law.name}")

    @property
    def has_reference(self) -> bool:
        """Whether a valid ``joint_reference`` has been received."""
        return self.core.reference is not None

    @property
    def law(self) -> ControlLaw:
        """The active control law."""
        return self.core.law

    @property
    def commands(self) -> int:
        """Joint states answered."""
        return self.core.commands

    @property
    def law_switches(self) -> int:
        """Changes of the law's name while running."""
        return self.core.law_switches

    @property
    def rejected_states(self) -> int:
        """Joint states (and wrist wrenches) refused, never answered."""
        return self._rejected_inputs.count + self.core.refused

    @property
    def rejected_references(self) -> int:
        """``joint_reference`` messages refused (the previous reference stayed)."""
        return self._rejected_references.count

    @property
    def last_rejection(self) -> str:
        """The newest refusal of any kind, prefixed with its kind."""
        return self._last_rejection

    # ------------------------------------------------------------------- callbacks
    def _on_reference(self, msg: JointTrajectoryMsg) -> None:
        try:
            self.core.set_reference(reference_from_msg(msg))
        except ValueError as exc:
            self._rejected_references.add(str(exc))
            self._last_rejection = f"joint_reference: {exc}"
            kept = "the previous reference stays" if self.has_reference else "no reference yet"
            self.get_logger().error(f"joint_reference rejected ({kept}): {exc}")
            self._publish_diagnostics(self._stamp())
            return
        self._clock_reported = False
        self._publish_diagnostics(self._stamp())   # "reference: received", for the simulator
        self._answer()

    def _on_state(self, data: bytes) -> None:
        n = len(JOINT_NAMES)
        try:
            stamp_ns, names, q, qd, effort = self._codec.decode(data)
        except (ValueError, IndexError, UnicodeDecodeError, struct.error):
            self._refuse_state("joint_states is not a decodable sensor_msgs/JointState")
            return
        if len(q) != len(names) or len(qd) != len(names):
            self._refuse_state(f"joint_states must carry {n} positions and {n} velocities")
            return
        if tuple(names) != JOINT_NAMES:    # another order (e.g. ros2_control's joint_state_broadcaster)
            if sorted(names) != sorted(JOINT_NAMES):
                self._refuse_state(_NAMES_REASON)
                return
            index = [list(names).index(name) for name in JOINT_NAMES]
            q, qd = np.asarray(q)[index], np.asarray(qd)[index]
            effort = np.asarray(effort)[index] if len(effort) == n else effort
        if not (np.isfinite(q).all() and np.isfinite(qd).all()):
            self._refuse_state("joint_states holds non-finite positions or velocities")
            return
        # native, writable copies: the law's kernels are compiled for those
        self._state = _State(stamp_ns, np.array(q, dtype=float), np.array(qd, dtype=float),
                             np.array(effort, dtype=float))
        self._answer()

    def _on_wrench(self, index: int, data: bytes) -> None:
        try:
            stamp_ns, (fx, fy, _, _, _, tz) = cdr.wrench_stamped(data)
        except (ValueError, IndexError, UnicodeDecodeError, struct.error):
            self._refuse_state(f"arm{index + 1}/tip_wrench is not a decodable geometry_msgs/WrenchStamped")
            return
        if not (math.isfinite(fx) and math.isfinite(fy) and math.isfinite(tz)):
            self._refuse_state(f"arm{index + 1}/tip_wrench holds non-finite values")
            return
        self._wrenches[index] = (stamp_ns, (fx, fy, tz))
        self._answer()      # a lock-step core may be waiting for it

    # --------------------------------------------------------------------- answers
    def _tip_wrenches(self, stamp_ns: int) -> np.ndarray | None:
        """Both wrist wrenches if they are stamped like the state, else None."""
        if any(w is None or w[0] != stamp_ns for w in self._wrenches):
            return None
        return np.array([w[1] for w in self._wrenches])

    def _answer(self) -> None:
        """Run the core on the newest state; publish its command, if any."""
        state, core = self._state, self.core
        if state is None:
            return
        started = time.perf_counter()
        stamp_ns = state.stamp_ns
        output = core.update(stamp_ns, state.q, state.qd, state.effort, self._tip_wrenches(stamp_ns))
        if core.clock_mismatch is not None and not self._clock_reported:
            self._clock_reported = True          # once, loudly: the log and diagnostics
            self.get_logger().error(core.clock_mismatch)
            self._publish_diagnostics(_time(stamp_ns))
        if core.soft_started:
            self.get_logger().warning(
                f"taking control {np.max(np.abs(core.soft_start.offset)):.3f} rad off the reference: "
                f"soft start over {core.soft_start.duration} s")
        if output is None:
            if core.outcome == REFUSED:
                self._report_state_refusal(core.reason)
            return
        self._pub_effort.publish(self._codec.encode(stamp_ns, effort=output.torque))
        if self._group is not None:
            publisher, order, message = self._group
            message.data = order.to_group(output.torque)
            publisher.publish(message)
        if output.object_space_error is not None and self._pub_error.get_subscription_count():
            x, y, z = output.object_space_error.tolist()
            self._pub_error.publish(self._error.pack(*divmod(stamp_ns, 1_000_000_000), x, y, z))
        self._compute_us.append((time.perf_counter() - started) * 1e6)
        if core.commands % DIAGNOSTICS_EVERY == 0:
            self._publish_diagnostics(_time(stamp_ns))

    def _refuse_state(self, reason: str) -> None:
        """Count a state (or wrist wrench) refused here, and report it."""
        self._rejected_inputs.add(reason)
        self._report_state_refusal(reason)

    def _report_state_refusal(self, reason: str) -> None:
        """Log and report a refused state at most once a second (a storm of bad states
        must not become a storm of log lines and diagnostics)."""
        self._last_rejection = f"state: {reason}"
        if self._warn.ready():
            self.get_logger().warning(f"state ignored: {reason}")
            self._publish_diagnostics(self._stamp())

    def _stamp(self) -> Time:
        """The newest state's stamp (the graph's time), else the node's clock."""
        return (_time(self._state.stamp_ns) if self._state is not None
                else self.get_clock().now().to_msg())

    def _publish_diagnostics(self, stamp: Time) -> None:
        core, law = self.core, self.core.law.name
        refused = self.rejected_states + self._rejected_references.count + self._rejected_parameters.count
        soft = core.soft_start
        values = {
            "control_law": law,
            "mode": self._mode,
            "peer_mode": self._peer.peer_mode,
            "commands": str(core.commands),
            "law_switches": str(core.law_switches),
            "rejected_states": str(self.rejected_states),
            "rejected_references": str(self._rejected_references.count),
            "rejected_parameters": str(self._rejected_parameters.count),
            "last_rejection": self._last_rejection or "none",
            "reference": "received" if self.has_reference else "waiting",
            "soft_start": "active" if soft.active else "none",
            "soft_starts": str(soft.engagements),
        }
        if len(self._compute_us):
            (p50,) = self._compute_us.percentiles(50)
            values["compute_us_p50"] = f"{p50:.1f}"
            values["compute_us_max"] = f"{self._compute_us.max():.1f}"
        values["reference_clock"] = core.clock_mismatch or "agrees"
        level, message = DiagnosticStatus.OK, f"law {law}"
        if self._peer.mismatch:
            level, message = DiagnosticStatus.ERROR, f"law {law}; {self._peer.message}"
        elif core.clock_mismatch is not None:
            level, message = DiagnosticStatus.WARN, f"law {law}; {core.clock_mismatch}"
        elif refused:
            level, message = DiagnosticStatus.WARN, f"law {law}; {refused} inputs refused"
        self._pub_diag.publish(self._diagnostics.fill(stamp, level, message, values))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run coop_control controller_node``."""
    return run_node(ControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
