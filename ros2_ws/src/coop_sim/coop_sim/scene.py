"""``scene/markers``: the arms, the disk and the tip-force arrows as a MarkerArray,
so that a bag can be watched in Foxglove or RViz (frame ``world``).

:func:`scene_markers` builds the message; :class:`SceneEncoder` writes the same
message's CDR bytes for the simulator to publish (rclpy serializes a template once;
each state then only writes its numbers into a copy: a few us instead of ~0.2 ms).
"""
from __future__ import annotations

import math
import struct

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from numba import njit
from visualization_msgs.msg import Marker, MarkerArray

from coop_model.cooperative import CooperativeModel
from coop_model.planar_arm import joint_positions

from .simulator import SimOutputs, SimState

__all__ = ["scene_markers", "SceneEncoder", "FORCE_SCALE", "scene_values", "write_scene"]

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


@njit(cache=True, nogil=True)
def scene_values(arrays, q, object_pose, tip_wrenches):
    """The numbers of the scene that change with the state, in :func:`_message`'s order:
    each arm's base, joints and tip (x, y), the disk's (x, y, qz, qw), then each tip's
    arrow (x, y of its start and its end); ``arrays``: the model's kernel arrays."""
    n = arrays.lengths.shape[1]
    out = np.empty(2 * 2 * (n + 1) + 4 + 2 * 4)
    at = 0
    tips = np.empty((2, 2))
    for j in range(2):
        points = joint_positions(arrays.bases[j], arrays.lengths[j], q[j * n:(j + 1) * n])
        for k in range(n + 1):
            out[at] = points[k, 0]
            out[at + 1] = points[k, 1]
            at += 2
        tips[j, 0], tips[j, 1] = points[n, 0], points[n, 1]
    phi = object_pose[2]
    out[at], out[at + 1] = object_pose[0], object_pose[1]
    out[at + 2], out[at + 3] = math.sin(0.5 * phi), math.cos(0.5 * phi)
    at += 4
    for j in range(2):
        out[at], out[at + 1] = tips[j, 0], tips[j, 1]
        out[at + 2] = tips[j, 0] + tip_wrenches[j, 0] * FORCE_SCALE
        out[at + 3] = tips[j, 1] + tip_wrenches[j, 1] * FORCE_SCALE
        at += 4
    return out


@njit(cache=True, nogil=True)
def write_scene(out, at, offsets, stamp_offsets, values, sec, nanosec):
    """Write ``values`` (:func:`scene_values`) and the stamp into the scene message
    starting at ``out[at]`` (uint8), at the offsets :class:`SceneEncoder` found."""
    word = np.empty(1, dtype=np.float64)
    word_bytes = word.view(np.uint8)
    for k in range(offsets.size):
        word[0] = values[k]
        for b in range(8):
            out[at + offsets[k] + b] = word_bytes[b]
    stamp = np.empty(2, dtype=np.uint32)
    stamp[0], stamp[1] = sec, nanosec
    stamp_bytes = stamp.view(np.uint8)
    for offset in stamp_offsets:
        for b in range(8):
            out[at + offset + b] = stamp_bytes[b]


def _values(model: CooperativeModel, state: SimState, outputs: SimOutputs) -> list[float]:
    """:func:`scene_values` of a state, as floats."""
    return scene_values(model.kernel_arrays(), np.asarray(state.q, dtype=float),
                        np.asarray(state.object_pose, dtype=float),
                        np.asarray(outputs.tip_wrenches, dtype=float)).tolist()


def _message(model: CooperativeModel, stamp: Time, values: list[float]) -> MarkerArray:
    """Links (line strips), the disk (a cylinder) and arrows for the tip forces, with
    the numbers of :func:`_values`."""
    markers = []
    at = 0
    for j, arm in enumerate(model.arms):
        links = _marker(stamp, j, Marker.LINE_STRIP, (0.2, 0.4, 0.9) if j == 0 else (0.9, 0.5, 0.1))
        links.scale.x = 0.02
        count = arm.dof + 1
        links.points = [Point(x=values[at + 2 * k], y=values[at + 2 * k + 1]) for k in range(count)]
        at += 2 * count
        markers.append(links)
    disk = _marker(stamp, 2, Marker.CYLINDER, (0.6, 0.6, 0.6))
    disk.pose.position.x, disk.pose.position.y = values[at], values[at + 1]
    disk.pose.orientation.z, disk.pose.orientation.w = values[at + 2], values[at + 3]
    at += 4
    disk.scale.x = disk.scale.y = 2.0 * model.radius
    disk.scale.z = 0.01
    markers.append(disk)
    for j in range(len(model.arms)):
        arrow = _marker(stamp, 3 + j, Marker.ARROW, (0.1, 0.8, 0.2))
        arrow.points = [Point(x=values[at], y=values[at + 1]), Point(x=values[at + 2], y=values[at + 3])]
        at += 4
        arrow.scale.x, arrow.scale.y, arrow.scale.z = 0.005, 0.01, 0.01
        markers.append(arrow)
    return MarkerArray(markers=markers)


def scene_markers(model: CooperativeModel, state: SimState, outputs: SimOutputs,
                  stamp: Time) -> MarkerArray:
    """Links (line strips), the disk (a cylinder) and arrows for the tip forces."""
    return _message(model, stamp, _values(model, state, outputs))


class SceneEncoder:
    """:func:`scene_markers` of ``model`` as CDR bytes, without building the message.

    rclpy serializes the scene once with a distinct sentinel in place of each number
    that changes (and of the stamp); the offsets of the sentinels in those bytes are
    where :meth:`encode` writes a state's numbers into a copy.  The bytes are the
    message :func:`scene_markers` builds (cross-checked in tests/test_scene.py); the
    padding bytes are the template's.
    """

    _SENTINEL_STAMP = (1_234_567_891, 987_654_321)

    def __init__(self, model: CooperativeModel) -> None:
        from rclpy.serialization import serialize_message

        self.model = model
        count = sum(2 * (arm.dof + 1) for arm in model.arms) + 4 + 4 * len(model.arms)
        # tiny, distinct doubles: nothing else in a scene has these bytes
        sentinels = [-(1.0 + k / 64.0) * 2.0 ** -900 for k in range(count)]
        template = serialize_message(_message(model, Time(sec=self._SENTINEL_STAMP[0],
                                                          nanosec=self._SENTINEL_STAMP[1]), sentinels))
        #: the serialized scene with the sentinels
        self.template = bytes(template)
        #: where each number of :func:`scene_values` goes, and each marker's stamp
        self.offsets = np.array([self._find(struct.pack("<d", value), 1)[0] for value in sentinels],
                                dtype=np.int64)
        self.stamp_offsets = np.array(self._find(struct.pack("<iI", *self._SENTINEL_STAMP),
                                                 len(model.arms) * 2 + 1), dtype=np.int64)

    def _find(self, pattern: bytes, expected: int) -> list[int]:
        offsets, at = [], self.template.find(pattern)
        while at >= 0:
            offsets.append(at)
            at = self.template.find(pattern, at + 1)
        if len(offsets) != expected:
            raise RuntimeError(f"scene template: {pattern.hex()} found {len(offsets)} times, not {expected}")
        return offsets

    def encode(self, state: SimState, outputs: SimOutputs, sec: int, nanosec: int) -> bytes:
        """The serialized :func:`scene_markers` message of ``state`` stamped (sec, nanosec)."""
        out = np.frombuffer(bytearray(self.template), dtype=np.uint8)
        write_scene(out, 0, self.offsets, self.stamp_offsets,
                    np.array(_values(self.model, state, outputs)), sec, nanosec)
        return out.tobytes()
