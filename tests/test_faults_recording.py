"""Fault injection (issue 6, item 6): ``coop_bag record`` (a subprocess) records a
lock-step case-study graph running in this process and is SIGKILLed mid-run; ``coop_bag
recover`` gives every message up to the last completed chunk, as a contiguous prefix
per topic.  Loss bound: a chunk closes at 768 KiB or every 1 s (--chunk-interval), so
at most the last ~1 s of wall time (or 768 KiB) before the kill is lost.  Bad output
paths are clear errors at start."""
from __future__ import annotations

import signal
import subprocess
import time

import numpy as np
import pytest

from coop_bringup.graph import InProcessGraph
from test_bag_helpers import COOP_BAG, ros_env, rosbags_read

STAMPED = ("/joint_states", "/object/pose", "/object/twist", "/object/internal_wrench",
           "/arm1/tip_wrench", "/arm2/tip_wrench")
KILL_AFTER_S = 3.0


def _stamp_ns(msg) -> int:
    stamp = msg.clock if hasattr(msg, "clock") else msg.header.stamp
    return stamp.sec * 1_000_000_000 + stamp.nanosec


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "bag"
    proc = subprocess.Popen([COOP_BAG, "record", "-o", str(out), "--use-sim-time", "--law", "joint_space"],
                            env=ros_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    g = InProcessGraph(law="joint_space", duration=60.0)
    timeline = []   # (wall, simulated t)
    try:
        g.spin_until(lambda: g.discovered() and g.sim_node.count_subscribers("joint_states") >= 2
                     and g.sim_node.count_subscribers("effort_commands") >= 1
                     and g.sim_node.count_publishers("effort_commands") >= 1, 60.0, "recorder up")
        end = time.monotonic() + 1.0      # the recorder's discovery subscribes the rest
        while time.monotonic() < end:
            g.executor.spin_once(timeout_sec=0.01)
        g.sim_node.start()
        started = time.monotonic()
        while time.monotonic() - started < KILL_AFTER_S:
            g.executor.spin_once(timeout_sec=0.01)
            timeline.append((time.monotonic(), g.sim_node.simulator.t))
        proc.send_signal(signal.SIGKILL)
        killed_at = time.monotonic()
        t_kill = g.sim_node.simulator.t
        proc.communicate(timeout=20)
    finally:
        g.close()
        if proc.poll() is None:
            proc.kill()
    unfinished = not (out / "metadata.yaml").exists()
    recover = subprocess.run([COOP_BAG, "recover", str(out)], env=ros_env(), capture_output=True,
                             text=True, timeout=120)
    counts, decoded, *_ = rosbags_read(out) if recover.returncode == 0 else ({}, {}, None)
    return {"out": out, "recover": recover, "counts": counts, "decoded": decoded, "t_kill": t_kill,
            "killed_at": killed_at, "timeline": np.array(timeline), "unfinished": unfinished}


def test_sigkilled_recording_leaves_an_unfinished_bag_that_recover_completes(killed):
    assert killed["unfinished"]
    assert killed["recover"].returncode == 0, killed["recover"].stderr
    assert (killed["out"] / "metadata.yaml").exists()


@pytest.mark.parametrize("topic", STAMPED + ("/clock",))
def test_recovered_topic_is_a_contiguous_prefix_of_the_run(killed, topic):
    stamps = [_stamp_ns(m) for m in killed["decoded"][topic]]
    assert len(stamps) > 100
    assert stamps == [k * 1_000_000 for k in range(len(stamps))]


def test_recovered_bag_loses_at_most_the_last_chunk_interval(killed):
    """Loss bound: the last recovered joint state was published at most 1 s (chunk
    interval) + 1 s slack for a loaded machine before the kill."""
    last = len(killed["decoded"]["/joint_states"]) - 1
    published = round(killed["t_kill"] * 1e3) + 1
    wall, t = killed["timeline"].T
    at = wall[np.searchsorted(t, last * 1e-3 - 1e-9)]
    lag = killed["killed_at"] - at
    size = next(killed["out"].glob("*.mcap")).stat().st_size
    print(f"\nrecorder SIGKILL after {KILL_AFTER_S} s: {published} joint states published, {last + 1} "
          f"recovered, {published - last - 1} lost ({lag:.2f} s of wall time before the kill); bag "
          f"{size / 1024:.0f} KiB; per topic {dict(killed['counts'])}")
    assert last + 1 <= published
    assert lag <= 2.0


@pytest.mark.parametrize("case", ["existing", "parent_is_a_file"])
def test_record_to_a_bad_output_path_is_a_clear_error_at_start(tmp_path, case):
    if case == "existing":
        target = tmp_path / "taken"
        target.mkdir()
    else:
        (tmp_path / "file").write_text("x")
        target = tmp_path / "file" / "bag"
    result = subprocess.run([COOP_BAG, "record", "-o", str(target)], env=ros_env(), capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 1
    assert str(target if case == "existing" else target.parent) in result.stderr, result.stderr
    assert result.stderr.startswith("coop_bag record: error: ")
