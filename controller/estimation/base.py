"""What every patient-torque estimator shares: the protocol and the momentum front end.

All three estimators (:mod:`~controller.estimation.observer`, :mod:`~controller.estimation.kalman`)
rest on the generalised momentum of seed 002 §4.1 (docs/science.md §3)::

    p = H(q) q'            p' = tau_robot + C^T(q, q') q' - G(q) + tau_user          (4.3, 4.5)

so the patient's torque is what the measured momentum changes by beyond what the robot,
gravity and the Coriolis terms explain. They differ only in how they filter that residual.

Velocity, the choice this module makes for all of them. Only encoder angles (with noise) and
the robot torque at the joint are used; the velocity is re-derived from the angles by
differences, not taken from a low-pass filter, so that it carries **no filter lag**, only a
known delay of one tick:

* momentum at the half tick ``k - 1/2``:  ``z = H((q_k + q_{k-1}) / 2) (q_k - q_{k-1}) / dt``
  (the backward difference is the mean velocity over the tick, second-order accurate there);
* velocity at sample ``k - 1``:  ``v = (q_k - q_{k-2}) / (2 dt)`` (central difference);
* the momentum balance between the half ticks around sample ``k - 1``, by the midpoint rule::

      (z_{k-1/2} - z_{k-3/2}) / dt = u + tau_user(k - 1),
      u = (tau_robot[k-2 -> k-1] + tau_robot[k-1 -> k]) / 2 + C^T(q_{k-1}, v) v - G(q_{k-1})

So at update ``k`` an estimator returns the patient's torque at sample ``k - 1``
(:attr:`MomentumEstimator.delay_ticks` = 1). A low-pass velocity (the simulator's 25 Hz filter)
lags the momentum by about 6 ms against the gravity and robot terms it is balanced with; in a
variant that read it, the stiffness and damping of Table 3 came out 3-40 % and 10-50 % off.
The price of differences is noise, which the estimators' own filtering removes.

Identification needs one more thing from an estimator: :meth:`MomentumEstimator.response`
passes any signal through the same linear map that turned the patient torque into the
estimate, so the least-squares fit of :mod:`~controller.estimation.impedance_ls` can filter
its regressors exactly like the torque and the estimator's lag cancels.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Protocol, runtime_checkable

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from controller.errors import ConfigError
from controller.model.dynamics import LegModel, coriolis_coefficients, gravity_terms, inertia_terms

Vector = NDArray[np.float64]


@runtime_checkable
class PatientTorqueEstimator(Protocol):
    """What a controller calls once per tick to know how much the patient is doing."""

    def reset(self, q_rad: ArrayLike, qd_rad_s: ArrayLike) -> None:
        """Start over at a sample (toe-off of a step): the leg is at ``q_rad``, ``qd_rad_s``."""

    def update(
        self, q_rad: ArrayLike, qd_rad_s: ArrayLike, tau_robot_nm: ArrayLike, dt_s: float
    ) -> NDArray[np.float64]:
        """Feed the next sample; returns the estimated patient torque (3,), N m, model signs.

        ``tau_robot_nm`` is the torque the exoskeleton applied at each joint (actuator plus
        passive springs) over the tick that ends at this sample; ``dt_s`` is that tick.
        """
        ...


def check_positive(name: str, value: float | ArrayLike, high: float) -> Vector:
    """One value per joint, each in ``(0, high]``.

    Raises:
        ConfigError: a value that is not finite or outside the range; the message names it.
    """
    arr = np.broadcast_to(np.asarray(value, dtype=float), (3,)).copy()
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0.0) or np.any(arr > high):
        raise ConfigError(f"estimator.{name} = {value!s}: allowed range is 0 < value <= {high:g}")
    return arr


class MomentumEstimator(ABC):
    """The angle-difference front end and the bookkeeping every estimator shares.

    Subclasses implement the linear filtering of the momentum residual in four hooks:
    ``_start(z)`` (the first momentum sample after a reset); ``_step(z, z_prev, u, h, q_s, v)``
    returning the torque estimate for one interval of ``h`` s between momentum samples
    ``z_prev`` and ``z`` with known momentum rate ``u``, centred on the sample with angles
    ``q_s`` and velocity ``v``; ``_response_init(shape)`` and ``_respond(x, h)``, the same map
    applied to a patient torque ``x`` measured perfectly (any number of columns).
    """

    kind = "base"
    delay_ticks = 1
    """An update returns the estimate at the sample before the one it was given."""

    def __init__(self, model: LegModel) -> None:
        self.model = model
        self._q1 = np.zeros(3)  # q_{k-1}
        self._q2 = np.zeros(3)  # q_{k-2}
        self._dt1 = 0.0  # the tick that ended at q_{k-1}
        self._tau1 = np.zeros(3)  # robot torque over that tick
        self._z1 = np.zeros(3)  # momentum at the previous half tick
        self._samples = 0
        self._reset_sample_pending = False
        self._tau_hat = np.zeros(3)
        self._last_h = 0.0
        self._response_state: dict[str, NDArray[np.float64]] | None = None
        self._terms = np.zeros(9)
        self.sample_q_rad = np.zeros(3)
        """Measured angles of the sample the latest estimate refers to."""
        self.sample_qd_rad_s = np.zeros(3)
        """Velocity (central difference) of the sample the latest estimate refers to."""

    # -- the protocol ------------------------------------------------------------------------

    def reset(self, q_rad: ArrayLike, qd_rad_s: ArrayLike) -> None:
        """Start over at a sample; the patient torque is unknown (taken as zero) until the
        second update after this one."""
        self._q1 = np.array(q_rad, dtype=float)
        self.sample_q_rad = self._q1.copy()
        self.sample_qd_rad_s = np.array(qd_rad_s, dtype=float)
        self._samples = 1
        self._reset_sample_pending = True
        self._tau_hat = np.zeros(3)
        self._last_h = 0.0
        self._response_state = None

    def update(
        self, q_rad: ArrayLike, qd_rad_s: ArrayLike, tau_robot_nm: ArrayLike, dt_s: float
    ) -> NDArray[np.float64]:
        """Feed the next sample (see :class:`PatientTorqueEstimator`); ``qd_rad_s`` is not used
        (the velocity comes from the angles, see the module's notes). Called right after
        :meth:`reset` with the reset's own sample, it changes nothing (a controller may reset
        and update on the same first tick).

        Raises:
            RuntimeError: no :meth:`reset` before the first update.
            ConfigError: a tick that is not a positive number of seconds, or arrays that are
                not one value per joint.
        """
        if self._samples == 0:
            raise RuntimeError(f"{type(self).__name__}.update: call reset() first")
        if not dt_s > 0.0:
            raise ConfigError(f"dt_s = {dt_s}: a tick must last a positive number of seconds")
        q = np.array(q_rad, dtype=float)
        tau = np.array(tau_robot_nm, dtype=float)
        if q.shape != (3,) or tau.shape != (3,):
            raise ConfigError(
                f"q_rad {q.shape}, tau_robot_nm {tau.shape}: one value per joint (3,) is required"
            )
        first = self._samples == 1
        if self._reset_sample_pending:
            self._reset_sample_pending = False
            if np.array_equal(q, self._q1):
                return self._tau_hat.copy()  # the reset's own sample again: nothing new
        terms = self._terms
        _front_terms(
            self.model.constants,
            q,
            self._q1,
            self._q1 if first else self._q2,
            dt_s,
            dt_s if first else self._dt1,
            terms,
        )
        z = terms[0:3].copy()
        if first:
            self._start(z)
            self._last_h = 0.0
        else:
            span = dt_s + self._dt1
            v = terms[3:6].copy()
            u = (self._tau1 * self._dt1 + tau * dt_s) / span + terms[6:9]
            h = 0.5 * span
            self._tau_hat = self._step(z, self._z1, u, h, self._q1, v)
            self._last_h = h
            self.sample_q_rad = self._q1
            self.sample_qd_rad_s = v
        self._q2 = self._q1
        self._q1 = q
        self._dt1 = dt_s
        self._tau1 = tau
        self._z1 = z
        self._samples += 1
        return self._tau_hat.copy()

    # -- identification support --------------------------------------------------------------

    def response(self, x: ArrayLike) -> NDArray[np.float64]:
        """Filter ``x`` like the patient torque was filtered into the latest estimate.

        Call it after every :meth:`update` with the value of a signal (shape (3,) or
        (3, columns)) at the sample that update's estimate refers to. The result is what the
        estimator would have returned had the patient torque been that signal and every
        measurement exact, so a linear model fitted between the estimate and filtered
        regressors sees no lag. Before the first estimate of a step it returns zeros.
        """
        x = np.asarray(x, dtype=float)
        if self._last_h == 0.0:
            return np.zeros_like(x)
        if self._response_state is None:
            self._response_state = self._response_init(x.shape)
        return self._respond(x, self._last_h)

    # -- hooks -------------------------------------------------------------------------------

    @abstractmethod
    def _start(self, z: Vector) -> None:
        """The first momentum sample after a reset."""

    @abstractmethod
    def _step(
        self, z: Vector, z_prev: Vector, u: Vector, h: float, q_s: Vector, v: Vector
    ) -> Vector:
        """One interval: the patient-torque estimate (3,), N m."""

    @abstractmethod
    def _response_init(self, shape: tuple[int, ...]) -> dict[str, NDArray[np.float64]]:
        """Fresh state of :meth:`response` for signals of ``shape``."""

    @abstractmethod
    def _respond(self, x: NDArray[np.float64], h: float) -> NDArray[np.float64]:
        """One interval of :meth:`response`."""


@njit(cache=True)
def _front_terms(
    k: Vector,
    q: Vector,
    q1: Vector,
    q2: Vector,
    dt_s: float,
    dt1_s: float,
    out: Vector,
) -> None:
    """The front end's model terms in one compiled call, written into ``out`` (9,).

    ``out[0:3]``: momentum at the half tick between ``q1`` and ``q``; ``out[3:6]``: velocity at
    ``q1`` by central difference; ``out[6:9]``: ``C^T(q1, v) v - G(q1)`` there (N m).
    """
    qk = 0.5 * (q[1] + q1[1])
    qa = 0.5 * (q[2] + q1[2])
    b1 = (q[0] - q1[0]) / dt_s
    b2 = (q[1] - q1[1]) / dt_s
    b3 = (q[2] - q1[2]) / dt_s
    h11, h12, h13, h22, h23, h33 = inertia_terms(k, qk, qa)
    out[0] = h11 * b1 + h12 * b2 + h13 * b3
    out[1] = h12 * b1 + h22 * b2 + h23 * b3
    out[2] = h13 * b1 + h23 * b2 + h33 * b3
    span = dt_s + dt1_s
    w1 = (q[0] - q2[0]) / span
    w2 = (q[1] - q2[1]) / span
    w3 = (q[2] - q2[2]) / span
    out[3] = w1
    out[4] = w2
    out[5] = w3
    # C^T(q, w) w = dT/dq: zero for the hip (T does not depend on the thigh's angle).
    a, b, c = coriolis_coefficients(k, q1[1], q1[2])
    g1, g2, g3 = gravity_terms(k, q1[0], q1[1], q1[2])
    out[6] = -g1
    out[7] = -w1 * (a * (w1 + w2) + (b - c) * w3) - g2
    out[8] = -(w1 + w2 + w3) * (b * w1 + c * w2) - g3


def discrete_pole(gain_per_s: Vector, h: float) -> Vector:
    """``1 - exp(-K h)``: the exact one-tick step of ``r' = K (tau - r)`` for held ``tau``."""
    return -np.expm1(-gain_per_s * h) if h > 0 else np.zeros_like(gain_per_s)
