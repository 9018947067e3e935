"""The object-space law with an internal-force loop (issue 7, beyond the paper).

The paper's object-space law (15) never squeezes the object through its stiffness
term, but it cannot *command* a squeeze either, and what internal wrench remains
comes from the terms it does not control: the nominal gravity compensation
J^T W^+ g_o (with a wrong radius it leaves an internal moment of about
-0.0173 N m, see below), the damping -K_D qd during the motion and the slow mode
of the ill-conditioned arm.  With a wrist force/torque sensor
(:attr:`Measurement.tip_wrenches`) the law :class:`ObjectSpaceForceLaw` regulates
the internal wrench to a desired squeeze::

    tau = J^T W^+ K r - K_D qd + K_D qd_d + g(q) + J^T W^+ g_o         (15)
          + J_a^T V u,
    u   = h_i,d + K_F (h_i,d - h_i) + K_I * integral(h_i,d - h_i) dt

J_a is the reported Jacobian (8) taken about the estimated object centre x_a
(below) instead of each arm's nominal centre p_oj: J_a,j = T_a,j J_j with
T_a,j = [[1, 0, -(x_a - p_tip,j)_y], [0, 1, (x_a - p_tip,j)_x], [0, 0, 1]].  The same
centre is used to report the measured wrenches, so the measurement and the command
use one pair of dual maps (h_j = G_a,j^T lambda_j, tau_j = J_j^T G_a,j^-T h_j with
G_a,j = T_a,j^-1).  With the nominal radius equal to the true one J_a = J.

What is measured and regulated.  The sensors give lambda_j (world axes at the
tips).  They are reported to the object centre, h_j = G_j^T lambda_j, with the
centre estimated from the measured joints through the nominal model as the
absolute position x_a = (p_o1 + p_o2) / 2 of section 4.  For this symmetric grasp
(d_2 = -d_1) x_a is the midpoint of the two tips, which is the true centre whatever
the radius, so the reported wrenches and h_i = (h_1 - h_2) / 2 equal the
simulator's ground truth.  "Internal force" means the force components (fx, fy) of
h_i; the law regulates the **whole internal wrench** (fx, fy, mz), the moment to the
moment of the desired squeeze (zero by default), which removes the -0.0173 N m left
by the nominal gravity compensation (the nominal centre seen through arm j is
delta_j = -/+ 5 mm along the grasp axis off the true one, so half the object weight
carried by each arm at the nominal point makes the arms twist against each other by
|delta x (g_o / 2)| = 0.005 cos(pi/4) 4.905 N m).  The moment integrator costs
nothing at equilibrium (see below).

Desired squeeze ``gains.squeeze``: a 3-vector (fx, fy, mz) in the **object frame**
(its x axis is the grasp axis from grasp point 1 to grasp point 2), rotated to
world axes with the object orientation estimated from the joints; a scalar s in the
parameter file means (s, 0, 0): a normal force s along the grasp axis, positive
compressing the object.  h_i,x > 0 is compression: arm 1 (at d_1 = (-r, 0)) pushes
towards +x of the object, arm 2 towards -x.

Decoupling and equilibrium.  Because x_a is the true centre (symmetric grasp), the
commanded tip wrenches +/- G_a,j^-T u exert zero net wrench on the object: J_a^T V u
lies in the space of torques the grasp constraints absorb, does no work on any
motion the closed chain allows, and leaves the object motion that of the
object-space law (15).  It only changes the constraint forces: h_i -> h_i,d.  The
torque is held for one period while the chain moves; it is therefore mapped at the
predicted mid-period configuration q + qd dt / 2, which keeps it workless to second
order (mapped at q, the held internal torque perturbs the object pose by ~8 um on
the case study; at mid-period by ~0.2 um, and the steady-state object error differs
from the object-space law's by < 0.02 %, a few nanometres).  (Using the nominal J instead
would put a net moment 2 delta x u_f on the object for any internal force u_f off
the grasp axis and perturb the slow mode.)  At equilibrium therefore r_e = 0 as in
(17) and h_i = h_i,d.

Discrete stability (1 kHz, one-step delay).  Along the internal directions the
closed chain is algebraic: the torque J_a^T V u held over period k becomes the
constraint force measured at state k + 1, so h_i[k+1] = d[k+1] + a u[k] with a = 1
(for the ideal sensor) and d the internal wrench of the other terms.  With c = K_I dt the error of
each component obeys z^2 + (K_F - 1 + c) z - K_F = 0, stable (Jury) iff
0 <= K_F < 1, c > 0 and K_F + c / 2 < 1; the law rejects gains outside this region.
The defaults K_F = 0.2, K_I = 300 1/s (c = 0.3) give poles 0.76 and -0.26 (1 %
in about 17 ms) and keep the loop stable for a plant gain a < 2 / (2 K_F + c) =
2.9 (so a sensor scale error or a doubled gain scale stays stable); a ramp-like
disturbance (the slow mode of the object-space law) leaves an error of its rate
divided by K_I, about 2 mN on the case study.

Anti-windup: the integrator (a wrench, N, N, N m) is clamped component-wise to
+/- ``gains.force_integral_limit``.  Without a force measurement
(``tip_wrenches`` None or not finite) the integrator is frozen and the proportional
term dropped: the law applies h_i,d plus the held integral (feedforward only).
:meth:`reset` clears the integrator.
"""
from __future__ import annotations

import numpy as np
from coop_model.cooperative import CooperativeModel
from coop_model.parameters import Gains, ParameterError

from . import law_kernels
from .laws import LawOutput, Measurement, ObjectSpaceLaw, Reference, _floats

__all__ = ["ObjectSpaceForceLaw", "force_loop_poles", "DEFAULT_CONTROL_PERIOD"]

#: The case study's control period (1 kHz); pass ``control_period`` otherwise.
DEFAULT_CONTROL_PERIOD = 0.001


def force_loop_poles(kf: float, ki: float, control_period: float,
                     plant_gain: float = 1.0) -> np.ndarray:
    """Poles of one component of the internal-force loop with the one-step delay:
    roots of z^2 + (a K_F - 1 + a K_I dt) z - a K_F (module docstring)."""
    a = float(plant_gain)
    return np.roots([1.0, a * kf - 1.0 + a * ki * control_period, -a * kf])


def _squeeze_vector(value) -> np.ndarray:
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f"gain 'squeeze' must be numbers, got {value!r}") from None
    if array.ndim == 0:
        array = np.array([float(array), 0.0, 0.0])
    if array.shape != (3,):
        raise ParameterError(f"gain 'squeeze' must be a normal force (one number) or 3 values "
                             f"(fx, fy, mz in the object frame), got {array.tolist()}")
    if not np.all(np.isfinite(array)):
        raise ParameterError(f"gain 'squeeze' must be finite, got {array.tolist()}")
    array.setflags(write=False)
    return array


class ObjectSpaceForceLaw(ObjectSpaceLaw):
    """Object-space law (15) plus an internal-force PI loop on the measured wrist
    wrenches (module docstring).  ``object_space_error`` is r of (14).

    After each :meth:`compute`: ``internal_wrench`` (measured h_i, world axes at the
    centre; NaN without a measurement), ``desired_internal_wrench`` (h_i,d in world
    axes), ``integral`` (the integrator, a wrench) and ``force_measured``.
    """

    name = "object_space_force"
    uses_tip_wrenches = True
    gain_names = ("kd", "k_object", "kf", "ki", "force_integral_limit")

    def __init__(self, model: CooperativeModel, gains: Gains,
                 control_period: float = DEFAULT_CONTROL_PERIOD) -> None:
        super().__init__(model, gains, control_period)
        dt = self.control_period
        if not hasattr(gains, "squeeze"):
            raise ParameterError(f"gain 'squeeze' is missing from {gains!r}")
        self.squeeze = _squeeze_vector(gains.squeeze)
        margin = self.kf + 0.5 * self.ki * dt
        if np.any(self.kf >= 1.0) or np.any(margin >= 1.0):
            raise ParameterError(
                f"gains 'kf' {self.kf.tolist()} and 'ki' {self.ki.tolist()} make the internal-"
                f"force loop unstable at control period {dt} s with the one-step measurement "
                f"delay: need kf < 1 and kf + ki * control_period / 2 < 1 per component, got "
                f"{margin.tolist()}")
        self._ki_dt = self.ki * dt
        self.reset()

    def reset(self) -> None:
        """Clear the integrator (start, and when the law is switched in)."""
        self.integral = np.zeros(3)
        self.internal_wrench = np.full(3, np.nan)
        self.desired_internal_wrench = np.zeros(3)
        self.force_measured = False

    def estimate_object(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """(tips, centre, phi): the tip poses (2, 3), the object centre x_a (the mean of
        the centres seen through the two arms, section 4; the midpoint of the tips
        for this grasp) and the orientation, from the measured joints through the
        nominal model."""
        tips, x_a = law_kernels.estimate_object(self._arrays, _floats(q))
        return tips, x_a[:2].copy(), float(x_a[2])

    @staticmethod
    def measured_internal_wrench(tips: np.ndarray, centre: np.ndarray, tip_wrenches):
        """h_i = (h_1 - h_2) / 2 of the measured tip wrenches lambda_j (world axes at
        the tips) reported to ``centre`` (h_j = G_j^T lambda_j); None when
        ``tip_wrenches`` is missing, of the wrong shape or not finite."""
        lam = _measurement(tip_wrenches)
        if lam is None:
            return None
        return law_kernels.measured_internal_wrench(_floats(tips), _floats(centre), lam)

    def internal_torque(self, q: np.ndarray, tips: np.ndarray, centre: np.ndarray,
                        command: np.ndarray) -> np.ndarray:
        """J_a^T V u: the joint torques that make the tips exert the wrenches
        +/- G_a,j^-T u, i.e. +/- u reported to ``centre`` (module docstring)."""
        return law_kernels.internal_torque(self._arrays, _floats(q), _floats(tips),
                                           _floats(centre), _floats(command))

    def compute(self, measurement: Measurement, reference: Reference) -> LawOutput:
        lam = _measurement(measurement.tip_wrenches)
        torque, r, h_i, desired = law_kernels.object_space_force_torque(
            self._arrays, _floats(measurement.q), _floats(measurement.qd),
            np.zeros((2, 3)) if lam is None else lam, lam is not None, _floats(reference.q),
            _floats(reference.qd), self.kd, self.k_object, self.kf, self._ki_dt,
            self.force_integral_limit, self.squeeze, self.control_period, self._wpinv_go,
            self.integral)
        self.force_measured = bool(np.isfinite(h_i).all())
        self.internal_wrench = h_i
        self.desired_internal_wrench = desired
        return LawOutput(torque, r)


def _measurement(tip_wrenches) -> np.ndarray | None:
    """The wrist wrenches (2, 3) as floats, or None when missing, of the wrong shape
    or not finite (no measurement)."""
    if tip_wrenches is None:
        return None
    lam = np.ascontiguousarray(tip_wrenches, dtype=float)
    if lam.shape != (2, 3) or not np.all(np.isfinite(lam)):
        return None
    return lam
