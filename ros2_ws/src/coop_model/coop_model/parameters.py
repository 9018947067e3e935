"""Parameters of the case study, read from one ROS 2 parameter file, validated.

The file has the layout ``ros2 run ... --params-file`` takes: a ``/**:`` section
shared by every node and per-node sections, each holding ``ros__parameters``.
Nested mappings are flattened with dots (``arm.link_lengths``), as ROS 2 does.

Every parameter is declared once in :mod:`coop_model.schema`; the builders here
validate against it (a missing, non-finite, out-of-range or wrongly sized value is a
:class:`ParameterError` naming the field and the value) and add the rules that tie
several parameters together.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml

from .choices import did_you_mean

__all__ = [
    "ParameterError",
    "load_parameter_file",
    "read_parameter_document",
    "read_parameter_text",
    "check_parameter_file",
    "check_sections",
    "node_sections",
    "require_scalar",
    "require_vector",
    "require_choice",
    "ArmParameters",
    "ObjectParameters",
    "Gains",
    "CaseStudyParameters",
]


class ParameterError(ValueError):
    """A parameter is missing or has a value that cannot be used."""


class _Loader(yaml.SafeLoader):
    """YAML as ROS 2 reads parameter files: ``1e-3`` and ``1.0e+3`` are floats (PyYAML's
    YAML 1.1 rules would read the first as a string); a key given twice in one mapping
    is an error (PyYAML would keep the last one silently)."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"the key {key!r} is given twice (line {key_node.start_mark.line + 1})",
                    key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^[-+]?(?:[0-9][0-9_]*\.[0-9_]*(?:[eE][-+]?[0-9]+)?|\.[0-9_]+(?:[eE][-+]?[0-9]+)?
               |[0-9][0-9_]*[eE][-+]?[0-9]+|\.(?:inf|Inf|INF)|[-+]\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$""",
               re.X),
    list("-+0123456789."))


def load_yaml(text: str) -> Any:
    """A YAML document read as ROS 2 reads parameter files (:class:`_Loader`)."""
    return yaml.load(text, Loader=_Loader)


def _flatten(mapping: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in mapping.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(_flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def read_parameter_document(path: str | Path) -> dict[str, dict[str, Any]]:
    """Every section of a ROS 2 parameter file, flattened: {section: {name: value}}.

    A missing or unreadable file is a ParameterError naming it; its text as
    :func:`read_parameter_text`.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ParameterError(f"parameter file {path}: cannot read it ({exc.strerror})") from exc
    except UnicodeDecodeError:
        raise ParameterError(f"parameter file {path}: not valid YAML (not UTF-8 text)") from None
    return read_parameter_text(text, f"parameter file {path}")


def read_parameter_text(text: str, source: str) -> dict[str, dict[str, Any]]:
    """The sections of a parameter file's text, flattened; a ParameterError naming
    ``source`` unless it is YAML mapping sections to ``ros__parameters`` mappings (and
    nothing else)."""
    try:
        document = load_yaml(text)
    except yaml.YAMLError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ParameterError(f"{source}: not valid YAML ({first})") from exc
    if not isinstance(document, Mapping):
        raise ParameterError(f"{source}: expected a mapping of node sections, "
                             f"got {type(document).__name__}")
    sections: dict[str, dict[str, Any]] = {}
    for section, body in document.items():
        if not isinstance(body, Mapping) or not isinstance(body.get("ros__parameters"), Mapping):
            raise ParameterError(f"{source}: section '{section}' has no 'ros__parameters' mapping")
        extra = sorted(str(k) for k in body if k != "ros__parameters")
        if extra:
            raise ParameterError(f"{source}: section '{section}' holds "
                                 f"{', '.join(map(repr, extra))} beside 'ros__parameters'")
        sections[str(section)] = _flatten(body["ros__parameters"])
    return sections


def node_sections(node_name: str, namespace: str = "/") -> tuple[str, ...]:
    """The sections of a parameter file that apply to a node, least specific first:
    ``/**``, then its name, then its fully qualified name (ROS 2 wildcard rules)."""
    name = node_name.lstrip("/")
    namespace = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return tuple(dict.fromkeys(("/**", "/**/" + name, name, "/" + name, f"{namespace}/{name}")))


def load_parameter_file(path: str | Path, node_name: str | None = None) -> dict[str, Any]:
    """Read a ROS 2 parameter file: the ``/**`` section merged with ``node_name``'s
    (the node's own section wins where a key is repeated).  Returns the flattened
    parameters; errors as :func:`read_parameter_document`."""
    sections = read_parameter_document(path)
    merged: dict[str, Any] = {}
    for section in node_sections(node_name) if node_name else ("/**",):
        merged.update(sections.get(section, {}))
    return merged


def check_parameter_file(path: str | Path, node_name: str | None = None,
                         namespace: str = "/") -> None:
    """Refuse a parameter file with sections or keys the project does not know
    (:mod:`coop_model.schema`): the error names every unknown one, with the new name of
    a renamed parameter or the nearest known name.  A section of ``node_name`` (a
    renamed node) may hold any parameter of any node."""
    check_sections(read_parameter_document(path), f"parameter file {path}", node_name, namespace)


def check_sections(sections: Mapping[str, Mapping[str, Any]], source: str,
                   node_name: str | None = None, namespace: str = "/") -> None:
    """:func:`check_parameter_file` on a parameter file's sections ({section: flattened
    parameters}) read from ``source`` (named in the error)."""
    from . import schema
    own = set(node_sections(node_name, namespace)) if node_name else set()
    problems: list[str] = []
    for section, values in sections.items():
        bare = section.rstrip("/").split("/")[-1]    # /**/coop_sim, /robot2/coop_sim: coop_sim
        if section == "/**" or section in own:
            problems += schema.unknown_keys("/**", values)
        elif bare in schema.NODES:
            problems += schema.unknown_keys(bare, values)
        else:
            problems.append(f"unknown section '{section}'{did_you_mean(section, schema.SECTIONS)}")
    if problems:
        raise ParameterError(f"{source}: " + "; ".join(problems))


def _lookup(params: Mapping[str, Any], key: str) -> Any:
    if key not in params:
        raise ParameterError(f"parameter '{key}' is missing")
    return params[key]


def require_scalar(params: Mapping[str, Any], key: str, *, positive: bool = True,
                   nonnegative: bool = False) -> float:
    """A finite number; positive unless told otherwise."""
    value = _lookup(params, key)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"parameter '{key}' must be a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise ParameterError(f"parameter '{key}' must be finite, got {value!r}")
    if positive and not nonnegative and number <= 0.0:
        raise ParameterError(f"parameter '{key}' must be positive, got {value!r}")
    if nonnegative and number < 0.0:
        raise ParameterError(f"parameter '{key}' must not be negative, got {value!r}")
    return number


def require_vector(params: Mapping[str, Any], key: str, size: int, *,
                   positive: bool = False) -> np.ndarray:
    """A list of ``size`` finite numbers (all positive when ``positive``)."""
    value = _lookup(params, key)
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        raise ParameterError(f"parameter '{key}' must be a list of {size} numbers, got {value!r}")
    items = list(value)
    if len(items) != size:
        raise ParameterError(f"parameter '{key}' must have {size} values, "
                             f"got {len(items)}: {items!r}")
    if any(isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer))
           for v in items):
        raise ParameterError(f"parameter '{key}' must hold numbers only, got {items!r}")
    array = np.array(items, dtype=float)
    if not np.all(np.isfinite(array)):
        raise ParameterError(f"parameter '{key}' must be finite, got {items!r}")
    if positive and np.any(array <= 0.0):
        raise ParameterError(f"parameter '{key}' must be positive, got {items!r}")
    return array


def require_choice(params: Mapping[str, Any], key: str, choices: tuple[str, ...]) -> str:
    """One of a fixed set of strings."""
    value = _lookup(params, key)
    if value not in choices:
        raise ParameterError(f"parameter '{key}' must be one of {', '.join(choices)}; "
                             f"got {value!r}")
    return str(value)


@dataclass(frozen=True, eq=False)
class ArmParameters:
    """Link table of one arm (both arms are equal): lengths L_k, joint-to-centre-of-mass
    distances l_ck, masses m_k and inertias I_k about the centre of mass."""

    link_lengths: np.ndarray
    link_com: np.ndarray
    link_mass: np.ndarray
    link_inertia: np.ndarray

    @classmethod
    def from_parameters(cls, params: Mapping[str, Any]) -> "ArmParameters":
        from . import schema
        arm = {name: np.array(value) for name, value in schema.validate(
            "/**", {k: v for k, v in params.items() if k.startswith("arm.")}, complete=False).items()}
        for key in ("arm.link_lengths", "arm.link_com", "arm.link_mass", "arm.link_inertia"):
            if key not in arm:
                raise ParameterError(f"parameter '{key}' is missing")
        if np.any(arm["arm.link_com"] > arm["arm.link_lengths"]):
            raise ParameterError(f"parameter 'arm.link_com' must lie on the links "
                                 f"(at most arm.link_lengths), got {arm['arm.link_com'].tolist()}")
        return cls(arm["arm.link_lengths"], arm["arm.link_com"], arm["arm.link_mass"],
                   arm["arm.link_inertia"])


@dataclass(frozen=True)
class ObjectParameters:
    """The disk: mass m_o, moment of inertia I_o about its centre, radius."""

    mass: float
    inertia: float
    radius: float


def _schema_default(name: str):
    def default() -> np.ndarray:
        from . import schema
        value = schema.lookup("/**", name).default
        return np.array([value, 0.0, 0.0] if name == "gains.squeeze" else value, dtype=float)
    return default


@dataclass(frozen=True, eq=False)
class Gains:
    """Diagonals of K_p (10), K_D (10, 15) and K (15), and the internal-force loop of
    the ``object_space_force`` law: diagonals of its proportional ``kf`` (N/N) and
    integral ``ki`` (1/s) gains, the anti-windup clamp ``force_integral_limit`` of
    its integrator (N, N, N m) and the desired internal wrench ``squeeze`` (fx, fy, mz
    in the object frame; the parameter may be a scalar s, meaning (s, 0, 0): a normal
    force s along the grasp axis, positive = compression).  The force-loop fields
    are optional: a file without them gets the schema's defaults."""

    kp: np.ndarray
    kd: np.ndarray
    k_object: np.ndarray
    kf: np.ndarray = field(default_factory=_schema_default("gains.kf"))
    ki: np.ndarray = field(default_factory=_schema_default("gains.ki"))
    force_integral_limit: np.ndarray = field(default_factory=_schema_default("gains.force_integral_limit"))
    squeeze: np.ndarray = field(default_factory=_schema_default("gains.squeeze"))

    @classmethod
    def from_parameters(cls, params: Mapping[str, Any], n_joints: int) -> "Gains":
        from . import schema
        values = {k: v for k, v in params.items() if k.startswith("gains.")}
        squeeze = values.pop("gains.squeeze", None)
        checked = schema.validate("/**", values, complete=False, links=n_joints // 2)
        for key in ("gains.kp", "gains.kd", "gains.k_object"):
            if key not in checked:
                raise ParameterError(f"parameter '{key}' is missing")
        optional = {name: np.array(checked[f"gains.{name}"]) for name in
                    ("kf", "ki", "force_integral_limit") if f"gains.{name}" in checked}
        if squeeze is not None:
            if isinstance(squeeze, (int, float)) and not isinstance(squeeze, bool):
                number = schema.lookup("/**", "gains.squeeze").check(squeeze)
                optional["squeeze"] = np.array([number, 0.0, 0.0])
            else:
                optional["squeeze"] = require_vector({"gains.squeeze": squeeze}, "gains.squeeze", 3)
        return cls(np.array(checked["gains.kp"]), np.array(checked["gains.kd"]),
                   np.array(checked["gains.k_object"]), **optional)


@dataclass(frozen=True, eq=False)
class CaseStudyParameters:
    """The shared (``/**``) parameters: the two-arm system, the nominal object, the
    nominal initial configuration and the gains (docs/theory.md, the case study)."""

    gravity: float
    control_period: float
    arm: ArmParameters
    bases: np.ndarray
    object: ObjectParameters
    initial_joint_positions: np.ndarray
    initial_object_pose: np.ndarray
    gains: Gains

    @classmethod
    def from_parameters(cls, params: Mapping[str, Any]) -> "CaseStudyParameters":
        """Validated against :mod:`coop_model.schema` (a ParameterError names the
        first bad or missing parameter)."""
        from . import schema
        arm = ArmParameters.from_parameters(params)
        n = 2 * arm.link_lengths.size
        gains = Gains.from_parameters(params, n)
        required = [p.name for p in schema.SHARED if not p.name.startswith(("arm.", "gains."))]
        for name in required:
            _lookup(params, name)
        values = schema.validate("/**", {k: params[k] for k in required}, complete=False,
                                 links=arm.link_lengths.size)
        return cls(
            gravity=values["gravity"],
            control_period=values["control_period"],
            arm=arm,
            bases=np.array([values["arm1_base"], values["arm2_base"]]),
            object=ObjectParameters(values["object.mass"], values["object.inertia"],
                                    values["object.radius"]),
            initial_joint_positions=np.array(values["initial.joint_positions"]),
            initial_object_pose=np.array(values["initial.object_pose"]),
            gains=gains,
        )

    @classmethod
    def from_file(cls, path: str | Path, node_name: str | None = None) -> "CaseStudyParameters":
        """Load and validate the shared parameters of a parameter file."""
        return cls.from_parameters(load_parameter_file(path, node_name))

    @classmethod
    def for_graph(cls, params: Mapping[str, Any]) -> "CaseStudyParameters":
        """:meth:`from_parameters` for a node of the ROS graph, whose topics carry three
        joints per arm (``coop_model.cooperative.JOINT_NAMES``)."""
        from .cooperative import JOINT_NAMES
        shared = cls.from_parameters(params)
        per_arm = len(JOINT_NAMES) // 2
        if shared.arm.link_lengths.size != per_arm:
            raise ParameterError(f"parameter 'arm.link_lengths' must have {per_arm} values, one per "
                                 f"joint of each arm on the graph's topics ({', '.join(JOINT_NAMES)}), "
                                 f"got {shared.arm.link_lengths.size}")
        return shared

    @classmethod
    def defaults(cls) -> "CaseStudyParameters":
        """The shipped shared parameters (:mod:`coop_model.schema`)."""
        from . import schema
        return cls.from_parameters(schema.defaults("/**"))
