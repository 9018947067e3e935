"""Physics benchmark (issue 2): our closed-chain simulator against MuJoCo.

Both simulators hold the same system (docs/theory.md §1, 4, 13): two planar
3R arms in the vertical x-y plane (gravity -y) tightly grasping the true disk
(radius 0.105).  In MuJoCo the disk is a planar body (slide x, slide y, hinge z)
welded to each tip at the true grasp frames (d_1 = (-r, 0), alpha_1 = 0;
d_2 = (+r, 0), alpha_2 = pi); RK4, 1 ms, no contacts, no joint damping, default
(soft) weld solver parameters.

Both are driven through "the case-study motion" by the same law computed from
each simulator's own state: joint PD + gravity compensation tracking the joint
targets of the true geometry (quintic object motion (0.5, 0.5, 0) -> (0.3, 0.3,
pi/4) in 0.5 s, 2 s run, targets from CooperativeModel.assemble).  Each 1 ms
step call is timed with perf_counter_ns (Python call overhead included for
both); figures are medians over the run's 2000 steps.  Constraint violations are
the worst over the run: ours from sim.constraint_violation(), MuJoCo's from the
distance and relative angle between the welded frames (tip vs grasp point).
"""
from __future__ import annotations

import time

import mujoco
import numpy as np

from coop_bringup.config import parameter_file as default_parameter_file
from coop_model import CaseStudyParameters, CooperativeModel, QuinticSegment
from coop_model.angles import wrap_angle
from coop_model.parameters import load_parameter_file

DT = 0.001
DURATION = 2.0
MOTION_TIME = 0.5
START_POSE = (0.5, 0.5, 0.0)
GOAL_POSE = (0.3, 0.3, np.pi / 4)
WARMUP_STEPS = 50


def load_model() -> tuple[CaseStudyParameters, CooperativeModel]:
    """Parameters and the true-radius model of the case study."""
    path = default_parameter_file()
    params = CaseStudyParameters.from_file(path, "coop_sim")
    radius = float(load_parameter_file(path, "coop_sim").get("true_radius", 0.105))
    return params, CooperativeModel.from_parameters(params, radius=radius)


# --------------------------------------------------------------------------- MJCF
#: Stiff weld solver parameters (timeconst at its 2 * timestep floor, impedance near 1):
#: the closest MuJoCo gets to a hard constraint without disabling its safety checks.
STIFF_WELD = ' solref="0.002 1" solimp="0.9999 0.9999 0.001 0.5 2"'


def build_mjcf(model: CooperativeModel, weld_attrs: str = "") -> str:
    """MJCF of the two arms welded to the planar disk, equivalent to ``model``;
    ``weld_attrs`` are extra attributes of both welds (default: MuJoCo's soft weld)."""

    def arm_xml(j: int) -> str:
        arm = model.arms[j]
        xml, close = "", ""
        pos = (float(arm.base[0]), float(arm.base[1]))
        for k in range(arm.dof):
            # Link inertia about its COM: I_k about the joint-parallel axis (z); the
            # out-of-plane principal moments never enter (planar motion), set equal.
            i_k = float(arm.inertia[k])
            xml += (f'<body name="arm{j + 1}_link{k + 1}" pos="{pos[0]!r} {pos[1]!r} 0">'
                    f'<joint name="arm{j + 1}_joint{k + 1}" type="hinge" axis="0 0 1"/>'
                    f'<inertial pos="{float(arm.com[k])!r} 0 0" mass="{float(arm.mass[k])!r}" '
                    f'diaginertia="{i_k!r} {i_k!r} {i_k!r}"/>')
            close += "</body>"
            pos = (float(arm.lengths[k]), 0.0)
        xml += f'<site name="tip{j + 1}" pos="{pos[0]!r} 0 0"/>'
        return xml + close

    grasp_sites = "".join(
        f'<site name="grasp{j + 1}" pos="{float(d[0])!r} {float(d[1])!r} 0" '
        f'euler="0 0 {float(a)!r}"/>'
        for j, (d, a) in enumerate(zip(model.grasp_points, model.grasp_angles)))
    i_o = float(model.object_inertia)
    return f"""
<mujoco model="coop_two_arms_disk">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{DT!r}" integrator="RK4" gravity="0 {-model.gravity!r} 0">
    <flag contact="disable"/>
  </option>
  <default><geom contype="0" conaffinity="0"/><joint damping="0" armature="0"/></default>
  <worldbody>
    {arm_xml(0)}
    {arm_xml(1)}
    <body name="object">
      <joint name="object_x" type="slide" axis="1 0 0"/>
      <joint name="object_y" type="slide" axis="0 1 0"/>
      <joint name="object_phi" type="hinge" axis="0 0 1"/>
      <inertial pos="0 0 0" mass="{float(model.object_mass)!r}" diaginertia="{i_o!r} {i_o!r} {i_o!r}"/>
      {grasp_sites}
    </body>
  </worldbody>
  <equality>
    <weld name="grasp1" site1="tip1" site2="grasp1"{weld_attrs}/>
    <weld name="grasp2" site1="tip2" site2="grasp2"{weld_attrs}/>
  </equality>
</mujoco>
"""


class MujocoTwin:
    """The MuJoCo model with the case study's state layout (q (6,), object pose (3,))."""

    def __init__(self, model: CooperativeModel, object_pose=START_POSE, weld_attrs: str = ""):
        self.m = mujoco.MjModel.from_xml_string(build_mjcf(model, weld_attrs))
        self.d = mujoco.MjData(self.m)
        self.arm_dofs = np.array([self.m.joint(f"arm{j}_joint{k}").dofadr[0]
                                  for j in (1, 2) for k in (1, 2, 3)])
        self.arm_qpos = np.array([self.m.joint(f"arm{j}_joint{k}").qposadr[0]
                                  for j in (1, 2) for k in (1, 2, 3)])
        self.obj_qpos = np.array([self.m.joint(n).qposadr[0]
                                  for n in ("object_x", "object_y", "object_phi")])
        self.tips = [self.m.site(f"tip{j}").id for j in (1, 2)]
        self.grasps = [self.m.site(f"grasp{j}").id for j in (1, 2)]
        self.d.qpos[self.arm_qpos] = model.assemble(np.asarray(object_pose, dtype=float))
        self.d.qpos[self.obj_qpos] = object_pose
        mujoco.mj_forward(self.m, self.d)

    @property
    def q(self) -> np.ndarray:
        return self.d.qpos[self.arm_qpos]

    @property
    def qd(self) -> np.ndarray:
        return self.d.qvel[self.arm_dofs]

    def set_torque(self, tau: np.ndarray) -> None:
        self.d.qfrc_applied[self.arm_dofs] = tau

    def constraint_violation(self) -> tuple[float, float]:
        """Worst (distance, angle) between the welded frames (needs fresh kinematics)."""
        pos = ang = 0.0
        for a, b in zip(self.tips, self.grasps):
            pos = max(pos, float(np.linalg.norm(self.d.site_xpos[a] - self.d.site_xpos[b])))
            ra = self.d.site_xmat[a].reshape(3, 3)
            rb = self.d.site_xmat[b].reshape(3, 3)
            rel = ra.T @ rb  # rotation angle from sin and cos (arccos alone floors at 1e-8)
            sin = 0.5 * np.linalg.norm([rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0],
                                        rel[1, 0] - rel[0, 1]])
            ang = max(ang, float(np.arctan2(sin, 0.5 * (np.trace(rel) - 1.0))))
        return pos, ang


def mujoco_model_check(model: CooperativeModel, twin: MujocoTwin) -> dict:
    """Gravity and mass-matrix mismatch on the arm joints at the initial assembly, at rest."""
    d, m = twin.d, twin.m
    d.qvel[:] = 0.0
    mujoco.mj_forward(m, d)
    q = twin.q.copy()
    gravity_err = float(np.max(np.abs(d.qfrc_bias[twin.arm_dofs] - model.arm_gravity(q))))
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, full)
    mass_arm = full[np.ix_(twin.arm_dofs, twin.arm_dofs)]
    ours = np.zeros((6, 6))
    q1, q2 = model.split(q)
    ours[:3, :3] = model.arms[0].mass_matrix(q1)
    ours[3:, 3:] = model.arms[1].mass_matrix(q2)
    mass_err = float(np.max(np.abs(mass_arm - ours)))
    obj_dofs = np.setdiff1d(np.arange(m.nv), twin.arm_dofs)
    obj_mass_err = float(np.max(np.abs(full[np.ix_(obj_dofs, obj_dofs)]
                                       - model.object_inertia_matrix)))
    obj_gravity_err = float(np.max(np.abs(d.qfrc_bias[obj_dofs] - model.object_gravity())))
    # The welds hold at the assembly: tips on the true grasp frames.
    pos, ang = twin.constraint_violation()
    return {"gravity": gravity_err, "mass": mass_err, "object_mass": obj_mass_err,
            "object_gravity": obj_gravity_err, "weld_pos": pos, "weld_ang": ang}


# ----------------------------------------------------------------- the motion
class Reference:
    """Joint targets of the true geometry along the case-study object motion."""

    def __init__(self, model: CooperativeModel, params: CaseStudyParameters):
        self.model = model
        self.kp = np.asarray(params.gains.kp, dtype=float)
        self.kd = np.asarray(params.gains.kd, dtype=float)
        segment = QuinticSegment(START_POSE, GOAL_POSE, MOTION_TIME)
        n = int(round(DURATION / DT))
        self.q_d = np.array([model.assemble(segment.sample(k * DT)[0]) for k in range(n + 1)])

    def torque(self, k: int, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """tau = Kp (q_d - q) - Kd qd + tau_g(q), held over step k."""
        err = self.q_d[k] - q
        err = wrap_angle(err)
        return self.kp * err - self.kd * qd + self.model.gravity_compensation(q)


def run_mujoco(model: CooperativeModel, ref: Reference, weld_attrs: str = "") -> dict:
    twin = MujocoTwin(model, weld_attrs=weld_attrs)
    m, d = twin.m, twin.d
    step = mujoco.mj_step
    for _ in range(WARMUP_STEPS):  # warm caches on a throwaway copy of the state
        step(m, d)
    twin = MujocoTwin(model, weld_attrs=weld_attrs)
    m, d = twin.m, twin.d
    n = ref.q_d.shape[0] - 1
    times = np.empty(n, dtype=np.int64)
    worst_pos = worst_ang = 0.0
    perf = time.perf_counter_ns
    for k in range(n):
        twin.set_torque(ref.torque(k, twin.q, twin.qd))
        t0 = perf()
        step(m, d)
        times[k] = perf() - t0
        # site poses in d are those of the state before the step's update: refresh them
        mujoco.mj_kinematics(m, d)
        pos, ang = twin.constraint_violation()
        worst_pos, worst_ang = max(worst_pos, pos), max(worst_ang, ang)
    final_obj = d.qpos[twin.obj_qpos].copy()
    return {"us": float(np.median(times)) / 1e3, "pos": worst_pos, "ang": worst_ang,
            "final_object_pose": final_obj}


def run_ours(model: CooperativeModel, ref: Reference) -> dict | None:
    try:
        from coop_sim.simulator import ClosedChainSimulator
    except ImportError:
        return None
    warm = ClosedChainSimulator.assembled(model, object_pose=START_POSE)
    for _ in range(WARMUP_STEPS):  # JIT compilation, caches
        s = warm.state
        warm.step(ref.torque(0, s.q, s.qd), DT)
    sim = ClosedChainSimulator.assembled(model, object_pose=START_POSE)
    n = ref.q_d.shape[0] - 1
    times = np.empty(n, dtype=np.int64)
    worst_pos = worst_ang = 0.0
    perf = time.perf_counter_ns
    for k in range(n):
        s = sim.state
        tau = ref.torque(k, s.q, s.qd)
        t0 = perf()
        sim.step(tau, DT)
        times[k] = perf() - t0
        pos, ang = sim.constraint_violation()
        worst_pos, worst_ang = max(worst_pos, pos), max(worst_ang, ang)
    return {"us": float(np.median(times)) / 1e3, "pos": worst_pos, "ang": worst_ang,
            "final_object_pose": np.asarray(sim.state.object_pose, dtype=float).copy()}


def _sig(x: float, digits: int = 3) -> float:
    return float(f"{x:.{digits}g}")


def run() -> dict:
    params, model = load_model()
    check = mujoco_model_check(model, MujocoTwin(model))
    assert check["gravity"] < 1e-9 and check["mass"] < 1e-9, check
    assert check["object_mass"] < 1e-12 and check["object_gravity"] < 1e-12, check
    assert check["weld_pos"] < 1e-12 and check["weld_ang"] < 1e-12, check
    ref = Reference(model, params)
    mj = run_mujoco(model, ref)
    ours = run_ours(model, ref)
    stiff = run_mujoco(model, ref, STIFF_WELD)
    figures = {
        "steps": int(ref.q_d.shape[0] - 1),
        "mujoco_us_per_step": round(mj["us"], 2),
        "mujoco_constraint_violation_m": _sig(mj["pos"]),
        "mujoco_constraint_violation_rad": _sig(mj["ang"]),
        "mujoco_stiff_weld_us_per_step": round(stiff["us"], 2),
        "mujoco_stiff_weld_constraint_violation_m": _sig(stiff["pos"]),
        "mujoco_stiff_weld_constraint_violation_rad": _sig(stiff["ang"]),
        "mujoco_model_gravity_mismatch": _sig(check["gravity"], 2),
        "mujoco_model_mass_matrix_mismatch": _sig(check["mass"], 2),
    }
    if ours is None:
        figures["us_per_step"] = None
        figures["ratio_vs_mujoco"] = None
    else:
        figures["us_per_step"] = round(ours["us"], 2)
        figures["ratio_vs_mujoco"] = round(ours["us"] / mj["us"], 2)
        figures["constraint_violation_m"] = _sig(ours["pos"])
        figures["constraint_violation_rad"] = _sig(ours["ang"])
        figures["final_object_pose_difference_m"] = _sig(float(np.max(np.abs(
            ours["final_object_pose"][:2] - mj["final_object_pose"][:2]))))
    return figures
