"""``case_study modes``: the closed loop of each law linearized at the goal
(:mod:`coop_bringup.modes`), its eigenvalues and slowest time constant per gain scale,
checked against the simulated decay of the internal force::

    case_study modes [--laws LAW ...] [--gain-scales 0.5 1 2] [--scaled-gains kp k_object kf ki]
                     [--true-radius R] [--params FILE ...] [--tolerance 0.2]
                     [--no-simulation] [--json OUT [--force]]

Every option is checked before anything is computed or written: a bad one is one
line and exit status 1.  Exit status 2 when a check ran and disagreed (the simulated
tau off the linearized one by more than ``--tolerance``) or a row failed (no
equilibrium, a diverged simulation); 0 otherwise (a law that refuses a gain scale, or
a loop unstable at one, is a row of the table, as in ``coop_sweep``).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from coop_model.choices import check_names, check_unique, name_list
from coop_model.signals import STOP_SIGNALS
from coop_model.parameters import ParameterError

from .runs import STOP

__all__ = ["add_modes_parser", "run_modes", "check_json_output"]

#: the largest --tolerance
_MAX_TOLERANCE = 10.0


def _json_path(text: str) -> Path:
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path (give a file name)")
    return Path(text)


def add_modes_parser(sub) -> argparse.ArgumentParser:
    """Add the ``modes`` sub-command to ``case_study``'s sub-parsers (no heavy import
    here: the defaults are resolved when the command runs)."""
    parser = sub.add_parser(
        "modes", help="the closed loop of each law linearized at the goal: eigenvalues and the "
                      "slowest time constant per gain scale, checked against the simulated decay",
        description="Linearize the closed loop of each law at its equilibrium at the goal (the "
                    "one-period map of the sampled loop: the law, then one RK4 step of the true "
                    "closed chain), print its eigenvalues and slowest time constant per gain "
                    "scale, and check it against the decay of the internal force in the "
                    "ROS-free case study.  Exit status: 0, 1 for a bad option (nothing computed "
                    "or written), 2 when a check disagreed or a row failed.")
    parser.add_argument("--laws", nargs="+", default=None,
                        help="laws to linearize (default: every available law: joint_space, "
                             "object_space, object_space_force and installed plug-ins)")
    parser.add_argument("--gain-scales", nargs="+", type=float, default=None,
                        help="gain scale factors, as coop_sweep's (default 0.5 1 2)")
    parser.add_argument("--scaled-gains", nargs="+", default=None,
                        help="the gains a scale multiplies, of kp, kd, k_object, kf, ki (default "
                             "kp k_object kf ki, as coop_sweep)")
    parser.add_argument("--true-radius", type=float,
                        help="radius of the simulated object [m] (default: coop_sim.true_radius)")
    parser.add_argument("--params", type=Path, action="append",
                        help="a ROS 2 parameter file over the shipped parameters (repeat to layer "
                             "several: later files win)")
    parser.add_argument("--tolerance", type=float, default=None,
                        help="largest relative difference of the simulated and linearized "
                             "slowest time constants that passes (default 0.2)")
    parser.add_argument("--no-simulation", action="store_true",
                        help="linearize only (no simulated decay, no check)")
    parser.add_argument("--json", type=_json_path, help="write every result into this new JSON file")
    parser.add_argument("--force", action="store_true",
                        help="replace the --json file of an earlier 'case_study modes' (only that)")
    return parser


def check_json_output(path: Path, force: bool) -> None:
    """``path`` may receive the JSON document: new, or (with ``force``) a document of
    an earlier ``case_study modes``, in a writable directory; never a link."""
    from coop_bag import outputs

    from .modes import DOCUMENT_KIND
    if path.is_symlink():
        raise ParameterError(f"--json {path} is a link: not following or replacing it")
    if path.is_dir():
        raise ParameterError(f"--json {path} is a directory: give a file name")
    if path.exists():
        if not force:
            raise ParameterError(f"--json {path} already exists: pass --force to replace it, or "
                                 f"choose another path")
        try:
            ours = json.loads(path.read_text(encoding="utf-8")).get("kind") == DOCUMENT_KIND
        except (OSError, ValueError, UnicodeDecodeError, AttributeError):
            ours = False
        if not ours:
            raise ParameterError(f"--json {path} exists and is not a result of 'case_study modes': "
                                 f"not replacing it, even with --force")
    outputs.check_writable_directory(path.parent, "--json directory")


class _Plan:
    """The validated options: what :func:`run_modes` computes."""

    def __init__(self, args: argparse.Namespace) -> None:
        from coop_control.laws import available_laws, check_law_names
        from coop_model.cooperative import CooperativeModel

        from .closed_loop import LOOP_PARAMETERS, CaseStudyTask
        from .modes import DEFAULT_GAIN_SCALES, DEFAULT_SCALED_GAINS, DEFAULT_TOLERANCE
        from .run_options import RunOptions
        from .sweep import MAX_GAIN_SCALE, SCALABLE_GAINS
        self.laws = (list(name_list("--laws", args.laws, ParameterError)) if args.laws is not None
                     else list(available_laws()))
        check_law_names("--laws", self.laws, ParameterError)
        self.gain_scales = [float(s) for s in (args.gain_scales or DEFAULT_GAIN_SCALES)]
        for scale in self.gain_scales:
            if not (math.isfinite(scale) and 0.0 < scale <= MAX_GAIN_SCALE):
                raise ParameterError(f"--gain-scales: {scale!r} is out of range: a gain scale must be "
                                     f"finite and in (0, {MAX_GAIN_SCALE:g}]")
        check_unique("--gain-scales", self.gain_scales, ParameterError)
        self.scaled_gains = list(name_list("--scaled-gains", args.scaled_gains, ParameterError)
                                 if args.scaled_gains is not None else DEFAULT_SCALED_GAINS)
        check_names("--scaled-gains", "gain", "gains", self.scaled_gains, SCALABLE_GAINS, ParameterError)
        tolerance = DEFAULT_TOLERANCE if args.tolerance is None else args.tolerance
        if not (math.isfinite(tolerance) and 0.0 < tolerance <= _MAX_TOLERANCE):
            raise ParameterError(f"--tolerance must lie in (0, {_MAX_TOLERANCE:g}], got {tolerance}")
        self.tolerance = float(tolerance)
        # the parameter files, the true radius and the task, checked as ``case_study run``
        # checks them (layered files, unknown keys refused, the task planned)
        options = RunOptions(self.laws[0], 2.0, args.true_radius, args.params, None, None, None)
        self.params = options.nominal
        self.files = [str(p) for p in options.user_files]
        ik = options.values["coop_ik"]
        self.task = CaseStudyTask(tuple(ik["goal_pose"]), ik["motion_duration"], ik["k_clik"])
        self.true_radius = float(args.true_radius if args.true_radius is not None
                                 else options.values["coop_sim"]["true_radius"])
        what = (f"--true-radius {self.true_radius:g}" if args.true_radius is not None
                else f"coop_sim.true_radius {self.true_radius:g}")
        plant = CooperativeModel.from_parameters(self.params, radius=self.true_radius)
        for label, pose in (("at the goal", self.task.goal_pose),
                            ("at the start", self.params.initial_object_pose)):
            try:
                plant.assemble(pose)
            except ValueError as exc:
                raise ParameterError(f"{what}: the arms cannot hold the true object {label}: {exc}") from None
        self.controller = {k: options.values["coop_controller"][k] for k in LOOP_PARAMETERS["coop_controller"]}
        self.sim = {k: options.values["coop_sim"][k] for k in LOOP_PARAMETERS["coop_sim"]}
        self.simulate = not args.no_simulation
        self.json: Path | None = args.json
        if self.json is not None:
            check_json_output(self.json, args.force)

    def inputs(self) -> dict[str, Any]:
        return {"laws": self.laws, "gain_scales": self.gain_scales, "scaled_gains": self.scaled_gains,
                "true_radius_m": self.true_radius, "nominal_radius_m": float(self.params.object.radius),
                "control_period_s": float(self.params.control_period),
                "goal_pose": list(self.task.goal_pose), "motion_duration_s": float(self.task.motion_duration),
                "params": self.files, "tolerance": self.tolerance, "simulated": self.simulate}


@contextmanager
def _interruptible() -> Iterator[None]:
    """SIGINT, SIGTERM and SIGHUP raise KeyboardInterrupt at once while the table is computed
    (nothing is half written: the JSON file is written whole at the end); one that came
    before (:data:`~coop_bringup.runs.STOP`), or that a compiled kernel swallowed (the
    row then failed with a SystemError), raises it at the end."""
    def interrupt(_signum: int, _frame: object) -> None:
        STOP.set()
        raise KeyboardInterrupt

    if STOP.is_set():
        raise KeyboardInterrupt
    previous = {signum: signal.signal(signum, interrupt) for signum in STOP_SIGNALS}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    if STOP.is_set():
        raise KeyboardInterrupt


def _write_json(path: Path, document: dict[str, Any]) -> None:
    text = json.dumps(document, indent=2, allow_nan=False) + "\n"
    staging = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        staging.write_text(text, encoding="utf-8")
        os.replace(staging, path)
    finally:
        if staging.exists():
            staging.unlink()


def _explanations(rows) -> list[str]:
    lines = []
    for row in rows:
        lin = row.linearization
        if lin is None or lin.quasi_static is None:
            continue
        qs = lin.quasi_static
        arm1, arm2 = (min(lin.conditioning[a]["reported_jacobian_singular_values"]) for a in ("arm1", "arm2"))
        lines.append(f"{lin.law} x{lin.gain_scale:g}: D_o u = tau K u gives tau = {qs['tau_s']:.3g} s "
                     f"(linearized {lin.slowest.tau:.3g} s); arm 1 carries "
                     f"{100 * qs['damping_share_per_arm'][0]:.0f} % of D_o along u; sigma_min(J^o) "
                     f"arm 1 {arm1:.4f}, arm 2 {arm2:.4f}; sin q_2 arm 1 "
                     f"{lin.conditioning['arm1']['sin_q2']:+.3f}")
    return lines


def run_modes(args: argparse.Namespace) -> int:
    """``case_study modes`` (module docstring)."""
    from .modes import analyse, document, format_eigenvalues, format_table
    plan = _Plan(args)
    tty = sys.stderr.isatty()
    started = time.perf_counter()

    def progress(row) -> None:
        if tty:
            print(f"case_study modes: {row.law} x{row.gain_scale:g}: {row.status} "
                  f"({time.perf_counter() - started:.1f} s)", file=sys.stderr)

    with _interruptible():
        rows = analyse(plan.laws, plan.gain_scales, params=plan.params, true_radius=plan.true_radius,
                       task=plan.task, scaled_gains=plan.scaled_gains, controller=plan.controller,
                       sim=plan.sim, tolerance=plan.tolerance, simulate=plan.simulate, progress=progress)
    print(f"Closed loop linearized at the goal (true radius {plan.true_radius:g} m, nominal "
          f"{plan.params.object.radius:g} m; one {1e3 * plan.params.control_period:g} ms period, "
          f"s = ln(z)/T; gains {' '.join(plan.scaled_gains)} scaled)\n")
    print(format_table(rows))
    lines = [format_eigenvalues(row.linearization) for row in rows if row.linearization is not None]
    if lines:
        print("\nEigenvalues s = ln(z)/T [1/s], slowest first:")
        print("\n".join(f"- {line}" for line in lines))
    explained = _explanations(rows)
    if explained:
        print("\nThe object-space slow mode without inertia (stiffness K on the object, joint damping "
              "seen by the object D_o = sum_j J_j^o^-T K_D J_j^o^-1):")
        print("\n".join(f"- {line}" for line in explained))
    if plan.json is not None:
        _write_json(plan.json, document(rows, plan.inputs()))
        print(f"\nwrote {plan.json}")
    bad = [row for row in rows if row.status in ("disagrees", "failed")]
    for row in bad:
        print(f"case_study modes: {row.law} x{row.gain_scale:g}: {row.status}: {row.message}", file=sys.stderr)
    return 2 if bad else 0
