"""``scene/markers``: the arms, the disk and the tip-force arrows as a MarkerArray,
so that a bag can be watched in Foxglove or RViz (frame ``world``)."""
from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from visualization_msgs.msg import Marker, MarkerArray

from coop_model.cooperative import CooperativeModel

from .simulator import SimOutputs, SimState

__all__ = ["scene_markers"]

#: Newtons per metre of arrow length.
FORCE_SCALE = 0.01


def _marker(stamp: Time, marker_id: int, kind: int, rgb: tuple[float, float, float]) -> Marker:
    marker = Marker()
    marker.header.stamp = stamp
    marker.header.frame_id = "world"
    marker.ns = "coop"
    marker.id = marker_id
    marker.type = kind
    marker.action = Marker.ADD
    marker.pose.orientation.w = 1.0
    marker.color.r, marker.color.g, marker.color.b = rgb
    marker.color.a = 1.0
    return marker


def scene_markers(model: CooperativeModel, state: SimState, outputs: SimOutputs,
                  stamp: Time) -> MarkerArray:
    """Links (line strips), the disk (a cylinder) and arrows for the tip forces."""
    markers = []
    for j, (arm, q) in enumerate(zip(model.arms, model.split(state.q))):
        links = _marker(stamp, j, Marker.LINE_STRIP, (0.2, 0.4, 0.9) if j == 0 else (0.9, 0.5, 0.1))
        links.scale.x = 0.02
        links.points = [Point(x=float(x), y=float(y)) for x, y in arm.joint_positions(q)]
        markers.append(links)
    disk = _marker(stamp, 2, Marker.CYLINDER, (0.6, 0.6, 0.6))
    disk.pose.position.x, disk.pose.position.y = float(state.object_pose[0]), float(state.object_pose[1])
    disk.pose.orientation.z = math.sin(0.5 * state.object_pose[2])
    disk.pose.orientation.w = math.cos(0.5 * state.object_pose[2])
    disk.scale.x = disk.scale.y = 2.0 * model.radius
    disk.scale.z = 0.01
    markers.append(disk)
    for j, tip in enumerate(model.tip_poses(state.q)):
        arrow = _marker(stamp, 3 + j, Marker.ARROW, (0.1, 0.8, 0.2))
        force = np.asarray(outputs.tip_wrenches[j][:2]) * FORCE_SCALE
        arrow.points = [Point(x=float(tip[0]), y=float(tip[1])),
                        Point(x=float(tip[0] + force[0]), y=float(tip[1] + force[1]))]
        arrow.scale.x, arrow.scale.y, arrow.scale.z = 0.005, 0.01, 0.01
        markers.append(arrow)
    return MarkerArray(markers=markers)
