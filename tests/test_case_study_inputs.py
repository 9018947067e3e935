"""The runner validates all its input before it touches anything on disk or starts a
node, never deletes or overwrites what it did not create in this run (``--force``
replaces only its own bags and results), and judges every run: exit 0 when the run
passed, 2 when it ran and failed its verdict, 1 on bad input; one line, no traceback."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from coop_bringup.case_study import main
from coop_bringup.config import parameter_file as default_parameter_file

VENV_BIN = Path(sys.executable).parent


def case_study(*args: str, timeout: float = 300.0) -> subprocess.CompletedProcess:
    return subprocess.run([str(VENV_BIN / "case_study"), *args], capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)


def one_line_error(result: subprocess.CompletedProcess, code: int = 1) -> str:
    assert result.returncode == code, result.stderr
    assert "Traceback" not in result.stderr
    lines = [line for line in result.stderr.splitlines() if line.startswith("case_study:")]
    assert len(lines) == 1, result.stderr
    return lines[0]


def snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture()
def tree(tmp_path) -> Path:
    """A user's tree: B/keep/notes.txt, a sibling sub/ of B, and an older joint_space bag."""
    (tmp_path / "B" / "keep").mkdir(parents=True)
    (tmp_path / "B" / "keep" / "notes.txt").write_text("mine")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "data.txt").write_text("mine too")
    bag = tmp_path / "B" / "joint_space"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    (bag / "joint_space_0.mcap").write_bytes(b"\x89MCAP0\r\nold")
    return tmp_path


@pytest.mark.parametrize("laws", [["keep"], ["../sub"], [""], ["/ABS"], ["joint_space", "joint_space"]],
                         ids=["user_dir", "parent", "empty", "absolute", "twice"])
def test_all_with_a_bad_law_name_touches_nothing(tree, laws):
    before = snapshot(tree)
    laws = [law.replace("/ABS", str(tree / "sub")) for law in laws]
    assert main(["all", "--bags", str(tree / "B"), "--force", "--laws", *laws]) == 1
    assert snapshot(tree) == before


@pytest.mark.parametrize("bad", [["--duration=-1"], ["--duration", "nan"], ["--true-radius", "inf"],
                                 ["--params", "MALFORMED"], ["--params", "TYPO"],
                                 ["--position-tolerance", "-1"]],
                         ids=["negative_duration", "nan_duration", "inf_radius", "malformed_params",
                              "typo_params", "negative_tolerance"])
def test_all_with_a_bad_option_keeps_the_existing_bag(tree, bad):
    (tree / "malformed.yaml").write_text("/**: [unclosed\n")
    document = yaml.safe_load(default_parameter_file().read_text())
    document["coop_sim"]["ros__parameters"]["duraton"] = 2.0
    (tree / "typo.yaml").write_text(yaml.safe_dump(document))
    bad = [b.replace("MALFORMED", str(tree / "malformed.yaml")).replace("TYPO", str(tree / "typo.yaml"))
           for b in bad]
    before = snapshot(tree)
    assert main(["all", "--bags", str(tree / "B"), "--force", *bad]) == 1
    assert snapshot(tree) == before


def test_all_refuses_an_existing_bag_without_force_naming_it(tree):
    before = snapshot(tree)
    line = one_line_error(case_study("all", "--bags", str(tree / "B")))
    assert str(tree / "B" / "joint_space") in line and "--force" in line
    assert snapshot(tree) == before


def test_all_never_replaces_a_directory_that_is_not_a_bag_even_with_force(tree):
    (tree / "B" / "object_space").mkdir()
    (tree / "B" / "object_space" / "thesis.tex").write_text("mine")
    before = snapshot(tree)
    line = one_line_error(case_study("all", "--bags", str(tree / "B"), "--force"))
    assert "object_space" in line and "not a bag" in line
    assert snapshot(tree) == before


def test_run_refuses_to_record_into_an_existing_directory(tmp_path):
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "x.txt").write_text("mine")
    line = one_line_error(case_study("run", "--record", str(tmp_path / "old")))
    assert "already exists" in line
    assert (tmp_path / "old" / "x.txt").read_text() == "mine"


def test_run_refuses_an_unwritable_record_place_naming_it():
    line = one_line_error(case_study("run", "--record", "/proc/coop_bag_test"))
    assert "/proc" in line and "cannot create anything in /proc" in line


def test_the_papers_joint_space_run_passes_its_verdict(capfd):
    assert main(["run", "--law", "joint_space"]) == 0
    assert capfd.readouterr().out.rstrip().endswith(": passed")


def test_a_run_far_from_its_goal_fails_its_verdict_with_exit_2(capfd):
    assert main(["run", "--law", "object_space", "--true-radius", "1.0"]) == 2
    out = capfd.readouterr().out
    assert "FAILED (" in out and "object error" in out


def test_processes_with_a_copy_of_the_shipped_file_run_and_label_the_law_asked_for(tmp_path):
    """The repro of the wrong-law finding: ``--params COPY`` no longer lets the file's
    node sections beat the runner's ``-p`` (law, autostart, duration)."""
    import json
    copy = tmp_path / "copy.yaml"
    copy.write_text(default_parameter_file().read_text())
    result = case_study("run", "--law", "object_space", "--processes", "--params", str(copy),
                        "--record", str(tmp_path / "X"), timeout=240)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "case study (object_space): 2.000 s simulated" in result.stdout
    analysed = subprocess.run([str(VENV_BIN / "coop_bag"), "analyze", str(tmp_path / "X"),
                               "--out", str(tmp_path / "report")], capture_output=True, text=True,
                              timeout=120)
    assert analysed.returncode == 0, analysed.stderr
    entry = json.loads((tmp_path / "report" / "metrics.json").read_text())["laws"]["object_space"]
    fx, fy, _ = entry["steady_state"]["internal_wrench"]
    assert (fx * fx + fy * fy) ** 0.5 < 5.0       # the object-space law's squeeze, not 301 N
    assert entry["verdict"]["passed"] and entry["facts"]["simulated_s"] == pytest.approx(2.0)
    assert entry["model"] == "recorded"          # the bag carries the run's parameters
    info = json.loads(subprocess.run([str(VENV_BIN / "coop_bag"), "info", str(tmp_path / "X")],
                                     capture_output=True, text=True, timeout=60).stdout)
    # lock-step: logged on the simulated clock, as by the recorder in the runner's process
    assert info["start_ns"] == 0 and info["duration_s"] == pytest.approx(2.0)


def test_a_switch_run_is_recorded_as_such_and_analysed_beside_a_run_of_its_first_law(tmp_path):
    assert main(["run", "--law", "joint_space", "--record", str(tmp_path / "plain")]) == 0
    assert main(["run", "--law", "joint_space", "--switch-at", "1.0", "--switch-to", "object_space",
                 "--record", str(tmp_path / "switched")]) == 0
    from coop_bag.analysis import analyze
    document = analyze([tmp_path / "plain", tmp_path / "switched"], tmp_path / "out", figures=False)
    assert set(document["laws"]) == {"joint_space", "joint_space->object_space@1.000s"}
    switched = document["laws"]["joint_space->object_space@1.000s"]
    (switch,) = switched["switches"]
    assert (switch["time_s"], switch["from"], switch["to"]) == (1.0, "joint_space", "object_space")
    # before the switch: the joint-space squeeze of the plain run; after: the object-space one
    plain = document["laws"]["joint_space"]["steady_state"]["internal_wrench"]
    assert switch["before"]["internal_wrench"][0] > 100.0 and plain[0] > 100.0
    assert abs(switched["steady_state"]["internal_wrench"][0]) < 5.0
    first_line = (tmp_path / "out" / "report.md").read_text().splitlines()[0]
    assert "switch" in first_line.lower()


def test_a_run_whose_commands_exceed_the_effort_limit_fails_as_saturated(tmp_path, capfd):
    document = yaml.safe_load(default_parameter_file().read_text())
    document["coop_sim"]["ros__parameters"]["effort_limit"] = [50.0] * 6
    path = tmp_path / "limited.yaml"
    path.write_text(yaml.safe_dump(document))
    assert main(["run", "--law", "joint_space", "--params", str(path)]) == 2
    assert "steps asked for more than the effort limit" in capfd.readouterr().out


def test_a_diverging_run_ends_and_fails_with_exit_2(tmp_path, capfd):
    """``control_period: 0.1`` used to make the simulator refuse every step forever."""
    document = yaml.safe_load(default_parameter_file().read_text())
    document["/**"]["ros__parameters"]["control_period"] = 0.1
    document["coop_ik"]["ros__parameters"]["k_clik"] = 20.0
    path = tmp_path / "coarse.yaml"
    path.write_text(yaml.safe_dump(document))
    assert main(["run", "--law", "joint_space", "--params", str(path)]) == 2
    out = capfd.readouterr().out
    assert "FAILED (" in out and "diverged" in out


def test_a_run_with_other_link_lengths_is_analysed_from_its_bag_with_its_own_model(tmp_path):
    """The bag carries the run's parameters: analysed alone, it gives the same object
    error as the in-memory run's own nominal model, not the shipped one's."""
    from coop_bag.analysis import analyze
    document = yaml.safe_load(default_parameter_file().read_text())
    document["/**"]["ros__parameters"]["arm"]["link_lengths"] = [0.55, 0.3, 0.1]
    document["/**"]["ros__parameters"]["initial"]["object_pose"] = [0.5, 0.55, 0.0]
    document["coop_ik"]["ros__parameters"]["goal_pose"] = [0.3, 0.35, 0.7853981633974483]
    path = tmp_path / "long_arms.yaml"
    path.write_text(yaml.safe_dump(document))
    assert main(["run", "--law", "object_space", "--params", str(path),
                 "--record", str(tmp_path / "bag")]) == 0
    entry = analyze([tmp_path / "bag"], tmp_path / "out", figures=False)["laws"]["object_space"]
    assert entry["model"] == "recorded" and entry["verdict"]["passed"]
    ex, ey, _ = entry["steady_state"]["object_error"]
    assert abs(ex) < 1e-3 and abs(ey) < 1e-3    # with the shipped arms e_y would be ~5 cm


@pytest.mark.parametrize("argv", [["all", "--bags", ""], ["run", "--record", ""]], ids=["bags", "record"])
def test_an_empty_output_path_is_refused_not_taken_for_the_current_directory(tmp_path, argv, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 1
    assert list(tmp_path.iterdir()) == []


def test_record_onto_a_nearly_full_disk_is_one_line_before_any_node(tmp_path, monkeypatch, capsys):
    """The repro: exit 2 after the graph had come up, where bad input is exit 1 at once."""
    import shutil
    from collections import namedtuple
    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(2 << 20, 0, 2 << 20))
    assert main(["run", "--law", "object_space", "--record", str(tmp_path / "bag")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--record: cannot record to" in err[0] and "no space" in err[0], err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("law_in_file, given, runs", [
    ("joint_space", None, "joint_space"),          # no --law: the file's law
    ("joint_space", "object_space", "object_space"),   # --law beats the file
    (None, None, "object_space"),                  # neither: the default
])
def test_the_law_is_the_options_then_the_files_then_object_space(tmp_path, law_in_file, given, runs):
    from coop_bringup.run_options import RunOptions
    file = tmp_path / "law.yaml"
    file.write_text("coop_controller:\n  ros__parameters:\n"
                    + (f"    control_law: {law_in_file}\n" if law_in_file else "    soft_start_time: 0.1\n"))
    assert RunOptions(given, 0.5, None, file, None, None, None).law == runs


def test_a_law_no_controller_knows_in_a_params_file_is_refused_as_the_controller_would(tmp_path, capsys):
    file = tmp_path / "law.yaml"
    file.write_text("coop_controller:\n  ros__parameters:\n    control_law: objct_space\n")
    assert main(["run", "--params", str(file), "--law", "joint_space"]) == 1
    line = capsys.readouterr().err.strip()
    assert line == (f"case_study: error: parameter file {file}: control_law: unknown control law "
                    f"'objct_space' (did you mean 'object_space'?); known laws: joint_space, "
                    f"object_space, object_space_force (a law of your own: install its package; "
                    f"README, 'Tutorial: add a law')")
