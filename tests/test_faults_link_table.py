"""Off the happy path, item 4: a link table the graph cannot carry is refused at start.

The finding: ``controller_node`` accepted a parameter file with 2-link arms (every
size consistent with ``arm.link_lengths``) and died with a FATAL traceback at the
first state: the graph's messages carry JOINT_NAMES, 3 joints per arm.  No node
supports another size end to end (the simulator's core would integrate it, but its
messages would not fit JOINT_NAMES; the CLIK kernels are written for 3R arms).

The rule: the simulator, IK and controller refuse such a table at start-up with one
line naming ``arm.link_lengths`` and the size the graph needs; the executables exit 1
(run_node's ParameterError path), no traceback."""
from __future__ import annotations

import os
import subprocess

import pytest
import yaml
from rclpy.parameter import Parameter

from coop_control.controller_node import ControllerNode
from coop_ik.ik_node import IkNode
from coop_model.parameters import ParameterError
from coop_sim.sim_node import SimNode
from test_faults_helpers import VENV_BIN

NODES = {"sim_node": SimNode, "ik_node": IkNode, "controller_node": ControllerNode}
EXPECTED = ("parameter 'arm.link_lengths' must have 3 values, one per joint of each arm on the "
            "graph's topics (arm1_joint1, arm1_joint2, arm1_joint3, arm2_joint1, arm2_joint2, "
            "arm2_joint3), got {links}")


def link_table(links: int) -> dict[str, dict]:
    """A parameter file's sections for two ``links``-link arms, every size consistent."""
    joints = 2 * links
    shared = {"arm": {"link_lengths": [0.9 / links] * links, "link_com": [0.45 / links] * links,
                      "link_mass": [1.0] * links, "link_inertia": [0.01] * links},
              "initial": {"joint_positions": [0.5] * joints},
              "gains": {"kp": [1000.0] * joints, "kd": [10.0] * joints}}
    return {"/**": {"ros__parameters": shared},
            "coop_sim": {"ros__parameters": {"brake_damping": [10.0] * joints,
                                             "effort_limit": [1000.0] * joints}}}


def _flat(mapping: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in mapping.items():
        out.update(_flat(value, f"{prefix}{key}.") if isinstance(value, dict) else {prefix + key: value})
    return out


def overrides(links: int, exe: str) -> list[Parameter]:
    """The same table as one node's parameter overrides (a passive simulator)."""
    sections = link_table(links)
    values = _flat(sections["/**"]["ros__parameters"])
    if exe == "sim_node":
        values.update(sections["coop_sim"]["ros__parameters"], autostart=False)
    return [Parameter(name, value=value) for name, value in values.items()]


@pytest.mark.parametrize("links", [2, 4])
@pytest.mark.parametrize("exe", list(NODES))
def test_node_refuses_a_link_table_other_than_3_per_arm_naming_it(context, exe, links):
    with pytest.raises(ParameterError) as caught:
        NODES[exe](context=context, parameter_overrides=overrides(links, exe)).destroy_node()
    assert str(caught.value) == EXPECTED.format(links=links)


@pytest.mark.parametrize("exe", list(NODES))
def test_executable_with_a_2_link_parameter_file_exits_1_with_one_line(exe, tmp_path):
    """The reported repro, for every node: ``<exe> --ros-args --params-file F``."""
    params = tmp_path / "two_links.yaml"
    params.write_text(yaml.safe_dump(link_table(2)))
    result = subprocess.run([str(VENV_BIN / exe), "--ros-args", "--params-file", str(params)],
                            capture_output=True, text=True, timeout=120, env=dict(os.environ))
    assert result.returncode == 1, result.stderr
    assert result.stderr.splitlines() == [f"error: {EXPECTED.format(links=2)}"]
    assert "Traceback" not in result.stderr + result.stdout
