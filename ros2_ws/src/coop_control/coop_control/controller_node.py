"""``coop_controller``: the controller node, a thin wrapper of the control laws.

Subscribes ``joint_states`` and ``joint_reference`` (and ``arm{1,2}/tip_wrench`` for
laws that use wrist sensors), publishes ``effort_commands`` (JointState with names
and effort, stamped with the joint state it answers), ``controller/object_space_error``
(r of (14), when the law has one) and ``diagnostics``.

- ``control_law`` selects the law among :func:`~coop_control.laws.available_laws`
  (built-ins and plug-ins) and is switchable while running
  (``ros2 param set /coop_controller control_law object_space``); gains
  (``gains.kp``, ``gains.kd``, ``gains.k_object``...) too.  A change takes effect at the
  next control period, is logged and shows on ``diagnostics``; an invalid value is
  rejected with the reason and changes nothing.
- Every joint state is answered as it arrives, in both modes.  ``mode`` ``lock_step``:
  the simulator waits for the answer, and a law that uses wrist wrenches waits for the
  wrenches of the same state.  ``real_time``: the simulator steps on its own 1 kHz
  clock with the newest command; a wrench-law answers at once with the newest
  wrenches it has.  (Answering on arrival keeps the command period locked to the
  plant's sampling; on an independent 1 kHz timer the two clocks beat and 10-30 % of
  the simulator's steps found no new command, measured here.)
- The reference sample for a state stamped t is the plan's sample
  round((t - t0) / dt), held before the start and after the end.
- ``joint_states`` is read and ``effort_commands`` written as CDR bytes
  (:class:`coop_model.cdr.JointStateCodec`): the 1 kHz path builds no message objects.
- Refused inputs change nothing and are counted on ``diagnostics`` (level WARN from
  the first one on, ``last_rejection`` the newest reason): references
  (``rejected_references``: wrong joints or sizes, non-finite, unevenly timed, or
  beyond :data:`MAX_REFERENCE_POSITION`, :data:`MAX_REFERENCE_VELOCITY`,
  :data:`MAX_REFERENCE_ACCELERATION`; the previous reference stays in force),
  states (``rejected_states``: undecodable, other joints or order, non-finite, a
  non-finite wrist wrench, or a state at which the law fails or returns a
  non-finite torque: not answered) and parameter changes (``rejected_parameters``).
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
from trajectory_msgs.msg import JointTrajectory as JointTrajectoryMsg

from coop_model import cdr
from coop_model.cooperative import JOINT_NAMES, CooperativeModel
from coop_model import schema
from coop_model.parameters import CaseStudyParameters, ParameterError
from coop_model.rolling import RollingSamples
from coop_ros import topics
from coop_ros.diagnostics import DiagnosticsMessage, Throttle
from coop_ros.parameters import Rejections, declare_parameters, guard_parameter_updates
from coop_ros.runtime import run_node

from .laws import ControlLaw, Measurement, Reference, UnknownLawError, make_law
from .soft_start import SoftStart

__all__ = ["ControllerNode", "MAX_REFERENCE_POSITION", "MAX_REFERENCE_VELOCITY",
           "MAX_REFERENCE_ACCELERATION", "main"]

#: joints per arm on the graph's topics (JOINT_NAMES)
ARM_JOINTS = len(JOINT_NAMES) // 2
#: Bounds of an accepted joint reference.  Positions: one turn either way [rad]; every
#: configuration of a revolute joint has an angle within it (the case study's
#: reference stays within 3 rad).  Velocities [rad/s] and accelerations [rad/s^2]:
#: about ten and a hundred times the case study's peaks (9 rad/s, 81 rad/s^2), far
#: beyond what the arms can follow.  A reference past them is a unit or encoding error.
MAX_REFERENCE_POSITION = 2.0 * math.pi
MAX_REFERENCE_VELOCITY = 100.0
MAX_REFERENCE_ACCELERATION = 1e4
def _stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def _time(stamp_ns: int) -> Time:
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


_NAMES_REASON = f"joint_states names are not {', '.join(JOINT_NAMES)} in this order"


class _State(NamedTuple):
    """A received joint state (decoded from its CDR bytes, no message object)."""

    stamp_ns: int
    q: np.ndarray
    qd: np.ndarray
    effort: np.ndarray      # the torque the simulator applied before this state


class _Plan:
    """The received reference as arrays; ValueError (naming the point and joint) for
    one the controller must not follow (module docstring)."""

    def __init__(self, msg: JointTrajectoryMsg) -> None:
        if list(msg.joint_names) != list(JOINT_NAMES):
            raise ValueError(f"joint_reference names {list(msg.joint_names)} are not {list(JOINT_NAMES)}")
        if not msg.points:
            raise ValueError("joint_reference has no points")
        n = len(JOINT_NAMES)
        for k, p in enumerate(msg.points):
            sizes = (len(p.positions), len(p.velocities), len(p.accelerations))
            if sizes != (n, n, n):
                raise ValueError(f"joint_reference point {k} carries {sizes[0]} positions, {sizes[1]} "
                                 f"velocities and {sizes[2]} accelerations; every point needs {n} of each")
        offsets = np.array([_stamp_ns(p.time_from_start) for p in msg.points], dtype=np.int64)
        self.t0_ns = _stamp_ns(msg.header.stamp) + int(offsets[0])   # the first point's time
        self.q = np.array([p.positions for p in msg.points], dtype=float)
        self.qd = np.array([p.velocities for p in msg.points], dtype=float)
        self.qdd = np.array([p.accelerations for p in msg.points], dtype=float)
        if not all(np.isfinite(a).all() for a in (self.q, self.qd, self.qdd)):
            raise ValueError("joint_reference holds non-finite values")
        for label, values, bound, unit in (("position", self.q, MAX_REFERENCE_POSITION, "rad"),
                                           ("velocity", self.qd, MAX_REFERENCE_VELOCITY, "rad/s"),
                                           ("acceleration", self.qdd, MAX_REFERENCE_ACCELERATION, "rad/s^2")):
            k, i = np.unravel_index(np.argmax(np.abs(values)), values.shape)
            if abs(values[k, i]) > bound:
                raise ValueError(f"joint_reference point {k} asks {JOINT_NAMES[i]} for a {label} of "
                                 f"{values[k, i]:.6g} {unit}, beyond the bound of ±{bound:.6g} {unit}")
        self.dt_ns = int(offsets[1] - offsets[0]) if len(offsets) > 1 else 1
        if self.dt_ns <= 0 or (len(offsets) > 1 and np.any(np.diff(offsets) != self.dt_ns)):
            raise ValueError("joint_reference points must be evenly spaced in increasing time_from_start")

    def sample(self, stamp_ns: int) -> Reference:
        k = int(round((stamp_ns - self.t0_ns) / self.dt_ns))
        k = min(max(k, 0), len(self.q) - 1)
        return Reference(self.q[k], self.qd[k], self.qdd[k])


class ControllerNode(Node):
    """The controller node (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("coop_controller", **kwargs)
        self._values = declare_parameters(self, "coop_controller")
        self._mode = self._values["mode"]
        self._soft = SoftStart(self._values["soft_start_time"], self._values["soft_start_threshold"])
        #: our latest commands (a ring of rows): the simulator applies one of them when
        #: we are in control (in real time not always the newest)
        self._recent_commands = np.full((20, len(JOINT_NAMES)), np.nan)
        self._warn = Throttle(1.0)
        self._model: CooperativeModel | None = None
        self._law = self._build_law(self._values)
        self._rejected_parameters = guard_parameter_updates(
            self, self._values, self._validate, self._adopt, on_refusal=self._on_parameter_refusal)
        self._rejected_references = Rejections()
        self._rejected_states = Rejections()
        self._last_rejection = ""      # the newest refusal of any kind, with its kind
        self._plan: _Plan | None = None
        self._state: _State | None = None
        #: the newest wrist wrench of each arm: (stamp ns, (fx, fy, tz))
        self._wrenches: list[tuple[int, tuple[float, float, float]] | None] = [None, None]
        self._answered_ns = -1
        self.commands = 0
        self.law_switches = 0
        self._compute_us = RollingSamples(1000)
        self._diagnostics = DiagnosticsMessage("coop_controller", "controller")
        self._codec = cdr.JointStateCodec(JOINT_NAMES)    # joint_states in, effort_commands out

        reliable = topics.STREAM_QOS
        self._pub_effort = self.create_publisher(JointState, topics.EFFORT_COMMANDS, reliable)
        self._pub_error = self.create_publisher(Vector3Stamped, topics.OBJECT_SPACE_ERROR, reliable)
        self._pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, reliable)
        self.create_subscription(JointState, topics.JOINT_STATES, self._on_state, reliable, raw=True)
        self.create_subscription(JointTrajectoryMsg, topics.JOINT_REFERENCE, self._on_reference,
                                 topics.REFERENCE_QOS)
        self._reliable = reliable
        self._wrench_subscriptions: list = []
        self._subscribe_wrenches(self._law)
        self._error = Vector3Stamped()
        self._error.header.frame_id = "world"
        self.get_logger().info(f"{self._mode} controller, law {self._law.name}")

    # ----------------------------------------------------------------- parameters
    def _build_law(self, values: Mapping[str, Any]) -> ControlLaw:
        shared = CaseStudyParameters.from_parameters(values)
        if shared.arm.link_lengths.size != ARM_JOINTS:
            raise ParameterError(f"parameter 'arm.link_lengths' must have {ARM_JOINTS} values, one per "
                                 f"joint of each arm on the graph's topics ({', '.join(JOINT_NAMES)}), "
                                 f"got {shared.arm.link_lengths.size}")
        name = values["control_law"]
        model = self._model or CooperativeModel.from_parameters(shared)
        self._model = model
        try:
            law = make_law(name, model, shared.gains, control_period=shared.control_period)
        except UnknownLawError as exc:
            raise ParameterError(f"parameter 'control_law': {exc}") from None
        # One evaluation now, at the initial configuration: compiles the law's kernels
        # before the first state arrives (a first-call compile of a second or more would
        # make a lock-step simulator time out) and rejects a law that cannot run.
        q0 = shared.initial_joint_positions
        zeros = np.zeros_like(q0)
        try:
            torque = law.compute(Measurement(q0, zeros, np.zeros((2, 3))), Reference(q0, zeros, zeros)).torque
        except Exception as exc:  # a plug-in law may fail in any way: report it as the parameter's fault
            raise ParameterError(f"parameter 'control_law': law {name!r} fails at the initial "
                                 f"configuration: {exc}") from None
        if np.shape(torque) != q0.shape or not np.isfinite(torque).all():
            raise ParameterError(f"parameter 'control_law': law {name!r} returns a torque that is not "
                                 f"{q0.size} finite values at the initial configuration: {torque!r}")
        law.reset()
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
        return self._law

    def _adopt(self, law: ControlLaw, changed: frozenset[str]) -> None:
        self._soft.duration = self._values["soft_start_time"]
        self._soft.threshold = self._values["soft_start_threshold"]
        self._subscribe_wrenches(law)
        if law.name != self._law.name:
            self.law_switches += 1
            self.get_logger().info(f"control law switched: {self._law.name} -> {law.name}")
        self._law = law

    @property
    def has_reference(self) -> bool:
        """Whether a valid ``joint_reference`` has been received."""
        return self._plan is not None

    @property
    def law(self) -> ControlLaw:
        """The active control law."""
        return self._law

    @property
    def rejected_states(self) -> int:
        """Joint states (and wrist wrenches) refused, never answered."""
        return self._rejected_states.count

    @property
    def rejected_references(self) -> int:
        """``joint_reference`` messages refused (the previous reference stayed)."""
        return self._rejected_references.count

    # ------------------------------------------------------------------- callbacks
    def _on_reference(self, msg: JointTrajectoryMsg) -> None:
        try:
            plan = _Plan(msg)
        except ValueError as exc:
            self._rejected_references.add(str(exc))
            self._last_rejection = f"joint_reference: {exc}"
            kept = "the previous reference stays" if self._plan is not None else "no reference yet"
            self.get_logger().error(f"joint_reference rejected ({kept}): {exc}")
            self._publish_diagnostics(self._stamp())
            return
        self._plan = plan
        self._answer()

    def _on_state(self, data: bytes) -> None:
        n = len(JOINT_NAMES)
        try:
            stamp_ns, names, q, qd, effort = self._codec.decode(data)
        except (ValueError, IndexError, UnicodeDecodeError, struct.error):
            self._refuse_state("joint_states is not a decodable sensor_msgs/JointState")
            return
        if tuple(names) != JOINT_NAMES:
            self._refuse_state(_NAMES_REASON)
            return
        if len(q) != n or len(qd) != n:
            self._refuse_state(f"joint_states must carry {n} positions and {n} velocities")
            return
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
        if self._mode == "lock_step" and self._law.uses_tip_wrenches:
            self._answer()

    # --------------------------------------------------------------------- control
    def _tip_wrenches(self, stamp_ns: int) -> np.ndarray | None:
        """Both wrist wrenches if they are stamped like the state, else None."""
        if any(w is None or w[0] != stamp_ns for w in self._wrenches):
            return None
        return np.array([w[1] for w in self._wrenches])

    def _answer(self) -> None:
        """Compute and publish the command for the newest state, once per state."""
        state, plan, law = self._state, self._plan, self._law
        if state is None or plan is None:
            return
        stamp_ns = state.stamp_ns
        if stamp_ns == self._answered_ns:
            return
        wrenches = self._tip_wrenches(stamp_ns) if law.uses_tip_wrenches else None
        if law.uses_tip_wrenches and wrenches is None and self._mode == "lock_step":
            return  # wait for the wrenches of this state
        started = time.perf_counter()
        q, qd = state.q, state.qd
        reference = plan.sample(stamp_ns)
        t = stamp_ns * 1e-9
        if not self._soft.active and not self._in_control(state) and self._soft.engage(t, q, reference):
            self.get_logger().warning(
                f"taking control {np.max(np.abs(q - reference.q)):.3f} rad off the reference: "
                f"soft start over {self._soft.duration} s")
        self._answered_ns = stamp_ns      # answered or refused, once
        try:
            with np.errstate(all="ignore"):     # an overflow is judged below, not warned about
                result = law.compute(Measurement(q, qd, wrenches), self._soft.apply(t, reference))
            torque_ok = np.shape(result.torque) == q.shape and np.isfinite(result.torque).all()
        except Exception as exc:  # a plug-in law may fail in any way: refuse the state, keep running
            self._refuse_state(f"law {law.name} fails at the state stamped {t:.6f} s: "
                               f"{type(exc).__name__}: {exc}")
            return
        if not torque_ok:
            self._refuse_state(f"law {law.name} returns a torque that is not {q.size} finite values "
                               f"at the state stamped {t:.6f} s")
            return
        self._pub_effort.publish(self._codec.encode(stamp_ns, effort=result.torque))
        self._recent_commands[self.commands % len(self._recent_commands)] = result.torque
        self.commands += 1
        if result.object_space_error is not None and self._pub_error.get_subscription_count():
            error = self._error
            error.header.stamp = _time(stamp_ns)
            error.vector.x, error.vector.y, error.vector.z = (float(v) for v in result.object_space_error)
            self._pub_error.publish(error)
        self._compute_us.append((time.perf_counter() - started) * 1e6)
        if self.commands % 100 == 0:
            self._publish_diagnostics(_time(stamp_ns))

    def _refuse_state(self, reason: str) -> None:
        """Count a refused state (or wrist wrench); log and report at most once a second
        (a storm of bad states must not become a storm of log lines and diagnostics)."""
        self._rejected_states.add(reason)
        self._last_rejection = f"state: {reason}"
        if self._warn.ready():
            self.get_logger().warning(f"state ignored: {reason}")
            self._publish_diagnostics(self._stamp())

    def _stamp(self) -> Time:
        """The newest state's stamp (the graph's time), else the node's clock."""
        return (_time(self._state.stamp_ns) if self._state is not None
                else self.get_clock().now().to_msg())

    def _in_control(self, state: _State) -> bool:
        """Whether the torque the simulator applied before this state (its effort) is
        one of our recent commands: false at start and after the simulator held an old
        command or braked."""
        if state.effort.shape != (len(JOINT_NAMES),):
            return False
        return bool((np.abs(self._recent_commands - state.effort).max(axis=1) <= 1e-9).any())

    def _publish_diagnostics(self, stamp: Time) -> None:
        refused = (self._rejected_states.count + self._rejected_references.count
                   + self._rejected_parameters.count)
        values = {
            "control_law": self._law.name,
            "mode": self._mode,
            "commands": str(self.commands),
            "law_switches": str(self.law_switches),
            "rejected_states": str(self._rejected_states.count),
            "rejected_references": str(self._rejected_references.count),
            "rejected_parameters": str(self._rejected_parameters.count),
            "last_rejection": self._last_rejection or "none",
            "reference": "received" if self._plan is not None else "waiting",
            "soft_start": "active" if self._soft.active else "none",
            "soft_starts": str(self._soft.engagements),
        }
        if len(self._compute_us):
            (p50,) = self._compute_us.percentiles(50)
            values["compute_us_p50"] = f"{p50:.1f}"
            values["compute_us_max"] = f"{self._compute_us.max():.1f}"
        level, message = DiagnosticStatus.OK, f"law {self._law.name}"
        if refused:
            level, message = DiagnosticStatus.WARN, f"law {self._law.name}; {refused} inputs refused"
        self._pub_diag.publish(self._diagnostics.fill(stamp, level, message, values))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run coop_control controller_node``."""
    return run_node(ControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
