"""Planar arm kinematics and dynamics against an independent symbolic derivation.

The reference is a Lagrangian derivation done here with sympy: kinetic and potential
energy of the links written from the link geometry alone, M as the Hessian of the
kinetic energy in qd, c from the Christoffel symbols, g as the gradient of the
potential.  Nothing is shared with the code under test but the conventions.
"""
import numpy as np
import pytest
import sympy as sp

from coop_model.planar_arm import PlanarArm

N_LINKS = 3
RNG = np.random.default_rng(20261213)


def _symbolic_arm(n):
    q = sp.symbols(f"q1:{n + 1}")
    qd = sp.symbols(f"qd1:{n + 1}")
    L = sp.symbols(f"L1:{n + 1}", positive=True)
    lc = sp.symbols(f"lc1:{n + 1}", positive=True)
    m = sp.symbols(f"m1:{n + 1}", positive=True)
    inertia = sp.symbols(f"I1:{n + 1}", positive=True)
    bx, by, g0 = sp.symbols("bx by g0")
    theta = [sum(q[: k + 1]) for k in range(n)]
    kinetic = 0
    potential = 0
    joint = sp.Matrix([bx, by])
    for k in range(n):
        e = sp.Matrix([sp.cos(theta[k]), sp.sin(theta[k])])
        p_com = joint + lc[k] * e
        v_com = p_com.jacobian(q) * sp.Matrix(qd)
        omega = sum(qd[: k + 1])
        kinetic += sp.Rational(1, 2) * m[k] * (v_com.T * v_com)[0] + sp.Rational(1, 2) * inertia[k] * omega**2
        potential += m[k] * g0 * p_com[1]
        joint = joint + L[k] * e
    tip = sp.Matrix([joint[0], joint[1], theta[-1]])
    mass = sp.hessian(kinetic, qd)
    coriolis = sp.Matrix([
        sum((sp.diff(mass[i, j], q[k]) - sp.Rational(1, 2) * sp.diff(mass[j, k], q[i])) * qd[j] * qd[k]
            for j in range(n) for k in range(n))
        for i in range(n)])
    gravity = sp.Matrix([sp.diff(potential, qi) for qi in q])
    jac = tip.jacobian(q)
    jdot_qd = (jac * sp.Matrix(qd)).jacobian(q) * sp.Matrix(qd)
    args = (q, qd, L, lc, m, inertia, bx, by, g0)
    return {name: sp.lambdify(args, expr, "numpy") for name, expr in
            [("M", mass), ("c", coriolis), ("g", gravity), ("tip", tip), ("J", jac),
             ("jdot_qd", jdot_qd), ("V", potential), ("T", kinetic)]}


@pytest.fixture(scope="module")
def symbolic():
    return _symbolic_arm(N_LINKS)


def _random_arm():
    lengths = RNG.uniform(0.1, 1.0, N_LINKS)
    return PlanarArm(base=RNG.uniform(-1, 1, 2), lengths=lengths,
                     com=lengths * RNG.uniform(0.1, 0.9, N_LINKS),
                     mass=RNG.uniform(0.5, 5.0, N_LINKS), inertia=RNG.uniform(0.001, 0.1, N_LINKS),
                     gravity=9.81)


CASES = [(_random_arm(), RNG.uniform(-np.pi, np.pi, N_LINKS), RNG.uniform(-5, 5, N_LINKS))
         for _ in range(20)]


def _args(arm, q, qd):
    return (tuple(q), tuple(qd), tuple(arm.lengths), tuple(arm.com), tuple(arm.mass),
            tuple(arm.inertia), arm.base[0], arm.base[1], arm.gravity)


@pytest.mark.parametrize("arm,q,qd", CASES)
def test_mass_matrix_equals_lagrangian_hessian_of_kinetic_energy(symbolic, arm, q, qd):
    np.testing.assert_allclose(arm.mass_matrix(q), np.array(symbolic["M"](*_args(arm, q, qd)), float),
                               rtol=0, atol=1e-9)


@pytest.mark.parametrize("arm,q,qd", CASES)
def test_coriolis_vector_equals_christoffel_symbols_of_lagrangian(symbolic, arm, q, qd):
    expected = np.array(symbolic["c"](*_args(arm, q, qd)), float).ravel()
    np.testing.assert_allclose(arm.coriolis(q, qd), expected, rtol=0, atol=1e-9)


@pytest.mark.parametrize("arm,q,qd", CASES)
def test_gravity_vector_equals_gradient_of_potential_energy(symbolic, arm, q, qd):
    expected = np.array(symbolic["g"](*_args(arm, q, qd)), float).ravel()
    np.testing.assert_allclose(arm.gravity_torque(q), expected, rtol=0, atol=1e-9)


@pytest.mark.parametrize("arm,q,qd", CASES)
def test_energies_equal_symbolic_energies(symbolic, arm, q, qd):
    args = _args(arm, q, qd)
    assert arm.potential_energy(q) == pytest.approx(float(symbolic["V"](*args)), abs=1e-9)
    assert arm.kinetic_energy(q, qd) == pytest.approx(float(symbolic["T"](*args)), abs=1e-9)


@pytest.mark.parametrize("arm,q,qd", CASES)
def test_tip_pose_jacobian_and_jdot_qd_equal_symbolic_kinematics(symbolic, arm, q, qd):
    args = _args(arm, q, qd)
    np.testing.assert_allclose(arm.forward_kinematics(q), np.array(symbolic["tip"](*args), float).ravel(),
                               atol=1e-12)
    np.testing.assert_allclose(arm.jacobian(q), np.array(symbolic["J"](*args), float), atol=1e-12)
    np.testing.assert_allclose(arm.jdot_qd(q, qd), np.array(symbolic["jdot_qd"](*args), float).ravel(),
                               atol=1e-9)


def test_analytic_inverse_kinematics_reaches_the_pose_on_the_requested_elbow_branch():
    arm = _random_arm()
    for sign in (-1.0, 1.0):
        q_true = np.array([0.3, sign * 1.1, -0.4])
        q = arm.inverse_kinematics(arm.forward_kinematics(q_true), sign)
        np.testing.assert_allclose(q, q_true, atol=1e-12)


def test_inverse_kinematics_of_a_pose_out_of_reach_says_how_far_it_is():
    arm = _random_arm()
    far = arm.base + 2 * arm.lengths.sum()
    with pytest.raises(ValueError, match="out of reach"):
        arm.inverse_kinematics([far[0], far[1], 0.0], 1.0)


def test_arm_with_mismatched_link_arrays_is_rejected():
    with pytest.raises(ValueError, match="com must have 3 values"):
        PlanarArm(base=[0, 0], lengths=[1, 1, 1], com=[0.5, 0.5], mass=[1, 1, 1],
                  inertia=[1, 1, 1], gravity=9.81)
