"""``coop_bag recover``: rewrite an unfinished MCAP file (recorder killed, power lost)
into a complete bag: every message of its completed chunks, with summary, indexes and
``metadata.yaml``."""
from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import yaml
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from .errors import BagError
from .metadata import METADATA_FILE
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


def recover_bag(path: str | Path) -> dict[str, Any]:
    """Rewrite the bag at ``path`` (directory or .mcap) in place; returns a summary
    ``{"messages": n, "topics": {...}, "stopped": reason}``."""
    mcap_path, directory = resolve_mcap(path)
    if mcap_path.stat().st_size == 0:
        raise BagError(f"{mcap_path}: empty file, nothing to recover")
    schemas, channels, messages, metadata, stopped = scan_unfinished(mcap_path)
    bag_dir = directory if directory is not None else mcap_path.parent
    tmp_dir = bag_dir.parent / f".{bag_dir.name}.recovering"
    if tmp_dir.exists():
        shutil.rmtree(tmp_dir)
    custom = dict(metadata.get("coop_bag", {}))
    writer = BagWriter(tmp_dir, custom_data=custom, min_free_bytes=0, chunk_interval=None,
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
    except BaseException:
        writer.abort()
        shutil.rmtree(tmp_dir, ignore_errors=True)
        raise
    (tmp_dir / mcap_path.name).replace(mcap_path)
    if directory is not None or not (bag_dir / METADATA_FILE).exists():
        (tmp_dir / METADATA_FILE).replace(bag_dir / METADATA_FILE)
    shutil.rmtree(tmp_dir, ignore_errors=True)
    return {"messages": writer.message_count, "topics": writer.topic_counts(), "stopped": stopped}
