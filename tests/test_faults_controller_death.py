"""Fault injection (issue 6, item 1a): the controller dies mid-motion in a lock-step
in-process graph, the simulator holds the last command for ``hold_timeout`` then
brakes, and a new controller started in the same context takes over.

Timeline (simulated time, joint_space law, motion 0 .. 0.5 s):
  0 .. 0.3 s   normal lock-step control (command_timeout 1 s wall: no spurious miss)
  0.3 s        controller removed from the executor and destroyed; command_timeout
               lowered to 5 ms so the fallback steps fast
  0.3 .. 0.35  the last command held (hold_timeout 0.05 s)
  0.35 .. 0.4  braking: tau = g_true(q) - B qd
  0.4 s        a NEW ControllerNode in the same context (gets the transient-local
               reference); lock-step answers resume; command_timeout back to 1 s
  .. 0.6 s     end
A reference run of the same law without the fault gives "the law's own level".
Wall times are printed, never asserted tightly."""
from __future__ import annotations

import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.parameter import Parameter

from coop_bringup.graph import InProcessGraph, parameters
from coop_control.controller_node import ControllerNode
from helpers.ros_probe import RELIABLE, Probe, arrays, stamp_ns

LAW = "joint_space"
DEATH, RESTART, END = 0.3, 0.4, 0.6
HOLD = 0.05
SIM = {"command_timeout": 1.0, "hold_timeout": HOLD, "diagnostics_period": 0.01}
EPS = 1e-9


class FaultProbe(Probe):
    """The test probe plus the internal wrench, the object pose and diagnostic levels."""

    def __init__(self, context, **kwargs) -> None:
        super().__init__(context, **kwargs)
        self.internal: list[WrenchStamped] = []
        self.pose: list[PoseStamped] = []
        self.levels: list[tuple[int, int, dict[str, str]]] = []   # (stamp ns, level, values)
        self.create_subscription(WrenchStamped, "object/internal_wrench", self.internal.append, RELIABLE)
        self.create_subscription(PoseStamped, "object/pose", self.pose.append, RELIABLE)
        self.create_subscription(DiagnosticArray, "diagnostics", self._on_levels, RELIABLE)

    def _on_levels(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == "coop_sim":
                self.levels.append((stamp_ns(msg.header.stamp), status.level,
                                    {kv.key: kv.value for kv in status.values}))


def fault_probe_factory(store: list):
    def factory(context):
        store.append(FaultProbe(context))
        return store[-1]
    return factory


def series(probe: FaultProbe) -> dict[str, np.ndarray]:
    states = probe.joint_states
    return {
        "t": np.array([stamp_ns(m.header.stamp) for m in states]) * 1e-9,
        "q": arrays(states, "position"), "qd": arrays(states, "velocity"),
        "tau": arrays(states, "effort"),
        "t_iw": np.array([stamp_ns(m.header.stamp) for m in probe.internal]) * 1e-9,
        "iw": np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.torque.z] for m in probe.internal]),
        "y": np.array([m.pose.position.y for m in probe.pose]),
    }


def window(s: dict, key: str, a: float, b: float, tkey: str = "t") -> np.ndarray:
    mask = (s[tkey] >= a - EPS) & (s[tkey] < b - EPS)
    return s[key][mask]


def _spin(g: InProcessGraph, n: int = 10) -> None:
    for _ in range(n):
        g.executor.spin_once(timeout_sec=0.01)


@pytest.fixture(scope="module")
def normal():
    """The same law, no fault: the law's own torque and internal-wrench levels."""
    probes: list = []
    with InProcessGraph(law=LAW, duration=END, sim=SIM, extra_nodes=[fault_probe_factory(probes)]) as g:
        g.run()
        return series(probes[0])


@pytest.fixture(scope="module")
def faulted():
    probes: list = []
    started = time.monotonic()
    g = InProcessGraph(law=LAW, duration=END, sim=SIM, extra_nodes=[fault_probe_factory(probes)])
    try:
        probe = probes[0]
        sim = g.sim_node
        g.spin_until(g.discovered, 30.0, "graph discovery")
        sim.start()
        g.spin_until(lambda: sim.simulator.t >= DEATH - EPS, 120.0, "normal phase")
        missed_before = sim.missed_commands
        # kill: the controller stops answering at once.  The events executor still
        # dispatches events queued for a node after remove_node (measured: a callback
        # ran on the removed, destroyed node and raised InvalidHandle), so the node is
        # silenced first and destroyed only once the fallback has run for 20 ms.
        assert sim.set_parameters([Parameter("command_timeout", value=0.005)])[0].successful
        old = g.controller_node
        old._answer = lambda *args, **kwargs: None
        g.executor.remove_node(old)
        g.nodes.remove(old)
        g.controller_node = None
        died_at = sim.simulator.t
        g.spin_until(lambda: sim.simulator.t >= died_at + 0.02 - EPS, 120.0, "fallback phase")
        old.destroy_node()
        g.spin_until(lambda: sim.simulator.t >= RESTART - EPS, 120.0, "fallback phase")
        missed_dead = sim.missed_commands - missed_before
        # restart: a new controller in the same context
        new = ControllerNode(context=g.context, parameter_overrides=parameters(
            {"use_sim_time": True, "control_law": LAW}))
        g.nodes.append(new)
        g.executor.add_node(new)
        g.controller_node = new
        missed_at_restart = sim.missed_commands
        g.spin_until(lambda: new.commands >= 1, 60.0, "first command of the new controller")
        resumed_at = sim.simulator.t
        assert sim.set_parameters([Parameter("command_timeout", value=1.0)])[0].successful
        g.spin_until(lambda: sim.finished, 120.0, "finish")
        _spin(g, 20)
        result = {"s": series(probe), "probe": probe, "died_at": died_at, "resumed_at": resumed_at,
                  "missed_dead": missed_dead, "missed_during_restart": sim.missed_commands - missed_at_restart,
                  "missed_before": missed_before, "new_commands": new.commands,
                  "wall_s": time.monotonic() - started}
        print(f"\ncontroller death: died at {died_at:.3f} s, {missed_dead} missed commands while dead, "
              f"resumed at {resumed_at:.3f} s ({result['missed_during_restart']} missed while the new "
              f"controller came up), wall {result['wall_s']:.1f} s")
        return result
    finally:
        g.close()


def test_no_command_is_missed_before_the_controller_dies(faulted):
    assert faulted["missed_before"] == 0


def test_simulator_keeps_stepping_on_the_fallback_while_the_controller_is_dead(faulted):
    steps_dead = round((faulted["resumed_at"] - faulted["died_at"]) * 1e3)
    assert faulted["missed_dead"] >= round((RESTART - DEATH) * 1e3) - 1
    assert faulted["missed_dead"] <= steps_dead


def test_state_stays_finite_through_death_hold_brake_and_restart(faulted):
    s = faulted["s"]
    assert len(s["t"]) == round(END * 1e3) + 1
    for key in ("q", "qd", "tau", "iw"):
        assert np.isfinite(s[key]).all(), key


def test_last_command_is_held_for_hold_timeout_after_the_death(faulted):
    s = faulted["s"]
    tau = s["tau"]
    # state k0 + 1 carries the last answered command (for state k0); it is held for
    # hold_timeout: hold_timeout / period states in all, the commanded one included
    # (one state either way: t - t_command <= hold_timeout is compared in floats)
    k0 = round(faulted["died_at"] * 1e3)
    last = tau[k0 + 1]
    n = 0
    while np.array_equal(tau[k0 + 1 + n], last):
        n += 1
    print(f"\nlast command applied for {n} states (hold_timeout {HOLD} s)")
    assert abs(n - round(HOLD * 1e3)) <= 1


def test_simulator_brakes_after_hold_timeout_and_the_arms_come_to_rest(faulted):
    s = faulted["s"]
    qd = window(s, "qd", DEATH + HOLD + 0.03, faulted["resumed_at"])
    speed = np.abs(qd).max()
    print(f"\nmax |qd| in the last part of the brake phase: {speed:.4f} rad/s "
          f"(at death: {np.abs(window(s, 'qd', DEATH, DEATH + 0.001)).max():.2f} rad/s)")
    assert speed < 0.1


def test_diagnostics_report_missed_commands_rising_and_the_braking_fallback_at_error(faulted):
    levels = faulted["probe"].levels
    braking = [(lvl, v) for stamp, lvl, v in levels
               if DEATH + HOLD + 0.005 <= stamp * 1e-9 < RESTART - EPS]
    assert braking, "no diagnostics while braking"
    assert all(v["fallback"] == "brake" and lvl == DiagnosticStatus.ERROR for lvl, v in braking)
    missed = [int(v["missed_commands"]) for stamp, _, v in levels if DEATH < stamp * 1e-9 < RESTART]
    assert missed == sorted(missed) and missed[-1] > missed[0]


def test_object_is_not_dropped_while_the_controller_is_dead(faulted, normal):
    """The object stops where the brake caught it (it does not keep falling: < 3 mm in 40 ms) and stays
    within 5 cm of where the undisturbed run has it (the planned motion goes down too)."""
    s = faulted["s"]
    k0, k1 = round(DEATH * 1e3), round(RESTART * 1e3)
    deviation = np.abs(s["y"][k0:k1] - normal["y"][k0:k1]).max()
    settled = np.ptp(s["y"][k1 - 40:k1])
    print(f"\nobject height while dead: max deviation from the normal run {deviation * 1e3:.1f} mm, "
          f"drift over the last 40 ms of braking {settled * 1e6:.1f} um")
    assert deviation < 0.05
    assert settled < 3e-3   # falling from rest would cover 7.8 mm in 40 ms


def test_braking_fallback_does_not_squeeze_the_object_beyond_a_transient(faulted, normal):
    """Bound: the law's own peak internal force |h_i| (normal run, whole span).  The
    switch from the held command to the brake at ~12 rad/s gives a one-sample transient
    (-B qd); it must stay under 3x the law's peak, and 10 ms after the brake starts the
    internal force must be back under the law's own peak."""
    s = faulted["s"]
    own = np.linalg.norm(normal["iw"][:, :2], axis=1).max()
    brake = DEATH + HOLD
    peak = np.linalg.norm(window(s, "iw", DEATH, RESTART, "t_iw")[:, :2], axis=1).max()
    after = np.linalg.norm(window(s, "iw", brake + 0.01, RESTART, "t_iw")[:, :2], axis=1).max()
    print(f"\ninternal force: law's own peak {own:.0f} N; while dead: peak {peak:.0f} N, "
          f"from 10 ms after the brake on {after:.1f} N")
    assert peak < 3.0 * own
    assert after < own


def test_new_controller_gets_the_reference_and_lock_step_answers_resume(faulted):
    assert faulted["resumed_at"] - RESTART < 0.05
    assert faulted["new_commands"] >= round((END - faulted["resumed_at"]) * 1e3) - 1
    diagnostics = faulted["probe"].last_diagnostics("coop_sim")
    assert diagnostics["fallback"] == "none"
    assert diagnostics["finished"] == "true"
    assert int(diagnostics["missed_commands"]) == faulted["missed_before"] + faulted["missed_dead"] + \
        faulted["missed_during_restart"]


def test_torque_after_the_restart_stays_within_the_effort_limit(faulted):
    assert np.abs(faulted["s"]["tau"]).max() <= 1000.0 + 1e-9


def test_torque_after_the_restart_has_no_spike_beyond_the_laws_own(faulted, normal):
    """Criterion: max |tau| over the first 50 ms after the restart <= 1.5 x the max |tau|
    of the same law's normal run over its whole span.  The restarted controller finds
    the arms braked far from the reference that moved on, and soft-starts
    (coop_control.soft_start) instead of answering the error at full stiffness."""
    s = faulted["s"]
    own = np.abs(normal["tau"]).max()
    after = np.abs(window(s, "tau", faulted["resumed_at"], faulted["resumed_at"] + 0.05)).max()
    own_iw = np.linalg.norm(normal["iw"][:, :2], axis=1).max()
    after_iw = np.linalg.norm(window(s, "iw", faulted["resumed_at"], faulted["resumed_at"] + 0.05,
                                     "t_iw")[:, :2], axis=1).max()
    print(f"\nmax |tau|: law's own {own:.0f} N m, first 50 ms after the restart {after:.0f} N m; "
          f"internal force {own_iw:.0f} N vs {after_iw:.0f} N")
    assert after <= 1.5 * own
