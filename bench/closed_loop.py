"""Closed-loop benchmark (issue 3): the ROS-free case study, simulator core + CLIK
reference + control law at 1 kHz with zero-order hold (coop_bringup.closed_loop).

``realtime_factor`` is simulated seconds per wall second of the 2 s case study with
the object-space law (the reference planned once beforehand, so the figure is the
1 kHz loop alone), the median of a few runs after one warm-up run (numba caches
loaded).  Per-call medians of the law and the simulator step split the loop cost;
``ik_plan_s`` is the wall time of planning the 2 s reference (RK4 CLIK).  The
steady-state figures (mean over the last 0.2 s) are the paper's comparison.
"""
from __future__ import annotations

import statistics
import time

import numpy as np

from coop_bringup.closed_loop import plan_case_study, run_case_study
from coop_control.laws import Measurement, Reference, make_law
from coop_model import CaseStudyParameters, CooperativeModel
from coop_bringup.config import parameter_file as default_parameter_file
from coop_sim.simulator import ClosedChainSimulator

DURATION = 2.0
REPEATS = 3
TRUE_RADIUS = 0.105


def _per_call_us(fn, calls: int = 2000) -> float:
    samples = []
    for _ in range(calls):
        start = time.perf_counter_ns()
        fn()
        samples.append(time.perf_counter_ns() - start)
    return statistics.median(samples) / 1e3


def run() -> dict:
    params = CaseStudyParameters.from_file(default_parameter_file())
    plan_case_study(params, DURATION)  # warm-up (compiled kernels)
    start = time.perf_counter()
    reference = plan_case_study(params, DURATION)
    ik_plan_s = time.perf_counter() - start

    figures: dict = {"ik_plan_s": round(ik_plan_s, 3)}
    walls: dict[str, list[float]] = {}
    runs = {}
    for law in ("object_space", "joint_space"):
        run_case_study(params, law, TRUE_RADIUS, 0.05, trajectory=reference)  # warm-up
        walls[law] = []
        for _ in range(REPEATS):
            start = time.perf_counter()
            runs[law] = run_case_study(params, law, TRUE_RADIUS, DURATION, trajectory=reference)
            walls[law].append(time.perf_counter() - start)
    figures["realtime_factor"] = round(DURATION / statistics.median(walls["object_space"]), 2)
    figures["realtime_factor_joint_space"] = round(
        DURATION / statistics.median(walls["joint_space"]), 2)

    nominal = CooperativeModel.from_parameters(params)
    sim = ClosedChainSimulator.assembled(CooperativeModel.from_parameters(params, TRUE_RADIUS),
                                         params.initial_object_pose)
    state = sim.state
    measurement = Measurement(state.q, state.qd)
    ref = Reference(reference.q[0], reference.qd[0], reference.qdd[0])
    for law in ("object_space", "joint_space"):
        controller = make_law(law, nominal, params.gains)
        figures[f"law_{law}_us"] = round(_per_call_us(lambda: controller.compute(measurement, ref)), 1)
    tau = make_law("object_space", nominal, params.gains).compute(measurement, ref).torque
    figures["sim_step_us"] = round(_per_call_us(lambda: sim.step(tau, params.control_period)), 1)

    for law, run in runs.items():
        error = run.steady_state(run.object_error)
        figures[f"{law}_object_error_x_m"] = float(f"{error[0]:.4g}")
        figures[f"{law}_object_error_y_m"] = float(f"{error[1]:.4g}")
        figures[f"{law}_object_error_yaw_rad"] = float(f"{error[2]:.4g}")
        figures[f"{law}_internal_force_N"] = float(
            f"{np.linalg.norm(run.steady_state(run.internal_wrench[:, :2])):.4g}")
        figures[f"{law}_internal_moment_Nm"] = float(
            f"{run.steady_state(run.internal_wrench[:, 2]):.4g}")
        figures[f"{law}_arm2_tip_force_N"] = float(
            f"{np.linalg.norm(run.steady_state(run.tip_wrenches[:, 1, :2])):.4g}")
    figures["internal_force_ratio"] = round(figures["joint_space_internal_force_N"]
                                            / figures["object_space_internal_force_N"], 1)
    figures["arm2_tip_force_ratio"] = round(figures["joint_space_arm2_tip_force_N"]
                                            / figures["object_space_arm2_tip_force_N"], 1)
    return figures


if __name__ == "__main__":
    for key, value in run().items():
        print(f"{key} = {value}")
