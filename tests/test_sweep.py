"""Parameter sweeps of the ROS-free case study (coop_bringup.sweep, issue 7), on a
small grid and short runs (0.8 s: the motion, 0.5 s, and a little settling) to keep the module fast."""
from __future__ import annotations

import csv
import json

import pytest
from coop_bringup import sweep
from coop_bringup.sweep import CSV_FIELDS, SweepError, SweepGrid, internal_force_slopes, run_sweep
from coop_bringup.sweep_cli import main_sweep
from coop_control.laws import available_laws
from coop_bringup.config import parameter_file as default_parameter_file

DURATION = 0.8
GRID = dict(radius_errors_mm=(0.0, 5.0), gain_scales=(1.0,), duration=DURATION)


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """Every available law on the small grid, two worker processes."""
    out = tmp_path_factory.mktemp("sweep")
    grid = SweepGrid(tuple(available_laws()), **GRID)
    return grid, out, run_sweep(grid, out, jobs=2, progress=False)


def _read_csv(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def test_sweep_writes_one_csv_row_per_law_radius_error_and_gain_scale(swept):
    grid, out, result = swept
    rows = _read_csv(out / "sweep.csv")
    assert tuple(rows[0]) == CSV_FIELDS
    assert {(r["law"], float(r["radius_error_mm"]), float(r["gain_scale"])) for r in rows} == \
        set(grid.points())
    assert len(rows) == len(grid.points()) == result.computed
    assert all(r["status"] in ("ok", "unsettled") and r["stable"] == "True"
               and r["finite"] == "True" for r in rows), [(r["law"], r["message"]) for r in rows]


def test_sweep_rows_show_the_joint_space_law_squeezing_and_the_object_space_laws_not(swept):
    rows = {(r["law"], float(r["radius_error_mm"])): r for r in swept[2].rows}
    assert rows["joint_space", 5.0]["internal_force_norm"] > 100.0
    assert rows["joint_space", 0.0]["internal_force_norm"] < 0.1
    assert rows["object_space", 5.0]["internal_force_norm"] < 10.0
    assert rows["object_space_force", 5.0]["internal_force_norm"] < 0.1


def test_rerun_of_the_same_grid_computes_nothing(swept):
    grid, out, first = swept
    again = run_sweep(grid, out, jobs=2, progress=False)
    assert again.computed == 0 and again.cached == len(grid.points())
    assert again.rows == [{k: v for k, v in row.items()} for row in
                          (json.loads(json.dumps(r)) for r in first.rows)]


def test_sweep_writes_png_plots_and_a_summary(swept):
    _, out, result = swept
    for name in ("internal_force.png", "object_error.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["internal_force_slope_N_per_mm"]) == set(available_laws())


def test_changed_parameters_get_a_new_cache_key(tmp_path):
    default = sweep.parameters_hash(default_parameter_file(), DURATION, ("kp",))
    changed = tmp_path / "params.yaml"
    text = default_parameter_file().read_text().replace("mass: 1.0", "mass: 1.5")
    changed.write_text(text)
    assert sweep.parameters_hash(changed, DURATION, ("kp",)) != default
    assert sweep.parameters_hash(default_parameter_file(), DURATION, ("kp", "kd")) != default


def test_failing_points_are_recorded_not_fatal(tmp_path):
    """Scale 5 puts the force loop outside its stability region (rejected); the
    other point of the same sweep still runs."""
    grid = SweepGrid(("object_space_force",), radius_errors_mm=(5.0,), gain_scales=(1.0, 5.0),
                     duration=DURATION)
    result = run_sweep(grid, tmp_path, jobs=1, progress=False, plots=False)
    status = {row["gain_scale"]: row for row in result.rows}
    assert status[1.0]["status"] == "ok"
    assert status[5.0]["status"] == "rejected" and "unstable" in status[5.0]["message"]
    assert not status[5.0]["stable"]


def test_unwritable_output_directory_is_a_clear_error(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    with pytest.raises(SweepError, match="output directory .* is not usable"):
        run_sweep(SweepGrid(("joint_space",), **GRID), blocker / "out", jobs=1)
    assert main_sweep(["--out", str(blocker / "out"), "--laws", "joint_space"]) == 1
    assert "coop_sweep: error: output directory" in capsys.readouterr().err


def test_unknown_law_is_a_clear_error_listing_the_known_ones(tmp_path):
    with pytest.raises(SweepError, match="unknown control law.*impedance.*known laws"):
        run_sweep(SweepGrid(("impedance",), **GRID), tmp_path, jobs=1)


def test_cli_runs_a_grid_quietly_when_not_on_a_terminal(tmp_path, capsys):
    code = main_sweep(["--out", str(tmp_path), "--laws", "joint_space", "--radius-errors=0,5",
                       "--gain-scales", "1", "--duration", str(DURATION), "--jobs", "1",
                       "--no-plots"])
    captured = capsys.readouterr()
    assert code == 0 and captured.err == ""
    assert "2 points (2 computed, 0 from the cache)" in captured.out
    assert len(_read_csv(tmp_path / "sweep.csv")) == 2


def test_slope_is_fitted_on_stable_points_near_zero_radius_error():
    rows = [dict(law="a", gain_scale=1.0, radius_error_mm=dr, status="ok", stable=True,
                 internal_force_normal=56.0 * dr + 3.0) for dr in (-5.0, -2.5, 0.0, 2.5, 5.0)]
    rows[-1]["internal_force_normal"] = 1e6          # outside |dr| <= 2.5: ignored
    assert internal_force_slopes(rows)["a"]["1"] == pytest.approx(56.0)


def test_ctrl_c_stops_the_sweep_quietly_and_a_rerun_goes_on_from_its_cache(tmp_path):
    """Ctrl-C at the terminal (SIGINT to the whole group, workers included) while points
    are computed: it says it stops, the running points end, exit 130 with a line saying
    where they are kept, no worker's traceback (before: one per worker still starting),
    no process left; the same command then takes those points from the cache."""
    import os
    import subprocess

    from test_bag_helpers import VENV_BIN, ctrl_c, ros_env, wait_for

    out = tmp_path / "sweep"
    command = [str(VENV_BIN / "coop_sweep"), "--out", str(out), "--laws", "joint_space",
               "--radius-errors=0,1,2,3,4,5,6,7,8,9,10,11", "--gain-scales", "0.5,1,2",
               "--duration", str(DURATION), "--jobs", "2", "--no-plots"]
    done = ctrl_c(command, lambda p: len(list(out.glob("cache/*"))) >= 2 or p.poll() is not None,
                  env=ros_env())
    assert done.returncode == 130, done.stderr
    assert done.stderr.strip().splitlines() == [
        "coop_sweep: stopping once the points in flight end (Ctrl-C again: at once)",
        f"coop_sweep: interrupted; the points done are cached in {out}/cache: the same "
        f"command goes on from them"], done.stderr

    def group_gone() -> bool:
        try:
            os.killpg(done.pid, 0)
        except ProcessLookupError:
            return True
        return False
    left = lambda: subprocess.run(["ps", "-o", "pid,stat,args", "-g", str(done.pid)],
                                  capture_output=True, text=True).stdout
    assert wait_for(group_gone, 10), left()           # no worker is left behind
    cached = len(list(out.glob("cache/*")))
    again = subprocess.run(command, env=ros_env(), capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    assert f"36 points ({36 - cached} computed, {cached} from the cache)" in again.stdout


def test_a_reader_that_stops_early_ends_the_report_quietly(tmp_path):
    """`coop_sweep ... | head -1`: before, a BrokenPipeError traceback and exit 1."""
    import subprocess

    from test_bag_helpers import VENV_BIN, ros_env

    command = (f"{VENV_BIN / 'coop_sweep'} --out {tmp_path / 'sweep'} --laws joint_space "
               f"--radius-errors=0,5 --gain-scales 1 --duration {DURATION} --jobs 1 --no-plots "
               f"| head -c 1")
    done = subprocess.run(["bash", "-o", "pipefail", "-c", command], env=ros_env(),
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and done.stderr == "", done.stderr
    assert done.stdout == "c"
