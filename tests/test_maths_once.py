"""Each piece of maths has one definition, and every user computes with it: angle
wrapping, the absolute/relative object pose, the model's kernel arrays, the reach
check of the 3-link inverse kinematics, planar rotation and CDR alignment."""
from __future__ import annotations

import math

import numpy as np
import pytest
from numba import njit

from coop_control.force_law import ObjectSpaceForceLaw
from coop_ik.clik import ClikPlanner, IkError
from coop_model import CooperativeModel, cdr
from coop_model.angles import wrap_angle
from coop_model.kernels import KernelArrays, jacobian_dot_qd, jacobian_gravity
from coop_model.kinetostatics import (absolute_relative, object_pose_through_arm,
                                      reported_jacobian, rotate, rotation)
from coop_sim import closed_chain

RNG = np.random.default_rng(2024)


# -- wrap_angle --------------------------------------------------------------------

def test_wrap_angle_is_the_formula_bit_for_bit_on_floats_arrays_and_in_compiled_code():
    angles = np.concatenate([RNG.uniform(-40.0, 40.0, 5000), [0.0, -0.0, math.pi, -math.pi,
                                                               2 * math.pi, 1e-300, -1e300]])
    expected = (angles + np.pi) % (2.0 * np.pi) - np.pi
    assert wrap_angle(angles).tobytes() == expected.tobytes()
    assert wrap_angle(np.stack([angles, angles], 1)[:, 0]).tobytes() == expected.tobytes()
    scalars = np.array([wrap_angle(float(a)) for a in angles])
    assert scalars.tobytes() == expected.tobytes()

    @njit
    def inside(values):
        out = np.empty_like(values)
        for i in range(values.size):
            out[i] = wrap_angle(values[i])
        return out
    assert inside(angles).tobytes() == expected.tobytes()
    assert isinstance(wrap_angle(1.0), float)
    finite = wrap_angle(angles[:-1])
    assert np.all((finite >= -np.pi) & (finite < np.pi))


# -- absolute / relative object pose -----------------------------------------------

def test_absolute_pose_is_the_mean_of_the_two_seen_poses_with_the_yaw_on_the_circle():
    poses = np.array([[0.1, 0.2, math.pi - 0.01], [0.3, 0.4, -math.pi + 0.01]])
    x_a, x_r = absolute_relative(poses)
    np.testing.assert_allclose(x_a[:2], [0.2, 0.3], atol=1e-15)
    assert abs(wrap_angle(x_a[2] - math.pi)) < 1e-12          # across +-pi, not 0
    np.testing.assert_allclose(x_r, [-0.2, -0.2, -0.02], atol=1e-12)


def test_model_clik_and_force_law_share_the_absolute_pose(model, params):
    law = ObjectSpaceForceLaw(model, params.gains)
    for _ in range(20):
        q = params.initial_joint_positions + 0.2 * RNG.standard_normal(6)
        x_a, x_r = absolute_relative(model.object_poses(q))
        assert model.absolute_object_pose(q).tobytes() == x_a.tobytes()
        assert np.array_equal(model.absolute_relative(q)[1], x_r)
        tips, centre, phi = law.estimate_object(q)
        assert centre.tobytes() == x_a[:2].tobytes() and phi == float(x_a[2])
        np.testing.assert_array_equal(tips, model.tip_poses(q))
    # the planner starts from x_a of q_start by default
    planner = ClikPlanner(model, params.control_period, 500.0)
    plan = planner.plan(params.initial_joint_positions, (0.3, 0.3, 0.5), 0.05)
    assert plan.object_pose[0].tobytes() == model.absolute_object_pose(
        params.initial_joint_positions).tobytes()


# -- kernel arrays -----------------------------------------------------------------

def test_one_packing_of_the_model_serves_every_kernel(model, params):
    arrays = model.kernel_arrays()
    assert isinstance(arrays, KernelArrays)
    assert arrays.bases.shape == (2, 2) and arrays.lengths.shape == (2, 3)
    assert arrays.grasp_points.shape == (2, 2) and arrays.grasp_angles.tolist() == [0.0, math.pi]
    assert (arrays.object_mass, arrays.gravity) == (model.object_mass, model.gravity)
    assert model.kernel_arrays() is not model.kernel_arrays()     # a fresh copy each call
    q = params.initial_joint_positions + 0.1 * RNG.standard_normal(6)
    qd = RNG.standard_normal(6)
    jac, grav = jacobian_gravity(arrays, q)
    np.testing.assert_array_equal(jac, model.jacobian(q))
    np.testing.assert_array_equal(grav, model.arm_gravity(q))
    np.testing.assert_array_equal(jacobian_dot_qd(arrays, q, qd), model.jacobian_dot_qd(q, qd))


def test_stacked_kernels_equal_the_per_arm_kinetostatics_bit_for_bit(model, params):
    q = params.initial_joint_positions + 0.3 * RNG.standard_normal(6)
    jac = model.jacobian(q)
    for j, (arm, qj) in enumerate(zip(model.arms, model.split(q))):
        tip = arm.forward_kinematics(qj)
        d, alpha = model.grasp_points[j], model.grasp_angles[j]
        seen = object_pose_through_arm(tip, d, alpha)
        assert seen.tobytes() == model.object_poses(q)[j].tobytes()
        block = reported_jacobian(arm.jacobian(qj), tip, d, alpha)
        assert block.tobytes() == jac[3 * j:3 * j + 3, 3 * j:3 * j + 3].copy().tobytes()
        assert arm.gravity_torque(qj).tobytes() == model.arm_gravity(q)[3 * j:3 * j + 3].tobytes()
    off = jac.copy()
    off[:3, :3] = off[3:, 3:] = 0.0
    assert not off.any()


def test_kernel_arrays_need_arms_of_the_same_size(model):
    from coop_model.planar_arm import PlanarArm
    arm = model.arms[0]
    short = PlanarArm(arm.base, arm.lengths[:2], arm.com[:2], arm.mass[:2], arm.inertia[:2],
                      arm.gravity)
    uneven = CooperativeModel((arm, short), 1.0, 0.01, 0.1, 9.81)
    with pytest.raises(ValueError, match="same number of joints"):
        uneven.kernel_arrays()


def test_the_simulator_reach_bound_is_links_plus_the_grasp_radius(model):
    arrays = model.kernel_arrays()
    for j in range(2):
        reach = float(np.sum(model.arms[j].lengths)) + model.radius
        assert closed_chain.object_reach(arrays, j) == reach


# -- reach check -------------------------------------------------------------------

def test_reach_check_is_one_function_for_floats_and_arrays(model):
    arm = model.arms[0]
    x = RNG.uniform(-1.0, 1.0, 50)
    y = RNG.uniform(-1.0, 1.0, 50)
    theta = RNG.uniform(-3.0, 3.0, 50)
    wx, wy, cos_q2 = arm.wrist(x, y, theta)
    for k in range(50):
        scalar = arm.wrist(float(x[k]), float(y[k]), float(theta[k]))
        np.testing.assert_allclose(scalar, (wx[k], wy[k], cos_q2[k]), rtol=0, atol=1e-15)
    # in reach iff |cos q2| <= 1, and then the analytic IK lands on the tip pose
    for k in np.flatnonzero(np.abs(cos_q2) <= 1.0)[:10]:
        q = arm.inverse_kinematics((x[k], y[k], theta[k]), 1.0)
        np.testing.assert_allclose(arm.forward_kinematics(q)[:2], (x[k], y[k]), atol=1e-12)


def test_inverse_kinematics_and_clik_report_unreachable_poses_with_one_message(model, params):
    arm = model.arms[0]
    with pytest.raises(ValueError) as ik:
        arm.inverse_kinematics((5.0, 0.0, 0.0), 1.0)
    assert str(ik.value) == arm.out_of_reach("tip pose (5, 0, 0)", *arm.wrist(5.0, 0.0, 0.0)[:2])
    assert str(ik.value) == ("tip pose (5, 0, 0) is out of reach: the wrist would be 4.9 m from "
                             "the base, reachable range is [0.2, 0.8] m")
    planner = ClikPlanner(model, params.control_period, 500.0)
    with pytest.raises(IkError) as clik:
        planner.plan(params.initial_joint_positions, (1.2, 0.5, 0.0), 0.5)
    assert str(clik.value).startswith("arm 1: the object pose ")
    assert "% of the path is out of reach: the wrist would be " in str(clik.value)
    assert str(clik.value).endswith("m from the base, reachable range is [0.2, 0.8] m")


# -- rotation ----------------------------------------------------------------------

def test_rotate_is_the_rotation_matrix_applied():
    for _ in range(100):
        angle, v = RNG.uniform(-7, 7), RNG.standard_normal(2)
        np.testing.assert_allclose(rotate(angle, v), rotation(angle) @ v, rtol=0, atol=1e-15)
        r = rotation(angle)
        exact = np.array([r[0, 0] * v[0] + r[0, 1] * v[1], r[1, 0] * v[0] + r[1, 1] * v[1]])
        assert rotate(angle, v).tobytes() == exact.tobytes()


# -- CDR alignment -----------------------------------------------------------------

def test_cdr_alignment_is_one_function_in_python_and_in_compiled_scanners():
    from coop_sim import command_gate
    assert command_gate.align is cdr.align
    assert cdr._align is cdr.align.py_func

    @njit
    def compiled(pos, size):
        return cdr.align(pos, size)
    for pos in range(0, 80):
        for size in (1, 2, 4, 8):
            value = cdr.align(pos, size)
            assert value == cdr.align.py_func(pos, size) == compiled(np.int64(pos), size)
            assert value >= pos and (value - 4) % size == 0 and value - pos < size
