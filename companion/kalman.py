"""The payload Kalman filter: [z, vz, z_p, vz_p, F_gust] from position, velocity, IMU, attitude and thrust.

The filters themselves (``KalmanBank``, compiled) are in ``companion.kalman_bank``; this module holds the payload's
model, the samples' bookkeeping and the blend of a fast and a calm filter.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from companion.estimators import (
    DT_KEY_SCALE,
    MIN_DT_S,
    Estimate,
    finite_samples,
    known_inputs,
    net_vertical_force,
    vertical_inputs,
)
from companion.filters import GustGate, LowPass
from companion.kalman_bank import KalmanBank, estimate_now
from companion.model import KalmanParams, NominalModel
from companion.swing import SwingMeter
from flightcore.records import Telemetry

GUST_FORCE_INIT_STD_N = 5.0
PAYLOAD_VEL_INIT_STD_M_S = 0.5
"""Prior 1-sigma of the payload's vertical velocity at a start (m/s)."""
X_Z, X_VZ, X_ZP, X_VZP, X_GUST = range(5)
"""State indices (``kalman_model``): the UAV's height and velocity, the payload's, the gust force."""
ROW_POS, ROW_VEL, ROW_NET = range(3)
"""Measurement kinds: height, vertical velocity, net vertical force on the UAV (``kalman_model``'s H_N)."""


def _sample_time(row: tuple[float, int, float]) -> float:
    return row[0]


def kalman_model(model: NominalModel, p: KalmanParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous A, B and the net-force row H_N of x = [z, vz, z_p, vz_p, F_gust(, dF_gust/dt)].

    The UAV's vertical motion is driven by the measured acceleration (inputs [a_z, 1, vz |vz|]), not by the
    sampled thrust: between samples the thrust varies (the autopilot runs faster than the link) while the
    IMU and the thrust sample together give the instantaneous net force on the UAV,
    N = u - m (a_z + g) - k_u vz |vz| = f_s - F_gust, measured with row H_N (plus the preload k l_b).
    F_gust is a random walk, a first-order Gauss-Markov process (gust_force_tau_s > 0) or a critically damped
    second-order process (gust_force_omega_rad_s > 0, which adds its rate as a sixth state). With
    accel_bias_std_m_s2 > 0 the accelerometer's vertical bias b is the last state: the UAV accelerates at a_z - b
    and the measured net force reads N - m b.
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
    n = (6 if p.gust_force_omega_rad_s > 0.0 else 5) + (p.accel_bias_std_m_s2 > 0.0)
    a = np.zeros((n, n))
    a[0, 1] = 1.0
    a[2, 3] = 1.0
    a[3, :5] = [k / mp, c / mp, -k / mp, -c / mp, beta / mp]
    if p.gust_force_omega_rad_s > 0.0:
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
    if p.accel_bias_std_m_s2 > 0.0:
        a[1, n - 1] = -1.0
        h_net[n - 1] = -model.uav_mass_kg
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
        self._kd_u = model.drag_k[0]
        self.p = params
        self.A, self.B, self.H_net = kalman_model(model, params)
        self.n = n = self.A.shape[0]
        gust_psds = [params.gust_force_psd]
        if params.calm_gust_force_psd > 0.0:
            gust_psds.append(params.calm_gust_force_psd)
        self.Qcs = []
        for psd in gust_psds:
            q = [0.0, params.uav_accel_psd, 0.0, params.payload_accel_psd, psd]
            if params.gust_force_omega_rad_s > 0.0:
                q = [*q[:4], 0.0, psd]
            if params.accel_bias_std_m_s2 > 0.0:
                q.append(params.accel_bias_psd)
            self.Qcs.append(np.diag(q))
        self.bank = KalmanBank(len(self.Qcs), n)
        """Filter 0 is the fast (gust) one, filter 1 (if any) the calm one."""
        self.gust_gate, self.f_slow = self._gust_detector(params)
        self.swing = SwingMeter(params.swing)
        self.gust_weight = 1.0
        self._blend_t = -math.inf
        self.restarts = 0
        """Restarts on a jump in the samples' time of more than ``max_gap_s`` (a link gap, a reboot, garbage)."""
        self._cache: dict[int, tuple[np.ndarray, ...]] = {}
        self._row_cache: dict[tuple[int, ...], tuple[np.ndarray, np.ndarray]] = {}
        self._e = np.eye(n)
        self._no_input = np.zeros((n, self.B.shape[1]))
        self._t = -math.inf
        self._u = known_inputs(0.0, 0.0)
        self._u_t = -math.inf
        """The time of the IMU sample ``_u`` holds."""
        self._seen = (-math.inf, -math.inf, -math.inf)
        self._started = False
        self._offset = initial_zp_offset_m
        self.nis = 0.0
        self.outliers = 0
        self.late_samples = 0
        self.rejected_samples = 0

    @staticmethod
    def _gust_detector(p: KalmanParams) -> tuple[GustGate, LowPass]:
        """A fresh gust gate and the washout of its force (at start and at every restart)."""
        gate = GustGate(p.gust_detect_n, p.gust_release_s, p.gust_detect_ratio, p.gust_detect_memory_s)
        return gate, LowPass(p.gust_washout_s)
    def set_model(self, model: NominalModel) -> None:
        """Estimate on from now with this model (an identified payload), without a jump in what the filters
        explain: the static "gust force" that the old model's mismatch left (the detector's washed-out part) is
        moved into the spring, the payload's position following the spring's pull under the new stiffness.
        The discretisations are recomputed, and the payload's and the gust force's covariances start again from
        their priors (uncorrelated): what the filter was sure of about them it had learnt through the old model.
        Kept, they left it sure of a payload it had got wrong: a spring declared 23 % soft and identified after a
        gust (realistic sensors, case 1 seed 302) rang on, its swing taken for a gust force the law held the UAV
        against, the payload's acceleration 3.5x off's, against 2.2x with the priors (docs/estimation.md)."""
        old, self.model = self.model, model
        self._kd_u = model.drag_k[0]
        self.A, self.B, self.H_net = kalman_model(model, self.p)
        self._cache.clear()
        self._row_cache.clear()
        f_static = self.f_slow.y if math.isfinite(self.f_slow.y) else 0.0
        x = self.bank.x
        rate = x[:, X_VZ] - x[:, X_VZP]
        pull = (old.stiffness_n_m * (x[:, X_Z] - x[:, X_ZP] - old.rest_length_m) + old.damping_n_s_m * rate
                - f_static)
        x[:, X_ZP] = x[:, X_Z] - model.rest_length_m - (pull - model.damping_n_s_m * rate) / model.stiffness_n_m
        x[:, X_GUST] -= f_static
        if math.isfinite(self.f_slow.y):
            self.f_slow.y -= f_static
        self.swing = SwingMeter(self.p.swing)  # its window holds the old model's force, and a step now
        cov, prior = self.bank.P, self._prior_var()
        for i in (X_ZP, X_VZP, X_GUST):
            cov[:, i, :] = 0.0
            cov[:, :, i] = 0.0
            cov[:, i, i] = prior[i]

    def _mats(self, dt: float) -> tuple[np.ndarray, ...]:
        """Phi, Gamma (shared) and the filters' stacked Qd for a sample interval (cached per microsecond)."""
        key = round(dt * DT_KEY_SCALE)
        cache = self._cache
        mats = cache.get(key)
        if mats is None:
            if len(cache) > 4096:
                cache.clear()
            each = [_discretise(self.A, self.B, qc, key / DT_KEY_SCALE) for qc in self.Qcs]
            phi, gam = np.ascontiguousarray(each[0][0]), np.ascontiguousarray(each[0][1])
            mats = cache[key] = (phi, gam, np.stack([e[2] for e in each]))
        return mats

    def _prior_var(self) -> list[float]:
        """Each state's prior variance at a start (and, for the payload and the gust force, at a model change)."""
        p = self.p
        var = [p.pos_std_m**2, p.vel_std_m_s**2, p.init_payload_std_m**2, PAYLOAD_VEL_INIT_STD_M_S**2,
               GUST_FORCE_INIT_STD_N**2]
        if p.gust_force_omega_rad_s > 0.0:
            var.append(1.0)
        if p.accel_bias_std_m_s2 > 0.0:
            var.append(p.accel_bias_std_m_s2**2)
        return var

    def _start(self, tel: Telemetry) -> None:
        m, p = self.model, self.p
        z = tel.pos_m[2]
        x0 = [z, tel.vel_m_s[2], z - m.rest_length_m - m.sag_m + self._offset, 0.0, 0.0]
        x0 += [0.0] * (self.n - len(x0))  # the gust force's rate and the accelerometer's bias, if modelled
        self.bank.x[:] = x0
        self.bank.P[:] = np.diag(self._prior_var())
        self._t = min(tel.pos_t_s, tel.vel_t_s)
        self._seen = (-math.inf, -math.inf, -math.inf)
        self._u_t = -math.inf
        self.gust_gate, self.f_slow = self._gust_detector(p)
        self.swing = SwingMeter(p.swing)
        self._blend_t = -math.inf
        self._started = True

    def _predict_to(self, t: float, u_next: np.ndarray | None = None, t_next: float = math.nan) -> None:
        """Predict to t with the last IMU sample held, or (``u_next``, the IMU sample of time ``t_next`` >= t) with
        the two samples' straight line, whose mean over the step is its value at the step's midpoint."""
        dt = t - self._t
        if dt > MIN_DT_S:
            phi, gam, qd = self._mats(dt)
            u = self._u
            if u_next is not None and t_next - self._u_t > MIN_DT_S:
                frac = (0.5 * (self._t + t) - self._u_t) / (t_next - self._u_t)
                u = self._u + (u_next - self._u) * min(1.0, max(0.0, frac))
            self.bank.predict(phi, gam, u, qd)
            self._t = t

    def _rows(self, kinds: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
        """The measurement rows H and noise covariance R of a group of samples of these kinds (cached)."""
        hr = self._row_cache.get(kinds)
        if hr is None:
            p, m = self.p, self.model
            rows = {ROW_POS: self._e[0], ROW_VEL: self._e[1], ROW_NET: self.H_net}
            var = {ROW_POS: p.pos_std_m**2, ROW_VEL: p.vel_std_m_s**2,
                   ROW_NET: (m.uav_mass_kg * p.accel_std_m_s2) ** 2}
            hr = self._row_cache[kinds] = (np.array([rows[k] for k in kinds]), np.diag([var[k] for k in kinds]))
        return hr

    def _update(self, y: np.ndarray, r_mat: np.ndarray, h: np.ndarray) -> None:
        self.bank.update(y, r_mat, h)
        self.nis = float(self.bank.nis[0])

    def _blend(self, t_s: float) -> float:
        """The gust filter's weight in the state estimate: 1 in a gust, 0 in calm air, from the gust activity the
        gust filter's force shows; while it is high the calm filter is restarted from the gust filter, so it takes
        over from a good state when the air calms (``estimate_now`` blends). The swing meter's tone (a payload
        error the fast filter took for a gust) is left out of the detector's input, and once the air is calm with
        such an error still hidden the fast filter is restarted from the calm one."""
        bank = self.bank
        if bank.size == 1:  # one filter: no calm one to hand over to, and no meter (``swing_m`` stays 0)
            return 1.0
        m = self.model
        f = float(bank.x[0, X_GUST])
        self.swing.update(t_s, f, math.sqrt(m.stiffness_n_m / m.payload_mass_kg), m.stiffness_n_m)
        dt = t_s - self._blend_t if math.isfinite(self._blend_t) else 0.0
        self._blend_t = t_s
        slow = self.f_slow.y
        # the slow part learns from forces within the detector's threshold of it only: a gust far above it would
        # otherwise linger in the slow part and read as a gust of the other sign for several washouts after it
        lim = self.p.gust_detect_n
        f_in = f if not math.isfinite(slow) else min(slow + lim, max(slow - lim, f))
        tone = self.swing.tone_n if self.p.swing_in_detector else 0.0
        w = self.gust_gate(f - self.f_slow(f_in, dt) - tone, dt)
        if w >= self.p.gust_hold_weight:
            bank.x[1], bank.P[1] = bank.x[0], bank.P[0]
        elif w <= self.p.swing_resync_weight and self.swing.error_m > self.p.swing_resync_m:
            # calm air, and the fast filter still swings with a payload error it took for a gust: it starts again
            # from the calm filter, which read that swing as the payload, so the next gust starts from it
            bank.x[0], bank.P[0] = bank.x[1], bank.P[1]
            self.swing = SwingMeter(self.p.swing)
        self.gust_weight = w
        return w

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
        m, p = self.model, self.p
        u_now, a_z = vertical_inputs(tel, m.g_m_s2)
        pt, vt, at = tel.pos_t_s, tel.vel_t_s, tel.accel_t_s
        sp, sv, sa = self._seen
        # older than what we already used: arrived out of order
        self.late_samples += (pt < sp - MIN_DT_S) + (vt < sv - MIN_DT_S) + (at < sa - MIN_DT_S)
        rows: list[tuple[float, int, float]] = []  # (t, measurement kind ROW_POS/VEL/NET, y - offset)
        if pt > sp:
            sp = pt
            rows.append((pt, ROW_POS, tel.pos_m[2]))
        if vt > sv:
            sv = vt
            rows.append((vt, ROW_VEL, tel.vel_m_s[2]))
        vz = tel.vel_m_s[2]
        if math.isfinite(at) and at > sa:
            sa = at
            net = net_vertical_force(u_now, a_z, vz, m.uav_mass_kg, m.g_m_s2, self._kd_u)
            rows.append((at, ROW_NET, net + m.stiffness_n_m * m.rest_length_m))
        self._seen = (sp, sv, sa)
        t_ref = min(pt, vt)
        gap = p.max_gap_s
        kept = [r for r in rows if abs(r[0] - t_ref) <= gap]  # a sample far from its frame's: garbage
        self.rejected_samples += len(rows) - len(kept)
        kept.sort(key=_sample_time)
        new_imu = math.isfinite(at) and at > self._u_t + MIN_DT_S
        u_new = known_inputs(a_z, vz) if new_imu else self._u
        # the IMU sample's line from the previous one drives the steps up to it (``accel_first_order_hold``)
        u_line = u_new if (p.accel_first_order_hold and new_imu and math.isfinite(self._u_t)) else None
        i, n = 0, len(kept)
        while i < n:  # samples of one instant (within MIN_DT_S) are one update
            t = kept[i][0]
            j = i + 1
            while j < n and kept[j][0] - t <= MIN_DT_S:
                j += 1
            group, i = kept[i:j], j
            if t < self._t - MIN_DT_S:
                self.late_samples += len(group)
                continue
            self._predict_to(t, u_line if t <= at + MIN_DT_S else None, at)
            h, r_mat = self._rows(tuple(r[1] for r in group))
            self._update(np.array([r[2] for r in group]), r_mat, h)
            if self.nis > p.innovation_gate:
                self.outliers += 1
        if math.isfinite(at):
            self._u = known_inputs(a_z, vz)
            self._u_t = max(self._u_t, at)
        # predict a copy forward to the frame time: the estimate is for now, not for when the samples were taken
        w = self._blend(tel.t_s)
        lag = tel.t_s - self._t
        ahead = MIN_DT_S < lag <= p.max_gap_s
        phi, gam, _ = self._mats(lag) if ahead else (self._e, self._no_input, None)
        z, vz, zp, vzp, f_gust = estimate_now(self.bank.x, w, phi, gam, self._u, ahead)
        fs = m.stiffness_n_m * (z - zp - m.rest_length_m) + m.damping_n_s_m * (vz - vzp)
        return Estimate(tel.t_s, zp, vzp, z, vz, f_gust, fs, self.nis, gust_weight=self.gust_weight,
                        swing_m=w * self.swing.error_m)
