"""Loop settings (coop_model.loop_settings, applied by coop_ros.runtime.run_node):
``thread_priority`` (SCHED_FIFO), ``lock_memory`` (mlockall) and ``cpu_affinity`` of the
simulator and the controller.

Every setting is applied in a child process (the test process is never changed) and
read back from the kernel: the spinning thread's policy and priority
(os.sched_getscheduler/os.sched_getparam of its thread id), its cores, the process's
VmLck; DDS's threads keep the default policy.  Where a setting is not permitted, one
warning line and a node that runs; a bad value, one line and exit 1 at start.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from coop_model import schema
from coop_model.loop_settings import (LoopSettings, apply_loop_settings, format_cpu_list,
                                      machine_cpus, parse_cpu_list)
from coop_model.parameters import ParameterError

VENV_BIN = Path(sys.executable).parent
#: the core the tests pin to: the last one of this machine
CORE = machine_cpus()[-1]
SETTINGS = ["-p", "thread_priority:=50", "-p", "lock_memory:=true", "-p", f"cpu_affinity:='{CORE}'"]
ENV = dict(os.environ, RCUTILS_LOGGING_BUFFERED_STREAM="0")


def _fifo_permitted() -> bool:
    """Whether this machine lets a process of this user take SCHED_FIFO and lock its memory
    (probed in a child, which exits at once)."""
    probe = ("import os, ctypes; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1)); "
             "assert ctypes.CDLL(None, use_errno=True).mlockall(3) == 0")
    return subprocess.run([sys.executable, "-c", probe], capture_output=True, timeout=60).returncode == 0


privileged = pytest.mark.skipif(not _fifo_permitted(), reason="SCHED_FIFO or mlockall not permitted here")


def _threads(pid: int) -> list[dict]:
    """Every thread of ``pid``: its id, name, policy, priority and cores."""
    out = []
    for tid in sorted(int(t) for t in os.listdir(f"/proc/{pid}/task")):
        try:
            out.append({"tid": tid, "name": Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip(),
                        "policy": os.sched_getscheduler(tid) & ~os.SCHED_RESET_ON_FORK,
                        "priority": os.sched_getparam(tid).sched_priority,
                        "cores": sorted(os.sched_getaffinity(tid))})
        except (OSError, FileNotFoundError):
            continue        # a thread that just ended
    return out


def _vm_lck_kb(pid: int) -> int:
    line = next(l for l in Path(f"/proc/{pid}/status").read_text().splitlines() if l.startswith("VmLck:"))
    return int(line.split()[1])


def _wait_for_line(log: Path, text: str, process: subprocess.Popen, timeout: float = 90.0) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        content = log.read_text() if log.exists() else ""
        if text in content:
            return content
        if process.poll() is not None:
            raise AssertionError(f"the node exited ({process.returncode}) before {text!r}:\n{content}")
        time.sleep(0.05)
    raise AssertionError(f"no {text!r} within {timeout} s:\n{log.read_text()}")


# -- the module, ROS-free ---------------------------------------------------------------

def test_cpu_lists_parse_and_format_as_the_kernel_writes_them():
    assert parse_cpu_list("") == []
    assert parse_cpu_list("1,0") == [0, 1]
    assert parse_cpu_list(" 0-2 , 5") == [0, 1, 2, 5]
    assert format_cpu_list([5, 0, 1, 2]) == "0-2,5"
    for bad in ("x", "1-0", "0,,1", "-1", "1.5"):
        with pytest.raises(ValueError):
            parse_cpu_list(bad)


def test_the_defaults_change_nothing():
    settings = LoopSettings.from_parameters(schema.defaults("coop_sim"))
    assert settings == LoopSettings() and not settings.requested
    assert apply_loop_settings(0, False, []) == []


def test_a_priority_outside_0_to_99_is_a_value_error():
    for bad in (-1, 100, 50.0, True):
        with pytest.raises(ValueError, match="thread_priority"):
            apply_loop_settings(bad, False, [])


@pytest.mark.parametrize("section", ["coop_sim", "coop_controller"])
def test_the_schema_declares_the_settings_once_on_the_simulator_and_the_controller(section):
    declared = {p.name: p for p in schema.NODES[section]}
    assert declared["thread_priority"].kind == "integer" and declared["thread_priority"].default == 0
    assert declared["lock_memory"].default is False and declared["cpu_affinity"].default == ""
    assert all(section not in declared[name].mutable_on for name in LoopSettings.NAMES)
    assert declared["thread_priority"] is schema.lookup("coop_controller", "thread_priority")


def test_the_schema_refuses_bad_values_naming_them():
    for values, rule in (({"thread_priority": 120}, r"must lie in \[0, 99\], got 120"),
                         ({"thread_priority": -1}, r"must lie in \[0, 99\]"),
                         ({"thread_priority": 5.0}, "must be an integer"),
                         ({"cpu_affinity": "abc"}, "must list cores"),
                         ({"cpu_affinity": str(CORE + 1)}, f"names core\\(s\\) {CORE + 1} that this machine does not have")):
        with pytest.raises(ParameterError, match=f"'{next(iter(values))}' {rule}"):
            schema.validate("coop_sim", values, complete=False)
    assert schema.validate("coop_sim", {"cpu_affinity": format_cpu_list(machine_cpus())},
                           complete=False)


def test_spin_until_refuses_a_polling_timeout():
    from coop_ros.runtime import spin_until
    with pytest.raises(ValueError, match="timeout > 0"):
        spin_until(None, lambda: True, timeout=0.0)


# -- applied in a child process ---------------------------------------------------------

CHILD = textwrap.dedent("""
    import json, os, threading, time
    from coop_model.loop_settings import apply_loop_settings, locked_memory_kb
    started = threading.Event(); release = threading.Event()
    def idle():
        started.set(); release.wait()
    before = threading.Thread(target=idle); before.start(); started.wait()
    warnings = apply_loop_settings(50, True, [{core}])
    started.clear()
    after = threading.Thread(target=idle); after.start(); started.wait()
    def read(thread_id):
        return {{"policy": os.sched_getscheduler(thread_id), "priority": os.sched_getparam(thread_id).sched_priority,
                 "cores": sorted(os.sched_getaffinity(thread_id))}}
    print(json.dumps({{"warnings": warnings, "main": read(threading.get_native_id()),
                      "before": read(before.native_id), "after": read(after.native_id),
                      "vm_lck_kb": locked_memory_kb(), "all_cores": sorted(os.sched_getaffinity(before.native_id))}}))
    release.set()
""")


@privileged
def test_apply_changes_the_calling_thread_only_and_locks_the_process_memory():
    result = subprocess.run([sys.executable, "-c", CHILD.format(core=CORE)], capture_output=True,
                            text=True, timeout=60, env=ENV)
    assert result.returncode == 0, result.stderr
    got = json.loads(result.stdout)
    assert got["warnings"] == []
    assert got["main"] == {"policy": os.SCHED_FIFO, "priority": 50, "cores": [CORE]}
    # a thread that existed (as DDS's do when run_node applies them) keeps the defaults
    assert got["before"] == {"policy": os.SCHED_OTHER, "priority": 0, "cores": machine_cpus()}
    # one started afterwards by the spinning thread inherits them (the executor's timer thread)
    assert got["after"] == got["main"]
    assert got["vm_lck_kb"] > 0


@privileged
@pytest.mark.parametrize("exe", ["sim_node", "controller_node"])
def test_a_node_process_runs_its_spinning_thread_with_the_settings_and_dds_threads_without(tmp_path, exe):
    log = tmp_path / "node.log"
    args = ["-p", "mode:=real_time", "-p", "use_sim_time:=false", *SETTINGS]
    if exe == "sim_node":      # alone: it steps on its fallback rather than wait for a controller
        args += ["-p", "duration:=3.0", "-p", "wait_for_controller:=false"]
    with log.open("w") as err:
        process = subprocess.Popen([str(VENV_BIN / exe), "--ros-args", *args], stdin=subprocess.DEVNULL,
                                   stdout=subprocess.DEVNULL, stderr=err, env=ENV)
    try:
        text = _wait_for_line(log, "loop settings:", process)
        time.sleep(0.3)        # the first spins start the executor's timer thread
        threads = _threads(process.pid)
        locked = _vm_lck_kb(process.pid)
    finally:
        if process.poll() is None and exe == "controller_node":
            process.send_signal(signal.SIGINT)
        try:
            code = process.wait(timeout=60)
        except subprocess.TimeoutExpired:       # never left behind, even by a failing test
            process.kill()
            process.wait()
            raise
    assert f"spinning thread SCHED_FIFO 50, cores {CORE}" in text
    assert "[WARN]" not in text
    main = next(t for t in threads if t["tid"] == process.pid)
    assert (main["policy"], main["priority"], main["cores"]) == (os.SCHED_FIFO, 50, [CORE])
    dds = [t for t in threads if t["name"].startswith("dds.")]
    assert dds, [t["name"] for t in threads]
    assert all((t["policy"], t["cores"]) == (os.SCHED_OTHER, machine_cpus()) for t in dds), dds
    # only the spinning thread and what it started (the executor's timer threads) are real time
    fifo = [t for t in threads if t["policy"] == os.SCHED_FIFO]
    assert len(fifo) <= 3 and not any(t["name"].startswith("dds.") for t in fifo), fifo
    assert locked > 0
    assert code == 0, log.read_text()


#: runs the node with neither CAP_SYS_NICE nor CAP_IPC_LOCK and no rtprio or memlock allowance
UNPRIVILEGED = textwrap.dedent("""
    import ctypes, os, resource, sys
    libc = ctypes.CDLL(None, use_errno=True)
    for capability in (23, 14):          # CAP_SYS_NICE, CAP_IPC_LOCK: out of the bounding set
        libc.prctl(24, capability, 0, 0, 0)   # PR_CAPBSET_DROP (fails harmlessly when not root)
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
    resource.setrlimit(resource.RLIMIT_MEMLOCK, (65536, 65536))
    os.execv(sys.argv[1], sys.argv[1:])
""")


def test_settings_not_permitted_are_one_warning_each_and_the_node_runs():
    result = subprocess.run([sys.executable, "-c", UNPRIVILEGED, str(VENV_BIN / "sim_node"), "--ros-args",
                             "-p", "mode:=real_time", "-p", "use_sim_time:=false", "-p", "duration:=0.5",
                             "-p", "wait_for_controller:=false", *SETTINGS], capture_output=True, text=True, timeout=120, env=ENV)
    assert result.returncode == 0, result.stderr
    warnings = [line for line in result.stderr.splitlines() if "[WARN]" in line]
    assert len(warnings) == 2, result.stderr
    assert "thread_priority 50: not permitted (EPERM" in warnings[1 if "lock_memory" in warnings[0] else 0]
    assert any("lock_memory: not permitted (ENOMEM" in w and "CAP_IPC_LOCK" in w for w in warnings)
    assert any("CAP_SYS_NICE" in w and "running at normal priority" in w for w in warnings)
    assert f"spinning thread SCHED_OTHER, cores {CORE}, 0 MB locked" in result.stderr
    assert "finished: 0.500 s simulated" in result.stderr


BAD = [("sim_node", "thread_priority:=120", "'thread_priority' (-p) must lie in [0, 99], got 120"),
       ("controller_node", "thread_priority:=50.0", "'thread_priority' (-p) must be a"),
       ("sim_node", f"cpu_affinity:='{CORE + 1}'", f"'cpu_affinity' (-p) names core(s) {CORE + 1} that "
                                                   f"this machine does not have"),
       ("controller_node", "cpu_affinity:=0;1", "'cpu_affinity' (-p) must list cores"),
       ("controller_node", "lock_memory:=1", "'lock_memory' (-p) must be a")]


@pytest.mark.parametrize("exe, assignment, message", BAD, ids=[b[1] for b in BAD])
def test_a_bad_setting_is_one_line_and_exit_1_at_start(exe, assignment, message):
    result = subprocess.run([str(VENV_BIN / exe), "--ros-args", "-p", assignment], capture_output=True,
                            text=True, timeout=120, env=ENV)
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: parameter {message}"), result.stderr


# -- never in the test process ----------------------------------------------------------

def test_a_node_created_in_process_is_not_given_its_settings(context):
    import threading
    from rclpy.parameter import Parameter
    from coop_ros.runtime import make_executor, spin_until
    from coop_sim.sim_node import SimNode
    before = (os.sched_getscheduler(0), sorted(os.sched_getaffinity(0)))
    node = SimNode(context=context, parameter_overrides=[
        Parameter("autostart", value=False), Parameter("thread_priority", value=50),
        Parameter("lock_memory", value=True), Parameter("cpu_affinity", value=str(CORE))])
    executor = make_executor(context)
    executor.add_node(node)
    ends = time.monotonic() + 0.3
    spin_until(executor, lambda: time.monotonic() > ends, context)
    executor.remove_node(node)
    node.destroy_node()
    assert node.get_parameter("thread_priority").value == 50
    assert (os.sched_getscheduler(0), sorted(os.sched_getaffinity(0))) == before
    assert all(os.sched_getscheduler(t.native_id) == os.SCHED_OTHER
               for t in threading.enumerate() if t.native_id)


def test_an_idle_spinning_thread_at_real_time_priority_sleeps():
    """spin_until waits in spin_once(timeout), a blocking wait: a second of an idle loop
    at SCHED_FIFO costs its thread (almost) no CPU; a poll would cost the whole second."""
    child = textwrap.dedent("""
        import json, os, time, rclpy
        from rclpy.node import Node
        from coop_model.loop_settings import apply_loop_settings
        from coop_ros.runtime import make_executor, spin_until
        rclpy.init()
        node = Node("idle_probe")
        executor = make_executor(); executor.add_node(node)
        warnings = apply_loop_settings(50 if {privileged} else 0, False, [])
        cpu, wall = time.thread_time(), time.monotonic()
        spin_until(executor, lambda: time.monotonic() - wall > 1.0)
        print(json.dumps({{"cpu_s": time.thread_time() - cpu, "wall_s": time.monotonic() - wall,
                          "policy": os.sched_getscheduler(0), "warnings": warnings}}))
        executor.remove_node(node); node.destroy_node(); rclpy.shutdown()
    """).format(privileged=_fifo_permitted())
    result = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True, timeout=120, env=ENV)
    assert result.returncode == 0, result.stderr
    got = json.loads(result.stdout.strip().splitlines()[-1])
    assert got["wall_s"] >= 1.0
    assert got["cpu_s"] < 0.1, got
