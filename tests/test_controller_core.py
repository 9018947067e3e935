"""The controller core (coop_control.controller_core), without ROS: what the controller
node and the ROS-free loop both run for each state.  It answers a state once, from the
reference sample of its stamp, soft-starts when it is not in control and far off,
waits in lock-step for a wrench law's wrenches, refuses a law's non-finite torque, and
takes no invalid reference, law or setting."""
from __future__ import annotations

import math

import numpy as np
import pytest

from coop_control.controller_core import (ANSWERED, REFUSED, WAITING, ControllerCore, JointReference,
                                          LawRefused, law_output)
from coop_control.laws import LawOutput, Measurement, Reference, make_law
from coop_control.soft_start import SoftStart

MS = 1_000_000
ZEROS = np.zeros(6)
WRENCHES = np.zeros((2, 3))


@pytest.fixture
def q0(params):
    return np.array(params.initial_joint_positions)


@pytest.fixture
def law(model, params):
    return make_law("joint_space", model, params.gains)


def plan(q0, points: int = 3, t0_ns: int = 0) -> JointReference:
    """A plan whose point k sits k mrad from q0 on every joint."""
    q = q0 + 1e-3 * np.arange(points)[:, None]
    return JointReference(t0_ns, MS, q, np.zeros_like(q), np.zeros_like(q))


def core_with(law, q0, soft_start=None, **options) -> ControllerCore:
    core = ControllerCore(law, soft_start, **options)
    core.set_reference(plan(q0))
    return core


def test_without_a_reference_a_state_is_not_answered(law, q0):
    core = ControllerCore(law)
    assert core.update(0, q0, ZEROS, ZEROS) is None
    assert (core.outcome, core.reason, core.commands) == (WAITING, "no reference yet", 0)


def test_a_state_is_answered_once(law, q0):
    core = core_with(law, q0)
    assert core.update(MS, q0, ZEROS, ZEROS) is not None and core.outcome == ANSWERED
    assert core.update(MS, q0, ZEROS, ZEROS) is None and core.outcome == WAITING
    assert core.commands == 1


@pytest.mark.parametrize("stamp_ns, k", [(-5 * MS, 0), (1.4 * MS, 1), (1.6 * MS, 2), (10**12, 2)],
                         ids=["before", "round_down", "round_up", "after"])
def test_the_sample_for_a_state_is_round_t_minus_t0_over_dt_held_outside_the_plan(q0, stamp_ns, k):
    reference = plan(q0, t0_ns=0)
    np.testing.assert_array_equal(reference.sample(int(stamp_ns)).q, reference.q[k])


def test_the_command_is_the_law_at_the_state_and_its_reference_sample(law, model, params, q0):
    core = core_with(law, q0)
    q, qd = q0 + 0.002, np.full(6, 0.1)
    torque = core.update(2 * MS, q, qd, ZEROS).torque
    own = make_law("joint_space", model, params.gains)
    expected = own.compute(Measurement(q, qd), core.reference.sample(2 * MS)).torque
    np.testing.assert_array_equal(torque, expected)
    np.testing.assert_array_equal(core.last_command, expected)


def test_a_non_finite_torque_refuses_the_state_and_the_next_state_is_answered(law, q0):
    core = core_with(law, q0)
    compute = law.compute
    law.compute = lambda measurement, reference: LawOutput(np.full(6, math.nan))
    assert core.update(MS, q0, ZEROS, ZEROS) is None
    assert core.outcome == REFUSED and core.refused == 1 and core.commands == 0
    assert core.reason == "law joint_space returns a torque that is not 6 finite values at the state " \
                          "stamped 0.001000 s"
    law.compute = compute
    assert core.update(2 * MS, q0, ZEROS, ZEROS) is not None and core.refused == 1


def test_a_law_that_raises_is_refused_naming_the_error(law, q0):
    def failing(measurement, reference):
        raise ZeroDivisionError("a plug-in's bug")
    law.compute = failing
    with pytest.raises(LawRefused, match=r"^law joint_space fails at the start: ZeroDivisionError: "
                                         r"a plug-in's bug$"):
        law_output(law, Measurement(q0, ZEROS), Reference(q0, ZEROS, ZEROS), "at the start")


def test_a_wrench_law_waits_in_lock_step_for_the_wrenches_of_the_state(model, params, q0):
    core = core_with(make_law("object_space_force", model, params.gains), q0)
    assert core.update(MS, q0, ZEROS, ZEROS, None) is None
    assert core.reason == "waiting for the wrist wrenches of this state"
    assert core.update(MS, q0, ZEROS, ZEROS, WRENCHES) is not None


def test_a_wrench_law_answers_at_once_in_real_time(model, params, q0):
    core = core_with(make_law("object_space_force", model, params.gains), q0, lock_step=False)
    assert core.update(MS, q0, ZEROS, ZEROS, None) is not None


def test_in_control_when_the_applied_effort_is_one_of_the_recent_commands(law, q0):
    core = core_with(law, q0)
    assert not core.in_control(ZEROS)
    command = core.update(MS, q0, ZEROS, ZEROS).torque
    assert core.in_control(command) and core.in_control(command + 1e-10)
    assert not core.in_control(command + 1e-6) and not core.in_control(command[:5])


def test_soft_start_engages_when_not_in_control_and_far_off(law, model, params, q0):
    core = core_with(law, q0, SoftStart(duration=0.5, threshold=0.02))
    q = q0 + 0.05
    torque = core.update(0, q, ZEROS, ZEROS).torque
    assert core.soft_started and core.soft_start.engagements == 1
    own = make_law("joint_space", model, params.gains)      # the reference shifted onto the arms
    np.testing.assert_allclose(torque, own.compute(Measurement(q, ZEROS), Reference(q, ZEROS, ZEROS)).torque,
                               rtol=0, atol=1e-9)


def test_soft_start_leaves_a_small_error_or_a_controller_in_control_alone(law, q0):
    core = core_with(law, q0, SoftStart(duration=0.5, threshold=0.02))
    command = core.update(0, q0 + 0.01, ZEROS, ZEROS).torque          # 10 mrad: below the threshold
    core.update(MS, q0 + 0.05, ZEROS, command)                       # far off, but in control
    assert core.soft_start.engagements == 0 and not core.soft_started


def test_set_law_resets_it_and_counts_a_switch_of_name(law, model, params, q0):
    core = core_with(law, q0)
    other = make_law("object_space", model, params.gains)
    core.set_law(other)
    core.set_law(make_law("object_space", model, params.gains))
    assert core.law.name == "object_space" and core.law_switches == 1


def test_set_soft_start_refuses_bad_settings_and_keeps_the_old(law, q0):
    core = core_with(law, q0, SoftStart(duration=0.5, threshold=0.02))
    for duration, threshold in ((0.0, 0.02), (math.inf, 0.02), (0.5, -1.0), (0.5, math.nan)):
        with pytest.raises(ValueError, match="soft start"):
            core.set_soft_start(duration, threshold)
    assert (core.soft_start.duration, core.soft_start.threshold) == (0.5, 0.02)
    core.set_soft_start(0.2, math.inf)
    assert (core.soft_start.duration, core.soft_start.threshold) == (0.2, math.inf)


def test_a_reference_of_other_joints_is_refused_and_the_old_one_kept(law, q0):
    core = core_with(law, q0)
    kept = core.reference
    with pytest.raises(ValueError, match="joint_reference has 5 joints, the controller 6"):
        core.set_reference(JointReference(0, MS, np.zeros((2, 5)), np.zeros((2, 5)), np.zeros((2, 5))))
    assert core.reference is kept


@pytest.mark.parametrize("times, reason", [
    ([0, 0, 0], "evenly spaced"), ([0, 2 * MS, MS], "evenly spaced"), ([0, MS, 3 * MS], "evenly spaced"),
    ([], "has no points")], ids=["same_time", "decreasing", "uneven", "empty"])
def test_a_reference_from_times_needs_points_evenly_spaced_in_increasing_time(q0, times, reason):
    q = np.tile(q0, (len(times), 1))
    with pytest.raises(ValueError, match=reason):
        JointReference.from_times(times, q, np.zeros_like(q), np.zeros_like(q))


def test_a_reference_keeps_copies_of_its_arrays(q0):
    q = np.tile(q0, (2, 1))
    reference = JointReference.from_times([5 * MS, 6 * MS], q, np.zeros_like(q), np.zeros_like(q))
    q[:] = 0.0
    np.testing.assert_array_equal(reference.q[0], q0)
    assert (reference.t0_ns, reference.dt_ns, len(reference)) == (5 * MS, MS, 2)


def test_a_reference_far_from_the_states_names_the_likely_cause_per_mode(q0):
    """Lock-step: two clocks (the IK not on /clock); real time, where both are wall
    clocks: a plan that ended long ago (or starts far ahead)."""
    q = np.tile(q0, (2, 1))
    reference = JointReference.from_times([5 * MS, 6 * MS], q, np.zeros_like(q), np.zeros_like(q))
    assert reference.clock_mismatch(30_000 * MS) is None            # 30 s after: still the plan's clock
    lock_step = reference.clock_mismatch(100_000 * MS)
    assert "different clocks" in lock_step and "use_sim_time:=true on the IK" in lock_step
    ended = reference.clock_mismatch(100_000 * MS, lock_step=False)
    assert "the plan ended 100.0 s ago" in ended
    assert "publish a new goal on object/goal" in ended and "different clocks" not in ended
    ahead = JointReference.from_times([100_000 * MS, 100_001 * MS], q, np.zeros_like(q), np.zeros_like(q))
    assert "starts 100.0 s ahead" in ahead.clock_mismatch(0, lock_step=False)
