"""Off the happy path, item 3: every refusal is counted on the diagnostics of the
node that refused it, with the newest reason, and turns its level to WARN.

- controller (status ``coop_controller``): ``rejected_references``,
  ``rejected_states``, ``rejected_parameters``, ``last_rejection``; published at once
  on a refused reference or parameter change, at most once a second on refused states;
- IK (status ``coop_ik``, new: it published no diagnostics before): one message per
  change (reference published, goal refused, parameter change refused) with
  ``references_published``, ``rejected_goals``, ``rejected_parameters``,
  ``last_rejection``;
- simulator (status ``coop_sim``): ``rejected_parameters`` and ``last_rejection``
  (commands too) beside its per-reason command counts, ``diverged`` always present.

Parameter refusals are those of the nodes' own validation and rclpy's own (read-only,
type, range), all counted by ``coop_ros.parameters.guard_parameter_updates``."""
from __future__ import annotations

import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rclpy.parameter import Parameter

from coop_control.controller_node import ControllerNode
from coop_ik.ik_node import IkNode
from coop_model import cdr
from coop_model.cooperative import JOINT_NAMES
from coop_ros.runtime import make_executor
from coop_sim.sim_node import SimNode
from helpers.ros_probe import RELIABLE, effort_command
from sensor_msgs.msg import JointState
from test_faults_absurd_references import reference
from test_faults_helpers import StatusProbe

OK, WARN = DiagnosticStatus.OK, DiagnosticStatus.WARN
REFUSAL_KEYS = {"coop_controller": {"rejected_references", "rejected_states", "rejected_parameters",
                                    "last_rejection"},
                "coop_ik": {"rejected_goals", "rejected_parameters", "last_rejection",
                            "references_published"},
                "coop_sim": {"rejected_parameters", "last_rejection", "diverged"}}


class Rig:
    """Nodes under test, a status probe and an events executor in the module context."""

    def __init__(self, context) -> None:
        self.context = context
        self.executor = make_executor(context)
        self.probe = StatusProbe(context)
        self.nodes = [self.probe]
        self.executor.add_node(self.probe)

    def add(self, cls, **overrides):
        node = cls(context=self.context,
                   parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
        self.nodes.append(node)
        self.executor.add_node(node)
        self.spin_until(lambda: self.probe.subscription.get_publisher_count() >= len(self.nodes) - 1,
                        "diagnostics discovery")
        return node

    def spin_until(self, done, what: str, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while not done():
            assert time.monotonic() < deadline, f"{what}: not done after {timeout} s"
            self.executor.spin_once(timeout_sec=0.01)

    def statuses(self, name: str) -> list:
        return self.probe.statuses.get(name, [])

    def next_status(self, name: str, before: int):
        """The first status of ``name`` after the first ``before`` ones."""
        self.spin_until(lambda: len(self.statuses(name)) > before, f"{name} diagnostics")
        return self.statuses(name)[before]

    def status_where(self, name: str, key: str, value: str):
        """The first status of ``name`` whose ``key`` is ``value`` (a node's start-up
        message may or may not reach a probe that matched it meanwhile)."""
        def found() -> list:
            return [status for status in self.statuses(name) if status[2].get(key) == value]
        self.spin_until(found, f"{name} diagnostics with {key} = {value}")
        return found()[0]

    def close(self) -> None:
        for node in self.nodes:
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown()


@pytest.fixture
def rig(context):
    made = Rig(context)
    yield made
    made.close()


# -- controller -----------------------------------------------------------------------

def test_controller_counts_a_refused_reference_and_reports_it_at_once_at_warn(rig):
    controller = rig.add(ControllerNode)
    controller._on_reference(reference(np.full((2, 6), 1e6)))
    level, message, values = rig.next_status("coop_controller", 0)
    assert REFUSAL_KEYS["coop_controller"] <= values.keys()
    assert level == WARN and "1 inputs refused" in message
    assert (values["rejected_references"], values["rejected_states"], values["rejected_parameters"]) == \
        ("1", "0", "0")
    assert values["last_rejection"].startswith("joint_reference: joint_reference point 0 asks arm1_joint1")
    assert values["reference"] == "waiting"


def test_controller_counts_a_refused_parameter_change_and_reports_it(rig):
    controller = rig.add(ControllerNode)
    result = controller.set_parameters([Parameter("gains.kd", value=[1.0] * 5)])[0]
    assert not result.successful
    level, _, values = rig.next_status("coop_controller", 0)
    assert level == WARN and values["rejected_parameters"] == "1"
    assert values["last_rejection"] == f"parameter change: {result.reason}"
    assert "'gains.kd'" in values["last_rejection"]


@pytest.mark.parametrize("name, value, reason", [
    ("mode", "real_time", "is read-only"),
    ("soft_start_time", "text", "must be of type DOUBLE, got STRING"),
    ("soft_start_time", 1e6, "must lie in [0.001, 60]"),
], ids=["read_only", "wrong_type", "out_of_range"])
def test_controller_counts_the_refusals_rclpy_makes_from_the_descriptor(rig, name, value, reason):
    controller = rig.add(ControllerNode)
    result = controller.set_parameters([Parameter(name, value=value)])[0]
    assert not result.successful
    level, _, values = rig.next_status("coop_controller", 0)
    assert level == WARN and values["rejected_parameters"] == "1"
    assert reason in values["last_rejection"] and f"'{name}'" in values["last_rejection"]


def test_controller_counts_refused_states_and_reports_the_first_at_once(rig):
    controller = rig.add(ControllerNode)
    codec = cdr.JointStateCodec(tuple(f"joint{i}" for i in range(6)))
    for k in range(3):
        controller._on_state(codec.encode(k * 1_000_000, np.zeros(6), np.zeros(6), np.zeros(6)))
    level, _, values = rig.next_status("coop_controller", 0)
    assert level == WARN and values["rejected_states"] == "1"     # the first, at once
    assert controller.rejected_states == 3 and controller.commands == 0
    assert values["last_rejection"].startswith("state: joint_states must name each of arm1_joint1, ")


def test_controller_last_rejection_is_the_newest_of_any_kind(rig):
    controller = rig.add(ControllerNode)
    controller._on_state(b"junk")
    controller._on_reference(reference(np.full((2, 6), 1e6)))
    assert controller.last_rejection.startswith("joint_reference: ")
    controller.set_parameters([Parameter("control_law", value="no_such_law")])
    assert controller.last_rejection.startswith("parameter change: parameter 'control_law'")
    controller._on_state(b"junk")
    assert controller.last_rejection.startswith("state: joint_states is not a decodable")
    rig.spin_until(lambda: any(v["rejected_parameters"] == "1" for _, _, v in rig.statuses("coop_controller")),
                   "the parameter refusal's report")
    _, _, values = rig.statuses("coop_controller")[-1]   # published with the refusal, before the last state
    assert (values["rejected_references"], values["rejected_states"], values["rejected_parameters"]) == \
        ("1", "1", "1")
    assert (controller.rejected_references, controller.rejected_states) == (1, 2)


# -- IK --------------------------------------------------------------------------------

def _goal(x: float, y: float, yaw: float = 0.0) -> PoseStamped:
    goal = PoseStamped()
    goal.pose.position.x, goal.pose.position.y = x, y
    goal.pose.orientation.z, goal.pose.orientation.w = np.sin(0.5 * yaw), np.cos(0.5 * yaw)
    return goal


def test_ik_publishes_diagnostics_when_it_publishes_a_reference(rig):
    ik = rig.add(IkNode, use_sim_time=True)
    ik._on_goal(_goal(0.35, 0.35, 0.5))
    level, message, values = rig.status_where("coop_ik", "references_published", "2")
    assert REFUSAL_KEYS["coop_ik"] <= values.keys()
    assert level == OK and message.startswith("reference to 0.350000 0.350000 0.500000")
    assert values["references_published"] == "2"           # the start-up plan, then this one
    assert (values["rejected_goals"], values["rejected_parameters"], values["last_rejection"]) == \
        ("0", "0", "none")
    assert int(values["reference_samples"]) == len(ik.plan)


def test_ik_counts_a_refused_goal_and_reports_it_at_warn(rig):
    ik = rig.add(IkNode, use_sim_time=True)
    ik._on_goal(_goal(3.0, 3.0))
    level, message, values = rig.status_where("coop_ik", "rejected_goals", "1")
    assert level == WARN and "1 inputs refused" in message
    assert values["rejected_goals"] == "1" and values["references_published"] == "1"
    assert values["last_rejection"].startswith("goal: arm 1: the object pose")
    assert "out of reach" in values["last_rejection"]


def test_ik_counts_a_refused_parameter_change_and_reports_it(rig):
    ik = rig.add(IkNode, use_sim_time=True)
    result = ik.set_parameters([Parameter("k_clik", value=5000.0)])[0]
    assert not result.successful and "'k_clik'" in result.reason
    level, _, values = rig.status_where("coop_ik", "rejected_parameters", "1")
    assert level == WARN and values["rejected_parameters"] == "1"
    assert values["last_rejection"] == f"parameter change: {result.reason}"


def test_ik_publishes_one_diagnostics_message_per_change(rig):
    ik = rig.add(IkNode, use_sim_time=True)
    for goal in (_goal(0.35, 0.35), _goal(3.0, 3.0), _goal(0.3, 0.3, 0.7)):
        ik._on_goal(goal)
    rig.status_where("coop_ik", "references_published", "3")
    seen = [(v["references_published"], v["rejected_goals"]) for _, _, v in rig.statuses("coop_ik")]
    assert seen[-3:] == [("2", "0"), ("2", "1"), ("3", "1")]
    assert seen[:-3] in ([], [("1", "0")])     # the start-up message, if it reached the probe


# -- simulator ---------------------------------------------------------------------------

def test_sim_counts_a_refused_parameter_change_and_reports_it_at_warn(rig):
    sim = rig.add(SimNode, autostart=False)
    result = sim.set_parameters([Parameter("brake_damping", value=[25.0] * 5)])[0]
    assert not result.successful
    level, message, values = rig.next_status("coop_sim", 0)
    assert REFUSAL_KEYS["coop_sim"] <= values.keys()
    assert level == WARN and message == "refused parameter changes"
    assert values["rejected_parameters"] == "1" and values["diverged"] == "false"
    assert values["last_rejection"] == f"parameter change: {result.reason}"
    assert "'brake_damping'" in values["last_rejection"]


def test_sim_reports_the_newest_rejected_command_as_last_rejection(rig):
    sim = rig.add(SimNode, autostart=False, duration=0.002, command_timeout=30.0,
                  wait_for_controller=False)
    publisher = rig.probe.create_publisher(JointState, "effort_commands", RELIABLE)
    rig.spin_until(lambda: publisher.get_subscription_count() >= 1, "effort_commands discovery")
    sim.start()
    publisher.publish(effort_command(tuple(reversed(JOINT_NAMES)), np.zeros(6), 0))
    rig.spin_until(lambda: sim.rejected_commands["joint_names"] == 1, "the rejected command")
    assert sim.set_parameters([Parameter("command_timeout", value=0.001)])[0].successful
    level, _, values = rig.status_where("coop_sim", "finished", "true")
    assert values["rejected_joint_names"] == "1"
    assert values["last_rejection"].startswith("joint_names: expected ['arm1_joint1', ")
    assert level == DiagnosticStatus.ERROR and values["fallback"] == "brake"  # braking outranks WARN
