"""The Foxglove bridge (issue 16, items 1-3), for real: the lock-step graph runs in this
process with ``coop_foxglove`` and a client speaking the Foxglove WebSocket protocol
(``websockets``, tests/helpers/foxglove_client.py) connects as the Foxglove app does.

It checks the advertised channels and their schemas, decodes what it receives with
``rosbags`` (not with the project's decoders) and compares it with what the simulator
published (a probe node records the same topics); sets ``control_law`` through the
bridge (and sees a bad value refused with the controller's reason); calls the
emergency stop (and sees the arms brake).  The scene markers' geometry is checked
against forward kinematics written out here and the object pose at the same stamp.
The shipped layout references only topics and fields the graph has.  With ``max_rate``
the 1 kHz topics arrive at most that often, each the newest message, intact and on the
simulated clock, while ``/diagnostics`` still arrives whole.  And the
``foxglove_bridge`` executable starts, serves, refuses a non-loopback host unless
asked, and stops cleanly."""
from __future__ import annotations

import math
import signal
import socket
import subprocess
import sys
import statistics
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.context import Context
from rclpy.parameter import Parameter
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from coop_bag.schemas import full_message_definition
from coop_bag.topics import GRAPH_TOPICS
from coop_bringup.graph import InProcessGraph
from coop_foxglove.bridge import BridgeError, FoxgloveBridge, node_factory
from coop_foxglove.config import BridgeConfig
from coop_foxglove.layout import layout_file, load_layout
from coop_model import schema
from coop_model.parameters import ParameterError
from coop_ros import topics
from helpers.foxglove_client import FoxgloveClient
from helpers.ros_probe import RELIABLE, Probe, stamp_ns

VENV_BIN = Path(sys.executable).parent
DURATION = 0.5
STOP_AT = 0.1
TRUE_RADIUS = schema.lookup("coop_sim", "true_radius").default
FORCE_SCALE = 0.01          # scene/markers: metres of arrow per newton (docs/architecture.md)
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


class SceneProbe(Probe):
    """Also records the object pose and both tip wrenches, by stamp."""

    def __init__(self, context) -> None:
        super().__init__(context, name="foxglove_test_probe")
        self.pose: dict[int, PoseStamped] = {}
        self.tips: list[dict[int, WrenchStamped]] = [{}, {}]
        self.create_subscription(PoseStamped, topics.OBJECT_POSE,
                                 lambda m: self.pose.__setitem__(stamp_ns(m.header.stamp), m), RELIABLE)
        for j, name in enumerate(topics.TIP_WRENCHES):
            self.create_subscription(WrenchStamped, name, lambda m, j=j: self.tips[j].__setitem__(
                stamp_ns(m.header.stamp), m), RELIABLE)


def decode(payload: bytes, type_name: str):
    return TYPESTORE.deserialize_cdr(payload, type_name)


def _reader_nodes(graph: InProcessGraph, topic: str) -> set[str]:
    """Nodes of the bridge subscribed to ``topic`` (its readers are ``coop_foxglove_*``)."""
    return {e.node_name for e in graph.sim_node.get_subscriptions_info_by_topic(topic)
            if e.node_name.startswith("coop_foxglove")}


def _settle(graph: InProcessGraph, seconds: float = 0.3) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        graph.executor.spin_once(timeout_sec=0.01)


@pytest.fixture(scope="module")
def session():
    """One lock-step run (joint_space, 0.5 s) watched through the bridge: the emergency
    stop is called at t >= 0.1 s, during the motion, then the law switched to
    object_space, both through the bridge; after the run two bad values are refused."""
    made: dict = {}

    def bridge(context):
        made["bridge"] = node_factory(port=0)(context)
        return made["bridge"]

    def probe(context):
        made["probe"] = SceneProbe(context)
        return made["probe"]

    graph = InProcessGraph(law="joint_space", duration=DURATION, extra_nodes=[bridge, probe],
                           sim={"diagnostics_period": 0.01})
    client = None
    out: dict = {"graph": graph, "probe": made["probe"], "bridge": made["bridge"]}
    try:
        client = FoxgloveClient(made["bridge"].url)
        out["client"] = client
        sim = graph.sim_node
        services = {"/coop_sim/emergency_stop", "/coop_sim/start", "/coop_sim/release"}
        graph.spin_until(lambda: graph.discovered() and services <= set(client.received.services),
                         30.0, "discovery and the simulator's services through the bridge")
        out["readers_before"] = _reader_nodes(graph, "/joint_states")
        wanted = {"/joint_states", "/scene/markers", "/diagnostics"}
        ids = client.subscribe(sorted(wanted))
        out["ids"] = ids
        # the server reports each channel's subscription from its own thread, one by one
        graph.spin_until(lambda: made["bridge"].subscribed_topics() >= wanted, 10.0,
                         "the client's three subscriptions")
        graph.spin_until(lambda: _reader_nodes(graph, "/joint_states"), 10.0, "the bridge's subscription")
        out["readers_during"] = _reader_nodes(graph, "/joint_states")
        out["subscribed_topics"] = made["bridge"].subscribed_topics()
        client.get_parameters([], "all")
        graph.spin_until(lambda: client.parameter_reply("all"), 10.0, "the controller's parameters")
        _settle(graph)          # DDS matches the bridge's readers before the first state
        sim.start()

        graph.spin_until(lambda: sim.simulator.t >= STOP_AT, 60.0, "to the stop")
        out["stop_requested"] = sim.simulator.t
        call = client.call_service("/coop_sim/emergency_stop", b"\x00\x01\x00\x00")   # an empty CDR request
        graph.spin_until(lambda: call in client.received.responses or call in client.received.failures,
                         10.0, "the emergency stop's answer")
        out["stop_call"] = call
        out["stop_answered"] = sim.simulator.t

        client.subscribe_parameters(["/coop_controller.control_law"])
        out["switch_requested"] = sim.simulator.t
        client.set_parameters([{"name": "/coop_controller.control_law", "value": "object_space"}], "switch")
        graph.spin_until(lambda: client.parameter_reply("switch"), 10.0, "the switch's answer")
        out["switch_answered"] = sim.simulator.t

        graph.spin_until(lambda: sim.finished, 60.0, "the end of the run")
        _settle(graph)
        # after the run (the nodes still answer): JSON integers for a double array, then
        # changes the controller refuses
        client.set_parameters([{"name": "/coop_controller.gains.k_object", "value": [5000, 5000, 5000]}],
                              "integers")
        graph.spin_until(lambda: client.parameter_reply("integers"), 10.0, "the gain's answer")
        client.set_parameters([{"name": "/coop_controller.control_law", "value": "no_such_law"}], "bad_law")
        graph.spin_until(lambda: client.parameter_reply("bad_law"), 10.0, "the refusal's answer")
        client.set_parameters([{"name": "/coop_controller.gains.kp", "value": [-1.0] * 6,
                                "type": "float64_array"}], "bad_gain")
        graph.spin_until(lambda: client.parameter_reply("bad_gain"), 10.0, "the refusal's answer")
        client.set_parameters([{"name": "/coop_sim.duration", "value": 9.0}], "not_served")
        graph.spin_until(lambda: client.parameter_reply("not_served"), 10.0, "the refusal's answer")
        _settle(graph, 0.1)
        client.unsubscribe(list(ids.values()))
        graph.spin_until(lambda: not _reader_nodes(graph, "/joint_states"), 10.0, "the unsubscription")
        out["readers_after"] = _reader_nodes(graph, "/joint_states")
        yield out
    finally:
        if client is not None:
            client.close()
        graph.close()


# ---------------------------------------------------------------------- channels
def test_the_server_speaks_the_sdk_protocol_with_parameters_services_and_time(session):
    info = session["client"].received.server_info
    assert session["client"].subprotocol == "foxglove.sdk.v1"
    assert {"parameters", "services", "time"} <= set(info["capabilities"])
    assert info["supportedEncodings"] == ["cdr"]
    assert session["bridge"].url.startswith("ws://127.0.0.1:")


def test_every_graph_topic_is_advertised_with_its_full_ros2msg_definition(session):
    channels = {c["topic"]: c for c in session["client"].received.channels.values()}
    for topic in GRAPH_TOPICS:
        channel = channels[topic.name]
        assert (channel["encoding"], channel["schemaEncoding"]) == ("cdr", "ros2msg")
        assert channel["schemaName"] == topic.type_name
        # the text rosbag2 writes into MCAP, and every type in it is the Jazzy one
        assert channel["schema"] == full_message_definition(topic.type_name)
        parsed = get_types_from_msg(channel["schema"], topic.type_name)
        assert topic.type_name in parsed
        for name, definition in parsed.items():
            assert definition == TYPESTORE.fielddefs[name], (topic.name, name)
    print(f"\n{len(channels)} channels: {', '.join(sorted(channels))}")


def test_topics_on_the_graph_beyond_the_contract_are_advertised_too(session):
    channels = {c["topic"]: c for c in session["client"].received.channels.values()}
    assert channels["/rosout"]["schemaName"] == "rcl_interfaces/msg/Log"
    assert channels["/parameter_events"]["schemaName"] == "rcl_interfaces/msg/ParameterEvent"


def test_a_topic_is_subscribed_only_while_a_client_subscribes_to_it(session):
    assert session["readers_before"] == set()
    assert session["readers_during"] == {"coop_foxglove_joint_states"}
    assert session["subscribed_topics"] == {"/joint_states", "/scene/markers", "/diagnostics"}
    assert session["readers_after"] == set()


def test_the_simulators_services_are_advertised_with_their_ros2_schemas(session):
    service = session["client"].received.services["/coop_sim/emergency_stop"]
    assert service["type"] == "std_srvs/srv/Trigger"
    assert service["request"]["schemaName"] == "std_srvs/srv/Trigger_Request"
    assert service["response"]["schemaName"] == "std_srvs/srv/Trigger_Response"
    assert service["response"]["encoding"] == "cdr" and service["response"]["schemaEncoding"] == "ros2msg"
    assert "bool success" in service["response"]["schema"]


# ---------------------------------------------------------------------- payloads
def _relayed(session, topic: str, type_name: str) -> list:
    return [(m.log_time, decode(m.payload, type_name))
            for m in session["client"].messages(session["ids"][topic])]


def test_joint_states_arrive_as_the_cdr_the_simulator_published(session):
    published = {stamp_ns(m.header.stamp): m for m in session["probe"].joint_states}
    relayed = _relayed(session, "/joint_states", "sensor_msgs/msg/JointState")
    print(f"\n{len(relayed)} joint_states relayed of {len(published)} published")
    assert len(relayed) >= 0.99 * len(published) and len(published) > 400
    stamps = []
    for log_time, msg in relayed:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        original = published[stamp]
        assert list(msg.name) == list(original.name)
        for field in ("position", "velocity", "effort"):
            np.testing.assert_array_equal(getattr(msg, field), np.array(getattr(original, field)))
        assert log_time == stamp          # logged on the simulated clock (sim_time)
        stamps.append(stamp)
    assert stamps == sorted(stamps)


def test_the_server_time_is_the_simulated_time(session):
    times = session["client"].received.times
    assert times and times == sorted(times)
    assert times[-1] == round(DURATION * 1e9)


# ------------------------------------------------------------------- the scene
def _chain(base, lengths, q) -> np.ndarray:
    """Joint positions of a planar arm: base, then each joint's end, written out."""
    points, angle = [np.asarray(base, dtype=float)], 0.0
    for length, qi in zip(lengths, q):
        angle += qi
        points.append(points[-1] + length * np.array([math.cos(angle), math.sin(angle)]))
    return np.array(points)


def test_scene_markers_match_the_kinematics_and_the_object_pose_at_their_stamp(session):
    """Arms (link strips from each base through every joint to the grasp point), the
    disk (at the object pose, the true radius), the grasp points on its rim, and the
    tip-force arrows (from each grasp point, 0.01 m per N of that arm's tip force)."""
    probe = session["probe"]
    states = {stamp_ns(m.header.stamp): m for m in probe.joint_states}
    lengths = schema.lookup("/**", "arm.link_lengths").default
    bases = [schema.lookup("/**", "arm1_base").default, schema.lookup("/**", "arm2_base").default]
    relayed = _relayed(session, "/scene/markers", "visualization_msgs/msg/MarkerArray")
    assert len(relayed) >= DURATION / 0.033 - 2
    checked = 0
    for _, array in relayed:
        markers = {m.id: m for m in array.markers}
        assert sorted(markers) == [0, 1, 2, 3, 4]
        stamp = stamp_ns(markers[0].header.stamp)
        assert all(stamp_ns(m.header.stamp) == stamp and m.header.frame_id == "world" for m in array.markers)
        q = np.array(states[stamp].position)
        pose = probe.pose[stamp].pose
        centre = np.array([pose.position.x, pose.position.y])
        for j in (0, 1):
            strip = markers[j]
            assert strip.type == strip.LINE_STRIP
            expected = _chain(bases[j], lengths, q[3 * j:3 * j + 3])
            np.testing.assert_allclose([[p.x, p.y] for p in strip.points], expected, rtol=0, atol=1e-12)
            tip = expected[-1]
            assert abs(np.linalg.norm(tip - centre) - TRUE_RADIUS) < 1e-6      # grasp point on the rim
            arrow = markers[3 + j]
            assert arrow.type == arrow.ARROW
            force = probe.tips[j][stamp].wrench.force
            np.testing.assert_allclose([[p.x, p.y] for p in arrow.points],
                                       [tip, tip + FORCE_SCALE * np.array([force.x, force.y])],
                                       rtol=0, atol=1e-12)
        disk = markers[2]
        assert disk.type == disk.CYLINDER
        np.testing.assert_allclose([disk.pose.position.x, disk.pose.position.y], centre, rtol=0, atol=0)
        assert (disk.pose.orientation.z, disk.pose.orientation.w) == (pose.orientation.z, pose.orientation.w)
        assert disk.scale.x == disk.scale.y == pytest.approx(2 * TRUE_RADIUS, abs=1e-15)
        checked += 1
    print(f"\n{checked} scene/markers messages checked against the kinematics at their stamps")


# ---------------------------------------------------------------- parameters
def _values(reply: dict) -> dict:
    return {p["name"]: p.get("value") for p in reply["parameters"]}


def test_the_controllers_parameters_are_listed_with_their_values(session):
    values = _values(session["client"].parameter_reply("all"))
    expected = {f"/coop_controller.{p.name}" for p in schema.parameters_of("coop_controller")}
    assert expected <= set(values)
    assert values["/coop_controller.control_law"] == "joint_space"
    assert values["/coop_controller.gains.kp"] == schema.lookup("/**", "gains.kp").default
    kinds = {p["name"]: p.get("type") for p in session["client"].parameter_reply("all")["parameters"]}
    assert kinds["/coop_controller.gains.kp"] == "float64_array"
    assert kinds["/coop_controller.gains.squeeze"] == "float64"


def test_control_law_set_through_the_bridge_switches_the_controller(session):
    switched = _values(session["client"].parameter_reply("switch"))
    assert switched == {"/coop_controller.control_law": "object_space"}
    controller = session["graph"].controller_node
    assert controller.get_parameter("control_law").value == "object_space"
    assert controller.law_switches == 1
    last = session["probe"].last_diagnostics("coop_controller")
    assert last["control_law"] == "object_space" and last["law_switches"] == "1"
    # a client subscribed to the parameter hears of the change (the node's parameter event)
    updates = [m for m in session["client"].received.parameter_values if m.get("id") is None]
    assert {"name": "/coop_controller.control_law", "value": "object_space"} in [
        p for m in updates for p in m["parameters"]]
    print(f"\nswitch requested at t = {session['switch_requested']:.3f} s, "
          f"answered at {session['switch_answered']:.3f} s")


def test_json_integers_for_a_double_array_are_taken_as_doubles(session):
    reply = session["client"].parameter_reply("integers")["parameters"]
    assert reply == [{"name": "/coop_controller.gains.k_object", "type": "float64_array",
                      "value": [5000.0, 5000.0, 5000.0]}]
    assert list(session["graph"].controller_node.get_parameter("gains.k_object").value) == [5000.0] * 3


def test_a_bad_value_is_refused_with_the_controllers_reason(session):
    client = session["client"]
    assert _values(client.parameter_reply("bad_law")) == {"/coop_controller.control_law": "object_space"}
    assert _values(client.parameter_reply("bad_gain")) == {
        "/coop_controller.gains.kp": schema.lookup("/**", "gains.kp").default}
    errors = [s["message"] for s in client.received.statuses if s["level"] == 2]
    assert any("/coop_controller.control_law" in e and "no_such_law" in e and "joint_space" in e
               for e in errors), errors
    assert any("/coop_controller.gains.kp" in e and "positive" in e for e in errors), errors
    assert _values(client.parameter_reply("not_served")) == {}
    assert any("'/coop_sim.duration' is not served" in e for e in errors), errors
    print("\n" + "\n".join(errors))
    # the controller's own validation refused them: counted as for ros2 param set
    last = session["probe"].last_diagnostics("coop_controller")
    assert int(last["rejected_parameters"]) == 2
    assert session["graph"].controller_node.law_switches == 1


# -------------------------------------------------------------------- services
def decode_trigger(client: FoxgloveClient, name: str, payload: bytes):
    """A std_srvs/Trigger response decoded by rosbags from the schema the bridge advertised."""
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(client.received.services[name]["response"]["schema"],
                                      "std_srvs/msg/Trigger_Response"))
    return store.deserialize_cdr(payload, "std_srvs/msg/Trigger_Response")


def test_the_emergency_stop_called_through_the_bridge_brakes_the_arms(session):
    client, call = session["client"], session["stop_call"]
    assert call not in client.received.failures
    _, encoding, payload = client.received.responses[call]
    assert encoding == "cdr"
    response = decode_trigger(client, "/coop_sim/emergency_stop", payload)
    assert (response.success, response.message) == (True, "braking")

    relayed = _relayed(session, "/joint_states", "sensor_msgs/msg/JointState")
    t = np.array([log_time for log_time, _ in relayed]) * 1e-9
    qd = np.array([m.velocity for _, m in relayed])
    on = session["stop_answered"]
    assert on + 0.18 < 0.5, "the stop came too late: the motion (0.5 s) must still run after it"
    at_stop = np.abs(qd[(t >= session["stop_requested"] - 1e-6) & (t <= on + 1e-6)]).max()
    later = np.abs(qd[(t >= on + 0.15) & (t < on + 0.18)]).max()
    print(f"\nemergency stop requested at t = {session['stop_requested']:.3f} s, on by {on:.3f} s: "
          f"max |qd| {at_stop:.2f} rad/s then, {later:.4f} rad/s 0.15 s later (the reference still moves)")
    assert later < 0.05 * at_stop
    # braked: the applied torque is no longer the controller's command (before, it was)
    probe = session["probe"]
    commands = {stamp_ns(m.header.stamp): np.array(m.effort) for m in probe.effort_commands}
    states = probe.joint_states
    for k in range(len(states) - 1):
        applied, stamp = np.array(states[k + 1].effort), stamp_ns(states[k].header.stamp)
        if stamp < session["stop_requested"] * 1e9 - 1e3:
            np.testing.assert_array_equal(applied, np.clip(commands[stamp], -1000.0, 1000.0))
        elif stamp > (on + 0.002) * 1e9 and stamp in commands:
            assert np.abs(applied - commands[stamp]).max() > 1e-6, stamp
    diagnostics = [decode(m.payload, "diagnostic_msgs/msg/DiagnosticArray")
                   for m in client.messages(session["ids"]["/diagnostics"])]
    sim = [{kv.key: kv.value for kv in s.values}
           for d in diagnostics for s in d.status if s.name == "coop_sim"]
    assert sim[-1]["emergency_stop"] == "true" and sim[-1]["fallback"] == "brake"


def test_a_call_in_another_encoding_fails_with_the_reason(session):
    graph, client = session["graph"], session["client"]     # the run is over; both still answer
    call = client.call_service("/coop_sim/release", b"{}", encoding="json")
    graph.spin_until(lambda: call in client.received.failures, 10.0, "the failure")
    assert "encoding" in client.received.failures[call]["message"].lower()


def test_the_release_answers_with_the_rclpy_serialized_request_too(session):
    from rclpy.serialization import serialize_message
    from std_srvs.srv import Trigger
    graph, client = session["graph"], session["client"]
    call = client.call_service("/coop_sim/release", serialize_message(Trigger.Request()))
    graph.spin_until(lambda: call in client.received.responses, 10.0, "the release")
    response = decode_trigger(client, "/coop_sim/release", client.received.responses[call][2])
    assert (response.success, response.message) == (True, "released")


def test_the_sdks_threads_never_preempt_the_graph(session):
    """The SDK's runtime threads are SCHED_BATCH: woken per relayed message, they would
    otherwise take the executor's CPU once per message.  (The bridge calms them on each
    discovery tick; the SDK may have started one since the run's last tick.)"""
    import os
    session["bridge"]._calm_sdk_threads()
    policies = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/comm") as comm:
                if comm.read().startswith("tokio"):
                    policies[tid] = os.sched_getscheduler(int(tid))
        except OSError:
            continue
    assert policies and set(policies.values()) == {os.SCHED_BATCH}


# -------------------------------------------------------------- throttled relay
MAX_RATE = 20.0


@pytest.fixture(scope="module")
def throttled():
    """A lock-step run (object_space, 0.5 s) through a bridge with ``max_rate`` 20 Hz;
    the client subscribes to the 1 kHz topics, ``/clock`` and ``/diagnostics``."""
    made: dict = {}

    def bridge(context):
        made["bridge"] = node_factory(port=0, max_rate=MAX_RATE)(context)
        return made["bridge"]

    def probe(context):
        made["probe"] = SceneProbe(context)
        return made["probe"]

    graph = InProcessGraph(law="object_space", duration=DURATION, extra_nodes=[bridge, probe],
                           sim={"diagnostics_period": 0.01})
    client = None
    try:
        client = FoxgloveClient(made["bridge"].url)
        graph.spin_until(lambda: graph.discovered() and client.received.channels, 30.0, "discovery")
        topics_ = ["/joint_states", "/object/pose", "/arm2/tip_wrench", "/clock", "/diagnostics"]
        ids = client.subscribe(topics_)
        graph.spin_until(lambda: all(_reader_nodes(graph, t) for t in topics_), 10.0, "the readers")
        _settle(graph)
        started = time.monotonic()
        graph.sim_node.start()
        graph.spin_until(lambda: graph.sim_node.finished, 60.0, "the end of the run")
        wall = time.monotonic() - started
        _settle(graph)
        yield {"graph": graph, "client": client, "ids": ids, "probe": made["probe"], "wall": wall,
               "depths": {t: made["bridge"]._topics[t].reader.depth for t in topics_}}
    finally:
        if client is not None:
            client.close()
        graph.close()


def test_max_rate_relays_the_newest_message_at_most_that_often(throttled):
    client, ids, probe = throttled["client"], throttled["ids"], throttled["probe"]
    published = {stamp_ns(m.header.stamp): m for m in probe.joint_states}
    poses = {stamp_ns(m.header.stamp): m for m in probe.pose.values()}
    most = MAX_RATE * throttled["wall"] + 2
    for topic, type_name, originals in (("/joint_states", "sensor_msgs/msg/JointState", published),
                                        ("/object/pose", "geometry_msgs/msg/PoseStamped", poses)):
        relayed = [(m.log_time, decode(m.payload, type_name)) for m in client.messages(ids[topic])]
        print(f"\n{topic}: {len(relayed)} relayed of {len(originals)} in {throttled['wall']:.2f} s wall")
        assert 2 <= len(relayed) <= most
        stamps = [msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec for _, msg in relayed]
        assert stamps == sorted(set(stamps))
        for (log_time, msg), stamp in zip(relayed, stamps):
            # on the simulated clock: at its stamp, or for the pose (from the simulator's
            # worker thread, coop_sim.deferred_streams) a few periods after it
            lag = 0 if topic == "/joint_states" else 50_000_000
            assert stamp <= log_time <= stamp + lag, (topic, log_time, stamp)
            assert stamp in originals                         # one the simulator published, intact
        # the newest, not the next: typically many periods apart (a stall of the
        # simulator between two relays can leave two one period apart)
        assert statistics.median(b - a for a, b in zip(stamps, stamps[1:])) > 1_000_000
    assert len(client.messages(ids["/arm2/tip_wrench"])) <= most
    ticks = client.messages(ids["/clock"])
    assert 2 <= len(ticks) <= most
    # the newest-only readers hold one message; /clock times the others, so it keeps all
    assert throttled["depths"]["/joint_states"] == throttled["depths"]["/object/pose"] == 1
    assert throttled["depths"]["/clock"] > 1


def test_max_rate_leaves_the_diagnostics_whole(throttled):
    client, ids, probe = throttled["client"], throttled["ids"], throttled["probe"]
    statuses = [status.name for m in client.messages(ids["/diagnostics"])
                for status in decode(m.payload, "diagnostic_msgs/msg/DiagnosticArray").status]
    assert len(probe.diagnostics["coop_sim"]) > 40       # every 10 ms: more than max_rate allows
    for name in ("coop_sim", "coop_controller"):
        # throttled to 20 Hz the simulator's would be about a fifth; the first may have gone
        # out before the bridge subscribed and the last may still be on the way (the
        # controller sends only about 8 in the run)
        assert statuses.count(name) >= min(0.8 * len(probe.diagnostics[name]),
                                           len(probe.diagnostics[name]) - 2), name
    assert throttled["depths"]["/diagnostics"] > 1


# ----------------------------------------------------------------- start-up
def test_a_non_loopback_host_needs_allow_remote():
    with pytest.raises(ParameterError,
                       match=r"'host' is '0.0.0.0', not a loopback address.*allow_remote:=true"):
        BridgeConfig.from_parameters({"host": "0.0.0.0"})
    assert BridgeConfig.from_parameters({"host": "0.0.0.0", "allow_remote": True}).host == "0.0.0.0"
    for host in ("127.0.0.1", "127.0.1.1", "::1", "localhost"):
        assert BridgeConfig.from_parameters({"host": host}).host == host
    with pytest.raises(ParameterError, match=r"'port' must lie in \[0, 65535\], got 70000"):
        BridgeConfig.from_parameters({"port": 70000})
    with pytest.raises(ParameterError, match=r"'port' must be an integer"):
        BridgeConfig.from_parameters({"port": 8765.0})


@pytest.fixture()
def context():
    ctx = Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def test_a_port_in_use_is_a_one_line_error(context):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(BridgeError,
                           match=rf"^cannot serve ws://127.0.0.1:{port}: .*[Aa]ddress already in use"):
            FoxgloveBridge(context=context, parameter_overrides=[Parameter("port", value=port)])


def test_the_bridge_stops_serving_when_destroyed(context):
    bridge = FoxgloveBridge(context=context, parameter_overrides=[Parameter("port", value=0)])
    try:
        with FoxgloveClient(bridge.url) as client:
            assert client.subprotocol == "foxglove.sdk.v1"
    finally:
        bridge.destroy_node()
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.1", bridge.port), timeout=1.0).close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_executable_serves_and_exits_cleanly_on_sigint():
    port = _free_port()
    process = subprocess.Popen([str(VENV_BIN / "foxglove_bridge"), "--ros-args", "-p", f"port:={port}"],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 20.0
        while True:
            try:
                client = FoxgloveClient(f"ws://127.0.0.1:{port}", timeout=2.0)
                break
            except OSError:
                assert process.poll() is None and time.monotonic() < deadline, process.stdout.read()
                time.sleep(0.2)
        with client:
            end = time.monotonic() + 5.0
            while not client.received.channels and time.monotonic() < end:
                time.sleep(0.05)
            assert {t.name for t in GRAPH_TOPICS} <= {c["topic"] for c in client.received.channels.values()}
        process.send_signal(signal.SIGINT)
        output, _ = process.communicate(timeout=15)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 0, output
    assert f"serving the graph to Foxglove at ws://127.0.0.1:{port}" in output


@pytest.mark.parametrize("args, message", [
    (["-p", "host:=0.0.0.0"], "'host' is '0.0.0.0', not a loopback address"),
    (["-p", "port:=abc"], "parameter 'port' (-p) must be an integer, got 'abc'"),
    (["-p", "prot:=1"], "unknown parameter 'prot' of coop_foxglove (did you mean 'port'?)"),
])
def test_the_executable_refuses_bad_settings_in_one_line(args, message):
    result = subprocess.run([str(VENV_BIN / "foxglove_bridge"), "--ros-args", *args],
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], result.stderr


def test_a_parameter_file_section_configures_the_bridge(tmp_path, context):
    from coop_model.command_line import split_ros_arguments
    from coop_ros.parameters import register_command_line
    path = tmp_path / "bridge.yaml"
    path.write_text("coop_foxglove:\n  ros__parameters:\n    port: 0\n    sim_time: false\n")
    from coop_model.parameters import check_parameter_file
    check_parameter_file(path)          # the section is known to the schema
    _, command_line = split_ros_arguments(["x", "--ros-args", "--params-file", str(path)])
    register_command_line(context, command_line)        # as run_node does for its process
    bridge = FoxgloveBridge(context=context)
    try:
        assert bridge.config.sim_time is False and bridge.port != 0
        assert bridge.get_parameter("port").value == 0
        with FoxgloveClient(bridge.url) as client:      # wall-clock log times: no server time
            deadline = time.monotonic() + 5.0
            while client.received.server_info is None and time.monotonic() < deadline:
                time.sleep(0.02)
            assert "time" not in client.received.server_info["capabilities"]
    finally:
        bridge.destroy_node()


# ----------------------------------------------------------------------- layout
def _panels(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _panels(node["first"]) + _panels(node["second"])


def _field_type(type_name: str, path: list[str]) -> None:
    """Walk ``path`` (field names, ``[i]`` indexes) through the Jazzy definitions; an
    AssertionError names the first field that does not exist."""
    for part in path:
        name = part.split("[")[0]
        consts, fields = TYPESTORE.fielddefs[type_name]
        kinds = dict(fields)
        assert name in kinds, f"{type_name} has no field {name!r}"
        kind, detail = kinds[name]
        if kind.name == "NAME":
            type_name = detail
        elif kind.name in ("SEQUENCE", "ARRAY") and detail[0][0].name == "NAME":
            assert "[" in part, f"{name} is a sequence: index it"
            type_name = detail[0][1]
        else:
            type_name = None


def test_the_layout_is_an_importable_foxglove_layout():
    layout = load_layout()
    assert {"configById", "layout", "globalVariables", "userNodes", "playbackConfig"} <= set(layout)
    panels = _panels(layout["layout"])
    assert sorted(panels) == sorted(layout["configById"])
    kinds = {panel.split("!")[0] for panel in panels}
    assert {"3D", "Plot", "Parameters", "DiagnosticSummary"} <= kinds
    assert layout_file().name == "coop.json"


def test_the_layout_references_only_the_graphs_topics_and_fields():
    layout = load_layout()
    types = {t.name: t.type_name for t in GRAPH_TOPICS}
    configs = layout["configById"]
    scene = next(c for p, c in configs.items() if p.startswith("3D!"))
    assert scene["topics"]["/scene/markers"]["visible"] is True
    assert set(scene["topics"]) <= set(types)
    plotted = []
    for panel, config in configs.items():
        if panel.startswith("Plot!"):
            for series in config["paths"]:
                topic, _, rest = series["value"].partition(".")
                assert topic in types, series["value"]
                _field_type(types[topic], rest.split("."))
                plotted.append(series["value"])
        if panel.startswith("DiagnosticSummary!"):
            assert config["topicToRender"] == "/diagnostics"
        if panel.startswith("CallService!"):
            assert config["serviceName"] in {"/coop_sim/emergency_stop", "/coop_sim/release",
                                             "/coop_sim/start"}
    assert any(p.startswith("/controller/object_space_error.vector") for p in plotted)
    assert any(p.startswith("/object/internal_wrench.wrench") for p in plotted)
    assert any(p.startswith("/arm2/tip_wrench.wrench.force") for p in plotted)
    print("\nplotted: " + ", ".join(plotted))
