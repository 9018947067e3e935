"""Control laws of the cooperative two-arm system (paper section 3), without ROS.

A law is built once from a :class:`~coop_model.CooperativeModel` (the **nominal**
model, radius 0.1: what the controller believes) and validated
:class:`~coop_model.parameters.Gains`; it is then called every control period
(1 kHz, zero-order hold) with the measured joints and the joint reference::

    law = make_law("object_space", nominal_model, params.gains)
    out = law.compute(Measurement(q, qd), Reference(q_d, qd_d, qdd_d))
    out.torque              # (6,) joint torques to hold over the next period
    out.object_space_error  # r of (14), or None for laws without one

Both laws share the terms of docs/theory.md §7, computed from the nominal
model and measured joints only: gravity compensation
``tau_g = g(q) + J^T(q) W^+ g_o`` (each arm carries half the object weight),
damping ``-K_D qd`` and the feedforward ``K_D qd_d``.

Extending: subclass :class:`ControlLaw`, set ``name`` and ``gain_names`` (the
fields of ``Gains`` the law uses, validated by the base constructor), implement
:meth:`ControlLaw.compute`, and override :meth:`ControlLaw.reset` when the law has
internal state (e.g. an integrator).  Laws are looked up by name through
:func:`available_laws` / :func:`make_law`: the built-in ``joint_space``,
``object_space`` and ``object_space_force`` (:mod:`coop_control.force_law`, with an
internal-force loop on wrist force sensors), then third-party laws registered in
the entry-point group ``coop_control.laws`` (see :func:`_plugin_laws`), e.g. in a
plugin's pyproject.toml::

    [project.entry-points."coop_control.laws"]
    scaled_joint_space = "coop_law_example:ScaledJointSpaceLaw"

The entry-point name is the law's registry name and must equal the class's
``name``.  Entry points are scanned again at every :func:`available_laws` call, so a
plugin installed while a process runs is found by the next lookup.
"""
from __future__ import annotations

import importlib
import importlib.metadata
import warnings
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar, Mapping, Sequence

import numpy as np
from coop_model.choices import check_unique, did_you_mean
from coop_model.cooperative import CooperativeModel
from coop_model.kernels import half_object_weight, jacobian_gravity
from coop_model.parameters import Gains, ParameterError

from . import law_kernels

__all__ = [
    "Measurement",
    "Reference",
    "LawOutput",
    "ControlLaw",
    "JointSpaceLaw",
    "ObjectSpaceLaw",
    "UnknownLawError",
    "LawPluginWarning",
    "ENTRY_POINT_GROUP",
    "plugin_errors",
    "available_laws",
    "law_class",
    "check_law_names",
    "make_law",
    "validate_diagonal_gain",
]

#: Entry-point group through which third-party laws register (:func:`_plugin_laws`).
ENTRY_POINT_GROUP = "coop_control.laws"


@dataclass(frozen=True, eq=False)
class Measurement:
    """What the controller measures at one control instant: stacked joint positions
    q = [q_1; q_2] and velocities qd (6,), and optionally the tip wrenches lambda_j
    (2, 3) of a wrist force/torque sensor (world axes at the tips; unused by the
    laws of the paper, which need no force sensor)."""

    q: np.ndarray
    qd: np.ndarray
    tip_wrenches: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class Reference:
    """Joint reference at one control instant: q_d, qd_d and qdd_d (6,), from the
    inverse kinematics (docs/theory.md §5)."""

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray


@dataclass(frozen=True, eq=False)
class LawOutput:
    """Result of one evaluation: the joint torques (6,) and, for laws that have
    one, the object-space error r of (14) (3,: x, y, yaw)."""

    torque: np.ndarray
    object_space_error: np.ndarray | None = None


def _floats(value) -> np.ndarray:
    """``value`` as a contiguous float array (what the compiled kernels take)."""
    return np.ascontiguousarray(value, dtype=float)


def validate_diagonal_gain(name: str, value, size: int) -> np.ndarray:
    """The diagonal (``size``,) of a gain matrix given as a 1-D diagonal or as a
    ``size`` x ``size`` diagonal matrix.

    A wrong size, a non-diagonal matrix, or a non-finite or non-positive entry is a
    :class:`ParameterError` (a ValueError) naming the gain and the value.
    """
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f"gain '{name}' must be numbers, got {value!r}") from None
    if array.ndim == 2:
        if array.shape != (size, size):
            raise ParameterError(f"gain '{name}' must be a {size}x{size} diagonal matrix or "
                                 f"{size} diagonal values, got shape {array.shape}: "
                                 f"{array.tolist()}")
        off_diagonal = array - np.diag(np.diag(array))
        if np.any(off_diagonal != 0.0):
            raise ParameterError(f"gain '{name}' must be diagonal, got {array.tolist()}")
        array = np.diag(array).copy()
    elif array.ndim != 1 or array.size != size:
        raise ParameterError(f"gain '{name}' must have {size} diagonal values "
                             f"(or be a {size}x{size} diagonal matrix), got {array.tolist()}")
    if not np.all(np.isfinite(array)):
        raise ParameterError(f"gain '{name}' must be finite, got {array.tolist()}")
    if np.any(array <= 0.0):
        raise ParameterError(f"gain '{name}' must be positive, got {array.tolist()}")
    array.setflags(write=False)
    return array


class ControlLaw(ABC):
    """A joint-torque control law of the two-arm system.

    ``model`` is the model the controller believes (nominal radius); ``gains`` holds
    the diagonals of K_p, K_D (10) and K (15); ``control_period`` is the period it is
    called at.  Plug-in laws take the same three constructor arguments.  The constructor validates the gains
    named in ``gain_names`` (sizes: n_joints for ``kp``/``kd``, 3 for
    ``k_object``) and stores their diagonals as read-only attributes of the same
    names; constant matrices are built here once, not per call.
    """

    #: Registry name of the law (``control_law`` parameter value).
    name: ClassVar[str] = ""
    #: Fields of :class:`Gains` this law uses (validated by the constructor).
    gain_names: ClassVar[tuple[str, ...]] = ("kd",)
    #: True if :meth:`compute` needs ``Measurement.tip_wrenches`` (wrist sensors): the
    #: controller node then waits for the wrenches stamped like the joint state.
    uses_tip_wrenches: ClassVar[bool] = False

    def __init__(self, model: CooperativeModel, gains: Gains, control_period: float = 0.001) -> None:
        if not (np.isfinite(control_period) and control_period > 0.0):
            raise ParameterError(f"control_period must be positive and finite, got "
                                 f"{control_period!r}")
        self.model = model
        self.gains = gains
        #: The period the law is called at (zero-order hold), seconds.
        self.control_period = float(control_period)
        n = model.n_joints
        sizes = {"kp": n, "kd": n, "k_object": 3, "kf": 3, "ki": 3,
                 "force_integral_limit": 3}
        for gain in self.gain_names:
            if not hasattr(gains, gain):
                raise ParameterError(f"gain '{gain}' is missing from {gains!r}")
            setattr(self, gain, validate_diagonal_gain(gain, getattr(gains, gain),
                                                       sizes.get(gain, n)))
        self._arrays = model.kernel_arrays()
        #: W^+ g_o of (3): half the object weight reported to each arm (constant).
        self._wpinv_go = half_object_weight(self._arrays)

    def jacobian_gravity(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """J(q) of (8) and g(q) of (9) of the law's model, in one compiled call."""
        return jacobian_gravity(self._arrays, np.asarray(q, dtype=float))

    def common_terms(self, qd: np.ndarray, qd_d: np.ndarray, jac: np.ndarray,
                     grav: np.ndarray) -> np.ndarray:
        """-K_D qd + K_D qd_d + g(q) + J^T(q) W^+ g_o (docs/theory.md §7),
        given J(q) of (8) and g(q) of (9) already evaluated."""
        return law_kernels.common_terms(self.kd, _floats(qd), _floats(qd_d), jac, grav, self._wpinv_go)

    @abstractmethod
    def compute(self, measurement: Measurement, reference: Reference) -> LawOutput:
        """Torques to hold over the next control period."""

    def reset(self) -> None:
        """Forget any internal state (called on start and when the law is switched
        in).  The paper's laws are static: nothing to do."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(radius={self.model.radius})"


class JointSpaceLaw(ControlLaw):
    """Joint-space PD with gravity compensation, the paper's (10)::

        tau = K_p (q_d - q) - K_D qd + K_D qd_d + g(q) + J^T(q) W^+ g_o

    At equilibrium a kinematic mismatch leaves K_p (q_d - q_e) = J^T V h_i (13):
    steady internal forces.
    """

    name = "joint_space"
    gain_names = ("kp", "kd")

    def compute(self, measurement: Measurement, reference: Reference) -> LawOutput:
        return LawOutput(law_kernels.joint_space_torque(
            self._arrays, _floats(measurement.q), _floats(measurement.qd), _floats(reference.q),
            _floats(reference.qd), self.kp, self.kd, self._wpinv_go), None)


class ObjectSpaceLaw(ControlLaw):
    """Object-space law, the paper's (14)-(15).  The joint error is filtered into
    object space (14), ``r = W^+T J(q) (q_d - q)``, and::

        tau = J^T(q) W^+ K r - K_D qd + K_D qd_d + g(q) + J^T(q) W^+ g_o     (15)

    The stiffness term J^T W^+ K r lies in the range of J^T W^+: it never squeezes
    the object.  At equilibrium W^+ K r_e = V h_i (17); the two spaces are
    orthogonal, so r_e = 0 and h_i = 0.  ``object_space_error`` is r.
    """

    name = "object_space"
    gain_names = ("kd", "k_object")

    def object_space_error(self, jac: np.ndarray, q: np.ndarray, q_d) -> np.ndarray:
        """r = W^+T J(q) (q_d - q) of (14), given J(q) of (8)."""
        return law_kernels.object_space_error(jac, _floats(q), _floats(q_d))

    def stiffness_torque(self, jac: np.ndarray, r: np.ndarray) -> np.ndarray:
        """J^T(q) W^+ K r, the stiffness term of (15)."""
        return law_kernels.stiffness_torque(jac, self.k_object, _floats(r))

    def compute(self, measurement: Measurement, reference: Reference) -> LawOutput:
        torque, r = law_kernels.object_space_torque(                       # (14)-(15)
            self._arrays, _floats(measurement.q), _floats(measurement.qd), _floats(reference.q),
            _floats(reference.qd), self.kd, self.k_object, self._wpinv_go)
        return LawOutput(torque, r)


class UnknownLawError(ParameterError):
    """A control law name that is not registered."""


_BUILTIN_LAWS: dict[str, type[ControlLaw]] = {
    JointSpaceLaw.name: JointSpaceLaw,
    ObjectSpaceLaw.name: ObjectSpaceLaw,
}


class LawPluginWarning(UserWarning):
    """A control-law plugin that could not be loaded (it is skipped, the others load)."""


_plugin_problems: list[str] = []


def plugin_errors() -> list[str]:
    """The problems found by the last scan of the entry points (one message each:
    entry point, where it points, distribution, reason)."""
    return list(_plugin_problems)


def _builtin_laws() -> dict[str, type[ControlLaw]]:
    from .force_law import ObjectSpaceForceLaw   # imports this module: lazily
    laws = dict(_BUILTIN_LAWS)
    laws[ObjectSpaceForceLaw.name] = ObjectSpaceForceLaw
    return laws


def _plugin_laws() -> Mapping[str, type[ControlLaw]]:
    """Laws registered by other packages in the entry-point group
    ``coop_control.laws`` (name -> ControlLaw subclass), scanned afresh each call.

    Each entry point must load to a :class:`ControlLaw` subclass (not abstract)
    whose ``name`` equals the entry-point name.  A plugin that fails to import, is
    not such a class, reuses a built-in name or the name of an earlier plugin is
    skipped: the reason goes to :func:`plugin_errors` and is issued as a
    :class:`LawPluginWarning`; the other plugins still load.
    """
    importlib.invalidate_caches()          # see packages installed since the last scan
    builtin = _builtin_laws()
    found: dict[str, type[ControlLaw]] = {}
    problems: list[str] = []
    try:
        entry_points = importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)
    except Exception as exc:  # noqa: BLE001 - broken metadata must not stop the built-ins
        entry_points = ()
        problems.append(f"cannot scan entry-point group {ENTRY_POINT_GROUP!r}: {exc!r}")
    for ep in entry_points:
        dist = getattr(getattr(ep, "dist", None), "name", None) or "unknown distribution"
        where = f"control-law plugin {ep.name!r} ({ep.value}, from {dist})"
        if ep.name in builtin:
            problems.append(f"{where}: the name clashes with the built-in law {ep.name!r}; "
                            f"skipped")
            continue
        if ep.name in found:
            problems.append(f"{where}: the name is already registered by "
                            f"{found[ep.name].__module__}.{found[ep.name].__qualname__}; skipped")
            continue
        try:
            obj = ep.load()
        except Exception as exc:  # noqa: BLE001 - any import failure is the plugin's
            problems.append(f"{where}: cannot be loaded: {type(exc).__name__}: {exc}")
            continue
        if not (isinstance(obj, type) and issubclass(obj, ControlLaw)):
            problems.append(f"{where}: {obj!r} is not a subclass of "
                            f"coop_control.laws.ControlLaw; skipped")
            continue
        if getattr(obj, "__abstractmethods__", None):
            problems.append(f"{where}: {obj.__qualname__} is abstract (does not implement "
                            f"{', '.join(sorted(obj.__abstractmethods__))}); skipped")
            continue
        if obj.name != ep.name:
            problems.append(f"{where}: the class's name is {obj.name!r}, not the entry-point "
                            f"name; skipped")
            continue
        found[ep.name] = obj
    _plugin_problems[:] = problems
    for problem in problems:
        warnings.warn(problem, LawPluginWarning, stacklevel=3)
    return found


def available_laws() -> dict[str, type[ControlLaw]]:
    """Every known law, name -> class: the built-in ``joint_space``,
    ``object_space`` and ``object_space_force``, then the plugins (:func:`_plugin_laws`,
    re-scanned at every call)."""
    laws = _builtin_laws()
    for name, cls in _plugin_laws().items():
        laws.setdefault(name, cls)
    return laws


def law_class(name: object, where: str = "") -> type[ControlLaw]:
    """The class of the law registered as ``name``, plug-ins included; else an
    :class:`UnknownLawError` (a ParameterError) prefixed with ``where`` (the option or
    parameter that gave it), with the closest known name and every known one."""
    laws = available_laws()
    if isinstance(name, str) and name in laws:
        return laws[name]
    hint = did_you_mean(name, laws) if isinstance(name, str) else ""
    raise UnknownLawError(f"{where + ': ' if where else ''}unknown control law {name!r}{hint}; "
                          f"known laws: {', '.join(sorted(laws))} (a law of your own: install "
                          f"its package; README, 'Tutorial: add a law')")


def check_law_names(option: str, names: Sequence[str], error: type[Exception]) -> None:
    """``names`` (an option's list, ``--laws``) is not empty, each a known law
    (:func:`law_class`), none twice; else ``error`` with the reason."""
    if not names:
        raise error(f"{option}: no laws given; known laws: {', '.join(sorted(available_laws()))}")
    for name in names:
        try:
            law_class(name, option)
        except UnknownLawError as exc:
            raise error(str(exc)) from None
    check_unique(option, names, error)


def make_law(name: str, model: CooperativeModel, gains: Gains, **options) -> ControlLaw:
    """Build the law registered as ``name`` (:func:`law_class`: an unknown name is an
    :class:`UnknownLawError`).  ``options`` are passed on to the law's constructor (e.g.
    ``control_period=`` for ``object_space_force``)."""
    return law_class(name)(model, gains, **options)
