"""coop_study (coop_bringup.study, issue 15) on a small study: one row per (case, law)
in results.parquet, the summary, the plots; a failing case is a row and never stops the
study; an interrupted study resumes without recomputing its finished cases and ends
with the rows of an uninterrupted one; every bad option is one line and writes nothing."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from coop_bringup import study_case, study_engine
from coop_bringup.study import MARKER, StudyError, StudyInterrupted, StudyOptions, run_study
from coop_bringup.study_cli import main_study
from coop_bringup.study_summary import exceedance, first_order_index
from test_bag_helpers import ctrl_c

LAWS = ("joint_space", "object_space")
CASES = 8
STUDY = """
model:
  object.radius: {plant: {distribution: uniform, low: 0.095, high: 0.11}, belief: base}
  object.mass: {plant: {distribution: uniform, low: 0.9, high: 1.1, relative: true}, belief: base}
sensors:
  encoder_noise: 1.0e-5
actuation:
  delay_periods: {distribution: uniform, low: 0, high: 1}
"""


@pytest.fixture(scope="module")
def study_yaml(tmp_path_factory):
    path = tmp_path_factory.mktemp("spec") / "small.yaml"
    path.write_text(STUDY)
    return path


def _options(study_yaml, **changes):
    values = dict(study_file=study_yaml, cases=CASES, laws=LAWS, duration=0.3, jobs=2)
    values.update(changes)
    return StudyOptions(**values)


@pytest.fixture(scope="module")
def studied(study_yaml, tmp_path_factory):
    out = tmp_path_factory.mktemp("study") / "out"
    return out, run_study(_options(study_yaml, jobs=1), out, progress=False)


def test_one_row_per_case_and_law_in_a_typed_parquet_file(studied):
    out, result = studied
    table = pq.read_table(out / "results.parquet")
    assert table.num_rows == CASES * len(LAWS)
    assert table.column("case").to_pylist() == [c for c in range(CASES) for _ in LAWS]
    assert table.column("law").to_pylist() == list(LAWS) * CASES
    assert table.schema.field("actuation.delay_periods").type == pa.int64()
    assert table.schema.field("internal_force_norm").type == pa.float64()
    assert table.to_pylist() == result.rows
    assert set(table.column("status").to_pylist()) <= {"ok", "unsettled", "failed"}
    assert {"plant.object.radius", "plant.object.mass", "peak_tip_force"} <= set(table.column_names)
    rows = {(r["case"], r["law"]): r for r in result.rows}
    for case in range(CASES):       # a case's inputs are the same for every law
        assert rows[case, LAWS[0]]["plant.object.radius"] == rows[case, LAWS[1]]["plant.object.radius"]
        assert 0.095 <= rows[case, LAWS[0]]["plant.object.radius"] <= 0.11
        assert 0.9 <= rows[case, LAWS[0]]["plant.object.mass"] <= 1.1      # the value: x 1.0 kg


def test_the_joint_space_law_squeezes_in_proportion_to_the_radius_error_and_the_object_space_law_not(studied):
    rows = [r for r in studied[1].rows if r["status"] != "failed"]
    joint = {r["case"]: r for r in rows if r["law"] == "joint_space"}
    obj = {r["case"]: r for r in rows if r["law"] == "object_space"}
    for case, row in joint.items():
        error_mm = 1e3 * (row["plant.object.radius"] - 0.1)
        if abs(error_mm) > 2.0 and case in obj:
            assert row["internal_force_norm"] > 5.0 * obj[case]["internal_force_norm"]


def test_the_summary_gives_quantiles_exceedance_with_an_interval_and_a_ranking(studied):
    out, result = studied
    summary = json.loads((out / "summary.json").read_text())
    assert summary["cases"] == CASES and summary["laws"].keys() == set(LAWS)
    for law in LAWS:
        entry = summary["laws"][law]
        q = entry["quantiles"]["internal_force"]
        assert q["q05"] <= q["q25"] <= q["q50"] <= q["q75"] <= q["q95"] <= q["max"]
        ex = entry["exceedance"]["internal_force"]
        values = [r["internal_force_norm"] for r in result.rows if r["law"] == law]
        k = sum(v is None or not v <= 10.0 for v in values)
        assert (ex["exceeded"], ex["cases"]) == (k, CASES)
        assert ex["ci95"][0] <= ex["probability"] <= ex["ci95"][1]
        ranking = entry["influence"]["internal_force"]["ranking"]
        assert {g["parameter"] for g in ranking} == {"plant.object.radius", "plant.object.mass",
                                                     "actuation.delay_periods"}
    joint = summary["laws"]["joint_space"]["influence"]["internal_force"]["ranking"]
    assert joint[0]["parameter"] == "plant.object.radius"
    for name in ("ecdf.png", "tornado.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "## Headline" in (out / "summary.md").read_text()


def test_a_rerun_computes_nothing_and_gives_the_same_rows(studied, study_yaml):
    out, first = studied
    again = run_study(_options(study_yaml), out, progress=False, plots=False)
    assert (again.computed, again.reused) == (0, CASES)
    assert again.rows == first.rows


def test_an_interrupted_study_resumes_without_recomputing_its_finished_cases(
        studied, study_yaml, tmp_path, monkeypatch):
    out = tmp_path / "out"

    def stop_after_three(done, total):
        if done == 3:
            raise KeyboardInterrupt

    with pytest.raises(StudyInterrupted) as caught:
        run_study(_options(study_yaml, jobs=1), out, progress=False, on_result=stop_after_three)
    assert (caught.value.done, caught.value.total) == (3, CASES)
    journal = sorted((out / "cases").glob("*/*.json"))
    assert len(journal) == 3 and not (out / "results.parquet").exists()
    stamps = {path: path.stat().st_mtime_ns for path in journal}
    calls = []
    real = study_engine.run_case

    def counting(task):
        calls.append(task.index)
        return real(task)

    monkeypatch.setattr(study_engine, "run_case", counting)
    resumed = run_study(_options(study_yaml, jobs=1), out, progress=False, plots=False)
    finished = {int(p.stem) for p in journal}
    assert sorted(calls) == sorted(set(range(CASES)) - finished)
    assert (resumed.computed, resumed.reused) == (CASES - 3, 3)
    assert all(path.stat().st_mtime_ns == stamp for path, stamp in stamps.items())
    assert resumed.rows == studied[1].rows                  # bit for bit, as one run


def test_a_failing_case_is_a_row_and_never_stops_the_study(study_yaml, tmp_path, monkeypatch):
    spec = tmp_path / "com.yaml"     # a centre of mass beyond its link in about half the cases
    spec.write_text("model:\n  arm.link_com: {plant: {distribution: uniform, low: 1.5, "
                    "high: 2.5, relative: true, shared: true}, belief: base}\n")
    real = study_case._run_law
    crashed_case = []

    def crash_once(task, case, law):     # the first case that runs object_space crashes there
        if law == "object_space" and crashed_case in ([], [task.index]):
            crashed_case[:] = [task.index]
            raise RuntimeError("boom")
        return real(task, case, law)

    monkeypatch.setattr(study_case, "_run_law", crash_once)
    options = _options(spec, jobs=1)
    result = run_study(options, tmp_path / "out", progress=False, plots=False)
    by_case = {}
    for row in result.rows:
        by_case.setdefault(row["case"], {})[row["law"]] = row
    rejected = [c for c, rows in by_case.items() if rows["joint_space"]["status"] == "rejected"]
    assert 0 < len(rejected) < CASES
    row = by_case[rejected[0]]["joint_space"]
    assert "the plant: parameter 'arm.link_com' must lie on the links" in row["message"]
    assert row["verdict"] == "not run" and row["internal_force_norm"] is None
    crashed = by_case[crashed_case[0]]["object_space"]
    assert crashed["status"] == "error" and crashed["message"] == "RuntimeError: boom"
    # an error is not kept: the rerun computes that case only
    monkeypatch.setattr(study_case, "_run_law", real)
    again = run_study(options, tmp_path / "out", progress=False, plots=False)
    assert (again.computed, again.reused) == (1, CASES - 1)
    assert not any(r["status"] == "error" for r in again.rows)


def test_force_recomputes_every_case_and_lhs_draws_its_own_cases(study_yaml, tmp_path):
    out = tmp_path / "out"
    sobol = run_study(_options(study_yaml, laws=("joint_space",), cases=4, jobs=1), out,
                      progress=False, plots=False)
    forced = run_study(_options(study_yaml, laws=("joint_space",), cases=4, jobs=1), out,
                       progress=False, plots=False, force=True)
    assert forced.computed == 4 and forced.rows == sobol.rows
    lhs_options = _options(study_yaml, laws=("joint_space",), cases=4, jobs=1, sampler="lhs")
    with pytest.raises(StudyError, match="holds the results of another study"):
        run_study(lhs_options, out, progress=False, plots=False)
    assert json.loads((out / "summary.json").read_text())["key"] == sobol.key   # left as it was
    lhs = run_study(lhs_options, out, progress=False, plots=False, force=True)
    assert lhs.computed == 4 and lhs.key != sobol.key
    radii = sorted(r["plant.object.radius"] for r in lhs.rows)     # one per stratum
    assert [math.floor((r - 0.095) / 0.015 * 4) for r in radii] == [0, 1, 2, 3]


def test_a_larger_sobol_study_reuses_the_cases_of_a_smaller_one(study_yaml, tmp_path):
    out = tmp_path / "out"
    small = run_study(_options(study_yaml, laws=("joint_space",), cases=2, jobs=1), out,
                      progress=False, plots=False)
    large = run_study(_options(study_yaml, laws=("joint_space",), cases=4, jobs=1), out,
                      progress=False, plots=False)
    assert (large.computed, large.reused) == (2, 2) and large.rows[:2] == small.rows


def test_exceedance_counts_a_case_without_a_value_as_above_the_limit():
    ex = exceedance([1.0, 20.0, math.nan, 5.0], 10.0)
    assert (ex["exceeded"], ex["cases"], ex["probability"]) == (2, 4, 0.5)
    assert ex["ci95"] == pytest.approx([0.0676, 0.9324], abs=1e-4)     # Clopper-Pearson


def test_the_first_order_index_sees_a_v_shaped_effect_a_regression_misses():
    import numpy as np
    rng = np.random.default_rng(0)
    x = rng.random((2000, 2))
    y = np.abs(x[:, 0] - 0.5) + 0.01 * rng.standard_normal(2000)
    assert first_order_index(x[:, 0], y) > 0.9
    assert abs(first_order_index(x[:, 1], y)) < 0.02


def _refused(capsys, argv, out):
    assert main_study(argv) == 1
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("coop_study: error: "), captured.err
    assert captured.out == "" and not out.exists()
    return lines[0]


@pytest.mark.parametrize("argv, cause", [
    (["--laws", "joint_spac"], "unknown control law 'joint_spac' (did you mean 'joint_space'?)"),
    (["--laws", ","], "--laws: an empty name in ','"),
    (["--laws", ""], "--laws: no laws given; known laws: "),
    (["--laws", "joint_space", "joint_space"], "--laws: 'joint_space' is listed twice"),
    (["--laws", "joint_space,joint_space"], "--laws: 'joint_space' is listed twice"),
    (["--cases", "0"], "--cases: 0 is out of range: the number of cases must be an integer in "
                       "1..1000000"),
    (["--sampler", "halton"], "argument --sampler: invalid choice: 'halton'"),
    (["--seed", "-1"], "--seed: -1 is out of range"),
    (["--duration", "0.1"], "--duration: 0.1 is out of range: the duration [s] must be finite "
                            "and in (0.2, 60]"),
    (["--limit", "force=10"], "expected METRIC=VALUE with METRIC one of internal_force, "
                              "object_error, peak_tip_force"),
    (["--limit", "internal_force=-1"], "VALUE a finite number > 0"),
    (["--limit", "internal_force=10", "--limit", "internal_force=20"],
     "--limit internal_force is given twice (10 and 20): give each metric one limit"),
    (["--scheduler", "tcp://127.0.0.1:8786"], "--scheduler is an address for --engine dask"),
    (["--jobs", "0"], "--jobs: 0 is out of range: worker processes must be an integer in 1..256"),
    (["--study", "no/such.yaml"], "study file no/such.yaml: cannot read it"),
    (["--params", "no/such.yaml"], "parameter file no/such.yaml: cannot read it"),
    (["--no-such-option"], "unrecognized arguments: --no-such-option"),
])
def test_a_bad_option_is_one_error_line_and_writes_nothing(tmp_path, capsys, argv, cause):
    out = tmp_path / "out"
    assert cause in _refused(capsys, ["--out", str(out), "--cases", "2", *argv], out)


def test_a_bad_study_file_is_one_line_naming_the_key(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("model:\n  object.radius: {plant: {distribution: uniform, low: 0.2, high: 0.1}, "
                   "belief: base}\n")
    line = _refused(capsys, ["--out", str(tmp_path / "out"), "--study", str(bad)], tmp_path / "out")
    assert line.endswith(f"study file {bad}: model.object.radius.plant: uniform needs low < high, "
                         f"got low=0.2, high=0.1")


def test_an_unreachable_scheduler_is_one_line_and_writes_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(study_engine, "DASK_CONNECT_TIMEOUT", 1.0)
    line = _refused(capsys, ["--out", str(tmp_path / "out"), "--engine", "dask", "--scheduler",
                             "tcp://127.0.0.1:9"], tmp_path / "out")
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:9" in line


@pytest.mark.parametrize("answer", [b"HTTP/1.1 400 Bad Request\r\n\r\n", None],
                         ids=["an_http_server", "a_silent_server"])
def test_a_service_that_is_no_dask_scheduler_is_one_line_and_writes_nothing(
        tmp_path, capsys, monkeypatch, answer):
    """Another service's port given as --scheduler (a web server, a dashboard that never
    answers as a scheduler): one line within the connect timeout, nothing written."""
    import socket
    import threading
    monkeypatch.setattr(study_engine, "DASK_CONNECT_TIMEOUT", 1.0)
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()
    held = []

    def serve() -> None:
        while True:
            try:
                connection, _ = server.accept()
            except OSError:
                return
            held.append(connection)
            if answer is not None:
                connection.recv(65536)
                connection.sendall(answer)
    threading.Thread(target=serve, daemon=True).start()
    address = f"tcp://127.0.0.1:{server.getsockname()[1]}"
    started = time.monotonic()
    try:
        line = _refused(capsys, ["--out", str(tmp_path / "out"), "--engine", "dask",
                                 "--scheduler", address], tmp_path / "out")
    finally:
        server.close()
        for connection in held:
            connection.close()
    assert f"cannot reach the Dask scheduler at {address}" in line
    assert time.monotonic() - started < 20


def test_a_directory_no_study_wrote_is_refused_and_left_untouched(tmp_path, capsys, study_yaml):
    out = tmp_path / "results"
    out.mkdir()
    (out / "results.parquet").write_text("precious\n")
    assert main_study(["--out", str(out), "--study", str(study_yaml), "--cases", "1"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"output directory {out} already holds 1 entry" in err
    assert [p.name for p in out.iterdir()] == ["results.parquet"]
    assert (out / "results.parquet").read_text() == "precious\n"
    with pytest.raises(StudyError, match="is not usable"):
        run_study(_options(study_yaml), out / "results.parquet" / "x")


def test_the_cli_prints_the_headline_and_an_earlier_study_is_resumed(tmp_path, capsys, study_yaml):
    out = tmp_path / "out"
    argv = ["--out", str(out), "--study", str(study_yaml), "--cases", "2", "--laws",
            "joint_space", "--duration", "0.3", "--jobs", "1", "--no-plots"]
    assert main_study(argv) == 0
    assert (out / MARKER).is_file()
    (out / "notes.txt").write_text("mine\n")
    assert main_study(argv) == 0
    text = capsys.readouterr().out
    assert "2 cases x 1 laws (0 cases computed, 2 from the journal)" in text
    assert "joint_space: P(internal_force > 10 N) = " in text and "most influential" not in text
    assert (out / "notes.txt").read_text() == "mine\n"


def test_ctrl_c_stops_the_command_with_130_and_the_rerun_resumes(tmp_path, study_yaml):
    """A real SIGINT to a coop_study process (its own process group, as a terminal's
    Ctrl-C reaches the command and its workers) after two cases are journaled."""
    out = tmp_path / "out"
    # cases long enough (1 s each) that the whole study outlasts the interrupt's arrival
    # by far: with 0.3 s cases a warm machine finished all 24 before the SIGINT landed
    argv = [sys.executable, "-m", "coop_bringup.study_cli", "--out", str(out), "--study",
            str(study_yaml), "--cases", "24", "--laws", "joint_space", "--duration", "1.0",
            "--jobs", "2", "--no-plots", "--no-progress"]
    # in two fresh-clone suites this process had SIGINT ignored by the time this test ran
    # (the study then ran to the end: rc 0): ctrl_c starts it with SIGINT at its default
    stopped = ctrl_c(argv, lambda _: len(list(out.glob("cases/*/*.json"))) >= 2, wait=60.0)
    err = stopped.stderr
    assert stopped.returncode == 130, err
    done = len(list(out.glob("cases/*/*.json")))
    assert f"coop_study: interrupted: {done} of 24 cases done" in err and "Traceback" not in err
    assert 2 <= done < 24
    resumed = run_study(_options(study_yaml, cases=24, laws=("joint_space",), jobs=1, duration=1.0), out,
                        progress=False, plots=False)
    assert (resumed.computed, resumed.reused) == (24 - done, done)


def test_a_reader_that_closes_the_output_early_gets_no_traceback(tmp_path, study_yaml):
    """``coop_study ... | head -1``: the pipe is closed before the report is printed."""
    out = tmp_path / "out"
    read_end, write_end = os.pipe()
    os.close(read_end)                                 # every write to stdout fails: EPIPE
    try:
        done = subprocess.run([sys.executable, "-m", "coop_bringup.study_cli", "--out", str(out),
                               "--study", str(study_yaml), "--cases", "2", "--laws",
                               "joint_space", "--duration", "0.3", "--jobs", "1", "--no-plots",
                               "--no-progress"], stdout=write_end, stderr=subprocess.PIPE,
                              text=True, timeout=120)
    finally:
        os.close(write_end)
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr
    assert pq.read_table(out / "results.parquet").num_rows == 2      # the study itself finished
