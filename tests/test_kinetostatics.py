"""Cooperative kineto-statics (paper section 2) against their defining properties and
finite differences of the kinematics."""
import numpy as np
import pytest

from coop_model import CaseStudyParameters, CooperativeModel
from coop_model.kinetostatics import (grasp_matrix, grasp_matrix_pinv, internal_basis,
                                      reported_wrench)
from coop_bringup.config import parameter_file as default_parameter_file


@pytest.fixture(scope="module")
def model():
    return CooperativeModel.from_parameters(CaseStudyParameters.from_file(default_parameter_file()))


def test_pseudo_inverse_and_null_space_of_the_grasp_matrix():
    w, w_pinv, v = grasp_matrix(), grasp_matrix_pinv(), internal_basis()
    np.testing.assert_allclose(w @ w_pinv, np.eye(3))
    np.testing.assert_allclose(w @ v, 0)
    np.testing.assert_allclose(w_pinv, np.linalg.pinv(w))
    np.testing.assert_allclose(w_pinv.T @ v, 0)


def test_reported_jacobian_is_the_derivative_of_the_object_pose_seen_through_each_arm(model):
    rng = np.random.default_rng(3)
    q = model.assemble((0.45, 0.45, 0.3)) + rng.normal(0, 0.05, 6)
    jac = model.jacobian(q)
    eps = 1e-7
    numeric = np.column_stack([
        (model.object_poses(q + eps * e).ravel() - model.object_poses(q - eps * e).ravel()) / (2 * eps)
        for e in np.eye(6)])
    np.testing.assert_allclose(jac, numeric, atol=1e-7)


def test_jacobian_dot_qd_is_the_derivative_of_the_jacobian_along_the_motion(model):
    q = model.assemble((0.45, 0.45, 0.3))
    qd = np.array([0.3, -0.2, 0.5, -0.4, 0.1, 0.2])
    eps = 1e-6
    numeric = (model.jacobian(q + eps * qd) - model.jacobian(q - eps * qd)) @ qd / (2 * eps)
    np.testing.assert_allclose(model.jacobian_dot_qd(q, qd), numeric, atol=1e-7)


def test_reported_wrench_moves_the_moment_to_the_object_centre():
    # a pure force fy = 2 N at a tip 0.1 m left of the centre: moment -0.2 N m at the centre
    np.testing.assert_allclose(reported_wrench(np.array([0.0, 2.0, 0.0]), np.array([-0.1, 0.0])),
                               [0.0, 2.0, -0.2])


def test_gravity_compensation_carries_half_the_object_weight_on_each_arm(model):
    q = model.assemble((0.5, 0.5, 0.0))
    extra = model.gravity_compensation(q) - model.arm_gravity(q)
    for jac_j, extra_j in zip(model.arm_jacobians(q), np.split(extra, 2)):
        np.testing.assert_allclose(extra_j, jac_j.T @ [0, model.object_mass * model.gravity / 2, 0])


def test_nominal_initial_configuration_grasps_the_nominal_object(model):
    params = CaseStudyParameters.from_file(default_parameter_file())
    np.testing.assert_allclose(model.object_poses(params.initial_joint_positions),
                               [[0.5, 0.5, 0.0], [0.5, 0.5, 0.0]], atol=1e-12)
