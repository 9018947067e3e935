"""Closed-loop inverse kinematics on absolute and relative variables (coop_ik.clik,
docs/theory.md §5), checked against the nominal model's forward kinematics."""
from __future__ import annotations

import numpy as np
import pytest
from coop_ik import clik
from coop_ik.clik import SINGULARITY_THRESHOLD, ClikPlanner, IkError
from coop_model import QuinticSegment

GOAL = np.array([0.3, 0.3, np.pi / 4])
DURATION = 0.5
HOLD = 0.2


@pytest.fixture(scope="module")
def planner(model, params):
    return ClikPlanner(model, params.control_period, 500.0)


@pytest.fixture(scope="module")
def trajectory(planner, params):
    return planner.plan(params.initial_joint_positions, GOAL, DURATION, hold=HOLD,
                        start_pose=params.initial_object_pose)


@pytest.fixture(scope="module")
def segment(params):
    return QuinticSegment(params.initial_object_pose, GOAL, DURATION)


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def seen_poses(model, q):
    """Object pose through each arm, from the forward kinematics directly:
    p_oj = p_tip - R(theta_3 - alpha_j) d_j, phi_oj = theta_3 - alpha_j."""
    out = []
    for arm, qj, d, alpha in zip(model.arms, model.split(q), model.grasp_points,
                                 model.grasp_angles):
        points = arm.joint_positions(qj)
        phi = np.sum(qj) - alpha
        rot = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
        out.append(np.concatenate([points[-1] - rot @ d, [wrap(phi)]]))
    return np.array(out)


def test_samples_are_at_the_control_period_over_motion_and_hold(trajectory, params):
    dt = params.control_period
    assert len(trajectory) == round((DURATION + HOLD) / dt) + 1
    np.testing.assert_allclose(np.diff(trajectory.t), dt, rtol=0, atol=1e-12)
    assert trajectory.t[0] == 0.0
    assert trajectory.q.shape == trajectory.qd.shape == trajectory.qdd.shape == (len(trajectory), 6)


def test_starts_at_the_nominal_initial_configuration(trajectory, params):
    np.testing.assert_array_equal(trajectory.q[0], params.initial_joint_positions)


def test_final_pose_is_reached_to_1e6(trajectory, model):
    poses = seen_poses(model, trajectory.q[-1])
    for pose in poses:
        err = pose - GOAL
        err[2] = wrap(err[2])
        assert np.max(np.abs(err)) < 1e-6
    np.testing.assert_allclose(trajectory.qd[-1], 0.0, atol=1e-6)


def test_relative_variables_stay_at_zero(trajectory, model):
    worst = max(np.max(np.abs(np.r_[p[0, :2] - p[1, :2], wrap(p[0, 2] - p[1, 2])]))
                for p in (seen_poses(model, q) for q in trajectory.q))
    assert worst < 1e-6


def test_tracking_error_below_1e6_at_every_sample(trajectory, model, segment):
    worst = 0.0
    for t, q in zip(trajectory.t, trajectory.q):
        desired = segment.sample(t)[0]
        absolute = seen_poses(model, q).mean(axis=0)
        err = desired - absolute
        err[2] = wrap(err[2])
        worst = max(worst, np.max(np.abs(err)))
    assert worst < 1e-6


def test_reference_velocity_moves_the_object_at_the_desired_velocity(trajectory, model, segment):
    """J(q) qd_d seen through each arm equals xd_a,d up to K_clik e (< 5e-4)."""
    for t, q, qd in zip(trajectory.t[::10], trajectory.q[::10], trajectory.qd[::10]):
        velocity = model.jacobian(q) @ qd
        desired = segment.sample(t)[1]
        np.testing.assert_allclose(velocity[:3], desired, atol=5e-4)
        np.testing.assert_allclose(velocity[3:], desired, atol=5e-4)


def test_reference_acceleration_is_the_time_derivative_of_the_clik_law(trajectory, model,
                                                                      segment):
    """qdd_d = d/dt f(t, q(t)) = df/dt + (df/dq) qd, both by central differences of
    an independent evaluation of the CLIK law f(t, q) = A^-1 ([xd_d; 0] + K e)."""
    w_pinv_t = 0.5 * np.hstack([np.eye(3), np.eye(3)])
    v_t = np.hstack([np.eye(3), -np.eye(3)])

    def law(t, q):
        poses = seen_poses(model, q)
        x_r = poses[0] - poses[1]
        x_a = poses[1] + 0.5 * x_r
        x_d, xd_d, _ = segment.sample(t)
        e_a = x_d - x_a
        e_a[2] = wrap(e_a[2])
        jac = model.jacobian(q)
        return np.linalg.solve(np.vstack([w_pinv_t @ jac, v_t @ jac]),
                               np.r_[xd_d + 500.0 * e_a, -500.0 * x_r])

    h = 1e-6
    for k in (120, 250, 380):
        t, q, qd = trajectory.t[k], trajectory.q[k], trajectory.qd[k]
        np.testing.assert_allclose(law(t, q), qd, atol=1e-9)
        expected = ((law(t + h, q) - law(t - h, q)) / (2 * h)
                    + (law(t, q + h * qd) - law(t, q - h * qd)) / (2 * h))
        np.testing.assert_allclose(trajectory.qdd[k], expected, rtol=1e-5,
                                   atol=1e-5 * np.max(np.abs(expected)))


def test_case_study_ends_with_arm1_elbow_well_above_the_singularity_threshold(trajectory):
    """Arm 1 legitimately ends with sin q2 ~ -0.26 (docs/theory.md §13)."""
    final = np.sin(trajectory.q[-1][1])
    assert -0.3 < final < -0.2
    assert abs(final) > 4 * SINGULARITY_THRESHOLD


def _mirror(pose):
    """The mirror image x -> 1 - x of an object pose swaps the roles of the arms
    (bases at x = 0 and x = 1)."""
    return np.array([1.0 - pose[0], pose[1], -pose[2]])


def _near_straight_goal(sin_q2: float):
    """A goal at phi = 0, y = 0.5 with arm 1's elbow almost straight: the wrist
    (tip minus L3 along theta_3 = 0) at distance d from the base with
    cos q2 = (d^2 - L1^2 - L2^2) / (2 L1 L2)."""
    cos_q2 = np.sqrt(1.0 - sin_q2 ** 2)
    d = np.sqrt(0.5 ** 2 + 0.3 ** 2 + 2 * 0.5 * 0.3 * cos_q2)
    wrist_x = np.sqrt(d ** 2 - 0.5 ** 2)
    return np.array([wrist_x + 0.1 + 0.1, 0.5, 0.0])   # + L3 + radius


@pytest.fixture()
def no_integration(monkeypatch):
    """Fail if the planner integrates anything: rejection must come first."""
    def forbidden(*args, **kwargs):
        raise AssertionError("integrated before rejecting the goal")
    monkeypatch.setattr(clik, "_integrate", forbidden)


@pytest.mark.parametrize("arm", [1, 2])
def test_unreachable_goal_is_rejected_naming_the_arm(planner, params, no_integration, arm):
    goal = np.array([1.2, 0.5, 0.0])   # arm 1's wrist would be 1.13 m from its base
    if arm == 2:
        goal = _mirror(goal)
    with pytest.raises(IkError, match=rf"^arm {arm}: .*out of reach"):
        planner.plan(params.initial_joint_positions, goal, DURATION,
                     start_pose=params.initial_object_pose)


@pytest.mark.parametrize("arm", [1, 2])
def test_path_through_a_singular_configuration_is_rejected_naming_the_arm(
        planner, params, no_integration, arm):
    goal = _near_straight_goal(0.02)
    if arm == 2:
        goal = _mirror(goal)
    with pytest.raises(IkError, match=rf"^arm {arm}: .*singular.*straight"):
        planner.plan(params.initial_joint_positions, goal, DURATION,
                     start_pose=params.initial_object_pose)


def test_goal_just_outside_the_singularity_band_is_accepted(planner, params):
    goal = _near_straight_goal(0.1)
    traj = planner.plan(params.initial_joint_positions, goal, DURATION,
                        start_pose=params.initial_object_pose)
    assert abs(np.sin(traj.q[-1][1])) == pytest.approx(0.1, abs=1e-4)


def test_ik_error_is_a_value_error():
    assert issubclass(IkError, ValueError)
