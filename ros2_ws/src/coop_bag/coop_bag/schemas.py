"""Message definitions for MCAP ``ros2msg`` schemas, type hashes, and type classes.

The full text follows rosbag2's layout (``docs/message_definition_encoding.md``):
the type's own ``.msg`` text, then for every dependency, depth first in sorted order
and each once, a newline, a line of 80 ``=``, ``MSG: pkg/Type`` and its text.
Definitions come from ``<prefix>/share/<pkg>/msg/<Type>.msg`` (ament index, with the
running interpreter's prefix as fallback).
"""
from __future__ import annotations

import functools
import importlib
import json
import os
import re
import sys
from pathlib import Path

from .errors import BagError

__all__ = ["full_message_definition", "type_hash", "message_class", "split_type_name",
           "SEPARATOR"]

SEPARATOR = "=" * 80
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset({"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16",
                         "uint16", "int32", "uint32", "int64", "uint64", "string", "wstring"})


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """(package, namespace, Type) of ``pkg/msg/Type`` or ``pkg/Type``."""
    parts = type_name.strip("/").split("/")
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    raise BagError(f"message type name not understood: {type_name!r}")


@functools.lru_cache(maxsize=None)
def _share_directory(package: str) -> Path:
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory(package))
    except Exception:  # noqa: BLE001 - ament index absent or package unknown: try the prefix
        pass
    for prefix in filter(None, [*os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep),
                                sys.prefix]):
        candidate = Path(prefix) / "share" / package
        if candidate.is_dir():
            return candidate
    raise BagError(f"no share directory for package {package!r} (set AMENT_PREFIX_PATH)")


@functools.lru_cache(maxsize=None)
def _definition_file(type_name: str, suffix: str) -> Path:
    package, namespace, name = split_type_name(type_name)
    path = _share_directory(package) / namespace / f"{name}{suffix}"
    if not path.is_file():
        raise BagError(f"no {suffix} definition for {type_name} (looked for {path})")
    return path


def _dependencies(text: str, package: str) -> list[str]:
    found = set()
    for match in _FIELD_TYPE.finditer(text):
        field_type = match.group(1)
        if field_type in _PRIMITIVES:
            continue
        found.add(field_type if "/" in field_type else f"{package}/{field_type}")
    return sorted(found)


@functools.lru_cache(maxsize=None)
def full_message_definition(type_name: str) -> str:
    """The complete ``ros2msg`` definition of ``type_name`` as rosbag2 writes it."""
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise BagError(f"definition of {type_name} nests too deeply")
        package = split_type_name(name)[0]
        text = _definition_file(name, ".msg").read_text(encoding="utf-8")
        result = text
        for dep in _dependencies(text, package):
            if dep not in seen:
                seen.add(dep)
                result += f"\n{SEPARATOR}\nMSG: {dep}\n" + append(dep, depth - 1)
        return result

    return append(type_name, 50)


@functools.lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """The RIHS01 type description hash from the package's ``.json`` type description
    (empty when the file is absent, as rosbag2 writes for unknown hashes)."""
    package, namespace, name = split_type_name(type_name)
    try:
        data = json.loads(_definition_file(type_name, ".json").read_text(encoding="utf-8"))
    except (BagError, ValueError):
        return ""
    canonical = f"{package}/{namespace}/{name}"
    for entry in data.get("type_hashes", []):
        if entry.get("type_name") == canonical:
            return str(entry.get("hash_string", ""))
    return ""


@functools.lru_cache(maxsize=None)
def message_class(type_name: str) -> type:
    """The generated Python class of ``type_name`` (``geometry_msgs/msg/PoseStamped``)."""
    package, namespace, name = split_type_name(type_name)
    try:
        return getattr(importlib.import_module(f"{package}.{namespace}"), name)
    except (ImportError, AttributeError):
        raise BagError(f"message type {type_name} is not installed") from None
