"""Estimators of the payload the companion cannot measure, from what an autopilot streams.

Both work on the vertical channel (z up): the payload's coordinate z_p couples to the rest of the vehicle only
through the UAV's vertical equation, so the paper's 12-output observer reduces exactly to y = [vz, z] (every
other column of its LQR gain is zero by the structure of A12; see docs/estimation.md).

- ``ReducedOrderObserver``: the paper's reduced-dimension observer (Section 2.1.2, Appendix A.2) in the form that
  never differentiates y, with the affine terms (gravity, spring preload) the printed matrices omit, its gain
  from LQR by duality (python-control), discretised exactly for each sample interval with a first-order hold.
- ``PayloadKalman``: a Kalman filter (filterpy) on [z, vz, z_p, vz_p, F_gust] that also uses the IMU's specific
  force and the commanded thrust, with the gust force on the UAV as an extended (random-walk) state. Samples are
  processed in timestamp order; the estimate is predicted forward to the frame time to undo the link latency.

Inputs are ``Telemetry`` frames only: no payload field exists there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import control
import numpy as np
import scipy.linalg
from filterpy.kalman import KalmanFilter

from companion.filters import GustGate, LowPass
from companion.model import KalmanParams, NominalModel, ObserverParams
from flightcore.records import Telemetry

DT_KEY_SCALE = 1e6
"""Discretisations are cached per sample interval rounded to a microsecond."""
MIN_DT_S = 1e-6
GUST_FORCE_INIT_STD_N = 5.0


@dataclass(frozen=True, slots=True)
class Estimate:
    """The companion's belief at time t_s (s). Heights in m (z up), velocities m/s, forces N."""

    t_s: float
    zp_m: float
    vzp_m_s: float
    z_m: float
    vz_m_s: float
    gust_force_n: float = 0.0
    spring_force_n: float = 0.0
    nis: float = 0.0
    """Normalised innovation squared of the last update (Kalman only; 0 for the observer)."""
    valid: bool = True
    gust_weight: float = 1.0
    """Gust activity (0 calm, 1 gust) of a two-filter Kalman estimator (1 for the other estimators)."""


class Estimator(Protocol):
    def update(self, tel: Telemetry) -> Estimate | None: ...


def finite_samples(tel: Telemetry) -> bool:
    """Whether every measured value an estimator uses is finite (a garbage sample is skipped, not ingested)."""
    vals = (*tel.pos_m, *tel.vel_m_s, *tel.att_rad, tel.thrust_n)
    if math.isfinite(tel.accel_t_s):
        vals = (*vals, *tel.accel_m_s2)
    return all(math.isfinite(v) for v in vals)


def vertical_inputs(tel: Telemetry, g_m_s2: float) -> tuple[float, float]:
    """Vertical thrust u = U1 cos(phi) cos(theta) (N) and world vertical acceleration a_z (m/s^2) of a frame."""
    ph, th = tel.att_rad[0], tel.att_rad[1]
    cph, sph, cth, sth = math.cos(ph), math.sin(ph), math.cos(th), math.sin(th)
    fx, fy, fz = tel.accel_m_s2
    a_z = -sth * fx + sph * cth * fy + cph * cth * fz - g_m_s2
    return tel.thrust_n * cph * cth, a_z


def _foh_matrices(f: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Phi, Gamma0, Gamma1 so that x(dt) = Phi x0 + Gamma0 v0 + Gamma1 (v1 - v0) / dt for v linear in time."""
    n = f.shape[0]
    m = np.zeros((3 * n, 3 * n))
    m[:n, :n] = f
    m[:n, n : 2 * n] = np.eye(n)
    m[n : 2 * n, 2 * n :] = np.eye(n)
    e = scipy.linalg.expm(m * dt)
    return e[:n, :n], e[:n, n : 2 * n], e[:n, 2 * n :]


def known_inputs(thrust_z_n: float, vz_m_s: float) -> np.ndarray:
    """The known input vector [vertical thrust (N), 1 (affine terms), vz |vz| (still-air drag)]."""
    return np.array([thrust_z_n, 1.0, vz_m_s * abs(vz_m_s)])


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


def kalman_model(model: NominalModel, p: KalmanParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous A, B and the net-force row H_N of x = [z, vz, z_p, vz_p, F_gust(, dF_gust/dt)].

    The UAV's vertical motion is driven by the measured acceleration (inputs [a_z, 1, vz |vz|]), not by the
    sampled thrust: between samples the thrust varies (the autopilot runs faster than the link) while the
    IMU and the thrust sample together give the instantaneous net force on the UAV,
    N = u - m (a_z + g) - k_u vz |vz| = f_s - F_gust, measured with row H_N (plus the preload k l_b).
    F_gust is a random walk, a first-order Gauss-Markov process (gust_force_tau_s > 0) or a critically damped
    second-order process (gust_force_omega_rad_s > 0, which adds its rate as a sixth state).
    """
    mp, k, c, lb, g = (
        model.payload_mass_kg,
        model.stiffness_n_m,
        model.damping_n_s_m,
        model.rest_length_m,
        model.g_m_s2,
    )
    beta = model.drag_ratio
    _, kd_p = model.drag_k
    n = 6 if p.gust_force_omega_rad_s > 0.0 else 5
    a = np.zeros((n, n))
    a[0, 1] = 1.0
    a[2, 3] = 1.0
    a[3, :5] = [k / mp, c / mp, -k / mp, -c / mp, beta / mp]
    if n == 6:
        w = p.gust_force_omega_rad_s
        a[4, 5] = 1.0
        a[5, 4], a[5, 5] = -w * w, -2.0 * w
    elif p.gust_force_tau_s > 0.0:
        a[4, 4] = -1.0 / p.gust_force_tau_s
    b = np.zeros((n, 3))
    b[1] = [1.0, 0.0, 0.0]
    b[3] = [0.0, -k * lb / mp - g, -kd_p / mp]
    h_net = np.zeros(n)
    h_net[:5] = [k, c, -k, -c, -1.0]
    return a, b, h_net


def _discretise(a: np.ndarray, b: np.ndarray, qc: np.ndarray, dt: float) -> tuple[np.ndarray, ...]:
    """Exact ZOH discretisation (Phi, Gamma) and Van Loan's process-noise covariance Qd."""
    n, nu = b.shape
    m = np.zeros((n + nu, n + nu))
    m[:n, :n], m[:n, n:] = a, b
    e = scipy.linalg.expm(m * dt)
    vl = np.zeros((2 * n, 2 * n))
    vl[:n, :n], vl[:n, n:], vl[n:, n:] = -a, qc, a.T
    ev = scipy.linalg.expm(vl * dt)
    phi = ev[n:, n:].T
    qd = phi @ ev[:n, n:]
    return e[:n, :n], e[:n, n:], 0.5 * (qd + qd.T)


class PayloadKalman:
    """Kalman filter of the payload from position, velocity, IMU specific force, attitude and thrust.

    With ``calm_gust_force_psd`` > 0 two such filters run on the same samples, differing only in the gust
    force's intensity: a fast one (``gust_force_psd``) that follows a gust, and a calm one that, with little gust
    power, reads a payload swinging at its spring frequency as the payload (the fast one cannot tell that swing
    from a gust force at the same frequency). The estimate is the fast filter's in a gust and the calm one's in
    calm air (``_blend``). The likelihood of the two does not tell them apart: in a gust the calm one explains
    the data as well, with a worse payload estimate.
    """

    def __init__(self, model: NominalModel, params: KalmanParams, initial_zp_offset_m: float = 0.0) -> None:
        self.model = model
        self.p = params
        self.A, self.B, self.H_net = kalman_model(model, params)
        self.n = n = self.A.shape[0]
        gust_psds = [params.gust_force_psd]
        if params.calm_gust_force_psd > 0.0:
            gust_psds.append(params.calm_gust_force_psd)
        self.Qcs = []
        for psd in gust_psds:
            q = [0.0, params.uav_accel_psd, 0.0, params.payload_accel_psd, psd]
            if n == 6:
                q = [*q[:4], 0.0, psd]
            self.Qcs.append(np.diag(q))
        self.kfs = [KalmanFilter(dim_x=n, dim_z=3, dim_u=3) for _ in self.Qcs]
        self.kf = self.kfs[0]
        self.gust_gate = GustGate(params.gust_detect_n, params.gust_release_s)
        self.f_slow = LowPass(params.gust_washout_s)
        self.gust_weight = 1.0
        self._blend_t = -math.inf
        self.restarts = 0
        """Restarts on a jump in the samples' time of more than ``max_gap_s`` (a link gap, a reboot, garbage)."""
        self._caches: list[dict[int, tuple[np.ndarray, ...]]] = [{} for _ in self.kfs]
        self._e = np.eye(n)
        self._t = -math.inf
        self._u = known_inputs(0.0, 0.0)
        self._seen = {"pos": -math.inf, "vel": -math.inf, "acc": -math.inf}
        self._started = False
        self._offset = initial_zp_offset_m
        self.nis = 0.0
        self.outliers = 0
        self.late_samples = 0
        self.rejected_samples = 0

    def _mats(self, dt: float, model: int = 0) -> tuple[np.ndarray, ...]:
        key = round(dt * DT_KEY_SCALE)
        cache = self._caches[model]
        mats = cache.get(key)
        if mats is None:
            if len(cache) > 4096:
                cache.clear()
            mats = cache[key] = _discretise(self.A, self.B, self.Qcs[model], key / DT_KEY_SCALE)
        return mats

    def _start(self, tel: Telemetry) -> None:
        m, p = self.model, self.p
        z = tel.pos_m[2]
        x0 = [z, tel.vel_m_s[2], z - m.rest_length_m - m.sag_m + self._offset, 0.0, 0.0, 0.0]
        p0 = [
            p.pos_std_m**2,
            p.vel_std_m_s**2,
            p.init_payload_std_m**2,
            0.5**2,
            GUST_FORCE_INIT_STD_N**2,
            1.0,
        ]
        for kf in self.kfs:
            kf.x = np.array(x0[: self.n])
            kf.P = np.diag(p0[: self.n])
        self._t = min(tel.pos_t_s, tel.vel_t_s)
        self._seen = {"pos": -math.inf, "vel": -math.inf, "acc": -math.inf}
        self.gust_gate = GustGate(p.gust_detect_n, p.gust_release_s)
        self.f_slow = LowPass(p.gust_washout_s)
        self._blend_t = -math.inf
        self._started = True

    def _predict_to(self, t: float) -> None:
        dt = t - self._t
        if dt > MIN_DT_S:
            for j, kf in enumerate(self.kfs):
                phi, gam, qd = self._mats(dt, j)
                kf.predict(u=self._u, B=gam, F=phi, Q=qd)
            self._t = t

    def _update(self, y: np.ndarray, r_mat: np.ndarray, h: np.ndarray) -> None:
        for kf in self.kfs:
            kf.update(y, R=r_mat, H=h)
        innov = np.atleast_1d(self.kf.y)
        self.nis = float(innov @ np.atleast_2d(self.kf.SI) @ innov)

    def _blend(self, t_s: float) -> np.ndarray:
        """The state estimate: the gust filter's in a gust, the calm filter's in calm air, weighted by the gust
        activity the gust filter's force shows; while it is high the calm filter is restarted from the gust
        filter, so it takes over from a good state when the air calms."""
        if len(self.kfs) == 1:
            return self.kf.x
        dt = t_s - self._blend_t if math.isfinite(self._blend_t) else 0.0
        self._blend_t = t_s
        fast, calm = self.kfs
        f = float(fast.x[4])
        w = self.gust_gate(f - self.f_slow(f, dt), dt)
        if w >= self.p.gust_hold_weight:
            calm.x, calm.P = fast.x.copy(), fast.P.copy()
        self.gust_weight = w
        return w * fast.x + (1.0 - w) * calm.x

    def update(self, tel: Telemetry) -> Estimate | None:
        if not (math.isfinite(tel.pos_t_s) and math.isfinite(tel.vel_t_s) and math.isfinite(tel.thrust_t_s)):
            return None
        if not finite_samples(tel):
            self.rejected_samples += 1
            return None
        if not self._started:
            self._start(tel)
        elif abs(min(tel.pos_t_s, tel.vel_t_s) - self._t) > self.p.max_gap_s:
            # nothing to predict across (and an exponential of a huge interval overflows): start again
            self.restarts += 1
            self._start(tel)
        u_now, a_z = vertical_inputs(tel, self.model.g_m_s2)
        p = self.p
        rows: list[tuple[float, np.ndarray, float, float]] = []  # (t, H row, y - offset, variance)
        for key, ts in (("pos", tel.pos_t_s), ("vel", tel.vel_t_s), ("acc", tel.accel_t_s)):
            if ts < self._seen[key] - MIN_DT_S:  # older than what we already used: arrived out of order
                self.late_samples += 1
        if tel.pos_t_s > self._seen["pos"]:
            self._seen["pos"] = tel.pos_t_s
            rows.append((tel.pos_t_s, self._e[0], tel.pos_m[2], p.pos_std_m**2))
        if tel.vel_t_s > self._seen["vel"]:
            self._seen["vel"] = tel.vel_t_s
            rows.append((tel.vel_t_s, self._e[1], tel.vel_m_s[2], p.vel_std_m_s**2))
        m = self.model
        vz = tel.vel_m_s[2]
        if math.isfinite(tel.accel_t_s) and tel.accel_t_s > self._seen["acc"]:
            self._seen["acc"] = tel.accel_t_s
            kd_u, _ = m.drag_k
            net = u_now - m.uav_mass_kg * (a_z + m.g_m_s2) - kd_u * vz * abs(vz)
            var = (m.uav_mass_kg * p.accel_std_m_s2) ** 2
            rows.append((tel.accel_t_s, self.H_net, net + m.stiffness_n_m * m.rest_length_m, var))
        t_ref = min(tel.pos_t_s, tel.vel_t_s)
        kept = [r for r in rows if abs(r[0] - t_ref) <= p.max_gap_s]  # a sample far from its frame's: garbage
        self.rejected_samples += len(rows) - len(kept)
        rows = sorted(kept, key=lambda r: r[0])
        i = 0
        while i < len(rows):
            t = rows[i][0]
            group = [r for r in rows[i:] if r[0] - t <= MIN_DT_S]
            i += len(group)
            if t < self._t - MIN_DT_S:
                self.late_samples += len(group)
                continue
            self._predict_to(t)
            h = np.array([r[1] for r in group])
            y = np.array([r[2] for r in group])
            r_mat = np.diag([r[3] for r in group])
            self._update(y, r_mat, h)
            if self.nis > p.innovation_gate:
                self.outliers += 1
        if math.isfinite(tel.accel_t_s):
            self._u = known_inputs(a_z, vz)
        # predict a copy forward to the frame time: the estimate is for now, not for when the samples were taken
        x = self._blend(tel.t_s)
        lag = tel.t_s - self._t
        if MIN_DT_S < lag <= p.max_gap_s:
            phi, gam, _ = self._mats(lag)
            x = phi @ x + gam @ self._u
        fs = m.stiffness_n_m * (x[0] - x[2] - m.rest_length_m) + m.damping_n_s_m * (x[1] - x[3])
        return Estimate(
            tel.t_s,
            float(x[2]),
            float(x[3]),
            float(x[0]),
            float(x[1]),
            float(x[4]),
            float(fs),
            self.nis,
            gust_weight=self.gust_weight,
        )
