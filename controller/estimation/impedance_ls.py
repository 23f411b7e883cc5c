"""The patient's stiffness and damping by least squares (seed 002 §4.2, seed 002 eqs. 4.30-4.31).

    tau_user,i = K_i (q_d,i - q_i) - B_i q'_i      per joint i and swing sub-phase      (4.30)
    [K B] = tau Q^+                                                                       (4.31)

Four choices the seed leaves open, and why (the numbers are in the README):

* **Filtered regressors.** Every estimator returns the patient torque through its own lag (the
  observer's ``1 / K_I``, the Kalman filters' gains). Fitting a lagged torque against
  unlagged ``q_d - q`` and ``q'`` biases K and B by tens of percent. So the regressors go
  through :meth:`MomentumEstimator.response`, the very linear map that turned the patient
  torque into the estimate: both sides of (4.30) then carry the same lag, exactly, and it
  cancels. The regressors are the measured angles and the estimator's own lag-free velocity
  (a central difference) at the sample the estimate refers to.
* **Both sub-phases in one fit.** Each joint's columns are ``(q_d - q) m_1, -q' m_1,
  (q_d - q) m_2, -q' m_2`` with ``m_s`` the indicator of sub-phase ``s``: after the switch the
  filtered columns of sub-phase 1 decay while those of sub-phase 2 build up, so the
  estimator's memory of the old impedance is modelled instead of leaking into the new one. As
  as seed 002 §4.2 asks, samples within ``transient_s`` of toe-off and of the switch are left out.
* **All joints in one fit, weighted by H(q)^-1.** The momentum of one joint carries the
  encoder noise of the others through the inertia matrix (the knee's momentum mostly carries
  the hip's), so the torque estimates' noise is about ``H(q)`` times independent noise per
  joint. Multiplying each sample's three equations by ``H(q)^-1`` (an exact transformation:
  any weighting leaves a noise-free fit exact) decorrelates them, at the price of fitting the
  12 parameters of the three joints together. Measured on Table 3 at the default noise, the
  spread of the knee's sub-phase-1 stiffness from step to step falls from about 12 % to 2-3 %.
* **Per step.** The batch fit runs over each step's samples (the patient's impedance is drawn
  per step); :class:`ImpedanceTracker` is the recursive form with exponential forgetting that
  a controller can read during the step.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.errors import ConfigError
from controller.estimation.base import MomentumEstimator
from controller.estimation.kernels import fill_regressors, rls_update, weighted_rows
from controller.estimation.registry import DEFAULT_ESTIMATOR, make_estimator
from controller.model.anthropometry import leg_parameters
from controller.model.dynamics import LegModel
from controller.model.exoskeleton import Exoskeleton
from controller.system.result import SimulationResult
from controller.types import StepRecord

SUBPHASES = 2
PER_JOINT = 2 * SUBPHASES
"""Per joint: K and B of sub-phase 1, then K and B of sub-phase 2."""
PARAMETERS = 3 * PER_JOINT
"""All joints in one fit: hip K1, B1, K2, B2, then knee, then ankle."""
DEFAULT_TRANSIENT_S = 0.02
DEFAULT_FORGETTING = 0.995
_TIME_EPS_S = 1e-9
MIN_SAMPLES = 6
"""Fewer usable samples than this in a sub-phase of a step: no estimate (NaN) for it."""


def _check_subphase(subphase: int) -> None:
    if subphase not in (1, 2):
        raise ConfigError(f"subphase = {subphase!r}: allowed values are 1, 2")


def regressors(
    q_desired_rad: NDArray[np.float64],
    q_rad: NDArray[np.float64],
    qd_rad_s: NDArray[np.float64],
    subphase: int,
) -> NDArray[np.float64]:
    """The regressors of (4.30) at one sample as (3 joints, 12 parameters): row ``i`` holds
    joint ``i``'s torque model, so only its own sub-phase's K and B columns are set.

    Raises:
        ConfigError: a sub-phase other than 1 or 2.
    """
    _check_subphase(subphase)
    out = np.zeros((3, PARAMETERS))
    fill_regressors(
        np.asarray(q_desired_rad, dtype=float), np.asarray(q_rad, dtype=float),
        np.asarray(qd_rad_s, dtype=float), int(subphase), PER_JOINT, out,
    )  # fmt: skip
    return out


class RecursiveLeastSquares:
    """Recursive least squares with exponential forgetting and vector measurements.

    ``theta`` minimises ``sum_k lambda^(n-k) |y_k - A_k theta|^2`` after ``n`` updates; with
    ``forgetting = 1`` and a large initial variance it is the batch least-squares solution.
    """

    def __init__(
        self,
        n_params: int = PARAMETERS,
        forgetting: float = DEFAULT_FORGETTING,
        initial_variance: float = 1e6,
    ) -> None:
        """Args:
            n_params: parameters of the model.
            forgetting: weight of a sample per newer sample, ``lambda`` (1: no forgetting).
            initial_variance: prior variance of every parameter.

        Raises:
            ConfigError: a forgetting factor outside 0.5-1 or a non-positive variance.
        """
        if not (0.5 <= forgetting <= 1.0):
            raise ConfigError(f"estimation.forgetting = {forgetting}: allowed range is 0.5-1")
        if not initial_variance > 0.0:
            raise ConfigError(f"estimation.initial_variance = {initial_variance}: must be positive")
        self.forgetting = forgetting
        self.initial_variance = initial_variance
        self._n = n_params
        self.reset()

    def reset(self) -> None:
        """Forget everything: parameters zero, covariance ``initial_variance * I``."""
        self.theta = np.zeros(self._n)
        self.covariance = self.initial_variance * np.eye(self._n)

    def update(self, a: NDArray[np.float64], y: NDArray[np.float64]) -> None:
        """One sample: the rows ``a`` (m, params) of the model and their targets ``y`` (m,)."""
        rls_update(  # compiled: the controller's tracker calls this every tick
            self.theta, self.covariance, np.ascontiguousarray(a, dtype=float),
            np.ascontiguousarray(y, dtype=float), self.forgetting,
        )  # fmt: skip


class ImpedanceTracker:
    """A live estimate of the patient's K and B per joint and sub-phase, tick by tick.

    Wraps a patient-torque estimator: each :meth:`update` feeds it the sample, passes the
    regressors of the sample its estimate refers to through the same filter, weighs the three
    joints' equations by ``H(q)^-1`` and, unless the sample lies in a transient, updates a
    :class:`RecursiveLeastSquares` with them. The recursive estimate carries over from step to
    step; :meth:`reset` starts a new session.
    """

    def __init__(
        self,
        estimator: MomentumEstimator,
        forgetting: float = DEFAULT_FORGETTING,
        transient_s: float = DEFAULT_TRANSIENT_S,
    ) -> None:
        """Args:
            estimator: the patient-torque estimator to wrap (it is reset at each step).
            forgetting: forgetting factor per sample of the recursive fit.
            transient_s: samples this close to toe-off or to the sub-phase switch are left out.

        Raises:
            ConfigError: ``transient_s`` outside 0-1 s or a bad forgetting factor.
        """
        if not (0.0 <= transient_s <= 1.0):
            raise ConfigError(f"estimation.transient_s = {transient_s}: allowed range is 0-1 s")
        self.estimator = estimator
        self.transient_s = transient_s
        self.rls = RecursiveLeastSquares(forgetting=forgetting)
        self._pending: deque[tuple[float, NDArray[np.float64], int]] = deque()
        self._t_s = 0.0
        self._switch_t_s = 0.0
        self._subphase = 1
        self.tau_hat_nm = np.zeros(3)
        """The latest patient-torque estimate (N m), for the sample ``delay_ticks`` ago."""
        self.rows = np.zeros((3, PARAMETERS))
        """The latest sample's weighted, filtered model rows (3 equations, 12 parameters)."""
        self.target = np.zeros(3)
        """The latest sample's weighted torque estimate, the left side of those rows."""
        self.usable = False
        """Whether the latest sample went into the fit (a real estimate, outside transients)."""
        self._regressors = np.zeros((3, PARAMETERS))

    def reset(self) -> None:
        """A new session: forget the recursive estimate."""
        self.rls.reset()

    def begin_step(
        self,
        q_rad: ArrayLike,
        qd_rad_s: ArrayLike,
        q_desired_rad: ArrayLike,
        subphase: int,
    ) -> None:
        """Toe-off: the first sample of a step (measured angles, velocity, reference)."""
        self.estimator.reset(q_rad, qd_rad_s)
        self._t_s = 0.0
        self._switch_t_s = 0.0
        self._subphase = int(subphase)
        # The estimator answers `delay_ticks` samples late: hold the reference until then.
        sample = (0.0, np.array(q_desired_rad, dtype=float), int(subphase))
        self._pending = deque([sample] * self.estimator.delay_ticks)
        self.usable = False

    def update(
        self,
        q_rad: ArrayLike,
        qd_rad_s: ArrayLike,
        tau_robot_nm: ArrayLike,
        q_desired_rad: ArrayLike,
        subphase: int,
        dt_s: float,
    ) -> NDArray[np.float64]:
        """Feed the next sample (as :meth:`PatientTorqueEstimator.update`, plus the reference
        angles and sub-phase at this sample); returns the patient-torque estimate."""
        est = self.estimator
        self.tau_hat_nm = est.update(q_rad, qd_rad_s, tau_robot_nm, dt_s)
        self._t_s += dt_s
        self._pending.append((self._t_s, np.array(q_desired_rad, dtype=float), int(subphase)))
        t_s, q_d, sub = self._pending.popleft()  # the sample the estimate refers to
        if sub != self._subphase:
            self._subphase = sub
            self._switch_t_s = t_s
        _check_subphase(sub)
        regressors = self._regressors  # compiled in place: this runs every control tick
        fill_regressors(q_d, est.sample_q_rad, est.sample_qd_rad_s, sub, PER_JOINT, regressors)
        filtered = est.response(regressors)
        self.rows = np.empty((3, PARAMETERS))
        self.target = np.empty(3)
        any_set = weighted_rows(
            est.model.constants, est.sample_q_rad, filtered, self.tau_hat_nm, self.rows,
            self.target,
        )  # fmt: skip
        # Times are sums of ticks: compare them with a margin far below one tick.
        self.usable = bool(
            any_set
            and t_s >= self.transient_s - _TIME_EPS_S
            and t_s - self._switch_t_s >= self.transient_s - _TIME_EPS_S
        )
        if self.usable:
            self.rls.update(self.rows, self.target)
        return self.tau_hat_nm

    @property
    def stiffness_nm_per_rad(self) -> NDArray[np.float64]:
        """(3 joints, 2 sub-phases): the recursive estimate of K now."""
        return self.rls.theta.reshape(3, PER_JOINT)[:, 0::2].copy()

    @property
    def damping_nms_per_rad(self) -> NDArray[np.float64]:
        """(3 joints, 2 sub-phases): the recursive estimate of B now."""
        return self.rls.theta.reshape(3, PER_JOINT)[:, 1::2].copy()


@dataclass(frozen=True, slots=True)
class ImpedanceEstimate:
    """What :func:`estimate_impedance` found. Per step and sub-phase arrays are (steps, 3, 2).

    ``tau_user_nm`` (steps, ticks, 3) is the estimated patient torque at each sample (aligned
    with the sample it refers to; NaN at the last sample of a step, which no estimate reaches
    before heel strike). ``estimated`` marks the samples past the start-up transient, where the
    estimate is scored; ``used`` the samples of the least-squares fit.
    """

    estimator: str
    stiffness_nm_per_rad: NDArray[np.float64]
    damping_nms_per_rad: NDArray[np.float64]
    live_stiffness_nm_per_rad: NDArray[np.float64]
    live_damping_nms_per_rad: NDArray[np.float64]
    tau_user_nm: NDArray[np.float64]
    estimated: NDArray[np.bool_]
    used: NDArray[np.bool_]

    @property
    def mean_stiffness_nm_per_rad(self) -> NDArray[np.float64]:
        """(3, 2): the mean over the steps that had an estimate (NaN where none did)."""
        return _nanmean_steps(self.stiffness_nm_per_rad)

    @property
    def mean_damping_nms_per_rad(self) -> NDArray[np.float64]:
        """(3, 2): the mean over the steps that had an estimate (NaN where none did)."""
        return _nanmean_steps(self.damping_nms_per_rad)


def _nanmean_steps(x: NDArray[np.float64]) -> NDArray[np.float64]:
    counts = np.sum(np.isfinite(x), axis=0)
    sums = np.nansum(x, axis=0)
    return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def _fit_step(
    rows: NDArray[np.float64],
    target: NDArray[np.float64],
    subphase: NDArray[np.int8],
    min_samples: int,
) -> NDArray[np.float64]:
    """(4.31) over one step's usable samples, all joints at once: (3, 4) parameters per joint,
    NaN for a sub-phase with too few samples.

    Args:
        rows: (samples, 3, 12) weighted, filtered model rows.
        target: (samples, 3) the weighted torque estimates.
        subphase: (samples,) the sub-phase of each sample.
    """
    theta = np.full(PARAMETERS, np.nan)
    keep = [s for s in range(SUBPHASES) if int(np.sum(subphase == s + 1)) >= min_samples]
    cols = [j * PER_JOINT + 2 * s + c for j in range(3) for s in keep for c in (0, 1)]
    if cols:
        a = rows[:, :, cols].reshape(-1, len(cols))
        sol, *_ = np.linalg.lstsq(a, target.reshape(-1), rcond=None)
        theta[cols] = sol
    return theta.reshape(3, PER_JOINT)


def leg_model(result: SimulationResult) -> LegModel:
    """The model of the simulated leg (the estimators' prediction model)."""
    exo = result.setup.exoskeleton
    return LegModel(leg_parameters(result.setup.subject, exo.links, exo.worn_segments))


@dataclass(frozen=True, slots=True)
class StepImpedanceEstimate:
    """One step's fit: (3 joints, 2 sub-phases) stiffness and damping, NaN where none; the
    estimated patient torque per sample (ticks, 3; NaN at the last sample) and the samples
    the fit used (ticks,)."""

    stiffness_nm_per_rad: NDArray[np.float64]
    damping_nms_per_rad: NDArray[np.float64]
    tau_user_nm: NDArray[np.float64]
    used: NDArray[np.bool_]


def _check_min_samples(min_samples: int) -> None:
    if not (2 <= min_samples <= 10_000):
        raise ConfigError(f"estimation.min_samples = {min_samples}: allowed range is 2-10000")


def _track_step(
    tracker: ImpedanceTracker,
    q_rad: NDArray[np.float64],
    qd_rad_s: NDArray[np.float64],
    tau_robot_nm: NDArray[np.float64],
    q_desired_rad: NDArray[np.float64],
    subphase: NDArray[np.int8],
    dt_s: float,
    min_samples: int,
) -> StepImpedanceEstimate:
    """Run one step's samples (ticks, 3) through ``tracker`` and fit (4.31) over them.

    ``tau_robot_nm[k]`` is the torque at the joints over the tick that starts at sample ``k``
    (as the simulator logs it), so the update at sample ``k`` is given ``tau_robot_nm[k-1]``.
    """
    ticks = q_rad.shape[0]
    delay = tracker.estimator.delay_ticks
    tau_hat = np.full((ticks, 3), np.nan)
    rows = np.zeros((ticks, 3, PARAMETERS))
    target = np.zeros((ticks, 3))
    used = np.zeros(ticks, dtype=bool)
    tracker.begin_step(q_rad[0], qd_rad_s[0], q_desired_rad[0], int(subphase[0]))
    for k in range(1, ticks):
        j = k - delay
        tau_hat[j] = tracker.update(
            q_rad[k], qd_rad_s[k], tau_robot_nm[k - 1], q_desired_rad[k], int(subphase[k]), dt_s
        )
        rows[j] = tracker.rows
        target[j] = tracker.target
        used[j] = tracker.usable
    theta = _fit_step(rows[used], target[used], subphase[used], min_samples)
    return StepImpedanceEstimate(theta[:, 0::2], theta[:, 1::2], tau_hat, used)


def estimate_step_impedance(
    record: StepRecord,
    model: LegModel,
    exoskeleton: Exoskeleton | None = None,
    estimator: str = DEFAULT_ESTIMATOR,
    transient_s: float = DEFAULT_TRANSIENT_S,
    min_samples: int = MIN_SAMPLES,
    **params: Any,
) -> StepImpedanceEstimate:
    """The patient's impedance from one finished step, for controllers that learn between steps.

    ``record.tau_robot_nm`` must be the torque at the joints (actuators plus passive springs at
    the measured angles)
    over the tick that starts at each sample, as :class:`~controller.sim.simulator.Simulator`
    records it. Joints ``exoskeleton`` does not have get NaN (no encoder there in reality).

    Raises:
        ConfigError: an unknown estimator or parameter, a value out of range, or a record of
            fewer than 3 samples.
    """
    _check_min_samples(min_samples)
    if record.q_rad.shape[0] < 3 or len(record.t_s) < 3:
        raise ConfigError(f"step {record.index}: at least 3 samples are needed for an estimate")
    tracker = ImpedanceTracker(
        make_estimator(estimator, model, **params), DEFAULT_FORGETTING, transient_s
    )
    dt_s = float(record.t_s[1] - record.t_s[0])
    found = _track_step(
        tracker,
        record.q_rad,
        record.qd_rad_s,
        record.tau_robot_nm,
        record.q_desired_rad,
        record.subphase,
        dt_s,
        min_samples,
    )
    if exoskeleton is None:
        return found
    absent = ~exoskeleton.present_mask[:, None]
    return dataclasses.replace(
        found,
        stiffness_nm_per_rad=np.where(absent, np.nan, found.stiffness_nm_per_rad),
        damping_nms_per_rad=np.where(absent, np.nan, found.damping_nms_per_rad),
    )


def estimate_impedance(
    result: SimulationResult,
    estimator: str = DEFAULT_ESTIMATOR,
    transient_s: float = DEFAULT_TRANSIENT_S,
    forgetting: float = DEFAULT_FORGETTING,
    min_samples: int = MIN_SAMPLES,
    progress: Callable[[int, int], None] | None = None,
    **params: Any,
) -> ImpedanceEstimate:
    """Estimate the patient's torque, stiffness and damping over a simulated session.

    Reads only what a controller could measure: ``q_measured_rad`` (encoder angles with
    noise), ``tau_robot_measured_nm`` (the torque at the joints as the device knows it),
    ``q_desired_rad`` and ``subphase``.
    The simulator's truth (``q_rad``, ``tau_user_nm``, the drawn impedance) is never read.

    Args:
        result: a simulated session.
        estimator: ``observer``, ``kalman`` or ``augmented``.
        transient_s: samples this close to toe-off or to the sub-phase switch are left out.
        forgetting: forgetting factor per sample of the recursive (live) estimate.
        min_samples: fewest usable samples in a sub-phase of a step for an estimate.
        progress: called as ``progress(steps_done, steps)`` after each step.
        **params: the estimator's parameters (e.g. ``gain_per_s`` for the observer).

    Raises:
        ConfigError: an unknown estimator, a parameter it does not take, or a value out of range.
    """
    _check_min_samples(min_samples)
    tracker = ImpedanceTracker(
        make_estimator(estimator, leg_model(result), **params), forgetting, transient_s
    )
    steps, ticks, _ = result.q_measured_rad.shape
    tau_robot = result.tau_robot_measured_nm  # springs at the measured angles, as a device knows
    found = []
    live = np.zeros((steps, 3, PER_JOINT))
    for s in range(steps):
        found.append(
            _track_step(
                tracker,
                result.q_measured_rad[s],
                result.qd_measured_rad_s[s],
                tau_robot[s],
                result.q_desired_rad,
                result.subphase,
                result.setup.dt_s,
                min_samples,
            )
        )
        live[s] = tracker.rls.theta.reshape(3, PER_JOINT)
        if progress is not None:
            progress(s + 1, steps)
    tau_hat = np.array([f.tau_user_nm for f in found])
    estimated = np.isfinite(tau_hat[..., 0])
    estimated[:, 0] = False  # the initial guess, not an estimate
    estimated &= (np.arange(ticks) * result.setup.dt_s >= transient_s - _TIME_EPS_S)[None, :]
    return ImpedanceEstimate(
        estimator=estimator,
        stiffness_nm_per_rad=np.array([f.stiffness_nm_per_rad for f in found]),
        damping_nms_per_rad=np.array([f.damping_nms_per_rad for f in found]),
        live_stiffness_nm_per_rad=live[:, :, 0::2],
        live_damping_nms_per_rad=live[:, :, 1::2],
        tau_user_nm=tau_hat,
        estimated=estimated,
        used=np.array([f.used for f in found]),
    )


def torque_rms_error_nm(
    result: SimulationResult, estimate: ImpedanceEstimate
) -> NDArray[np.float64]:
    """RMS error (N m) of the estimated patient torque per joint, over the scored samples.

    Scoring is the one place the simulator's truth is read. Each estimate is compared with the
    true torque at the sample it refers to.
    """
    err = (estimate.tau_user_nm - result.tau_user_nm)[estimate.estimated]
    return np.sqrt(np.mean(np.square(err), axis=0))
