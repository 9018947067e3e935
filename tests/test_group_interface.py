"""ros2_control's group command interface (issue 13): the controller also publishes each
command as std_msgs/Float64MultiArray on ``group_command_topic`` in the order of
``joints`` (a JointGroupEffortController's ``/<controller_name>/commands``); a
real-time simulator with ``command_interface:=group`` takes that instead of
``effort_commands``.  The controller takes ``joint_states`` in any joint order, as
ros2_control's joint_state_broadcaster may publish them."""
from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from coop_bringup.graph import InProcessGraph
from coop_control.controller_node import ControllerNode
from coop_model import cdr, schema
from coop_model.cooperative import JOINT_NAMES
from coop_model.group_interface import GroupOrder
from coop_model.parameters import ParameterError
from coop_sim.command_gate import CommandRejected, GroupCommandGate
from coop_sim.config import SimConfig

TOPIC = "/effort_controller/commands"
#: a ros2_control-style order: arm 2 first, joints reversed within each arm
JOINTS = ["arm2_joint3", "arm2_joint2", "arm2_joint1", "arm1_joint3", "arm1_joint2", "arm1_joint1"]


def group_message(values, with_layout: bool = False) -> bytes:
    msg = Float64MultiArray()
    msg.data = [float(v) for v in values]
    if with_layout:
        msg.layout.dim = [MultiArrayDimension(label="joints", size=len(values), stride=len(values))]
        msg.layout.data_offset = 3
    return serialize_message(msg)


def test_group_order_maps_each_joint_by_name_both_ways():
    order = GroupOrder(JOINTS)
    torque = np.arange(6.0) + 1.0                       # torque of JOINT_NAMES[i] is i + 1
    group = order.to_group(torque)
    assert group == [float(JOINT_NAMES.index(name) + 1) for name in JOINTS]
    assert np.array_equal(order.from_group(np.array(group)), torque)


@pytest.mark.parametrize("joints", [JOINT_NAMES[:5], list(JOINT_NAMES[:5]) * 2 + ["x"],
                                    list(JOINT_NAMES[:5]) + ["arm1_joint1"]])
def test_group_order_refuses_anything_but_each_joint_once(joints):
    with pytest.raises(ValueError, match="each of arm1_joint1"):
        GroupOrder(joints)


@pytest.mark.parametrize("with_layout", [False, True])
def test_float64_multi_array_decoder_agrees_with_rclpy_serialization(with_layout):
    values = [0.5, -2.25, 1e300, -0.0, 3.0, 7.125]
    assert cdr.float64_multi_array(group_message(values, with_layout)).tolist() == values


def test_group_gate_takes_the_newest_valid_command_and_counts_the_rest():
    gate = GroupCommandGate(GroupOrder(JOINTS))
    good = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    torque = gate.newest_valid([group_message(good), group_message([1.0] * 5),
                                group_message([math.nan] * 6), b"\x00\x01\x00\x00\xff"])
    assert np.array_equal(torque, GroupOrder(JOINTS).from_group(np.array(good)))
    assert dict(gate.rejected) == {"size": 1, "non_finite": 1, "malformed": 1}
    assert isinstance(gate.last_rejection(), CommandRejected)
    assert str(gate.last_rejection()).startswith("malformed: ")
    assert gate.newest_valid([group_message([math.inf] * 6)]) is None


def _sim_values(**own):
    values = {**schema.defaults("/**"), **schema.defaults("coop_sim")}
    values.update(own)
    return values


def test_the_group_interface_needs_real_time_and_a_topic():
    with pytest.raises(ParameterError, match="needs mode real_time"):
        SimConfig.from_parameters(_sim_values(command_interface="group", group_command_topic=TOPIC))
    with pytest.raises(ParameterError, match="needs 'group_command_topic'"):
        SimConfig.from_parameters(_sim_values(command_interface="group", mode="real_time"))
    with pytest.raises(ParameterError, match="must be one of joint_state, group"):
        SimConfig.from_parameters(_sim_values(command_interface="float64"))
    with pytest.raises(ParameterError, match="'joints'.*each of arm1_joint1"):
        SimConfig.from_parameters(_sim_values(joints=JOINTS[:5]))


def test_a_bad_group_topic_name_stops_the_controller_with_one_line(context):
    from rclpy.parameter import Parameter
    with pytest.raises(ParameterError, match="'group_command_topic'.* must be a ROS topic name"):
        ControllerNode(context=context, parameter_overrides=[
            Parameter("group_command_topic", value="effort controller")])


def test_the_controller_takes_joint_states_in_any_joint_order(context):
    from rclpy.parameter import Parameter
    from test_faults_bad_messages import Q0, reference, state
    nodes = [ControllerNode(context=context, parameter_overrides=[
        Parameter("soft_start_threshold", value=10.0)]) for _ in range(2)]
    try:
        q = np.array(Q0) + 0.01 * np.arange(6)
        commands = []
        for node, names in zip(nodes, (JOINT_NAMES, tuple(JOINTS))):
            node._on_reference(reference(np.tile(Q0, (3, 1))))
            sent = []
            node._pub_effort.publish = sent.append
            index = [JOINT_NAMES.index(name) for name in names]
            node._on_state(state(q[index], names=names))
            assert node.rejected_states == 0 and node.commands == 1
            commands.append(cdr.joint_state(sent[0])[4])
        assert np.array_equal(commands[0], commands[1])
    finally:
        for node in nodes:
            node.destroy_node()


@pytest.fixture(scope="module")
def group_run():
    """A real-time simulator on the group interface, driven by the controller; a probe
    records both of the controller's outputs."""
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    seen: dict[str, list] = {"group": [], "effort": [], "order": []}

    def probe(context):
        node = Node("group_probe", context=context)
        node.create_subscription(Float64MultiArray, TOPIC, lambda m: (
            seen["group"].append(list(m.data)), seen["order"].append("group")), 1000)
        node.create_subscription(JointState, "effort_commands", lambda m: (
            seen["effort"].append(list(m.effort)), seen["order"].append("effort")), 1000)
        return node

    shared = {"group_command_topic": TOPIC, "joints": JOINTS}
    with InProcessGraph(law="object_space", duration=1.5, extra_nodes=[probe],
                        sim={"mode": "real_time", "use_sim_time": False, "command_interface": "group",
                             **shared},
                        ik={"use_sim_time": False},
                        controller={"mode": "real_time", "use_sim_time": False, **shared}) as graph:
        graph.run(timeout=120.0)
        yield graph, seen


def test_a_real_time_simulator_on_the_group_interface_carries_the_object_to_its_reference(group_run):
    graph, _ = group_run
    sim = graph.sim_node
    assert sim.finished and not sim.diverged and sum(sim.rejected_commands.values()) == 0
    x, y, phi = sim.simulator.state.object_pose
    assert math.dist((x, y), (0.3, 0.3)) < 5e-3 and abs(phi - math.pi / 4) < 2e-2
    # the commands it applied are the controller's: few ticks without a new one
    assert sim.missed_commands < 0.2 * 1500


def test_each_group_command_is_the_effort_command_in_the_joints_order(group_run):
    _, seen = group_run
    order = GroupOrder(JOINTS)
    pairs = min(len(seen["group"]), len(seen["effort"]))
    assert pairs > 500
    for group, effort in zip(seen["group"][:pairs], seen["effort"][:pairs]):
        assert group == order.to_group(np.array(effort))
