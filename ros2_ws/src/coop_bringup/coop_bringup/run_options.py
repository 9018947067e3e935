"""What ``case_study`` runs and how a run is judged: validated options (nothing is
started or written while they are checked) and the verdict of a finished run
(:mod:`coop_model.verdict`)."""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from coop_model import schema
from coop_model.parameters import (CaseStudyParameters, ParameterError, check_parameter_file,
                                   load_parameter_file)
from coop_model.verdict import RunFacts, Verdict, VerdictThresholds, judge

__all__ = ["NODES", "MODES", "REAL_TIME_LEAD", "REAL_TIME_LEAD_PER_PLAN_S", "RunOptions",
           "reference_sample", "reference_start_ns", "run_verdict"]

NODES = ("coop_sim", "coop_ik", "coop_controller")
#: how the graph runs: the simulator owns time, or steps on a 1 kHz wall-clock timer
MODES = ("lock_step", "real_time")
#: the law of a run that names none (no --law, no control_law in its files)
DEFAULT_LAW = "object_space"
#: real time: the IK's motion starts this long [s] after its plan is out (in this
#: process, one process per node: the IK's process is started once the others are up),
#: and the runner starts the simulator then, so that the motion starts with the run
REAL_TIME_LEAD = {False: 0.5, True: 1.0}
#: real time: and this much longer per second of the plan [s/s], since the controller
#: decodes the whole plan (one message, a point per period) before it takes control
REAL_TIME_LEAD_PER_PLAN_S = 0.05


def _finite(value: float, option: str, low: float, high: float, *, strict_low: bool = True) -> float:
    if not math.isfinite(value) or value < low or (strict_low and value == low) or value > high:
        bound = "(" if strict_low else "["
        raise ParameterError(f"{option} must lie in {bound}{low:g}, {high:g}], got {value}")
    return value


class RunOptions:
    """What to run: validated command-line options (nothing is started or written
    here; a bad option or parameter file is a ParameterError naming it).  ``law``
    None: the ``control_law`` of the last file that sets one, else :data:`DEFAULT_LAW`."""

    def __init__(self, law: str | None, duration: float, true_radius: float | None,
                 params: Path | Sequence[Path] | None,
                 switch_at: float | None, switch_to: str | None, record: Path | None,
                 thresholds: VerdictThresholds = VerdictThresholds(), mode: str = "lock_step",
                 processes: bool = False) -> None:
        from coop_control.laws import law_class
        from coop_ros.parameters import check_values
        for option, name in (("--law", law), ("--switch-to", switch_to)):
            if name is not None:
                law_class(name, option)
        _finite(duration, "--duration", 0.0, 1e6)
        if mode not in MODES:
            raise ParameterError(f"--mode must be one of {', '.join(MODES)}, got {mode!r}")
        if (switch_at is None) != (switch_to is None):
            raise ParameterError("--switch-at and --switch-to go together")
        if switch_at is not None:
            from coop_bag.analysis import STEADY_WINDOW
            if duration < 2 * STEADY_WINDOW:
                raise ParameterError(f"a switch needs --duration of at least {2 * STEADY_WINDOW:g} s "
                                     f"(a {STEADY_WINDOW:g} s steady window for each law)")
            _finite(switch_at, "--switch-at", STEADY_WINDOW, duration - STEADY_WINDOW, strict_low=False)
        if true_radius is not None:
            _finite(true_radius, "--true-radius", 0.0, 10.0)
        if params is None:
            self.user_files: list[Path] = []
        elif isinstance(params, (str, Path)):
            self.user_files = [Path(params)]
        else:
            self.user_files = [Path(p) for p in params]
        user: dict[str, dict[str, Any]] = {node: {} for node in NODES}
        for path in self.user_files:        # files layer in order, as on a node's command line
            check_parameter_file(path)     # unknown sections or keys: refused
            for node in NODES:
                values = load_parameter_file(path, node)
                check_values(node, values, f"parameter file {path}")
                if "control_law" in values:    # as the controller would refuse it
                    law_class(values["control_law"], f"parameter file {path}: control_law")
                user[node].update(values)
        law = law if law is not None else user["coop_controller"].get("control_law", DEFAULT_LAW)
        if switch_to == law:
            raise ParameterError(f"--switch-to {switch_to}: that law is already running")
        #: the user's file's values per node (empty without --params), and in force
        self.file_values = user
        #: the user's coop_foxglove section: the bridge of ``case_study run --foxglove``
        self.foxglove: dict[str, Any] = {}
        bridge = {p.name for p in schema.NODES["coop_foxglove"]}
        for path in self.user_files:
            values = {k: v for k, v in load_parameter_file(path, "coop_foxglove").items() if k in bridge}
            check_values("coop_foxglove", values, f"parameter file {path}")
            self.foxglove.update(values)
        self.values = {node: {**schema.defaults(node), **user[node]} for node in NODES}
        self.nominal = CaseStudyParameters.from_parameters(self.values["coop_controller"])
        if duration < self.nominal.control_period:
            raise ParameterError(f"--duration {duration} s is shorter than one control period "
                                 f"({self.nominal.control_period} s)")
        motion = self.values["coop_ik"]["motion_duration"]
        self._check_reference(duration)
        self.law, self.duration, self.switch_at, self.switch_to = law, duration, switch_at, switch_to
        self.record = Path(record) if record else None
        self.thresholds = thresholds
        #: lock_step or real_time (MODES); one process per node or all in this one
        self.mode, self.processes = mode, processes
        real_time = mode == "real_time"
        self.sim = {"duration": duration, "mode": mode,
                    **({"true_radius": true_radius} if true_radius else {}),
                    # real time: the runner starts the simulator once the controller holds
                    # the reference, when the motion starts; the simulator must not wait more
                    **({"wait_for_controller": False} if real_time else {})}
        # in real time every node is on the wall clock: the IK plans on it
        self.ik = {"motion_hold": max(0.0, duration - motion),
                   **({"use_sim_time": False} if real_time else {})}
        if real_time:
            self.ik["start_delay"] = (self.values["coop_ik"]["start_delay"] + REAL_TIME_LEAD[processes]
                                      + REAL_TIME_LEAD_PER_PLAN_S * duration)
        self.controller = {"control_law": law, "mode": mode}
        if real_time:         # the bridge's log times: wall-clock receive times
            self.foxglove.setdefault("sim_time", False)

    def _check_reference(self, duration: float) -> None:
        """Plan the IK's reference now (ROS-free, as the IK node will) and check it as the
        controller will: a task the graph cannot follow is an error before anything
        starts, not a controller that refuses its reference while the runner waits."""
        from coop_control.controller_core import JointReference
        from coop_ik.clik import IkError

        from .closed_loop import CaseStudyTask, plan_case_study
        ik = self.values["coop_ik"]
        task = CaseStudyTask(tuple(ik["goal_pose"]), ik["motion_duration"], ik["k_clik"])
        try:
            plan = plan_case_study(self.nominal, duration, task)
            JointReference(0, int(round(self.nominal.control_period * 1e9)), plan.q, plan.qd, plan.qdd)
        except (IkError, ValueError) as exc:
            raise ParameterError(f"the task of these parameters cannot run: {exc}") from None

    @property
    def switches(self) -> list[tuple[float, str]]:
        return [] if self.switch_at is None else [(self.switch_at, self.switch_to)]

    @property
    def label(self) -> str:
        """The run's name: the law, or ``law->other@T s`` for a switch."""
        if self.switch_at is None:
            return self.law
        return f"{self.law}->{self.switch_to}@{self.switch_at:.3f}s"

    def recorded_data(self) -> dict[str, str]:
        """What a bag of this run carries besides its law (``coop_bag analyze`` reads it)."""
        from coop_bag.metadata import DURATION_KEY, SWITCHES_KEY
        data = {DURATION_KEY: repr(self.duration)}
        if self.switches:
            data[SWITCHES_KEY] = json.dumps([[t, law] for t, law in self.switches])
        return data

    def node_values(self, node: str) -> dict[str, Any]:
        """Every parameter of ``node`` in force for this run (shipped defaults, the
        user's file, the runner's own settings)."""
        extra = {"coop_sim": self.sim, "coop_ik": self.ik, "coop_controller": self.controller}[node]
        return {**self.values[node], **extra}

    def parameters_yaml(self) -> str:
        """The run's resolved parameters as a parameter file (its bag carries them)."""
        from coop_bag.provenance import parameter_file_text
        shared = {p.name: self.values["coop_controller"][p.name] for p in schema.SHARED}
        return parameter_file_text({"/**": shared, **{
            node: {k: v for k, v in self.node_values(node).items() if k not in shared}
            for node in NODES}})

    def overrides(self, node: str, extra: dict[str, Any]) -> dict[str, Any]:
        """The user's parameter file section for ``node`` (if one was given) under ``extra``."""
        return {**self.file_values[node], **extra}


def _offsets_ns(msg: Any) -> list[int]:
    return [p.time_from_start.sec * 1_000_000_000 + p.time_from_start.nanosec for p in msg.points]


def reference_start_ns(msg: Any) -> int:
    """t0 of a ``joint_reference`` message: its first point's time [ns]."""
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec + _offsets_ns(msg)[0]


def reference_sample(msg: Any, stamp_ns: int) -> np.ndarray:
    """q_d of a ``joint_reference`` message for a state stamped ``stamp_ns``: the
    controller's rule (the sample round((t - t0) / dt), held outside the plan)."""
    offsets = _offsets_ns(msg)
    t0 = reference_start_ns(msg)
    dt = (offsets[1] - offsets[0]) if len(offsets) > 1 else 1
    k = min(max(int(round((stamp_ns - t0) / dt)), 0), len(offsets) - 1)
    return np.array(msg.points[k].positions, dtype=float)


def run_verdict(options: RunOptions, summary: dict[str, Any], reference: Any | None) -> Verdict:
    """Judge a finished run from the simulator's final report (``summary``, its final
    state's stamp ``stamp_ns``: simulated time in lock-step, the wall clock in real
    time) and the IK's reference: the object error is the final one, x_d(t_end) - x(t_end), x_d the
    nominal kinematics of the reference (as ``coop_bag analyze`` takes it, which
    judges a bag by the mean over its last 0.2 s instead)."""
    from coop_bag.analysis import desired_object_pose
    from coop_model.angles import wrap_angle
    from coop_model import CooperativeModel
    pose = summary.get("object_pose")
    error = None
    if pose is not None and reference is not None and reference.points:
        q_d = reference_sample(reference, summary["stamp_ns"])
        desired = desired_object_pose(q_d[None, :], CooperativeModel.from_parameters(options.nominal))[0]
        error = desired - np.asarray(pose, dtype=float)
        error[2] = wrap_angle(float(error[2]))
    finite = bool(np.all(np.isfinite(pose))) if pose is not None else True
    facts = RunFacts(requested_duration=options.duration, simulated_s=summary["simulated_s"],
                     steady_object_error=None if error is None else error.tolist(),
                     missed_commands=int(summary.get("missed_commands", 0)),
                     saturation_steps=int(summary.get("saturation_steps", 0)),
                     diverged=bool(summary.get("diverged", False)), finite=finite)
    return judge(facts, options.thresholds)
