"""The uncertainty file of a robustness study (``coop_study``, issue 15): for every
uncertain quantity a distribution, and for the model's parameters, explicitly, what
the simulated plant gets and what the IK and the controller believe.

The shipped file is ``config/study.yaml`` of this package (:func:`study_file`)::

    description: what this study is about       # optional text
    model:                     # physical parameters; each one gives both sides
      object.radius:
        plant:  {distribution: uniform, low: 0.08, high: 0.12}    # the simulated disk
        belief: base           # what the IK and the controller take: the base file's
      arm.link_mass:
        plant:  {distribution: uniform, low: 0.9, high: 1.1, relative: true}
        belief: base
    sensors:                   # what the controller measures (absent: ideal)
      encoder_noise: 1.0e-4    # a bare number is a fixed value
      encoder_bias: {distribution: truncated_normal, mean: 0.0, std: 1.0e-4,
                     low: -3.0e-4, high: 3.0e-4}
    actuation:                 # between the controller and the joints (absent: none)
      delay_periods: {distribution: uniform, low: 0, high: 3}
      viscous_friction: {distribution: uniform, low: 0.0, high: 0.5, shared: true}

**Distributions** (``distribution:``): ``fixed`` (``value``), ``uniform`` (``low`` <
``high``), ``normal`` (``mean``, ``std`` > 0), ``truncated_normal`` (``mean``, ``std``
> 0, ``low`` < ``high``: the normal restricted to [low, high]) and ``log_uniform``
(0 < ``low`` < ``high``: log-value uniform).  ``relative: true`` makes the drawn
number a factor of the base value (model parameters only).  A quantity with several
components (one per link, joint, sensor axis) gets one independent draw per
component, or one draw for all with ``shared: true``.  ``delay_periods`` is a whole
number: ``fixed`` with an integer, or ``uniform`` over the integers low..high
(inclusive, equally likely).

**Model entries** give ``plant`` and ``belief``, each a distribution, a bare number,
or ``base``: the base parameter file's value (``coop_study --params``; for the plant's
``object.radius`` that is ``coop_sim.true_radius``, elsewhere the shared ``/**``
value).  ``belief`` may also be ``plant``: the controller knows the plant's drawn
value exactly.  A model parameter not listed is the base file's on both sides.

**Validation.** Every key and value is checked when the file is read; the first
problem is a :class:`StudyFileError` naming the file, the key path and the rule
(``study file s.yaml: model.object.radius.plant: uniform needs low < high, got
low=0.12, high=0.08``).  A distribution whose support leaves the quantity's range is
refused (a ``normal`` noise level could be negative; a ``normal`` radius could be
zero).  Rules tying several parameters together (a centre of mass on its link) are
checked per case: such a case is ``rejected`` in its row.

Sampled quantities become the *dimensions* of the study's design, in a fixed order
(:data:`QUANTITY_ORDER`, component order, plant before belief) whatever the file's
key order: :meth:`StudySpec.dimensions`.  :func:`resolve_case` turns one point of
the design into the case's plant and belief parameters and its sensor and actuation
settings.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from coop_model.choices import did_you_mean

__all__ = ["DISTRIBUTIONS", "MODEL_QUANTITIES", "SENSOR_QUANTITIES", "ACTUATION_QUANTITIES",
           "QUANTITY_ORDER", "MAX_DELAY_PERIODS", "MAX_FRICTION_SLOPE", "StudyFileError", "Distribution", "Quantity",
           "ModelEntry", "Dimension", "StudySpec", "CaseInputs", "study_file", "load_study_file",
           "parse_study", "point_values", "quantities", "resolve_case"]

DISTRIBUTIONS = ("fixed", "uniform", "normal", "truncated_normal", "log_uniform")
#: the keys each distribution takes (besides ``distribution``)
_KEYS = {"fixed": ("value",), "uniform": ("low", "high"), "normal": ("mean", "std"),
         "truncated_normal": ("mean", "std", "low", "high"), "log_uniform": ("low", "high")}
_OPTIONS = ("relative", "shared")
#: longest control delay a study may ask for [periods]
MAX_DELAY_PERIODS = 1000
#: stiffest joint friction a study may give, b + c / v_s [N m s/rad]: the 1 ms RK4 step
#: resolves up to about 60 on the shipped arms (beyond, the joints chatter at rest), so
#: half of that is allowed
MAX_FRICTION_SLOPE = 30.0
#: a truncated normal's bounds may lie at most this many standard deviations on the
#: same side of its mean (beyond, the interval holds no probability in floating point)
_TAIL = 30.0

MODEL_QUANTITIES = ("gravity", "arm.link_lengths", "arm.link_com", "arm.link_mass",
                    "arm.link_inertia", "object.mass", "object.inertia", "object.radius")
SENSOR_QUANTITIES = ("encoder_bias", "encoder_noise", "velocity_bias", "velocity_noise",
                     "ft_force_bias", "ft_force_noise", "ft_moment_bias", "ft_moment_noise")
ACTUATION_QUANTITIES = ("delay_periods", "viscous_friction", "coulomb_friction",
                        "coulomb_slip_velocity")
QUANTITY_ORDER = MODEL_QUANTITIES + SENSOR_QUANTITIES + ACTUATION_QUANTITIES
_TOP_KEYS = ("description", "model", "sensors", "actuation")


class StudyFileError(ValueError):
    """A study file that cannot be used (one line: the file, the key, the rule)."""


@dataclass(frozen=True)
class Quantity:
    """One uncertain quantity: its section (``model``, ``sensors``, ``actuation``),
    unit, component labels (empty: a scalar), range (``positive``: > 0; ``minimum``,
    ``maximum``: inclusive), whether it is a whole number, and its value when a
    sensors or actuation file does not list it."""

    name: str
    section: str
    unit: str
    description: str
    components: tuple[str, ...] = ()
    positive: bool = False
    minimum: float | None = None
    maximum: float | None = None
    integer: bool = False
    default: float = 0.0

    def range_text(self) -> str:
        if self.positive:
            return "> 0"
        low = "-inf" if self.minimum is None else f"{self.minimum:g}"
        high = "inf" if self.maximum is None else f"{self.maximum:g}"
        return f"in [{low}, {high}]"

    def admits(self, low: float, high: float) -> bool:
        """Whether every value in [low, high] is in range."""
        if self.positive and not low > 0.0:
            return False
        if self.minimum is not None and not low >= self.minimum:
            return False
        return self.maximum is None or high <= self.maximum


def quantities(links: int = 3, joint_names: Sequence[str] | None = None) -> dict[str, Quantity]:
    """Every quantity a study may make uncertain, for arms of ``links`` links."""
    from coop_model.cooperative import JOINT_NAMES
    joints = tuple(joint_names or (JOINT_NAMES if links == 3 else
                                   [f"arm{j}_joint{k}" for j in (1, 2) for k in range(1, links + 1)]))
    per_link = tuple(f"link{k}" for k in range(1, links + 1))
    table = [
        Quantity("gravity", "model", "m/s^2", "gravitational acceleration", positive=True),
        Quantity("arm.link_lengths", "model", "m", "link lengths", per_link, positive=True),
        Quantity("arm.link_com", "model", "m", "joint to centre of mass distances", per_link,
                 positive=True),
        Quantity("arm.link_mass", "model", "kg", "link masses", per_link, positive=True),
        Quantity("arm.link_inertia", "model", "kg m^2", "link inertias", per_link, positive=True),
        Quantity("object.mass", "model", "kg", "object mass", positive=True),
        Quantity("object.inertia", "model", "kg m^2", "object inertia", positive=True),
        Quantity("object.radius", "model", "m", "object radius", positive=True),
        Quantity("encoder_bias", "sensors", "rad", "joint position offset (constant per case)",
                 joints),
        Quantity("encoder_noise", "sensors", "rad", "standard deviation of white noise on q",
                 minimum=0.0),
        Quantity("velocity_bias", "sensors", "rad/s", "joint velocity offset (constant per case)",
                 joints),
        Quantity("velocity_noise", "sensors", "rad/s", "standard deviation of white noise on qd",
                 minimum=0.0),
        Quantity("ft_force_bias", "sensors", "N", "wrist force offset (world x, y)",
                 ("arm1_fx", "arm1_fy", "arm2_fx", "arm2_fy")),
        Quantity("ft_force_noise", "sensors", "N",
                 "standard deviation of white noise on the wrist forces", minimum=0.0),
        Quantity("ft_moment_bias", "sensors", "N m", "wrist moment offset", ("arm1_mz", "arm2_mz")),
        Quantity("ft_moment_noise", "sensors", "N m",
                 "standard deviation of white noise on the wrist moments", minimum=0.0),
        Quantity("delay_periods", "actuation", "periods",
                 "control delay: the answer to state k is applied over period k + d",
                 minimum=0.0, maximum=float(MAX_DELAY_PERIODS), integer=True),
        Quantity("viscous_friction", "actuation", "N m s/rad",
                 "joint viscous friction b (torque -b qd)", joints, minimum=0.0),
        Quantity("coulomb_friction", "actuation", "N m",
                 "joint Coulomb friction c (torque -c tanh(qd / slip velocity))", joints,
                 minimum=0.0),
        Quantity("coulomb_slip_velocity", "actuation", "rad/s",
                 "speed below which Coulomb friction fades out (the tanh's scale)",
                 positive=True, maximum=10.0, default=0.02),
    ]
    return {q.name: q for q in table}


@dataclass(frozen=True)
class Distribution:
    """One distribution (module docstring); ``parameters`` as (name, value) pairs in
    the order of :data:`_KEYS`."""

    kind: str
    parameters: tuple[tuple[str, float], ...]
    relative: bool = False
    shared: bool = False
    integer: bool = False

    def __getitem__(self, name: str) -> float:
        return dict(self.parameters)[name]

    @property
    def sampled(self) -> bool:
        """Whether draws differ (anything but ``fixed``)."""
        return self.kind != "fixed"

    def support(self) -> tuple[float, float]:
        """The smallest interval holding every draw."""
        if self.kind == "fixed":
            return self["value"], self["value"]
        if self.kind == "normal":
            return -math.inf, math.inf
        return self["low"], self["high"]

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """The quantile function at u in (0, 1): draws from points of the unit cube."""
        u = np.clip(np.asarray(u, dtype=float), np.finfo(float).tiny, 1.0 - 2.0 ** -53)
        kind = self.kind
        if kind == "fixed":
            return np.full(u.shape, self["value"])
        if kind == "uniform" and self.integer:
            low, high = int(self["low"]), int(self["high"])
            return np.minimum(low + np.floor(u * (high - low + 1)), high)
        if kind == "uniform":
            return self["low"] + u * (self["high"] - self["low"])
        if kind == "log_uniform":
            low, high = math.log(self["low"]), math.log(self["high"])
            return np.exp(low + u * (high - low))
        from scipy import stats
        if kind == "normal":
            return stats.norm.ppf(u, loc=self["mean"], scale=self["std"])
        mean, std = self["mean"], self["std"]
        dist = stats.truncnorm((self["low"] - mean) / std, (self["high"] - mean) / std,
                               loc=mean, scale=std)
        return np.clip(dist.ppf(u), self["low"], self["high"])

    def describe(self) -> str:
        """One short phrase: ``uniform [0.08, 0.12]``, ``x uniform [0.9, 1.1]``."""
        p = dict(self.parameters)
        text = {"fixed": lambda: f"{p.get('value'):g}",
                "uniform": lambda: f"uniform{' integers' if self.integer else ''} "
                                   f"[{p['low']:g}, {p['high']:g}]",
                "normal": lambda: f"normal({p['mean']:g}, {p['std']:g})",
                "truncated_normal": lambda: f"normal({p['mean']:g}, {p['std']:g}) in "
                                            f"[{p['low']:g}, {p['high']:g}]",
                "log_uniform": lambda: f"log-uniform [{p['low']:g}, {p['high']:g}]"}[self.kind]()
        return ("x " if self.relative else "") + text + (" (shared)" if self.shared else "")

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"distribution": self.kind, **dict(self.parameters)}
        if self.relative:
            out["relative"] = True
        if self.shared:
            out["shared"] = True
        return out


#: a model entry's side that is not a distribution
BASE, PLANT = "base", "plant"


@dataclass(frozen=True)
class ModelEntry:
    """A model parameter's two sides: each a :class:`Distribution` or ``"base"``;
    the belief may also be ``"plant"``."""

    name: str
    plant: Distribution | str
    belief: Distribution | str


@dataclass(frozen=True)
class Dimension:
    """One sampled scalar of the design: its column name (``plant.object.radius``,
    ``sensors.encoder_bias[arm1_joint1]``), the quantity, the side (``plant``,
    ``belief``, ``sensors``, ``actuation``), the component index (None: every
    component, a shared draw or a scalar) and the distribution."""

    column: str
    quantity: str
    side: str
    component: int | None
    distribution: Distribution

    @property
    def group(self) -> str:
        """The quantity and side it belongs to (``plant.arm.link_mass``): the unit in
        which influence is ranked."""
        return f"{self.side}.{self.quantity}"


@dataclass(frozen=True)
class StudySpec:
    """A validated study file."""

    source: str
    description: str
    model: tuple[ModelEntry, ...]
    sensors: tuple[tuple[str, Distribution], ...]
    actuation: tuple[tuple[str, Distribution], ...]
    links: int = 3

    def quantity(self, name: str) -> Quantity:
        return quantities(self.links)[name]

    def dimensions(self) -> tuple[Dimension, ...]:
        """The sampled scalars, in :data:`QUANTITY_ORDER` (module docstring)."""
        table = quantities(self.links)
        sides: dict[str, list[tuple[str, Distribution]]] = {}
        for entry in self.model:
            for side in (PLANT, "belief"):
                dist = getattr(entry, side)
                if isinstance(dist, Distribution):
                    sides.setdefault(entry.name, []).append((side, dist))
        for section in ("sensors", "actuation"):
            for name, dist in getattr(self, section):
                sides.setdefault(name, []).append((section, dist))
        dims: list[Dimension] = []
        for name in QUANTITY_ORDER:
            quantity = table[name]
            for side, dist in sides.get(name, ()):
                if not dist.sampled:
                    continue
                label = f"{side}.{name}"
                if not quantity.components or dist.shared:
                    dims.append(Dimension(label, name, side, None, dist))
                else:
                    dims.extend(Dimension(f"{label}[{comp}]", name, side, i, dist)
                                for i, comp in enumerate(quantity.components))
        return tuple(dims)

    def as_dict(self) -> dict[str, Any]:
        """The file's meaning, normalised (for the study's key and its summary)."""
        def side(value):
            return value.as_dict() if isinstance(value, Distribution) else value
        return {"description": self.description,
                "model": {e.name: {"plant": side(e.plant), "belief": side(e.belief)}
                          for e in sorted(self.model, key=lambda e: e.name)},
                "sensors": {n: d.as_dict() for n, d in sorted(self.sensors)},
                "actuation": {n: d.as_dict() for n, d in sorted(self.actuation)}}


def study_file() -> Path:
    """The shipped study file, ``config/study.yaml`` (installed beside
    ``case_study.yaml``; found as :func:`coop_bringup.config.parameter_file` is)."""
    from .config import parameter_file
    return parameter_file().with_name("study.yaml")


# -- reading and validation ------------------------------------------------------------------

class _Where:
    """Builds the errors of one file: ``study file PATH: key.path: problem``."""

    def __init__(self, source: str) -> None:
        self.source = source

    def error(self, where: str, problem: str) -> StudyFileError:
        return StudyFileError(f"{self.source}: {where}: {problem}" if where else
                              f"{self.source}: {problem}")


def _number(w: _Where, where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise w.error(where, f"must be a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise w.error(where, f"must be finite, got {value!r}")
    return number


def _flag(w: _Where, where: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise w.error(where, f"must be true or false, got {value!r}")
    return value


def _distribution(w: _Where, where: str, value: Any, quantity: Quantity,
                  allow_relative: bool) -> Distribution:
    """A distribution mapping (or a bare number: fixed), checked against
    ``quantity``."""
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        value = {"distribution": "fixed", "value": value}
    if not isinstance(value, Mapping):
        raise w.error(where, f"expected a distribution (a mapping with 'distribution', e.g. "
                             f"{{distribution: uniform, low: 0.0, high: 1.0}}) or a number, "
                             f"got {value!r}")
    kind = value.get("distribution")
    if kind is None:
        raise w.error(where, f"no 'distribution' given; one of {', '.join(DISTRIBUTIONS)}")
    if kind not in DISTRIBUTIONS:
        raise w.error(f"{where}.distribution", f"unknown distribution {kind!r}"
                      f"{did_you_mean(kind, DISTRIBUTIONS)}; known: {', '.join(DISTRIBUTIONS)}")
    keys = _KEYS[kind]
    options = ("relative",) if kind == "fixed" else _OPTIONS
    for key in value:
        if key != "distribution" and key not in keys and key not in options:
            allowed = ", ".join(keys + options)
            raise w.error(f"{where}.{key}", f"not a key of a {kind} distribution"
                          f"{did_you_mean(key, keys + options)}; it takes {allowed}")
    for key in keys:
        if key not in value:
            raise w.error(where, f"a {kind} distribution needs {', '.join(keys)}; "
                                 f"{key!r} is missing")
    params = {key: _number(w, f"{where}.{key}", value[key]) for key in keys}
    relative = _flag(w, f"{where}.relative", value.get("relative", False))
    shared = _flag(w, f"{where}.shared", value.get("shared", False))
    if relative and not allow_relative:
        raise w.error(f"{where}.relative", f"{quantity.name} has no base value to be "
                                           f"relative to: give its values themselves")
    if shared and not quantity.components:
        raise w.error(f"{where}.shared", f"{quantity.name} is a single value: 'shared' "
                                         f"applies to quantities with components")
    if "low" in params and "high" in params and not params["low"] < params["high"]:
        raise w.error(where, f"{kind} needs low < high, got low={params['low']:g}, "
                             f"high={params['high']:g}")
    if "std" in params and not params["std"] > 0.0:
        raise w.error(f"{where}.std", f"must be > 0, got {params['std']:g}")
    if kind == "log_uniform" and not params["low"] > 0.0:
        raise w.error(f"{where}.low", f"a log_uniform distribution needs low > 0, "
                                      f"got {params['low']:g}")
    if kind == "truncated_normal":
        a = (params["low"] - params["mean"]) / params["std"]
        b = (params["high"] - params["mean"]) / params["std"]
        if a > _TAIL or b < -_TAIL:
            raise w.error(where, f"[{params['low']:g}, {params['high']:g}] lies more than "
                                 f"{_TAIL:g} standard deviations from the mean "
                                 f"{params['mean']:g}: it holds no probability")
    if quantity.integer:
        if kind not in ("fixed", "uniform"):
            raise w.error(where, f"{quantity.name} is a whole number of periods: give a fixed "
                                 f"integer or a uniform over integers, not {kind}")
        for key, number in params.items():
            if number != round(number):
                raise w.error(f"{where}.{key}", f"{quantity.name} is a whole number of "
                                                f"periods, got {number:g}")
    dist = Distribution(kind, tuple((key, params[key]) for key in keys), relative, shared,
                        quantity.integer)
    if not relative:
        low, high = dist.support()
        if not quantity.admits(low, high):
            raise w.error(where, _out_of_range(dist, quantity, "values"))
    elif not dist.support()[0] > 0.0:
        raise w.error(where, _out_of_range(dist, quantity, "factors", factor=True))
    return dist


def _out_of_range(dist: Distribution, quantity: Quantity, what: str, factor: bool = False) -> str:
    low, high = dist.support()
    rule = "> 0" if factor else quantity.range_text()
    if dist.kind == "fixed":
        return (f"the {'factor' if factor else 'value'} {low:g} is out of range: "
                f"{quantity.name}{' factors' if factor else ''} must be {rule} [{quantity.unit}]")
    hint = ""
    if dist.kind == "normal":
        hint = ": use truncated_normal with bounds in range, or uniform / log_uniform"
    return (f"a {dist.describe()} distribution draws {what} in [{low:g}, {high:g}], but "
            f"{quantity.name}{' factors' if factor else ''} must be {rule} "
            f"[{quantity.unit}]{hint}")


def _side(w: _Where, where: str, value: Any, quantity: Quantity, belief: bool):
    if isinstance(value, str):
        allowed = (BASE, PLANT) if belief else (BASE,)
        if value not in allowed:
            raise w.error(where, f"unknown value {value!r}; give a distribution, a number, or "
                                 f"{' or '.join(repr(a) for a in allowed)}")
        return value
    return _distribution(w, where, value, quantity, allow_relative=True)


def _section(w: _Where, document: Mapping, section: str) -> Mapping:
    body = document.get(section)
    if body is None:
        return {}
    if not isinstance(body, Mapping):
        raise w.error(section, f"expected a mapping of quantities, got {body!r}")
    return body


def parse_study(document: Any, source: str = "study file", links: int = 3) -> StudySpec:
    """The :class:`StudySpec` of a study document (module docstring)."""
    w = _Where(source)
    if document is None:
        document = {}
    if not isinstance(document, Mapping):
        raise w.error("", f"expected a mapping with {', '.join(_TOP_KEYS)}, got "
                          f"{type(document).__name__}")
    for key in document:
        if key not in _TOP_KEYS:
            raise w.error(str(key), f"unknown key{did_you_mean(key, _TOP_KEYS)}; a study file holds "
                                    f"{', '.join(_TOP_KEYS)}")
    description = document.get("description", "")
    if not isinstance(description, str):
        raise w.error("description", f"must be text, got {description!r}")
    table = quantities(links)
    model: list[ModelEntry] = []
    for name, entry in _section(w, document, "model").items():
        where = f"model.{name}"
        if name not in MODEL_QUANTITIES:
            other = table.get(name)
            hint = f"; {name} belongs in '{other.section}'" if other else did_you_mean(name, MODEL_QUANTITIES)
            raise w.error(where, f"unknown model parameter{hint}; known: "
                                 f"{', '.join(MODEL_QUANTITIES)} (dotted names)")
        if not isinstance(entry, Mapping):
            raise w.error(where, "expected a mapping with 'plant' (what the simulated arms and "
                                 "object are) and 'belief' (what the IK and the controller "
                                 f"believe), got {entry!r}")
        for key in entry:
            if key not in (PLANT, "belief"):
                raise w.error(f"{where}.{key}", f"unknown key{did_you_mean(key, (PLANT, 'belief'))}; "
                                                f"a model parameter gives 'plant' and 'belief'")
        for key in (PLANT, "belief"):
            if key not in entry:
                raise w.error(where, f"'{key}' is missing: give both 'plant' (what the simulated "
                                     f"arms and object are) and 'belief' (what the IK and the "
                                     f"controller believe); 'base' keeps the base file's value")
        quantity = table[name]
        model.append(ModelEntry(name, _side(w, f"{where}.plant", entry[PLANT], quantity, False),
                                _side(w, f"{where}.belief", entry["belief"], quantity, True)))
    sections = {}
    for section, names in (("sensors", SENSOR_QUANTITIES), ("actuation", ACTUATION_QUANTITIES)):
        parsed = []
        for name, value in _section(w, document, section).items():
            where = f"{section}.{name}"
            if name not in names:
                other = table.get(name)
                hint = f"; {name} belongs in '{other.section}'" if other else did_you_mean(name, names)
                raise w.error(where, f"unknown {section} quantity{hint}; known: {', '.join(names)}")
            parsed.append((name, _distribution(w, where, value, table[name], allow_relative=False)))
        sections[section] = tuple(parsed)
    _check_friction(w, dict(sections["actuation"]), table)
    return StudySpec(source, description, tuple(model), sections["sensors"],
                     sections["actuation"], links)


def _check_friction(w: _Where, actuation: Mapping[str, Distribution],
                    table: Mapping[str, Quantity]) -> None:
    """The stiffest friction any case can draw stays within :data:`MAX_FRICTION_SLOPE`."""
    def high(name: str) -> float:
        dist = actuation.get(name)
        return table[name].default if dist is None else dist.support()[1]
    slip = actuation.get("coulomb_slip_velocity")
    slip_low = table["coulomb_slip_velocity"].default if slip is None else slip.support()[0]
    slope = high("viscous_friction") + high("coulomb_friction") / slip_low
    if slope > MAX_FRICTION_SLOPE:
        raise w.error("actuation", f"the joint friction can reach a slope b + c / v_s of "
                                   f"{slope:.3g} N m s/rad (viscous up to "
                                   f"{high('viscous_friction'):g} N m s/rad, Coulomb up to "
                                   f"{high('coulomb_friction'):g} N m, slip velocity down to "
                                   f"{slip_low:g} rad/s); at most {MAX_FRICTION_SLOPE:g} is "
                                   f"resolved by the 1 ms step: lower the Coulomb friction or "
                                   f"raise coulomb_slip_velocity")


def load_study_file(path: str | Path, links: int = 3) -> StudySpec:
    """Read and validate a study file (YAML as ROS 2 parameter files are read: a key
    given twice is an error)."""
    from coop_model.parameters import load_yaml
    import yaml
    path = Path(path)
    source = f"study file {path}"
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise StudyFileError(f"{source}: cannot read it ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise StudyFileError(f"{source}: not valid YAML (not UTF-8 text)") from None
    try:
        document = load_yaml(text)
    except yaml.YAMLError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise StudyFileError(f"{source}: not valid YAML ({first})") from None
    if document is None:
        raise StudyFileError(f"{source}: the file is empty: give the uncertain quantities "
                             f"(model, sensors, actuation; the shipped study.yaml is an example)")
    return parse_study(document, source, links)


# -- one case -----------------------------------------------------------------------------

@dataclass(frozen=True)
class CaseInputs:
    """What one case sets: ``plant`` and ``belief`` (flattened ``/**`` parameters
    over the base file's: the plant always with its ``object.radius``), ``sensors``
    and ``actuation`` ({quantity: value or list of values}, every quantity of the
    section)."""

    plant: dict[str, Any]
    belief: dict[str, Any]
    sensors: dict[str, Any]
    actuation: dict[str, Any]


def _values(dist: Distribution | str, base: Any, drawn: Mapping[int | None, float],
            size: int | None) -> Any:
    """A quantity's value: ``base`` (str side), or the fixed value / the draws (per
    component or shared), times ``base`` when relative."""
    if isinstance(dist, str):
        return base
    if size is None:
        value = dist["value"] if not dist.sampled else drawn[None]
        return value * base if dist.relative else value
    if not dist.sampled:
        values = [dist["value"]] * size
    elif dist.shared:
        values = [drawn[None]] * size
    else:
        values = [drawn[i] for i in range(size)]
    if dist.relative:
        values = [v * b for v, b in zip(values, base)]
    return [float(v) for v in values]


def point_values(spec: StudySpec, inputs: CaseInputs) -> dict[str, float | int]:
    """The case's value of every dimension ({column: value}): what the plant, the
    belief, the sensors and the actuation got (a relative draw times its base)."""
    out: dict[str, float | int] = {}
    for dim in spec.dimensions():
        section = {"plant": inputs.plant, "belief": inputs.belief, "sensors": inputs.sensors,
                   "actuation": inputs.actuation}[dim.side]
        value = section[dim.quantity]
        if isinstance(value, list):
            value = value[0 if dim.component is None else dim.component]
        out[dim.column] = value if dim.distribution.integer else float(value)
    return out


def resolve_case(spec: StudySpec, point: Mapping[str, float], shared_base: Mapping[str, Any],
                 plant_radius: float) -> CaseInputs:
    """The :class:`CaseInputs` of one design point ({dimension column: value}) over the
    base file's shared parameters (``shared_base``) and the plant's base radius."""
    table = quantities(spec.links)
    draws: dict[tuple[str, str], dict[int | None, float]] = {}
    for dim in spec.dimensions():
        draws.setdefault((dim.side, dim.quantity), {})[dim.component] = float(point[dim.column])

    def size(quantity: Quantity) -> int | None:
        return len(quantity.components) or None

    plant: dict[str, Any] = {"object.radius": float(plant_radius)}
    belief: dict[str, Any] = {}
    for entry in spec.model:
        quantity = table[entry.name]
        base_belief = shared_base[entry.name]
        base_plant = plant_radius if entry.name == "object.radius" else base_belief
        plant[entry.name] = _values(entry.plant, base_plant, draws.get((PLANT, entry.name), {}),
                                    size(quantity))
        belief[entry.name] = plant[entry.name] if entry.belief == PLANT else _values(
            entry.belief, base_belief, draws.get(("belief", entry.name), {}), size(quantity))
    sections: dict[str, dict[str, Any]] = {}
    for section in ("sensors", "actuation"):
        given = dict(getattr(spec, section))
        out: dict[str, Any] = {}
        for name, quantity in table.items():
            if quantity.section != section:
                continue
            dist = given.get(name, Distribution("fixed", (("value", quantity.default),),
                                                integer=quantity.integer))
            value = _values(dist, None, draws.get((section, name), {}), size(quantity))
            out[name] = int(round(value)) if quantity.integer else value
        sections[section] = out
    return CaseInputs(plant, belief, sections["sensors"], sections["actuation"])
