"""``coop_sim``: the simulator node, a thin wrapper of :class:`ClosedChainSimulator`.

Publishes ``joint_states`` (effort = the torque applied), ``object/pose``,
``object/twist``, ``arm{1,2}/tip_wrench`` (the constraint wrench lambda_j in world axes
at the tip), ``object/internal_wrench`` (h_i at the object centre), ``clock``,
``diagnostics`` and ``scene/markers``; subscribes ``effort_commands``.  The wrenches
published with state k are those at state k under the torque held before it.

Modes (parameter ``mode``, architecture.md "Time and rate"):

- ``lock_step`` (default): the simulator owns time.  It publishes state k and
  ``clock`` = t_k, waits for the command stamped t_k, holds it for one period, steps.
  If no valid command comes within ``command_timeout`` wall seconds it steps with the
  fallback (hold the last command for ``hold_timeout`` s of simulated time, then
  brake) and counts a missed command: it never deadlocks.
- ``real_time``: a 1 kHz wall-clock timer steps with the newest valid command;
  stamps are the node's clock.  Steps that found no command newer than the previous
  one are counted as not fresh and reported, with the command round trip (state
  published to command received) and the time per tick (p50/p99 over the last 1000).
  The commands are read at each tick from a
  :class:`~coop_ros.polled.PolledSubscription` (node ``<name>_command_reader``),
  not by the executor: DDS keeps the newest ``topics.COMMAND_DEPTH`` and a step reads at most
  that many, so a storm on ``effort_commands`` costs each step a
  bounded time instead of starving the timer.  A late tick is not caught up: the plant
  pauses (stepping the missed periods on the held command is a control delay of
  several periods, which destabilized the joint-space law under a storm).

Service ``~/emergency_stop`` (std_srvs/Trigger) brakes the arms until
``~/release`` (std_srvs/Trigger).  ``~/start`` starts a node launched with
``autostart:=false`` (the case-study runner does this once the recorder is listening).

A step whose result is no state of the system (non-finite, the object beyond the
arms' reach, faster than :data:`~coop_sim.simulator.MAX_SPEED`, off the grasp: see
:class:`~coop_sim.simulator.SimulationDiverged`) ends the run: that state is never
published, nothing more is integrated, ``diagnostics`` goes out at level ERROR with
``diverged: true`` and ``finished: true``, and a run with a ``duration`` ends its
process with status 2 (``exit_code``).  Refused parameter changes and rejected
commands are counted on ``diagnostics`` with the newest reason (``last_rejection``).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, TwistStamped, WrenchStamped
from rclpy.duration import Duration
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from coop_model import cdr
from coop_model.cooperative import JOINT_NAMES, CooperativeModel
from coop_model import schema
from coop_model.parameters import CaseStudyParameters, ParameterError
from coop_model.rolling import RollingSamples
from coop_ros import topics
from coop_ros.diagnostics import DiagnosticsMessage, Throttle
from coop_ros.parameters import declare_parameters, guard_parameter_updates
from coop_ros.polled import PolledSubscription
from coop_ros.runtime import run_node

from .command_gate import REJECTION_REASONS, CommandGate, CommandRejected, Fallback
from .scene import scene_markers
from .simulator import ClosedChainSimulator, SimulationDiverged

__all__ = ["SimNode", "SimConfig", "main"]

#: steps between two counts of the optional topics' subscribers
SUBSCRIBER_REFRESH = 50
#: joints per arm on the graph's topics (JOINT_NAMES)
ARM_JOINTS = len(JOINT_NAMES) // 2
#: exit status of a run with a duration that diverged
DIVERGED_EXIT_CODE = 2
#: wall seconds a diverged run waits for its last diagnostics to be acknowledged
FINAL_DIAGNOSTICS_TIMEOUT = 1.0

@dataclass(frozen=True, eq=False)
class SimConfig:
    """The simulator node's validated parameters."""

    shared: CaseStudyParameters
    true_radius: float
    mode: str
    duration: float
    autostart: bool
    command_timeout: float
    hold_timeout: float
    brake_damping: np.ndarray
    effort_limit: np.ndarray
    marker_period: float
    diagnostics_period: float

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any]) -> "SimConfig":
        """Validated against :mod:`coop_model.schema` (section ``coop_sim``)."""
        shared = CaseStudyParameters.from_parameters(values)
        if shared.arm.link_lengths.size != ARM_JOINTS:
            raise ParameterError(f"parameter 'arm.link_lengths' must have {ARM_JOINTS} values, one per "
                                 f"joint of each arm on the graph's topics ({', '.join(JOINT_NAMES)}), "
                                 f"got {shared.arm.link_lengths.size}")
        own = schema.validate("coop_sim", values, complete=False)
        for parameter in schema.NODES["coop_sim"]:
            if parameter.name not in own:
                raise ParameterError(f"parameter '{parameter.name}' is missing")
        return cls(shared=shared, true_radius=own["true_radius"], mode=own["mode"],
                   duration=own["duration"], autostart=own["autostart"],
                   command_timeout=own["command_timeout"], hold_timeout=own["hold_timeout"],
                   brake_damping=np.array(own["brake_damping"]),
                   effort_limit=np.array(own["effort_limit"]),
                   marker_period=own["marker_period"], diagnostics_period=own["diagnostics_period"])


class SimNode(Node):
    """The simulator node (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("coop_sim", **kwargs)
        self._values = declare_parameters(self, "coop_sim")
        self._config = SimConfig.from_parameters(self._values)
        self._rejected_parameters = guard_parameter_updates(
            self, self._values, self._validate, self._adopt, on_refusal=self._on_parameter_refusal)
        #: the newest rejection (a parameter change's reason, or the CommandRejected,
        #: formatted only when reported)
        self._last_rejection: object = ""
        #: set to end the process (coop_ros.runtime.run_node): a diverged run
        self.exit_code: int | None = None
        config = self._config
        model = CooperativeModel.from_parameters(config.shared, radius=config.true_radius)
        try:
            self._sim = ClosedChainSimulator.assembled(model, config.shared.initial_object_pose)
        except ValueError as exc:
            raise ParameterError(f"parameter 'initial.object_pose' with 'true_radius' "
                                 f"{config.true_radius}: {exc}") from None
        # compile the kernels now (a first step, then the wrenches, on a scratch copy;
        # the command gate compiles its own): a compile inside the lock-step loop would
        # look like a missing command
        scratch = ClosedChainSimulator.assembled(model, config.shared.initial_object_pose)
        scratch.step(np.zeros(model.n_joints), config.shared.control_period)
        scratch.outputs
        self._codec = cdr.JointStateCodec(JOINT_NAMES)   # joint_states out
        self._period_ns = int(round(config.shared.control_period * 1e9))
        self._step = 0
        self._gate = CommandGate(JOINT_NAMES)
        self._warn = Throttle(1.0)
        self._fallback = Fallback(config.hold_timeout, config.brake_damping)
        self._estop = False
        self._saturated = np.zeros(model.n_joints, dtype=bool)
        self._saturation_steps = 0
        self._fresh_steps = 0
        self._last_applied_ns = -1
        self._published_ns = -1
        self._published_wall_ns: dict[int, int] = {}   # real time: state stamp -> wall time sent
        self._round_trip_us = RollingSamples(1000)
        self._tick_us = RollingSamples(1000)      # real time: wall time per tick
        self._diagnostics = DiagnosticsMessage("coop_sim", "simulation")
        self._running = False
        self._finished = False
        self._divergence = ""       # why the run diverged, once it has
        self._waiting_since = 0.0
        self._wall_start = 0.0

        self._make_messages()
        reliable = topics.STREAM_QOS
        self._pub_joints = self.create_publisher(JointState, topics.JOINT_STATES, reliable)
        self._pub_pose = self.create_publisher(PoseStamped, topics.OBJECT_POSE, reliable)
        self._pub_twist = self.create_publisher(TwistStamped, topics.OBJECT_TWIST, reliable)
        self._pub_tips = [self.create_publisher(WrenchStamped, name, reliable)
                          for name in topics.TIP_WRENCHES]
        self._pub_internal = self.create_publisher(WrenchStamped, topics.INTERNAL_WRENCH, reliable)
        self._pub_clock = self.create_publisher(Clock, topics.CLOCK, reliable)
        self._pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, reliable)
        self._pub_markers = self.create_publisher(MarkerArray, topics.SCENE_MARKERS, reliable)
        self._optional_publishers = (*self._pub_tips, self._pub_internal, self._pub_pose,
                                     self._pub_twist, self._pub_markers)
        self._subscribed: set = set()
        # raw CDR: a command is checked from its bytes before any message object is
        # built (rclpy's deserialisation costs far more); in real time read at the
        # tick, not by the executor (module docstring)
        self._inbox: PolledSubscription | None = None
        if config.mode == "lock_step":
            self.create_subscription(JointState, topics.EFFORT_COMMANDS, self._on_command, reliable,
                                     raw=True)
        else:
            self._inbox = PolledSubscription(self, JointState, topics.EFFORT_COMMANDS,
                                             topics.command_qos(), "command_reader")
        self.create_service(Trigger, "~/emergency_stop", self._on_emergency_stop)
        self.create_service(Trigger, "~/release", self._on_release)
        self.create_service(Trigger, "~/start", self._on_start)
        if config.mode == "lock_step":
            self._timer = self._make_watchdog(config.command_timeout)
        else:
            self._timer = self.create_timer(config.shared.control_period, self._real_time_tick)
        self.get_logger().info(
            f"{config.mode} simulation, true radius {config.true_radius} m, "
            f"{'running' if config.autostart else 'waiting for ~/start'}")
        if config.autostart:
            self.start()

    # ----------------------------------------------------------------- parameters
    def _make_watchdog(self, command_timeout: float):
        """Lock-step: a timer that only has to notice a missing command (a quarter of
        the timeout, between 1 and 50 ms)."""
        return self.create_timer(min(0.05, max(1e-3, command_timeout / 4)), self._lock_step_watchdog)

    def _on_parameter_refusal(self) -> None:
        self._last_rejection = f"parameter change: {self._rejected_parameters.last}"
        self._publish_diagnostics(self._stamp())

    def _validate(self, candidate: Mapping[str, Any], changed: frozenset[str]) -> SimConfig:
        return SimConfig.from_parameters(candidate)

    def _adopt(self, config: SimConfig, changed: frozenset[str]) -> None:
        if "command_timeout" in changed and config.mode == "lock_step":
            self.destroy_timer(self._timer)
            self._timer = self._make_watchdog(config.command_timeout)
        self._config = config
        self._fallback.hold_timeout = config.hold_timeout
        self._fallback.brake_damping = config.brake_damping

    # -------------------------------------------------------------------- control
    @property
    def simulator(self) -> ClosedChainSimulator:
        """The simulator core (read it, do not step it from outside)."""
        return self._sim

    @property
    def finished(self) -> bool:
        """True once ``duration`` of simulated time has been run, or the run diverged."""
        return self._finished

    @property
    def diverged(self) -> bool:
        """True once a step diverged (the run ended there)."""
        return bool(self._divergence)

    @property
    def missed_commands(self) -> int:
        return self._fallback.missed

    @property
    def saturation_steps(self) -> int:
        """Steps whose command exceeded ``effort_limit`` on some joint (applied clipped)."""
        return self._saturation_steps

    @property
    def rejected_commands(self) -> dict[str, int]:
        return {reason: self._gate.rejected[reason] for reason in REJECTION_REASONS}

    def start(self) -> None:
        """Publish the initial state and start stepping."""
        if self._running:
            return
        self._running = True
        self._wall_start = time.monotonic()
        self._publish_state()

    def _now_ns(self) -> int:
        return self._step * self._period_ns

    def _state_stamp_ns(self) -> int:
        """Stamp of the current state: simulated time in lock-step, else the node clock."""
        if self._config.mode == "lock_step":
            return self._now_ns()
        return self.get_clock().now().nanoseconds

    def destroy_node(self) -> None:
        if self._inbox is not None:
            self._inbox.destroy()
        super().destroy_node()

    def _on_command(self, data: bytes) -> None:
        """Lock-step: a command delivered by the executor; the one stamped like the
        current state advances time."""
        if not self._running or self._finished:
            return
        try:
            # a repeat of the applied one is ignored; other stale answers are expected
            checked = self._gate.check(data, self._published_ns, self._published_ns,
                                       repeat_ns=self._last_applied_ns)
        except CommandRejected as exc:
            self._last_rejection = exc
            if exc.reason != "stale" and self._warn.ready():
                self.get_logger().warning(f"rejected effort command: {exc}")
            return
        if checked is not None:
            stamp_ns, torque = checked
            self._fallback.accept(torque, self._sim.t)
            self._last_applied_ns = stamp_ns
            self._advance(torque, fresh=True)

    def _take_commands(self, items: list[tuple[bytes, Mapping[str, int]]]) -> tuple[int, np.ndarray] | None:
        """Real time: (stamp ns, torque) of the newest valid command among those that
        came since the last tick, answering a state newer than the last applied
        command, or None."""
        rejected = sum(self._gate.rejected.values())
        found = self._gate.newest_valid([data for data, _ in items], self._last_applied_ns + 1,
                                        self._published_ns, repeat_ns=self._last_applied_ns)
        if sum(self._gate.rejected.values()) > rejected:
            self._last_rejection = self._gate.last_rejection()
            if self._warn.ready():
                self.get_logger().warning(f"rejected effort command: {self._last_rejection}")
        if found is None:
            return None
        index, stamp_ns, torque = found
        self._fallback.accept(torque, self._sim.t)
        sent_ns = self._published_wall_ns.get(stamp_ns)
        if sent_ns is not None:
            self._round_trip_us.append((items[index][1]["received_timestamp"] - sent_ns) * 1e-3)
        return stamp_ns, torque

    def _lock_step_watchdog(self) -> None:
        if not self._running or self._finished:
            return
        if time.monotonic() - self._waiting_since > self._config.command_timeout:
            self._advance(self._fallback_torque(), fresh=False)

    def _real_time_tick(self) -> None:
        started = time.perf_counter()
        items = self._inbox.take_all()
        if not self._running or self._finished:
            return
        command = self._take_commands(items) if items else None
        if command is not None:
            self._last_applied_ns, torque = command
            self._advance(torque, fresh=True)
        else:
            self._advance(self._fallback_torque(), fresh=False)
        self._tick_us.append((time.perf_counter() - started) * 1e6)

    def _fallback_torque(self) -> np.ndarray:
        """No fresh command: the fallback (a missed command; braking under an emergency stop)."""
        state = self._sim.state
        return self._fallback.torque(self._sim.t, state.qd,
                                     lambda: self._sim.model.gravity_compensation(state.q),
                                     force_brake=self._estop)

    def _advance(self, torque: np.ndarray, fresh: bool) -> None:
        """Apply ``torque`` (limited) for one period, step, publish the new state."""
        if self._estop and fresh:       # braking on demand: the command came, it is not missed
            state = self._sim.state
            torque = self._fallback.brake(state.qd, self._sim.model.gravity_compensation(state.q))
        limit = self._config.effort_limit
        self._saturated = np.abs(torque) > limit
        if self._saturated.any():
            self._saturation_steps += 1
        applied = np.clip(torque, -limit, limit)
        try:
            self._sim.step(applied, self._config.shared.control_period)
        except SimulationDiverged as exc:
            self._end_diverged(exc)
            return
        self._fresh_steps += int(fresh)
        self._step += 1
        if self._config.duration > 0.0 and self._sim.t >= self._config.duration - 1e-12:
            self._finished = True
        self._publish_state()

    def _end_diverged(self, exc: SimulationDiverged) -> None:
        """End the run at the last good state (module docstring): one error line, the
        final diagnostics, and with a ``duration`` the exit status once they are out."""
        self._divergence, self._finished = str(exc), True
        ending = self._config.duration > 0.0
        self.get_logger().error(f"{exc}; simulation stopped"
                                + (f", exiting with status {DIVERGED_EXIT_CODE}" if ending else ""))
        self._publish_diagnostics(self._stamp())
        if ending:
            self._pub_diag.wait_for_all_acked(Duration(seconds=FINAL_DIAGNOSTICS_TIMEOUT))
            self.exit_code = DIVERGED_EXIT_CODE

    def _stamp(self) -> Time:
        """Stamp of the current state, for diagnostics outside a step."""
        sec, nanosec = divmod(self._state_stamp_ns(), 1_000_000_000)
        return Time(sec=sec, nanosec=nanosec)

    def _on_emergency_stop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self._estop = True
        self.get_logger().warning("emergency stop: braking the arms")
        response.success, response.message = True, "braking"
        return response

    def _on_release(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self._estop = False
        self.get_logger().info("emergency stop released")
        response.success, response.message = True, "released"
        return response

    def _on_start(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        already = self._running
        self.start()
        response.success, response.message = True, "already running" if already else "started"
        return response

    # ------------------------------------------------------------------ publishing
    def _make_messages(self) -> None:
        """Messages built once and refilled every step (building rclpy messages costs
        more than publishing them)."""
        self._msg_clock = Clock()
        self._msg_pose = PoseStamped()
        self._msg_twist = TwistStamped()
        self._msg_tips = [WrenchStamped(), WrenchStamped()]
        self._msg_internal = WrenchStamped()
        for msg in (self._msg_pose, self._msg_twist, self._msg_internal, *self._msg_tips):
            msg.header.frame_id = "world"

    def _publish_state(self) -> None:
        """Publish state k: the wrist wrenches (before it, for a law that uses them),
        ``joint_states`` (the controller's trigger) at once, then the pose, twist,
        ``clock``, markers and diagnostics.  Topics nobody subscribes to are not filled
        nor serialized (about 40 us each per step, 0.5 ms for the markers) and the
        wrenches are not even computed (~100 us) when nobody takes them; subscribers
        are counted every ``SUBSCRIBER_REFRESH`` steps (a new one gets its first message
        within as many).  ``joint_states``, ``clock`` and ``diagnostics`` always go out."""
        stamp_ns = self._state_stamp_ns()
        self._published_ns = stamp_ns
        if self._inbox is not None:
            sent = self._published_wall_ns
            sent[stamp_ns] = time.time_ns()
            if len(sent) > 20:
                del sent[next(iter(sent))]
        if self._step % SUBSCRIBER_REFRESH == 0:
            self._subscribed = {p for p in self._optional_publishers if p.get_subscription_count()}
        subscribed = self._subscribed
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        state = self._sim.state
        wrenches = ((self._pub_tips[0], self._msg_tips[0], lambda out: out.tip_wrenches[0]),
                    (self._pub_tips[1], self._msg_tips[1], lambda out: out.tip_wrenches[1]),
                    (self._pub_internal, self._msg_internal, lambda out: out.internal_wrench))
        for publisher, msg, pick in wrenches:
            if publisher in subscribed:
                wrench = pick(self._sim.outputs)
                msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
                force, torque = msg.wrench.force, msg.wrench.torque
                force.x, force.y, torque.z = float(wrench[0]), float(wrench[1]), float(wrench[2])
                publisher.publish(msg)
        self._pub_joints.publish(self._codec.encode(stamp_ns, state.q, state.qd, self._sim.torque))
        if self._pub_pose in subscribed:
            pose = self._msg_pose
            pose.header.stamp.sec, pose.header.stamp.nanosec = sec, nanosec
            x, y, phi = state.object_pose.tolist()
            pose.pose.position.x, pose.pose.position.y = x, y
            pose.pose.orientation.z, pose.pose.orientation.w = math.sin(0.5 * phi), math.cos(0.5 * phi)
            self._pub_pose.publish(pose)
        if self._pub_twist in subscribed:
            twist = self._msg_twist
            twist.header.stamp.sec, twist.header.stamp.nanosec = sec, nanosec
            vx, vy, omega = state.object_twist.tolist()
            twist.twist.linear.x, twist.twist.linear.y, twist.twist.angular.z = vx, vy, omega
            self._pub_twist.publish(twist)
        clock_sec, clock_nanosec = divmod(self._now_ns(), 1_000_000_000)
        self._msg_clock.clock.sec, self._msg_clock.clock.nanosec = clock_sec, clock_nanosec
        self._pub_clock.publish(self._msg_clock)
        period = self._config.shared.control_period
        if (self._step % max(1, int(round(self._config.marker_period / period))) == 0
                and self._pub_markers in subscribed):
            self._pub_markers.publish(scene_markers(self._sim.model, state, self._sim.outputs,
                                                    Time(sec=sec, nanosec=nanosec)))
        if self._finished or self._step % max(1, int(round(self._config.diagnostics_period / period))) == 0:
            self._publish_diagnostics(Time(sec=sec, nanosec=nanosec))
        self._waiting_since = time.monotonic()  # the command's wait starts once all is out

    def _publish_diagnostics(self, stamp: Time) -> None:
        wall = max(time.monotonic() - self._wall_start, 1e-9)
        steps = max(self._step, 1)
        values = {
            "mode": self._config.mode,
            "simulated_time": f"{self._sim.t:.6f}",
            "object_pose": " ".join(f"{v:.6f}" for v in self._sim.state.object_pose),
            "steps": str(self._step),
            "missed_commands": str(self._fallback.missed),
            "fresh_command_fraction": f"{self._fresh_steps / steps:.6f}",
            "fallback": "brake" if self._fallback.braking else "none",
            "emergency_stop": str(self._estop).lower(),
            "saturated_joints": ",".join(n for n, s in zip(JOINT_NAMES, self._saturated) if s) or "none",
            "saturation_steps": str(self._saturation_steps),
            "realtime_factor": f"{self._sim.t / wall:.3f}",
            "finished": str(self._finished).lower(),
            "diverged": str(self.diverged).lower(),
            "rejected_parameters": str(self._rejected_parameters.count),
            "last_rejection": str(self._last_rejection) or "none",
        }
        values.update({f"rejected_{reason}": str(count) for reason, count in self.rejected_commands.items()})
        for key, samples in (("command_round_trip_us", self._round_trip_us), ("tick_us", self._tick_us)):
            if len(samples):
                p50, p99 = samples.percentiles(50, 99)
                values[f"{key}_p50"], values[f"{key}_p99"] = f"{p50:.1f}", f"{p99:.1f}"
        violation = self._sim.constraint_violation()
        values["constraint_violation_m"] = f"{violation[0]:.3e}"
        level = DiagnosticStatus.OK
        message = "running"
        if self._divergence:
            level, message = DiagnosticStatus.ERROR, self._divergence
        elif self._estop:
            level, message = DiagnosticStatus.ERROR, "emergency stop: braking"
        elif self._fallback.braking:
            level, message = DiagnosticStatus.ERROR, "no commands: braking fallback"
        elif self._fallback.missed or any(self._gate.rejected.values()) or self._saturated.any():
            level, message = DiagnosticStatus.WARN, "missed, rejected or saturated commands"
        elif self._rejected_parameters.count:
            level, message = DiagnosticStatus.WARN, "refused parameter changes"
        if self._finished:
            message = "finished; " + message
        self._pub_diag.publish(self._diagnostics.fill(stamp, level, message, values))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run coop_sim sim_node``."""
    return run_node(SimNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
