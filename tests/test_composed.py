"""Real time, composed: the nodes in one process as a user starts them.

- ``coop_host sim ik controller --ros-args -p mode:=real_time ...``, with ``coop_bag
  record`` beside it: the host ends by itself (status 0) with the simulator's summary,
  the motion (``start_delay`` 0.5 s after the IK's plan is out, as the README says for
  real time) starts after the simulator (no soft start), every state is answered, the object
  reaches the goal (read back from the bag with rosbags).
- ``case_study run --mode real_time``, in this process's graph (with ``--record`` too:
  the recorder a process of its own, every state in the bag) and with ``--processes``:
  the run passes its verdict; composed, with the motion starting when the simulator
  does and no missed command (one process per node, under the load of a parallel test
  run, the controller may fall behind at first, take control with a soft start and miss
  periods: the verdict then allows them).
- A bad node name, a node named twice, a ``-p`` no hosted node declares, and nodes of
  one thread asking for different cores: one line, status 1, nothing runs.
- ``-p`` reaches every hosted node that declares it; the loop settings of the hosted
  nodes are the one spinning thread's (``LoopSettings.merged``).
"""
from __future__ import annotations

import math
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest

from coop_bringup.processes import stop_processes
from coop_model.loop_settings import LoopSettings
from test_by_hand import GOAL, last_pose_and_state_count, start, venv_executable
from test_loop_settings import CORE, _wait_for_line, privileged

REAL_TIME = ["-p", "mode:=real_time", "-p", "use_sim_time:=false"]


@pytest.mark.alone            # real time on the wall clock: not under another test's load
def test_coop_host_runs_the_graph_in_real_time_and_ends_by_itself(tmp_path):
    bag = tmp_path / "bag"
    recorder = start("recorder", ["coop_bag", "record", "--output", str(bag), "--law",
                                  "object_space", "--duration", "2.0"], tmp_path)
    processes = [recorder]
    try:
        time.sleep(2.0)
        host = start("host", ["coop_host", "sim", "ik", "controller", "--ros-args", *REAL_TIME,
                              "-p", "duration:=2.0", "-p", "control_law:=object_space",
                              "-p", "start_delay:=0.5"], tmp_path)
        processes.append(host)
        assert host.wait(timeout=240) == 0, (tmp_path / "host.log").read_text(errors="replace")[-3000:]
        time.sleep(0.5)
        recorder.send_signal(signal.SIGINT)
        recorder.wait(timeout=60)
    finally:
        stop_processes(processes)
    log = (tmp_path / "host.log").read_text(errors="replace")
    (summary,) = [line for line in log.splitlines() if "finished:" in line]
    assert "[coop_sim]" in summary and "2.000 s simulated" in summary, summary
    assert ", 0 missed, 0 rejected, 0 saturated" in summary, summary
    assert "soft start" not in log, log[-3000:]          # the motion started with the run
    assert "real_time simulation" in log and "real_time controller" in log
    pose, states = last_pose_and_state_count(bag)
    assert math.dist(pose, GOAL) < 1e-3, pose
    assert states > 1900, (tmp_path / "recorder.log").read_text(errors="replace")[-2000:]


@pytest.mark.alone            # real time on the wall clock: not under another test's load
@pytest.mark.parametrize("processes, recorded", [(False, False), (False, True), (True, False)],
                         ids=["composed", "composed_recorded", "processes"])
def test_case_study_run_in_real_time_passes_with_the_motion_starting_with_the_run(
        tmp_path, processes, recorded):
    argv = [str(venv_executable("case_study")), "run", "--mode", "real_time", "--law", "object_space"]
    if processes:      # one process per node misses some periods on these shared cores
        argv += ["--processes", "--max-missed-commands", "1000"]
    if recorded:       # the recorder is a process of its own: the loop misses nothing
        argv += ["--record", str(tmp_path / "bag")]
    result = subprocess.run(argv, capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL)
    assert result.returncode == 0, result.stderr[-3000:] + result.stdout[-1000:]
    line = result.stdout.strip().splitlines()[-1]
    assert line.startswith("case study (object_space): 2.000 s simulated") and line.endswith(": passed")
    if not processes:     # one thread: the controller answers every tick, from the first
        assert "missed" not in line, line
        assert "soft start" not in result.stderr, result.stderr[-3000:]
    if recorded:
        assert f"messages to {tmp_path / 'bag'}; nothing missed" in result.stderr, result.stderr[-3000:]
        pose, states = last_pose_and_state_count(tmp_path / "bag")
        assert states == 2001 and math.dist(pose, GOAL) < 1e-3, (pose, states)


@pytest.mark.alone            # real time on the wall clock: not under another test's load
def test_a_real_time_run_whose_recorder_dies_ends_at_once_naming_recover(tmp_path):
    bag = tmp_path / "bag"
    log = tmp_path / "run.log"
    with log.open("w") as err:
        run = subprocess.Popen([str(venv_executable("case_study")), "run", "--mode", "real_time",
                                "--law", "object_space", "--duration", "30", "--record", str(bag)],
                               stdout=subprocess.PIPE, stderr=err, text=True, stdin=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 240
        while not (start := re.search(r"reference published: \d+ samples from t = ([\d.]+) s",
                                      log.read_text(errors="replace"))):
            assert run.poll() is None and time.monotonic() < deadline, log.read_text(errors="replace")[-3000:]
            time.sleep(0.2)
        time.sleep(max(0.0, float(start.group(1)) - time.time()) + 1.0)     # 1 s into the motion
        recorder = subprocess.run(["pgrep", "-f", f"coop_bag record --output={bag}"],
                                  capture_output=True, text=True).stdout.split()
        assert len(recorder) == 1, recorder
        killed = time.monotonic()
        subprocess.run(["kill", "-9", recorder[0]], check=True)
        assert run.wait(timeout=60) == 2
        assert time.monotonic() - killed < 15.0          # not at the end of the 30 s run
    finally:
        stop_processes([run])
    text = log.read_text(errors="replace")
    assert "run failed: recording failed at t = " in text, text[-3000:]
    assert f"coop_bag record exited with code -9 (coop_bag recover {bag} rebuilds what it wrote)" in text


def test_the_runners_recorder_command_attaches_each_value_and_has_its_own_namespace(tmp_path):
    from coop_bringup.run_options import RunOptions
    from coop_bringup.runs import RECORDER_NAMESPACE, recorder_command
    options = RunOptions("object_space", 2.0, None, None, 1.0, "joint_space", None, mode="real_time")
    argv = recorder_command(options, Path("-bag"), tmp_path / "parameters.yaml")
    assert argv[1:] == ["record", "--output=-bag", "--law=object_space", "--duration=2.0",
                        f"--params-file={tmp_path / 'parameters.yaml'}", "--switch-at=1.0",
                        "--switch-to=joint_space", "--ros-args", "-r", f"__ns:={RECORDER_NAMESPACE}"]
    assert (tmp_path / "parameters.yaml").read_text() == options.parameters_yaml()
    lock_step = RunOptions("object_space", 2.0, None, None, None, None, None)
    argv = recorder_command(lock_step, Path("bag"), tmp_path / "parameters.yaml")
    assert argv[-4:] == ["--use-sim-time", "--ros-args", "-r", f"__ns:={RECORDER_NAMESPACE}"]


@pytest.mark.parametrize("argv, message", [
    ([], "no node to host"),
    (["sim", "planner"], "unknown node 'planner'"),
    (["sim", "controller", "sim"], "a node is named twice: sim controller sim"),
    (["sim", "ik", "--ros-args", "-p", "kp:=[1.0]"],
     "unknown parameter 'kp': none of the hosted nodes (coop_sim, coop_ik) declares it ("),
    (["sim", "ik", "--ros-args", "-p", "duraton:=1.0"],
     "unknown parameter 'duraton': none of the hosted nodes (coop_sim, coop_ik) declares it "
     "(did you mean 'duration'?)"),
    (["sim", "controller", "--ros-args", "-p", "control_law:=nope"],
     "parameter 'control_law': unknown control law 'nope'"),
    (["sim", "ik", "--ros-args", "-p", "mode:=real_time"],
     "a real-time simulator stamps its states on the wall clock: the IK must not follow /clock"),
    (["sim", "controller", "--ros-args", "-r", "__node:=foo"],
     "-r __node:=foo would give every hosted node that name"),
    (["sim", "--ros-args", "-p", "duration:=-1.0"], "'duration' (-p) must"),
    (["sim", "controller", "--ros-args", "-p", "coop_ik:goal_pose:=[0.3, 0.3, 0.0]"],
     "-p coop_ik:goal_pose: names node 'coop_ik', but this process runs only coop_sim and "
     "coop_controller"),
    (["sim", "controller", "--ros-args", "-p", "coop_controller:duration:=1.0"],
     "-p coop_controller:duration: unknown parameter 'duration' of coop_controller"),
    (["sim", "controller", "--ros-args", "-p", "coop_sim:duration:=-1.0"], "'duration' (-p) must"),
    (["sim", "controller", "--ros-args", "-r", "coop_sim:__node:=s2", "-p", "s2:duration:=-1.0"],
     "'duration' (-p) must"),
    (["sim", "controller", "--ros-args", "-r", "coop_sim:__node:=coop_controller"],
     "two hosted nodes would run as 'coop_controller'"),
], ids=["none", "unknown", "twice", "undeclared_p", "misspelt_p", "unknown_law", "ik_on_clock", "rename_all",
        "bad_value", "scoped_to_a_node_not_hosted", "scoped_to_a_node_lacking_it", "scoped_bad_value",
        "scoped_to_a_renamed_node", "renamed_as_another"])
def test_a_bad_host_command_line_is_one_line_and_status_1(argv, message):
    result = subprocess.run([str(venv_executable("coop_host")), *argv], capture_output=True,
                            text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr


@pytest.mark.parametrize("sections, message", [
    ({"coop_sim": "cpu_affinity: '0'", "coop_controller": "cpu_affinity: '1'"},
     "cpu_affinity differs between nodes spun by one thread (coop_sim '0', coop_controller '1')"),
    ({"coop_sim": "mode: real_time"},
     "the simulator runs real_time and the controller lock_step: give both the same mode"),
], ids=["cores", "modes"])
def test_hosted_nodes_that_cannot_share_one_thread_are_refused_before_any_starts(tmp_path, sections,
                                                                                 message):
    path = tmp_path / "host.yaml"
    path.write_text("".join(f"{section}:\n  ros__parameters:\n    {line}\n"
                            for section, line in sections.items()))
    result = subprocess.run([str(venv_executable("coop_host")), "sim", "controller", "--ros-args",
                             "--params-file", str(path)], capture_output=True, text=True,
                            timeout=120, stdin=subprocess.DEVNULL)
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr     # no node said it started


def _host_until(tmp_path, argv: list[str], text: str) -> str:
    """``coop_host ARGV`` until its log shows ``text``, then Ctrl-C: it exits 0; its log."""
    host = start("host", ["coop_host", *argv], tmp_path)
    try:
        _wait_for_line(tmp_path / "host.log", text, host, timeout=180.0)
        host.send_signal(signal.SIGINT)
        assert host.wait(timeout=60) == 0
    finally:
        stop_processes([host])
    return (tmp_path / "host.log").read_text(errors="replace")


def test_a_p_reaches_every_hosted_node_that_declares_it(tmp_path):
    """``-p mode:=real_time`` sets the simulator's and the controller's (the IK has no
    ``mode``): both say so at start; the host is stopped with Ctrl-C and exits 0."""
    text = _host_until(tmp_path, ["controller", "ik", "sim", "--ros-args", *REAL_TIME,
                                  "-p", "autostart:=false"], "real_time simulation")
    assert "real_time controller" in text and "waiting for ~/start" in text, text


def test_merged_loop_settings_take_the_highest_priority_any_lock_and_the_shared_cores():
    sim = LoopSettings(thread_priority=50, lock_memory=False, cpu_affinity=(0,))
    controller = LoopSettings(thread_priority=70, lock_memory=True, cpu_affinity=())
    assert LoopSettings.merged({"coop_sim": sim, "coop_controller": controller}) == \
        LoopSettings(70, True, (0,))
    assert LoopSettings.merged({"coop_ik": LoopSettings()}) == LoopSettings()
    with pytest.raises(ValueError, match=r"coop_sim '0', coop_controller '1'"):
        LoopSettings.merged({"coop_sim": sim, "coop_controller": LoopSettings(cpu_affinity=(1,))})


def test_a_real_time_simulator_waits_for_its_controller_before_its_first_state(tmp_path):
    """As in lock-step (``wait_for_controller``, default true): alone, it says what it
    waits for and does not step; with ``wait_for_controller:=false`` it runs its
    duration on the fallback."""
    waiting = start("waiting", ["sim_node", "--ros-args", *REAL_TIME, "-p", "duration:=0.2"], tmp_path)
    log = tmp_path / "waiting.log"
    try:
        _wait_for_line(log, "waiting for a controller on effort_commands", waiting, timeout=120.0)
        time.sleep(1.0)                 # five times its duration: it has not run
        assert waiting.poll() is None
    finally:
        stop_processes([waiting])
    assert "finished:" not in log.read_text(errors="replace")
    alone = subprocess.run([str(venv_executable("sim_node")), "--ros-args", *REAL_TIME,
                            "-p", "duration:=0.2", "-p", "wait_for_controller:=false"],
                           capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert alone.returncode == 0 and "finished: 0.200 s simulated" in alone.stderr, alone.stderr[-2000:]


@privileged
def test_the_hosted_nodes_loop_settings_are_the_spinning_threads(tmp_path):
    """The simulator asks for priority 50 on the last core, the controller for locked
    memory: the one thread runs SCHED_FIFO 50 there, the process's memory locked."""
    path = tmp_path / "loop.yaml"
    path.write_text(f"coop_sim:\n  ros__parameters:\n    thread_priority: 50\n    cpu_affinity: '{CORE}'\n"
                    "coop_controller:\n  ros__parameters:\n    lock_memory: true\n")
    text = _host_until(tmp_path, ["sim", "controller", "--ros-args", "--params-file", str(path),
                                  "-p", "autostart:=false"], "loop settings:")
    (line,) = [line for line in text.splitlines() if "loop settings:" in line]
    assert f"spinning thread SCHED_FIFO 50, cores {CORE}, " in line, line
    assert line.endswith("MB locked (for coop_sim, coop_controller)") and " 0 MB locked" not in line, line
    assert "[WARN]" not in text
