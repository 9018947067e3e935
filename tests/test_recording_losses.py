"""What ``coop_bag record`` missed, with the nodes started by hand while two busy
processes load both cores: a lock-step recording holds every message of every per-step
topic and says so; a real-time one reports exactly what it missed, checked from the bag
with an independent reader (rosbags) against the simulator's own step count."""
from __future__ import annotations

import contextlib
import re
import signal
import subprocess
import sys
from bisect import bisect_left, bisect_right
from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from coop_bag.losses import SIMULATOR_TOPICS, STEP_TOPICS, missed_count
from coop_bag.metadata import LOSSES_RECORD
from coop_bag.reader import open_bag
from coop_bringup.processes import stop_processes
from test_by_hand import check_run, run_by_hand, start

# timing under load (busy cores, a message storm): alone, after the parallel tests
pytestmark = pytest.mark.alone

STATES = 2001          # 2.0 s of 1 ms steps, and the initial state


@contextlib.contextmanager
def busy_cores(count: int = 2):
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(count)]
    try:
        yield
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()


def recorded(bag: Path) -> tuple[dict[str, list[int]], list[tuple[int, int]]]:
    """Read with rosbags: the stamps of each per-step topic, and the simulator's
    (stamp, steps) from its diagnostics, in the bag's order."""
    stamps: dict[str, list[int]] = {}
    checkpoints = []
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for connection, _, raw in reader.messages():
            if connection.topic not in STEP_TOPICS and connection.topic != "/diagnostics":
                continue
            msg = reader.deserialize(raw, connection.msgtype)
            if connection.topic == "/diagnostics":
                for status in msg.status:
                    if status.name == "coop_sim":
                        steps = {kv.key: kv.value for kv in status.values}["steps"]
                        checkpoints.append((msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec,
                                            int(steps)))
                continue
            time = msg.clock if connection.topic == "/clock" else msg.header.stamp
            stamps.setdefault(connection.topic, []).append(time.sec * 10**9 + time.nanosec)
    return stamps, checkpoints


def missed_record(bag: Path) -> dict[str, dict[str, int]]:
    record = open_bag(bag).metadata_records[LOSSES_RECORD]
    return {topic: {k: int(v) for k, v in (pair.split("=") for pair in text.split())}
            for topic, text in record.items()}


def test_a_lock_step_recording_under_load_holds_every_message_and_says_so(tmp_path):
    order = ["ik", "controller", "sim"]
    with busy_cores():
        result = run_by_hand(order, tmp_path)
    check_run(result, order)
    assert "nothing missed (9 topics checked)" in result["logs"]["recorder"]
    stamps, _ = recorded(tmp_path / "bag")
    for topic in STEP_TOPICS:
        assert len(stamps[topic]) == STATES, topic
        assert sorted(stamps[topic]) == [k * 1_000_000 for k in range(STATES)], topic
    for topic, entry in missed_record(tmp_path / "bag").items():
        assert entry.get("grid_gaps", 0) == entry.get("missed", 0) == 0, topic
    assert missed_record(tmp_path / "bag")["/joint_states"]["expected"] == STATES
    # the recorder said so on diagnostics too, which it recorded itself
    with AnyReader([tmp_path / "bag"], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        own = [(status.level, {kv.key: kv.value for kv in status.values})
               for connection, _, raw in reader.messages(
                   connections=[c for c in reader.connections if c.topic == "/diagnostics"])
               for status in reader.deserialize(raw, connection.msgtype).status
               if status.name == "coop_recorder"]
    assert own and all(level == 0 and values["missed"] == "0" for level, values in own), own


def test_a_real_time_recording_under_load_reports_exactly_what_it_missed(tmp_path):
    bag = tmp_path / "bag"
    processes = {"recorder": start("recorder", ["coop_bag", "record", "--output", str(bag)], tmp_path)}
    real_time = ["--ros-args", "-p", "mode:=real_time", "-p", "use_sim_time:=false"]
    try:
        with busy_cores():
            processes["sim"] = start("sim", ["sim_node", *real_time, "-p", "duration:=2.0"], tmp_path)
            processes["controller"] = start("controller", ["controller_node", *real_time], tmp_path)
            processes["ik"] = start("ik", ["ik_node", "--ros-args", "-p", "use_sim_time:=false"], tmp_path)
            processes["sim"].wait(timeout=180)
        processes["recorder"].send_signal(signal.SIGINT)
        processes["recorder"].wait(timeout=60)
    finally:
        stop_processes(processes.values())
    stamps, checkpoints = recorded(bag)
    # the simulator's own count, from its last line: 2000 steps, or where real time under
    # this load lost the object (README: "Driving a ros2_control robot")
    sim_log = (tmp_path / "sim.log").read_text(errors="replace")
    if processes["sim"].returncode == 0:
        assert "finished: 2.000 s simulated" in sim_log
        steps = STATES - 1
    else:
        assert processes["sim"].returncode == 2, sim_log[-2000:]
        diverged = re.search(r"integration diverged at t = ([0-9.]+) s", sim_log)
        steps = round(float(diverged.group(1)) / 1e-3)
    assert checkpoints[-1][1] == steps
    report = missed_record(bag)
    for topic in SIMULATOR_TOPICS & set(stamps):
        # the count the module docstring of coop_bag.losses defines, from the bag
        first = stamps[topic][0]
        start_stamp, start_steps = next((s, k) for s, k in checkpoints if s >= first)
        last_stamp, last_steps = checkpoints[-1]
        ordered = sorted(stamps[topic])
        received = bisect_right(ordered, last_stamp) - bisect_left(ordered, start_stamp)
        assert report[topic]["expected"] == last_steps - start_steps + 1, topic
        assert report[topic]["received"] == received, topic
        assert report[topic]["missed"] == last_steps - start_steps + 1 - received, topic
        assert "grid_gaps" not in report[topic]                   # wall-clock stamps
    clock = sorted(stamps["/clock"])                               # simulated time: on the grid
    assert report["/clock"]["grid_gaps"] == (clock[-1] - clock[0]) // 1_000_000 + 1 - len(set(clock))
    log = (tmp_path / "recorder.log").read_text()
    line = next(line for line in log.splitlines() if "closed:" in line)
    lost = {topic: missed_count(entry) for topic, entry in report.items() if missed_count(entry)}
    assert line.endswith("nothing missed (7 topics checked)" if not lost else
                         "missed " + ", ".join(f"{t} {n}" for t, n in sorted(lost.items()))), line
