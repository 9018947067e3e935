"""`coop_bag recover` leaves a consistent bag: metadata.yaml rewritten from the
recovered file (counts, start, duration, per-topic counts as rosbags reads them), the
run marked `coop.recovered: "true"` with its custom data kept, and the original file
untouched until its replacement is complete.  A complete bag (footer and summary, and
a metadata.yaml that agrees with them) is left untouched: "complete, nothing to
recover", exit 0."""
from __future__ import annotations

import shutil
from collections import Counter
from pathlib import Path

import pytest
import yaml
from rosbags.rosbag2 import Reader

from test_bag_helpers import assert_one_line_error, run_cli
from coop_bag import recover as recover_module
from coop_bag.errors import BagError
from coop_bag.metadata import DURATION_KEY, LAW_KEY, RECOVERED_KEY
from coop_bag.reader import open_bag
from coop_bag.recover import recover_bag
from coop_bag.synthetic import SyntheticRun, write_synthetic_bag

RUN = SyntheticRun(law="object_space", duration=0.5, motion=0.2, settle=0.2,
                   error=(1e-4, 2e-4, -3e-4), custom_data=((DURATION_KEY, "0.5"),))


@pytest.fixture(scope="module")
def complete(tmp_path_factory) -> Path:
    """A finished bag of many small chunks (and its metadata.yaml)."""
    path = tmp_path_factory.mktemp("recover") / "object_space"
    write_synthetic_bag(path, RUN, full_graph=True, chunk_size=16384)
    return path


def _truncated(complete: Path, root: Path) -> Path:
    """A copy whose .mcap lost its last 40 % (summary and footer included); its
    metadata.yaml still describes the complete file."""
    bag = root / complete.name
    shutil.copytree(complete, bag)
    mcap = next(bag.glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(len(data) * 0.6)])
    return bag


def _metadata(bag: Path) -> dict:
    return yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


def _assert_consistent_for_rosbags(bag: Path) -> Counter:
    """What rosbags takes from metadata.yaml equals what it reads from the file."""
    counts: Counter = Counter()
    times = []
    with Reader(bag) as reader:
        for connection, timestamp, _raw in reader.messages():
            counts[connection.topic] += 1
            times.append(timestamp)
        assert reader.message_count == len(times) > 0
        assert reader.start_time == min(times)
        assert reader.end_time == max(times) + 1          # rosbags' end is exclusive
        assert {c.topic: c.msgcount for c in reader.connections} == {
            t: counts.get(t, 0) for t in (c.topic for c in reader.connections)}
    info = _metadata(bag)
    assert info["message_count"] == len(times)
    assert info["duration"]["nanoseconds"] == max(times) - min(times)
    assert info["starting_time"]["nanoseconds_since_epoch"] == min(times)
    assert info["files"][0]["message_count"] == len(times)
    return counts


@pytest.mark.parametrize("target", ["file", "directory"])
def test_recover_rewrites_metadata_from_the_recovered_file(complete, tmp_path, target):
    bag = _truncated(complete, tmp_path)
    stale = _metadata(bag)["message_count"]
    path = next(bag.glob("*.mcap")) if target == "file" else bag
    result = run_cli("recover", str(path))
    assert result.returncode == 0, result.stderr
    counts = _assert_consistent_for_rosbags(bag)
    assert 0 < sum(counts.values()) < stale
    assert f"recovered {sum(counts.values())} messages" in result.stdout
    assert open_bag(bag).message_counts() == {t: counts.get(t, 0) for t in open_bag(bag).topics}
    assert [p.name for p in bag.iterdir() if p.name.startswith(".")] == []


def test_recovered_bag_is_marked_and_keeps_the_runs_custom_data(complete, tmp_path):
    bag = _truncated(complete, tmp_path)
    recover_bag(bag)
    custom = _metadata(bag)["custom_data"]
    assert custom == {LAW_KEY: "object_space", DURATION_KEY: "0.5", RECOVERED_KEY: "true"}
    (bag / "metadata.yaml").unlink()            # the mark also lives in the MCAP file
    assert open_bag(bag).custom_data[RECOVERED_KEY] == "true"


def test_a_failed_recover_leaves_the_original_file_and_metadata_untouched(complete, tmp_path,
                                                                           monkeypatch):
    bag = _truncated(complete, tmp_path)
    mcap = next(bag.glob("*.mcap"))
    before = mcap.read_bytes(), (bag / "metadata.yaml").read_bytes()
    written = []

    def disk_full(self, channel_id, data, log_time, publish_time=None):
        if len(written) == 100:
            raise BagError(f"disk full while writing {self.path / self.file_name}")
        written.append(log_time)

    monkeypatch.setattr(recover_module.BagWriter, "write", disk_full)
    with pytest.raises(BagError, match="disk full"):
        recover_bag(mcap)
    assert (mcap.read_bytes(), (bag / "metadata.yaml").read_bytes()) == before
    assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml", mcap.name]


def test_recover_refuses_a_file_whose_metadata_lists_other_files(complete, tmp_path):
    bag = _truncated(complete, tmp_path)
    mcap = next(bag.glob("*.mcap"))
    text = (bag / "metadata.yaml").read_text().replace(f"- {mcap.name}", "- other_0.mcap")
    (bag / "metadata.yaml").write_text(text)
    before = mcap.read_bytes()
    assert_one_line_error(run_cli("recover", str(mcap)), "lists ['other_0.mcap']", mcap.name)
    assert mcap.read_bytes() == before and (bag / "metadata.yaml").read_text() == text


def test_a_recovered_run_is_reported_partial_and_judged_incomplete(complete, tmp_path):
    bag = _truncated(complete, tmp_path)
    recover_bag(bag)
    out = tmp_path / "out"
    result = run_cli("analyze", str(bag), "--out", str(out), "--no-figures")
    assert result.returncode == 2, result.stderr
    first = (out / "report.md").read_text().splitlines()[0]
    assert first.startswith("**0 of 1 run passed") and "partial (recovered bag" in first
    assert "incomplete" in first


@pytest.mark.parametrize("target", ["file", "directory"])
def test_a_complete_bag_is_left_untouched(complete, tmp_path, target):
    """The repro: `recover GOOD_BAG` rewrote a healthy bag and marked it coop.recovered."""
    bag = tmp_path / complete.name
    shutil.copytree(complete, bag)
    before = {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in bag.iterdir()}
    path = next(bag.glob("*.mcap")) if target == "file" else bag
    result = run_cli("recover", str(path))
    assert (result.returncode, result.stdout, result.stderr) == (
        0, f"{path}: complete, nothing to recover\n", "")
    assert {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in bag.iterdir()} == before
    summary = recover_bag(path)
    assert summary["recovered"] is False and summary["stopped"] is None
    assert summary["messages"] == _metadata(bag)["message_count"] > 0
    assert RECOVERED_KEY not in _metadata(bag)["custom_data"]


@pytest.mark.parametrize("damage", ["no metadata.yaml", "a stale message count",
                                    "a stale topic count", "a stale duration"])
def test_a_complete_file_whose_metadata_disagrees_is_recovered(complete, tmp_path, damage):
    bag = tmp_path / complete.name
    shutil.copytree(complete, bag)
    document = yaml.safe_load((bag / "metadata.yaml").read_text())
    info = document["rosbag2_bagfile_information"]
    if damage == "no metadata.yaml":
        (bag / "metadata.yaml").unlink()
    else:
        if damage == "a stale message count":
            info["message_count"] += 1
        elif damage == "a stale topic count":
            info["topics_with_message_count"][0]["message_count"] += 1
        else:
            info["duration"]["nanoseconds"] += 1
        (bag / "metadata.yaml").write_text(yaml.safe_dump(document))
    assert recover_bag(bag)["recovered"] is True
    _assert_consistent_for_rosbags(bag)
    assert _metadata(bag)["custom_data"][RECOVERED_KEY] == "true"
