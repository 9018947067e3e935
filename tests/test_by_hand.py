"""The nodes started by hand, as the README tells a user: ``ik_node``,
``controller_node --ros-args -p control_law:=object_space``, ``sim_node --ros-args -p
duration:=2.0`` and ``coop_bag record``, each its own OS process with only the shipped
parameters, in any order.  The simulator waits for its controller, the run reaches
the goal with no missed command, the simulator ends by itself (status 0) with its
summary line, and the bag holds every one of the 2001 states.  A reference on the
wrong clock is reported loudly."""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

import pytest

from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from coop_bringup.processes import stop_processes

VENV_BIN = Path(sys.executable).parent
GOAL = (0.3, 0.3)

COMMANDS = {
    "ik": ["ik_node"],
    "controller": ["controller_node", "--ros-args", "-p", "control_law:=object_space"],
    "sim": ["sim_node", "--ros-args", "-p", "duration:=2.0"],
}


def venv_executable(name: str) -> Path:
    """Where the venv's install puts an executable (README: "Running the nodes")."""
    return VENV_BIN / name


def start(name: str, argv: list[str], logs: Path, where: Callable[[str], Path] = venv_executable,
          env: dict[str, str] | None = None) -> subprocess.Popen:
    log = (logs / f"{name}.log").open("w")
    return subprocess.Popen([str(where(argv[0])), *argv[1:]], stdin=subprocess.DEVNULL,
                            stdout=log, stderr=subprocess.STDOUT, env=env or dict(os.environ))


def last_pose_and_state_count(bag: Path) -> tuple[tuple[float, float], int]:
    """Read with rosbags (an independent reader): the last object pose, the states."""
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        poses = [c for c in reader.connections if c.topic == "/object/pose"]
        last = None
        for connection, _, raw in reader.messages(connections=poses):
            last = reader.deserialize(raw, connection.msgtype).pose.position
        states = sum(1 for _ in reader.messages(
            connections=[c for c in reader.connections if c.topic == "/joint_states"]))
    return (last.x, last.y), states


def run_by_hand(order: list[str], tmp_path: Path, pause: float = 2.0,
                where: Callable[[str], Path] = venv_executable,
                env: dict[str, str] | None = None) -> dict:
    """Start the nodes in ``order`` (with the recorder first), ``pause`` s apart, from
    ``where`` (the venv, or an install tree with its ``env``); wait for the simulator
    to end by itself; stop the rest."""
    bag = tmp_path / "bag"
    processes = {"recorder": start("recorder", ["coop_bag", "record", "--output", str(bag),
                                                "--law", "object_space", "--duration", "2.0",
                                                "--use-sim-time"], tmp_path, where, env)}
    try:
        for name in order:
            time.sleep(pause)
            processes[name] = start(name, COMMANDS[name], tmp_path, where, env)
        sim = processes["sim"]
        sim.wait(timeout=180)
        time.sleep(0.5)
        processes["recorder"].send_signal(signal.SIGINT)
        processes["recorder"].wait(timeout=60)
    finally:
        stop_processes(processes.values())
    logs = {name: (tmp_path / f"{name}.log").read_text(errors="replace") for name in processes}
    pose, states = last_pose_and_state_count(bag)
    return {"sim_code": sim.returncode, "logs": logs, "pose": pose, "states": states}


@pytest.mark.parametrize("order", [["ik", "controller", "sim"], ["sim", "ik", "controller"],
                                   ["ik", "sim", "controller"]],
                         ids=["readme_order", "simulator_first", "controller_last"])
def test_any_start_order_reaches_the_goal_and_the_simulator_ends_by_itself(tmp_path, order):
    check_run(run_by_hand(order, tmp_path), order)


def check_run(result: dict, order: list[str]) -> None:
    """What a user looks at: the simulator's exit and summary line, the object at the
    goal, and every state in the bag."""
    sim_log = result["logs"]["sim"]
    assert result["sim_code"] == 0, sim_log[-2000:]
    (summary,) = [line for line in sim_log.splitlines() if "finished:" in line]
    assert "2.000 s simulated" in summary and ", 0 missed, 0 rejected," in summary
    assert math.dist(result["pose"], GOAL) < 1e-3, result["pose"]
    if order[0] == "sim":
        assert "waiting for" in sim_log
    assert result["states"] == 2001, result["logs"]["recorder"][-2000:]
    assert "did not acknowledge" not in sim_log      # the recorder confirmed the run's end


def test_a_reference_on_the_wall_clock_is_reported_loudly(tmp_path):
    """The IK told to stamp with wall time on a lock-step (simulated-time) graph."""
    processes = {"ik": start("ik", ["ik_node", "--ros-args", "-p", "use_sim_time:=false"], tmp_path),
                 "controller": start("controller", COMMANDS["controller"], tmp_path),
                 "sim": start("sim", ["sim_node", "--ros-args", "-p", "duration:=0.2"], tmp_path)}
    try:
        processes["sim"].wait(timeout=180)
    finally:
        stop_processes(processes.values())
    log = (tmp_path / "controller.log").read_text(errors="replace")
    errors = [line for line in log.splitlines() if "[ERROR]" in line and "different clocks" in line]
    assert len(errors) == 1, log[-2000:]
    assert "joint_reference covers t = 17" in errors[0] and "stamped t = 0.000 s" in errors[0]


def test_a_second_simulator_against_the_same_ik_and_controller_gives_the_same_run(tmp_path):
    processes = {"ik": start("ik", COMMANDS["ik"], tmp_path),
                 "controller": start("controller", COMMANDS["controller"], tmp_path)}
    try:
        finals = []
        for run in ("first", "second"):
            bag = tmp_path / run
            recorder = start(f"recorder_{run}", ["coop_bag", "record", "--output", str(bag),
                                                 "--use-sim-time"], tmp_path)
            processes[f"recorder_{run}"] = recorder
            time.sleep(2.0)
            sim = processes[f"sim_{run}"] = start(f"sim_{run}", COMMANDS["sim"], tmp_path)
            assert sim.wait(timeout=180) == 0
            time.sleep(0.5)
            recorder.send_signal(signal.SIGINT)
            recorder.wait(timeout=60)
            finals.append(last_pose_and_state_count(bag))
    finally:
        stop_processes(processes.values())
    (first_pose, first_states), (second_pose, second_states) = finals
    assert first_states == second_states == 2001
    assert second_pose == first_pose                     # lock-step: the same run, bit for bit
    assert math.dist(second_pose, GOAL) < 1e-3


def test_the_simulator_refuses_to_run_on_the_clock_it_publishes():
    """``use_sim_time:=true`` on the simulator would wait forever for its own /clock."""
    result = subprocess.run([str(venv_executable("sim_node")), "--ros-args", "-p", "use_sim_time:=true"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "'use_sim_time' must be false on the simulator" in lines[0], result.stderr


def test_ctrl_c_in_the_middle_of_a_run_says_how_far_it_got(tmp_path):
    processes = {"ik": start("ik", COMMANDS["ik"], tmp_path),
                 "controller": start("controller", COMMANDS["controller"], tmp_path),
                 "sim": start("sim", ["sim_node", "--ros-args", "-p", "duration:=60.0"], tmp_path)}
    try:
        deadline = time.monotonic() + 120
        log = tmp_path / "sim.log"
        while "controller found" not in log.read_text(errors="replace") and time.monotonic() < deadline:
            assert processes["sim"].poll() is None, log.read_text(errors="replace")[-2000:]
            time.sleep(0.1)
        time.sleep(0.5)
        processes["sim"].send_signal(signal.SIGINT)
        assert processes["sim"].wait(timeout=60) == 0
    finally:
        stop_processes(processes.values())
    lines = [line for line in log.read_text(errors="replace").splitlines() if "interrupted at t = " in line]
    assert len(lines) == 1, log.read_text(errors="replace")[-2000:]
    assert " s of 60 s: " in lines[0] and " s simulated in " in lines[0] and "finished:" not in lines[0]


def test_closing_the_terminal_stops_a_run_as_ctrl_c_does(tmp_path):
    """SIGHUP (the terminal closed): the simulator, stepping on its own in real time,
    says how far it got and exits 0."""
    sim = start("sim", ["sim_node", "--ros-args", "-p", "mode:=real_time", "-p", "use_sim_time:=false",
                        "-p", "wait_for_controller:=false", "-p", "duration:=60.0"], tmp_path)
    log = tmp_path / "sim.log"
    try:
        deadline = time.monotonic() + 120
        while "real_time simulation" not in log.read_text(errors="replace") and time.monotonic() < deadline:
            assert sim.poll() is None, log.read_text(errors="replace")[-2000:]
            time.sleep(0.1)
        time.sleep(0.5)
        sim.send_signal(signal.SIGHUP)
        assert sim.wait(timeout=60) == 0
    finally:
        stop_processes([sim])
    lines = [line for line in log.read_text(errors="replace").splitlines() if "interrupted at t = " in line]
    assert len(lines) == 1 and " s of 60 s: " in lines[0], log.read_text(errors="replace")[-2000:]


def test_a_second_simulator_on_the_graph_is_reported_by_both(tmp_path):
    """Two simulators on one graph mix their states on joint_states (the controller
    answers both): each says so, once, naming the other."""
    processes = {"ik": start("ik", COMMANDS["ik"], tmp_path),
                 "controller": start("controller", COMMANDS["controller"], tmp_path),
                 "sim_a": start("sim_a", ["sim_node", "--ros-args", "-p", "duration:=60.0"], tmp_path)}
    logs = {name: tmp_path / f"{name}.log" for name in ("sim_a", "sim_b")}
    try:
        time.sleep(1.0)
        processes["sim_b"] = start("sim_b", ["sim_node", "--ros-args", "-p", "duration:=60.0"], tmp_path)
        deadline = time.monotonic() + 120

        def reported(name: str) -> bool:
            return "another node publishes joint_states" in logs[name].read_text(errors="replace")
        while not all(reported(name) for name in logs) and time.monotonic() < deadline:
            assert processes["sim_a"].poll() is None and processes["sim_b"].poll() is None
            time.sleep(0.2)
    finally:
        stop_processes(processes.values())
    for name, log in logs.items():
        lines = [line for line in log.read_text(errors="replace").splitlines()
                 if "another node publishes joint_states" in line]
        assert len(lines) == 1, log.read_text(errors="replace")[-2000:]
        assert "[WARN]" in lines[0] and "/coop_sim (another node of this name)" in lines[0]


#: a subscriber of joint_states that stops itself (SIGSTOP) at its first message; its
#: participant announces a 60 s lease, so the simulator keeps it matched to the end
FROZEN_SUBSCRIBER = """
import os, signal, rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
rclpy.init()
node = Node("frozen_subscriber")
node.create_subscription(JointState, "/joint_states", lambda _: os.kill(os.getpid(), signal.SIGSTOP),
                         QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE), raw=True)
print("ready", flush=True)
rclpy.spin(node)
"""
LONG_LEASE = """<?xml version="1.0" encoding="UTF-8" ?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"><profiles>
  <participant profile_name="frozen" is_default_profile="true"><rtps><builtin><discovery_config>
    <leaseAnnouncement><sec>0</sec><nanosec>250000000</nanosec></leaseAnnouncement>
    <leaseDuration><sec>60</sec><nanosec>0</nanosec></leaseDuration>
  </discovery_config></builtin></rtps></participant>
</profiles></dds>
"""


def test_a_subscriber_that_never_acknowledges_the_end_of_the_run_is_named(tmp_path):
    """The simulator exits once every subscriber holds the run's last messages; one that
    froze mid-run (a recorder stopped in a debugger, a machine overloaded) costs it the
    1 s timeout per topic, and a warning naming the topic, not silence."""
    profile = tmp_path / "long_lease.xml"
    profile.write_text(LONG_LEASE)
    frozen = subprocess.Popen([sys.executable, "-c", FROZEN_SUBSCRIBER], stdin=subprocess.DEVNULL,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              env={**os.environ, "FASTRTPS_DEFAULT_PROFILES_FILE": str(profile)})
    processes = {"frozen": frozen}
    try:
        assert frozen.stdout.readline().strip() == "ready"
        for name in ("ik", "controller", "sim"):
            processes[name] = start(name, COMMANDS[name], tmp_path)
        assert processes["sim"].wait(timeout=180) == 0
        assert frozen.poll() is None            # stopped, not gone: still matched
    finally:
        frozen.kill()                           # SIGINT would wait for a SIGCONT
        stop_processes(processes.values())
    log = (tmp_path / "sim.log").read_text(errors="replace")
    (finished,) = [line for line in log.splitlines() if "finished:" in line]
    assert "2.000 s simulated" in finished
    warnings = [line for line in log.splitlines() if "did not acknowledge" in line]
    assert len(warnings) == 1 and "[WARN]" in warnings[0], log[-2000:]
    assert "a subscriber of /joint_states did not acknowledge the run's last messages within 1 s" \
        in warnings[0]
