"""After a live change, assistance grows no faster than a set rate, whatever changed.

A researcher's new learning rate, stiffness rate, weights or oscillator gains can each make
a controller's torque jump. The supervisor's torque limit caps the size of a jump, not its
suddenness; this limiter, applied by the loop after the controller and before the
supervisor, caps how fast each joint's *torque envelope* (its peak magnitude over the last
step) and the *robot stiffness* may rise after the change:

    |τ_j(t)| ≤ E_j(t0) + g_τ (t − t0),      K_j(t) ≤ K_j(t0) + g_K (t − t0)

with ``t0`` the change's tick. A stiffness above its cap scales that joint's command down
by ``cap / K`` (the stiffness reported is the capped one: the screen shows what the joint
gets). Decreases are never delayed. The window closes once the caps exceed the
installation's torque and stiffness limits.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

Vector = NDArray[np.float64]


class GrowthLimiter:
    """Args:
    dt_s: the loop's period.
    window_ticks: ticks of torque history the envelope is taken over (a step).
    torque_growth_nm_per_s, stiffness_growth_nm_per_rad_s: the rates ``g_τ``, ``g_K``.
    torque_limit_nm, stiffness_limit_nm_per_rad: where the caps stop mattering.
    """

    def __init__(
        self,
        dt_s: float,
        window_ticks: int,
        torque_growth_nm_per_s: float,
        stiffness_growth_nm_per_rad_s: float,
        torque_limit_nm: float,
        stiffness_limit_nm_per_rad: float,
    ) -> None:
        self.dt_s = dt_s
        self.g_tau = torque_growth_nm_per_s
        self.g_k = stiffness_growth_nm_per_rad_s
        self.torque_limit_nm = torque_limit_nm
        self.stiffness_limit = stiffness_limit_nm_per_rad
        self._history = np.zeros((max(1, window_ticks), 3))
        self._i = 0
        self._t0: float | None = None
        self._e0 = np.zeros(3)
        self._k0 = np.zeros(3)

    @property
    def active(self) -> bool:
        return self._t0 is not None

    def observe(self, command_nm: Vector) -> None:
        """The torque sent this tick (after the supervisor)."""
        self._history[self._i] = np.abs(command_nm)
        self._i = (self._i + 1) % len(self._history)

    def changed(self, t_s: float, stiffness_nm_per_rad: Vector) -> None:
        """A live change took effect at ``t_s``: growth is limited from the values now."""
        if self._t0 is not None:  # a change inside a window: keep the tighter caps
            tau_cap, k_cap = self._caps(t_s)
            self._e0 = np.minimum(tau_cap, self._history.max(axis=0))
            self._k0 = np.minimum(k_cap, np.asarray(stiffness_nm_per_rad, dtype=float))
        else:
            self._e0 = self._history.max(axis=0)
            self._k0 = np.asarray(stiffness_nm_per_rad, dtype=float).copy()
        self._t0 = t_s

    def _caps(self, t_s: float) -> tuple[Vector, Vector]:
        assert self._t0 is not None
        elapsed = max(0.0, t_s - self._t0)
        return self._e0 + self.g_tau * elapsed, self._k0 + self.g_k * elapsed

    def limit(
        self, t_s: float, command_nm: Vector, stiffness_nm_per_rad: Vector
    ) -> tuple[Vector, Vector]:
        """``(command, stiffness)`` within the caps (unchanged outside a window)."""
        if self._t0 is None:
            return command_nm, stiffness_nm_per_rad
        tau_cap, k_cap = self._caps(t_s)
        if np.all(tau_cap >= self.torque_limit_nm) and np.all(k_cap >= self.stiffness_limit):
            self._t0 = None
            return command_nm, stiffness_nm_per_rad
        command = np.array(command_nm, dtype=float)
        stiffness = np.array(stiffness_nm_per_rad, dtype=float)
        for j in range(3):
            k = stiffness[j]
            if math.isfinite(k) and k > k_cap[j] and k > 0.0:
                command[j] *= k_cap[j] / k
                stiffness[j] = k_cap[j]
        np.clip(command, -tau_cap, tau_cap, out=command)
        return command, stiffness
