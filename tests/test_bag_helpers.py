"""Shared helpers of the tests/test_bag_*.py modules (ROS context, spinning, rosbags) and of
the tests that start a command as from a terminal; no tests."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator

import rclpy
from rclpy.executors import SingleThreadedExecutor

VENV_BIN = Path(sys.executable).parent
COOP_BAG = str(VENV_BIN / "coop_bag")


def like_a_terminal() -> dict:
    """Popen keywords that start a command as a terminal does: in its own process group
    (a Ctrl-C is SIGINT to the group) with SIGINT at its default (an ignored SIGINT, as
    pytest-xdist's workers have it, is inherited, and Python then keeps ignoring it)."""
    return dict(start_new_session=True,
                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def ctrl_c(command: list[str], ready: Callable[[subprocess.Popen], bool], wait: float = 120.0,
           **popen: object) -> subprocess.CompletedProcess:
    """``command`` started as from a terminal (:func:`like_a_terminal`, text output
    captured), its Ctrl-C (SIGINT to its group) once ``ready(process)`` holds (checked
    every 20 ms, for at most ``wait`` s: AssertionError with its output after that), and
    what it printed and returned, with its ``pid`` (its group's); whatever is left of the
    group is killed."""
    process = subprocess.Popen(command, text=True, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, **like_a_terminal(), **popen)
    try:
        deadline = time.monotonic() + wait
        while not ready(process):
            assert process.poll() is None and time.monotonic() < deadline, process.communicate()
            time.sleep(0.02)
        os.killpg(process.pid, signal.SIGINT)
        out, err = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.communicate()
    done = subprocess.CompletedProcess(command, process.returncode, out, err)
    done.pid = process.pid
    return done


def ros_env() -> dict[str, str]:
    """Environment for subprocesses: the session's domain, the venv's ament prefix."""
    env = dict(os.environ)
    env.setdefault("AMENT_PREFIX_PATH", str(VENV_BIN.parent))
    env["PYTHONUNBUFFERED"] = "1"
    return env


@contextmanager
def spinning(context: rclpy.Context, *nodes) -> Iterator[SingleThreadedExecutor]:
    """Spin ``nodes`` on a background executor for the duration of the block."""
    executor = SingleThreadedExecutor(context=context)
    for node in nodes:
        executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    try:
        yield executor
    finally:
        executor.shutdown(timeout_sec=2.0)
        thread.join(timeout=5.0)


def run_cli(*args: str, timeout: float = 60.0, cwd: Path | None = None
            ) -> subprocess.CompletedProcess:
    """``coop_bag ARGS`` in a subprocess (text output captured), in ``cwd`` if given."""
    return subprocess.run([COOP_BAG, *args], env=ros_env(), capture_output=True, text=True,
                          timeout=timeout, cwd=cwd)


def assert_one_line_error(result: subprocess.CompletedProcess, *words: str, code: int = 1) -> str:
    """The command failed with ``code`` and one stderr line holding every one of
    ``words``, without a traceback; returns that line."""
    lines = result.stderr.strip().splitlines()
    assert result.returncode == code, (result.returncode, result.stderr)
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    assert all(word in lines[0] for word in words), (words, lines[0])
    return lines[0]


def wait_for(predicate: Callable[[], bool], timeout: float, period: float = 0.02) -> bool:
    """Poll ``predicate`` until true or ``timeout`` seconds passed."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period)
    return predicate()


def rosbags_read(path: Path) -> tuple[Counter, dict[str, list], dict[str, str], object]:
    """Read a bag with rosbags only: (counts per topic, decoded messages per topic,
    schema (msgtype) per topic, the reader's connections).  Every message is decoded
    with types built from the bag's own ros2msg definitions."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    store = get_typestore(Stores.EMPTY)
    counts: Counter = Counter()
    decoded: dict[str, list] = {}
    with Reader(path) as reader:
        types = {}
        for conn in reader.connections:
            types.update(get_types_from_msg(conn.msgdef.data, conn.msgtype))
        store.register(types)
        for conn, _t, raw in reader.messages():
            decoded.setdefault(conn.topic, []).append(store.deserialize_cdr(raw, conn.msgtype))
            counts[conn.topic] += 1
        schemas = {c.topic: c.msgtype for c in reader.connections}
        connections = list(reader.connections)
    return counts, decoded, schemas, connections
