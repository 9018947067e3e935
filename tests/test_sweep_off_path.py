"""coop_sweep off the happy path: every option is checked before anything runs or is
written, an existing directory the sweep did not write is never touched, and each
row carries its verdict (a failing point is a failed row, never a crash)."""
from __future__ import annotations

import csv
import dataclasses
import json

import pytest
from coop_bringup.case_study import main as case_study_main
from coop_bringup.sweep import MARKER, SCALABLE_GAINS, SweepError, SweepGrid, run_sweep
from coop_bringup.sweep_cli import main_sweep
from coop_bringup.sweep_point import scale_gains
from coop_bringup import sweep
from coop_bringup.config import parameter_file as default_parameter_file
from coop_model.parameters import CaseStudyParameters, Gains

DURATION = 0.4
QUICK = ["--laws", "joint_space", "--radius-errors=0", "--gain-scales", "1",
         "--duration", str(DURATION), "--jobs", "1", "--no-plots", "--no-progress"]


def _rows(out):
    with open(out / "sweep.csv", newline="") as handle:
        return list(csv.DictReader(handle))


def _refused(capsys, argv, out, entry=main_sweep):
    """The command exits 1 with one error line and no traceback; returns the line."""
    assert entry(argv) == 1
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("coop_sweep: error: "), captured.err
    assert captured.out == ""
    assert not out.exists()
    return lines[0]


def test_unknown_scaled_gain_kpp_is_refused_naming_the_known_gains(tmp_path, capsys):
    out = tmp_path / "out"
    line = _refused(capsys, ["--out", str(out), *QUICK, "--scaled-gains", "kpp"], out)
    assert line == ("coop_sweep: error: --scaled-gains: unknown gain 'kpp' (did you mean "
                    "'kp'?); known gains: kp, kd, k_object, kf, ki")


def test_case_study_sweep_refuses_kpp_the_same_way(tmp_path, capsys):
    out = tmp_path / "out"
    line = _refused(capsys, ["sweep", "--out", str(out), *QUICK, "--scaled-gains", "kpp"],
                    out, entry=case_study_main)
    assert "unknown gain 'kpp'" in line


def test_unknown_scaled_gain_is_refused_by_the_python_api_too(tmp_path):
    with pytest.raises(SweepError, match="unknown gain 'kpp'.*known gains"):
        run_sweep(SweepGrid(("joint_space",), (0.0,), (2.0,), DURATION, ("kpp",)),
                  tmp_path / "out", jobs=1)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv, cause", [
    (["--laws", "joint_spac"], "unknown control law 'joint_spac' (did you mean 'joint_space'?)"),
    (["--laws", ""], "--laws: no laws given; known laws: "),
    (["--scaled-gains", ","], "--scaled-gains: an empty name in ','"),
    (["--scaled-gains", ""], "--scaled-gains: no gains given"),
    (["--laws", "joint_space,,object_space"], "--laws: an empty name in 'joint_space,,object_space'"),
    (["--laws", "joint_space objct_space"], "--laws: unknown control law 'objct_space'"),
    (["--scaled-gains", "kp,kp"], "--scaled-gains: 'kp' is listed twice"),
    (["--gain-scales", "0"], "--gain-scales: 0.0 is out of range: gain scales must be finite "
                             "and in (0, 1e+12]"),
    (["--gain-scales", "nan"], "expected a comma list of finite numbers"),
    (["--radius-errors=-150"], "in (-100, 1000] (the true radius, nominal 0.1 m + error, "
                               "must stay positive)"),
    (["--radius-errors=0,0"], "--radius-errors: 0.0 is listed twice"),
    (["--duration", "0.1"], "--duration: 0.1 is out of range: the duration [s] must be finite "
                            "and in (0.2, 60]"),
    (["--duration", "inf"], "--duration: inf is out of range"),
    (["--jobs", "0"], "--jobs: 0 is out of range: worker processes must be an integer in 1..256"),
    (["--params", "no/such/file.yaml"], "parameter file no/such/file.yaml: cannot read it"),
    (["--no-such-option"], "unrecognized arguments: --no-such-option"),
])
def test_a_bad_option_is_one_error_line_and_writes_nothing(tmp_path, capsys, argv, cause):
    out = tmp_path / "out"
    assert cause in _refused(capsys, ["--out", str(out), *QUICK, *argv], out)


def test_an_empty_out_is_refused_not_taken_as_the_current_directory(tmp_path, capsys,
                                                                    monkeypatch):
    monkeypatch.chdir(tmp_path)
    line = _refused(capsys, [*QUICK, "--out", ""], tmp_path / "cache")
    assert "--out is empty" in line and list(tmp_path.iterdir()) == []


def test_an_existing_directory_the_sweep_did_not_write_is_refused_and_left_untouched(
        tmp_path, capsys):
    out = tmp_path / "results"
    out.mkdir()
    (out / "sweep.csv").write_text("precious\n")
    (out / "notes.txt").write_text("mine\n")
    assert main_sweep(["--out", str(out), *QUICK]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"output directory {out} already holds 2 entries" in err
    assert "choose a new or empty --out" in err
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt", "sweep.csv"]
    assert (out / "sweep.csv").read_text() == "precious\n"


def test_an_earlier_sweep_is_resumed_and_nothing_else_in_it_is_touched(tmp_path, capsys):
    out = tmp_path / "out"
    assert main_sweep(["--out", str(out), *QUICK]) == 0
    assert (out / MARKER).is_file()
    (out / "notes.txt").write_text("mine\n")
    assert main_sweep(["--out", str(out), *QUICK]) == 0
    assert "1 points (0 computed, 1 from the cache)" in capsys.readouterr().out
    assert (out / "notes.txt").read_text() == "mine\n"


def test_absurd_gains_fail_in_their_row_and_the_sweep_still_finishes(tmp_path, capsys):
    """Gains x1e9 make the integration diverge within milliseconds: that point's row
    says so, the other point runs, and the summary counts one failure."""
    out = tmp_path / "out"
    argv = ["--out", str(out), *QUICK, "--gain-scales", "1,1e9"]
    assert main_sweep(argv) == 0
    stdout = capsys.readouterr().out
    assert "2 points (2 computed, 0 from the cache)" in stdout and "1 failed" in stdout
    rows = {float(r["gain_scale"]): r for r in _rows(out)}
    assert rows[1.0]["verdict"] == "passed" and rows[1.0]["status"] in ("ok", "unsettled")
    absurd = rows[1e9]
    assert absurd["status"] == "failed" and absurd["stable"] == "False"
    assert absurd["verdict"].startswith("diverged, incomplete")
    assert "the integration diverged at t = " in absurd["message"]
    assert float(absurd["simulated_s"]) < DURATION
    summary = json.loads((out / "summary.json").read_text())
    assert summary["points"] == 2 and summary["failed_points"] == 1
    assert summary["status_counts"]["failed"] == 1


def test_a_true_radius_of_one_metre_is_reported_failed_in_its_row(tmp_path):
    grid = SweepGrid(("joint_space",), radius_errors_mm=(900.0,), gain_scales=(1.0,),
                     duration=DURATION)
    (row,) = run_sweep(grid, tmp_path / "out", jobs=1, progress=False, plots=False).rows
    assert row["true_radius_m"] == pytest.approx(1.0)
    assert row["status"] == "failed" and not row["stable"]
    assert "unsettled" in row["verdict"] and "steady object error" in row["message"]


def test_commands_beyond_the_effort_limit_are_reported_saturated(tmp_path):
    """The ROS simulator clips torques to coop_sim.effort_limit; a sweep point whose
    law asks for more fails as saturated, though this loop applied them."""
    params = tmp_path / "params.yaml"
    params.write_text(default_parameter_file().read_text().replace(
        "effort_limit: [1000.0, 1000.0, 1000.0, 1000.0, 1000.0, 1000.0]",
        "effort_limit: [20.0, 20.0, 20.0, 20.0, 20.0, 20.0]"))
    grid = SweepGrid(("joint_space",), radius_errors_mm=(5.0,), gain_scales=(1.0,),
                     duration=DURATION)
    (row,) = run_sweep(grid, tmp_path / "out", params_file=params, jobs=1, progress=False,
                       plots=False).rows
    assert row["status"] == "failed" and row["verdict"] == "saturated"
    assert row["saturation_steps"] > 0 and "more than the effort limit" in row["message"]
    assert sweep.parameters_hash(params, DURATION, ("kp",)) != \
        sweep.parameters_hash(default_parameter_file(), DURATION, ("kp",))


def test_the_scale_multiplies_exactly_the_named_gains():
    gains = CaseStudyParameters.from_file(default_parameter_file()).gains
    scaled = scale_gains(gains, ("kp", "ki"), 2.0)
    for field in dataclasses.fields(Gains):
        factor = 2.0 if field.name in ("kp", "ki") else 1.0
        assert list(getattr(scaled, field.name)) == \
            pytest.approx(list(factor * getattr(gains, field.name))), field.name
    assert set(SCALABLE_GAINS) <= {field.name for field in dataclasses.fields(Gains)}


def test_cache_file_names_stay_inside_the_cache_directory(tmp_path):
    name = sweep._cache_name("../../etc/passwd", 0.0, 1.0, "0" * 64)
    assert "/" not in name and "\\" not in name
    assert (tmp_path / "cache" / name).resolve().parent == (tmp_path / "cache").resolve()


def test_a_cache_file_is_used_only_for_its_own_point(tmp_path):
    """A cache entry whose law / radius error / gain scale differ (e.g. two law names
    that sanitise to the same file name) is recomputed, not reused."""
    grid = SweepGrid(("joint_space",), radius_errors_mm=(0.0,), gain_scales=(1.0,),
                     duration=DURATION)
    first = run_sweep(grid, tmp_path, jobs=1, progress=False, plots=False)
    (entry,) = (tmp_path / "cache").glob("*.json")
    entry.write_text(json.dumps(dict(first.rows[0], law="object_space")))
    again = run_sweep(grid, tmp_path, jobs=1, progress=False, plots=False)
    assert again.computed == 1 and again.rows[0]["law"] == "joint_space"
