"""A node's command line: its parameter sources in order (ROS-free), resolved by
the project's one precedence rule (docs/architecture.md §8)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from .parameters import ParameterError, load_yaml, node_sections, read_parameter_document

__all__ = ["CommandLineParameters", "split_ros_arguments", "scoped", "running_names"]


def scoped(name: str) -> tuple[str, str]:
    """The node and the parameter of a ``-p`` name, as rcl reads them:
    ``coop_sim:duration`` is ``("coop_sim", "duration")``, ``duration`` is
    ``("", "duration")`` (every node of the process)."""
    node, _, parameter = name.rpartition(":")
    return node, parameter


def running_names(ros_arguments: Sequence[str], names: Sequence[str]) -> dict[str, str]:
    """The name each node of ``names`` runs under, after the ``-r [NODE:]__node:=NEW``
    rules of ``ros_arguments`` (the first that applies, as rcl takes it; ``NODE:``
    limits a rule to the node of that original name)."""
    running: dict[str, str] = {}
    for flag, rule in zip(ros_arguments, ros_arguments[1:]):
        if flag not in ("-r", "--remap"):
            continue
        target, sep, new = rule.partition(":=")
        node, _, what = target.rpartition(":")
        if sep and what in ("__node", "__name"):
            for name in names:
                if node in ("", name):
                    running.setdefault(name, new)
    return {name: running.get(name, name) for name in names}


@dataclass(frozen=True)
class CommandLineParameters:
    """The parameter sources of a node's command line: files (``--params-file FILE``)
    and single values (``-p name:=value``, or ``-p NODE:name:=value`` for node NODE
    only; the value read as YAML, as ROS 2 does).  One rule: the files in command-line
    order (within a file, a node's own section beats ``/**``), then every ``-p`` in
    order, whatever its place: ``-p x:=1 --params-file F`` takes 1 for x even if F
    sets it."""

    sources: tuple[tuple[str, Any], ...] = ()

    @property
    def files(self) -> list[Path]:
        return [value for kind, value in self.sources if kind == "file"]

    def resolve(self, node_name: str, namespace: str = "/",
                section: str | None = None) -> dict[str, tuple[Any, str]]:
        """The values the command line sets for this node (flattened names), each with
        where it came from (``parameter file F`` or ``-p``).  ``section``: the node's
        schema section (its class's name, ``coop_sim``) when ``node_name`` is another
        (``-r __node:=``): the files' sections are found by it, and a ``-p`` may be
        scoped to either name; one scoped to another node is not among them."""
        section = section or node_name
        values: dict[str, tuple[Any, str]] = {}
        for path in self.files:
            document = read_parameter_document(path)
            for part in node_sections(section, namespace):
                values.update({name: (item, f"parameter file {path}")
                               for name, item in document.get(part, {}).items()})
        for kind, value in self.sources:
            if kind == "param":
                (node, name), item = scoped(value[0]), value[1]
                if node in ("", node_name, section):
                    values[name] = (item, "-p")
        return values

    def foreign(self, node_names: Sequence[str]) -> str | None:
        """The first ``-p`` (its ``NODE:name``) scoped to a node none of ``node_names``
        is, or None: rcl would drop it without a word."""
        return next((value[0] for kind, value in self.sources if kind == "param"
                     and scoped(value[0])[0] not in ("", *node_names)), None)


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
        raise ParameterError(f"-p {text!r}: expected name:=value or NODE:name:=value")
    node, parameter = scoped(name)
    if not parameter or (":" in name and not node.replace("_", "").isalnum()):
        raise ParameterError(f"-p {text!r}: a node-scoped -p is NODE:name:=value, NODE a "
                             f"node's name (letters, digits, '_'; no namespace, no '/', no "
                             f"wildcard: a -p without NODE: goes to every node), e.g. "
                             f"-p coop_sim:duration:=2.0")
    try:
        value = load_yaml(raw) if raw.strip() else ""
    except yaml.YAMLError:
        raise ParameterError(f"-p {text!r}: the value is not valid YAML") from None
    if isinstance(value, Mapping):
        raise ParameterError(f"-p {text!r}: a parameter value cannot be a mapping")
    return name, value
