"""Writing a rosbag2-compatible MCAP bag: a directory with ``<name>_0.mcap`` (profile
``ros2``, ``ros2msg`` schemas, ``cdr`` messages, compressed chunks, summary and indexes)
and ``metadata.yaml``.

The run's parameter file goes in as an attachment and the software's version as a
metadata record (:mod:`coop_bag.provenance`), both at the start of the file.

Every completed chunk goes to the file with one unbuffered write, so after a crash
(SIGKILL, power loss) the file holds every message up to its last complete chunk;
``coop_bag recover`` rebuilds the summary.  Chunks close at ``chunk_size`` bytes or
after ``chunk_interval`` seconds, whichever comes first.
"""
from __future__ import annotations

import errno
import fcntl
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Mapping

from mcap.writer import CompressionType, Writer

from .checks import CHUNK_INTERVAL, CHUNK_SIZE, FREE_BYTES, path_argument
from .errors import BagError
from .metadata import (TopicRecord, build_metadata, dump_metadata, parse_run_data,
                       write_metadata)
from .provenance import (PARAMETERS_ATTACHMENT, PARAMETERS_KEY, PARAMETERS_MEDIA_TYPE,
                         PARAMETERS_POINTER, SOFTWARE_RECORD, check_parameters, software_metadata)
from .qos import dump_qos_list
from .schemas import full_message_definition, type_hash

__all__ = ["BagWriter", "check_bag_options", "being_written", "available_compressions", "DEFAULT_CHUNK_SIZE", "MIN_FREE_BYTES"]

#: rosbag2's MCAP default chunk size (768 KiB).
DEFAULT_CHUNK_SIZE = 786432
#: Refuse to start with less free space than this in the output's file system.
MIN_FREE_BYTES = 32 * 1024 * 1024
LIBRARY = "coop_bag 0.1.0 (mcap python)"


def available_compressions() -> list[str]:
    """Chunk compressions the installed mcap writer supports."""
    names = ["none"]
    try:
        import zstandard  # noqa: F401
        names.append("zstd")
    except ImportError:
        pass
    try:
        import lz4.frame  # noqa: F401
        names.append("lz4")
    except ImportError:
        pass
    return names


def check_bag_options(path: str | Path, *, compression: str = "zstd",
                      chunk_size: int = DEFAULT_CHUNK_SIZE, chunk_interval: float | None = 1.0,
                      custom_data: Mapping[str, str] | None = None,
                      min_free_bytes: int = MIN_FREE_BYTES,
                      parameters_yaml: str | None = None) -> Path:
    """Check what :class:`BagWriter` is given before anything is created; returns the
    bag directory.  BagError names the argument and its allowed range, or what is
    wrong with the place: an output that exists, a place that is no writable directory
    (tried with a directory made and removed at once: permission bits say nothing to
    root, and /proc looks writable) and a disk with less than ``min_free_bytes`` free."""
    path = path_argument(path, "output", "a new bag directory")
    if parameters_yaml is not None:
        check_parameters(parameters_yaml, "parameters_yaml", strict=True)
    if compression not in available_compressions():
        raise BagError(f"compression {compression!r} not available; "
                       f"choose one of {', '.join(available_compressions())}")
    CHUNK_SIZE.check("chunk_size", chunk_size)
    if chunk_interval is not None:
        CHUNK_INTERVAL.check("chunk_interval", chunk_interval)
    FREE_BYTES.check("min_free_bytes", min_free_bytes)
    custom = {str(k): str(v) for k, v in (custom_data or {}).items()}
    custom.pop(PARAMETERS_KEY, None)
    parse_run_data(custom)
    if path.exists() or path.is_symlink():
        raise BagError(f"output {path} already exists; choose a new directory")
    parent = path.absolute().parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise BagError(f"cannot create bag {path}: {parent} is not a directory")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".coop_bag-probe-", dir=parent))
    except OSError as exc:
        if exc.errno == errno.ENOSPC:
            raise BagError(f"cannot create bag {path}: no space left on the disk "
                           f"of {parent}") from None
        raise BagError(f"cannot create bag {path}: {parent} is not a writable "
                       f"directory ({exc.strerror or exc})") from None
    free = shutil.disk_usage(parent).free
    if free < min_free_bytes:
        raise BagError(f"cannot record to {path}: no space: only {free} bytes free "
                       f"on the disk of {parent} (need at least {min_free_bytes})")
    return path


def being_written(mcap_path: Path) -> bool:
    """Whether a writer (a recorder, alive) holds the MCAP file: it locks the file from
    its creation until it closes it, and the lock goes with the writer's process."""
    try:
        fd = os.open(mcap_path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)
    return False


class _UnbufferedFile:
    """A file the mcap writer writes records to directly (no user-space buffer), so that
    what has been written survives a kill of the process."""

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)    # :func:`being_written`
        self._pos = 0
        self.path = path

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            written = os.write(self._fd, view)
            view = view[written:]
            self._pos += written
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        """Nothing is buffered."""

    def fsync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


class BagWriter:
    """A bag being written.  Not thread safe: use it from one thread.

    The arguments (chunk size and interval, free space, the run's custom data and
    parameters) and the output place are checked before anything is created: BagError
    names the argument and its allowed range, or what is wrong with the place.

    ``parameters_yaml``: the run's ROS 2 parameter file (its text), stored as the
    attachment ``parameters.yaml``; custom data ``coop.parameters`` then points at it
    (the writer owns that key).  ``software``: the ``coop.software`` record (default:
    this installation's; ``recover`` passes the original's).

    >>> bag = BagWriter("runs/joint_space", custom_data={"coop.control_law": "joint_space"})
    >>> cid = bag.add_topic("/object/pose", "geometry_msgs/msg/PoseStamped", [qos_dict])
    >>> bag.write(cid, cdr_bytes, log_time_ns)
    >>> bag.close()
    """

    def __init__(self, path: str | Path, *, compression: str = "zstd",
                 chunk_size: int = DEFAULT_CHUNK_SIZE, chunk_interval: float | None = 1.0,
                 custom_data: dict[str, str] | None = None,
                 min_free_bytes: int = MIN_FREE_BYTES, file_name: str | None = None,
                 parameters_yaml: str | None = None,
                 software: Mapping[str, str] | None = None) -> None:
        self.path = check_bag_options(path, compression=compression, chunk_size=chunk_size,
                                      chunk_interval=chunk_interval, custom_data=custom_data,
                                      min_free_bytes=min_free_bytes, parameters_yaml=parameters_yaml)
        self.custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self.custom_data.pop(PARAMETERS_KEY, None)
        if parameters_yaml is not None:
            self.custom_data[PARAMETERS_KEY] = PARAMETERS_POINTER
        self.parameters_yaml = parameters_yaml
        self.software = software_metadata() if software is None else dict(software)
        try:
            self.path.mkdir(parents=True)
            self.file_name = file_name or f"{self.path.name}_0.mcap"
            self._file = _UnbufferedFile(self.path / self.file_name)
        except OSError as exc:
            raise BagError(f"cannot create bag {self.path}: {exc.strerror or exc}") from None
        kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}[compression]
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=kind)
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, TopicRecord] = {}
        self._channels: dict[str, int] = {}
        self._channel_topic: dict[int, TopicRecord] = {}
        self._sequence: dict[int, int] = {}
        self._start = None
        self._end = 0
        self._count = 0
        self._chunk_interval = chunk_interval
        self._last_chunk = time.monotonic()
        self.closed = False
        self._guard(lambda: self._start_file())

    # -- set up -------------------------------------------------------------------------
    def _start_file(self) -> None:
        self._writer.start(profile="ros2", library=LIBRARY)
        # Early, outside any chunk: survives a crash, so `recover` keeps it.
        if self.custom_data:
            self._writer.add_metadata("coop_bag", dict(self.custom_data))
        self._writer.add_metadata(SOFTWARE_RECORD, dict(self.software))
        if self.parameters_yaml is not None:
            now = time.time_ns()
            self._writer.add_attachment(now, now, PARAMETERS_ATTACHMENT, PARAMETERS_MEDIA_TYPE,
                                        self.parameters_yaml.encode("utf-8"))

    def _guard(self, action: Any) -> Any:
        try:
            return action()
        except OSError as exc:
            if exc.errno == errno.ENOSPC:
                raise BagError(f"disk full while writing {self.path / self.file_name}") from None
            raise BagError(f"cannot write {self.path / self.file_name}: {exc.strerror or exc}") from None

    # -- writing ------------------------------------------------------------------------
    def add_topic(self, name: str, type_name: str,
                  offered_qos_profiles: list[dict[str, Any]] | None = None) -> int:
        """Register a topic (once); returns its channel id."""
        if name in self._channels:
            return self._channels[name]
        if type_name not in self._schemas:
            definition = full_message_definition(type_name).encode("utf-8")
            self._schemas[type_name] = self._guard(
                lambda: self._writer.register_schema(type_name, "ros2msg", definition))
        record = TopicRecord(name, type_name, list(offered_qos_profiles or []), type_hash(type_name))
        metadata = {"offered_qos_profiles": dump_qos_list(record.offered_qos_profiles),
                    "topic_type_hash": record.type_hash}
        cid = self._guard(lambda: self._writer.register_channel(
            name, "cdr", self._schemas[type_name], metadata))
        self._topics[name] = record
        self._channels[name] = cid
        self._channel_topic[cid] = record
        self._sequence[cid] = 0
        return cid

    def write(self, channel_id: int, data: bytes, log_time: int,
              publish_time: int | None = None) -> None:
        """Append one serialized message (``log_time`` in ns)."""
        sequence = self._sequence[channel_id]
        self._sequence[channel_id] = sequence + 1
        self._guard(lambda: self._writer.add_message(
            channel_id, log_time, data, log_time if publish_time is None else publish_time,
            sequence))
        self._channel_topic[channel_id].message_count += 1
        self._count += 1
        if self._start is None or log_time < self._start:
            self._start = log_time
        if log_time > self._end:
            self._end = log_time
        if self._chunk_interval is not None:
            self.maybe_flush()

    def maybe_flush(self, now: float | None = None) -> None:
        """Close the open chunk when it is older than ``chunk_interval`` seconds."""
        now = time.monotonic() if now is None else now
        if now - self._last_chunk >= (self._chunk_interval or 0.0):
            self.flush()

    def flush(self) -> None:
        """Close the open chunk and write it to the file."""
        self._guard(self._writer.flush)
        self._last_chunk = time.monotonic()

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return self._count

    def topic_types(self) -> dict[str, str]:
        """Topic -> type name of the registered topics."""
        return {name: t.type_name for name, t in self._topics.items()}

    def add_metadata(self, name: str, record: dict[str, str]) -> None:
        """An MCAP metadata record ``name`` (e.g. what a recording missed, at its end)."""
        self._guard(lambda: self._writer.add_metadata(name, {str(k): str(v) for k, v in record.items()}))

    def topic_counts(self) -> dict[str, int]:
        """Messages written so far, per topic."""
        return {name: t.message_count for name, t in self._topics.items()}

    def metadata_document(self) -> dict[str, Any]:
        """The metadata.yaml document for what has been written."""
        files = [(self.file_name, self._start or 0, self._end, self._count)]
        return build_metadata(files, list(self._topics.values()), self.custom_data)

    def close(self) -> dict[str, Any]:
        """Finish the MCAP file (summary, indexes, footer) and write metadata.yaml."""
        if self.closed:
            return self.metadata_document()
        self.closed = True
        document = self.metadata_document()
        serialized = dump_metadata(document["rosbag2_bagfile_information"])
        try:
            self._guard(lambda: self._writer.add_metadata(
                "rosbag2", {"serialized_metadata": serialized, "ROS_DISTRO": "jazzy"}))
            self._guard(self._writer.finish)
            self._guard(self._file.fsync)
        finally:
            self._file.close()
        write_metadata(self.path, document)
        return document

    def abort(self) -> None:
        """Close the file without a summary (what a crash leaves; for tests)."""
        self.closed = True
        self._file.close()

    def discard(self) -> None:
        """Close the file and delete the bag directory it created (a recording that
        could not start)."""
        self.abort()
        shutil.rmtree(self.path, ignore_errors=True)
