"""The paper's reduced-dimension observer (Section 2.1.2, Appendix A.2), with the affine terms it omits.

zeta = w_hat - L y with w = [vz_p, z_p] and y = [vz, z]; zeta' = F zeta + G y + H u + c, so y is never
differentiated. L from the dual LQR (python-control); each sample interval discretised exactly with a
first-order hold of the drive.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from companion.estimators import DT_KEY_SCALE, MIN_DT_S, Estimate, finite_samples, known_inputs, vertical_inputs
from companion.model import NominalModel, ObserverParams
from flightcore.records import Telemetry


def _foh_matrices(f: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Phi, Gamma0, Gamma1 so that x(dt) = Phi x0 + Gamma0 v0 + Gamma1 (v1 - v0) / dt for v linear in time."""
    n = f.shape[0]
    m = np.zeros((3 * n, 3 * n))
    m[:n, :n] = f
    m[:n, n : 2 * n] = np.eye(n)
    m[n : 2 * n, 2 * n :] = np.eye(n)
    e = scipy.linalg.expm(m * dt)
    return e[:n, :n], e[:n, n : 2 * n], e[:n, 2 * n :]


def observer_matrices(model: NominalModel) -> dict[str, np.ndarray]:
    """Partitioned vertical model, y = [vz, z], w = [vz_p, z_p], inputs ``known_inputs``.

    The paper's A.2 matrices plus the affine terms it omits (gravity, the spring preload k_p l_b) and the
    nominal still-air drag, as extra known inputs. The payload's drag uses the UAV's vertical speed.
    """
    m, mp, k, c, lb, g = (
        model.uav_mass_kg,
        model.payload_mass_kg,
        model.stiffness_n_m,
        model.damping_n_s_m,
        model.rest_length_m,
        model.g_m_s2,
    )
    kd_u, kd_p = model.drag_k
    return {
        "A11": np.array([[-c / m, -k / m], [1.0, 0.0]]),
        "A12": np.array([[c / m, k / m], [0.0, 0.0]]),
        "A21": np.array([[c / mp, k / mp], [0.0, 0.0]]),
        "A22": np.array([[-c / mp, -k / mp], [1.0, 0.0]]),
        "B1": np.array([[1.0 / m, k * lb / m - g, -kd_u / m], [0.0, 0.0, 0.0]]),
        "B2": np.array([[0.0, -k * lb / mp - g, -kd_p / mp], [0.0, 0.0, 0.0]]),
    }


def observer_gain(model: NominalModel, p: ObserverParams) -> np.ndarray:
    """L (2x2) from the dual LQR: K = lqr(A22^T, A12^T, Q, R), L = K^T; poles of A22 - L A12 are stable."""
    import control  # python-control's LQR; here, not at the top: it loads matplotlib (~1.3 s of CPU), which a
    # companion flying the Kalman filter (the default) would pay at every start

    mats = observer_matrices(model)
    k, _, _ = control.lqr(mats["A22"].T, mats["A12"].T, np.diag([p.q_vel, p.q_pos]), p.r * np.eye(2))
    return np.asarray(k).T


class ReducedOrderObserver:
    """The paper's RDO: zeta = w_hat - L y, zeta' = F zeta + G y + H u + c (never differentiates y)."""

    def __init__(self, model: NominalModel, params: ObserverParams, initial_zp_offset_m: float = 0.0) -> None:
        self.model = model
        mats = observer_matrices(model)
        self.L = observer_gain(model, params)
        L = self.L
        self.F = mats["A22"] - L @ mats["A12"]
        self.G = self.F @ L + mats["A21"] - L @ mats["A11"]
        self.H = mats["B2"] - L @ mats["B1"]
        self.poles = np.linalg.eigvals(self.F)
        self._cache: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._zeta: np.ndarray | None = None
        self._v_prev = np.zeros(2)
        self._t = -math.inf
        self._y = np.zeros(2)
        self._offset = initial_zp_offset_m

    def _drive(self, y: np.ndarray, u: float) -> np.ndarray:
        return self.G @ y + self.H @ known_inputs(u, y[0])

    def update(self, tel: Telemetry) -> Estimate | None:
        t = min(tel.vel_t_s, tel.pos_t_s)
        if not math.isfinite(t) or not math.isfinite(tel.thrust_t_s) or not finite_samples(tel):
            return None
        if t > self._t + MIN_DT_S:
            y = np.array([tel.vel_m_s[2], tel.pos_m[2]])
            u, _ = vertical_inputs(tel, self.model.g_m_s2)
            v = self._drive(y, u)
            if self._zeta is None:
                w0 = np.array([0.0, y[1] - self.model.rest_length_m - self.model.sag_m + self._offset])
                self._zeta = w0 - self.L @ y
            else:
                dt = t - self._t
                key = round(dt * DT_KEY_SCALE)
                mats = self._cache.get(key)
                if mats is None:
                    mats = self._cache[key] = _foh_matrices(self.F, key / DT_KEY_SCALE)
                phi, g0, g1 = mats
                self._zeta = phi @ self._zeta + g0 @ self._v_prev + g1 @ (v - self._v_prev) / dt
            self._v_prev, self._t, self._y = v, t, y
        if self._zeta is None:
            return None
        w = self._zeta + self.L @ self._y
        m = self.model
        fs = m.stiffness_n_m * (self._y[1] - w[1] - m.rest_length_m)
        return Estimate(self._t, float(w[1]), float(w[0]), float(self._y[1]), float(self._y[0]), 0.0, fs)
