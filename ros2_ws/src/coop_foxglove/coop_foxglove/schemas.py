"""The Foxglove schemas of ROS 2 topics and services: ``ros2msg`` text with every
dependency, in rosbag2's layout, from :mod:`coop_bag.schemas` (the definitions the
recorded bags carry), and ``cdr`` payloads.

A service ``pkg/srv/Type`` is advertised as foxglove_bridge does: schema name
``pkg/srv/Type``, request ``pkg/srv/Type_Request`` and response
``pkg/srv/Type_Response``, each the matching half of the ``.srv`` file followed by
the definitions of the types it uses.
"""
from __future__ import annotations

import functools
import importlib

import foxglove

from coop_bag.errors import BagError
from coop_bag.schemas import SEPARATOR, full_message_definition, split_type_name
# the file lookup and field parsing rosbag2's layout needs (one copy, in coop_bag)
from coop_bag.schemas import _definition_file, _dependencies

__all__ = ["MESSAGE_ENCODING", "SCHEMA_ENCODING", "message_schema", "service_definitions",
           "service_schema", "service_class"]

MESSAGE_ENCODING = "cdr"
SCHEMA_ENCODING = "ros2msg"


def message_schema(type_name: str) -> foxglove.Schema:
    """The channel schema of ``pkg/msg/Type`` (BagError when its definition is not
    installed)."""
    return foxglove.Schema(name=type_name, encoding=SCHEMA_ENCODING,
                           data=full_message_definition(type_name).encode("utf-8"))


def _with_dependencies(text: str, package: str) -> str:
    result = text
    for dependency in _dependencies(text, package):
        result += f"\n{SEPARATOR}\nMSG: {dependency}\n" + full_message_definition(dependency)
    return result


@functools.lru_cache(maxsize=None)
def service_definitions(type_name: str) -> tuple[str, str]:
    """(request, response) ``ros2msg`` definitions of ``pkg/srv/Type``."""
    package = split_type_name(type_name)[0]
    text = _definition_file(type_name, ".srv").read_text(encoding="utf-8")
    lines = text.splitlines(keepends=True)
    try:
        cut = next(i for i, line in enumerate(lines) if line.strip() == "---")
    except StopIteration:
        raise BagError(f"{type_name}: no '---' between request and response") from None
    request, response = "".join(lines[:cut]).rstrip("\n"), "".join(lines[cut + 1:]).rstrip("\n")
    return _with_dependencies(request, package), _with_dependencies(response, package)


def service_schema(type_name: str) -> foxglove.ServiceSchema:
    """The schema a client needs to call a ``pkg/srv/Type`` service with CDR."""
    request, response = service_definitions(type_name)

    def half(suffix: str, text: str) -> foxglove.MessageSchema:
        return foxglove.MessageSchema(encoding=MESSAGE_ENCODING, schema=foxglove.Schema(
            name=f"{type_name}_{suffix}", encoding=SCHEMA_ENCODING, data=text.encode("utf-8")))
    return foxglove.ServiceSchema(type_name, request=half("Request", request),
                                  response=half("Response", response))


@functools.lru_cache(maxsize=None)
def service_class(type_name: str) -> type:
    """The generated Python class of ``pkg/srv/Type``."""
    package, namespace, name = split_type_name(type_name)
    try:
        return getattr(importlib.import_module(f"{package}.{namespace}"), name)
    except (ImportError, AttributeError):
        raise BagError(f"service type {type_name} is not installed") from None
