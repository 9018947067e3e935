"""Study benchmark (issue 15): the compiled closed loop per core beside MuJoCo's batch
rollout, and the Dask engine's speed-up with two workers.

- ``closed_loop_rtf_per_core_<law>``: simulated seconds per wall second of the 2 s
  case study through the compiled loop (``run_closed_loop`` on a simulator, law and
  reference built beforehand: what a study case runs per law), the median of ROUNDS
  rounds of REPEATS runs; ``closed_loop_rtf_per_core`` is the slowest law's.
  ``python_loop_rtf_per_core`` is the object-space law through the Python loop, in
  the same rounds.
- ``mujoco_rollout_rtf_per_core``: ``mujoco.rollout`` of the equivalent open-loop
  model (bench/physics.py's MJCF: the same arms and disk, welded, RK4, 1 ms) on one
  thread, NBATCH trajectories of 2 s driven by the joint torques the compiled loop
  applied; simulated seconds per wall second, same rounds.
  ``closed_loop_vs_mujoco_rollout`` is the ratio of the two.
- ``dask_speedup_2_workers``: the wall time of one study (DASK_CASES cases, the three
  laws, no plots) on a Dask LocalCluster of one single-threaded worker process over
  that on two: per round and worker count a fresh cluster (no other one up), warmed
  by a small study first; one worker first in even rounds, two in odd ones; the
  median of DASK_ROUNDS rounds' ratios; ``dask_walls_s`` holds every run's wall time.
  ``dask_peer_speedup_2_workers``: the same for the peer, in the same clusters and
  rounds and clusters, right after the study: DASK_CASES bare Dask tasks, each a
  case's computation without the study around it (every law's 2 s case study through
  the compiled loop, on the nominal reference planned and the law classes looked up
  once per worker, as the study does once per worker and belief);
  ``dask_speedup_vs_peer`` is the ratio of the two.
  ``study_rtf_2_workers``: that study's simulated seconds (every law of every case
  that ran) per wall second on the two workers, the whole study included (the
  belief's reference planned per case, the verdicts, the journal, the summary).
"""
from __future__ import annotations

import contextlib
import statistics
import sys
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np
from mujoco import rollout

from coop_bringup.closed_loop import plan_case_study, run_closed_loop
from coop_bringup.study import StudyOptions, run_study
from coop_control.laws import available_laws, make_law
from coop_model import CaseStudyParameters, CooperativeModel
from coop_sim.simulator import ClosedChainSimulator

import physics

LAWS = ("joint_space", "object_space", "object_space_force")
DURATION = 2.0
TRUE_RADIUS = 0.105
ROUNDS = 5
REPEATS = 3
NBATCH = 16
DASK_CASES = 128
DASK_ROUNDS = 6


def _loop(params, reference, law: str, fused: bool, make=make_law):
    dt = params.control_period
    n_steps = int(round(DURATION / dt))
    simulator = ClosedChainSimulator.assembled(
        CooperativeModel.from_parameters(params, radius=TRUE_RADIUS), params.initial_object_pose)
    controller = make(law, CooperativeModel.from_parameters(params), params.gains,
                      control_period=dt)
    start = time.perf_counter()
    run = run_closed_loop(simulator, [controller], [(0, 0)], reference, n_steps, dt, params.gains,
                          fused=fused)
    return time.perf_counter() - start, run


def _mujoco_rollout(model: CooperativeModel, effort: np.ndarray) -> float:
    """Wall seconds of NBATCH open-loop rollouts of ``effort`` (steps, 6) on one thread."""
    twin = physics.MujocoTwin(model)
    m, d = twin.m, twin.d
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, state, spec)
    control = np.zeros((NBATCH, effort.shape[0], m.nv))
    control[:, :, twin.arm_dofs] = effort
    initial = np.tile(state, (NBATCH, 1))
    kwargs = dict(control_spec=mujoco.mjtState.mjSTATE_QFRC_APPLIED)
    rollout.rollout(m, d, initial[:1], control[:1, :10], **kwargs)      # warm-up
    start = time.perf_counter()
    rollout.rollout(m, d, initial, control, **kwargs)
    return time.perf_counter() - start


def _bare_case(_index: int) -> float:
    """The Dask peer's task: a case's computation without the study around it: every
    law's 2 s case study through the compiled loop, on the nominal reference planned
    and the law classes looked up once per worker (as a study does once per worker
    and belief)."""
    from distributed import get_worker
    worker = get_worker()
    if not hasattr(worker, "bench_plan"):
        params = CaseStudyParameters.defaults()
        worker.bench_plan = (params, plan_case_study(params, DURATION), available_laws())
    params, reference, classes = worker.bench_plan

    def make(name, model, gains, control_period):
        return classes[name](model, gains, control_period=control_period)
    return float(sum(_loop(params, reference, law, True, make)[1].t[-1] for law in LAWS))


def _dask_walls(out: Path) -> dict[str, list[float]]:
    """Wall seconds of the same study, and of the peer (DASK_CASES tasks of
    :func:`_bare_case`), on one worker and on two, round by round: per round and
    worker count a fresh LocalCluster (only it up), warmed by a small study and a
    few peer tasks, then the study and the peer back to back; one worker first in
    even rounds, two in odd ones.  Also the study's simulated seconds."""
    import cloudpickle
    from distributed import Client, LocalCluster
    cloudpickle.register_pickle_by_value(sys.modules[__name__])   # bench/ is not on the workers' path
    walls: dict[str, list[float]] = {"study1": [], "study2": [], "peer1": [], "peer2": []}
    for round_ in range(DASK_ROUNDS):
        for workers in ((1, 2) if round_ % 2 == 0 else (2, 1)):
            with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                              dashboard_address=":0") as cluster, Client(cluster) as client:
                address = cluster.scheduler_address
                run_study(StudyOptions(cases=2 * workers, engine="dask", seed=99, scheduler=address),
                          out / f"warm{round_}-{workers}", plots=False, progress=False)
                client.gather(client.map(_bare_case, range(2 * workers), pure=False))
                start = time.perf_counter()
                result = run_study(StudyOptions(cases=DASK_CASES, engine="dask", scheduler=address),
                                   out / f"study{round_}-{workers}", plots=False, progress=False)
                walls[f"study{workers}"].append(time.perf_counter() - start)
                start = time.perf_counter()
                client.gather(client.map(_bare_case, range(DASK_CASES), pure=False))
                walls[f"peer{workers}"].append(time.perf_counter() - start)
    walls["simulated"] = [sum(row["simulated_s"] or 0.0 for row in result.rows)]
    return walls


def run() -> dict:
    params = CaseStudyParameters.defaults()
    reference = plan_case_study(params, DURATION)
    for law in LAWS:                                  # compile / load the kernels
        _loop(params, reference, law, True)
    _, run0 = _loop(params, reference, "object_space", True)
    true_model = CooperativeModel.from_parameters(params, radius=TRUE_RADIUS)
    effort = run0.effort[1:]
    rtf = {law: [] for law in LAWS}
    python_rtf, mujoco_rtf = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(ROUNDS):
            for law in LAWS:
                wall = statistics.median(_loop(params, reference, law, True)[0]
                                         for _ in range(REPEATS))
                rtf[law].append(DURATION / wall)
            python_rtf.append(DURATION / _loop(params, reference, "object_space", False)[0])
            mujoco_rtf.append(NBATCH * DURATION / _mujoco_rollout(true_model, effort))
        walls = _dask_walls(Path(tmp))
    figures = {f"closed_loop_rtf_per_core_{law}": round(statistics.median(v), 1)
               for law, v in rtf.items()}
    figures["closed_loop_rtf_per_core"] = min(figures[f"closed_loop_rtf_per_core_{law}"]
                                              for law in LAWS)
    figures["python_loop_rtf_per_core"] = round(statistics.median(python_rtf), 1)
    figures["mujoco_rollout_rtf_per_core"] = round(statistics.median(mujoco_rtf), 1)
    figures["closed_loop_vs_mujoco_rollout"] = round(
        figures["closed_loop_rtf_per_core"] / figures["mujoco_rollout_rtf_per_core"], 2)
    def speedup(name: str) -> float:
        return round(statistics.median(a / b for a, b in zip(walls[f"{name}1"], walls[f"{name}2"])), 2)
    figures["dask_study_s_1_worker"] = round(statistics.median(walls["study1"]), 2)
    figures["dask_study_s_2_workers"] = round(statistics.median(walls["study2"]), 2)
    figures["dask_speedup_2_workers"] = speedup("study")
    figures["dask_peer_speedup_2_workers"] = speedup("peer")
    figures["dask_speedup_vs_peer"] = round(figures["dask_speedup_2_workers"]
                                            / figures["dask_peer_speedup_2_workers"], 2)
    figures["dask_cases"] = DASK_CASES
    figures["dask_walls_s"] = {name: [round(w, 2) for w in walls[name]]
                               for name in ("study1", "study2", "peer1", "peer2")}
    figures["study_rtf_2_workers"] = round(walls["simulated"][0]
                                           / figures["dask_study_s_2_workers"], 1)
    return figures


if __name__ == "__main__":
    for key, value in run().items():
        print(f"{key} = {value}")
