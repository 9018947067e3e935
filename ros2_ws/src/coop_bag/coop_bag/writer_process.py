"""The recorder's bag writer as a process of its own.

Writing a message to MCAP and counting what a recording missed cost Python time per
message; in the recorder's process that time holds the interpreter lock its node's
executor (and, in one process, the whole graph) needs.  Here a child process
(``python -m coop_bag.writer_process``) owns the :class:`~coop_bag.writer.BagWriter`
and the :class:`~coop_bag.losses.LossCounter`; the recorder hands it each take as one
batch through a pipe (length-prefixed pickles) and reads back, every
:data:`STATUS_PERIOD` s, what was written per topic and, every :data:`REPORT_PERIOD` s,
what was missed.

- **Start.** :class:`WriterProcess` checks its arguments in the caller
  (:func:`~coop_bag.writer.check_bag_options`: BagError before any process or file
  exists), starts the child and returns; :meth:`WriterProcess.wait_open` waits for
  the child to have created the bag.
- **Parent death.** The child dies with the process that started it
  (PR_SET_PDEATHSIG), and leaves the bag as a crash does (``coop_bag recover``); it
  ignores SIGINT, SIGTERM and SIGHUP, which a terminal or a runner send to the whole process
  group: the recorder decides when the bag is finished (:meth:`WriterProcess.close`).
- **Back pressure.** The pipe holds :data:`PIPE_BYTES`; a child that falls behind
  blocks the recorder's next hand-over instead of losing messages.
"""
from __future__ import annotations

import ctypes
import errno
import fcntl
import os
import pickle
import select
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from coop_model.signals import STOP_SIGNALS

from .errors import BagError

__all__ = ["WriterProcess", "STATUS_PERIOD", "REPORT_PERIOD", "PIPE_BYTES"]

#: seconds between two status reports of the child (counts written)
STATUS_PERIOD = 0.25
#: seconds between two reports of what was missed (with a status report)
REPORT_PERIOD = 1.0
#: bytes the pipe to the child holds (F_SETPIPE_SZ; the system's limit where lower)
PIPE_BYTES = 1 << 20
#: seconds the child may take to import and create the bag
OPEN_TIMEOUT = 60.0
#: seconds the child may take to write its backlog and finish the bag
CLOSE_TIMEOUT = 300.0
_HEADER = struct.Struct("<Q")
_F_SETPIPE_SZ = 1031
_PR_SET_PDEATHSIG = 1


def _send(fd: int, message: Any) -> None:
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    view = memoryview(_HEADER.pack(len(data)) + data)
    while view:
        view = view[os.write(fd, view):]


class _Frames:
    """Messages from a pipe's bytes, as they arrive."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self._buffer = bytearray()
        self.closed = False

    def read(self, size: int = 1 << 20) -> None:
        """Read what is there (blocking unless the fd is non-blocking)."""
        try:
            data = os.read(self.fd, size)
        except BlockingIOError:
            return
        if not data:
            self.closed = True
        self._buffer += data

    def messages(self) -> Iterator[Any]:
        buffer = self._buffer
        while len(buffer) >= _HEADER.size:
            (size,) = _HEADER.unpack_from(buffer)
            end = _HEADER.size + size
            if len(buffer) < end:
                return
            message = pickle.loads(buffer[_HEADER.size:end])
            del buffer[:end]
            yield message


class WriterProcess:
    """The parent's side: a bag being written by a child process.

    Arguments as :class:`~coop_bag.writer.BagWriter`'s, plus ``period_ns``, the step
    grid of the loss count.  Thread safe (a recorder's timer hands over batches while
    another thread may read its counts).
    """

    def __init__(self, path: str | Path, *, period_ns: int, **options: Any) -> None:
        from .writer import check_bag_options
        self.path = check_bag_options(path, **options)
        self.counts: dict[str, int] = {}
        self.report: dict[str, dict[str, int]] = {}
        self.written = 0
        self.error: BagError | None = None
        self.closed = False
        self._lost: dict[str, int] = {}
        self._lock = threading.RLock()
        command = [sys.executable, "-m", "coop_bag.writer_process", str(os.getpid())]
        # this interpreter's path: the child imports the same coop_bag, however it was found
        environment = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
        self._process = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                         env=environment)
        try:
            fcntl.fcntl(self._process.stdin.fileno(), _F_SETPIPE_SZ, PIPE_BYTES)
        except OSError:         # above /proc/sys/fs/pipe-max-size: the default stays
            pass
        self._out = self._process.stdin.fileno()
        self._frames = _Frames(self._process.stdout.fileno())
        self._opened = self._broken = False
        self._document: dict[str, Any] | None = None    # the child's, once it closed the bag
        self._put(("open", str(self.path), dict(options), int(period_ns)))

    # -- talking to the child -------------------------------------------------------------
    def _put(self, message: Any) -> None:
        with self._lock:
            if self._broken:
                return
            try:
                _send(self._out, message)
            except OSError:         # EPIPE: the child is gone
                self._broken = True
                self.error = self.error or self._gone()

    def _gone(self) -> BagError:
        code = self._process.wait()
        return BagError(f"the bag writer process exited with code {code}; "
                        f"coop_bag recover {self.path} rebuilds what it wrote")

    def _handle(self, message: tuple) -> None:
        kind = message[0]
        if kind == "opened":
            self._opened = True
        elif kind == "status":
            _, self.counts, report, self.written, error = message
            if report is not None:
                self.report = report
            if error is not None and self.error is None:
                self.error = BagError(error)
        elif kind == "failed":          # the bag could not be created
            self.error = BagError(message[1])
        elif kind == "closed":
            self._document = message[1]

    def _receive(self, until, timeout: float) -> None:
        """Read the child's messages until ``until()`` or it is gone; BagError after
        ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while not until():
            if self._frames.closed:
                if self.error is None:
                    self.error = self._gone()
                return
            left = deadline - time.monotonic()
            if left <= 0:
                raise BagError(f"the bag writer process did not answer within {timeout:g} s")
            if select.select([self._frames.fd], [], [], min(left, 0.5))[0]:
                self._frames.read()
                for message in self._frames.messages():
                    self._handle(message)

    def wait_open(self) -> None:
        """Wait until the child has created the bag; BagError if it could not."""
        try:
            self._receive(lambda: self._opened or self.error is not None, OPEN_TIMEOUT)
        except BagError as exc:
            self.error = exc
        if self.error is not None:
            self.closed = True
            self._process.kill()
            self._stop()
            raise self.error
        os.set_blocking(self._frames.fd, False)

    def poll(self) -> None:
        """Take in the child's status reports that have arrived (never blocks)."""
        with self._lock:
            if self.closed or not self._opened:
                return
            self._frames.read()
            for message in self._frames.messages():
                self._handle(message)
            if self._frames.closed and self.error is None:
                self.error = self._gone()

    def add_topic(self, topic_id: int, name: str, type_name: str,
                  offered_qos: list[dict[str, Any]]) -> None:
        """Register topic ``name`` as ``topic_id`` before its first message."""
        self._put(("topic", topic_id, name, type_name, offered_qos))

    def dds_lost(self, topic: str, count: int) -> None:
        """``count`` more messages of ``topic`` lost in the middleware (sent with the
        next batch)."""
        with self._lock:
            self._lost[topic] = self._lost.get(topic, 0) + int(count)

    def write(self, blob: bytes, table: np.ndarray, checkpoints: dict[int, tuple[int, int, bool]]) -> None:
        """Messages in the bag's order: row i of ``table`` (topic id, offset into
        ``blob``, length, log time, publish time) is message i; ``checkpoints``: after
        message i, the simulator's (stamp ns, steps, whether the run ended there)."""
        with self._lock:
            lost, self._lost = self._lost, {}
            self._put(("batch", blob, table, checkpoints, lost))

    def close(self) -> dict[str, Any]:
        """Write what was handed over, add what was missed, finish the bag; its
        metadata document (empty when the bag could not be finished: :attr:`error`)."""
        with self._lock:
            return self._close()

    def _close(self) -> dict[str, Any]:
        if self.closed:
            return self._document or {}
        self._put(("close", self._lost))
        self._lost = {}
        if not self._broken:
            os.set_blocking(self._frames.fd, True)
            try:
                self._receive(lambda: self._document is not None or self._frames.closed,
                              CLOSE_TIMEOUT)
            except BagError as exc:
                self.error = self.error or exc
            if self._document is None and self.error is None:
                self.error = self._gone()
        self.closed = True
        self._stop()
        return self._document or {}

    def discard(self) -> None:
        """Have the child delete the bag it created and stop (a recording that could
        not start)."""
        with self._lock:
            if not self.closed:
                self._put(("discard",))
                self.closed = True
                self._stop()

    def _stop(self) -> None:
        """Close the child's input and reap it (its output stays open until then: a
        child still answering must not die of a broken pipe)."""
        try:
            self._process.stdin.close()
        except OSError:
            pass
        try:
            self._process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait()
        self._process.stdout.close()


# -- the child ------------------------------------------------------------------------------
def _serve() -> int:
    from .losses import LossCounter, describe
    from .metadata import LOSSES_KEY, LOSSES_RECORD
    from .writer import BagWriter

    inp, out = sys.stdin.fileno(), sys.stdout.fileno()
    frames = _Frames(inp)
    writer = losses = None
    channels: dict[int, int] = {}           # topic id -> MCAP channel id
    names: dict[int, str] = {}
    error: str | None = None
    changed, last_status = False, time.monotonic()

    reported = 0.0

    def status(final: bool = False) -> None:
        """Counts; what was missed once a :data:`REPORT_PERIOD` (it sorts every stamp)."""
        nonlocal reported
        report = None
        if final or time.monotonic() - reported >= REPORT_PERIOD:
            report, reported = losses.report(), time.monotonic()
        _send(out, ("status", writer.topic_counts(), report, writer.message_count, error))

    while True:
        ready = select.select([inp], [], [], 0.05)[0]
        if ready:
            frames.read()
        for message in frames.messages():
            kind = message[0]
            if kind == "open":
                _, path, options, period_ns = message
                try:
                    writer = BagWriter(path, **options)
                except BagError as exc:
                    _send(out, ("failed", str(exc)))
                    return 1
                losses = LossCounter(period_ns)
                _send(out, ("opened",))
                continue
            if kind == "discard":
                writer.discard()
                return 0
            try:
                if kind == "topic":
                    _, topic_id, name, type_name, offered = message
                    names[topic_id] = name
                    if error is None:
                        channels[topic_id] = writer.add_topic(name, type_name, offered)
                elif kind == "batch":
                    _, blob, table, checkpoints, lost = message
                    for topic, count in lost.items():
                        losses.dds_lost(topic, count)
                    for i, (topic_id, offset, length, log_time, publish_time) in enumerate(table.tolist()):
                        data = blob[offset:offset + length]
                        if error is None:
                            writer.write(channels[topic_id], data, log_time, publish_time)
                        losses.message(names[topic_id], data)
                        if i in checkpoints:
                            losses.checkpoint(*checkpoints[i])
                    changed = True
                elif kind == "close":
                    for topic, count in message[1].items():
                        losses.dds_lost(topic, count)
                    report, document = losses.report(), {}
                    try:
                        if error is None:
                            writer.custom_data[LOSSES_KEY] = describe(report)
                            writer.add_metadata(LOSSES_RECORD, {
                                topic: " ".join(f"{k}={v}" for k, v in entry.items())
                                for topic, entry in report.items()})
                        document = writer.close()   # after an error: what could be written
                    except BagError as exc:
                        error = error or str(exc)
                    status(final=True)
                    _send(out, ("closed", document))
                    return 0
            except BagError as exc:
                error = error or str(exc)
                status()
            except Exception as exc:  # noqa: BLE001 - said to the recorder, not a silent death
                error = error or f"the bag writer failed: {type(exc).__name__}: {exc}"
                status()
        if frames.closed:               # the recorder is gone without closing: a crash
            return 1
        if writer is not None and error is None:
            try:
                writer.maybe_flush()
            except BagError as exc:
                error = str(exc)
                status()
        if writer is not None and changed and time.monotonic() - last_status >= STATUS_PERIOD:
            status()
            changed, last_status = False, time.monotonic()


def main() -> int:
    parent = int(sys.argv[1])
    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:          # the parent died before the line above
        return 1
    for signum in STOP_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)
    try:
        return _serve()
    except BrokenPipeError:
        return 1
    except OSError as exc:
        if exc.errno == errno.EPIPE:
            return 1
        raise


if __name__ == "__main__":
    sys.exit(main())
