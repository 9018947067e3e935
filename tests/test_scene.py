"""The simulator publishes ``scene/markers`` as the bytes of the message
:func:`coop_sim.scene.scene_markers` builds (:class:`coop_sim.scene.SceneEncoder`):
rclpy reads them back as rclpy's own serialization of that message, for states
along a run, for other arm models, and at any stamp."""
from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from rclpy.serialization import deserialize_message, serialize_message
from visualization_msgs.msg import MarkerArray

from coop_model.cooperative import CooperativeModel
from coop_model.parameters import CaseStudyParameters
from coop_sim.scene import SceneEncoder, scene_markers
from coop_sim.simulator import ClosedChainSimulator


def _simulator(radius: float = 0.105, params: CaseStudyParameters | None = None) -> ClosedChainSimulator:
    params = params or CaseStudyParameters.defaults()
    return ClosedChainSimulator.assembled(CooperativeModel.from_parameters(params, radius=radius),
                                          params.initial_object_pose)


@pytest.mark.parametrize("stamp", [(0, 0), (1, 999_999_999), (2**31 - 1, 5)])
def test_the_encoded_scene_is_the_message_scene_markers_builds(stamp):
    sim = _simulator()
    encoder = SceneEncoder(sim.model)
    rng = np.random.default_rng(3)
    for step in range(40):
        sim.step(rng.normal(0.0, 20.0, 6), 1e-3)
        if step % 10:
            continue
        expected = serialize_message(scene_markers(sim.model, sim.state, sim.outputs,
                                                   Time(sec=stamp[0], nanosec=stamp[1])))
        ours = encoder.encode(sim.state, sim.outputs, *stamp)
        assert len(ours) == len(expected)
        assert deserialize_message(ours, MarkerArray) == deserialize_message(expected, MarkerArray)


def test_the_encoder_follows_the_model_it_was_built_for():
    params = CaseStudyParameters.defaults()
    sim = _simulator(radius=0.2, params=params)
    ours = deserialize_message(SceneEncoder(sim.model).encode(sim.state, sim.outputs, 3, 4), MarkerArray)
    disk = ours.markers[2]
    assert disk.scale.x == disk.scale.y == pytest.approx(0.4)
    assert [len(m.points) for m in ours.markers] == [4, 4, 0, 2, 2]
    assert {m.header.stamp.sec for m in ours.markers} == {3}
    assert ours == deserialize_message(serialize_message(
        scene_markers(sim.model, sim.state, sim.outputs, Time(sec=3, nanosec=4))), MarkerArray)
