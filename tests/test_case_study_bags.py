"""The case study recorded through the ROS graph: the bag read back by an independent
reader, analysed like the in-memory run, and replayed into a fresh controller."""
import time

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from coop_bag.analysis import analyze, metrics_from_series, nominal_model, object_error
from coop_bag.reader import open_bag
from coop_bag.series import series_from_bag
from coop_bringup.case_study import RunOptions, run_in_process
from coop_bringup.closed_loop import run_case_study, run_series
from coop_model import CaseStudyParameters
from coop_bringup.config import parameter_file as default_parameter_file

LAW = "object_space"
DURATION = 1.0
STEPS = 1000
PER_STEP_TOPICS = ("/joint_states", "/effort_commands", "/object/pose", "/object/twist",
                   "/arm1/tip_wrench", "/arm2/tip_wrench", "/object/internal_wrench", "/clock",
                   "/controller/object_space_error")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    bag = tmp_path_factory.mktemp("bags") / LAW
    started = time.time_ns()
    summary = run_in_process(RunOptions(LAW, DURATION, None, None, None, None, bag))
    summary["wall_ns"] = (started, time.time_ns())
    return bag, summary


def _times(bag) -> dict[str, list[tuple[int, int, int]]]:
    """(log time, publish time, header stamp or clock) per per-step topic, read with the
    mcap library's own reader and rosbags' deserializer."""
    from mcap.reader import make_reader
    typestore = get_typestore(Stores.ROS2_JAZZY)
    found: dict[str, list[tuple[int, int, int]]] = {}
    with open(next(bag.glob("*.mcap")), "rb") as handle:
        for schema, channel, message in make_reader(handle).iter_messages(topics=list(PER_STEP_TOPICS)):
            msg = typestore.deserialize_cdr(message.data, schema.name)
            stamp = msg.clock if channel.topic == "/clock" else msg.header.stamp
            found.setdefault(channel.topic, []).append(
                (message.log_time, message.publish_time, stamp.sec * 10**9 + stamp.nanosec))
    return found


def test_a_state_is_logged_at_its_own_stamp_on_the_simulated_clock(recorded):
    """Lock-step, use_sim_time: a message is logged at the first /clock tick received
    at or after it.  joint_states k goes out before /clock k: logged at t_k.  The
    controller's answer to state k comes after /clock k: at t_{k+1} (t_k for the last
    one).  The simulator's optional topics of step k leave its worker thread after
    /clock k, within a few periods."""
    times = _times(recorded[0])
    for topic in ("/joint_states", "/clock"):
        assert [log for log, _, _ in times[topic]] == [stamp for _, _, stamp in times[topic]], topic
    for topic in ("/effort_commands", "/controller/object_space_error"):
        assert all(stamp <= log <= stamp + 1_000_000 for log, _, stamp in times[topic]), topic
    for topic in ("/object/pose", "/object/twist", "/arm1/tip_wrench", "/arm2/tip_wrench",
                  "/object/internal_wrench"):
        assert all(stamp <= log <= stamp + 50_000_000 for log, _, stamp in times[topic]), topic


def test_the_publish_time_is_the_publishers_wall_clock_send_time(recorded):
    times, (start, end) = _times(recorded[0]), recorded[1]["wall_ns"]
    for topic, entries in times.items():
        published = [publish for _, publish, _ in entries]
        assert start <= published[0] and published[-1] <= end, topic
        assert published == sorted(published), topic


@pytest.fixture(scope="module")
def in_memory():
    return run_case_study(CaseStudyParameters.from_file(default_parameter_file()), LAW,
                          duration=DURATION)


def test_the_recorded_run_answered_every_state(recorded):
    _, summary = recorded
    assert summary["missed_commands"] == 0 and summary["rejected_commands"] == 0


def test_every_message_of_the_recorded_run_decodes_with_rosbags(recorded):
    bag, _ = recorded
    counts = {}
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        assert all(c.msgtype.count("/msg/") == 1 for c in reader.connections)
        for connection, _, raw in reader.messages():
            reader.deserialize(raw, connection.msgtype)
            counts[connection.topic] = counts.get(connection.topic, 0) + 1
    assert counts["/joint_reference"] == 1


def test_nothing_published_at_1khz_is_dropped(recorded):
    bag, summary = recorded
    counts = open_bag(bag).message_counts()
    for topic in PER_STEP_TOPICS:
        assert counts[topic] == STEPS + 1, topic
    assert summary["recorded"] == counts


def test_analysis_of_the_bag_equals_the_in_memory_run_to_1e_9(recorded, in_memory):
    bag, _ = recorded
    model = nominal_model()
    from_bag = series_from_bag(bag)
    from_memory = run_series(in_memory, LAW)
    np.testing.assert_allclose(from_bag.pose_time, from_memory.pose_time, rtol=0, atol=1e-9)
    np.testing.assert_allclose(object_error(from_bag, model), object_error(from_memory, model),
                               rtol=0, atol=1e-9)
    np.testing.assert_allclose(from_bag.arm2_force, from_memory.arm2_force, rtol=0, atol=1e-9)
    np.testing.assert_allclose(from_bag.internal_wrench, from_memory.internal_wrench, rtol=0, atol=1e-9)
    a, b = metrics_from_series(from_bag, model), metrics_from_series(from_memory, model)
    for key in ("object_error", "internal_wrench", "arm2_tip_force"):
        np.testing.assert_allclose(a["steady_state"][key], b["steady_state"][key], rtol=0, atol=1e-9)
    assert a["peak"]["arm2_tip_force_norm"] == pytest.approx(b["peak"]["arm2_tip_force_norm"], abs=1e-9)
    assert a["samples"] == b["samples"] == STEPS + 1


def test_analyze_writes_metrics_report_and_the_papers_figures(recorded, tmp_path):
    bag, _ = recorded
    document = analyze([bag], tmp_path)
    assert set(document["laws"]) == {LAW}
    for name in ("metrics.json", "report.md", "fig1_joint_reference.png", "fig3_object_space.png"):
        assert (tmp_path / name).stat().st_size > 0, name


def test_replay_into_a_fresh_controller_reproduces_the_recorded_commands_exactly(recorded):
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from coop_bag.player import Player
    from coop_bringup.graph import parameters
    from coop_control.controller_node import ControllerNode
    from coop_ros.runtime import make_executor

    bag, _ = recorded
    context = Context()
    rclpy.init(context=context)
    executor = make_executor(context)
    controller = ControllerNode(context=context, parameter_overrides=parameters(
        {"control_law": LAW, "use_sim_time": True}))
    listener = Node("replay_listener", context=context)
    commands = []
    listener.create_subscription(JointState, "effort_commands",
                                 lambda m: commands.append(list(m.effort)), 5000)
    # lock-step: each state waits for the controller's answer (a timed replay on a loaded
    # machine can outrun the controller: 948 of 1001 once)
    player = Player(bag, rate=1.0, start_delay=1.0, lock_step=True, context=context)
    for node in (controller, listener, player):
        executor.add_node(node)
    try:
        deadline = time.monotonic() + 60
        while not (player.done and len(commands) >= STEPS + 1):
            assert time.monotonic() < deadline, f"{len(commands)} commands"
            executor.spin_once(timeout_sec=0.01)
    finally:
        for node in (controller, listener, player):
            executor.remove_node(node)
            node.destroy_node()
        rclpy.try_shutdown(context=context)
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        connections = [c for c in reader.connections if c.topic == "/effort_commands"]
        recorded_commands = [list(reader.deserialize(raw, c.msgtype).effort)
                             for c, _, raw in reader.messages(connections=connections)]
    assert commands == recorded_commands
