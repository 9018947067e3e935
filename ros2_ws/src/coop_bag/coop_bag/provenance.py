"""What a bag carries about how its run was made, readable by any MCAP reader:

- the run's parameters: an attachment ``parameters.yaml`` (media type
  ``application/yaml``) holding a ROS 2 parameter file (sections ``/**``,
  ``coop_sim``, ``coop_ik``, ``coop_controller``); custom data ``coop.parameters``
  points at it;
- the software: a metadata record ``coop.software`` (``version`` of the installed
  coop_bag distribution, ``git_commit`` when the source tree is a git checkout,
  ``python``, ``rclpy``, ``ros_distro``).

``coop_bag analyze`` builds a run's nominal model from the ``coop_controller``
section merged over ``/**``: what the controller believed.
"""
from __future__ import annotations

import functools
import importlib.metadata
import os
import platform
import subprocess
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

import yaml
from mcap.records import Attachment

from coop_model.parameters import (CaseStudyParameters, ParameterError, check_sections, node_sections,
                                   read_parameter_text)

from .checks import path_argument
from .errors import BagError
from .metadata import ROS_DISTRO

if TYPE_CHECKING:
    from .reader import BagFile

__all__ = ["PARAMETERS_ATTACHMENT", "PARAMETERS_MEDIA_TYPE", "PARAMETERS_KEY",
           "PARAMETERS_POINTER", "SOFTWARE_RECORD", "CONTROLLER_NODE", "parse_parameters",
           "controller_parameters", "check_parameters", "read_parameters_file",
           "parameter_file_text", "software_metadata", "parameters_text", "recorded_parameters"]

PARAMETERS_ATTACHMENT = "parameters.yaml"
PARAMETERS_MEDIA_TYPE = "application/yaml"
#: custom_data key pointing at the attachment (set by the writer when it is there)
PARAMETERS_KEY = "coop.parameters"
PARAMETERS_POINTER = f"attachment {PARAMETERS_ATTACHMENT}"
SOFTWARE_RECORD = "coop.software"
#: the node whose view of the parameters is the nominal model
CONTROLLER_NODE = "coop_controller"


def parse_parameters(text: str, source: str) -> dict[str, dict[str, Any]]:
    """{section: flattened parameters} of a ROS 2 parameter file's text; BagError naming
    ``source`` unless it is YAML mapping sections to ``ros__parameters`` mappings."""
    try:
        return read_parameter_text(text, source)
    except ParameterError as exc:
        raise BagError(str(exc)) from None


def controller_parameters(sections: Mapping[str, Mapping[str, Any]],
                          source: str) -> CaseStudyParameters:
    """The nominal parameters: the controller's sections merged over ``/**`` (its own
    win); BagError naming ``source`` when they do not make a valid model."""
    merged: dict[str, Any] = {}
    for section in node_sections(CONTROLLER_NODE):
        merged.update(sections.get(section, {}))
    try:
        return CaseStudyParameters.from_parameters(merged)
    except ParameterError as exc:
        hint = ("; the file must hold every parameter (the run's resolved file: start from "
                "a copy of the shipped case_study.yaml)") if "is missing" in str(exc) else ""
        raise BagError(f"{source}: {exc} (in {CONTROLLER_NODE} merged over /**){hint}") from None


def check_parameters(text: str, source: str, strict: bool = False) -> CaseStudyParameters:
    """The nominal parameters of a parameter file's text (BagError naming ``source``).
    ``strict`` (a file to record): a section or key no node knows is refused first,
    named; a bag's own file, perhaps from an older version, is read as it is."""
    return _nominal(parse_parameters(text, source), source, strict)


def _nominal(sections: Mapping[str, Mapping[str, Any]], source: str,
             strict: bool) -> CaseStudyParameters:
    """:func:`check_parameters` on a parameter file's sections."""
    if strict:
        try:
            check_sections(sections, source)
        except ParameterError as exc:
            raise BagError(str(exc)) from None
    return controller_parameters(sections, source)


def _check_values(sections: Mapping[str, Mapping[str, Any]], source: str) -> None:
    """Every value of a parameter file to record as its nodes would check it at start
    (type, range, choices; the controller's law among the known ones): BagError naming
    the first bad one."""
    from coop_control.laws import UnknownLawError, law_class
    from coop_model import schema
    from coop_ros.parameters import check_values

    try:
        for section, values in sections.items():
            bare = section.rstrip("/").split("/")[-1]
            for node in schema.NODES if section == "/**" else (bare,):
                if node in schema.NODES:
                    check_values(node, values, source)
    except ParameterError as exc:
        raise BagError(str(exc)) from None
    for section in node_sections(CONTROLLER_NODE):
        law = sections.get(section, {}).get("control_law")
        if law is not None:
            try:
                law_class(law, f"parameter 'control_law' ({source})")
            except UnknownLawError as exc:
                raise BagError(str(exc)) from None


def read_parameters_file(path: str | Path) -> str:
    """The text of a parameter file to record: each value checked as its node would
    check it, then as :func:`check_parameters` (strict)."""
    source = f"--params-file {path}"
    try:
        text = path_argument(path, "--params-file", "a ROS 2 parameter file").read_text(
            encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = getattr(exc, "strerror", None) or exc
        raise BagError(f"{source}: cannot read it ({reason})") from None
    sections = parse_parameters(text, source)
    _check_values(sections, source)
    _nominal(sections, source, strict=True)
    return text


def _nested(flat: Mapping[str, Any]) -> dict[str, Any]:
    nested: dict[str, Any] = {}
    for name, value in flat.items():
        *parents, leaf = name.split(".")
        node = nested
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return nested


class _Dumper(yaml.SafeDumper):
    """Block mappings, flow lists (``link_lengths: [0.5, 0.3, 0.1]``)."""


_Dumper.add_representer(list, lambda dumper, value: dumper.represent_sequence(
    "tag:yaml.org,2002:seq", value, flow_style=True))


def parameter_file_text(sections: Mapping[str, Mapping[str, Any]]) -> str:
    """A ROS 2 parameter file for {section: flattened parameters} (what
    :func:`parse_parameters` reads back); values must be plain YAML types."""
    document = {section: {"ros__parameters": _nested(values)}
                for section, values in sections.items()}
    return yaml.dump(document, Dumper=_Dumper, default_flow_style=False, sort_keys=False,
                     width=1000)


def _distribution_version(name: str) -> str:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def _git_commit() -> str | None:
    """HEAD of the git checkout holding this source file, with ``-dirty`` when its
    tracked files have changes, if any (never fails)."""
    where = str(Path(__file__).resolve().parent)
    try:
        head = subprocess.run(["git", "-C", where, "rev-parse", "HEAD"], capture_output=True,
                              text=True, timeout=5)
        status = subprocess.run(["git", "-C", where, "status", "--porcelain", "--untracked-files=no"],
                                capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    commit = head.stdout.strip()
    if head.returncode != 0 or not commit:
        return None
    return commit + ("-dirty" if status.returncode == 0 and status.stdout.strip() else "")


@functools.lru_cache(maxsize=1)
def _software() -> tuple[tuple[str, str], ...]:
    record = {"version": _distribution_version("coop_bag")}
    commit = _git_commit()
    if commit:
        record["git_commit"] = commit
    record.update(python=platform.python_version(), rclpy=_distribution_version("rclpy"),
                  ros_distro=os.environ.get("ROS_DISTRO") or ROS_DISTRO)
    return tuple(record.items())


def software_metadata() -> dict[str, str]:
    """The ``coop.software`` record of this installation."""
    return dict(_software())


def parameters_text(attachments: Mapping[str, Attachment], mcap_path: Path) -> str | None:
    """The text of the ``parameters.yaml`` attachment, None without one."""
    attachment = attachments.get(PARAMETERS_ATTACHMENT)
    if attachment is None:
        return None
    try:
        return bytes(attachment.data).decode("utf-8")
    except UnicodeDecodeError:
        raise BagError(f"{mcap_path}: attachment {PARAMETERS_ATTACHMENT} is not UTF-8 "
                       f"text") from None


def recorded_parameters(bag: BagFile) -> CaseStudyParameters | None:
    """The nominal parameters the bag's run used, None when the bag carries none;
    BagError naming the bag when its attachment is no valid parameter file."""
    text = parameters_text(bag.attachments, bag.mcap_path)
    if text is None:
        return None
    return check_parameters(text, f"{bag.mcap_path}: attachment {PARAMETERS_ATTACHMENT}")
