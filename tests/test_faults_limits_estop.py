"""Fault injection (issue 6, item 5): an effort limit lower than the law needs is
applied (clipped) and reported; ``~/emergency_stop`` brakes the arms under a live
controller, ``~/release`` hands control back.  Lock-step in-process graphs."""
from __future__ import annotations

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from std_srvs.srv import Trigger

from coop_bringup.graph import InProcessGraph
from helpers.ros_probe import arrays, stamp_ns
from test_faults_controller_death import EPS, fault_probe_factory

LIMIT = 50.0


@pytest.fixture(scope="module")
def limited():
    probes: list = []
    with InProcessGraph(law="joint_space", duration=0.1, extra_nodes=[fault_probe_factory(probes)],
                        sim={"effort_limit": [LIMIT] * 6, "diagnostics_period": 0.01}) as g:
        g.run()
        return {"probe": probes[0], "sim": g.sim_node}


def test_applied_torque_stays_within_the_effort_limit(limited):
    efforts = arrays(limited["probe"].joint_states, "effort")
    assert np.isfinite(efforts).all()
    assert np.abs(efforts).max() <= LIMIT + 1e-12


def test_applied_torque_is_the_commanded_torque_clipped_to_the_limit(limited):
    probe = limited["probe"]
    commands = {stamp_ns(m.header.stamp): np.array(m.effort) for m in probe.effort_commands}
    states = probe.joint_states
    assert max(np.abs(c).max() for c in commands.values()) > LIMIT   # the law needs more
    for k in range(len(states) - 1):
        command = commands[stamp_ns(states[k].header.stamp)]
        np.testing.assert_array_equal(np.array(states[k + 1].effort), np.clip(command, -LIMIT, LIMIT))


def test_saturation_is_reported_on_diagnostics(limited):
    levels = limited["probe"].levels
    _, level, values = levels[-1]
    print(f"\nsaturation: {values['saturation_steps']} of {values['steps']} steps, "
          f"joints {values['saturated_joints']}")
    assert int(values["saturation_steps"]) > 0
    assert values["saturated_joints"] != "none"
    assert level == DiagnosticStatus.WARN


STOP_AT, RELEASE_AT, END = 0.3, 0.45, 0.6


@pytest.fixture(scope="module")
def stopped():
    probes: list = []
    g = InProcessGraph(law="joint_space", duration=END, extra_nodes=[fault_probe_factory(probes)],
                       sim={"diagnostics_period": 0.01})
    try:
        probe, sim = probes[0], g.sim_node
        clients = {name: probe.create_client(Trigger, f"/coop_sim/{name}") for name in ("emergency_stop", "release")}
        g.spin_until(lambda: g.discovered() and all(c.service_is_ready() for c in clients.values()),
                     30.0, "discovery")
        sim.start()

        def call(name: str):
            requested = sim.simulator.t   # the service takes effect at or after this time
            future = clients[name].call_async(Trigger.Request())
            g.spin_until(future.done, 30.0, name)
            return future.result(), requested, sim.simulator.t

        g.spin_until(lambda: sim.simulator.t >= STOP_AT - EPS, 60.0, "to the stop")
        stop, t_stop, _ = call("emergency_stop")
        g.spin_until(lambda: sim.simulator.t >= RELEASE_AT - EPS, 60.0, "braking")
        release, t_release, t_released = call("release")
        g.spin_until(lambda: sim.finished, 60.0, "finish")
        for _ in range(20):
            g.executor.spin_once(timeout_sec=0.01)
        return {"probe": probe, "stop": stop, "release": release, "t_stop": t_stop,
                "t_release": t_release, "t_released": t_released, "missed": sim.missed_commands}
    finally:
        g.close()


def _t(probe):
    return np.array([stamp_ns(m.header.stamp) for m in probe.joint_states]) * 1e-9


def test_emergency_stop_service_answers_success(stopped):
    assert stopped["stop"].success and stopped["release"].success


def test_emergency_stop_brakes_the_arms_to_rest(stopped):
    t, qd = _t(stopped["probe"]), arrays(stopped["probe"].joint_states, "velocity")
    at_stop = np.abs(qd[(t >= stopped["t_stop"]) & (t < stopped["t_stop"] + 0.002)]).max()
    late = np.abs(qd[(t >= stopped["t_release"] - 0.03) & (t < stopped["t_release"])]).max()
    print(f"\nemergency stop at {stopped['t_stop']:.3f} s: max |qd| {at_stop:.2f} rad/s at the stop, "
          f"{late:.4f} rad/s in the last 30 ms before the release")
    assert late < 0.05 * at_stop and late < 0.5


def test_emergency_stop_is_reported_at_error_level(stopped):
    during = [(lvl, v) for stamp, lvl, v in stopped["probe"].levels
              if stopped["t_stop"] + 0.05 < stamp * 1e-9 < stopped["t_release"] - 0.001]
    assert during
    assert all(v["emergency_stop"] == "true" and lvl == DiagnosticStatus.ERROR for lvl, v in during)


def test_emergency_stop_with_a_live_controller_is_not_counted_as_missed_commands(stopped):
    assert stopped["missed"] == 0


def test_release_returns_control_to_the_controller(stopped):
    """After the release the applied torque is the controller's command again (clipped
    to the default 1000 N m limit: the law restarts against a reference that moved on
    while the arms were braked, the same spike as after a controller restart)."""
    probe = stopped["probe"]
    commands = {stamp_ns(m.header.stamp): np.array(m.effort) for m in probe.effort_commands}
    states = probe.joint_states
    after = [k for k in range(len(states) - 1) if stamp_ns(states[k].header.stamp) * 1e-9 > stopped["t_released"] + 0.002]
    assert len(after) > 100
    for k in after:
        np.testing.assert_array_equal(np.array(states[k + 1].effort),
                                      np.clip(commands[stamp_ns(states[k].header.stamp)], -1000.0, 1000.0))
    peak = max(np.abs(states[k + 1].effort).max() for k in after[:50])
    print(f"\nmax |tau| in the first 50 ms after the release: {peak:.0f} N m")
    _, level, values = probe.levels[-1]
    assert values["emergency_stop"] == "false" and values["fallback"] == "none"
