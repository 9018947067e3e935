"""Parameters of the case study, read from one ROS 2 parameter file, validated.

The file has the layout ``ros2 run ... --params-file`` takes: a ``/**:`` section
shared by every node and per-node sections, each holding ``ros__parameters``.
Nested mappings are flattened with dots (``arm.link_lengths``), as ROS 2 does.

Every value a user can hand in goes through the validators below; a missing,
non-finite, non-positive or wrongly sized value is a :class:`ParameterError`
naming the field and the value.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml

__all__ = [
    "ParameterError",
    "default_parameter_file",
    "load_parameter_file",
    "read_parameter_document",
    "check_parameter_file",
    "node_sections",
    "split_ros_arguments",
    "CommandLineParameters",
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


def default_parameter_file() -> Path:
    """The project's parameter file, ``coop_bringup/config/case_study.yaml``.

    Found through the ament index where ``coop_bringup`` is installed (colcon, or a
    venv with AMENT_PREFIX_PATH set), else in the source tree beside this package
    (the editable install of ``make setup``).
    """
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory("coop_bringup")) / "config" / "case_study.yaml"
    except (ImportError, LookupError, OSError):  # not installed, not indexed, no index set
        pass
    return Path(__file__).resolve().parents[2] / "coop_bringup" / "config" / "case_study.yaml"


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

    A missing or unreadable file, a file that is not a mapping of sections, or a
    section without a ``ros__parameters`` mapping is a ParameterError naming the file.
    """
    path = Path(path)
    try:
        document = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ParameterError(f"parameter file {path}: cannot read it ({exc.strerror})") from exc
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ParameterError(f"parameter file {path}: not valid YAML ({first})") from exc
    if not isinstance(document, Mapping):
        raise ParameterError(f"parameter file {path}: expected a mapping of node sections, "
                             f"got {type(document).__name__}")
    sections: dict[str, dict[str, Any]] = {}
    for section, body in document.items():
        if not isinstance(body, Mapping) or not isinstance(body.get("ros__parameters"), Mapping):
            raise ParameterError(f"parameter file {path}: section '{section}' has no "
                                 f"'ros__parameters' mapping")
        extra = sorted(str(k) for k in body if k != "ros__parameters")
        if extra:
            raise ParameterError(f"parameter file {path}: section '{section}' holds "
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


#: parameters rclpy declares on every node (allowed in any parameter file)
ROS_BUILTIN_PARAMETERS = ("use_sim_time", "start_type_description_service")


def check_parameter_file(path: str | Path, reference: str | Path | None = None,
                         node_name: str | None = None, namespace: str = "/") -> None:
    """Refuse a parameter file with sections or keys the project does not know.

    Known are the sections and keys of ``reference`` (the shipped file: it holds every
    parameter of every node), the sections of ``node_name`` (a renamed node), ROS's
    own parameters and ``qos_overrides.*``.  A key of a node's section may be any
    shared or own parameter; a key of ``/**`` any parameter of any node.  The error
    names every unknown key and suggests the nearest known one.
    """
    known = read_parameter_document(reference or default_parameter_file())
    everything = set().union(*known.values()) | set(ROS_BUILTIN_PARAMETERS)
    shared = set(known.get("/**", {})) | set(ROS_BUILTIN_PARAMETERS)
    own = set(node_sections(node_name, namespace)) if node_name else set()
    problems: list[str] = []
    for section, values in read_parameter_document(path).items():
        bare = section.lstrip("/")
        if section == "/**" or section in own:
            allowed = everything
        elif bare in known or section in known:
            allowed = shared | set(known.get(bare, known.get(section, {})))
        else:
            problems.append(f"unknown section '{section}'{_suggest(section, known)}")
            continue
        for key in values:
            if key not in allowed and not key.startswith("qos_overrides."):
                problems.append(f"unknown parameter '{key}' in section '{section}'"
                                f"{_suggest(key, allowed)}")
    if problems:
        raise ParameterError(f"parameter file {path}: " + "; ".join(problems))


def _suggest(name: str, known) -> str:
    import difflib
    close = difflib.get_close_matches(name, sorted(map(str, known)), n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""


@dataclass(frozen=True)
class CommandLineParameters:
    """The parameter sources of a node's command line, in command-line order: files
    (``--params-file FILE``) and single values (``-p name:=value``, the value read as
    YAML, as ROS 2 does).  The ROS 2 rule applies: a later source wins, whatever its
    section; so ``--params-file F -p x:=1`` takes 1 for x even if F's node section
    sets it."""

    sources: tuple[tuple[str, Any], ...] = ()

    @property
    def files(self) -> list[Path]:
        return [value for kind, value in self.sources if kind == "file"]

    def resolve(self, node_name: str, namespace: str = "/") -> dict[str, tuple[Any, str]]:
        """The values the command line sets for this node (flattened names), each with
        where it came from (``parameter file F`` or ``-p``)."""
        sections = node_sections(node_name, namespace)
        values: dict[str, tuple[Any, str]] = {}
        for kind, value in self.sources:
            if kind == "file":
                document = read_parameter_document(value)
                for section in sections:
                    values.update({name: (item, f"parameter file {value}")
                                   for name, item in document.get(section, {}).items()})
            else:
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
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        raise ParameterError(f"-p {text!r}: the value is not valid YAML") from None
    if isinstance(value, Mapping):
        raise ParameterError(f"-p {text!r}: a parameter value cannot be a mapping")
    return name, value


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
        lengths = require_vector(params, "arm.link_lengths", len(_lookup_list(params, "arm.link_lengths")),
                                 positive=True)
        n = lengths.size
        for key in ("arm.link_com", "arm.link_mass", "arm.link_inertia"):
            # name the link table too: the size is set by arm.link_lengths
            items = _lookup_list(params, key)
            if len(items) != n:
                raise ParameterError(f"parameter '{key}' must have {n} values, one per link of "
                                     f"'arm.link_lengths' ({n} values), got {len(items)}: {items!r}")
        com = require_vector(params, "arm.link_com", n, positive=True)
        for k in range(n):
            if com[k] > lengths[k]:
                raise ParameterError(f"parameter 'arm.link_com' must lie on the links "
                                     f"(at most arm.link_lengths), got {com.tolist()}")
        return cls(lengths, com,
                   require_vector(params, "arm.link_mass", n, positive=True),
                   require_vector(params, "arm.link_inertia", n, positive=True))


def _lookup_list(params: Mapping[str, Any], key: str) -> list:
    value = _lookup(params, key)
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) == 0:
        raise ParameterError(f"parameter '{key}' must be a non-empty list of numbers, "
                             f"got {value!r}")
    return list(value)


@dataclass(frozen=True)
class ObjectParameters:
    """The disk: mass m_o, moment of inertia I_o about its centre, radius."""

    mass: float
    inertia: float
    radius: float


#: Defaults of the internal-force loop of the ``object_space_force`` law (issue 7),
#: used when a parameter file has no ``gains.kf`` / ``gains.ki`` /
#: ``gains.force_integral_limit`` / ``gains.squeeze`` (older files keep working).
FORCE_LOOP_DEFAULTS: dict[str, tuple[float, ...]] = {
    "kf": (0.2, 0.2, 0.2),                        # N/N (dimensionless), per (fx, fy, mz)
    "ki": (300.0, 300.0, 300.0),                  # 1/s
    "force_integral_limit": (50.0, 50.0, 5.0),    # N, N, N m (anti-windup clamp)
    "squeeze": (0.0, 0.0, 0.0),                   # N, N, N m, object frame
}


def _force_default(name: str):
    return lambda: np.array(FORCE_LOOP_DEFAULTS[name], dtype=float)


@dataclass(frozen=True, eq=False)
class Gains:
    """Diagonals of K_p (10), K_D (10, 15) and K (15), and the internal-force loop of
    the ``object_space_force`` law: diagonals of its proportional ``kf`` (N/N) and
    integral ``ki`` (1/s) gains, the anti-windup clamp ``force_integral_limit`` of
    its integrator (N, N, N m) and the desired internal wrench ``squeeze`` (fx, fy, mz
    in the object frame; the parameter may be a scalar s, meaning (s, 0, 0): a normal
    force s along the grasp axis, positive = compression).  The force-loop fields
    are optional (defaults :data:`FORCE_LOOP_DEFAULTS`)."""

    kp: np.ndarray
    kd: np.ndarray
    k_object: np.ndarray
    kf: np.ndarray = field(default_factory=_force_default("kf"))
    ki: np.ndarray = field(default_factory=_force_default("ki"))
    force_integral_limit: np.ndarray = field(default_factory=_force_default("force_integral_limit"))
    squeeze: np.ndarray = field(default_factory=_force_default("squeeze"))

    @classmethod
    def from_parameters(cls, params: Mapping[str, Any], n_joints: int) -> "Gains":
        optional = {}
        for name in ("kf", "ki", "force_integral_limit"):
            if f"gains.{name}" in params:
                optional[name] = require_vector(params, f"gains.{name}", 3, positive=True)
        if "gains.squeeze" in params:
            value = params["gains.squeeze"]
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                number = require_scalar(params, "gains.squeeze", positive=False)
                optional["squeeze"] = np.array([number, 0.0, 0.0])
            else:
                optional["squeeze"] = require_vector(params, "gains.squeeze", 3)
        return cls(require_vector(params, "gains.kp", n_joints, positive=True),
                   require_vector(params, "gains.kd", n_joints, positive=True),
                   require_vector(params, "gains.k_object", 3, positive=True), **optional)


@dataclass(frozen=True, eq=False)
class CaseStudyParameters:
    """The shared (``/**``) parameters: the two-arm system, the nominal object, the
    nominal initial configuration and the gains (case-study.md sections 1, 3, 5)."""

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
        arm = ArmParameters.from_parameters(params)
        n = 2 * arm.link_lengths.size
        return cls(
            gravity=require_scalar(params, "gravity"),
            control_period=require_scalar(params, "control_period"),
            arm=arm,
            bases=np.vstack([require_vector(params, "arm1_base", 2),
                             require_vector(params, "arm2_base", 2)]),
            object=ObjectParameters(require_scalar(params, "object.mass"),
                                    require_scalar(params, "object.inertia"),
                                    require_scalar(params, "object.radius")),
            initial_joint_positions=require_vector(params, "initial.joint_positions", n),
            initial_object_pose=require_vector(params, "initial.object_pose", 3),
            gains=Gains.from_parameters(params, n),
        )

    @classmethod
    def from_file(cls, path: str | Path, node_name: str | None = None) -> "CaseStudyParameters":
        """Load and validate the shared parameters of a parameter file."""
        return cls.from_parameters(load_parameter_file(path, node_name))
