"""coop_bag record in-process: a real recorder node on real DDS, the bag read back with
rosbags (independent reader) and mcap."""
from __future__ import annotations

import time

import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, WrenchStamped
from mcap.reader import make_reader
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

from test_bag_helpers import rosbags_read, spinning, wait_for
from coop_bag.errors import BagError
from coop_bag.metadata import LOSSES_KEY
from coop_bag.recorder import Recorder
from coop_bag.writer import BagWriter

PUBLISHED = {"/joint_states": 300, "/object/pose": 300, "/arm2/tip_wrench": 300,
             "/scene/markers": 20, "/diagnostics": 10, "/extra/chatter": 50, "/joint_reference": 1}


@pytest.fixture(scope="module")
def recorded(context, tmp_path_factory):
    """One bag of a small graph: the plan is latched before the recorder starts; a topic
    outside the contract (/extra/chatter) is found by discovery."""
    out = tmp_path_factory.mktemp("record") / "run"
    pub = rclpy.create_node("bag_test_publisher", context=context)
    latched = pub.create_publisher(JointTrajectory, "joint_reference",
                                   QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                                              reliability=ReliabilityPolicy.RELIABLE))
    plan = JointTrajectory(joint_names=[f"j{i}" for i in range(6)])
    plan.points = [JointTrajectoryPoint(positions=[0.1 * k] * 6) for k in range(10)]
    latched.publish(plan)
    pubs = {"/joint_states": (pub.create_publisher(JointState, "joint_states", 10),
                              JointState(name=["a", "b"], position=[1.0, 2.0])),
            "/object/pose": (pub.create_publisher(PoseStamped, "object/pose", 10), PoseStamped()),
            "/arm2/tip_wrench": (pub.create_publisher(WrenchStamped, "arm2/tip_wrench", 10),
                                 WrenchStamped()),
            "/scene/markers": (pub.create_publisher(MarkerArray, "scene/markers", 10),
                               MarkerArray(markers=[Marker(id=i) for i in range(5)])),
            "/diagnostics": (pub.create_publisher(DiagnosticArray, "diagnostics", 10),
                             DiagnosticArray(status=[DiagnosticStatus(name="x")])),
            "/extra/chatter": (pub.create_publisher(String, "extra/chatter", 10), String(data="hi"))}
    recorder = Recorder(out, law="joint_space", context=context)
    with spinning(context, recorder, pub):
        assert wait_for(lambda: all(p.get_subscription_count() > 0 for p, _ in pubs.values()), 10)
        for k in range(300):
            for topic, (publisher, msg) in pubs.items():
                if k < PUBLISHED[topic]:
                    publisher.publish(msg)
            time.sleep(0.001)
        expected = {t: n for t, n in PUBLISHED.items()}
        assert wait_for(lambda: all(recorder.message_counts().get(t, 0) >= n
                                    for t, n in expected.items()), 10)
    recorder.close()
    recorder.destroy_node()
    pub.destroy_node()
    return out


def test_every_recorded_message_decodes_with_rosbags(recorded):
    counts, decoded, _schemas, _c = rosbags_read(recorded)
    assert sum(len(v) for v in decoded.values()) == sum(counts.values()) > 0
    assert decoded["/joint_states"][0].position.tolist() == [1.0, 2.0]
    assert len(decoded["/scene/markers"][0].markers) == 5


def test_per_topic_counts_match_what_was_published(recorded):
    counts, *_ = rosbags_read(recorded)
    for topic, n in PUBLISHED.items():
        assert counts[topic] == n, topic


def test_on_the_wall_clock_a_message_is_logged_when_received_after_it_was_sent(recorded):
    """Log time: the middleware's receive time; publish time: the publisher's send
    time (rosbag2's recv_timestamp and send_timestamp), both on the wall clock."""
    with open(next(recorded.glob("*.mcap")), "rb") as handle:
        messages = [(c.topic, m) for _, c, m in make_reader(handle).iter_messages()]
    now = time.time_ns()
    for topic, message in messages:
        assert message.publish_time <= message.log_time <= now, topic
        if topic != "/joint_reference":           # latched: sent before the recorder started
            assert message.log_time - message.publish_time < 2_000_000_000, topic


def test_latched_reference_published_before_start_is_recorded(recorded):
    _counts, decoded, *_ = rosbags_read(recorded)
    (plan,) = decoded["/joint_reference"]
    assert len(plan.points) == 10
    info = yaml.safe_load((recorded / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    topic = next(t for t in info["topics_with_message_count"]
                 if t["topic_metadata"]["name"] == "/joint_reference")
    assert topic["topic_metadata"]["offered_qos_profiles"][0]["durability"] == "transient_local"


def test_schema_names_are_pkg_msg_type_with_full_ros2msg_definitions(recorded):
    with (next(recorded.glob("*.mcap"))).open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert reader.get_header().profile == "ros2"
    names = {s.name for s in summary.schemas.values()}
    assert {"sensor_msgs/msg/JointState", "geometry_msgs/msg/PoseStamped",
            "trajectory_msgs/msg/JointTrajectory", "std_msgs/msg/String"} <= names
    for schema in summary.schemas.values():
        assert schema.encoding == "ros2msg"
        assert schema.name.count("/") == 2
    pose = next(s for s in summary.schemas.values() if s.name == "geometry_msgs/msg/PoseStamped")
    text = pose.data.decode()
    assert f"\n{'=' * 80}\nMSG: std_msgs/Header\n" in text
    assert "MSG: builtin_interfaces/Time" in text
    assert all(c.message_encoding == "cdr" for c in summary.channels.values())


def test_bag_is_chunked_compressed_and_indexed(recorded):
    with (next(recorded.glob("*.mcap"))).open("rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary.chunk_indexes and all(c.compression == "zstd" for c in summary.chunk_indexes)
    assert all(c.message_index_offsets for c in summary.chunk_indexes)
    assert summary.statistics.message_count == sum(PUBLISHED.values()) + \
        sum(summary.statistics.channel_message_counts[c] for c, ch in summary.channels.items()
            if ch.topic not in PUBLISHED)


def test_metadata_yaml_follows_rosbag2_jazzy_layout(recorded):
    info = yaml.safe_load((recorded / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["ros_distro"] == "jazzy"
    assert info["custom_data"] == {"coop.control_law": "joint_space", LOSSES_KEY: "nothing missed (3 topics checked)"}
    assert info["relative_file_paths"] == ["run_0.mcap"]
    assert {"duration", "starting_time", "message_count", "topics_with_message_count",
            "compression_format", "compression_mode", "files"} <= set(info)
    topic = info["topics_with_message_count"][0]["topic_metadata"]
    assert topic["serialization_format"] == "cdr"
    assert topic["type_description_hash"].startswith("RIHS01_")


def test_1khz_publisher_loses_nothing(context, tmp_path):
    pub = rclpy.create_node("bag_test_1khz", context=context)
    states = pub.create_publisher(JointState, "joint_states", 10)
    poses = pub.create_publisher(PoseStamped, "object/pose", 10)
    recorder = Recorder(tmp_path / "fast", topics=["joint_states", "object/pose"], context=context)
    sent = 0
    with spinning(context, recorder):
        assert wait_for(lambda: states.get_subscription_count() > 0 and
                        poses.get_subscription_count() > 0, 10)
        msg = JointState(name=[f"arm1_joint{i}" for i in range(6)], position=[0.0] * 6)
        start = time.perf_counter()
        while sent < 2000:  # 2 s at 1 kHz
            delay = start + sent * 1e-3 - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            states.publish(msg)
            poses.publish(PoseStamped())
            sent += 1
        rate = sent / (time.perf_counter() - start)
        wait_for(lambda: min(recorder.message_counts().get(t, 0)
                             for t in ("/joint_states", "/object/pose")) >= sent, 10)
    recorder.close()
    recorder.destroy_node()
    pub.destroy_node()
    assert rate > 900
    counts, *_ = rosbags_read(tmp_path / "fast")
    assert counts["/joint_states"] == sent and counts["/object/pose"] == sent


def test_existing_output_directory_is_a_clear_error(tmp_path):
    (tmp_path / "taken").mkdir()
    with pytest.raises(BagError, match="already exists"):
        BagWriter(tmp_path / "taken")


def test_unwritable_output_location_is_a_clear_error(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    with pytest.raises(BagError, match="not a directory"):
        BagWriter(blocker / "bag")


def test_full_disk_is_a_clear_error_at_start(tmp_path):
    with pytest.raises(BagError, match="bytes free"):
        BagWriter(tmp_path / "bag", min_free_bytes=2**62)
    assert not (tmp_path / "bag").exists()


