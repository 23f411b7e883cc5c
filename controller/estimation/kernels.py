"""Compiled steps of the estimators that run every control tick (numba, ``cache=True``).

The filters are small (six states, three measurements), so in NumPy or filterpy a tick is
dominated by the interpreter: dozens of array temporaries and calls, about 150 us for the
augmented filter. Here each step is one call that writes its state in place. The formulas are
filterpy's (``KalmanFilter.predict`` and ``update``, the Joseph form of the covariance update
included) and the observer's first-order law, so the estimators stay those the tests compare
with filterpy and NumPy (equal to 1e-9).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from controller.model.dynamics import inertia_terms

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]


@njit(cache=True)
def _inverse_sym3(s: Matrix, out: Matrix) -> None:
    """``out = s^-1`` for a symmetric positive-definite 3x3 ``s`` (cofactors)."""
    k11 = s[1, 1] * s[2, 2] - s[1, 2] * s[2, 1]
    k12 = s[0, 2] * s[2, 1] - s[0, 1] * s[2, 2]
    k13 = s[0, 1] * s[1, 2] - s[0, 2] * s[1, 1]
    k21 = s[1, 2] * s[2, 0] - s[1, 0] * s[2, 2]
    k22 = s[0, 0] * s[2, 2] - s[0, 2] * s[2, 0]
    k23 = s[0, 2] * s[1, 0] - s[0, 0] * s[1, 2]
    k31 = s[1, 0] * s[2, 1] - s[1, 1] * s[2, 0]
    k32 = s[0, 1] * s[2, 0] - s[0, 0] * s[2, 1]
    k33 = s[0, 0] * s[1, 1] - s[0, 1] * s[1, 0]
    inv_det = 1.0 / (s[0, 0] * k11 + s[0, 1] * k21 + s[0, 2] * k31)
    out[0, 0], out[0, 1], out[0, 2] = k11 * inv_det, k12 * inv_det, k13 * inv_det
    out[1, 0], out[1, 1], out[1, 2] = k21 * inv_det, k22 * inv_det, k23 * inv_det
    out[2, 0], out[2, 1], out[2, 2] = k31 * inv_det, k32 * inv_det, k33 * inv_det


@njit(cache=True)
def augmented_kalman_step(
    k: Vector,
    x: Vector,
    p: Matrix,
    f: Matrix,
    b: Matrix,
    q: Matrix,
    u: Vector,
    z: Vector,
    q_sample: Vector,
    momentum_var: float,
    gain: Matrix,
) -> None:
    """One predict and update of the augmented filter on ``[p, tau_user]`` (6 states).

    ``x`` (6,) and ``p`` (6, 6) are updated in place, ``gain`` (6, 3) receives the Kalman
    gain. The model is ``F`` (``f``), ``B`` (``b``), ``Q`` (``q``), ``H = [I 0]``; the
    measurement noise is ``R = momentum_var * H(q) H(q)^T`` at the sample's angles
    ``q_sample`` (the inertia matrix from the leg constants ``k``). The products are
    filterpy's, in its order and through the same BLAS and LAPACK routines (``S^-1`` as
    LAPACK's ``gesv`` against the identity, as NumPy's ``inv``), so the estimate is
    filterpy's to the last bit where both libraries run the same kernels, and to rounding
    elsewhere: the assessment's impedance fit and the per-step optimum after it amplify
    differences in the last bits.
    """
    h11, h12, h13, h22, h23, h33 = inertia_terms(k, q_sample[1], q_sample[2])
    inertia = np.array([[h11, h12, h13], [h12, h22, h23], [h13, h23, h33]])
    r = momentum_var * (inertia @ inertia.T)
    hm = np.zeros((3, 6))
    for i in range(3):
        hm[i, i] = 1.0
    # predict (filterpy KalmanFilter.predict)
    xp = np.dot(f, x) + np.dot(b, u)
    pp = np.dot(np.dot(f, p), f.T) + q
    # update (filterpy KalmanFilter.update, Joseph form)
    y = z - np.dot(hm, xp)
    pht = np.dot(pp, hm.T)
    s = np.dot(hm, pht) + r
    si = np.linalg.solve(s, np.eye(3))
    kg = np.dot(pht, si)
    x[:] = xp + np.dot(kg, y)
    ikh = np.eye(6) - np.dot(kg, hm)
    p[:, :] = np.dot(np.dot(ikh, pp), ikh.T) + np.dot(np.dot(kg, r), kg.T)
    gain[:, :] = kg


@njit(cache=True)
def observer_step(r: Vector, z: Vector, z_prev: Vector, u: Vector, h: float, pole: Vector) -> None:
    """One tick of De Luca's observer, ``r`` in place: ``r += pole (residual - r)`` with the
    momentum residual ``(z - z_prev) / h - u`` (see :mod:`controller.estimation.observer`)."""
    for i in range(3):
        residual = (z[i] - z_prev[i]) / h - u[i]
        r[i] = r[i] + pole[i] * (residual - r[i])


@njit(cache=True)
def rls_update(theta: Vector, cov: Matrix, a: Matrix, y: Vector, forgetting: float) -> None:
    """One update of recursive least squares with forgetting, ``theta`` and ``cov`` in place
    (:class:`~controller.estimation.impedance_ls.RecursiveLeastSquares`: the same formulas,
    ``S = A P A^T + lambda I``, ``G = P A^T S^-1``, ``theta += G (y - A theta)``,
    ``P = (P - G S G^T) / lambda`` symmetrised), in loops: the sizes are a few rows by a
    dozen parameters, where calls cost more than the arithmetic."""
    m, n = a.shape
    pa = np.zeros((n, m))
    for i in range(n):
        for j in range(m):
            acc = 0.0
            for c in range(n):
                acc += cov[i, c] * a[j, c]
            pa[i, j] = acc
    s = np.zeros((m, m))
    for i in range(m):
        for j in range(m):
            acc = 0.0
            for c in range(n):
                acc += a[i, c] * pa[c, j]
            s[i, j] = acc
        s[i, i] += forgetting
    gain = np.linalg.solve(s, np.ascontiguousarray(pa.T)).T
    resid = np.empty(m)
    for j in range(m):
        acc = y[j]
        for c in range(n):
            acc -= a[j, c] * theta[c]
        resid[j] = acc
    for i in range(n):
        for j in range(m):
            theta[i] += gain[i, j] * resid[j]
    gs = np.zeros((n, m))
    for i in range(n):
        for j in range(m):
            acc = 0.0
            for c in range(m):
                acc += gain[i, c] * s[c, j]
            gs[i, j] = acc
    for i in range(n):
        for j in range(i, n):
            acc_ij = 0.0
            acc_ji = 0.0
            for c in range(m):
                acc_ij += gs[i, c] * gain[j, c]
                acc_ji += gs[j, c] * gain[i, c]
            p_ij = (cov[i, j] - acc_ij) / forgetting
            p_ji = (cov[j, i] - acc_ji) / forgetting
            value = 0.5 * (p_ij + p_ji)  # rounding must not break the symmetry
            cov[i, j] = value
            cov[j, i] = value


@njit(cache=True)
def fill_regressors(
    q_desired: Vector, q: Vector, qd: Vector, subphase: int, per_joint: int, out: Matrix
) -> None:
    """The regressors of eq. 4.30 at one sample into ``out`` (3 joints, parameters): row ``i``
    holds joint ``i``'s ``q_d - q`` and ``-q'`` in the columns of its sub-phase (1 or 2)."""
    out[:, :] = 0.0
    for i in range(3):
        col = i * per_joint + 2 * (subphase - 1)
        out[i, col] = q_desired[i] - q[i]
        out[i, col + 1] = -qd[i]


@njit(cache=True)
def observer_respond(r: Matrix, x: Matrix, pole: Vector) -> None:
    """The observer's response to ``x`` (3, columns), ``r`` in place: ``r += pole (x - r)``
    per joint (row), :meth:`MomentumObserver._respond`'s law."""
    for i in range(r.shape[0]):
        for j in range(r.shape[1]):
            r[i, j] = r[i, j] + pole[i] * (x[i, j] - r[i, j])


@njit(cache=True)
def weighted_rows(
    k: Vector, q_sample: Vector, filtered: Matrix, tau_hat: Vector, rows: Matrix, target: Vector
) -> bool:
    """``rows = H(q)^-1 filtered`` and ``target = H(q)^-1 tau_hat`` at the sample's angles (the
    decorrelating weight of :class:`~controller.estimation.impedance_ls.ImpedanceTracker`);
    returns whether ``filtered`` has any non-zero entry (a real estimate to fit)."""
    h11, h12, h13, h22, h23, h33 = inertia_terms(k, q_sample[1], q_sample[2])
    s = np.empty((3, 3))
    s[0, 0], s[0, 1], s[0, 2] = h11, h12, h13
    s[1, 0], s[1, 1], s[1, 2] = h12, h22, h23
    s[2, 0], s[2, 1], s[2, 2] = h13, h23, h33
    w = np.empty((3, 3))
    _inverse_sym3(s, w)
    any_set = False
    for i in range(3):
        acc_t = 0.0
        for c in range(3):
            acc_t += w[i, c] * tau_hat[c]
        target[i] = acc_t
        for j in range(filtered.shape[1]):
            acc = 0.0
            for c in range(3):
                acc += w[i, c] * filtered[c, j]
            rows[i, j] = acc
    for i in range(filtered.shape[0]):
        for j in range(filtered.shape[1]):
            any_set = any_set or filtered[i, j] != 0.0
    return any_set
