"""Off the happy path, item 2: the controller refuses absurd references.

The finding: a well-formed ``joint_reference`` with every joint at 1e6 rad was
accepted and drove the graph to divergence.

The rule: a reference whose positions leave +-2 pi rad (MAX_REFERENCE_POSITION),
whose velocities exceed 100 rad/s (MAX_REFERENCE_VELOCITY) or accelerations
1e4 rad/s^2 (MAX_REFERENCE_ACCELERATION) is refused with a reason naming the point,
the joint and the bound; it is counted, and the previous reference stays in force.
The IK's case-study reference (peaks 2.9 rad, 9 rad/s, 81 rad/s^2) passes, and so
does one exactly at the bounds."""
from __future__ import annotations

import math

import numpy as np
import pytest
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from coop_bringup.closed_loop import plan_case_study, run_case_study
from coop_bringup.graph import InProcessGraph
from coop_control.controller_core import (MAX_REFERENCE_ACCELERATION, MAX_REFERENCE_POSITION,
                                          MAX_REFERENCE_VELOCITY)
from coop_control.controller_node import ControllerNode
from coop_ik.ik_node import trajectory_to_msg
from coop_ros.topics import REFERENCE_QOS
from coop_model.cooperative import JOINT_NAMES
from helpers.ros_probe import arrays, probe_factory

PERIOD_NS = 1_000_000
Q0 = [1.5707963267948966, -1.5707963267948966, 0.0, 1.5707963267948966, 1.5707963267948966, 0.0]


def reference(q, qd=None, qdd=None) -> JointTrajectory:
    """A reference of len(q) points 1 ms apart."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    qd = np.zeros_like(q) if qd is None else np.atleast_2d(qd)
    qdd = np.zeros_like(q) if qdd is None else np.atleast_2d(qdd)
    msg = JointTrajectory(joint_names=list(JOINT_NAMES))
    for k in range(len(q)):
        point = JointTrajectoryPoint(positions=q[k].tolist(), velocities=qd[k].tolist(),
                                     accelerations=qdd[k].tolist())
        point.time_from_start.sec, point.time_from_start.nanosec = divmod(k * PERIOD_NS, 1_000_000_000)
        msg.points.append(point)
    return msg


@pytest.fixture(scope="module")
def case_study_reference(params):
    return trajectory_to_msg(plan_case_study(params, 2.0), params.control_period)


@pytest.fixture
def controller(context, case_study_reference):
    node = ControllerNode(context=context)
    node._on_reference(case_study_reference)
    assert node.has_reference
    yield node
    node.destroy_node()


def test_the_ik_case_study_reference_is_accepted(controller, case_study_reference):
    assert controller.rejected_references == 0
    np.testing.assert_array_equal(controller.core.reference.q, [p.positions for p in case_study_reference.points])


def test_reference_with_every_joint_at_1e6_rad_is_refused_and_the_previous_one_kept(controller):
    """The reported repro."""
    kept = controller.core.reference
    controller._on_reference(reference(np.full((3, 6), 1e6)))
    assert controller.core.reference is kept
    assert controller.rejected_references == 1
    assert "arm1_joint1" in controller.last_rejection and "1e+06 rad" in controller.last_rejection
    assert f"±{MAX_REFERENCE_POSITION:.6g} rad" in controller.last_rejection


BEYOND = [("position", 5, MAX_REFERENCE_POSITION + 1e-9, "arm2_joint3", "rad"),
          ("position", 0, -MAX_REFERENCE_POSITION - 1e-9, "arm1_joint1", "rad"),
          ("velocity", 2, MAX_REFERENCE_VELOCITY * 1.001, "arm1_joint3", "rad/s"),
          ("velocity", 4, -MAX_REFERENCE_VELOCITY * 1.001, "arm2_joint2", "rad/s"),
          ("acceleration", 1, MAX_REFERENCE_ACCELERATION * 1.001, "arm1_joint2", "rad/s^2"),
          ("acceleration", 3, -MAX_REFERENCE_ACCELERATION * 1.001, "arm2_joint1", "rad/s^2")]


def _with(field: str, joint: int, value: float, point: int = 1) -> JointTrajectory:
    arrays_ = {"position": np.tile(Q0, (3, 1)), "velocity": np.zeros((3, 6)),
               "acceleration": np.zeros((3, 6))}
    arrays_[field][point, joint] = value
    return reference(arrays_["position"], arrays_["velocity"], arrays_["acceleration"])


@pytest.mark.parametrize("field, joint, value, name, unit", BEYOND,
                         ids=[f"{f}-{n}-{'neg' if v < 0 else 'pos'}" for f, _, v, n, _ in BEYOND])
def test_reference_beyond_a_bound_is_refused_naming_point_joint_and_bound(controller, field, joint, value,
                                                                          name, unit):
    kept = controller.core.reference
    controller._on_reference(_with(field, joint, value))
    assert controller.core.reference is kept
    assert controller.rejected_references == 1
    reason = controller.last_rejection
    article = "an" if field[0] in "aeiou" else "a"
    assert reason.startswith(f"joint_reference: joint_reference point 1 asks {name} for {article} {field} of ")
    assert reason.endswith(f" {unit}") and "beyond the bound of ±" in reason


@pytest.mark.parametrize("field, joint, value", [
    ("position", 0, MAX_REFERENCE_POSITION), ("position", 5, -MAX_REFERENCE_POSITION),
    ("velocity", 1, MAX_REFERENCE_VELOCITY), ("acceleration", 2, -MAX_REFERENCE_ACCELERATION)])
def test_reference_at_a_bound_is_accepted(controller, field, joint, value):
    controller._on_reference(_with(field, joint, value))
    assert controller.rejected_references == 0
    assert controller.core.reference.sample(PERIOD_NS).q.shape == (6,)


def test_bounds_are_one_turn_100_rad_s_and_1e4_rad_s2():
    assert MAX_REFERENCE_POSITION == 2.0 * math.pi
    assert (MAX_REFERENCE_VELOCITY, MAX_REFERENCE_ACCELERATION) == (100.0, 1e4)


# -- through the graph ----------------------------------------------------------------

class _Saboteur:
    """An extra node factory: a second ``joint_reference`` publisher, QoS as the IK's.
    (It publishes once the controller holds the IK's reference: the controller keeps
    one reference sample, so two arriving together would leave only the newer.)"""

    def __call__(self, context):
        from rclpy.node import Node
        self.node = Node("reference_saboteur", context=context)
        self.publisher = self.node.create_publisher(JointTrajectory, "joint_reference", REFERENCE_QOS)
        return self.node


def test_absurd_reference_on_the_graph_is_refused_and_the_run_is_the_ros_free_one(params):
    saboteur, probes = _Saboteur(), []
    with InProcessGraph(law="joint_space", duration=0.1, extra_nodes=[saboteur, probe_factory(probes)]) as g:
        controller = g.controller_node
        g.spin_until(lambda: controller.has_reference and saboteur.publisher.get_subscription_count() >= 1,
                     30.0, "the IK's reference")
        saboteur.publisher.publish(reference(np.full((3, 6), 1e6)))
        g.spin_until(lambda: controller.rejected_references == 1, 30.0, "the absurd reference")
        g.run(timeout=120.0)
        assert not g.sim_node.diverged
        assert controller.rejected_references == 1
    run = run_case_study(params, "joint_space", duration=0.1)
    np.testing.assert_allclose(arrays(probes[0].effort_commands, "effort"), run.tau, rtol=0, atol=1e-9)
