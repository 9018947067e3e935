"""A node's command line: its parameter sources in order (ROS-free), resolved by
the project's one precedence rule (docs/architecture.md §8)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import yaml

from .parameters import ParameterError, load_yaml, node_sections, read_parameter_document

__all__ = ["CommandLineParameters", "split_ros_arguments"]


@dataclass(frozen=True)
class CommandLineParameters:
    """The parameter sources of a node's command line: files (``--params-file FILE``)
    and single values (``-p name:=value``, the value read as YAML, as ROS 2 does).
    One rule: the files in command-line order (within a file, a node's own section
    beats ``/**``), then every ``-p`` in order, whatever its place: ``-p x:=1
    --params-file F`` takes 1 for x even if F sets it."""

    sources: tuple[tuple[str, Any], ...] = ()

    @property
    def files(self) -> list[Path]:
        return [value for kind, value in self.sources if kind == "file"]

    def resolve(self, node_name: str, namespace: str = "/") -> dict[str, tuple[Any, str]]:
        """The values the command line sets for this node (flattened names), each with
        where it came from (``parameter file F`` or ``-p``)."""
        sections = node_sections(node_name, namespace)
        values: dict[str, tuple[Any, str]] = {}
        for path in self.files:
            document = read_parameter_document(path)
            for section in sections:
                values.update({name: (item, f"parameter file {path}")
                               for name, item in document.get(section, {}).items()})
        for kind, value in self.sources:
            if kind == "param":
                name, item = value
                values[name] = (item, "-p")
        return values


#: ``--ros-args`` flags that take a value, besides the parameter ones
_ROS_FLAGS_WITH_VALUE = ("-r", "--remap", "-e", "--enclave", "--log-level", "--log-config-file",
                         "--log-file-name")


def split_ros_arguments(argv: list[str]) -> tuple[list[str], CommandLineParameters]:
    """``argv`` without its parameter arguments, and those parameters.

    The project resolves ``--params-file`` and ``-p`` itself (rcl merges them with a
    node's section beating a later ``-p``); every other ROS argument is left for rcl,
    which refuses what it does not know.  A flag without its value, a ``-p`` that is
    not ``name:=value`` or a value that is not YAML is a ParameterError.
    """
    rest: list[str] = []
    sources: list[tuple[str, Any]] = []
    in_ros = False
    i = 0
    while i < len(argv):
        arg = argv[i]
        if arg == "--ros-args":
            in_ros = True
            rest.append(arg)
        elif in_ros and arg == "--":
            in_ros = False
            rest.append(arg)
        elif in_ros and arg in ("-p", "--param", "--params-file"):
            if i + 1 >= len(argv) or argv[i + 1] in ("--", "--ros-args"):
                raise ParameterError(f"{arg} needs a value ({'FILE' if arg == '--params-file' else 'name:=value'})")
            value = argv[i + 1]
            i += 1
            if arg == "--params-file":
                sources.append(("file", Path(value)))
            else:
                sources.append(("param", _parse_assignment(value)))
        else:
            if in_ros and arg in _ROS_FLAGS_WITH_VALUE and i + 1 < len(argv):
                rest.append(arg)
                i += 1
                arg = argv[i]
            rest.append(arg)
        i += 1
    return rest, CommandLineParameters(tuple(sources))


def _parse_assignment(text: str) -> tuple[str, Any]:
    name, sep, raw = text.partition(":=")
    if not sep or not name or any(c.isspace() for c in name):
        raise ParameterError(f"-p {text!r}: expected name:=value")
    try:
        value = load_yaml(raw) if raw.strip() else ""
    except yaml.YAMLError:
        raise ParameterError(f"-p {text!r}: the value is not valid YAML") from None
    if isinstance(value, Mapping):
        raise ParameterError(f"-p {text!r}: a parameter value cannot be a mapping")
    return name, value
