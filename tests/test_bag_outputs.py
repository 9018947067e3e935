"""Where `coop_bag analyze` writes: the runner's rule (coop_bag.outputs).  An existing
metrics.json, report.md or figure in --out is refused without --force; with --force
only what is recognisably an earlier analysis (by content) is replaced, never a
user's file nor a link; --out must be a directory (or creatable) and not empty.  Every
refusal is one line, exit 1, before anything is written; the Python API refuses the
same (BagError).  The files are written beside their targets and renamed into place,
so a link appearing at a target is replaced, never followed."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from test_bag_helpers import assert_one_line_error, run_cli
from coop_bag import analysis
from coop_bag.analysis import analyze
from coop_bag.errors import BagError
from coop_bag.synthetic import SyntheticRun, write_synthetic_bag

USERS = {"report.md": "# My own notes\n\nkeep me\n", "metrics.json": '{"mine": true}\n'}


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    """A run without parameters: its report carries the default-model warning."""
    path = tmp_path_factory.mktemp("outputs") / "object_space"
    write_synthetic_bag(path, SyntheticRun(law="object_space", duration=0.5))
    return path


def _contents(directory: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in directory.iterdir()}


@pytest.mark.parametrize("name", sorted(USERS))
def test_a_users_file_in_out_is_refused_and_kept_even_with_force(bag, tmp_path, name):
    """The repro: `analyze BAGS --out D` silently overwrote D/report.md or D/metrics.json."""
    out = tmp_path / "results"
    out.mkdir()
    (out / name).write_text(USERS[name])
    assert_one_line_error(run_cli("analyze", str(bag), "--out", str(out)),
                          str(out / name), "already exists", "--force")
    assert_one_line_error(run_cli("analyze", str(bag), "--out", str(out), "--force"),
                          str(out / name), "not a bag or result of this project")
    assert _contents(out) == {name: USERS[name].encode()}
    for force in (False, True):
        with pytest.raises(BagError, match="already exists|not a bag or result"):
            analyze([bag], out, force=force)
    assert _contents(out) == {name: USERS[name].encode()}


def test_an_earlier_analysis_is_replaced_with_force_only(bag, tmp_path):
    out = tmp_path / "results"
    assert run_cli("analyze", str(bag), "--out", str(out)).returncode == 0
    (out / "notes.txt").write_text("mine")
    before = _contents(out)
    assert {"metrics.json", "report.md", "comparison.png"} <= set(before)
    assert_one_line_error(run_cli("analyze", str(bag), "--out", str(out)),
                          str(out), "already exists", "--force")
    assert _contents(out) == before
    (out / "metrics.json").write_text('{"laws": {}}\n')      # ours by content: replaced
    result = run_cli("analyze", str(bag), "--out", str(out), "--force")
    assert result.returncode == 0, result.stderr
    after = _contents(out)
    assert set(after) == set(before) and after["notes.txt"] == b"mine"
    assert (after["metrics.json"], after["report.md"]) == (before["metrics.json"],
                                                            before["report.md"])


def test_a_link_in_out_is_refused_and_not_followed(bag, tmp_path):
    out, victim = tmp_path / "results", tmp_path / "victim.json"
    out.mkdir()
    victim.write_text('{"laws": {}}\n')
    (out / "metrics.json").symlink_to(victim)
    assert_one_line_error(run_cli("analyze", str(bag), "--out", str(out), "--force"),
                          str(out / "metrics.json"), "is a link")
    assert victim.read_text() == '{"laws": {}}\n' and (out / "metrics.json").is_symlink()


def test_a_link_appearing_after_the_check_is_replaced_not_followed(bag, tmp_path, monkeypatch):
    out, victim = tmp_path / "results", tmp_path / "victim.md"
    out.mkdir()
    victim.write_text("precious")
    monkeypatch.setattr(analysis, "check_results_directory",
                        lambda *_: (out / "report.md").symlink_to(victim))
    analyze([bag], out, figures=False)
    assert victim.read_text() == "precious"
    assert not (out / "report.md").is_symlink()
    assert json.loads((out / "metrics.json").read_text())["laws"].keys() == {"object_space"}


def test_out_must_be_a_directory_and_not_empty(bag, tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("mine")
    assert_one_line_error(run_cli("analyze", str(bag), "--out", str(afile)),
                          str(afile), "exists and is not a directory")
    assert afile.read_text() == "mine"
    work = tmp_path / "cwd"
    work.mkdir()
    assert_one_line_error(run_cli("analyze", str(bag), "--out", "", cwd=work),
                          "output directory: an empty path (give a directory)")
    assert list(work.iterdir()) == []           # not ./metrics.json
    with pytest.raises(BagError, match="an empty path"):
        analyze([bag], "")
