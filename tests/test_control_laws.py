"""The control laws (10) and (14)-(15) of coop_control.laws, checked against an
independent evaluation: Jacobians by finite differences of the forward kinematics,
gravity compensation as the gradient of the potential energy."""
from __future__ import annotations

import numpy as np
import pytest
from coop_control.laws import (ControlLaw, JointSpaceLaw, LawOutput, Measurement,
                               ObjectSpaceLaw, Reference, UnknownLawError, available_laws,
                               make_law)
from coop_model.parameters import Gains, ParameterError

H = 1e-6


@pytest.fixture(scope="module")
def state(params):
    """A static configuration near the nominal one, a reference and a measured
    velocity, all arbitrary but fixed."""
    rng = np.random.default_rng(3)
    q = params.initial_joint_positions + rng.uniform(-0.2, 0.2, 6)
    q_d = q + rng.uniform(-0.01, 0.01, 6)
    return q, rng.uniform(-0.5, 0.5, 6), q_d, rng.uniform(-0.5, 0.5, 6)


def numerical_jacobian(model, q):
    """d x_oj / d q (6 x 6) by central differences of the object pose seen through
    each arm's forward kinematics (the reported Jacobian (8) is its derivative)."""
    jac = np.zeros((6, 6))
    for i in range(6):
        step = np.zeros(6)
        step[i] = H
        jac[:, i] = (model.object_poses(q + step) - model.object_poses(q - step)).ravel() / (2 * H)
    return jac


def potential(model, q):
    """Potential energy of both arms plus half the object weight carried by each
    arm at the object centre it sees: its gradient is g(q) + J^T W^+ g_o."""
    arms = sum(arm.potential_energy(qj) for arm, qj in zip(model.arms, model.split(q)))
    poses = model.object_poses(q)
    return arms + 0.5 * model.object_mass * model.gravity * (poses[0, 1] + poses[1, 1])


def numerical_gravity_compensation(model, q):
    grad = np.zeros(6)
    for i in range(6):
        step = np.zeros(6)
        step[i] = H
        grad[i] = (potential(model, q + step) - potential(model, q - step)) / (2 * H)
    return grad


def test_joint_space_law_matches_independent_evaluation_of_eq10(model, params, state):
    q, qd, q_d, qd_d = state
    gains = params.gains
    out = JointSpaceLaw(model, gains).compute(Measurement(q, qd), Reference(q_d, qd_d, np.zeros(6)))
    expected = (gains.kp * (q_d - q) - gains.kd * qd + gains.kd * qd_d
                + numerical_gravity_compensation(model, q))
    np.testing.assert_allclose(out.torque, expected, rtol=0, atol=1e-6)
    assert out.object_space_error is None


def test_object_space_law_matches_independent_evaluation_of_eq14_eq15(model, params, state):
    q, qd, q_d, qd_d = state
    gains = params.gains
    out = ObjectSpaceLaw(model, gains).compute(Measurement(q, qd), Reference(q_d, qd_d, np.zeros(6)))
    jac = numerical_jacobian(model, q)
    w_pinv = 0.5 * np.vstack([np.eye(3), np.eye(3)])
    r = w_pinv.T @ jac @ (q_d - q)
    expected = (jac.T @ w_pinv @ (gains.k_object * r) - gains.kd * qd + gains.kd * qd_d
                + numerical_gravity_compensation(model, q))
    np.testing.assert_allclose(out.object_space_error, r, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out.torque, expected, rtol=0, atol=1e-6)


def test_object_space_stiffness_torque_has_no_internal_component(model, params, state):
    """tau - (common terms) lies in the range of J^T W^+: the wrenches it reports to
    the object, h = J^-T tau, are equal on both arms (V^T h = 0, no squeeze)."""
    q, _, q_d, _ = state
    law = ObjectSpaceLaw(model, params.gains)
    zero = np.zeros(6)
    stiffness = (law.compute(Measurement(q, zero), Reference(q_d, zero, zero)).torque
                 - numerical_gravity_compensation(model, q))
    h = np.linalg.solve(numerical_jacobian(model, q).T, stiffness)
    internal = h[:3] - h[3:]
    assert np.linalg.norm(h) > 1.0  # a real stiffness wrench ...
    assert np.linalg.norm(internal) < 1e-6 * np.linalg.norm(h)  # ... with no internal part


def test_joint_space_stiffness_torque_squeezes_the_object(model, params, state):
    """The contrast: the joint-space law's K_p (q_d - q) has an internal component."""
    q, _, q_d, _ = state
    h = np.linalg.solve(numerical_jacobian(model, q).T, params.gains.kp * (q_d - q))
    assert np.linalg.norm(h[:3] - h[3:]) > 0.1 * np.linalg.norm(h)


def test_at_reference_and_rest_both_laws_output_gravity_compensation(model, params, state):
    q = state[0]
    zero = np.zeros(6)
    for name in ("joint_space", "object_space"):
        out = make_law(name, model, params.gains).compute(Measurement(q, zero),
                                                          Reference(q, zero, zero))
        np.testing.assert_allclose(out.torque, numerical_gravity_compensation(model, q), atol=1e-6)


def test_gains_given_as_diagonal_matrices_equal_diagonals(model, params, state):
    q, qd, q_d, qd_d = state
    g = params.gains
    matrices = Gains(np.diag(g.kp), np.diag(g.kd), np.diag(g.k_object))
    ref = Reference(q_d, qd_d, np.zeros(6))
    for cls in (JointSpaceLaw, ObjectSpaceLaw):
        np.testing.assert_array_equal(cls(model, matrices).compute(Measurement(q, qd), ref).torque,
                                      cls(model, g).compute(Measurement(q, qd), ref).torque)


def _bad(gains: Gains, field: str, value) -> Gains:
    values = {"kp": gains.kp, "kd": gains.kd, "k_object": gains.k_object}
    values[field] = value
    return Gains(**values)


@pytest.mark.parametrize("law, field, value, reason", [
    (JointSpaceLaw, "kp", np.ones(5), "6"),
    (JointSpaceLaw, "kp", np.ones((6, 6)), "diagonal"),
    (JointSpaceLaw, "kp", [1.0, 2.0, 3.0, 4.0, 5.0, float("nan")], "finite"),
    (JointSpaceLaw, "kd", [1.0, 2.0, 3.0, 4.0, 5.0, float("inf")], "finite"),
    (JointSpaceLaw, "kd", [1.0, 2.0, 0.0, 4.0, 5.0, 6.0], "positive"),
    (ObjectSpaceLaw, "k_object", [1.0, -2.0, 3.0], "positive"),
    (ObjectSpaceLaw, "k_object", np.ones(6), "3"),
    (ObjectSpaceLaw, "k_object", np.diag([1.0, 2.0, 3.0, 4.0]), "3x3"),
    (ObjectSpaceLaw, "kd", "stiff", "numbers"),
])
def test_bad_gains_are_rejected_naming_the_gain(model, params, law, field, value, reason):
    with pytest.raises(ParameterError) as info:
        law(model, _bad(params.gains, field, value))
    assert isinstance(info.value, ValueError)
    assert f"'{field}'" in str(info.value) and reason in str(info.value)


def test_registry_lists_both_paper_laws():
    laws = available_laws()
    assert laws["joint_space"] is JointSpaceLaw and laws["object_space"] is ObjectSpaceLaw
    assert all(issubclass(cls, ControlLaw) for cls in laws.values())


def test_unknown_law_name_is_rejected_listing_the_known_ones(model, params):
    with pytest.raises(UnknownLawError, match="known laws: joint_space, object_space"):
        make_law("impedance", model, params.gains)


def test_laws_are_stateless_so_reset_changes_nothing(model, params, state):
    q, qd, q_d, qd_d = state
    law = make_law("object_space", model, params.gains)
    ref = Reference(q_d, qd_d, np.zeros(6))
    first = law.compute(Measurement(q, qd), ref)
    law.reset()
    again = law.compute(Measurement(q, qd), ref)
    assert isinstance(first, LawOutput)
    np.testing.assert_array_equal(first.torque, again.torque)
