"""Test-session isolation: every pytest run gets its own ROS 2 domain on localhost only,
set before any test imports rclpy; with ``pytest -n N`` (pytest-xdist) every worker its
own, from one draw in the controller that the workers inherit."""
import os
import random

os.environ.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randint(1, 200)))
if "PYTEST_XDIST_WORKER" in os.environ:      # gw0, gw1, ...: disjoint slices of 1..200
    _slot = 200 // int(os.environ["PYTEST_XDIST_WORKER_COUNT"])
    _worker = int(os.environ["PYTEST_XDIST_WORKER"].removeprefix("gw"))
    os.environ["ROS_DOMAIN_ID"] = str(1 + _worker * _slot + int(os.environ["ROS_DOMAIN_ID"]) % _slot)
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

from coop_ros.dds import use_project_profile  # noqa: E402

use_project_profile()        # what every node process of the graph uses


import pytest  # noqa: E402  (after the environment is set)


@pytest.fixture(scope="module")
def params():
    """The project's shared parameters (docs/theory.md)."""
    from coop_model import CaseStudyParameters
    from coop_bringup.config import parameter_file as default_parameter_file
    return CaseStudyParameters.from_file(default_parameter_file())


@pytest.fixture(scope="module")
def model(params):
    """The nominal model (radius 0.1): what the IK and the controller believe."""
    from coop_model import CooperativeModel
    return CooperativeModel.from_parameters(params)


@pytest.fixture(scope="module")
def context():
    """A private rclpy context for the module's nodes."""
    import rclpy
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)
