"""``colcon build`` + ``ros2 run`` on a full ROS 2 install, emulated: the workspace
builds with colcon (ament_python, setuptools from the venv), every executable lands
where ``ros2 run <pkg> <exe>`` looks (``install/<pkg>/lib/<pkg>/<exe>``), and the
nodes started from the install tree, with the environment its ``local_setup`` would
set, come up (their topics appear) and exit cleanly on SIGINT.

The build runs once per module (about 10 s)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node

ROOT = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent
PACKAGES = ("coop_model", "coop_ros", "coop_sim", "coop_ik", "coop_control", "coop_bag", "coop_bringup",
            "coop_foxglove")
EXECUTABLES = [("coop_sim", "sim_node"), ("coop_ik", "ik_node"), ("coop_control", "controller_node"),
               ("coop_bag", "coop_bag"), ("coop_bringup", "case_study"), ("coop_bringup", "coop_host"),
               ("coop_foxglove", "foxglove_bridge")]
#: Per executable: its node name, topics it publishes and topics it subscribes
#: (docs/architecture.md §3).
NODE_TOPICS = {
    ("coop_sim", "sim_node"): ("coop_sim", {"/joint_states", "/clock", "/diagnostics", "/object/pose",
                                            "/object/twist", "/object/internal_wrench",
                                            "/arm1/tip_wrench", "/arm2/tip_wrench", "/scene/markers"},
                               {"/effort_commands", "/diagnostics"}),
    ("coop_ik", "ik_node"): ("coop_ik", {"/joint_reference", "/diagnostics"}, {"/object/goal"}),
    ("coop_control", "controller_node"): ("coop_controller",
                                          {"/effort_commands", "/controller/object_space_error",
                                           "/diagnostics"},
                                          {"/joint_states", "/joint_reference", "/diagnostics"}),
}


def _clean_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH")}
    env["PATH"] = f"{VENV_BIN}{os.pathsep}{env.get('PATH', '')}"
    return env


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    """``colcon build`` of ros2_ws/src into a temporary build and install base."""
    colcon = VENV_BIN / "colcon"
    if not colcon.exists():
        pytest.skip("colcon is not installed in the venv (requirements-dev.txt)")
    base = tmp_path_factory.mktemp("colcon")
    result = subprocess.run(
        [str(colcon), "--log-base", str(base / "log"), "build",
         "--base-paths", str(ROOT / "ros2_ws" / "src"),
         "--build-base", str(base / "build"), "--install-base", str(base / "install")],
        cwd=base, env=_clean_env(), capture_output=True, text=True, timeout=600)
    return {"result": result, "install": base / "install"}


def _local_setup_env(install: Path) -> dict[str, str]:
    """What ``source install/local_setup.sh`` sets: each package's ``package.dsv``
    names hook ``.dsv`` files of ``prepend-non-duplicate;VARIABLE;relative path``."""
    env = _clean_env()
    for package in PACKAGES:
        prefix = install / package
        package_dsv = prefix / "share" / package / "package.dsv"
        for line in package_dsv.read_text().splitlines():
            kind, _, hook = line.partition(";")
            if kind != "source" or not hook.endswith(".dsv"):
                continue
            for entry in (prefix / hook).read_text().splitlines():
                parts = entry.split(";")
                if len(parts) != 3 or not parts[0].startswith("prepend"):
                    continue
                _, variable, relative = parts
                value = str(prefix / relative) if relative else str(prefix)
                existing = [p for p in env.get(variable, "").split(os.pathsep) if p and p != value]
                env[variable] = os.pathsep.join([value, *existing])
    # the ROS 2 underlay: the venv holds rclpy and the message packages' ament index
    env["AMENT_PREFIX_PATH"] = os.pathsep.join([env["AMENT_PREFIX_PATH"], str(VENV_BIN.parent)])
    return env


def test_colcon_build_succeeds_for_every_package(workspace):
    result = workspace["result"]
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-4000:]
    for package in PACKAGES:
        assert f"Finished <<< {package}" in result.stdout, package


def test_colcon_build_uses_the_venv_setuptools_without_deprecation_warnings(workspace):
    output = workspace["result"].stdout + workspace["result"].stderr
    assert "SetuptoolsDeprecationWarning" not in output
    assert "Traceback" not in output


@pytest.mark.parametrize("package, executable", EXECUTABLES, ids=[e for _, e in EXECUTABLES])
def test_executable_is_installed_where_ros2_run_looks(workspace, package, executable):
    path = workspace["install"] / package / "lib" / package / executable
    assert path.is_file()
    assert os.access(path, os.X_OK)
    assert path.read_text().startswith(f"#!{VENV_BIN}/python")


def test_install_tree_indexes_every_package_and_ships_the_parameter_file(workspace):
    install = workspace["install"]
    for package in PACKAGES:
        assert (install / package / "share" / "ament_index" / "resource_index" / "packages"
                / package).is_file(), package
        assert (install / package / "share" / package / "package.xml").is_file(), package
    assert (install / "coop_bringup" / "share" / "coop_bringup" / "config" / "case_study.yaml").is_file()
    # the middleware profile every node applies (coop_ros.dds), next to its module
    assert list((install / "coop_ros").glob("lib/python*/site-packages/coop_ros/fastdds_profile.xml"))


def test_installed_environment_imports_the_install_tree_and_its_parameter_file(workspace):
    env = _local_setup_env(workspace["install"])
    probe = ("import coop_sim.sim_node as s; from coop_bringup.config import parameter_file "
             "as f; print(s.__file__); print(f())")
    result = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True,
                            timeout=120, cwd=workspace["install"])
    assert result.returncode == 0, result.stderr
    module, parameter_file = result.stdout.split()
    assert module.startswith(str(workspace["install"] / "coop_sim"))
    assert parameter_file == str(workspace["install"] / "coop_bringup" / "share" / "coop_bringup"
                                 / "config" / "case_study.yaml")


@pytest.fixture(scope="module")
def observer():
    """An rclpy node in the tests' ROS_DOMAIN_ID, watching the graph."""
    context = Context()
    rclpy.init(context=context)
    node = Node("test_ros2_run_observer", context=context)
    yield node
    node.destroy_node()
    rclpy.try_shutdown(context=context)


def _node_topics(observer: Node, node_name: str) -> tuple[set[str], set[str]]:
    """(published, subscribed) topics of the node ``node_name`` as the graph shows them."""
    try:
        published = observer.get_publisher_names_and_types_by_node(node_name, NAMESPACE)
        subscribed = observer.get_subscriber_names_and_types_by_node(node_name, NAMESPACE)
    except Exception:  # NodeNameNonExistentError: not discovered yet
        return set(), set()
    return {name for name, _ in published}, {name for name, _ in subscribed}


#: The launched nodes get a namespace of their own, so that the graph check cannot
#: confuse them with same-named nodes of other tests (the nodes' topic names are
#: relative: a namespace moves them all).
NAMESPACE = "/ros2_run_test"


@pytest.fixture(scope="module")
def launched(workspace):
    """sim_node, ik_node and controller_node started from the install tree at once
    (their first start compiles the numba kernels next to the installed sources)."""
    assert workspace["result"].returncode == 0, "colcon build failed"
    env = _local_setup_env(workspace["install"])
    processes = {}
    for package, executable in NODE_TOPICS:
        path = workspace["install"] / package / "lib" / package / executable
        processes[package, executable] = subprocess.Popen(
            [str(path), "--ros-args", "-r", f"__ns:={NAMESPACE}"], env=env, cwd=workspace["install"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    yield processes
    for process in processes.values():
        if process.poll() is None:
            process.kill()
        process.communicate()


@pytest.mark.parametrize("package, executable", list(NODE_TOPICS), ids=[e for _, e in NODE_TOPICS])
def test_installed_node_comes_up_and_exits_cleanly_on_sigint(launched, observer, package, executable):
    process = launched[package, executable]
    node_name, publishes, subscribes = NODE_TOPICS[package, executable]
    publishes = {NAMESPACE + topic for topic in publishes}
    subscribes = {NAMESPACE + topic for topic in subscribes}

    def up() -> bool:
        published, subscribed = _node_topics(observer, node_name)
        return publishes <= published and subscribes <= subscribed
    deadline = time.monotonic() + 300.0   # a first start compiles the numba kernels
    while not up() and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    assert process.poll() is None, f"{executable} exited early: {process.communicate()[1][-3000:]}"
    published, subscribed = _node_topics(observer, node_name)
    assert publishes <= published, f"{node_name} does not publish {publishes - published}"
    assert subscribes <= subscribed, f"{node_name} does not subscribe {subscribes - subscribed}"
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 0, stderr[-3000:]
    assert "Traceback" not in stderr


def test_installed_nodes_started_by_hand_in_any_order_reach_the_goal(workspace, tmp_path):
    """tests/test_by_hand.py's run (recorder, IK, simulator, then the controller last) with
    the executables of the install tree and the environment of its local_setup."""
    from test_by_hand import check_run, run_by_hand
    assert workspace["result"].returncode == 0, "colcon build failed"
    packages = {"ik_node": "coop_ik", "controller_node": "coop_control", "sim_node": "coop_sim",
                "coop_bag": "coop_bag"}
    install = workspace["install"]
    order = ["ik", "sim", "controller"]
    check_run(run_by_hand(order, tmp_path, env=_local_setup_env(install),
                          where=lambda name: install / packages[name] / "lib" / packages[name] / name),
              order)
