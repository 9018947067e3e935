"""The simulator's optional topics published from a thread of their own.

``object/pose``, ``object/twist``, ``object/internal_wrench`` and the tip wrenches go
out only while someone subscribes (a recorder, the Foxglove bridge).  Computing the
wrenches (one more solve of the saddle system) and publishing five messages per step
on the stepping thread cost it more than the rest of a step.  Here the stepping thread
only copies the state, the held torque and the stamp into a ring; a worker thread runs
one numba kernel for its whole life, without the GIL (a Python thread that takes the
GIL even once a millisecond costs the stepping thread a third of its speed): it looks
at the ring every half millisecond, computes the wrenches of each new row as
:attr:`coop_sim.simulator.ClosedChainSimulator.outputs` does, writes each message's
stamp and values into its buffer (the bytes of :class:`coop_model.cdr.StampedEncoder`,
byte for byte) and publishes it through rcl (:mod:`coop_ros.native_publish`), on the
other core.

The scene markers (``scene/markers``, every ``marker_period``) go the same way.  The
messages of a step go out after its ``joint_states``, within a few milliseconds;
:meth:`DeferredStreams.flush` sends everything pushed (the end of a run).  A tip
wrench the controller takes (the force law) is not deferred: it must reach the
controller before the state it belongs to (:class:`coop_sim.state_topics.StateTopics`).
"""
from __future__ import annotations

import math
import threading
import time
from typing import Sequence

import numpy as np
from numba import njit

from coop_model import cdr
from coop_model.cooperative import CooperativeModel
from coop_model.kinetostatics import reported_wrench, rotate
from coop_ros.native_publish import (SlotTable, publish, publisher_address, rcl_publish_address,
                                     sleep_us, usleep_address)

from . import closed_chain
from .scene import SceneEncoder, scene_values, write_scene

__all__ = ["DeferredStreams", "POSE", "TWIST", "TIP1", "TIP2", "INTERNAL", "MARKERS", "STREAMS",
           "CAPACITY"]

#: the streams, in the order of the publishers given to DeferredStreams
POSE, TWIST, TIP1, TIP2, INTERNAL, MARKERS = range(6)
STREAMS = 6
#: rows the ring holds (s at 1 kHz); a full ring is flushed on the stepping thread
CAPACITY = 4096
#: microseconds between two looks of the worker at an empty ring
WORKER_PERIOD_US = 500
#: the ring's control words: rows pushed, rows published, stop, failed rcl calls
_HEAD, _TAIL, _STOP, _FAILED = range(4)


@njit(cache=True, nogil=True)
def _put(values, row, first, a, b, c, d, e, f):
    values[row, first] = a
    values[row, first + 1] = b
    values[row, first + 2] = c
    values[row, first + 3] = d
    values[row, first + 4] = e
    values[row, first + 5] = f


@njit(cache=True, nogil=True)
def _publish_rows(arrays, xs, taus, stamps, wanted, begin, end, values, int32, first, scene,
                  function, publishers, messages) -> int:
    """Encode and publish rows ``begin`` to ``end`` (ring indices modulo its size) of the
    wanted streams; the number of rcl calls that failed.  ``scene``: the markers'
    (byte view of the buffers, value offsets, stamp offsets)."""
    n = arrays.lengths.shape[1]
    nq = 2 * n + 3
    capacity = xs.shape[0]
    failed = 0
    for row in range(begin, end):
        i = row % capacity
        x, mask = xs[i], wanted[i]
        sec = stamps[i] // 1_000_000_000
        nanosec = stamps[i] - sec * 1_000_000_000
        phi = x[2 * n + 2]
        _put(values, POSE, first, x[2 * n], x[2 * n + 1], 0.0, 0.0, 0.0, math.sin(0.5 * phi))
        values[POSE, first + 6] = math.cos(0.5 * phi)
        _put(values, TWIST, first, x[nq + 2 * n], x[nq + 2 * n + 1], 0.0, 0.0, 0.0, x[nq + 2 * n + 2])
        if mask[TIP1] or mask[TIP2] or mask[INTERNAL] or mask[MARKERS]:
            lam = closed_chain.derivative(arrays, x, taus[i])[1]
            for j in range(2):
                _put(values, TIP1 + j, first, lam[j, 0], lam[j, 1], 0.0, 0.0, 0.0, lam[j, 2])
            h1 = reported_wrench(lam[0].copy(), rotate(phi, arrays.grasp_points[0]))
            h2 = reported_wrench(lam[1].copy(), rotate(phi, arrays.grasp_points[1]))
            _put(values, INTERNAL, first, 0.5 * (h1[0] - h2[0]), 0.5 * (h1[1] - h2[1]), 0.0, 0.0, 0.0,
                 0.5 * (h1[2] - h2[2]))
            if mask[MARKERS]:
                data, offsets, stamp_offsets = scene
                write_scene(data[MARKERS], 4, offsets, stamp_offsets,
                            scene_values(arrays, x[:2 * n], x[2 * n:2 * n + 3], lam), sec, nanosec)
        for stream in range(STREAMS):
            if mask[stream]:
                if stream != MARKERS:
                    int32[stream, 2] = sec
                    int32[stream, 3] = nanosec
                if publish(function, publishers[stream], messages[stream]) != 0:
                    failed += 1
    return failed


@njit(cache=True, nogil=True)
def _serve(control, arrays, xs, taus, stamps, wanted, values, int32, first, scene, function, publishers,
           messages, usleep) -> None:
    """The worker: publish the rows pushed (``control[_HEAD]``) as they come, until
    ``control[_STOP]``, then the rest; ``control[_TAIL]`` says how far it got."""
    while True:
        head, stop = control[_HEAD], control[_STOP]
        tail = control[_TAIL]
        if head > tail:
            control[_FAILED] += _publish_rows(arrays, xs, taus, stamps, wanted, tail, head, values, int32,
                                              first, scene, function, publishers, messages)
            control[_TAIL] = head
        elif stop:
            return
        else:
            sleep_us(usleep, WORKER_PERIOD_US)


class DeferredStreams:
    """The worker of the module docstring for the publishers ``publishers`` (pose,
    twist, tip 1, tip 2, internal wrench, all with ``frame``, and the scene markers, in
    that order) of a simulator of ``model``."""

    def __init__(self, publishers: Sequence, model: CooperativeModel, frame: str) -> None:
        if len(publishers) != STREAMS:
            raise ValueError(f"DeferredStreams needs {STREAMS} publishers, got {len(publishers)}")
        self._publishers = list(publishers)
        self.model = model
        self._arrays = arrays = model.kernel_arrays()
        n = arrays.lengths.shape[1]
        encoders = [cdr.StampedEncoder(7, frame)] + [cdr.StampedEncoder(6, frame)] * 4
        scene = SceneEncoder(model)
        #: the messages' buffers (:class:`coop_ros.native_publish.SlotTable`)
        self.slots = SlotTable([e.pack(0, 0, *([0.0] * e.count)) for e in encoders] + [scene.template])
        self._first_value = (encoders[0].values_at + 4) // 8
        self._scene = (self.slots.float64.view(np.uint8), scene.offsets, scene.stamp_offsets)
        self._addresses = np.array([publisher_address(p) for p in publishers], dtype=np.uint64)
        self._function = np.uint64(rcl_publish_address())
        size = 2 * (2 * n + 3)
        self._xs = np.zeros((CAPACITY, size))
        self._taus = np.zeros((CAPACITY, 2 * n))
        self._stamps = np.zeros(CAPACITY, dtype=np.int64)
        self._wanted = np.zeros((CAPACITY, STREAMS), dtype=np.bool_)
        self._control = np.zeros(4, dtype=np.int64)
        arguments = (self._control, self._arrays, self._xs, self._taus, self._stamps, self._wanted,
                     self.slots.float64, self.slots.int32, self._first_value, self._scene, self._function,
                     self._addresses, self.slots.messages, np.uint64(usleep_address()))
        # compiled (or loaded) here, at once: a compile in the worker would hold the GIL
        # for seconds in the middle of a run
        self._control[_STOP] = 1
        _serve(*arguments)
        self._control[_STOP] = 0
        self._thread = threading.Thread(target=_serve, name="coop_sim_streams", daemon=True, args=arguments)

    def _start(self) -> None:
        if self._thread.ident is None and not self._control[_STOP]:      # not started yet
            self._thread.start()

    @property
    def failed(self) -> int:
        """rcl calls that failed (0 but when a publisher is gone)."""
        return int(self._control[_FAILED])

    def push(self, stamp_ns: int, x: np.ndarray, tau: np.ndarray, wanted: np.ndarray) -> None:
        """The state vector ``x``, held torque ``tau`` and stamp of one step, and the
        streams ``wanted`` (bools, :data:`STREAMS` of them), to publish; waits while
        the ring is full."""
        control = self._control
        if control[_HEAD] == 0:
            self._start()
        head = int(control[_HEAD])
        while head - int(control[_TAIL]) >= CAPACITY:
            time.sleep(WORKER_PERIOD_US * 1e-6)
        i = head % CAPACITY
        self._xs[i] = x
        self._taus[i] = tau
        self._stamps[i] = stamp_ns
        self._wanted[i] = wanted
        control[_HEAD] = head + 1          # after the row: the worker reads it next

    def flush(self, timeout: float = 5.0) -> bool:
        """Wait until every row pushed so far is published (False: ``timeout`` s passed)."""
        deadline = time.monotonic() + timeout
        while self._control[_TAIL] < self._control[_HEAD]:
            if time.monotonic() > deadline or not self._thread.is_alive():
                return False
            time.sleep(WORKER_PERIOD_US * 1e-6)
        return True

    def close(self) -> None:
        """Publish what is left and stop the worker (before the publishers go)."""
        self._control[_STOP] = 1
        if self._thread.ident is not None:
            self._thread.join()
