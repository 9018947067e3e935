"""The case study end to end without ROS (coop_bringup.closed_loop): simulator core,
CLIK reference and the two laws at 1 kHz with zero-order hold.

Four 8 s runs (two laws x perfect / mismatched radius) are shared by the module;
the paper's 2 s case study is the first 2 s of the mismatched runs (the loop is
causal, see test_shorter_run_is_the_prefix_of_a_longer_run)."""
from __future__ import annotations

import re

import numpy as np
import pytest
from coop_bringup.closed_loop import (LawSwitch, plan_case_study, run_case_study)
from coop_control.laws import UnknownLawError, make_law, Measurement, Reference
from coop_model import CooperativeModel
from coop_model.parameters import ParameterError
from coop_model.kinetostatics import grasp_matrix_pinv, internal_basis
from coop_sim.simulator import ClosedChainSimulator

LONG = 8.0
NOMINAL = 0.1
TRUE = 0.105


@pytest.fixture(scope="module")
def reference(params):
    return plan_case_study(params, LONG)


@pytest.fixture(scope="module")
def runs(params, reference):
    cache = {}

    def get(law, radius):
        if (law, radius) not in cache:
            cache[law, radius] = run_case_study(params, law, radius, LONG, trajectory=reference)
        return cache[law, radius]
    return get


@pytest.fixture(scope="module")
def case_study(runs):
    """The paper's 2 s case study with the true radius 0.105, both laws."""
    return {law: runs(law, TRUE).until(2.0) for law in ("joint_space", "object_space")}


def final_window(run, span=0.2):
    return run.window(run.t[-1] - span)


# -- the loop itself ---------------------------------------------------------------

def test_run_covers_duration_at_the_control_period(runs, params):
    run = runs("joint_space", TRUE)
    assert len(run) == round(LONG / params.control_period) + 1
    np.testing.assert_allclose(np.diff(run.t), params.control_period, atol=1e-12)
    assert run.tip_wrenches.shape == (len(run), 2, 3)


def test_simulated_start_differs_from_reference_by_milliradians(runs):
    """Section 5: the true grasp points of the 0.105 disk put q(0) a few mrad away
    from the nominal q_d(0)."""
    run = runs("joint_space", TRUE)
    gap = np.max(np.abs(run.q[0] - run.q_d[0]))
    assert 1e-3 < gap < 3e-2
    np.testing.assert_array_equal(run.qd[0], 0.0)


def test_torque_k_is_the_law_at_state_k_and_reference_k(runs, params):
    run = runs("object_space", TRUE)
    law = make_law("object_space", CooperativeModel.from_parameters(params), params.gains)
    for k in (0, 1, 250, 1999):
        out = law.compute(Measurement(run.q[k], run.qd[k]),
                          Reference(run.q_d[k], run.qd_d[k], run.qdd_d[k]))
        np.testing.assert_array_equal(out.torque, run.tau[k])
        np.testing.assert_array_equal(out.object_space_error, run.object_space_error[k])


def test_state_k_plus_1_is_torque_k_held_for_one_period(runs, params):
    run = runs("joint_space", TRUE)
    sim = ClosedChainSimulator.assembled(CooperativeModel.from_parameters(params, radius=TRUE),
                                         params.initial_object_pose)
    for k in range(5):
        np.testing.assert_array_equal(sim.state.q, run.q[k])
        sim.step(run.tau[k], params.control_period)
    np.testing.assert_array_equal(sim.state.q, run.q[5])
    np.testing.assert_array_equal(sim.outputs.internal_wrench, run.internal_wrench[5])


def test_shorter_run_is_the_prefix_of_a_longer_run(runs, params):
    short = run_case_study(params, "object_space", TRUE, 0.3)
    long = runs("object_space", TRUE).until(0.3)
    for name in ("q", "qd", "q_d", "tau", "internal_wrench", "object_pose"):
        np.testing.assert_array_equal(getattr(short, name), getattr(long, name))


def test_law_switch_takes_effect_at_the_given_time(runs, params):
    run = run_case_study(params, "joint_space", TRUE, 0.3, switch=LawSwitch(0.1, "object_space"))
    before = run.t < 0.1 - 1e-12
    assert set(run.law[before]) == {"joint_space"} and set(run.law[~before]) == {"object_space"}
    assert np.all(np.isnan(run.object_space_error[before]))
    assert not np.any(np.isnan(run.object_space_error[~before]))
    reference = runs("joint_space", TRUE)
    k = int(np.argmax(~before))
    np.testing.assert_array_equal(run.tau[:k], reference.tau[:k])
    assert not np.array_equal(run.tau[k], reference.tau[k])


def test_effort_k_plus_1_is_torque_k_as_applied(runs):
    run = runs("joint_space", TRUE)
    np.testing.assert_array_equal(run.effort[0], np.zeros(6))
    np.testing.assert_array_equal(run.effort[1:], run.tau[:-1])


@pytest.mark.parametrize("section, values, reason", [
    ("sim", {"command_timeout": 0.1}, "coop_sim parameter(s) command_timeout not modelled by the ROS-free "
                                      "loop (it takes hold_timeout, brake_damping, effort_limit)"),
    ("controller", {"control_law": "object_space"}, "coop_controller parameter(s) control_law not modelled"),
    ("sim", {"effort_limit": [50.0] * 5}, "effort_limit"),
    ("controller", {"soft_start_time": 100.0}, "'soft_start_time' must lie in [0.001, 60]"),
], ids=["graph_only", "law_is_an_argument", "wrong_size", "out_of_range"])
def test_node_parameters_the_loop_does_not_take_are_refused_naming_them(params, section, values, reason):
    with pytest.raises(ParameterError, match=re.escape(reason)):
        run_case_study(params, "joint_space", TRUE, 0.01, **{section: values})


@pytest.mark.parametrize("stop", [(0.2, 0.1), (-0.1, 0.1), (0.1, float("inf"))])
def test_emergency_stop_times_must_be_finite_and_ordered(params, stop):
    with pytest.raises(ParameterError, match="emergency_stop_at must be two finite times 0 <= on < off"):
        run_case_study(params, "joint_space", TRUE, 0.01, emergency_stop_at=stop)


def test_unknown_law_is_rejected_before_running(params):
    with pytest.raises(UnknownLawError, match="joint_space, object_space"):
        run_case_study(params, "joint_spaces", TRUE, 0.1)


# -- perfect model: both laws converge to zero internal force ------------------------

@pytest.mark.parametrize("law", ["joint_space", "object_space"])
def test_perfect_model_internal_force_vanishes_by_8s(runs, law):
    """Simulated radius = nominal 0.1: no kinematic mismatch, so h_i -> 0 (13), (17).
    The object-space law settles slowly (time constant ~0.5 s, docs/theory.md §13)."""
    run = runs(law, NOMINAL)
    assert np.max(np.linalg.norm(run.internal_wrench[final_window(run)], axis=1)) < 1e-3


# -- mismatched radius: equilibria (13) and (17) -------------------------------------

def _equilibrium(run):
    window = final_window(run)
    return (run.q[window].mean(axis=0), run.q_d[window].mean(axis=0),
            run.internal_wrench[window].mean(axis=0), run.object_pose[window].mean(axis=0))


def test_joint_space_steady_state_satisfies_eq13(runs, params):
    """K_p (q_d - q_e) = J^T V h_i (13), J of the controller's nominal model, h_i the
    simulated internal wrench, to 1 % of |K_p (q_d - q_e)|.  (13) neglects that
    the nominal gravity compensation places half the object weight at the nominal
    grasp offsets (0.1 instead of 0.105 m): that term is ~0.4 % here."""
    q_e, q_d, h_i, _ = _equilibrium(runs("joint_space", TRUE))
    lhs = params.gains.kp * (q_d - q_e)
    rhs = CooperativeModel.from_parameters(params).jacobian(q_e).T @ internal_basis() @ h_i
    assert np.linalg.norm(lhs) > 10.0  # a substantial steady squeeze
    assert np.linalg.norm(lhs - rhs) < 0.01 * np.linalg.norm(lhs)


def test_joint_space_equilibrium_is_exact_static_balance(runs, params):
    """Independent derivation of the equilibrium: at rest the arm dynamics (9) give
    tau = g(q_e) + J_t^T h with J_t the reported Jacobian of the true grasp and
    h = W^+ g_o + V h_i (3) (the object at rest carries its weight), while
    tau = K_p (q_d - q_e) + g(q_e) + J_n^T W^+ g_o.  Hence
    K_p (q_d - q_e) = J_t^T V h_i + (J_t - J_n)^T W^+ g_o, to 1e-6 relative."""
    q_e, q_d, h_i, _ = _equilibrium(runs("joint_space", TRUE))
    nominal = CooperativeModel.from_parameters(params)
    true = CooperativeModel.from_parameters(params, radius=TRUE)
    j_t, j_n = true.jacobian(q_e), nominal.jacobian(q_e)
    lhs = params.gains.kp * (q_d - q_e)
    rhs = j_t.T @ internal_basis() @ h_i + (j_t - j_n).T @ grasp_matrix_pinv() @ true.object_gravity()
    assert np.linalg.norm(lhs - rhs) < 1e-6 * np.linalg.norm(lhs)


def test_object_space_error_vanishes_at_equilibrium(runs):
    """(17): W^+ K r_e = V h_i, orthogonal spaces, so r_e = 0.  After 8 s the slow
    mode (~0.5 s) has decayed from ~1e-4 to ~1e-8; tolerance 1e-6 (m, rad)."""
    run = runs("object_space", TRUE)
    assert np.max(np.abs(run.object_space_error[final_window(run)])) < 1e-6


def test_object_space_internal_force_vanishes_at_equilibrium(runs, params):
    """(17) gives h_i = 0 when the controller's model is exact.  With the radius
    mismatch the force part of h_i still tends to zero (below 1e-3 N after 8 s, the
    slow mode having decayed); the moment part tends to the residual of the nominal
    gravity compensation, derived independently: at equilibrium with r_e = 0,
    J_n^T W^+ g_o = J_t^T (W^+ g_o + V h_i); with J_x = T_x J_tip this gives
    h_j = X_j^T g_o / 2 with X_j the twist transfer over delta_j = p_oj(nominal) -
    p_o(true), so the internal moment is (delta_1 x g_o / 2 - delta_2 x g_o / 2) / 2
    (~0.017 N m), to 1e-4 N m."""
    run = runs("object_space", TRUE)
    q_e, _, h_i, pose = _equilibrium(run)
    assert np.linalg.norm(h_i[:2]) < 1e-3
    nominal = CooperativeModel.from_parameters(params)
    seen = nominal.object_poses(q_e)
    weight = nominal.object_gravity()
    offsets = seen[:, :2] - pose[:2]
    half_moment = offsets[:, 0] * weight[1] / 2 - offsets[:, 1] * weight[0] / 2  # delta x g_o / 2
    predicted = (half_moment[0] - half_moment[1]) / 2
    assert abs(predicted) > 0.01
    assert h_i[2] == pytest.approx(predicted, abs=1e-4)


# -- the paper's claims on the 2 s case study ------------------------------------------

def test_object_space_law_reduces_every_object_error_component(case_study):
    joint, obj = (abs(r.steady_state(r.object_error)) for r in
                  (case_study["joint_space"], case_study["object_space"]))
    assert np.all(obj < joint), (obj, joint)


def test_object_space_law_reduces_arm2_tip_force_tenfold(case_study):
    joint, obj = (np.linalg.norm(r.steady_state(r.tip_wrenches[:, 1, :2])) for r in
                  (case_study["joint_space"], case_study["object_space"]))
    assert obj * 10 <= joint, (obj, joint)


def test_object_space_law_reduces_internal_force_tenfold(case_study):
    joint, obj = (np.linalg.norm(r.steady_state(r.internal_wrench[:, :2])) for r in
                  (case_study["joint_space"], case_study["object_space"]))
    assert obj * 10 <= joint, (obj, joint)
