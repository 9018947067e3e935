"""What a robustness study (``coop_study``) puts between the true state and the
controller, and between the controller and the joints: sensor errors, a control delay
and joint friction.  They plug into the closed loop of :mod:`coop_bringup.closed_loop`
(its ``sensors`` and ``command_delay``) and into the simulator core
(:class:`~coop_sim.simulator.ClosedChainSimulator`), so a study runs the same
controller, actuation and simulator cores as the graph and the sweeps.

- **Sensors** (:class:`SensorModel`).  At sample k the controller measures
  q_k + b_q + n_q,k, qd_k + b_qd + n_qd,k and, at each wrist, lambda_j,k + b_j + n_j,k:
  constant offsets b (one per joint, per wrist force axis and per wrist moment) and
  white Gaussian noise n of the given standard deviations, independent across
  samples, joints and axes.  The noise of a case is drawn from its own seed, one
  stream per quantity (so switching one noise on leaves the others' draws as they
  were); every law of a case sees the same draws.  The run records the true state.
- **Control delay** d whole periods: the torque applied over period k is the answer
  to state max(0, k - d) (``run_closed_loop(command_delay=d)``).
- **Joint friction** (:class:`JointFriction`, :class:`StudySimulator`): the generalised
  joint force of the simulated arms is tau + tau_f(qd) with
  tau_f = -b qd - c tanh(qd / v_s) (viscous b, Coulomb c smoothed below the slip
  velocity v_s), evaluated at every RK4 stage
  (:func:`coop_sim.closed_chain.friction_rk4_step`) and in the
  wrist wrenches of each state.  The torque the simulator reports applied
  (``joint_states.effort``) stays the motor torque.  The power it takes out of the
  arms is tau_f . qd = -b |qd|^2 - c qd tanh(qd / v_s) <= 0.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np

from coop_sim.closed_chain import divergence, friction_rk4_step, friction_torque
from coop_sim.simulator import MAX_CONSTRAINT_VIOLATION, MAX_SPEED

from .sweep_point import _WatchedSimulator

__all__ = ["SensorModel", "SensorOffsets", "JointFriction", "StudySimulator", "noise_rng"]

#: the noise stream of each sensor quantity (part of the seed of its draws)
_STREAMS = {"encoder_noise": 1, "velocity_noise": 2, "ft_force_noise": 3, "ft_moment_noise": 4}


def noise_rng(seed: int, case: int, stream: int) -> np.random.Generator:
    """The generator of one case's noise stream (PCG64 from a SeedSequence: the same
    draws on every machine and in every process)."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(int(case), int(stream))))


def _array(values: Mapping[str, Any], name: str, shape: tuple[int, ...]) -> np.ndarray:
    """``values[name]`` (missing: 0) as an array of ``shape``: one value for all, or
    one per component in row-major order."""
    value = np.asarray(values.get(name, 0.0), dtype=float)
    if value.size == int(np.prod(shape)):
        return value.reshape(shape).copy()
    return np.broadcast_to(value, shape).copy()


@dataclass(frozen=True, eq=False)
class SensorModel:
    """Offsets and white-noise levels of the joint encoders and the wrist
    force/torque sensors (module docstring).  Offsets: ``encoder_bias`` [rad] and
    ``velocity_bias`` [rad/s] per joint, ``ft_force_bias`` (2, 2) [N] per wrist and
    world axis (x, y), ``ft_moment_bias`` (2,) [N m]; noise standard deviations:
    ``encoder_noise`` [rad], ``velocity_noise`` [rad/s], ``ft_force_noise`` [N],
    ``ft_moment_noise`` [N m]."""

    encoder_bias: np.ndarray
    encoder_noise: float
    velocity_bias: np.ndarray
    velocity_noise: float
    ft_force_bias: np.ndarray
    ft_force_noise: float
    ft_moment_bias: np.ndarray
    ft_moment_noise: float

    @classmethod
    def from_values(cls, values: Mapping[str, Any], n_joints: int) -> "SensorModel":
        """From {quantity: value or list} (a case's ``sensors``; missing: 0)."""
        return cls(_array(values, "encoder_bias", (n_joints,)),
                   float(values.get("encoder_noise", 0.0)),
                   _array(values, "velocity_bias", (n_joints,)),
                   float(values.get("velocity_noise", 0.0)),
                   _array(values, "ft_force_bias", (2, 2)),
                   float(values.get("ft_force_noise", 0.0)),
                   _array(values, "ft_moment_bias", (2,)),
                   float(values.get("ft_moment_noise", 0.0)))

    @property
    def ideal(self) -> bool:
        """No offset and no noise: the controller measures the true state."""
        return not any(np.any(a) for a in (self.encoder_bias, self.velocity_bias,
                                           self.ft_force_bias, self.ft_moment_bias)) and \
            not any((self.encoder_noise, self.velocity_noise, self.ft_force_noise,
                     self.ft_moment_noise))

    def offsets(self, samples: int, seed: int, case: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What is added at samples 0..samples-1: (q (samples, n), qd (samples, n),
        wrenches (samples, 2, 3)), offsets plus the case's noise draws."""
        n = self.encoder_bias.size

        def noise(name: str, std: float, shape: tuple[int, ...]) -> np.ndarray:
            if std == 0.0:
                return np.zeros(shape)
            return std * noise_rng(seed, case, _STREAMS[name]).standard_normal(shape)

        q = self.encoder_bias + noise("encoder_noise", self.encoder_noise, (samples, n))
        qd = self.velocity_bias + noise("velocity_noise", self.velocity_noise, (samples, n))
        wrench = np.zeros((samples, 2, 3))
        wrench[:, :, :2] = self.ft_force_bias + noise("ft_force_noise", self.ft_force_noise,
                                                      (samples, 2, 2))
        wrench[:, :, 2] = self.ft_moment_bias + noise("ft_moment_noise", self.ft_moment_noise,
                                                      (samples, 2))
        return q, qd, wrench

    def measurement(self, samples: int, seed: int, case: int) -> "SensorOffsets | None":
        """The ``sensors`` of :func:`~coop_bringup.closed_loop.run_closed_loop` for a
        run of ``samples`` samples (None when :attr:`ideal`)."""
        if self.ideal:
            return None
        return SensorOffsets(*self.offsets(samples, seed, case))


@dataclass(frozen=True, eq=False)
class SensorOffsets:
    """What the controller measures on top of the true state at each sample k:
    ``q[k]``, ``qd[k]`` (samples, n) and ``wrenches[k]`` (samples, 2, 3).  Called as
    the ``sensors`` of :func:`~coop_bringup.closed_loop.run_closed_loop`; the compiled
    loop (:mod:`coop_bringup.fused_loop`) reads the arrays."""

    q: np.ndarray
    qd: np.ndarray
    wrenches: np.ndarray

    def __call__(self, k: int, q: np.ndarray, qd: np.ndarray, wrenches: np.ndarray):
        return q + self.q[k], qd + self.qd[k], np.asarray(wrenches) + self.wrenches[k]


@dataclass(frozen=True, eq=False)
class JointFriction:
    """Viscous ``viscous`` [N m s/rad] and Coulomb ``coulomb`` [N m] friction per
    joint, the latter smoothed below ``slip_velocity`` [rad/s] (module docstring)."""

    viscous: np.ndarray
    coulomb: np.ndarray
    slip_velocity: float = 0.02

    @classmethod
    def from_values(cls, values: Mapping[str, Any], n_joints: int) -> "JointFriction":
        """From {quantity: value or list} (a case's ``actuation``; missing: none)."""
        return cls(_array(values, "viscous_friction", (n_joints,)),
                   _array(values, "coulomb_friction", (n_joints,)),
                   float(values.get("coulomb_slip_velocity", 0.02)))

    def __post_init__(self) -> None:
        if not (np.all(self.viscous >= 0.0) and np.all(self.coulomb >= 0.0)
                and np.all(np.isfinite(self.viscous)) and np.all(np.isfinite(self.coulomb))):
            raise ValueError(f"joint friction must be finite and >= 0, got viscous "
                             f"{self.viscous.tolist()}, Coulomb {self.coulomb.tolist()}")
        if not (np.isfinite(self.slip_velocity) and self.slip_velocity > 0.0):
            raise ValueError(f"the Coulomb slip velocity must be finite and > 0, got "
                             f"{self.slip_velocity!r}")

    @property
    def active(self) -> bool:
        return bool(np.any(self.viscous) or np.any(self.coulomb))

    def torque(self, qd: np.ndarray) -> np.ndarray:
        """tau_f at joint velocities qd."""
        return friction_torque(np.asarray(qd, dtype=float), self.viscous, self.coulomb,
                               float(self.slip_velocity))


class StudySimulator(_WatchedSimulator):
    """The simulator core with joint friction (``friction``; None: none), counting
    the steps commanded beyond its ``effort_limit`` as the sweeps do."""

    friction: JointFriction | None = None

    def _integrate(self, tau: np.ndarray, dt: float) -> tuple[np.ndarray, int, int, float]:
        f = self.friction
        if f is None or not f.active:
            return super()._integrate(tau, dt)
        x = friction_rk4_step(self._arrays, self._x, tau, dt, f.viscous, f.coulomb,
                              float(f.slip_velocity))
        return (x, *divergence(self._arrays, x, MAX_SPEED, MAX_CONSTRAINT_VIOLATION))

    def _joint_torque(self) -> np.ndarray:
        f = self.friction
        if f is None or not f.active:
            return super()._joint_torque()
        n = self.model.n_joints
        nq = self._x.size // 2
        return super()._joint_torque() + f.torque(self._x[nq:nq + n])
