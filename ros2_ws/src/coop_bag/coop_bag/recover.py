"""``coop_bag recover``: rewrite an unfinished MCAP file (recorder killed, power lost)
into a complete bag: every message of its completed chunks, with summary, indexes and
``metadata.yaml``.

The new file is written beside the old one (a hidden directory in the bag) and then
renamed over it, so the original stays whole until its replacement is complete;
``metadata.yaml`` is rewritten from what the new file holds (counts, start, duration)
and its custom data gain ``coop.recovered: "true"``: the run may be incomplete.
"""
from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import yaml
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from .errors import BagError
from .metadata import METADATA_FILE, RECOVERED_KEY, read_metadata
from .reader import MCAP_MAGIC, resolve_mcap
from .writer import BagWriter

__all__ = ["recover_bag", "scan_unfinished"]


def scan_unfinished(mcap_path: Path) -> tuple[dict[int, Schema], dict[int, Channel],
                                              list[Message], dict[str, dict[str, str]], str]:
    """Schemas, channels, messages and metadata records readable from a possibly
    truncated MCAP file, up to the first incomplete record; and why reading stopped."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    metadata: dict[str, dict[str, str]] = {}
    stop = "end of file"
    with mcap_path.open("rb") as stream:
        if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise BagError(f"{mcap_path}: not an MCAP file (bad magic), nothing to recover")
        stream.seek(0)
        reader = StreamReader(stream, skip_magic=False, validate_crcs=True)
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    messages.append(record)
                elif isinstance(record, Metadata):
                    metadata[record.name] = dict(record.metadata)
        except Exception as exc:  # noqa: BLE001 - truncation shows up as any parse error
            stop = f"{exc.__class__.__name__} {exc}".strip()
    return schemas, channels, messages, metadata, stop


def _offered_qos(channel: Channel) -> list[dict[str, Any]]:
    text = channel.metadata.get("offered_qos_profiles", "")
    try:
        value = yaml.safe_load(text) if text else []
    except yaml.YAMLError:
        return []
    return value if isinstance(value, list) else []


def _listed_custom_data(bag_dir: Path, file_name: str) -> dict[str, str]:
    """The custom data of the metadata.yaml beside the file (none when it is absent or
    unreadable: it is rewritten); BagError when it describes other files."""
    if not (bag_dir / METADATA_FILE).exists():
        return {}
    try:
        info = read_metadata(bag_dir)
    except BagError:
        return {}
    listed = info.get("relative_file_paths") or []
    if listed and listed != [file_name]:
        raise BagError(f"{bag_dir / METADATA_FILE} lists {listed}, not only {file_name}; "
                       f"move the file into a directory of its own to recover it")
    custom = info.get("custom_data")
    return {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {}


def recover_bag(path: str | Path) -> dict[str, Any]:
    """Rewrite the bag at ``path`` (directory or .mcap) in place; returns a summary
    ``{"messages": n, "topics": {...}, "stopped": reason}``."""
    mcap_path, _ = resolve_mcap(path)
    size = mcap_path.stat().st_size
    if size == 0:
        raise BagError(f"{mcap_path}: empty file, nothing to recover")
    bag_dir = mcap_path.parent
    listed = _listed_custom_data(bag_dir, mcap_path.name)
    schemas, channels, messages, metadata, stopped = scan_unfinished(mcap_path)
    custom = {**metadata.get("coop_bag", {}), **listed, RECOVERED_KEY: "true"}
    work = bag_dir / f".{mcap_path.name}.recovering"
    if work.exists():
        shutil.rmtree(work)  # what an interrupted recover left
    writer = BagWriter(work, custom_data=custom, min_free_bytes=size, chunk_interval=None,
                       file_name=mcap_path.name)
    try:
        ids: dict[int, int] = {}
        for cid in sorted(channels):
            channel = channels[cid]
            schema = schemas.get(channel.schema_id)
            if schema is None:
                continue
            ids[cid] = writer.add_topic(channel.topic, schema.name, _offered_qos(channel))
        for message in messages:
            if message.channel_id in ids:
                writer.write(ids[message.channel_id], message.data, message.log_time,
                             message.publish_time)
        writer.close()
        (work / mcap_path.name).replace(mcap_path)
        (work / METADATA_FILE).replace(bag_dir / METADATA_FILE)
    except BaseException:
        if not writer.closed:
            writer.abort()
        raise
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return {"messages": writer.message_count, "topics": writer.topic_counts(), "stopped": stopped}
