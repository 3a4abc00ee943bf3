"""The Kalman filter bank on small dense arrays: several linear filters of one model stepped together.

``KalmanBank`` is the textbook filter (predict; update in Joseph form, as filterpy's ``KalmanFilter``). Its two
steps are compiled with numba (``cache=True``): on 5x5 arrays NumPy's per-call overhead, not arithmetic,
dominated (29 us per frame for the two-filter bank in NumPy calls, against 50 us for two filterpy filters before
that). ``companion.kalman.PayloadKalman`` is its one user.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _mm(a, b):  # noqa: ANN001, ANN202
    """a @ b as plain loops: on 5x5 arrays a BLAS call costs more than its arithmetic."""
    p, q = a.shape
    r = b.shape[1]
    out = np.zeros((p, r))
    for i in range(p):
        for k in range(q):
            aik = a[i, k]
            for j in range(r):
                out[i, j] += aik * b[k, j]
    return out


@njit(cache=True)
def _mv(a, v):  # noqa: ANN001, ANN202
    """a @ v (matrix times vector) as plain loops."""
    p, q = a.shape
    out = np.zeros(p)
    for i in range(p):
        acc = 0.0
        for k in range(q):
            acc += a[i, k] * v[k]
        out[i] = acc
    return out


@njit(cache=True)
def _predict(x, P, F, B, u, Q):  # noqa: ANN001, ANN202, N803
    """x_j <- F x_j + B u and P_j <- F P_j F^T + Q_j for every filter j of the bank (in place)."""
    bu = _mv(B, u)
    for j in range(x.shape[0]):
        x[j] = _mv(F, x[j]) + bu
        P[j] = _mm(_mm(F, P[j]), F.T) + Q[j]


@njit(cache=True)
def _update(x, P, z, R, H, eye):  # noqa: ANN001, ANN202, N803
    """Joseph-form update of every filter with measurement z (m,) of rows H (m, n) and covariance R (m, m), in
    place; returns the innovations (size, m), the inverses of their covariances (size, m, m) and the normalised
    innovations squared y^T S^-1 y (size,)."""
    size = x.shape[0]
    m = z.shape[0]
    ys = np.empty((size, m))
    sis = np.empty((size, m, m))
    nis = np.empty(size)
    for j in range(size):
        y = z - _mv(H, x[j])
        pht = _mm(P[j], H.T)
        si = np.linalg.inv(_mm(H, pht) + R)
        k = _mm(pht, si)
        x[j] = x[j] + _mv(k, y)
        i_kh = eye - _mm(k, H)
        P[j] = _mm(_mm(i_kh, P[j]), i_kh.T) + _mm(_mm(k, R), k.T)
        ys[j] = y
        sis[j] = si
        nis[j] = y @ _mv(si, y)
    return ys, sis, nis


@njit(cache=True)
def estimate_now(x, w, phi, gam, u, ahead):  # noqa: ANN001, ANN202
    """[z, vz, z_p, vz_p, F_gust] of the blend w x_0 + (1 - w) x_1 of a bank's two filters (x_0 for one),
    predicted ahead by (phi, gam) with the inputs u when ``ahead``."""
    xb = x[0].copy() if x.shape[0] == 1 else w * x[0] + (1.0 - w) * x[1]
    if ahead:
        xb = _mv(phi, xb) + _mv(gam, u)
    return xb[0], xb[1], xb[2], xb[3], xb[4]


class KalmanBank:
    """``size`` linear Kalman filters sharing their model (F, B, H, R) but not their process noise Q, stepped
    together: x' = F x + B u + w (cov Q_j), z = H x + v (cov R). ``x`` (size, n), ``P`` (size, n, n).

    After ``update``: ``y`` (size, m) the innovations, ``SI`` (size, m, m) the inverses of their covariances,
    ``nis`` (size,) the normalised innovations squared.
    The update is in Joseph form, as filterpy's ``KalmanFilter``.
    """

    __slots__ = ("x", "P", "y", "SI", "nis", "_eye")

    def __init__(self, size: int, n: int) -> None:
        self.x = np.zeros((size, n))
        self.P = np.broadcast_to(np.eye(n), (size, n, n)).copy()
        self.y = np.zeros((size, 0))
        self.SI = np.zeros((size, 0, 0))
        self.nis = np.zeros(size)
        self._eye = np.eye(n)

    @property
    def size(self) -> int:
        return self.x.shape[0]

    def predict(self, F: np.ndarray, B: np.ndarray, u: np.ndarray, Q: np.ndarray) -> None:  # noqa: N803
        _predict(self.x, self.P, F, B, u, Q)

    def update(self, z: np.ndarray, R: np.ndarray, H: np.ndarray) -> None:  # noqa: N803
        self.y, self.SI, self.nis = _update(self.x, self.P, z, R, H, self._eye)
