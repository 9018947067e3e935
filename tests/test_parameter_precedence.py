"""One precedence rule for parameters: the shipped defaults, then the parameter files
in command-line order, then every ``-p`` value, whatever section a file sets and
wherever the ``-p`` stands (a file's node section never beats a ``-p``).  A
parameter file with unknown sections or keys is refused naming them; a malformed,
missing or list-topped file, a mixed int/float list or an unknown ROS argument is
one line on stderr and exit 1, never a traceback."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from coop_bringup.processes import stop_processes
from coop_bringup.config import parameter_file as default_parameter_file
from coop_model.command_line import CommandLineParameters, running_names, split_ros_arguments
from coop_model.parameters import ParameterError, check_parameter_file

VENV_BIN = Path(sys.executable).parent


@pytest.fixture()
def copy(tmp_path) -> Path:
    """A plain copy of the shipped parameter file."""
    path = tmp_path / "copy.yaml"
    path.write_text(default_parameter_file().read_text())
    return path


def edited(tmp_path: Path, name: str, change) -> Path:
    document = yaml.safe_load(default_parameter_file().read_text())
    change(document)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(document))
    return path


# -- the rule, ROS-free --------------------------------------------------------------

def test_a_later_p_beats_the_node_section_of_an_earlier_file(copy):
    _, command_line = split_ros_arguments(["exe", "--ros-args", "--params-file", str(copy),
                                           "-p", "control_law:=object_space"])
    assert command_line.resolve("coop_controller")["control_law"][0] == "object_space"


def test_a_p_beats_every_file_even_one_given_after_it(tmp_path, copy):
    _, command_line = split_ros_arguments(["exe", "--ros-args", "-p", "true_radius:=0.11",
                                           "--params-file", str(copy)])
    assert command_line.resolve("coop_sim")["true_radius"] == (0.11, "-p")


def test_files_apply_in_command_line_order_and_a_node_section_beats_the_wildcard_within_one(tmp_path):
    first = tmp_path / "a.yaml"
    first.write_text("coop_sim:\n  ros__parameters:\n    true_radius: 0.2\n")
    second = tmp_path / "b.yaml"
    second.write_text("/**:\n  ros__parameters:\n    true_radius: 0.3\n"
                      "coop_sim:\n  ros__parameters:\n    true_radius: 0.4\n")
    resolved = CommandLineParameters((("file", second), ("file", first))).resolve("coop_sim")
    assert resolved["true_radius"][0] == 0.2
    resolved = CommandLineParameters((("file", first), ("file", second))).resolve("coop_sim")
    assert resolved["true_radius"][0] == 0.4


def test_p_values_are_read_as_yaml_and_other_ros_arguments_are_left_for_rcl():
    rest, command_line = split_ros_arguments(
        ["exe", "--ros-args", "-r", "__node:=other", "-p", "gains.kd:=[1.0, 2.0]",
         "--param", "autostart:=false", "--log-level", "warn", "--", "tail"])
    assert rest == ["exe", "--ros-args", "-r", "__node:=other", "--log-level", "warn", "--", "tail"]
    resolved = command_line.resolve("other")
    assert resolved["gains.kd"][0] == [1.0, 2.0] and resolved["autostart"][0] is False


def test_a_node_scoped_p_applies_to_that_node_only_as_rcl_reads_it():
    _, command_line = split_ros_arguments(
        ["exe", "--ros-args", "-p", "coop_sim:true_radius:=0.11", "-p", "coop_controller:kp:=1.0",
         "-p", "gains.kd:=[1.0]"])
    assert command_line.resolve("coop_sim") == {"true_radius": (0.11, "-p"), "gains.kd": ([1.0], "-p")}
    assert command_line.resolve("coop_controller") == {"kp": (1.0, "-p"), "gains.kd": ([1.0], "-p")}
    assert command_line.foreign(["coop_sim"]) == "coop_controller:kp"
    assert command_line.foreign(["coop_sim", "coop_controller"]) is None


def test_a_renamed_node_keeps_its_class_section_and_takes_a_p_scoped_to_either_name(tmp_path):
    """``-r __node:=mine``: the files' ``coop_sim`` section still applies (sections go by
    the node's class), and ``-p mine:x`` (rcl's match) or ``-p coop_sim:x`` both reach it."""
    file = tmp_path / "radius.yaml"
    file.write_text("coop_sim:\n  ros__parameters:\n    true_radius: 0.2\n")
    _, command_line = split_ros_arguments(["exe", "--ros-args", "--params-file", str(file),
                                           "-p", "mine:duration:=3.0", "-p", "coop_sim:autostart:=false"])
    resolved = command_line.resolve("mine", section="coop_sim")
    assert resolved == {"true_radius": (0.2, f"parameter file {file}"), "duration": (3.0, "-p"),
                        "autostart": (False, "-p")}
    assert command_line.foreign(["mine", "coop_sim"]) is None


@pytest.mark.parametrize("rules, running", [
    ([], {"coop_sim": "coop_sim", "coop_controller": "coop_controller"}),
    (["-r", "__node:=x"], {"coop_sim": "x", "coop_controller": "x"}),
    (["-r", "coop_sim:__node:=s2"], {"coop_sim": "s2", "coop_controller": "coop_controller"}),
    (["--remap", "coop_controller:__name:=c2", "-r", "coop_controller:__node:=c3", "-r", "__ns:=/robot"],
     {"coop_sim": "coop_sim", "coop_controller": "c2"}),          # rcl takes the first rule
    (["-r", "coop_sim:__node:=x", "-r", "__node:=y"], {"coop_sim": "x", "coop_controller": "y"}),
])
def test_the_names_nodes_run_under_follow_rcls_node_remaps(rules, running):
    assert running_names(["--ros-args", *rules], ["coop_sim", "coop_controller"]) == running


@pytest.mark.parametrize("argv, message", [
    (["--ros-args", "-p"], "-p needs a value"),
    (["--ros-args", "-p", ":duration:=1.0"], "a node-scoped -p is NODE:name:=value"),
    (["--ros-args", "-p", "*:duration:=1.0"], "no wildcard: a -p without NODE: goes to every node"),
    (["--ros-args", "-p", "robot/coop_sim:duration:=1.0"], "no namespace"),
    (["--ros-args", "-p", "/coop_sim:duration:=1.0"], "no '/'"),
    (["--ros-args", "-p", "coop_sim::=1.0"], "a node-scoped -p is NODE:name:=value"),
    (["--ros-args", "-p", "kd"], "expected name:=value"),
    (["--ros-args", "-p", "kd:=[1,"], "not valid YAML"),
    (["--ros-args", "--params-file"], "--params-file needs a value"),
])
def test_malformed_parameter_arguments_are_refused(argv, message):
    with pytest.raises(ParameterError, match=message):
        split_ros_arguments(["exe"] + argv)


def test_the_shipped_file_passes_its_own_check():
    check_parameter_file(default_parameter_file())


@pytest.mark.parametrize("change, message", [
    (lambda d: d["coop_sim"]["ros__parameters"].update(duraton=2.0),
     "unknown parameter 'duraton' in section 'coop_sim' \\(did you mean 'duration'\\?\\)"),
    (lambda d: d.update(coop_simm={"ros__parameters": {"duration": 2.0}}),
     "unknown section 'coop_simm' \\(did you mean 'coop_sim'\\?\\)"),
    (lambda d: d["/**"]["ros__parameters"]["gains"].update(kpp=[1.0] * 6),
     "unknown parameter 'gains.kpp' in section '/\\*\\*' \\(did you mean 'gains.kp'\\?\\)"),
    (lambda d: d["coop_ik"]["ros__parameters"].update(control_law="object_space"),
     "unknown parameter 'control_law' in section 'coop_ik'"),
])
def test_unknown_sections_and_keys_are_refused_naming_them(tmp_path, change, message):
    with pytest.raises(ParameterError, match=message):
        check_parameter_file(edited(tmp_path, "typo.yaml", change))


def test_ros_parameters_and_a_shared_key_in_the_wildcard_are_known(tmp_path):
    path = tmp_path / "ok.yaml"
    path.write_text("/**:\n  ros__parameters:\n    use_sim_time: true\n    mode: lock_step\n"
                    "coop_controller:\n  ros__parameters:\n    gains:\n      kd: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]\n")
    check_parameter_file(path)


# -- the executables -----------------------------------------------------------------

def start(exe: str, *ros_args: str) -> subprocess.Popen:
    return subprocess.Popen([str(VENV_BIN / exe), "--ros-args", *ros_args], stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=dict(os.environ))


def first_line_with(process: subprocess.Popen, text: str, timeout: float = 90.0) -> str:
    """The first output line holding ``text`` (the process is stopped afterwards)."""
    try:
        deadline = time.monotonic() + timeout
        for line in process.stdout:
            if text in line:
                return line
            if time.monotonic() > deadline:
                break
        raise AssertionError(f"no line with {text!r} (exit code {process.poll()})")
    finally:
        stop_processes([process])


def test_controller_runs_the_law_given_with_p_after_a_copy_of_the_shipped_file(copy):
    line = first_line_with(start("controller_node", "--params-file", str(copy),
                                 "-p", "control_law:=object_space"), "controller, law")
    assert line.rstrip().endswith("law object_space")


def test_a_node_takes_a_p_scoped_to_its_name_and_refuses_one_scoped_to_another(tmp_path, copy):
    line = first_line_with(start("sim_node", "--params-file", str(copy), "-p", "coop_sim:true_radius:=0.11",
                                 "-p", "autostart:=false"), "simulation, true radius")
    assert "true radius 0.11 m" in line
    renamed = tmp_path / "radius.yaml"
    renamed.write_text("coop_sim:\n  ros__parameters:\n    true_radius: 0.11\n")
    line = first_line_with(start("sim_node", "-r", "__node:=mine", "--params-file", str(renamed),
                                 "-p", "mine:autostart:=false"), "simulation, true radius")
    assert "[mine]" in line and "true radius 0.11 m" in line and "waiting for ~/start" in line
    result = subprocess.run([str(VENV_BIN / "sim_node"), "--ros-args", "-p", "coop_controller:kp:=1.0"],
                            capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert result.returncode == 1
    assert result.stderr.strip() == ("error: -p coop_controller:kp: names node 'coop_controller', "
                                     "but this process runs only coop_sim")


def test_simulator_takes_the_radius_given_with_p_after_a_copy_of_the_shipped_file(copy):
    line = first_line_with(start("sim_node", "--params-file", str(copy), "-p", "true_radius:=0.11",
                                 "-p", "autostart:=false"), "simulation, true radius")
    assert "true radius 0.11 m" in line and "waiting for ~/start" in line


BAD_FILES = {
    "malformed": ("/**: [unclosed\n", "not valid YAML"),
    "list_topped": ("- a\n- b\n", "expected a mapping of node sections"),
    "unknown_key": ("coop_sim:\n  ros__parameters:\n    duraton: 2.0\n", "did you mean 'duration'"),
    "mixed_list": ("/**:\n  ros__parameters:\n    gains:\n      kd: [25, 20.0, 15.0, 25.0, 20.0, 15.0]\n",
                   "'gains.kd'"),
}


@pytest.mark.parametrize("exe", ["sim_node", "ik_node", "controller_node"])
@pytest.mark.parametrize("kind", sorted(BAD_FILES) + ["missing"])
def test_a_bad_parameter_file_is_one_line_and_exit_1(tmp_path, exe, kind):
    path = tmp_path / f"{kind}.yaml"
    if kind != "missing":
        path.write_text(BAD_FILES[kind][0])
    message = BAD_FILES[kind][1] if kind != "missing" else "cannot read it"
    result = subprocess.run([str(VENV_BIN / exe), "--ros-args", "--params-file", str(path)],
                            capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert result.returncode == 1, result.stderr
    assert message in result.stderr and str(path) in result.stderr
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("args", [["--no-such-flag"], ["-p", "kd"], ["--params-file"]])
def test_bad_ros_arguments_are_one_line_and_exit_1(args):
    result = subprocess.run([str(VENV_BIN / "controller_node"), "--ros-args", *args],
                            capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert result.returncode == 1
    assert result.stderr.startswith("error: ") and "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("text", ["coop_sim:\n  ros__parameters:\n    true_radius: 0.11\n    true_radius: 0.2\n",
                                  "coop_sim:\n  ros__parameters:\n    true_radius: 0.11\n"
                                  "coop_sim:\n  ros__parameters:\n    true_radius: 0.2\n"],
                         ids=["key_twice", "section_twice"])
def test_a_key_given_twice_is_refused_not_silently_the_last(tmp_path, text):
    path = tmp_path / "dup.yaml"
    path.write_text(text)
    with pytest.raises(ParameterError, match="is given twice"):
        check_parameter_file(path)
