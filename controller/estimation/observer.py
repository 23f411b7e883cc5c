"""The generalised-momentum disturbance observer of De Luca and Mattone (seed 002 §4.1).

    r = K_I ( p - int_0^t (tau_robot + C^T q' - G + r) dt - p(0) )                  (4.8)

is the integral of ``r' = K_I (tau_user - r)`` (4.7): the residual ``r`` follows the patient's
torque through a first-order lag of time constant ``1 / K_I``, per joint, without measuring
acceleration or inverting the inertia matrix. Each tick steps that first-order law exactly
(``r += (1 - exp(-K_I dt)) (y - r)``, with ``y`` the momentum residual of
:mod:`~controller.estimation.base`): for ``K_I dt`` small this is the rectangle rule of (4.8),
and unlike the rectangle rule it stays stable at any gain. The step is compiled
(:func:`~controller.estimation.kernels.observer_step`; ``reference=True`` keeps the NumPy form
the tests compare it with).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.estimation.base import MomentumEstimator, Vector, check_positive, discrete_pole
from controller.estimation.kernels import observer_respond, observer_step
from controller.model.dynamics import LegModel

GAIN_MAX_PER_S = 10_000.0


class MomentumObserver(MomentumEstimator):
    """De Luca's observer with a gain ``K_I`` (1/s) per joint: bandwidth ``K_I / 2 pi`` Hz.

    A higher gain follows the patient faster and lets more of the angle noise through.
    """

    kind = "observer"

    def __init__(
        self, model: LegModel, gain_per_s: float | ArrayLike = 50.0, reference: bool = False
    ) -> None:
        """Args:
            model: the leg the observer balances the momentum with.
            gain_per_s: ``K_I``, one value or one per joint (1/s).
            reference: step in NumPy (the reference the compiled
                :func:`~controller.estimation.kernels.observer_step`, used otherwise, is
                tested against).

        Raises:
            ConfigError: a gain that is not in 0 < K_I <= 10000 1/s.
        """
        super().__init__(model)
        self.gain_per_s = check_positive("gain_per_s", gain_per_s, GAIN_MAX_PER_S)
        self.reference = reference
        self._r = np.zeros(3)
        self._h = -1.0
        self._alpha = np.zeros(3)

    def _pole(self, h: float) -> Vector:
        if h != self._h:
            self._h = h
            self._alpha = discrete_pole(self.gain_per_s, h)
        return self._alpha

    def _start(self, z: Vector) -> None:
        self._r = np.zeros(3)

    def _step(
        self, z: Vector, z_prev: Vector, u: Vector, h: float, q_s: Vector, v: Vector
    ) -> Vector:
        if not self.reference:
            observer_step(self._r, z, z_prev, u, h, self._pole(h))
            return self._r.copy()
        residual = (z - z_prev) / h - u
        self._r = self._r + self._pole(h) * (residual - self._r)
        return self._r

    def _response_init(self, shape: tuple[int, ...]) -> dict[str, NDArray[np.float64]]:
        return {"r": np.zeros(shape)}

    def _respond(self, x: NDArray[np.float64], h: float) -> NDArray[np.float64]:
        assert self._response_state is not None
        r = self._response_state["r"]
        if not self.reference and x.ndim == 2:  # the impedance tracker's rows, every tick
            observer_respond(r, x, self._pole(h))
            return r.copy()
        alpha = self._pole(h).reshape((3,) + (1,) * (x.ndim - 1))
        r += alpha * (x - r)
        return r.copy()
