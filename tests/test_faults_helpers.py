"""Shared helpers of the tests/test_faults_*.py modules that run nodes as OS processes
(the installed executables, as ``ros2 run`` would): starting and stopping them, and a
listener node in the test process; and a probe of every node's diagnostics (level,
message, values).  No tests here."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from coop_bringup.processes import stop_processes
from coop_ros.runtime import make_executor
from test_bag_helpers import ros_env

VENV_BIN = Path(sys.executable).parent
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


def ros_args(params: dict[str, Any]) -> list[str]:
    args = ["--ros-args"]
    for name, value in params.items():
        text = str(value).lower() if isinstance(value, bool) else repr(value)
        args += ["-p", f"{name}:={text}"]
    return args


def start_node(exe: str, params: dict[str, Any], log_dir: Path) -> subprocess.Popen:
    """Start an installed node executable; its output goes to ``log_dir/exe.log``."""
    log = (log_dir / f"{exe}.{time.monotonic_ns()}.log").open("wb")
    return subprocess.Popen([str(VENV_BIN / exe), *ros_args(params)], env=ros_env(),
                            stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT)


class Listener(Node):
    """The test's node: the simulator's diagnostics (with level and wall receive time;
    they carry the object pose, so that the test does not load the simulator with a
    1 kHz subscriber), an effort publisher and the simulator's Trigger services."""

    def __init__(self, context) -> None:
        super().__init__("fault_listener", context=context)
        self.diagnostics: list[tuple[float, int, int, dict[str, str]]] = []  # (wall, stamp ns, level, values)
        self.create_subscription(DiagnosticArray, "diagnostics", self._on_diagnostics, RELIABLE)
        self.effort = self.create_publisher(JointState, "effort_commands", RELIABLE)
        self.triggers = {name: self.create_client(Trigger, f"/coop_sim/{name}")
                         for name in ("start", "emergency_stop", "release")}

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == "coop_sim":
                stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                self.diagnostics.append((time.monotonic(), stamp, status.level,
                                         {kv.key: kv.value for kv in status.values}))

    def last(self) -> dict[str, str]:
        return self.diagnostics[-1][3] if self.diagnostics else {}

    def steps(self) -> int:
        return int(self.last().get("steps", "0"))


class StatusProbe(Node):
    """Every node's diagnostics in this process: per status name, the (level,
    message, values) of each message, oldest first."""

    def __init__(self, context, name: str = "status_probe") -> None:
        super().__init__(name, context=context)
        self.statuses: dict[str, list[tuple[bytes, str, dict[str, str]]]] = {}
        self.subscription = self.create_subscription(DiagnosticArray, "diagnostics", self._on_diagnostics,
                                                     RELIABLE)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            self.statuses.setdefault(status.name, []).append(
                (status.level, status.message, {kv.key: kv.value for kv in status.values}))

    def last(self, name: str) -> tuple[bytes, str, dict[str, str]]:
        return self.statuses[name][-1]


class ProcessGraph:
    """Sim, IK and controller as OS processes plus a Listener in this process."""

    def __init__(self, log_dir: Path, sim: dict, ik: dict, controller: dict) -> None:
        self.log_dir = log_dir
        self.params = {"sim_node": {"autostart": False, **sim}, "ik_node": ik,
                       "controller_node": controller}
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.listener = Listener(self.context)
        self.executor = make_executor(self.context)
        self.executor.add_node(self.listener)
        self.processes: dict[str, subprocess.Popen] = {}
        self.started: list[subprocess.Popen] = []

    def launch(self, exe: str) -> subprocess.Popen:
        process = start_node(exe, self.params[exe], self.log_dir)
        self.processes[exe] = process
        self.started.append(process)
        return process

    def spin_until(self, done: Callable[[], bool], timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not done():
            for exe, process in self.processes.items():
                if process.poll() is not None and process.returncode not in (-9,):
                    raise RuntimeError(f"{exe} exited with {process.returncode}: {self.log(exe)}")
            if time.monotonic() > deadline:
                raise TimeoutError(f"{what}: not done after {timeout} s")
            self.executor.spin_once(timeout_sec=0.02)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        self.spin_until(lambda: time.monotonic() >= end, seconds + 5.0, "spin")

    def log(self, exe: str) -> str:
        return "\n".join(p.read_text(errors="replace")[-2000:] for p in self.log_dir.glob(f"{exe}.*.log"))

    def call(self, service: str, timeout: float = 30.0):
        client = self.listener.triggers[service]
        self.spin_until(client.service_is_ready, timeout, f"/coop_sim/{service} ready")
        future = client.call_async(Trigger.Request())
        self.spin_until(future.done, timeout, f"/coop_sim/{service}")
        return future.result()

    def up(self, timeout: float = 60.0) -> None:
        """Start all three, wait for discovery and the controller's reference, start the sim."""
        for exe in ("ik_node", "controller_node", "sim_node"):
            self.launch(exe)
        node = self.listener
        self.spin_until(lambda: node.triggers["start"].service_is_ready()
                        and node.count_subscribers("/effort_commands") >= 1
                        and node.count_publishers("/effort_commands") >= 2
                        and node.count_subscribers("/joint_reference") >= 1, timeout, "nodes up")
        self.spin_for(1.0)   # the controller latches the reference (as case_study does)
        assert self.call("start").success

    def close(self) -> None:
        stop_processes(self.started)
        self.executor.remove_node(self.listener)
        self.listener.destroy_node()
        self.executor.shutdown()
        rclpy.try_shutdown(context=self.context)
