"""Kalman filters on the generalised momentum.

:class:`SeedKalmanEstimator` is seed 002's filter (§4.1.2, seed 002 eqs. 4.12-4.29): the state is
the momentum alone, ``p' = f(p) + w`` with ``f(p) = tau_robot + C^T(q, q') q' - G(q)`` (*fix*:
the seed prints ``= G``), measured as ``z = H(q) q'``. The patient torque is then read off the
filter's corrections (4.28, 4.29). Where the seed is ambiguous we read it as follows:

* (4.16) ``x_{k+1} = F x_k`` with ``F = df/dp`` is not a transition (``F`` is in 1/s): the mean
  is predicted by the model itself, ``x^- = x + dt f`` (``f`` at the measured linearisation
  point, 4.26), and the covariance by the linearised transition ``I + dt F`` (4.17), ``F`` by
  forward differences with ``Delta = 0.001`` (4.22-4.27).
* (4.28) ``r_k = K_f (z_k - x^-_k)`` is a momentum (kg m^2/s); the torque is ``r_k / dt``. In
  steady state ``r_k / dt`` is a first-order lag of the patient torque with pole ``1 - K_f``,
  and (4.29) inverts it: ``tau = K_f^-1 (r_k - r_{k-1}) / dt + r_k / dt`` (*fix*: the seed's last
  term is ``r_k``, which is not a torque).

:class:`AugmentedKalmanEstimator` is our improvement: the patient torque is part of the state,
``x = [p, tau_user]`` with ``tau_user`` a random walk, so the filter weighs the model against
the measurement for the torque itself instead of differentiating its own corrections. With
the velocity from angle differences the model is linear (docs/science.md §3)::

    p_{k+1} = p_k + dt (u_k + tau_k),   tau_{k+1} = tau_k + w,   z_k = p_k + v

Its measurement noise follows from the encoder noise it is told, and its process noise from
how fast the patient's torque is expected to change (see the class). It runs every control
tick, so its step is compiled (:mod:`~controller.estimation.kernels`); filterpy, which the
seed's filter uses, stays its reference (``reference=True``, equal to 1e-9 in the tests).
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import KalmanFilter
from numpy.typing import ArrayLike, NDArray

from controller.errors import ConfigError
from controller.estimation.base import MomentumEstimator, Vector, check_positive
from controller.estimation.kernels import augmented_kalman_step
from controller.model.dynamics import LegModel

_EYE3 = np.eye(3)
_INITIAL_MOMENTUM_VAR = 1e-4
"""(kg m^2/s)^2: the first momentum sample is about as good as any later one."""
_R_FLOOR = 1e-10
"""(rad/s)^2: keeps R invertible for noise-free encoders."""


class SeedKalmanEstimator(MomentumEstimator):
    """Seed 002's Kalman estimator: momentum state, numerical Jacobian, Q = R = 0.01 I."""

    kind = "kalman"

    def __init__(
        self,
        model: LegModel,
        process_noise: float = 0.01,
        measurement_noise: float = 0.01,
        jacobian_step: float = 0.001,
    ) -> None:
        """Args:
            model: the leg the filter predicts with.
            process_noise: ``Q = q I`` in (kg m^2/s)^2 per tick (seed: 0.01).
            measurement_noise: ``R = r I`` in (kg m^2/s)^2 (seed: 0.01).
            jacobian_step: ``Delta`` of the forward differences, kg m^2/s (seed: 0.001).

        Raises:
            ConfigError: a non-positive or absurd value.
        """
        super().__init__(model)
        self.process_noise = float(check_positive("process_noise", process_noise, 1e6)[0])
        self.measurement_noise = float(
            check_positive("measurement_noise", measurement_noise, 1e6)[0]
        )
        self.jacobian_step = float(check_positive("jacobian_step", jacobian_step, 1.0)[0])
        kf = KalmanFilter(dim_x=3, dim_z=3, dim_u=3)
        kf.Q = self.process_noise * _EYE3
        kf.R = self.measurement_noise * _EYE3
        kf.H = _EYE3.copy()
        self._kf = kf
        self._rho = np.zeros(3)
        self._gain_inv = _EYE3.copy()
        self._gain = _EYE3.copy()

    def jacobian(self, q_rad: Vector, qd_rad_s: Vector) -> NDArray[np.float64]:
        """``df/dp`` at (q, q') by the forward differences of eqs. 4.22-4.27 (1/s).

        Only the Coriolis term of ``f`` depends on ``p`` (through ``q' = H^-1 p``).
        """
        model, delta = self.model, self.jacobian_step
        h_inv = np.linalg.inv(model.inertia(q_rad))
        f0 = model.coriolis(q_rad, qd_rad_s).T @ qd_rad_s
        jac = np.empty((3, 3))
        for i in range(3):
            w = qd_rad_s + delta * h_inv[:, i]  # (4.23, 4.24)
            jac[:, i] = (model.coriolis(q_rad, w).T @ w - f0) / delta  # (4.25-4.27)
        return jac

    def _start(self, z: Vector) -> None:
        self._kf.x = z.copy()
        self._kf.P = self.measurement_noise * _EYE3
        self._rho = np.zeros(3)

    def _step(
        self, z: Vector, z_prev: Vector, u: Vector, h: float, q_s: Vector, v: Vector
    ) -> Vector:
        kf = self._kf
        jac = self.jacobian(q_s, v)
        # Mean by the model, covariance by the linearised transition (see the module notes):
        # F x + B (u - J x) = x + h u.
        kf.predict(u=u - jac @ kf.x, B=h * _EYE3, F=_EYE3 + h * jac)
        kf.update(z)
        self._gain = kf.K
        self._gain_inv = np.linalg.inv(kf.K)
        rho = (kf.K @ kf.y) / h  # (4.28), as a torque
        tau = self._gain_inv @ (rho - self._rho) + rho  # (4.29)
        self._rho = rho
        return tau

    def _response_init(self, shape: tuple[int, ...]) -> dict[str, NDArray[np.float64]]:
        return {"z": np.zeros(shape), "x": np.zeros(shape), "rho": np.zeros(shape)}

    def _respond(self, x: NDArray[np.float64], h: float) -> NDArray[np.float64]:
        s = self._response_state
        assert s is not None
        s["z"] += h * x
        correction = self._gain @ (s["z"] - s["x"])
        s["x"] += correction
        rho = correction / h
        out = self._gain_inv @ (rho - s["rho"]) + rho
        s["rho"] = rho
        return out


class AugmentedKalmanEstimator(MomentumEstimator):
    """Linear Kalman filter on ``[p, tau_user]`` for the three joints at once (6 states).

    Noise model. The momentum comes from a backward difference of the angles, whose velocity
    noise is ``sqrt(2) sigma / dt`` per joint, so ``R = (2 sigma^2 / dt^2) H(q) H(q)^T``: the
    joints' momenta share their encoders' noise through the inertia matrix (the knee's carries
    the hip's, ``H_21`` being about twice ``H_22``), and the full ``R`` lets the filter weigh
    that. The patient torque of each joint is a random walk that moves by
    ``torque_rate_nm_per_s * dt`` per tick (one standard deviation). The defaults, 400, 400 and
    60 N m/s for hip, knee and ankle, are about 2.5 times the RMS rate of change of the patient
    torques in the seed's cases (150, 180 and 30 N m/s) and were tuned for the lowest torque
    error at the default encoder noise. The difference noise is correlated from one tick to the
    next, which the filter ignores (it is then slightly suboptimal, never biased).
    """

    kind = "augmented"

    def __init__(
        self,
        model: LegModel,
        torque_rate_nm_per_s: float | ArrayLike = (400.0, 400.0, 60.0),
        angle_noise_std_deg: float = 0.02,
        initial_torque_std_nm: float = 10.0,
        model_error_nm: float = 0.05,
        reference: bool = False,
    ) -> None:
        """Args:
            model: the leg the filter predicts with.
            torque_rate_nm_per_s: how fast the patient torque is expected to change, one value
                or one per joint (N m/s).
            angle_noise_std_deg: the encoders' noise (degrees, one standard deviation).
            initial_torque_std_nm: uncertainty of the patient torque at a reset (N m).
            model_error_nm: unmodelled torque in the momentum balance (N m).
            reference: run the filter through filterpy (the reference the compiled kernel,
                used otherwise, is tested against) instead of
                :func:`~controller.estimation.kernels.augmented_kalman_step`.

        Raises:
            ConfigError: a value outside its range; the message names it.
        """
        super().__init__(model)
        self.torque_rate_nm_per_s = check_positive(
            "torque_rate_nm_per_s", torque_rate_nm_per_s, 1e5
        )
        if not (0.0 <= angle_noise_std_deg <= 5.0):
            raise ConfigError(
                f"estimator.angle_noise_std_deg = {angle_noise_std_deg}: allowed range is 0-5"
            )
        self.angle_noise_std_rad = math.radians(angle_noise_std_deg)
        self.initial_torque_std_nm = float(
            check_positive("initial_torque_std_nm", initial_torque_std_nm, 1e4)[0]
        )
        self.model_error_nm = float(check_positive("model_error_nm", model_error_nm, 1e3)[0])
        self.reference = reference
        self._kf = KalmanFilter(dim_x=6, dim_z=3, dim_u=3) if reference else None
        self._x = np.zeros(6)
        self._p = np.zeros((6, 6))
        self._f = np.eye(6)
        self._b = np.zeros((6, 3))
        self._q = np.zeros((6, 6))
        self._h = -1.0
        self._gain = np.zeros((6, 3))
        self._k = np.ascontiguousarray(model.constants)

    def _matrices(self, h: float) -> None:
        """F, B and Q for a tick of ``h`` s (cached: the loop runs at a fixed rate)."""
        if h == self._h:
            return
        self._h = h
        self._f = np.block([[_EYE3, h * _EYE3], [np.zeros((3, 3)), _EYE3]])
        self._b = np.vstack([h * _EYE3, np.zeros((3, 3))])
        q_p = (self.model_error_nm * h) ** 2 * np.ones(3)
        q_tau = (self.torque_rate_nm_per_s * h) ** 2
        self._q = np.diag(np.concatenate([q_p, q_tau]))
        if self._kf is not None:
            self._kf.F = self._f
            self._kf.B = self._b
            self._kf.Q = self._q
            self._kf.H = np.hstack([_EYE3, np.zeros((3, 3))])

    def _momentum_var(self, h: float) -> float:
        """The variance of one backward-difference velocity, (rad/s)^2 (see the class)."""
        return 2.0 * (self.angle_noise_std_rad / h) ** 2 + _R_FLOOR

    def _measurement_noise(self, q_rad: Vector, h: float) -> NDArray[np.float64]:
        """R at posture ``q_rad`` (see the class notes), (kg m^2/s)^2."""
        inertia = self.model.inertia(q_rad)
        return self._momentum_var(h) * (inertia @ inertia.T)

    def _start(self, z: Vector) -> None:
        self._x = np.concatenate([z, np.zeros(3)])
        self._p = np.diag([_INITIAL_MOMENTUM_VAR] * 3 + [self.initial_torque_std_nm**2] * 3)
        if self._kf is not None:
            self._kf.x = self._x.copy()
            self._kf.P = self._p.copy()

    def _step(
        self, z: Vector, z_prev: Vector, u: Vector, h: float, q_s: Vector, v: Vector
    ) -> Vector:
        self._matrices(h)
        if self._kf is None:
            augmented_kalman_step(
                self._k, self._x, self._p, self._f, self._b, self._q, u, z, q_s,
                self._momentum_var(h), self._gain,
            )  # fmt: skip
            return self._x[3:].copy()
        kf = self._kf
        kf.predict(u=u)
        kf.update(z, R=self._measurement_noise(q_s, h))
        self._gain = kf.K
        return np.asarray(kf.x[3:], dtype=float).copy()

    def _response_init(self, shape: tuple[int, ...]) -> dict[str, NDArray[np.float64]]:
        return {"z": np.zeros(shape), "x": np.zeros((6, *shape[1:]))}

    def _respond(self, x: NDArray[np.float64], h: float) -> NDArray[np.float64]:
        s = self._response_state
        assert s is not None
        s["z"] += h * x
        prior = self._f @ s["x"]
        s["x"] = prior + self._gain @ (s["z"] - prior[:3])
        return s["x"][3:].copy()
