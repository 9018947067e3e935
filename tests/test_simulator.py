"""The closed-chain simulator core against invariants: energy, constraints, statics,
symmetry (docs/theory.md §4), and its handling of bad input."""
import numpy as np
import pytest

from coop_model import CaseStudyParameters, CooperativeModel
from coop_bringup.config import parameter_file as default_parameter_file
from coop_sim.simulator import ClosedChainSimulator

DT = 1e-3
TRUE_RADIUS = 0.105


@pytest.fixture(scope="module")
def model():
    params = CaseStudyParameters.from_file(default_parameter_file(), "coop_sim")
    return CooperativeModel.from_parameters(params, radius=TRUE_RADIUS)


def _assembled(model, pose=(0.5, 0.5, 0.0)):
    return ClosedChainSimulator.assembled(model, pose)


def test_free_fall_conserves_energy_and_keeps_the_grasp(model):
    """Zero torque, 1 s: energy drift below 1e-6 of its initial value; constraint
    violation below 1e-8 m and 1e-8 rad at every step."""
    sim = _assembled(model)
    e0 = sim.energy()
    worst = (0.0, 0.0)
    for _ in range(1000):
        sim.step(np.zeros(6), DT)
        worst = np.maximum(worst, sim.constraint_violation())
    assert np.max(np.abs(sim.state.qd)) > 1.0, "the chain should really fall"
    assert abs(sim.energy() - e0) < 1e-6 * abs(e0)
    assert worst[0] < 1e-8 and worst[1] < 1e-8


def test_full_gravity_compensation_holds_still_with_half_the_weight_on_each_tip(model):
    """tau = g(q) + J^T W+ g_o on the true model: nothing moves, fy = m_o g0 / 2."""
    sim = _assembled(model)
    for _ in range(1000):
        sim.step(model.gravity_compensation(sim.state.q), DT)
        assert np.max(np.abs(sim.state.qd)) < 1e-9
    half_weight = model.object_mass * model.gravity / 2
    np.testing.assert_allclose(sim.outputs.tip_wrenches[:, 1], [half_weight, half_weight], atol=1e-6)
    assert half_weight == pytest.approx(4.905)


def test_tip_wrenches_balance_the_object_dynamics(model):
    """h_o = W h = M_o vdot_o + g_o (1)-(2) under an arbitrary torque."""
    sim = _assembled(model)
    tau = model.gravity_compensation(sim.state.q) + np.array([3.0, -2.0, 1.0, -1.0, 2.0, 0.5])
    sim.step(tau, DT)
    v0 = sim.state.object_twist
    h_sum = sim.outputs.reported_wrenches.sum(axis=0)
    sim.step(tau, 1e-6)
    vdot = (sim.state.object_twist - v0) / 1e-6
    m_o = model.object_inertia_matrix
    np.testing.assert_allclose(h_sum, m_o @ vdot + model.object_gravity(), rtol=1e-4, atol=1e-4)


def test_internal_wrench_is_half_the_difference_of_the_reported_wrenches(model):
    sim = _assembled(model)
    sim.step(model.gravity_compensation(sim.state.q) + np.array([5.0, 0, 0, 5.0, 0, 0]), DT)
    out = sim.outputs
    np.testing.assert_allclose(out.internal_wrench, (out.reported_wrenches[0] - out.reported_wrenches[1]) / 2)


def _mirror_q(q):
    """Mirror about x = 0.5: arm 1 <-> arm 2, (q1, q2, q3) -> (pi - q1, -q2, -q3)."""
    q1, q2 = q[:3], q[3:]
    flip = lambda qa: np.array([np.pi - qa[0], -qa[1], -qa[2]])
    return np.concatenate([flip(q2), flip(q1)])


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def test_mirror_image_of_an_input_gives_the_mirror_image_of_motion_and_forces(model):
    sim = _assembled(model, (0.46, 0.52, 0.15))
    mirrored = _assembled(model, (0.54, 0.52, -0.15))
    np.testing.assert_allclose(_wrap(mirrored.state.q - _mirror_q(sim.state.q)), 0, atol=1e-12)
    for k in range(300):
        tau = model.gravity_compensation(sim.state.q) + 2.0 * np.sin(0.01 * k + np.arange(6))
        sim.step(tau, DT)
        mirrored.step(-np.concatenate([tau[3:], tau[:3]]), DT)
    a, b = sim.state, mirrored.state
    np.testing.assert_allclose(_wrap(b.q - _mirror_q(a.q)), 0, atol=1e-9)
    np.testing.assert_allclose(b.qd, -np.concatenate([a.qd[3:], a.qd[:3]]), atol=1e-8)
    np.testing.assert_allclose(b.object_pose, [1 - a.object_pose[0], a.object_pose[1], -a.object_pose[2]],
                               atol=1e-9)
    la, lb = sim.outputs.tip_wrenches, mirrored.outputs.tip_wrenches
    np.testing.assert_allclose(lb, la[::-1] * np.array([-1.0, 1.0, -1.0]), atol=1e-7)


@pytest.mark.parametrize("tau,match", [
    (np.full(6, np.nan), "finite"),
    (np.array([0, 0, np.inf, 0, 0, 0.0]), "finite"),
    (np.zeros(5), "6 values"),
    (np.zeros((2, 3)), "6 values"),
    ("torque", "6 numbers"),
])
def test_bad_torque_is_rejected_and_leaves_the_state_unchanged(model, tau, match):
    sim = _assembled(model)
    sim.step(np.ones(6), DT)
    before = sim.state
    with pytest.raises(ValueError, match=match):
        sim.step(tau, DT)
    after = sim.state
    assert after.t == before.t
    for field in ("q", "qd", "object_pose", "object_twist"):
        np.testing.assert_array_equal(getattr(after, field), getattr(before, field))
    np.testing.assert_array_equal(sim.torque, np.ones(6))


@pytest.mark.parametrize("dt", [0.0, -1e-3, np.nan])
def test_bad_time_step_is_rejected(model, dt):
    sim = _assembled(model)
    with pytest.raises(ValueError, match="time step"):
        sim.step(np.zeros(6), dt)
    assert sim.t == 0.0


def test_object_pose_out_of_reach_is_rejected_naming_the_arm(model):
    with pytest.raises(ValueError, match="arm 1: .*out of reach"):
        _assembled(model, (-0.5, 0.5, 0.0))


def test_initial_state_off_the_grasp_is_rejected(model):
    q = model.assemble((0.5, 0.5, 0.0))
    with pytest.raises(ValueError, match="violates the grasp constraints"):
        ClosedChainSimulator(model, q + 0.01, (0.5, 0.5, 0.0))


def test_assembly_starts_at_rest_on_the_true_grasp_points(model):
    sim = _assembled(model)
    np.testing.assert_allclose(model.tip_poses(sim.state.q)[:, :2], [[0.395, 0.5], [0.605, 0.5]], atol=1e-12)
    assert np.all(sim.state.qd == 0.0)
    assert sim.state.q[1] < 0 < sim.state.q[4]


def _dense_saddle_point(model, x, tau):
    """(a, lambda) of the 15 x 15 system of docs/theory.md §4 assembled here from the
    model's per-arm M, c, g, tip Jacobian and Jdot qd and solved with LAPACK."""
    n = model.arm_dof
    nq = 2 * n + 3
    q, v = x[:nq], x[nq:]
    phi, omega = q[2 * n + 2], v[2 * n + 2]
    mbar, force = np.zeros((nq, nq)), np.zeros(nq)
    a_mat, b = np.zeros((6, nq)), np.zeros(6)
    for j, arm in enumerate(model.arms):
        s = slice(j * n, (j + 1) * n)
        mbar[s, s] = arm.mass_matrix(q[s])
        force[s] = tau[s] - arm.coriolis(q[s], v[s]) - arm.gravity_torque(q[s])
        c, sn = np.cos(phi), np.sin(phi)
        rd = np.array([[c, -sn], [sn, c]]) @ model.grasp_points[j]
        a_mat[3 * j:3 * j + 3, s] = arm.jacobian(q[s])
        a_mat[3 * j:3 * j + 3, 2 * n:] = -np.array([[1, 0, -rd[1]], [0, 1, rd[0]], [0, 0, 1]])
        b[3 * j:3 * j + 3] = -arm.jdot_qd(q[s], v[s]) - omega ** 2 * np.array([rd[0], rd[1], 0.0])
    mbar[2 * n:, 2 * n:] = model.object_inertia_matrix
    force[2 * n:] = -model.object_gravity()
    kkt = np.block([[mbar, a_mat.T], [a_mat, np.zeros((6, 6))]])
    sol = np.linalg.solve(kkt, np.concatenate([force, b]))
    return sol[:nq], sol[nq:].reshape(2, 3)


def test_the_block_solution_is_the_dense_saddle_point_solution(model):
    """closed_chain.derivative solves the saddle-point system by blocks (Cholesky of
    M_j and of S = A Mbar^-1 A^T); on random states and torques it gives the
    accelerations and constraint wrenches of the dense system solved by LAPACK."""
    from coop_sim import closed_chain
    arrays = model.kernel_arrays()
    x0 = _assembled(model)._x
    rng = np.random.default_rng(3)
    for _ in range(50):
        x = x0.copy()
        x[:9] += rng.normal(0.0, 0.05, 9)
        x[9:] = rng.normal(0.0, 3.0, 9)
        tau = rng.normal(0.0, 20.0, 6)
        xdot, lam = closed_chain.derivative(arrays, x, tau)
        accel, lam_dense = _dense_saddle_point(model, x, tau)
        assert np.array_equal(xdot[:9], x[9:])
        np.testing.assert_allclose(xdot[9:], accel, rtol=0, atol=1e-9 * np.max(np.abs(accel)))
        np.testing.assert_allclose(lam, lam_dense, rtol=0, atol=1e-9 * np.max(np.abs(lam_dense)))
