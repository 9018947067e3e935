"""The verdict on one run: did it do what was asked, as its law behaves?

A run *passes* when it is complete (it simulated the requested duration), finite
(no NaN or inf in its states), did not diverge, answered every state (no missed
commands), never asked for more torque than the effort limit allows (no
saturation) and settled: its steady object error (the mean over the last 0.2 s,
case study section 5) lies within the tolerances.  The tolerances are loose
enough for the paper's joint-space run (a 3.8 mm object error and a 301 N squeeze
are how law (10) behaves with a wrong object model, not a failure) and tight
enough to flag a run whose object stopped centimetres off its goal.

The same function judges a run in memory (``case_study run``), from its bag
(``coop_bag analyze``) and in the sweeps: one place, one set of thresholds.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

__all__ = ["VerdictThresholds", "RunFacts", "Verdict", "judge", "FAILURES", "THRESHOLD_OPTIONS",
           "add_threshold_arguments", "thresholds_from_arguments"]

#: every reason a run can fail, in the order they are reported
FAILURES = ("diverged", "off-clock reference", "non-finite", "incomplete", "missed commands",
            "saturated", "unsettled")


@dataclass(frozen=True)
class VerdictThresholds:
    """Limits of a passing run (all inclusive).

    - ``position_tolerance`` [m]: largest steady object position error |(e_x, e_y)|
      (default 0.01 m; the joint-space law's is 4.0 mm in the case study).
    - ``orientation_tolerance`` [rad]: largest steady |e_phi| (default 0.02 rad).
    - ``max_missed_commands``: states the simulator stepped on its fallback (default 0).
    - ``max_saturation_steps``: steps with a command beyond the effort limit (default 0).
    - ``completion_tolerance`` [s]: how far short of the requested duration a run
      may end and still be complete (default half a millisecond: rounding).
    """

    position_tolerance: float = 0.01
    orientation_tolerance: float = 0.02
    max_missed_commands: int = 0
    max_saturation_steps: int = 0
    completion_tolerance: float = 5e-4

    def __post_init__(self) -> None:
        for name in ("position_tolerance", "orientation_tolerance", "completion_tolerance"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value) or value < 0.0:
                raise ValueError(f"--{name.replace('_', '-')} must be a finite number >= 0, "
                                 f"got {value!r}")
        for name in ("max_missed_commands", "max_saturation_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"--{name.replace('_', '-')} must be an integer >= 0, "
                                 f"got {value!r}")


#: the command-line option of each threshold (``--position-tolerance``, ...): field,
#: metavar, meaning; the runner and ``coop_bag analyze`` share them (the sweep judges with
#: the defaults)
THRESHOLD_OPTIONS: tuple[tuple[str, str, str], ...] = (
    ("position_tolerance", "M", "largest object position error |(e_x, e_y)| [m]"),
    ("orientation_tolerance", "RAD", "largest object yaw error |e_phi| [rad]"),
    ("max_missed_commands", "N", "states the simulator may step on its fallback"),
    ("max_saturation_steps", "N", "steps whose command may exceed the effort limit"),
)


def add_threshold_arguments(parser) -> None:
    """The threshold options on an argparse parser (defaults: :class:`VerdictThresholds`)."""
    import argparse

    def parser_of(integer: bool):
        def convert(text: str):
            try:
                value = int(text) if integer else float(text)
            except ValueError:
                value = None
            if value is None or value < 0 or not math.isfinite(value):
                kind = "an integer" if integer else "a finite number"
                raise argparse.ArgumentTypeError(f"must be {kind} >= 0, got {text!r}")
            return value
        return convert

    group = parser.add_argument_group("verdict (a run beyond these limits fails: exit 2)")
    defaults = VerdictThresholds()
    for name, metavar, meaning in THRESHOLD_OPTIONS:
        group.add_argument("--" + name.replace("_", "-"), metavar=metavar,
                           type=parser_of(name.startswith("max_")),
                           default=getattr(defaults, name),
                           help=f"{meaning}, >= 0 (default %(default)s)")


def thresholds_from_arguments(args) -> VerdictThresholds:
    """The thresholds parsed by :func:`add_threshold_arguments` (ValueError naming the
    option of a bad one)."""
    return VerdictThresholds(**{name: getattr(args, name) for name, _, _ in THRESHOLD_OPTIONS})


@dataclass(frozen=True)
class RunFacts:
    """What is known of a finished (or interrupted) run.

    ``steady_object_error`` is (e_x, e_y, e_phi) [m, m, rad], the steady-state mean;
    ``None`` when the run has no pose samples.  ``diverged`` is the simulator's own
    report (it refused a step).  ``finite`` is false when any recorded state or
    wrench holds NaN or inf.
    """

    requested_duration: float
    simulated_s: float
    steady_object_error: Sequence[float] | None
    missed_commands: int = 0
    saturation_steps: int = 0
    diverged: bool = False
    finite: bool = True
    #: the controller's report that its reference and the states are on different
    #: clocks (the reference then never applied: the run means nothing), or None
    reference_clock: str | None = None


@dataclass(frozen=True)
class Verdict:
    """``passed`` or not, and why: ``failures`` are names from :data:`FAILURES`,
    ``reasons`` one sentence each with the measured value and its limit."""

    passed: bool
    failures: tuple[str, ...] = ()
    reasons: tuple[str, ...] = field(default_factory=tuple)

    @property
    def status(self) -> str:
        """``"passed"`` or the failures joined by commas."""
        return "passed" if self.passed else ", ".join(self.failures)

    def summary(self) -> str:
        """One line: ``passed`` or ``FAILED (reason; reason)``."""
        return "passed" if self.passed else "FAILED (" + "; ".join(self.reasons) + ")"

    def as_dict(self) -> dict:
        """The verdict as metrics.json carries it."""
        return {"passed": self.passed, "status": self.status, "failures": list(self.failures),
                "reasons": list(self.reasons)}


def judge(facts: RunFacts, thresholds: VerdictThresholds = VerdictThresholds()) -> Verdict:
    """The verdict on ``facts`` under ``thresholds`` (module docstring)."""
    found: list[tuple[str, str]] = []
    if facts.diverged:
        found.append(("diverged", f"the integration diverged at t = {facts.simulated_s:.3f} s"))
    if facts.reference_clock:
        found.append(("off-clock reference", f"the controller followed no reference: "
                                             f"{facts.reference_clock}"))
    error = facts.steady_object_error
    finite_error = error is not None and all(math.isfinite(float(v)) for v in error)
    if not facts.finite or (error is not None and not finite_error):
        found.append(("non-finite", "the run holds non-finite states or wrenches"))
    short = facts.requested_duration - facts.simulated_s
    if short > thresholds.completion_tolerance:
        found.append(("incomplete", f"it ended at t = {facts.simulated_s:.3f} s of the "
                                    f"{facts.requested_duration:.3f} s asked"))
    if facts.missed_commands > thresholds.max_missed_commands:
        found.append(("missed commands", f"{facts.missed_commands} states were stepped on the "
                                         f"fallback (limit {thresholds.max_missed_commands})"))
    if facts.saturation_steps > thresholds.max_saturation_steps:
        found.append(("saturated", f"{facts.saturation_steps} steps asked for more than the "
                                   f"effort limit ({thresholds.max_saturation_steps} allowed)"))
    if error is None:
        found.append(("unsettled", "no object pose was recorded"))
    elif finite_error:
        position = math.hypot(float(error[0]), float(error[1]))
        yaw = abs(float(error[2]))
        if position > thresholds.position_tolerance or yaw > thresholds.orientation_tolerance:
            found.append(("unsettled", f"steady object error {1e3 * position:.2f} mm, "
                                       f"{1e3 * yaw:.2f} mrad (limits "
                                       f"{1e3 * thresholds.position_tolerance:.2f} mm, "
                                       f"{1e3 * thresholds.orientation_tolerance:.2f} mrad)"))
    found.sort(key=lambda item: FAILURES.index(item[0]))
    return Verdict(passed=not found, failures=tuple(f for f, _ in found),
                   reasons=tuple(r for _, r in found))
