"""`coop_bag record` as a subprocess: SIGINT / SIGTERM finish the bag; after SIGKILL the
completed chunks survive and `coop_bag recover` makes a complete bag of them."""
from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import pytest

import rclpy
from mcap.records import Message
from mcap.stream_reader import StreamReader
from std_msgs.msg import UInt32

from test_bag_helpers import COOP_BAG, ros_env, rosbags_read, spinning, wait_for

TOPIC = "/test/counter"
COUNT = 400


def _record_and_publish(context, out: Path, *extra: str) -> subprocess.Popen:
    """Start `coop_bag record`, publish COUNT counters once it subscribed, let it write."""
    proc = subprocess.Popen([COOP_BAG, "record", "-o", str(out), "--topics", TOPIC, *extra],
                            env=ros_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    node = rclpy.create_node("bag_signal_publisher", context=context)
    pub = node.create_publisher(UInt32, TOPIC, 10)
    try:
        with spinning(context, node):
            assert wait_for(lambda: pub.get_subscription_count() > 0, 20), proc.poll()
            for k in range(COUNT):
                pub.publish(UInt32(data=k))
                time.sleep(0.0005)
            time.sleep(1.0)  # let the recorder take and queue everything
    finally:
        node.destroy_node()
    return proc


def _finish(proc: subprocess.Popen, signum: int) -> tuple[int, str]:
    proc.send_signal(signum)
    _out, err = proc.communicate(timeout=20)
    return proc.returncode, err.decode()


def test_sigint_during_recording_leaves_a_complete_bag(context, tmp_path):
    out = tmp_path / "interrupted"
    rc, err = _finish(_record_and_publish(context, out), signal.SIGINT)
    assert rc == 0, err
    counts, decoded, *_ = rosbags_read(out)
    assert [m.data for m in decoded[TOPIC]] == list(range(COUNT))
    assert (out / "metadata.yaml").exists()


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP], ids=["sigterm", "sighup_terminal_closed"])
def test_sigterm_or_the_terminal_closing_during_recording_leaves_a_complete_bag(context, tmp_path, signum):
    out = tmp_path / "terminated"
    rc, err = _finish(_record_and_publish(context, out), signum)
    assert rc == 0, err
    counts, *_ = rosbags_read(out)
    assert counts[TOPIC] == COUNT


def _messages_in_complete_chunks(path: Path) -> list[int]:
    """Independent scan (mcap's stream reader) of a truncated file: the counter values
    of every message it can read before the file ends."""
    values = []
    with path.open("rb") as stream:
        try:
            for record in StreamReader(stream).records:
                if isinstance(record, Message):
                    values.append(int.from_bytes(record.data[4:8], "little"))
        except Exception:  # noqa: BLE001 - the truncated tail
            pass
    return values


def test_sigkill_then_recover_gives_every_message_of_the_completed_chunks(context, tmp_path):
    out = tmp_path / "killed"
    # Small chunks, no time-based flush: the last partial chunk is lost, earlier ones not.
    proc = _record_and_publish(context, out, "--chunk-size", "2048", "--chunk-interval", "1000")
    _finish(proc, signal.SIGKILL)
    mcap_file = next(out.glob("*.mcap"))
    survivors = _messages_in_complete_chunks(mcap_file)
    assert 0 < len(survivors) < COUNT
    assert not (out / "metadata.yaml").exists()
    result = subprocess.run([COOP_BAG, "recover", str(out)], env=ros_env(), capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    counts, decoded, *_ = rosbags_read(out)
    assert [m.data for m in decoded[TOPIC]] == survivors == list(range(len(survivors)))
    info = subprocess.run([COOP_BAG, "info", str(out)], env=ros_env(), capture_output=True,
                          text=True, timeout=60)
    assert info.returncode == 0 and f'"messages": {len(survivors)}' in info.stdout
