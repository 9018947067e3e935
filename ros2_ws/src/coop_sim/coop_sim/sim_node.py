"""``coop_sim``: the simulator node, a thin wrapper of :class:`~coop_sim.actuation.Plant`
(the :class:`~coop_sim.simulator.ClosedChainSimulator` of the true radius, stepped
through an :class:`~coop_sim.actuation.Actuation`).

Publishes the state topics (:mod:`coop_sim.state_topics`: ``joint_states`` with
effort = the torque applied, the tip and internal wrenches, the object's pose and
twist, ``clock``, ``scene/markers``) and ``diagnostics``; subscribes
``effort_commands`` and ``diagnostics`` (the controller's ``mode``).

Where each behaviour lives: the dynamics and the refusal of a diverging step in
:mod:`coop_sim.simulator`; the checks of a command's bytes in
:class:`~coop_sim.command_gate.CommandGate`; the torque applied (emergency stop,
hold-then-brake fallback, missed count, effort limit, saturation count) and the
stepping (stamps t_k = k period, the end at ``duration`` or at a divergence) in
:mod:`coop_sim.actuation`; the agreement of ``mode`` with the controller's in
:mod:`coop_ros.peer_mode`.  This node holds the parameters (:mod:`coop_sim.config`),
the timers, which command the gate passes on, publishing, services and diagnostics.

Modes (parameter ``mode``, docs/architecture.md §4):

- ``lock_step`` (default): the simulator owns time.  It publishes state k and
  ``clock`` = t_k, waits for the command stamped t_k, holds it for one period, steps.
  Without a valid command within ``command_timeout`` wall seconds it steps without
  one (the fallback): it never deadlocks.
- ``real_time``: a 1 kHz wall-clock timer steps with the newest valid command;
  stamps are the node's clock.  Steps without a command newer than the previous one
  are not fresh; the command round trip (state published to command received) and
  the time per tick are reported (p50/p99 over the last 1000).  Commands are read at
  each tick from a :class:`~coop_ros.polled.PolledSubscription` (node
  ``<name>_command_reader``), at most ``topics.COMMAND_DEPTH`` of them, so a storm on
  ``effort_commands`` costs each step a bounded time instead of starving the timer.
  A late tick is not caught up: the plant pauses (stepping the missed periods on the
  held command is a control delay that destabilized the joint-space law under a storm).

Services (std_srvs/Trigger): ``~/emergency_stop`` brakes the arms until
``~/release`` (in-process: :meth:`SimNode.emergency_stop`, :meth:`SimNode.release`);
``~/start`` starts a node launched with ``autostart:=false``.

A diverged run is reported here: that state is never published, ``diagnostics`` goes
out at level ERROR with ``diverged: true`` and ``finished: true``, and a run with a
``duration`` ends its process with status 2 (``exit_code``).  Refused parameter
changes and rejected commands are counted on ``diagnostics`` with the newest reason
(``last_rejection``); a controller in another mode makes the level ERROR.
"""
from __future__ import annotations

import time
from typing import Any, Callable, Mapping

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.duration import Duration
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from coop_model.cooperative import JOINT_NAMES
from coop_model.group_interface import GroupOrder
from coop_model.parameters import ParameterError
from coop_model.rolling import RollingSamples
from coop_ros import topics
from coop_ros.dds import DISCOVERY_SETTLE, participant_of
from coop_ros.diagnostics import HEARTBEAT_PERIOD, DiagnosticsMessage, Throttle, heartbeat
from coop_ros.parameters import declare_parameters, guard_parameter_updates
from coop_ros.peer_mode import PeerMode
from coop_ros.polled import PolledSubscription
from coop_ros.runtime import on_first_spin, run_node

from .command_gate import REJECTION_REASONS, CommandGate, CommandRejected, GroupCommandGate
from .config import SimConfig
from .simulator import ClosedChainSimulator
from .state_topics import StateTopics

__all__ = ["SimNode", "main"]

#: exit status of a run with a duration that diverged
DIVERGED_EXIT_CODE = 2
#: the controller's node name (its mode, its endpoints, the tip wrenches it takes)
CONTROLLER = "coop_controller"
#: wall seconds between two looks for other publishers of joint_states
OTHERS_CHECK_PERIOD = 1.0
#: wall seconds between two "waiting for ..." log lines
WAITING_LOG_PERIOD = 5.0
#: real time, before the first state: wall seconds between two looks for the controller
WAIT_CHECK = 0.02
#: wall seconds an ending run waits, per topic, for its subscribers to acknowledge its
#: last messages (reliable QoS) before the process exits
FINAL_ACK_TIMEOUT = 1.0


class SimNode(Node):
    """The simulator node (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("coop_sim", **kwargs)
        self._values = declare_parameters(self, "coop_sim")
        if self.get_parameter("use_sim_time").value:
            # its clock would wait for the /clock it publishes itself: a silent hang
            raise ParameterError("parameter 'use_sim_time' must be false on the simulator: it is "
                                 "the clock (it publishes /clock); set use_sim_time:=true on the "
                                 "other nodes instead")
        self._config = SimConfig.from_parameters(self._values)
        self._rejected_parameters = guard_parameter_updates(
            self, self._values, self._validate, self._adopt, on_refusal=self._on_parameter_refusal)
        #: the newest rejection (a parameter change's reason, or the CommandRejected,
        #: formatted only when reported)
        self._last_rejection: object = ""
        #: set to end the process (coop_ros.runtime.run_node): a diverged run
        self.exit_code: int | None = None
        config = self._config
        self._plant = config.plant()
        self._gate = CommandGate(JOINT_NAMES)
        #: ros2_control's group commands, counted with the others
        self._group_gate = GroupCommandGate(GroupOrder(config.joints), self._gate.rejected)
        self._warn = Throttle(1.0)
        self._last_applied_ns = -1
        self._published_ns = -1
        self._published_wall_ns: dict[int, int] = {}   # real time: state stamp -> wall time sent
        self._round_trip_us = RollingSamples(1000)
        self._tick_us = RollingSamples(1000)      # real time: wall time per tick
        self._diagnostics = DiagnosticsMessage("coop_sim", "simulation")
        self._running = False
        self._waiting_since = 0.0
        self._wall_start = 0.0
        self._wall_end: float | None = None      # the run's end (finished or diverged)
        #: lock-step, before the first command: what the simulator waits for (None: nothing)
        self.waiting_for: str | None = None
        self._waiting_log = Throttle(WAITING_LOG_PERIOD)
        self._waiting_log.ready()         # the first line comes when the waiting starts
        self._fallback_log = Throttle(WAITING_LOG_PERIOD)
        self._fallback_log.ready()
        self._created = time.monotonic()
        #: other nodes publishing joint_states (a second simulator, a bag replay), looked
        #: up at most once a second (:meth:`_check_other_state_publishers`)
        self.other_state_publishers: tuple[str, ...] = ()
        self._others_check = Throttle(OTHERS_CHECK_PERIOD)
        #: when the controller's endpoints were first seen (monotonic s; None: not there)
        self._controller_seen: float | None = None

        self._topics = StateTopics(self, CONTROLLER, self._plant.simulator.model)
        self._pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, topics.STREAM_QOS)
        # raw CDR: a command is checked from its bytes before any message object is
        # built (rclpy's deserialisation costs far more); in real time read at the
        # tick, not by the executor (module docstring)
        self._inbox: PolledSubscription | None = None
        if config.mode == "lock_step":
            self.create_subscription(JointState, topics.EFFORT_COMMANDS, self._on_command,
                                     topics.STREAM_QOS, raw=True)
        elif config.command_interface == "group":       # ros2_control's, no stamps
            self._inbox = PolledSubscription(self, Float64MultiArray, config.group_command_topic,
                                             topics.command_qos(), "command_reader")
        else:
            self._inbox = PolledSubscription(self, JointState, topics.EFFORT_COMMANDS,
                                             topics.command_qos(), "command_reader")
        self._peer = PeerMode(self, "coop_sim", config.mode, CONTROLLER,
                              lambda: self._publish_diagnostics(self._stamp()),
                              eager=lambda: self.waiting_for is not None)
        self._heartbeat = heartbeat(self, self._publish_idle_diagnostics)
        for name, action in (("emergency_stop", self.emergency_stop), ("release", self.release),
                             ("start", self.start)):
            self.create_service(Trigger, f"~/{name}", self._trigger(action))
        if config.mode == "lock_step":
            self._timer = self._make_watchdog(config.command_timeout)
        else:      # real time: the 1 kHz ticks once the first state is out (_real_time_wait)
            self._timer = self.create_timer(WAIT_CHECK, self._real_time_wait)
        self.get_logger().info(
            f"{config.mode} simulation, true radius {config.true_radius} m, "
            f"{'running' if config.autostart else 'waiting for ~/start'}")
        if config.autostart:      # once the process spins (coop_ros.runtime.on_first_spin)
            on_first_spin(self, self.start)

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
        self._plant.actuation.configure(config.hold_timeout, config.brake_damping, config.effort_limit)

    # -------------------------------------------------------------------- state
    @property
    def simulator(self) -> ClosedChainSimulator:
        """The simulator core (read it, do not step it from outside)."""
        return self._plant.simulator

    @property
    def finished(self) -> bool:
        """True once ``duration`` of simulated time has been run, or the run diverged."""
        return self._plant.finished

    @property
    def diverged(self) -> bool:
        """True once a step diverged (the run ended there)."""
        return self._plant.divergence is not None

    @property
    def state_stamp_ns(self) -> int:
        """Stamp of the newest state published (simulated time in lock-step, the node's
        clock in real time; -1 before the first)."""
        return self._published_ns

    @property
    def missed_commands(self) -> int:
        return self._plant.actuation.missed

    @property
    def saturation_steps(self) -> int:
        """Steps whose command exceeded ``effort_limit`` on some joint (applied clipped)."""
        return self._plant.actuation.saturation_steps

    @property
    def rejected_commands(self) -> dict[str, int]:
        return {reason: self._gate.rejected[reason] for reason in REJECTION_REASONS}

    def start(self) -> str:
        """Publish the initial state and start stepping (``~/start``); in lock-step, once
        a controller is there (:meth:`_controller_missing`)."""
        if self._running:
            return "already running"
        self._running = True
        self._wall_start = time.monotonic()
        if self._controller_missing() is None:
            self._publish_state()
            if self._config.mode != "lock_step":
                self._real_time_wait()
        return "started"

    def _controller_missing(self) -> str | None:
        """Before the first command: what is missing for a controller to answer the
        first state (a subscriber on joint_states, a publisher on effort_commands, a
        controller holding a reference), or None."""
        if (not self._config.wait_for_controller
                or self._plant.fresh_steps or self._last_applied_ns >= 0):
            self.waiting_for = None
            return None
        controller = self._peer.peer_node
        readers = [e for e in self.get_subscriptions_info_by_topic(topics.JOINT_STATES)
                   if e.node_name == controller]
        writers = [e for e in self.get_publishers_info_by_topic(topics.EFFORT_COMMANDS)
                   if e.node_name == controller]
        if not readers or not writers:
            why = "a controller on effort_commands"
            self._controller_seen = None
        elif "reference" not in self._peer.values:
            why = "the controller's diagnostics (whether it holds a joint_reference)"
        elif self._peer.values["reference"] != "received":
            why = "joint_reference (the controller holds none: is the IK running?)"
        elif self._discovery_unsettled(readers + writers):
            why = (f"discovery to settle ({DISCOVERY_SETTLE} s after a node in another process "
                   f"appears, so that a recorder started before the run records all of it)")
        else:
            self.waiting_for = None
            return None
        if why != self.waiting_for or self._waiting_log.ready():
            self.get_logger().info(f"waiting for {why}")
        self.waiting_for = why
        return why

    def _discovery_unsettled(self, controller: list) -> bool:
        """Whether this node or its controller, when they are in different processes
        (DDS participants), appeared less than DISCOVERY_SETTLE s ago: a third process
        (``coop_bag record``) may not have matched them yet (:mod:`coop_ros.dds`)."""
        own = {participant_of(e.endpoint_gid) for e in self.get_publishers_info_by_topic(
            topics.JOINT_STATES) if e.node_name == self.get_name()}
        if {participant_of(e.endpoint_gid) for e in controller} <= own:
            return False                 # one participant: nothing left to discover
        now = time.monotonic()
        if self._controller_seen is None:
            self._controller_seen = now
        return now - max(self._created, self._controller_seen) < DISCOVERY_SETTLE

    def emergency_stop(self) -> str:
        """Brake the arms from the next step on, until :meth:`release` (``~/emergency_stop``)."""
        self._plant.actuation.emergency_stop = True
        self.get_logger().warning("emergency stop: braking the arms")
        return "braking"

    def release(self) -> str:
        """Apply the commands again from the next step on (``~/release``)."""
        self._plant.actuation.emergency_stop = False
        self.get_logger().info("emergency stop released")
        return "released"

    @staticmethod
    def _trigger(action: Callable[[], str]) -> Callable:
        """A std_srvs/Trigger handler running ``action``, which says what it did."""
        def handle(request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
            response.success, response.message = True, action()
            return response
        return handle

    def _state_stamp_ns(self) -> int:
        """Stamp of the current state: simulated time in lock-step, else the node clock."""
        if self._config.mode == "lock_step":
            return self._plant.stamp_ns
        return self.get_clock().now().nanoseconds

    def destroy_node(self) -> None:
        self._topics.close()
        if self._inbox is not None:
            self._inbox.destroy()
        super().destroy_node()

    # ------------------------------------------------------------------ commands
    def _on_command(self, data: bytes) -> None:
        """Lock-step: a command delivered by the executor; the one stamped like the
        current state advances time."""
        if not self._running or self._plant.finished:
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
            self._last_applied_ns, torque = checked
            self._advance(torque)

    def _take_command(self, items: list[tuple[bytes, Mapping[str, int]]]) -> np.ndarray | None:
        """Real time: the newest valid command among those that came since the last
        tick, answering a state newer than the last applied command (a group command:
        the newest valid one), or None."""
        rejected = sum(self._gate.rejected.values())
        if self._config.command_interface == "group":
            torque = self._group_gate.newest_valid([data for data, _ in items])
            self._note_rejections(rejected, self._group_gate.last_rejection)
            return torque
        found = self._gate.newest_valid([data for data, _ in items], self._last_applied_ns + 1,
                                        self._published_ns, repeat_ns=self._last_applied_ns)
        self._note_rejections(rejected, self._gate.last_rejection)
        if found is None:
            return None
        index, self._last_applied_ns, torque = found
        sent_ns = self._published_wall_ns.get(self._last_applied_ns)
        if sent_ns is not None:
            self._round_trip_us.append((items[index][1]["received_timestamp"] - sent_ns) * 1e-3)
        return torque

    def _note_rejections(self, before: int, last: Callable[[], object]) -> None:
        """Keep and log (at most once a second) the newest rejection, if the count
        of rejected commands grew past ``before``."""
        if sum(self._gate.rejected.values()) > before:
            self._last_rejection = last()
            if self._warn.ready():
                self.get_logger().warning(f"rejected effort command: {self._last_rejection}")

    def _lock_step_watchdog(self) -> None:
        if not self._running or self._plant.finished:
            return
        if self.waiting_for is not None or self._published_ns < 0:
            if self._controller_missing() is None:     # it came: (re)send the state
                self.get_logger().info("controller found: stepping")
                self._publish_state()
            return
        if time.monotonic() - self._waiting_since > self._config.command_timeout:
            if self._controller_missing() is None and self._last_applied_ns < 0 \
                    and self._config.wait_for_controller:
                # the first state went out before the controller's subscription matched:
                # send it again rather than step on the fallback
                self.get_logger().info("no answer to the first state yet: sending it again")
                self._publish_state()
                return
            self._advance(None)
            self._report_fallback()

    def _report_fallback(self) -> None:
        """Lock-step, a step without an answer: say so (the log at most every few
        seconds, the diagnostics at once: simulated time barely moves now)."""
        plant, actuation = self._plant, self._plant.actuation
        if plant.divergence is not None or plant.finished:
            return                           # the run's end said it all
        if self._fallback_log.ready():
            doing = ("braking" if actuation.braking else
                     f"holding the last command, braking after {self._config.hold_timeout} s")
            self.get_logger().warning(
                f"no command for {self._config.command_timeout} s: stepping on the fallback ({doing}); "
                f"{actuation.missed} missed so far (is the controller running?)")
        if not self._diagnostics_due():      # else the state's own diagnostics are out
            self._publish_diagnostics(self._stamp())

    def _real_time_wait(self) -> None:
        """Real time, before the first state: look for the controller every WAIT_CHECK s
        (a 1 kHz timer that only waits costs a tenth of a core); once it is there (or
        not waited for), the first state goes out and the 1 kHz ticks start."""
        if not self._running or self._plant.finished:
            return
        if self._published_ns < 0:
            waited = self.waiting_for is not None
            if self._controller_missing() is not None:
                return
            if waited:
                self.get_logger().info("controller found: stepping")
            self._publish_state()
        self.destroy_timer(self._timer)
        self._timer = self.create_timer(self._config.shared.control_period, self._real_time_tick)

    def _real_time_tick(self) -> None:
        started = time.perf_counter()
        items = self._inbox.take_all()
        if not self._running or self._plant.finished:
            return
        self._advance(self._take_command(items) if items else None)
        self._tick_us.append((time.perf_counter() - started) * 1e6)

    def _advance(self, command: np.ndarray | None) -> None:
        """One period with ``command`` (None: none came), then the new state out."""
        if not self._plant.advance(command):
            self._end_diverged()
            return
        self._publish_state()
        if self._plant.finished:
            self._end_finished()

    def _end_finished(self) -> None:
        """The run reached ``duration``: one summary line, and with ``exit_on_finish``
        the process ends with status 0 once the last messages are out."""
        self._wall_end = time.monotonic()
        self._topics.flush()
        self.get_logger().info(f"finished: {self._summary()}")
        if self._config.exit_on_finish:
            self._await_acknowledgements(self._topics.joints, self._pub_diag)
            self.exit_code = 0

    def _await_acknowledgements(self, *publishers: Any) -> None:
        """Before the process exits: wait until the subscribers of ``publishers`` have
        acknowledged every message (FINAL_ACK_TIMEOUT s per topic), and name the topics
        where one did not (a frozen or overloaded recorder may have missed the end)."""
        late = [publisher.topic_name for publisher in publishers
                if not publisher.wait_for_all_acked(Duration(seconds=FINAL_ACK_TIMEOUT))]
        if late:
            self.get_logger().warning(
                f"a subscriber of {' and '.join(late)} did not acknowledge the run's last "
                f"messages within {FINAL_ACK_TIMEOUT:g} s: it may have missed them")

    @property
    def run_wall_time(self) -> float:
        """Wall seconds from the first state of the run to the newest (to the last once
        it has ended): the real-time factor's denominator."""
        return max((self._wall_end or time.monotonic()) - self._wall_start, 1e-9)

    def _summary(self) -> str:
        """Simulated and wall time, real-time factor, missed, rejected and saturated
        commands of the run so far."""
        plant, actuation = self._plant, self._plant.actuation
        wall = self.run_wall_time
        return (f"{plant.simulator.t:.3f} s simulated in {wall:.2f} s wall (real-time factor "
                f"{plant.simulator.t / wall:.2f}), {actuation.missed} missed, "
                f"{sum(self._gate.rejected.values())} rejected, {actuation.saturation_steps} "
                f"saturated commands")

    def interrupted(self) -> None:
        """Ctrl-C or SIGTERM (:func:`coop_ros.runtime.run_node`): a run that had started
        and not ended says how far it got, in the form of the finished line."""
        self._topics.flush()
        if self._running and not self._plant.finished:
            self.get_logger().warning(f"interrupted at t = {self._plant.simulator.t:.3f} s of "
                                      f"{self._config.duration:g} s: {self._summary()}"
                                      if self._config.duration > 0.0 else
                                      f"interrupted: {self._summary()}")

    def _end_diverged(self) -> None:
        """Report the end at the last good state (module docstring): one error line, the
        final diagnostics, and with a ``duration`` the exit status once they are out."""
        ending = self._config.duration > 0.0
        self._wall_end = time.monotonic()
        self._topics.flush()
        self.get_logger().error(f"{self._plant.divergence}; simulation stopped"
                                + (f", exiting with status {DIVERGED_EXIT_CODE}" if ending else ""))
        self._publish_diagnostics(self._stamp())
        if ending:
            self._await_acknowledgements(self._pub_diag)
            self.exit_code = DIVERGED_EXIT_CODE

    def _stamp(self) -> Time:
        """Stamp of the current state, for diagnostics outside a step."""
        sec, nanosec = divmod(self._state_stamp_ns(), 1_000_000_000)
        return Time(sec=sec, nanosec=nanosec)

    # ------------------------------------------------------------------ publishing
    def _publish_state(self) -> None:
        """Publish the current state (:class:`~coop_sim.state_topics.StateTopics`), and
        the diagnostics when due; the command's wait starts once all is out."""
        plant, config = self._plant, self._config
        if self._published_ns < 0:        # the run's wall time starts with its first state
            self._wall_start = time.monotonic()
        stamp_ns = self._state_stamp_ns()
        self._published_ns = stamp_ns
        if self._inbox is not None:
            sent = self._published_wall_ns
            sent[stamp_ns] = time.time_ns()
            if len(sent) > 20:
                del sent[next(iter(sent))]
        period = config.shared.control_period
        self._topics.publish(plant.simulator, stamp_ns, plant.stamp_ns, plant.steps,
                             plant.steps % max(1, int(round(config.marker_period / period))) == 0)
        if self._diagnostics_due():
            sec, nanosec = divmod(stamp_ns, 1_000_000_000)
            self._publish_diagnostics(Time(sec=sec, nanosec=nanosec))
        self._waiting_since = time.monotonic()

    def _diagnostics_due(self) -> bool:
        """Whether the state just published carries diagnostics: every
        ``diagnostics_period`` of simulated time, and the last one."""
        plant, config = self._plant, self._config
        every = max(1, int(round(config.diagnostics_period / config.shared.control_period)))
        return plant.finished or plant.steps % every == 0

    def _publish_idle_diagnostics(self) -> None:
        """The heartbeat: diagnostics while no step publishes them (waiting for a
        controller, for ~/start, or stopped)."""
        if self._config.mode == "lock_step" and self._running and not self._plant.finished:
            self._controller_missing()
        if time.monotonic() - self._waiting_since >= HEARTBEAT_PERIOD or self.waiting_for is not None:
            self._publish_diagnostics(self._stamp())

    def _check_other_state_publishers(self) -> None:
        """Note the other nodes that publish ``joint_states`` (their states and ours mix
        on the topic: the controller answers both, the bag holds both); a new set is
        logged once, as a warning, and stays on ``diagnostics`` while it lasts."""
        if not self._others_check.ready():
            return
        own = (self.get_name(), self.get_namespace())
        endpoints = self.get_publishers_info_by_topic(topics.JOINT_STATES)
        names = [(e.node_name, e.node_namespace) for e in endpoints]
        others = {f"{namespace.rstrip('/')}/{name}" for name, namespace in names if (name, namespace) != own}
        if names.count(own) > 1:               # a second simulator of the same name
            others.add(f"{own[1].rstrip('/')}/{own[0]} (another node of this name)")
        others = tuple(sorted(others))
        if others and others != self.other_state_publishers:
            self.get_logger().warning(
                f"another node publishes joint_states: {', '.join(others)} (a second simulator or "
                f"a bag replay?); its states and this simulator's mix on the topic, and the "
                f"controller answers both: stop one of them")
        self.other_state_publishers = others

    def _publish_diagnostics(self, stamp: Time) -> None:
        self._check_other_state_publishers()
        plant, sim, actuation = self._plant, self._plant.simulator, self._plant.actuation
        wall = self.run_wall_time
        values = {
            "mode": self._config.mode,
            "peer_mode": self._peer.peer_mode,
            "simulated_time": f"{sim.t:.6f}",
            "object_pose": " ".join(f"{v:.6f}" for v in sim.state.object_pose),
            "steps": str(plant.steps),
            "missed_commands": str(actuation.missed),
            "fresh_command_fraction": f"{plant.fresh_steps / max(plant.steps, 1):.6f}",
            "fallback": "brake" if actuation.braking else "none",
            "emergency_stop": str(actuation.emergency_stop).lower(),
            "saturated_joints": ",".join(n for n, s in zip(JOINT_NAMES, actuation.saturated) if s) or "none",
            "saturation_steps": str(actuation.saturation_steps),
            "realtime_factor": f"{sim.t / wall:.3f}",
            "finished": str(plant.finished).lower(),
            "waiting_for": self.waiting_for or ("~/start" if not self._running else "nothing"),
            "diverged": str(self.diverged).lower(),
            "rejected_parameters": str(self._rejected_parameters.count),
            "last_rejection": str(self._last_rejection) or "none",
            "other_state_publishers": ",".join(self.other_state_publishers) or "none",
        }
        values.update({f"rejected_{reason}": str(count) for reason, count in self.rejected_commands.items()})
        for key, samples in (("command_round_trip_us", self._round_trip_us), ("tick_us", self._tick_us)):
            if len(samples):
                p50, p99 = samples.percentiles(50, 99)
                values[f"{key}_p50"], values[f"{key}_p99"] = f"{p50:.1f}", f"{p99:.1f}"
        values["constraint_violation_m"] = f"{sim.constraint_violation()[0]:.3e}"
        level, message = DiagnosticStatus.OK, "running"
        if plant.divergence is not None:
            level, message = DiagnosticStatus.ERROR, str(plant.divergence)
        elif self._peer.mismatch:
            level, message = DiagnosticStatus.ERROR, self._peer.message
        elif actuation.emergency_stop:
            level, message = DiagnosticStatus.ERROR, "emergency stop: braking"
        elif actuation.braking:
            level, message = DiagnosticStatus.ERROR, "no commands: braking fallback"
        elif actuation.missed or any(self._gate.rejected.values()) or actuation.saturated.any():
            level, message = DiagnosticStatus.WARN, "missed, rejected or saturated commands"
        elif self._rejected_parameters.count:
            level, message = DiagnosticStatus.WARN, "refused parameter changes"
        elif self.other_state_publishers:
            level, message = DiagnosticStatus.WARN, "another node publishes joint_states"
        if level == DiagnosticStatus.OK and self.waiting_for is not None:
            message = f"waiting for {self.waiting_for}"
        elif level == DiagnosticStatus.OK and not self._running:
            message = "waiting for ~/start"
        if plant.finished:
            message = "finished" + ("" if message == "running" else "; " + message)
        self._pub_diag.publish(self._diagnostics.fill(stamp, level, message, values))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run coop_sim sim_node``."""
    return run_node(SimNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
