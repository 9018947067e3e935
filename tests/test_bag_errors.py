"""Missing, empty, truncated and foreign files, and empty paths: a clear error naming
the file, from the API (BagError) and from the CLI (non-zero exit, one line, no
traceback)."""
from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from mcap.writer import Writer

from test_bag_helpers import COOP_BAG, assert_one_line_error, ros_env, run_cli
from coop_bag.errors import BagError
from coop_bag.provenance import read_parameters_file
from coop_bag.reader import open_bag
from coop_bag.series import series_from_bag
from coop_bag.synthetic import SyntheticRun, write_synthetic_bag
from coop_bag.writer import BagWriter


@pytest.fixture(scope="module")
def good_bag(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("errors") / "joint_space"
    write_synthetic_bag(path, SyntheticRun(duration=0.5))
    return path


def _cli_analyze(path: Path, tmp_path: Path) -> subprocess.CompletedProcess:
    return subprocess.run([COOP_BAG, "analyze", str(path), "--out", str(tmp_path / "out")],
                          env=ros_env(), capture_output=True, text=True, timeout=60)


def _assert_clear_error(result: subprocess.CompletedProcess, path: Path, words: str) -> None:
    assert result.returncode != 0
    assert str(path) in result.stderr and words in result.stderr
    assert "Traceback" not in result.stderr


def test_truncated_bag_is_a_clear_error_naming_the_file(good_bag, tmp_path):
    data = next(good_bag.glob("*.mcap")).read_bytes()
    truncated = tmp_path / "truncated.mcap"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(BagError, match="truncated"):
        series_from_bag(truncated)
    _assert_clear_error(_cli_analyze(truncated, tmp_path), truncated, "truncated")


def test_empty_file_is_a_clear_error_naming_the_file(tmp_path):
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(BagError, match="empty"):
        series_from_bag(empty)
    _assert_clear_error(_cli_analyze(empty, tmp_path), empty, "empty")


def test_non_mcap_file_is_a_clear_error_naming_the_file(tmp_path):
    foreign = tmp_path / "notes.mcap"
    foreign.write_text("just some text, not a bag\n" * 10)
    with pytest.raises(BagError, match="not an MCAP file"):
        series_from_bag(foreign)
    _assert_clear_error(_cli_analyze(foreign, tmp_path), foreign, "not an MCAP file")


def test_mcap_without_ros2_profile_is_a_clear_error_naming_the_file(tmp_path):
    foreign = tmp_path / "foreign.mcap"
    with foreign.open("wb") as stream:
        writer = Writer(stream)
        writer.start(profile="", library="test")
        writer.finish()
    with pytest.raises(BagError, match="not a ROS 2 bag"):
        series_from_bag(foreign)
    _assert_clear_error(_cli_analyze(foreign, tmp_path), foreign, "not a ROS 2 bag")


def test_missing_bag_is_a_clear_error_naming_the_path(tmp_path):
    missing = tmp_path / "nowhere"
    _assert_clear_error(_cli_analyze(missing, tmp_path), missing, "no such file")


def test_record_into_existing_directory_fails_at_start_from_the_cli(tmp_path):
    taken = tmp_path / "taken"
    taken.mkdir()
    result = subprocess.run([COOP_BAG, "record", "-o", str(taken)], env=ros_env(),
                            capture_output=True, text=True, timeout=60)
    _assert_clear_error(result, taken, "already exists")


def test_truncated_message_inside_a_bag_is_a_clear_error_naming_the_file(tmp_path):
    """A well-formed bag whose /object/pose message is cut short (14 bytes)."""
    from rclpy.serialization import serialize_message
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from coop_bag.qos import qos_to_dict, recording_qos
    from coop_model.cooperative import JOINT_NAMES

    path = tmp_path / "joint_space"
    bag = BagWriter(path)
    qos = [qos_to_dict(recording_qos(True, False, 10))]
    reference = bag.add_topic("/joint_reference", "trajectory_msgs/msg/JointTrajectory", qos)
    pose = bag.add_topic("/object/pose", "geometry_msgs/msg/PoseStamped", qos)
    plan = JointTrajectory(joint_names=list(JOINT_NAMES),
                           points=[JointTrajectoryPoint(positions=[0.0] * 6, velocities=[0.0] * 6,
                                                        accelerations=[0.0] * 6)])
    bag.write(reference, serialize_message(plan), 1)
    bag.write(pose, b"\x00\x01\x00\x00" + bytes(10), 2)
    bag.close()
    with pytest.raises(BagError, match="malformed CDR message") as caught:
        series_from_bag(path)
    assert str(path) in str(caught.value)


def test_empty_object_pose_topic_is_a_one_line_error_naming_the_file(tmp_path):
    """The topics are there, /object/pose holds no message: no verdict, no traceback."""
    from rclpy.serialization import serialize_message
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from coop_bag.qos import qos_to_dict, recording_qos
    from coop_model.cooperative import JOINT_NAMES

    path = tmp_path / "joint_space"
    bag = BagWriter(path)
    qos = [qos_to_dict(recording_qos(True, False, 10))]
    reference = bag.add_topic("/joint_reference", "trajectory_msgs/msg/JointTrajectory", qos)
    bag.add_topic("/object/pose", "geometry_msgs/msg/PoseStamped", qos)
    plan = JointTrajectory(joint_names=list(JOINT_NAMES),
                           points=[JointTrajectoryPoint(positions=[0.0] * 6, velocities=[0.0] * 6,
                                                        accelerations=[0.0] * 6)])
    bag.write(reference, serialize_message(plan), 1)
    bag.close()
    result = _cli_analyze(path, tmp_path)
    _assert_clear_error(result, path, "/object/pose holds no messages")
    assert result.returncode == 1 and len(result.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("args, words", [
    (["info", ""], "bag: an empty path (give a bag directory or an .mcap file)"),
    (["recover", ""], "bag: an empty path"),
    (["play", ""], "bag: an empty path"),
    (["analyze", "", "--out", "out"], "bag: an empty path"),
    (["analyze", "GOOD", "--out", ""], "output directory: an empty path (give a directory)"),
    (["record", "-o", ""], "output: an empty path (give a new bag directory)"),
    (["record", "-o", "new", "--params-file", ""], "--params-file: an empty path"),
])
def test_an_empty_path_is_refused_not_taken_for_the_current_directory(good_bag, tmp_path,
                                                                      args, words):
    """The repro: `info ''` answered ".: split bags (2 files) are not supported"."""
    args = [str(good_bag) if a == "GOOD" else a for a in args]
    line = assert_one_line_error(run_cli(*args, cwd=tmp_path), words)
    assert line.startswith(f"coop_bag {args[0]}: error: ")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("call, words", [
    (lambda: open_bag(""), "bag: an empty path"),
    (lambda: BagWriter(""), "output: an empty path"),
    (lambda: read_parameters_file(""), "--params-file: an empty path"),
])
def test_the_api_refuses_an_empty_path_too(call, words):
    with pytest.raises(BagError, match=words):
        call()
