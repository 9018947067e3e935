"""What reaches the joints, period by period, without ROS (docs/architecture.md §6): what
the simulator node (:mod:`coop_sim.sim_node`) and the ROS-free loop
(:mod:`coop_bringup.closed_loop`) both run.

:class:`Actuation` turns the command for the current state, or its absence, into
the torque applied over the next period:

- a command is taken (it ends a fallback); under an emergency stop the arms are
  braked instead, tau = tau_g,true(q) - B qd, and the command is not missed;
- no command is a missed one: the fallback
  (:class:`~coop_sim.command_gate.Fallback`) holds the last command for
  ``hold_timeout`` s of simulated time, then brakes (at once under an emergency stop);
- the torque is then clipped to ±``effort_limit`` per joint; a period with a clipped
  joint counts in ``saturation_steps``.

:class:`Plant` drives a :class:`~coop_sim.simulator.ClosedChainSimulator` with it
at the control period: state k at t_k = k period (integer nanoseconds), the end
once ``duration`` is simulated, and the end at a step that diverges
(:class:`~coop_sim.simulator.SimulationDiverged`: the state stays the last good one
and nothing more is integrated).
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from .command_gate import Fallback
from .simulator import ClosedChainSimulator, SimulationDiverged

__all__ = ["Actuation", "Plant"]


def _positive(name: str, value, size: int, unit: str, *, finite: bool) -> np.ndarray:
    """``value`` as ``size`` floats (a scalar is repeated), each > 0 (and finite if
    ``finite``), else ValueError naming it."""
    array = np.array(value, dtype=float)
    if array.ndim == 0:
        array = np.full(size, float(array))
    if array.shape != (size,) or not (array > 0.0).all() or (finite and not np.isfinite(array).all()):
        bound = "finite and > 0" if finite else "> 0 (inf: none)"
        raise ValueError(f"{name} must be {size} values {bound} {unit}, got {np.asarray(value).tolist()!r}")
    return array


def _settings(hold_timeout: float, brake_damping, effort_limit,
              joints: int) -> tuple[float, np.ndarray, np.ndarray]:
    """(hold_timeout, brake_damping, effort_limit) checked, else ValueError naming one."""
    if not (math.isfinite(hold_timeout) and hold_timeout >= 0.0):
        raise ValueError(f"hold_timeout must be finite and >= 0 s, got {hold_timeout!r}")
    return (float(hold_timeout), _positive("brake_damping", brake_damping, joints, "N m s/rad", finite=True),
            _positive("effort_limit", effort_limit, joints, "N m", finite=False))


class Actuation:
    """The torque applied for each period (module docstring); ``brake_damping``
    gives the number of joints."""

    def __init__(self, hold_timeout: float, brake_damping: np.ndarray,
                 effort_limit: float | np.ndarray = math.inf) -> None:
        hold, damping, self._effort_limit = _settings(hold_timeout, brake_damping, effort_limit,
                                                      np.size(brake_damping))
        self._fallback = Fallback(hold, damping)
        self.emergency_stop = False
        #: joints clipped in the last period
        self.saturated = np.zeros(damping.size, dtype=bool)
        self.saturation_steps = 0

    def configure(self, hold_timeout: float, brake_damping: np.ndarray,
                  effort_limit: float | np.ndarray) -> None:
        """New settings, from the next period on (all checked before any is taken)."""
        hold, damping, limit = _settings(hold_timeout, brake_damping, effort_limit, self.saturated.size)
        self._fallback.hold_timeout, self._fallback.brake_damping = hold, damping
        self._effort_limit = limit

    @property
    def missed(self) -> int:
        """Periods without a fresh command."""
        return self._fallback.missed

    @property
    def braking(self) -> bool:
        """Whether the last period braked."""
        return self._fallback.braking

    def apply(self, t: float, q: np.ndarray, qd: np.ndarray, command: np.ndarray | None,
              gravity: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        """The torque to hold from time t at state (q, qd) given the fresh ``command``
        (None: none came); ``gravity(q)``, the true gravity torque tau_g,true(q), is
        only evaluated to brake."""
        fallback = self._fallback
        if command is None:
            torque = fallback.torque(t, qd, lambda: gravity(q), force_brake=self.emergency_stop)
        else:
            fallback.accept(command, t)
            torque = fallback.brake(qd, gravity(q)) if self.emergency_stop else command
        limit = self._effort_limit
        self.saturated = np.abs(torque) > limit
        if self.saturated.any():
            self.saturation_steps += 1
        return np.clip(torque, -limit, limit)


class Plant:
    """A simulator stepped at ``period`` through an :class:`Actuation`, until
    ``duration`` (0: no end) or a divergence (module docstring)."""

    def __init__(self, simulator: ClosedChainSimulator, actuation: Actuation, period: float,
                 duration: float = 0.0) -> None:
        if not (math.isfinite(period) and period > 0.0):
            raise ValueError(f"period must be finite and > 0 s, got {period!r}")
        if not (math.isfinite(duration) and duration >= 0.0):
            raise ValueError(f"duration must be finite and >= 0 s (0: no end), got {duration!r}")
        self.simulator, self.actuation = simulator, actuation
        self.period, self.duration = float(period), float(duration)
        self._period_ns = int(round(period * 1e9))
        #: periods a run with a duration lasts (counted, so that float sums of the period
        #: never add a step: 15 s is 15000 steps of 1 ms, not 15001)
        self._end_steps = math.ceil(duration / period - 1e-9) if duration > 0.0 else 0
        #: periods stepped, and those with a fresh command
        self.steps = 0
        self.fresh_steps = 0
        self.finished = False
        #: why the run ended early (None: it did not)
        self.divergence: SimulationDiverged | None = None

    @property
    def stamp_ns(self) -> int:
        """Simulated time of the current state, k period in integer nanoseconds."""
        return self.steps * self._period_ns

    def advance(self, command: np.ndarray | None) -> bool:
        """Apply ``command`` (None: no fresh one) for one period and step: True with a
        new state; False once the run has ended, at ``duration`` before this call or
        by this step diverging (``divergence``; the state stays as it was)."""
        if self.finished:
            return False
        sim = self.simulator
        state = sim.state
        applied = self.actuation.apply(sim.t, state.q, state.qd, command, sim.model.gravity_compensation)
        try:
            sim.step(applied, self.period)
        except SimulationDiverged as exc:
            self.divergence, self.finished = exc, True
            return False
        self.steps += 1
        self.fresh_steps += command is not None
        if self._end_steps and self.steps >= self._end_steps:
            self.finished = True
        return True
