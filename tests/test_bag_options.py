"""Options off the happy path: `coop_bag record` and `coop_bag play` refuse nonsense
numbers (0, negative, nan, inf), bad topic names and impossible places with one line
naming the option (or the cause) and its allowed range, exit status 1, no traceback,
and before anything is created or started; the Python API (BagWriter, Recorder,
Player) refuses the same before any file or node exists.  `record --duration` and
`--switch-at/--switch-to` become the run's custom data.  ROS arguments run from
--ros-args to `--` (or the end): rcl's refusal of one is one line too, and a coop_bag
option among them is named.  `record` warns about each topic it was asked for that got
no message; `play` refuses a start offset beyond the bag's duration."""
from __future__ import annotations

import math
import signal
import subprocess
from pathlib import Path

import pytest
import yaml

from test_bag_helpers import (COOP_BAG, assert_one_line_error, ros_env, run_cli, spinning,
                              wait_for)
from coop_bag.errors import BagError
from coop_bringup.config import parameter_file as default_parameter_file
from coop_bag.metadata import DURATION_KEY, LOSSES_KEY, SWITCHES_KEY, run_custom_data
from coop_bag.player import Player, parse_remaps
from coop_bag.recorder import Recorder
from coop_bag.qos import qos_to_dict, recording_qos
from coop_bag.writer import BagWriter


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("options") / "small"
    BagWriter(path).close()
    return path


@pytest.mark.parametrize("option, value, allowed", [
    ("--chunk-size", "0", "an integer in [1, 1073741824]"),
    ("--chunk-size", "-4096", "an integer in [1, 1073741824]"),
    ("--chunk-size", "lots", "an integer in [1, 1073741824]"),
    ("--chunk-interval", "-1", "a finite number > 0"),
    ("--chunk-interval", "0", "a finite number > 0"),
    ("--chunk-interval", "nan", "a finite number > 0"),
    ("--chunk-interval", "inf", "a finite number > 0"),
    ("--queue-depth", "0", "an integer in [1, 100000]"),
    ("--queue-depth", "2.5", "an integer in [1, 100000]"),
    ("--duration", "nan", "a finite number > 0"),
    ("--duration", "-2", "a finite number > 0"),
    ("--switch-at", "inf", "a finite number >= 0"),
    ("--stop-after", "0", "a finite number > 0"),
])
def test_record_refuses_nonsense_numbers_before_creating_anything(tmp_path, option, value, allowed):
    out = tmp_path / "bag"
    result = run_cli("record", "-o", str(out), option, value)
    assert_one_line_error(result, option, allowed, value)
    assert not out.exists()


def test_record_switch_options_go_together_and_lie_within_the_duration(tmp_path):
    out = tmp_path / "bag"
    assert_one_line_error(run_cli("record", "-o", str(out), "--switch-at", "1"),
                          "--switch-at and --switch-to go together")
    assert_one_line_error(run_cli("record", "-o", str(out), "--switch-to", "object_space"),
                          "--switch-at and --switch-to go together")
    assert_one_line_error(run_cli("record", "-o", str(out), "--duration", "2", "--switch-at", "3",
                                  "--switch-to", "object_space"), "--switch-at", "[0, 2.0]")
    assert not out.exists()


@pytest.mark.parametrize("kwargs, words", [
    ({"chunk_size": 0}, "chunk_size must be an integer in [1, 1073741824], got 0"),
    ({"chunk_size": 1.5}, "chunk_size must be an integer"),
    ({"chunk_size": True}, "chunk_size must be an integer"),
    ({"chunk_interval": -1.0}, "chunk_interval must be a finite number > 0, got -1.0"),
    ({"chunk_interval": math.nan}, "chunk_interval must be a finite number > 0, got nan"),
    ({"chunk_interval": math.inf}, "chunk_interval must be a finite number > 0, got inf"),
    ({"min_free_bytes": -1}, "min_free_bytes must be an integer >= 0"),
    ({"custom_data": {DURATION_KEY: "abc"}}, "coop.duration must be a finite number > 0"),
    ({"custom_data": {SWITCHES_KEY: "[[1.0, 2]]"}}, "coop.switches law must be a non-empty string"),
    ({"custom_data": {DURATION_KEY: "1.0", SWITCHES_KEY: '[[2.0, "object_space"]]'}},
     "allowed: [0, 1.0]"),
])
def test_writer_api_refuses_bad_arguments_before_creating_anything(tmp_path, kwargs, words):
    with pytest.raises(BagError) as caught:
        BagWriter(tmp_path / "bag", **kwargs)
    assert words in str(caught.value)
    assert not (tmp_path / "bag").exists()


@pytest.mark.parametrize("kwargs, words", [
    ({"queue_depth": 0}, "queue_depth must be an integer in [1, 100000], got 0"),
    ({"queue_depth": math.inf}, "queue_depth must be an integer"),
    ({"discovery_period": 0.0}, "discovery_period must be a finite number > 0"),
    ({"chunk_size": -1}, "chunk_size must be an integer"),
    ({"topics": ["bad name"]}, "topics: 'bad name' is not a valid ROS topic name"),
    ({"exclude": ["/x/"]}, "exclude: '/x/' is not a valid ROS topic name"),
    ({"topics": ["/clock"], "exclude": ["clock"]},
     "topics ['/clock'] minus exclude ['/clock'] leaves nothing to record"),
    ({"topics": []}, "leaves nothing to record"),
])
def test_recorder_api_refuses_bad_arguments_before_any_file_or_node(context, tmp_path, kwargs, words):
    import rclpy
    probe = rclpy.create_node("bag_options_probe", context=context)
    try:
        with pytest.raises(BagError) as caught:
            Recorder(tmp_path / "bag", context=context, **kwargs)
        assert words in str(caught.value)
        assert not (tmp_path / "bag").exists()
        assert "coop_recorder" not in probe.get_node_names()
    finally:
        probe.destroy_node()


def test_recording_into_an_existing_directory_says_it_exists(tmp_path):
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "keep.txt").write_text("precious")
    assert_one_line_error(run_cli("record", "-o", str(taken)), str(taken), "already exists")
    assert [p.name for p in taken.iterdir()] == ["keep.txt"]


def test_recording_into_proc_says_not_a_writable_directory_not_bytes_free():
    with pytest.raises(BagError, match="/proc is not a writable directory") as caught:
        BagWriter("/proc/coop_bag_test_bag")
    assert "bytes free" not in str(caught.value)
    line = assert_one_line_error(run_cli("record", "-o", "/proc/coop_bag_test_bag"),
                                 "/proc is not a writable directory")
    assert "bytes free" not in line


def test_recording_onto_a_full_disk_says_no_space(tmp_path):
    with pytest.raises(BagError, match="no space: only .* bytes free"):
        BagWriter(tmp_path / "bag", min_free_bytes=2**62)
    assert not (tmp_path / "bag").exists()
    assert list(tmp_path.iterdir()) == []     # the writability probe left nothing behind


@pytest.mark.parametrize("option, value, allowed", [
    ("--rate", "inf", "a finite number in (0, 1000000]"),
    ("--rate", "nan", "a finite number in (0, 1000000]"),
    ("--rate", "0", "a finite number in (0, 1000000]"),
    ("--rate", "-2", "a finite number in (0, 1000000]"),
    ("--start-offset", "-1", "a finite number in [0, 1000000000]"),
    ("--start-offset", "inf", "a finite number in [0, 1000000000]"),
    ("--delay", "nan", "a finite number >= 0"),
])
def test_play_refuses_nonsense_numbers_before_starting(bag, option, value, allowed):
    assert_one_line_error(run_cli("play", str(bag), option, value), option, allowed)


@pytest.mark.parametrize("remap, words", [
    ("/chatter:=bad name", "'bad name' is not a valid ROS topic name"),
    ("/chatter:=/a//b", "must not contain repeated '/'"),
    ("/chatter:=/9lives", "must not have a token that starts with a number"),
    ("/chatter", "is not of the form old:=new"),
])
def test_play_remap_to_an_invalid_topic_name_is_a_one_line_error(bag, remap, words):
    assert_one_line_error(run_cli("play", str(bag), "--remap", remap), "remap", words)
    with pytest.raises(BagError, match="remap"):
        parse_remaps([remap])


@pytest.mark.parametrize("kwargs, words", [
    ({"rate": math.inf}, "rate must be a finite number in (0, 1000000], got inf"),
    ({"rate": math.nan}, "rate must be a finite number in (0, 1000000], got nan"),
    ({"rate": 0.0}, "rate must be"),
    ({"start_offset": -1.0}, "start_offset must be a finite number in [0, 1000000000]"),
    ({"remap": {"/chatter": "/not ok"}}, "remap: '/not ok' is not a valid ROS topic name"),
    ({"topics": ["/x/"]}, "topics: '/x/' is not a valid ROS topic name"),
])
def test_player_api_refuses_bad_arguments_before_the_node_exists(context, bag, kwargs, words):
    import rclpy
    probe = rclpy.create_node("bag_options_probe", context=context)
    try:
        with pytest.raises(BagError) as caught:
            Player(bag, context=context, **kwargs)
        assert words in str(caught.value)
        assert "coop_player" not in probe.get_node_names()
    finally:
        probe.destroy_node()


def test_record_duration_and_switch_become_the_runs_custom_data(tmp_path):
    out = tmp_path / "switched"
    proc = subprocess.Popen([COOP_BAG, "record", "-o", str(out), "--topics", "/bag_options/none",
                             "--law", "joint_space", "--duration", "2.0", "--switch-at", "1.0",
                             "--switch-to", "object_space"], env=ros_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert wait_for(lambda: any(out.glob("*.mcap")), 30), proc.poll()
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=20)
    assert proc.returncode == 0
    custom = yaml.safe_load((out / "metadata.yaml").read_text())[
        "rosbag2_bagfile_information"]["custom_data"]
    assert custom == {"coop.control_law": "joint_space", DURATION_KEY: "2.0",
                      SWITCHES_KEY: '[[1.0, "object_space"]]',
                      LOSSES_KEY: "nothing checked (no per-step topic and no simulator diagnostics recorded)"}


def test_the_python_api_takes_the_same_custom_data(tmp_path):
    data = run_custom_data(2.0, [(1.0, "object_space")])
    assert data == {DURATION_KEY: "2.0", SWITCHES_KEY: '[[1.0, "object_space"]]'}
    BagWriter(tmp_path / "bag", custom_data=data).close()
    custom = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())[
        "rosbag2_bagfile_information"]["custom_data"]
    assert custom == data


@pytest.fixture(scope="module")
def two_seconds(tmp_path_factory) -> Path:
    """Two messages, 2 s apart."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    path = tmp_path_factory.mktemp("options") / "two_seconds"
    writer = BagWriter(path)
    chatter = writer.add_topic("/chatter", "std_msgs/msg/String",
                               [qos_to_dict(recording_qos(True, False, 10))])
    for k in range(2):
        writer.write(chatter, serialize_message(String(data=str(k))), (1 + 2 * k) * 1_000_000_000)
    writer.close()
    return path


def test_play_refuses_a_start_offset_beyond_the_bags_duration(context, two_seconds):
    """The repro: `play BAG --start-offset 100` on a 2 s bag "published 2 messages"."""
    assert_one_line_error(run_cli("play", str(two_seconds), "--start-offset", "100"),
                          "start_offset must be in [0, 2] s", str(two_seconds), "got 100.0")
    with pytest.raises(BagError, match=r"start_offset must be in \[0, 2\] s .* got 2.5"):
        Player(two_seconds, start_offset=2.5, context=context)
    player = Player(two_seconds, start_offset=2.0, context=context)     # the last message
    try:
        assert player.message_count == 1
    finally:
        player.destroy_node()


@pytest.mark.parametrize("ros_args, words", [
    (["--bogus"], ["unknown ROS argument(s) ['--bogus']"]),
    (["-p", "use_sim_time:=maybe"], ["use_sim_time", "'maybe'", "BOOL"]),
    (["-r", "foo"], ["bad ROS arguments: Couldn't parse remap rule: '-r foo'"]),
    (["-r", "a:=b", "--stop-after", "1"],
     ["'--stop-after'", "run until '--'", "coop_bag options before --ros-args or after '--'"]),
])
@pytest.mark.parametrize("command", ["record", "play"])
def test_bad_ros_arguments_are_one_line_errors_before_anything_starts(bag, tmp_path, command,
                                                                       ros_args, words):
    """The repro: a traceback (UnknownROSArgsError, InvalidParameterTypeException)."""
    out = tmp_path / "bag"
    head = ["record", "-o", str(out)] if command == "record" else ["play", str(bag)]
    line = assert_one_line_error(run_cli(*head, "--ros-args", *ros_args), *words)
    assert line.startswith(f"coop_bag {command}: error: ") and "/project/src" not in line
    assert not out.exists()


@pytest.mark.parametrize("command", ["record", "play"])
@pytest.mark.parametrize("name, words", [
    ("bogus", ["-p bogus: unknown parameter of coop_", "it has use_sim_time"]),
    ("use_sim_tim", ["did you mean 'use_sim_time'?"]),
    ("duration", ["-p duration: unknown parameter", "coop_bag's options, see --help"]),
])
def test_a_parameter_the_node_does_not_have_is_refused_not_dropped(bag, tmp_path, command,
                                                                     name, words):
    """rcl drops a -p no node declares without a word: the recording would not be what
    the user asked for."""
    out = tmp_path / "bag"
    head = ["record", "-o", str(out)] if command == "record" else ["play", str(bag)]
    line = assert_one_line_error(run_cli(*head, "--ros-args", "-p", f"{name}:=1"), *words)
    assert line.startswith(f"coop_bag {command}: error: ")
    assert not out.exists()


@pytest.mark.parametrize("ros_args, words", [
    (["-p", "coop_recorder:bogus:=1"], ["-p coop_recorder:bogus: unknown parameter"]),
    (["-p", "coop_player:x:=1"], ["names node 'coop_player'", "runs only coop_recorder"]),
    (["-r", "__node:=mine", "-p", "coop_recorder:use_sim_time:=true"],
     ["names node 'coop_recorder'", "runs only mine"]),
    (["--params-file", "own_section.yaml"], ["unknown parameter(s) of coop_recorder",
                                              "coop_recorder: x"]),
])
def test_a_parameter_the_recorder_would_drop_is_refused_in_every_form(tmp_path, ros_args, words):
    """rcl's node-scoped ``-p NODE:name:=value`` and a file's section for the node: one
    for another node, or a parameter the node lacks, would be dropped without a word."""
    (tmp_path / "own_section.yaml").write_text("coop_recorder:\n  ros__parameters:\n    x: 1\n")
    out = tmp_path / "bag"
    assert_one_line_error(run_cli("record", "-o", str(out), "--ros-args", *ros_args,
                                  cwd=tmp_path), *words)
    assert not out.exists()


@pytest.mark.parametrize("ros_args", [["-p", "coop_recorder:use_sim_time:=true"],
                                      ["-r", "__node:=mine", "-p", "mine:use_sim_time:=true"],
                                      ["--params-file", "shared.yaml"]])
def test_the_recorders_own_parameters_are_taken_in_every_form(tmp_path, ros_args):
    (tmp_path / "shared.yaml").write_text(default_parameter_file().read_text())
    out = tmp_path / "bag"
    done = run_cli("record", "-o", str(out), "--stop-after", "0.3", "--ros-args", *ros_args,
                   cwd=tmp_path)
    assert done.returncode == 0 and (out / "metadata.yaml").is_file(), done.stderr


def test_play_refuses_to_follow_the_clock_it_publishes(bag):
    """Before: `play --ros-args -p use_sim_time:=true` waited for its own /clock, for
    good and without a word."""
    assert_one_line_error(run_cli("play", str(bag), "--ros-args", "-p", "use_sim_time:=true"),
                          "coop_player paces the bag on the wall clock",
                          "use_sim_time:=true would wait for a /clock that never comes")


@pytest.mark.parametrize("options, words", [
    (["--use-sim-time", "--ros-args", "-p", "use_sim_time:=false"],
     ["--use-sim-time and -p use_sim_time:=false contradict each other"]),
    (["--law", "joint_space", "--switch-at", "1", "--switch-to", "joint_space"],
     ["--switch-to joint_space: that law is already running (--law)"]),
    (["--params-file", "a.yaml", "--params-file", "b.yaml"],
     ["--params-file is given twice (a.yaml and b.yaml): give one"]),
])
def test_record_refuses_contradicting_options(tmp_path, options, words):
    out = tmp_path / "bag"
    assert_one_line_error(run_cli("record", "-o", str(out), *options), *words)
    assert not out.exists()


@pytest.mark.parametrize("options, words", [
    (["--law", "objct_space"], ["--law: unknown control law 'objct_space' (did you mean "
                                "'object_space'?); known laws: joint_space, object_space, "
                                "object_space_force", "install its package"]),
    (["--law", "joint_space", "--switch-at", "1", "--switch-to", "nope"],
     ["--switch-to: unknown control law 'nope'; known laws: "]),
    (["--switch-at", "1", "--switch-to", "object_space"], ["--switch-to needs --law"]),
])
def test_record_refuses_a_law_no_controller_knows(tmp_path, options, words):
    """The law names the run in `analyze`: a typo would name it wrongly for good."""
    out = tmp_path / "bag"
    assert_one_line_error(run_cli("record", "-o", str(out), *options), *words)
    assert not out.exists()


def test_ros_arguments_end_at_a_double_dash_and_the_help_says_so(tmp_path):
    out = tmp_path / "bag"
    result = run_cli("record", "-o", str(out), "--topics", "/bag_options/none", "--ros-args",
                     "-r", "__node:=bag_options_recorder", "--", "--stop-after", "0.5")
    assert result.returncode == 0, result.stderr
    assert (out / "metadata.yaml").is_file()
    for command in ("record", "play"):
        text = " ".join(run_cli(command, "--help").stdout.split())
        assert "follow --ros-args and run until '--' or the end of the line" in text, command


@pytest.mark.parametrize("reader", ["head -1", "true"], ids=["head", "reads_nothing"])
def test_info_into_a_reader_that_stops_early_ends_quietly(bag, reader):
    """``coop_bag info BAG | head -1``, or into a reader gone before the first line
    (``true``, which always closes the pipe first): status 0, no BrokenPipeError."""
    result = subprocess.run(f"'{COOP_BAG}' info '{bag}' | {reader}; exit ${{PIPESTATUS[0]}}",
                            shell=True, executable="/bin/bash", env=ros_env(), capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0 and result.stderr == "", result.stderr


def test_only_record_and_play_take_ros_arguments(bag, tmp_path):
    assert_one_line_error(run_cli("info", str(bag), "--ros-args", "-r", "a:=b"),
                          "info takes no ROS arguments")


def test_record_warns_about_each_selected_topic_that_got_no_message(tmp_path):
    """The repro: `record --topics /nonexistent` said "recorded 0 messages", no warning."""
    out = tmp_path / "bag"
    result = run_cli("record", "-o", str(out), "--topics", "/bag_options/nobody",
                     "/bag_options/noone", "--stop-after", "0.5")
    assert result.returncode == 0, result.stderr
    warnings = [line for line in result.stderr.splitlines() if "warning" in line]
    assert warnings == [f"coop_bag record: warning: no message recorded on {topic} (selected "
                        f"with --topics): is it published, and spelled right?"
                        for topic in ("/bag_options/nobody", "/bag_options/noone")]


def test_a_selected_topic_that_got_messages_is_not_silent(context, tmp_path):
    import rclpy
    from std_msgs.msg import String

    node = rclpy.create_node("bag_options_talker", context=context)
    talker = node.create_publisher(String, "/bag_options/heard", 10)
    recorder = Recorder(tmp_path / "bag", topics=["/bag_options/heard", "bag_options/silent"],
                        exclude=["/bag_options/excluded"], context=context)
    try:
        with spinning(context, recorder, node):
            assert wait_for(lambda: talker.get_subscription_count() > 0, 10)
            talker.publish(String(data="hi"))
            assert wait_for(lambda: recorder.message_counts().get("/bag_options/heard"), 10)
        assert recorder.silent_topics() == ["/bag_options/silent"]
    finally:
        recorder.destroy_node()
        node.destroy_node()


def test_record_refuses_a_selection_its_exclusions_empty(tmp_path):
    """The repro: `record --exclude /clock --topics /clock` recorded 0 messages, exit 0."""
    out = tmp_path / "bag"
    assert_one_line_error(run_cli("record", "-o", str(out), "--exclude", "/clock", "--topics",
                                  "/clock"), "leaves nothing to record")
    assert not out.exists()
