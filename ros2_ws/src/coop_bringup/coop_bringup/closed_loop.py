"""The case study as one ROS-free closed loop: simulator core + CLIK reference +
control law at the control period with zero-order hold (case-study.md sections
3-5).  Tests, the bag analysis and parameter sweeps use the recorded run; the ROS
graph in lock-step mode must reproduce it, so the order of operations is fixed
and simple.  For k = 0, 1, ..., n (n = round(duration / dt)):

1. measure state k of the simulator (t_k = k dt, q_k, qd_k, object pose/twist) and
   its outputs at that state (tip wrenches lambda_j, internal wrench h_i: the
   constraint forces at state k under the torque held over the previous period,
   zero torque for k = 0; exactly what the simulator publishes with state k);
2. look up reference sample k of the joint trajectory (q_d, qd_d, qdd_d at t_k);
3. pick the active law (switches take effect at the first sample k with
   t_k >= switch time, up to 1e-9 dt; the law switched in is ``reset()`` first) and
   compute torque k from Measurement(q_k, qd_k, lambda_k) and the reference;
4. record sample k; unless k = n, hold torque k for dt and step the simulator.

So the run has n + 1 samples on [0, duration]; the last torque is recorded but
never applied.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Iterable, Sequence

import numpy as np
from coop_control.laws import ControlLaw, Measurement, Reference, make_law
from coop_ik.clik import ClikPlanner, JointTrajectory
from coop_model.cooperative import CooperativeModel
from coop_model import schema
from coop_model.parameters import CaseStudyParameters, Gains, ParameterError, load_parameter_file
from coop_sim.simulator import ClosedChainSimulator

__all__ = ["CaseStudyTask", "LawSwitch", "ClosedLoopRun", "plan_case_study",
           "run_case_study", "run_closed_loop", "run_series"]


@dataclass(frozen=True)
class CaseStudyTask:
    """The object motion of the case study (section 5) and the CLIK gain (section 4):
    a fifth-order straight motion to ``goal_pose`` over ``motion_duration`` s from
    t = 0, from the nominal initial configuration."""

    goal_pose: tuple[float, float, float] = (0.3, 0.3, float(np.pi / 4))
    motion_duration: float = 0.5
    k_clik: float = 500.0

    @classmethod
    def from_file(cls, path=None) -> "CaseStudyTask":
        """The ``coop_ik`` section of a parameter file over the schema's defaults (no
        file: the shipped task)."""
        values = schema.defaults("coop_ik")
        if path is not None:
            values.update(load_parameter_file(path, "coop_ik"))
        task = schema.validate("coop_ik", values)
        return cls(tuple(task["goal_pose"]), task["motion_duration"], task["k_clik"])


@dataclass(frozen=True)
class LawSwitch:
    """Switch to law ``law`` at time ``time`` (s)."""

    time: float
    law: str


@dataclass(frozen=True, eq=False)
class ClosedLoopRun:
    """A recorded closed-loop run, n + 1 samples at t_k = k dt (module docstring).

    Arrays over time: ``q``, ``qd`` (measured), ``q_d``, ``qd_d``, ``qdd_d``
    (reference), ``tau`` (torque k, held over [t_k, t_k + dt)), ``object_pose``,
    ``object_twist`` (simulated object), ``desired_object_pose`` (x_a,d of the
    CLIK), ``tip_wrenches`` (n+1, 2, 3) (lambda_j), ``internal_wrench`` (h_i),
    ``object_space_error`` (r of (14); NaN while the active law has none) and
    ``law_index`` into ``law_names``.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    q_d: np.ndarray
    qd_d: np.ndarray
    qdd_d: np.ndarray
    tau: np.ndarray
    object_pose: np.ndarray
    object_twist: np.ndarray
    desired_object_pose: np.ndarray
    tip_wrenches: np.ndarray
    internal_wrench: np.ndarray
    object_space_error: np.ndarray
    law_index: np.ndarray
    law_names: tuple[str, ...]
    dt: float
    true_radius: float
    nominal_radius: float
    gains: Gains = field(repr=False)

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def object_error(self) -> np.ndarray:
        """Object location error x_d - x (x, y, yaw wrapped), the paper's Figs. 2-3."""
        err = self.desired_object_pose - self.object_pose
        err[:, 2] = (err[:, 2] + np.pi) % (2.0 * np.pi) - np.pi
        return err

    @property
    def law(self) -> np.ndarray:
        """Name of the active law at each sample."""
        return np.asarray(self.law_names, dtype=object)[self.law_index]

    def window(self, t_start: float, t_end: float | None = None) -> np.ndarray:
        """Boolean mask of the samples with t_start <= t <= t_end (default: the end)."""
        eps = 1e-9 * self.dt
        end = self.t[-1] if t_end is None else t_end
        return (self.t >= t_start - eps) & (self.t <= end + eps)

    def steady_state(self, values: np.ndarray, span: float = 0.2) -> np.ndarray:
        """Mean of ``values`` (an array over time) over the last ``span`` seconds, the
        case study's "steady state" (section 5)."""
        return np.mean(np.asarray(values)[self.window(self.t[-1] - span)], axis=0)

    def until(self, t_end: float) -> "ClosedLoopRun":
        """The first part of the run, up to and including t_end (a shorter run of the
        same loop is exactly this prefix: the loop is causal)."""
        keep = self.window(0.0, t_end)
        arrays = {name: getattr(self, name)[keep] for name in _TIME_SERIES}
        return replace(self, **arrays)


_TIME_SERIES = ("t", "q", "qd", "q_d", "qd_d", "qdd_d", "tau", "object_pose", "object_twist",
                "desired_object_pose", "tip_wrenches", "internal_wrench",
                "object_space_error", "law_index")


def plan_case_study(params: CaseStudyParameters, duration: float,
                    task: CaseStudyTask | None = None) -> JointTrajectory:
    """The CLIK joint reference of the case study on the nominal model, from the
    nominal initial configuration and object pose, covering [0, duration] (the
    motion, then the goal held) at the control period."""
    task = task or CaseStudyTask()
    model = CooperativeModel.from_parameters(params)
    planner = ClikPlanner(model, params.control_period, task.k_clik)
    return planner.plan(params.initial_joint_positions, task.goal_pose, task.motion_duration,
                        t0=0.0, hold=max(0.0, duration - task.motion_duration),
                        start_pose=params.initial_object_pose)


def _normalise_switches(law_name: str, switch) -> list[tuple[float, str]]:
    if switch is None:
        items: list = []
    elif isinstance(switch, LawSwitch):
        items = [switch]
    elif (isinstance(switch, tuple) and len(switch) == 2 and isinstance(switch[1], str)):
        items = [switch]
    else:
        items = list(switch)
    out = [(0.0, law_name)]
    for item in items:
        time, name = (item.time, item.law) if isinstance(item, LawSwitch) else item
        time = float(time)
        if not np.isfinite(time) or time < 0.0:
            raise ParameterError(f"law switch time must be finite and non-negative, got {time!r}")
        out.append((time, str(name)))
    out.sort(key=lambda pair: pair[0])
    return out


def run_closed_loop(simulator: ClosedChainSimulator, laws: Sequence[ControlLaw],
                    schedule: Sequence[tuple[int, int]], trajectory: JointTrajectory,
                    n_steps: int, dt: float, gains: Gains) -> ClosedLoopRun:
    """The loop of the module docstring over an already built simulator, laws and
    reference.  ``schedule`` is a sorted list of (first sample index, index into
    ``laws``) starting at sample 0."""
    if len(trajectory) < n_steps + 1:
        raise ValueError(f"the reference has {len(trajectory)} samples, the run needs "
                         f"{n_steps + 1}")
    n = n_steps + 1
    rec = {name: np.empty((n, 6)) for name in ("q", "qd", "tau")}
    pose = np.empty((n, 3))
    twist = np.empty((n, 3))
    wrenches = np.empty((n, 2, 3))
    internal = np.empty((n, 3))
    error = np.full((n, 3), np.nan)
    law_index = np.empty(n, dtype=np.int64)
    ref_q, ref_qd, ref_qdd = trajectory.q, trajectory.qd, trajectory.qdd
    switch_at = {k: i for k, i in schedule}
    active = schedule[0][1]
    law = laws[active]
    law.reset()
    for k in range(n):
        if switch_at.get(k, active) != active:
            active = switch_at[k]
            law = laws[active]
            law.reset()
        state = simulator.state                                          # 1. measure
        outputs = simulator.outputs
        reference = Reference(ref_q[k], ref_qd[k], ref_qdd[k])            # 2. reference
        result = law.compute(Measurement(state.q, state.qd, outputs.tip_wrenches),
                             reference)                                  # 3. torque
        rec["q"][k] = state.q                                            # 4. record, step
        rec["qd"][k] = state.qd
        rec["tau"][k] = result.torque
        pose[k] = state.object_pose
        twist[k] = state.object_twist
        wrenches[k] = outputs.tip_wrenches
        internal[k] = outputs.internal_wrench
        if result.object_space_error is not None:
            error[k] = result.object_space_error
        law_index[k] = active
        if k < n_steps:
            simulator.step(result.torque, dt)
    nominal = laws[0].model.radius
    return ClosedLoopRun(
        t=dt * np.arange(n), q=rec["q"], qd=rec["qd"], q_d=np.array(ref_q[:n]),
        qd_d=np.array(ref_qd[:n]), qdd_d=np.array(ref_qdd[:n]), tau=rec["tau"],
        object_pose=pose, object_twist=twist,
        desired_object_pose=np.array(trajectory.object_pose[:n]), tip_wrenches=wrenches,
        internal_wrench=internal, object_space_error=error, law_index=law_index,
        law_names=tuple(type(l).name or type(l).__name__ for l in laws), dt=dt,
        true_radius=simulator.model.radius, nominal_radius=nominal, gains=gains)


def run_case_study(params: CaseStudyParameters, law_name: str, true_radius: float = 0.105,
                   duration: float = 2.0, gains: Gains | None = None,
                   switch: LawSwitch | tuple[float, str] | Iterable | None = None, *,
                   task: CaseStudyTask | None = None,
                   trajectory: JointTrajectory | None = None) -> ClosedLoopRun:
    """Run the case study: the simulated system (object radius ``true_radius``)
    starts at rest with the object at the nominal initial pose and each arm on its
    true grasp point (section 5); the controller (law ``law_name``, nominal model,
    ``gains`` or the parameter file's) tracks the CLIK reference at the control
    period for ``duration`` seconds.

    ``switch``: a :class:`LawSwitch`, a (time, law name) pair, or a sequence of
    them; ``trajectory``: a precomputed :func:`plan_case_study` reference covering
    ``duration`` (to reuse it across runs).  Returns the recorded run.
    """
    dt = params.control_period
    if not (np.isfinite(duration) and duration > 0.0):
        raise ParameterError(f"duration must be positive and finite, got {duration!r}")
    n_steps = int(round(duration / dt))
    gains = params.gains if gains is None else gains
    nominal = CooperativeModel.from_parameters(params)
    switches = _normalise_switches(law_name, switch)
    names: list[str] = []
    laws: list[ControlLaw] = []
    schedule: list[tuple[int, int]] = []
    for time, name in switches:
        if name not in names:
            names.append(name)
            laws.append(make_law(name, nominal, gains, control_period=dt))
        first = int(np.ceil(time / dt - 1e-9))
        if schedule and schedule[-1][0] == first:
            schedule[-1] = (first, names.index(name))
        else:
            schedule.append((first, names.index(name)))
    if trajectory is None:
        trajectory = plan_case_study(params, n_steps * dt, task)
    true_model = CooperativeModel.from_parameters(params, radius=true_radius)
    simulator = ClosedChainSimulator.assembled(true_model, params.initial_object_pose)
    return run_closed_loop(simulator, laws, schedule, trajectory, n_steps, dt, gains)


def run_series(run: ClosedLoopRun, law: str | None = None):
    """The run as the bag analysis's :class:`~coop_bag.series.RunSeries` (what a bag of
    the same run holds), so that ``coop_bag.analysis`` works on in-memory runs too."""
    from coop_bag.series import RunSeries
    from coop_model.cooperative import JOINT_NAMES
    return RunSeries(law=law or run.law_names[int(run.law_index[0])], reference_time=run.t,
                     reference_positions=run.q_d, pose_time=run.t, pose=run.object_pose,
                     arm2_time=run.t, arm2_force=run.tip_wrenches[:, 1, :2],
                     internal_time=run.t, internal_wrench=run.internal_wrench,
                     reference_velocities=run.qd_d, reference_accelerations=run.qdd_d,
                     source="in-memory closed loop", joint_names=JOINT_NAMES)
