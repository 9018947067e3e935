"""The case study as one ROS-free closed loop (theory.md §11): the simulator core
stepped through the actuation core (:mod:`coop_sim.actuation`), the CLIK reference,
and the controller core (:mod:`coop_control.controller_core`), at the control period
with zero-order hold.  The two cores are those the simulator and controller nodes
run, so the ROS graph in lock-step mode reproduces this loop exactly, soft start,
fallback, effort limit and emergency stop included (tests/test_graph_lockstep.py).
Tests, the bag analysis and parameter sweeps use the recorded run.  For
k = 0, 1, ..., n (n = round(duration / dt)):

1. measure state k of the simulator (t_k = k dt; q_k, qd_k, the object pose and
   twist, the torque held over the previous period, zero for k = 0) and its outputs
   at that state (tip wrenches lambda_j, internal wrench h_i: the constraint forces
   at state k under that torque); exactly what the simulator publishes with state k;
2. apply what is due at sample k, as the graph does between two callbacks: a law
   switch (at the first sample with t_k >= its time, up to 1e-9 dt; the law
   switched in is ``reset()`` first), an emergency stop or its release (likewise);
3. the controller core answers state k with torque k: the law at state k and
   reference sample k, soft-started if it is not in control and far off; or it
   refuses the state (no torque);
4. record sample k; unless k = n, the actuation core makes torque k (none: the
   fallback) the applied torque (braked under an emergency stop, clipped to the
   effort limit), held for dt while the simulator steps.

So the run has n + 1 samples on [0, duration]; the last torque is recorded but
never applied.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np
from coop_control.controller_core import ControllerCore, JointReference
from coop_control.laws import ControlLaw, make_law
from coop_control.soft_start import SoftStart
from coop_ik.clik import ClikPlanner, JointTrajectory
from coop_model.cooperative import CooperativeModel
from coop_model import schema
from coop_model.angles import wrap_angle
from coop_model.parameters import CaseStudyParameters, Gains, ParameterError, load_parameter_file
from coop_sim.actuation import Actuation, Plant
from coop_sim.simulator import ClosedChainSimulator

__all__ = ["CaseStudyTask", "LawSwitch", "ClosedLoopRun", "LOOP_PARAMETERS", "plan_case_study",
           "run_case_study", "run_closed_loop", "run_series"]

#: The node parameters the loop models (the others concern messages, wall time or the
#: graph); :func:`run_case_study` takes them as its ``controller`` and ``sim``.
LOOP_PARAMETERS = {"coop_controller": ("soft_start_time", "soft_start_threshold"),
                   "coop_sim": ("hold_timeout", "brake_damping", "effort_limit")}


@dataclass(frozen=True)
class CaseStudyTask:
    """The object motion of the case study (section 5) and the CLIK gain (section 4):
    a fifth-order straight motion to ``goal_pose`` over ``motion_duration`` s from
    t = 0, from the nominal initial configuration."""

    goal_pose: tuple[float, float, float]
    motion_duration: float
    k_clik: float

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
    (reference), ``tau`` (torque k, the controller's answer to state k; NaN where it
    refused the state), ``effort`` (the torque held over the period before sample
    k, zero at k = 0: ``joint_states.effort``, tau clipped, braked or the
    fallback's), ``object_pose``,
    ``object_twist`` (simulated object), ``desired_object_pose`` (x_a,d of the
    CLIK), ``tip_wrenches`` (n+1, 2, 3) (lambda_j), ``internal_wrench`` (h_i),
    ``object_space_error`` (r of (14); NaN while the active law has none) and
    ``law_index`` into ``law_names``.  ``path``: ``fused`` when the loop ran as the
    compiled kernel (:mod:`coop_bringup.fused_loop`), ``python`` when it ran in
    Python.  ``refused``: the states the controller refused (no torque: ``tau`` NaN),
    ``refusal`` why it refused the first of them ("" for none).
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    q_d: np.ndarray
    qd_d: np.ndarray
    qdd_d: np.ndarray
    tau: np.ndarray
    effort: np.ndarray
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
    path: str = "python"
    refused: int = 0
    refusal: str = ""

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def object_error(self) -> np.ndarray:
        """Object location error x_d - x (x, y, yaw wrapped), the paper's Figs. 2-3."""
        err = self.desired_object_pose - self.object_pose
        err[:, 2] = wrap_angle(err[:, 2])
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
        return replace(self, refused=int(np.isnan(arrays["tau"][:, 0]).sum()), **arrays)


_TIME_SERIES = ("t", "q", "qd", "q_d", "qd_d", "qdd_d", "tau", "effort", "object_pose", "object_twist",
                "desired_object_pose", "tip_wrenches", "internal_wrench",
                "object_space_error", "law_index")


def plan_case_study(params: CaseStudyParameters, duration: float,
                    task: CaseStudyTask | None = None) -> JointTrajectory:
    """The CLIK joint reference of the case study on the nominal model, from the
    nominal initial configuration and object pose, covering [0, duration] (the
    motion, then the goal held) at the control period."""
    task = task or CaseStudyTask.from_file()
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


def _first_sample(time: float, dt: float) -> int:
    """The first sample k with t_k >= time (up to 1e-9 dt)."""
    return int(np.ceil(time / dt - 1e-9))


def _node_parameters(section: str, given: Mapping[str, Any] | None, links: int) -> dict[str, Any]:
    """The parameters of ``section`` the loop models (:data:`LOOP_PARAMETERS`): ``given``
    over the schema's defaults, checked as the node checks them."""
    given = dict(given or {})
    modelled = LOOP_PARAMETERS[section]
    other = sorted(set(given) - set(modelled))
    if other:
        raise ParameterError(f"{section} parameter(s) {', '.join(other)} not modelled by the ROS-free "
                             f"loop (it takes {', '.join(modelled)})")
    defaults = schema.defaults(section)
    return schema.validate(section, {name: given.get(name, defaults[name]) for name in modelled},
                           complete=False, links=links)


def _actuation(values: Mapping[str, Any], effort_limit=math.inf) -> Actuation:
    return Actuation(values["hold_timeout"], np.array(values["brake_damping"]), effort_limit)


def run_closed_loop(simulator: ClosedChainSimulator, laws: Sequence[ControlLaw],
                    schedule: Sequence[tuple[int, int]], trajectory: JointTrajectory,
                    n_steps: int, dt: float, gains: Gains, *, soft_start: SoftStart | None = None,
                    actuation: Actuation | None = None,
                    emergency_stop: tuple[int, int] | None = None,
                    sensors: Callable[[int, np.ndarray, np.ndarray, np.ndarray],
                                      tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None,
                    command_delay: int = 0, fused: bool | None = None) -> ClosedLoopRun:
    """The loop of the module docstring over an already built simulator, laws and
    reference.  ``schedule`` is a sorted list of (first sample index, index into
    ``laws``) starting at sample 0.  ``soft_start``: None for none.  ``actuation``:
    None applies every torque as answered (no effort limit; for a refused state the
    fallback of the shipped ``hold_timeout`` and ``brake_damping``).
    ``emergency_stop``: (first sample on, first sample off again), or None.  A step
    that diverges raises its :class:`~coop_sim.simulator.SimulationDiverged` (the
    simulator stays at the last good state).

    ``sensors`` (None: exact measurements) is what the controller measures at sample
    k: ``sensors(k, q, qd, tip_wrenches) -> (q, qd, tip_wrenches)`` of the true state
    (the run records the true state; the robustness studies,
    :mod:`coop_bringup.study_sensors`).  ``command_delay`` d >= 0 whole periods: the
    torque applied over period k is the answer to state max(0, k - d) (before t = 0
    the controller held the initial state), as a transport delay between the
    controller and the joints.

    ``fused``: None runs the loop as one compiled kernel
    (:mod:`coop_bringup.fused_loop`) when it models everything asked, else in
    Python; False always in Python; True in the kernel or a ValueError saying why
    not.  The run's ``path`` says which ran; both give the same run to rounding."""
    if len(trajectory) < n_steps + 1:
        raise ValueError(f"the reference has {len(trajectory)} samples, the run needs "
                         f"{n_steps + 1}")
    if isinstance(command_delay, bool) or not isinstance(command_delay, (int, np.integer)) \
            or command_delay < 0:
        raise ValueError(f"command_delay must be a whole number of periods >= 0, got "
                         f"{command_delay!r}")
    n = n_steps + 1
    if actuation is None:
        actuation = _actuation(schema.defaults("coop_sim"))
    reference = JointReference(int(round(trajectory.t[0] * 1e9)), int(round(dt * 1e9)),
                               trajectory.q, trajectory.qd, trajectory.qdd)
    if fused is not False:
        from . import fused_loop          # it builds on this module
        why_not = fused_loop.fusable(simulator, laws, schedule, emergency_stop=emergency_stop,
                                     sensors=sensors, soft_start=soft_start)
        if why_not is not None and fused:
            raise ValueError(f"the loop cannot run compiled: {why_not}")
        if why_not is None:
            records = fused_loop.run_fused(simulator, laws[0], reference, n_steps, dt,
                                           soft_start=soft_start, actuation=actuation,
                                           sensors=sensors, command_delay=command_delay)
            return _run(records, simulator, laws, np.zeros(n, dtype=np.int64), trajectory, dt,
                        gains, "fused")
    in_flight: deque = deque()            # answers on their way to the joints
    refusal = ""                          # why the controller refused its first state
    plant = Plant(simulator, actuation, dt)
    active = schedule[0][1]
    controller = ControllerCore(laws[active], soft_start)
    controller.set_reference(reference)
    rec = {name: np.empty((n, simulator.model.n_joints)) for name in ("q", "qd", "tau", "effort")}
    pose = np.empty((n, 3))
    twist = np.empty((n, 3))
    wrenches = np.empty((n, 2, 3))
    internal = np.empty((n, 3))
    error = np.full((n, 3), np.nan)
    law_index = np.empty(n, dtype=np.int64)
    switch_at = dict(schedule)
    for k in range(n):
        state = simulator.state                                           # 1. measure
        outputs = simulator.outputs
        effort = simulator.torque
        if switch_at.get(k, active) != active:                            # 2. what is due
            active = switch_at[k]
            controller.set_law(laws[active])
        if emergency_stop is not None:
            plant.actuation.emergency_stop = emergency_stop[0] <= k < emergency_stop[1]
        q_m, qd_m, wrenches_m = (state.q, state.qd, outputs.tip_wrenches) if sensors is None \
            else sensors(k, state.q, state.qd, outputs.tip_wrenches)      # what is measured
        result = controller.update(plant.stamp_ns, q_m, qd_m, effort, wrenches_m)  # 3. torque
        if result is None and not refusal:
            refusal = controller.reason
        rec["q"][k] = state.q                                             # 4. record, step
        rec["qd"][k] = state.qd
        rec["tau"][k] = np.nan if result is None else result.torque
        rec["effort"][k] = effort
        pose[k] = state.object_pose
        twist[k] = state.object_twist
        wrenches[k] = outputs.tip_wrenches
        internal[k] = outputs.internal_wrench
        if result is not None and result.object_space_error is not None:
            error[k] = result.object_space_error
        law_index[k] = active
        command = None if result is None else result.torque
        if command_delay:
            in_flight.extend([command] * (command_delay + 1 if k == 0 else 1))
            command = in_flight.popleft()
        if k < n_steps and not plant.advance(command):
            raise plant.divergence
    records = dict(q=rec["q"], qd=rec["qd"], tau=rec["tau"], effort=rec["effort"], object_pose=pose,
                   object_twist=twist, tip_wrenches=wrenches, internal_wrench=internal,
                   object_space_error=error)
    return _run(records, simulator, laws, law_index, trajectory, dt, gains, "python", refusal)


def _run(records: dict[str, np.ndarray], simulator: ClosedChainSimulator,
         laws: Sequence[ControlLaw], law_index: np.ndarray, trajectory: JointTrajectory,
         dt: float, gains: Gains, path: str, refusal: str = "") -> ClosedLoopRun:
    """The recorded run of ``records`` (the loop's series)."""
    n = law_index.size
    if not refusal and np.isnan(records["tau"][:, 0]).any():   # the compiled loop's refusal
        k = int(np.argmax(np.isnan(records["tau"][:, 0])))
        law = laws[int(law_index[k])]
        refusal = (f"law {law.name} returns a torque that is not {law.model.n_joints} finite "
                   f"values at the state stamped {k * dt:.6f} s")
    return ClosedLoopRun(refused=int(np.isnan(records["tau"][:, 0]).sum()), refusal=refusal,
        t=dt * np.arange(n), q_d=np.array(trajectory.q[:n]), qd_d=np.array(trajectory.qd[:n]),
        qdd_d=np.array(trajectory.qdd[:n]), desired_object_pose=np.array(trajectory.object_pose[:n]),
        law_index=law_index, law_names=tuple(type(l).name or type(l).__name__ for l in laws),
        dt=dt, true_radius=simulator.model.radius, nominal_radius=laws[0].model.radius,
        gains=gains, path=path, **records)


def run_case_study(params: CaseStudyParameters, law_name: str, true_radius: float | None = None,
                   duration: float = 2.0, gains: Gains | None = None,
                   switch: LawSwitch | tuple[float, str] | Iterable | None = None, *,
                   task: CaseStudyTask | None = None,
                   trajectory: JointTrajectory | None = None,
                   controller: Mapping[str, Any] | None = None, sim: Mapping[str, Any] | None = None,
                   emergency_stop_at: tuple[float, float] | None = None) -> ClosedLoopRun:
    """Run the case study: the simulated system (object radius ``true_radius``, default
    the schema's ``coop_sim.true_radius``) starts at rest with the object at the nominal initial pose and each arm on its
    true grasp point (section 5); the controller (law ``law_name``, nominal model,
    ``gains`` or the parameter file's) tracks the CLIK reference at the control
    period for ``duration`` seconds.

    ``switch``: a :class:`LawSwitch`, a (time, law name) pair, or a sequence of
    them; ``trajectory``: a precomputed :func:`plan_case_study` reference covering
    ``duration`` (to reuse it across runs).  ``controller``, ``sim``: values of the
    ``coop_controller`` and ``coop_sim`` parameters of :data:`LOOP_PARAMETERS` (soft
    start; fallback and effort limit) over the schema's defaults, as the nodes take
    them; ``emergency_stop_at``: (on, off) times [s], as ``~/emergency_stop`` and
    ``~/release`` called then.  Returns the recorded run.
    """
    dt = params.control_period
    if not (np.isfinite(duration) and duration > 0.0):
        raise ParameterError(f"duration must be positive and finite, got {duration!r}")
    n_steps = int(round(duration / dt))
    links = params.arm.link_lengths.size
    own = _node_parameters("coop_controller", controller, links)
    sim_values = _node_parameters("coop_sim", sim, links)
    stop = None
    if emergency_stop_at is not None:
        on, off = (float(t) for t in emergency_stop_at)
        if not (math.isfinite(on) and math.isfinite(off) and 0.0 <= on < off):
            raise ParameterError(f"emergency_stop_at must be two finite times 0 <= on < off [s], "
                                 f"got {emergency_stop_at!r}")
        stop = (_first_sample(on, dt), _first_sample(off, dt))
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
        first = _first_sample(time, dt)
        if schedule and schedule[-1][0] == first:
            schedule[-1] = (first, names.index(name))
        else:
            schedule.append((first, names.index(name)))
    if trajectory is None:
        trajectory = plan_case_study(params, n_steps * dt, task)
    if true_radius is None:
        true_radius = schema.lookup("coop_sim", "true_radius").default
    true_model = CooperativeModel.from_parameters(params, radius=true_radius)
    simulator = ClosedChainSimulator.assembled(true_model, params.initial_object_pose)
    return run_closed_loop(simulator, laws, schedule, trajectory, n_steps, dt, gains,
                           soft_start=SoftStart(own["soft_start_time"], own["soft_start_threshold"]),
                           actuation=_actuation(sim_values, np.array(sim_values["effort_limit"])),
                           emergency_stop=stop)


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
