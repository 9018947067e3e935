"""The ROS graph in lock-step mode, in one process (coop_bringup.graph.InProcessGraph):
it reproduces the ROS-free closed loop exactly (0.0 difference in every joint state
and command), with the soft start, the effort limit and the emergency stop active as
well as without them, is deterministic, switches laws at run time, tolerates a late
controller and a missing one, and never applies a malformed command.

Runs are shared per module (a full 2 s run of the object-space law, 0.3 s runs
otherwise); no test asserts on wall time."""
from __future__ import annotations

import math

import numpy as np
from rclpy.serialization import serialize_message
import pytest
import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter

from coop_bringup.closed_loop import run_case_study
from coop_bringup.graph import InProcessGraph
from coop_control.controller_node import ControllerNode
from coop_ik.ik_node import IkNode
from coop_model import CooperativeModel, schema
from coop_model.cooperative import JOINT_NAMES
from coop_ros.runtime import make_executor
from coop_sim.command_gate import REJECTION_REASONS
from helpers.ros_probe import arrays, effort_command, probe_factory, stamp_ns

SHORT = 0.3
LIMIT = 50.0
STOP = (0.1, 0.2)


def record(law: str, duration: float, switches=(), emergency_stop_at=None, **graph) -> dict:
    """Run a lock-step graph with a probe; return what the probe saw and the graph."""
    probes: list = []
    with InProcessGraph(law=law, duration=duration, extra_nodes=[probe_factory(probes)],
                        **graph) as g:
        g.run(switches=switches, emergency_stop_at=emergency_stop_at)
        return {"probe": probes[0], "graph": g}


#: case: (law, duration, options given alike to the graph and to the ROS-free loop)
CASES = {
    "object_space": ("object_space", 2.0, {}),
    "joint_space": ("joint_space", SHORT, {}),
    # the case study starts 10 mrad off its reference: a soft start from state 0 on
    "soft_start": ("joint_space", SHORT, {"controller": {"soft_start_threshold": 0.005}}),
    # the joint-space law asks up to 127 N m: clipped, and the controller not in control
    "effort_limit": ("joint_space", SHORT, {"sim": {"effort_limit": [LIMIT] * 6}}),
    # braked mid-motion, then control handed back (a soft start after the release)
    "emergency_stop": ("joint_space", SHORT, {"emergency_stop_at": STOP}),
}


@pytest.fixture(scope="module")
def graph_runs():
    """Graph runs by case: object_space over the paper's 2 s, joint_space over 0.3 s."""
    return {case: record(law, duration, **options) for case, (law, duration, options) in CASES.items()}


@pytest.fixture(scope="module")
def loop_runs(params):
    """The ROS-free loop over the same spans, with the same options."""
    return {case: run_case_study(params, law, duration=duration, **options)
            for case, (law, duration, options) in CASES.items()}


# -- the graph is the ROS-free loop --------------------------------------------------

@pytest.mark.parametrize("case", CASES)
def test_graph_publishes_one_joint_state_per_sample_stamped_at_simulated_time(graph_runs, loop_runs,
                                                                               case):
    states = graph_runs[case]["probe"].joint_states
    run = loop_runs[case]
    assert len(states) == len(run)
    assert [stamp_ns(m.header.stamp) for m in states] == [round(t * 1e9) for t in run.t]
    assert all(list(m.name) == list(JOINT_NAMES) for m in states)


@pytest.mark.parametrize("case", CASES)
def test_graph_joint_positions_and_velocities_equal_the_ros_free_loop_exactly(graph_runs, loop_runs,
                                                                              case):
    states = graph_runs[case]["probe"].joint_states
    run = loop_runs[case]
    np.testing.assert_array_equal(arrays(states, "position"), run.q)
    np.testing.assert_array_equal(arrays(states, "velocity"), run.qd)


@pytest.mark.parametrize("case", CASES)
def test_graph_effort_commands_equal_the_ros_free_loop_torques_exactly(graph_runs, loop_runs, case):
    commands = graph_runs[case]["probe"].effort_commands
    run = loop_runs[case]
    assert [stamp_ns(m.header.stamp) for m in commands] == [round(t * 1e9) for t in run.t]
    np.testing.assert_array_equal(arrays(commands, "effort"), run.tau)


@pytest.mark.parametrize("case", CASES)
def test_graph_applied_torques_equal_the_ros_free_loop_exactly(graph_runs, loop_runs, case):
    efforts = arrays(graph_runs[case]["probe"].joint_states, "effort")
    np.testing.assert_array_equal(efforts, loop_runs[case].effort)


@pytest.mark.parametrize("case", ["joint_space", "object_space"])
def test_joint_state_effort_is_the_torque_held_over_the_previous_period(graph_runs, loop_runs, case):
    efforts = arrays(graph_runs[case]["probe"].joint_states, "effort")
    run = loop_runs[case]
    np.testing.assert_array_equal(efforts[0], np.zeros(6))
    np.testing.assert_array_equal(efforts[1:], run.tau[:-1])


def test_the_soft_start_case_soft_starts_once_at_state_0(graph_runs, loop_runs):
    lines = graph_runs["soft_start"]["probe"].log_lines("coop_controller")
    assert sum("soft start over 0.5 s" in line for line in lines) == 1, lines
    assert graph_runs["soft_start"]["graph"].controller_node.core.soft_start.engagements == 1
    assert not np.array_equal(loop_runs["soft_start"].tau[0], loop_runs["joint_space"].tau[0])


def test_the_effort_limit_case_clips_the_applied_torque_in_both(graph_runs, loop_runs):
    run = loop_runs["effort_limit"]
    assert np.abs(run.tau).max() > LIMIT
    np.testing.assert_array_equal(run.effort[1:], np.clip(run.tau[:-1], -LIMIT, LIMIT))
    assert graph_runs["effort_limit"]["graph"].sim_node.saturation_steps > 0


def test_the_emergency_stop_case_brakes_from_its_start_to_its_release(loop_runs, params):
    """Commands of states 100..199 (t in [0.1, 0.2) s) are replaced by the brake
    g_true(q) - B qd; the others are applied, clipped to the default 1000 N m."""
    run = loop_runs["emergency_stop"]
    gravity = CooperativeModel.from_parameters(params, radius=0.105).gravity_compensation
    damping = np.array(schema.defaults("coop_sim")["brake_damping"])
    on, off = (round(t / params.control_period) for t in STOP)
    for k in range(len(run) - 1):
        expected = (gravity(run.q[k]) - damping * run.qd[k] if on <= k < off
                    else np.clip(run.tau[k], -1000.0, 1000.0))
        np.testing.assert_array_equal(run.effort[k + 1], expected, err_msg=f"state {k}")


def test_two_lock_step_runs_publish_identical_joint_state_sequences(graph_runs):
    first = graph_runs["joint_space"]["probe"].joint_states
    second = record("joint_space", SHORT)["probe"].joint_states
    assert len(first) == len(second)
    for a, b in zip(first, second):
        assert stamp_ns(a.header.stamp) == stamp_ns(b.header.stamp)
        assert list(a.position) == list(b.position)
        assert list(a.velocity) == list(b.velocity)
        assert list(a.effort) == list(b.effort)


# -- switching the law while running -------------------------------------------------

SWITCH = (0.2, "object_space")


@pytest.fixture(scope="module")
def switched():
    return record("joint_space", SHORT, switches=[SWITCH])


def test_effort_after_a_law_switch_equals_the_ros_free_loop_with_the_same_switch(switched, params):
    run = run_case_study(params, "joint_space", duration=SHORT, switch=SWITCH)
    efforts = arrays(switched["probe"].effort_commands, "effort")
    after = run.t >= SWITCH[0] - 1e-12
    assert list(run.law[after]) == ["object_space"] * int(after.sum())
    np.testing.assert_array_equal(efforts[after], run.tau[after])
    np.testing.assert_array_equal(efforts[~after], run.tau[~after])


def test_force_law_then_a_switch_away_from_it_equal_the_ros_free_loop(params):
    """The wrist-wrench law through the graph (the controller subscribes the tip
    wrenches, waits for those of each state), then a live switch to a law without
    them (the controller drops the subscriptions)."""
    switch = (0.2, "joint_space")
    seen = record("object_space_force", SHORT, switches=[switch])
    run = run_case_study(params, "object_space_force", duration=SHORT, switch=switch)
    np.testing.assert_array_equal(arrays(seen["probe"].effort_commands, "effort"), run.tau)
    assert seen["graph"].controller_node.law.name == "joint_space"


def test_law_switch_changes_the_torque_from_the_unswitched_law(switched, graph_runs):
    efforts = arrays(switched["probe"].effort_commands, "effort")
    unswitched = arrays(graph_runs["joint_space"]["probe"].effort_commands, "effort")
    k = round(SWITCH[0] / 1e-3)
    np.testing.assert_array_equal(efforts[:k], unswitched[:k])
    assert np.abs(efforts[k:] - unswitched[k:]).max() > 1e-3


def test_controller_logs_the_law_switch(switched):
    lines = switched["probe"].log_lines("coop_controller")
    assert any("control law switched: joint_space -> object_space" in line for line in lines), lines


def test_controller_diagnostics_report_the_new_law_and_one_switch(switched):
    diagnostics = switched["probe"].last_diagnostics("coop_controller")
    assert diagnostics["control_law"] == "object_space"
    assert diagnostics["law_switches"] == "1"
    assert switched["graph"].controller_node.law.name == "object_space"


# -- a late controller ---------------------------------------------------------------

def test_controller_started_after_the_ik_still_receives_the_reference():
    context = Context()
    rclpy.init(context=context)
    executor = make_executor(context)
    nodes = []
    try:
        ik = IkNode(context=context, parameter_overrides=[Parameter("use_sim_time", value=True)])
        nodes.append(ik)
        executor.add_node(ik)
        for _ in range(20):                       # the plan is long published
            executor.spin_once(timeout_sec=0.01)
        controller = ControllerNode(context=context,
                                    parameter_overrides=[Parameter("use_sim_time", value=True)])
        nodes.append(controller)
        executor.add_node(controller)
        for _ in range(3000):                     # at most ~30 s on a loaded machine
            if controller.has_reference:
                break
            executor.spin_once(timeout_sec=0.01)
        plan = controller.core.reference
        assert plan is not None, "the late controller never got joint_reference"
        np.testing.assert_array_equal(plan.q, ik.plan.q)
        np.testing.assert_array_equal(plan.qd, ik.plan.qd)
        assert plan.t0_ns == round(ik.plan.t[0] * 1e9)
    finally:
        for node in nodes:
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)


# -- no controller at all ------------------------------------------------------------

NO_CONTROLLER_DURATION = 0.1


@pytest.fixture(scope="module")
def uncontrolled():
    return record("joint_space", NO_CONTROLLER_DURATION, with_controller=False,
                  sim={"command_timeout": 0.01, "hold_timeout": 0.02})


def test_simulator_without_a_controller_does_not_deadlock_and_finishes(uncontrolled):
    sim = uncontrolled["graph"].sim_node
    assert sim.finished
    assert len(uncontrolled["probe"].joint_states) == round(NO_CONTROLLER_DURATION / 1e-3) + 1


def test_simulator_without_a_controller_counts_every_step_as_a_missedeffort_command(uncontrolled):
    steps = round(NO_CONTROLLER_DURATION / 1e-3)
    assert uncontrolled["graph"].sim_node.missed_commands == steps
    diagnostics = uncontrolled["probe"].last_diagnostics("coop_sim")
    assert diagnostics["missed_commands"] == str(steps)
    assert diagnostics["steps"] == str(steps)
    assert diagnostics["finished"] == "true"


def test_simulator_without_a_controller_reports_the_braking_fallback(uncontrolled):
    assert uncontrolled["probe"].last_diagnostics("coop_sim")["fallback"] == "brake"


def test_simulator_without_a_controller_applies_the_braking_torque(uncontrolled, params):
    states = uncontrolled["probe"].joint_states
    sim = uncontrolled["graph"].sim_node
    damping = np.array(sim._config.brake_damping)
    q, qd, effort = (arrays(states, f) for f in ("position", "velocity", "effort"))
    expected = np.array([sim.simulator.model.gravity_compensation(qk) for qk in q[:-1]]) - damping * qd[:-1]
    np.testing.assert_allclose(effort[1:], expected, rtol=0, atol=1e-9)


def test_simulator_without_a_controller_keeps_joint_velocities_finite(uncontrolled):
    velocities = arrays(uncontrolled["probe"].joint_states, "velocity")
    assert np.isfinite(velocities).all()
    assert np.isfinite(arrays(uncontrolled["probe"].joint_states, "position")).all()


@pytest.fixture(scope="module")
def held():
    """A lock-step simulator (no controller) that gets one valid command, for state 0,
    then none: ``command_timeout`` is lowered to 10 ms once state 1 is out."""
    probes: list = []
    g = InProcessGraph(with_controller=False, duration=0.05,
                       sim={"command_timeout": 30.0, "hold_timeout": 0.02},
                       extra_nodes=[probe_factory(probes, publish_efforts=True)])
    try:
        probe = probes[0]
        g.spin_until(g.discovered, 30.0, "discovery")
        g.spin_until(lambda: probe.effort_publisher.get_subscription_count() >= 1, 30.0, "discovery")
        g.sim_node.start()
        g.spin_until(lambda: len(probe.joint_states) > 0, 30.0, "joint state 0")
        good = np.full(6, 7.0) + g.sim_node.simulator.model.gravity_compensation(
            np.array(probe.joint_states[0].position))
        probe.effort_publisher.publish(effort_command(JOINT_NAMES, good, 0))
        g.spin_until(lambda: len(probe.joint_states) > 1, 30.0, "joint state 1")
        assert g.sim_node.set_parameters([Parameter("command_timeout", value=0.01)])[0].successful
        g.spin_until(lambda: g.sim_node.finished, 60.0, "finish")
        for _ in range(20):
            g.executor.spin_once(timeout_sec=0.01)
        return {"graph": g, "probe": probe, "good": good}
    finally:
        g.close()


def test_fallback_holds_the_last_command_for_hold_timeout(held):
    efforts = arrays(held["probe"].joint_states, "effort")
    # states 1..20: torques chosen at t = 0 (the command) and t = 1..19 ms (held)
    np.testing.assert_array_equal(efforts[1:21], np.repeat(held["good"][None], 20, axis=0))


def test_fallback_brakes_once_past_hold_timeout(held):
    states = held["probe"].joint_states
    sim = held["graph"].sim_node
    q, qd, effort = (arrays(states, f) for f in ("position", "velocity", "effort"))
    damping = np.array(sim._config.brake_damping)
    k = np.arange(22, len(states))        # torques chosen at t >= 21 ms
    expected = np.array([sim.simulator.model.gravity_compensation(q[i - 1]) for i in k]) \
        - damping * qd[k - 1]
    np.testing.assert_allclose(effort[k], expected, rtol=0, atol=1e-9)
    diagnostics = held["probe"].last_diagnostics("coop_sim")
    assert diagnostics["fallback"] == "brake"
    assert diagnostics["missed_commands"] == str(len(states) - 2)


# -- malformed effort commands -------------------------------------------------------

BAD = 123.0


@pytest.fixture(scope="module")
def malformed():
    """A lock-step simulator (no controller, long command timeout) driven by a test
    node: two valid commands, the malformed ones for state 2, then a valid one."""
    probes: list = []
    g = InProcessGraph(with_controller=False, duration=0.003, sim={"command_timeout": 30.0},
                       extra_nodes=[probe_factory(probes, publish_efforts=True)])
    try:
        probe = probes[0]
        g.spin_until(g.discovered, 30.0, "discovery")
        g.spin_until(lambda: g.sim_node.count_subscribers("effort_commands") >= 1
                     and probe.effort_publisher.get_subscription_count() >= 1, 30.0, "discovery")
        g.sim_node.start()
        sent_good = []

        def answer(k: int) -> None:
            g.spin_until(lambda: len(probe.joint_states) > k, 30.0, f"joint state {k}")
            state = probe.joint_states[k]
            torque = g.sim_node.simulator.model.gravity_compensation(np.array(state.position))
            sent_good.append(torque)
            probe.effort_publisher.publish(effort_command(JOINT_NAMES, torque, stamp_ns(state.header.stamp)))

        answer(0)
        answer(1)
        g.spin_until(lambda: len(probe.joint_states) > 2, 30.0, "joint state 2")
        now = stamp_ns(probe.joint_states[2].header.stamp)
        period = 1_000_000
        bad = {
            "wrong_order": effort_command(tuple(reversed(JOINT_NAMES)), [BAD] * 6, now),
            "wrong_names": effort_command([f"joint{i}" for i in range(6)], [BAD] * 6, now),
            "wrong_length": effort_command(JOINT_NAMES, [BAD] * 5, now),
            "nan": effort_command(JOINT_NAMES, [BAD] * 5 + [math.nan], now),
            "stale": effort_command(JOINT_NAMES, [BAD] * 6, now - 2 * period),
            "future": effort_command(JOINT_NAMES, [BAD] * 6, now + period),
        }
        for msg in bad.values():
            probe.effort_publisher.publish(msg)
        # bytes that are no JointState at all: a truncated serialisation
        probe.effort_publisher.publish(serialize_message(effort_command(JOINT_NAMES, [BAD] * 6, now))[:40])
        answer(2)
        g.spin_until(lambda: g.sim_node.finished and any(
            d.get("finished") == "true" for d in probe.diagnostics.get("coop_sim", [])),
            30.0, "finish")
        for _ in range(20):
            g.executor.spin_once(timeout_sec=0.01)
        return {"graph": g, "probe": probe, "good": np.array(sent_good)}
    finally:
        g.close()


EXPECTED_REJECTIONS = {"joint_names": 2, "size": 1, "non_finite": 1, "stale": 1, "future": 1,
                       "malformed": 1}


@pytest.mark.parametrize("reason", REJECTION_REASONS)
def test_malformed_command_is_rejected_and_counted_under_its_reason(malformed, reason):
    assert malformed["graph"].sim_node.rejected_commands[reason] == EXPECTED_REJECTIONS[reason]


@pytest.mark.parametrize("reason", REJECTION_REASONS)
def test_rejected_commands_are_reported_on_diagnostics_per_reason(malformed, reason):
    diagnostics = malformed["probe"].last_diagnostics("coop_sim")
    assert diagnostics[f"rejected_{reason}"] == str(EXPECTED_REJECTIONS[reason])


def test_malformed_commands_are_never_applied(malformed):
    efforts = arrays(malformed["probe"].joint_states, "effort")
    assert np.isfinite(efforts).all()
    assert not np.any(efforts == BAD)
    assert len(efforts) == 4
    np.testing.assert_array_equal(efforts[0], np.zeros(6))
    np.testing.assert_array_equal(efforts[1:], malformed["good"])


def test_malformed_commands_do_not_count_as_missed_or_advance_time(malformed):
    sim = malformed["graph"].sim_node
    assert sim.missed_commands == 0
    assert [stamp_ns(m.header.stamp) for m in malformed["probe"].joint_states] == \
        [0, 1_000_000, 2_000_000, 3_000_000]
