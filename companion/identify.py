"""Online identification of the payload the vehicle carries: its spring and its mass, from thrust and IMU.

The net vertical force on the UAV that thrust and IMU give (``net_force``), N = u cos(phi) cos(theta)
- m (a_z + g) - k_u vz |vz|, is the attachment's pull f_s minus the gust force on the UAV. In still air, with the
attachment's damping neglected, the payload's equation gives

    f_s'' = k (a_z + g) - (k / m_p) f_s          (k stiffness, m_p payload mass, a_z the UAV's acceleration)

A state-variable filter lam^2 / (s + lam)^2 applied to N and to a_z + g gives f_s'' without differentiating
noise, and a regularised least squares with forgetting (information form) fits theta = [k, w^2, 2 zeta w] in

    y = F s^2 N = k F(a_z + g) - w^2 F N - 2 zeta w F s N

with the declared model as the prior (its weight from the declared uncertainty, never forgotten). Slow manoeuvres
pin the ratio k / w^2 = m_p (the payload follows the UAV: quasi-static data); the spring itself shows only when
the payload rings (after a gust, or the optional excitation at the take-off hold, ``companion.excitation``).
A gust breaks the equation (N is f_s minus the gust force): a sample whose residual exceeds ``gate_sigma`` times
the running residual level is not used, so gusts do not bias the fit.

The hover look: the first ``hover_window_s`` of frames, before the law acts, give the mass at once when the pull
holds still in them (the vehicle hangs quasi-statically: N / (a_z + g) is the payload's mass). A take-off flown on
a declared mass far from the real one rang the payload (0.5x case 1's: ten times off's acceleration, the model's
mismatch read by the Kalman filter as a moving gust force that the law acted on), and the fit above is sure of
the mass only seconds later; the companion starts on the hover look's mass instead (``companion.pipeline``).

Pure: state is the filters and the information matrix; time is each frame's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numba import njit

from companion.estimators import DT_KEY_SCALE, net_vertical_force, vertical_inputs
from companion.model import IdentifyParams, NominalModel
from flightcore.records import Telemetry

MAX_CACHED_INTERVALS = 256



def net_force(tel: Telemetry, m: NominalModel) -> tuple[float, float]:
    """Net vertical force on the UAV besides its weight and still-air drag (N) and its acceleration a_z + g
    (m/s^2), from one frame's thrust, attitude, IMU and velocity."""
    u, a_z = vertical_inputs(tel, m.g_m_s2)
    return net_vertical_force(u, a_z, tel.vel_m_s[2], m.uav_mass_kg, m.g_m_s2, m.drag_k[0]), a_z + m.g_m_s2


@dataclass(frozen=True, slots=True)
class Identified:
    """The identified payload and how sure of it the identifier is (relative 1-sigma of each)."""

    mass_kg: float
    stiffness_n_m: float
    mass_rel_std: float
    stiffness_rel_std: float
    samples: int
    rejected: int


def _svf(lam: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """ZOH discretisation (Phi, Gamma) of the filter lam^4 / (s + lam)^4 in the states (F u, s F u, s^2 F u,
    s^3 F u): the third derivative is a state, so the samples' steps do not pass into it."""
    a = np.zeros((5, 5))
    a[0, 1] = a[1, 2] = a[2, 3] = 1.0
    a[3, :] = [-lam**4, -4.0 * lam**3, -6.0 * lam**2, -4.0 * lam, lam**4]
    e = scipy.linalg.expm(a * dt)
    return e[:4, :4], e[:4, 4]


def _noise_moments(phi: np.ndarray, gam: np.ndarray) -> np.ndarray:
    """E[(s F n)^2], E[(s F n)(s^2 F n)], E[(s F n)(s^3 F n)] of the filter's states for unit white noise n per
    sample, with the trapezoidal hold of ``_step`` (the stationary covariance of the filter and the held sample)."""
    a = np.zeros((5, 5))
    a[:4, :4] = phi
    a[:4, 4] = 0.5 * gam
    b = np.zeros(5)
    b[:4] = 0.5 * gam
    b[4] = 1.0
    cov = scipy.linalg.solve_discrete_lyapunov(a, np.outer(b, b))
    return np.array([cov[1, 1], cov[1, 2], cov[1, 3]])


# the identifier's numeric state, one float array (``_step``)
F0, A0, PREV_N, PREV_A, R2, Y2, SXX, SXY, SINCE, CLEAN, N_MEAN, A_MEAN, INFO, ETA, THETA, MASS_S, SAMPLES, REJECTED = (
    0, 4, *range(8, 24))
FLOOR, RATE2, RATE_FLOOR, QUIET = 24, 25, 26, 27
X2L = 28
WARM_WINDOWS = 3.0
"""The noise floors start this many quiet windows after the filters' settling (their averages start at 0)."""
N_STATE = 29
MIN_HOVER_FRAMES = 5
"""Fewer frames than this in the hover look say nothing."""
HOVER_SPREAD_SIGMAS = 2.0
"""The hover look's uncertainty from the pull's spread: a payload ringing in the window biases the mean by up to
about its amplitude's pull, twice the spread's RMS over part of a period."""
SNR_MARGIN = 2.0
"""A sample counts for the spring by 1 - SNR_MARGIN x the noise's share of the regressor's power over the last
quiet window (that power fluctuates: pure noise often reaches 1.5 x its mean over a window)."""


@njit(cache=True)
def _step(st, phi, gam, noise, n_force, a_g, dt, prior, k):  # noqa: ANN001, ANN202, PLR0915
    """One frame of ``PayloadIdentifier`` on its state array ``st`` (in place): the filters, the gust gate, the
    mass means and the regularised fit. ``prior`` = (info00, info01, info11, eta0, eta1) of the declared model;
    ``k`` = (gate_window_s, gate_rel_residual, min_residual, settle_s, gate_hold_s, mass_window_s, forget_s,
    declared mass). Returns whether the sample was used."""
    (gate_window, gate_rel, min_res, settle, hold, mass_window, forget_s, m_decl, c_over_m, w2_lo, w2_hi,
     floor_rise_s, floor_mult, quiet_window, m_uav) = k
    # both filters see the mean of the interval's end samples (a trapezoidal hold): the equation then holds
    # on the filtered signals to about 1 % in free ringing, against 25 % with a zero-order hold
    n_mid = 0.5 * (n_force + st[PREV_N])
    a_mid = 0.5 * (a_g + st[PREV_A])
    st[PREV_N], st[PREV_A] = n_force, a_g
    f = phi @ st[F0:F0 + 4] + gam * n_mid
    a = phi @ st[A0:A0 + 4] + gam * a_mid
    st[F0:F0 + 4] = f
    st[A0:A0 + 4] = a
    st[SINCE] += dt
    m_p = st[N_MEAN] / st[A_MEAN] if st[MASS_S] > 0.0 and st[A_MEAN] > 0.0 else m_decl
    # y = w^2 x0 with the declared damping's term moved to the left: the damping is the vehicle's, not fitted
    # (fitted with w^2 it trades off against it wherever the law keeps the payload from ringing)
    x0 = m_p * a[1] - f[1]
    y = f[3] + c_over_m * f[2]
    # the equation's best fit over the last gate_window_s, whatever the model: a gust breaks the equation
    # (what no (w^2, c / m_p) explains is of the order of the signal), a wrong declared model does not
    al = 1.0 - math.exp(-dt / gate_window)
    st[SXX] += al * (x0 * x0 - st[SXX])
    st[SXY] += al * (x0 * y - st[SXY])
    st[Y2] += al * (y * y - st[Y2])
    local_w2 = st[SXY] / st[SXX] if st[SXX] > 0.0 else 0.0
    st[R2] = max(st[Y2] - st[SXY] * local_w2, 0.0)
    # the noise floor: the lowest residual lately (it rises slowly, falls at once), so that noisy telemetry is
    # judged against its own noise, not against the noise-free equation
    # (from the level reached once the filters and averages have settled: their start at rest is no floor)
    # a floor counts once it has seen floor_rise_s of data: until then it is only the lowest of a few samples
    warm = st[SINCE] < settle + WARM_WINDOWS * quiet_window
    known = 1.0 if st[SINCE] >= settle + WARM_WINDOWS * quiet_window + floor_rise_s else 0.0
    st[FLOOR] = st[R2] if warm else min(st[FLOOR] * math.exp(dt / floor_rise_s), st[R2])
    clean = st[R2] <= gate_rel * gate_rel * st[Y2] + known * floor_mult * floor_mult * st[FLOOR] + min_res * min_res
    st[CLEAN] = st[CLEAN] + dt if clean else 0.0
    # quiet: the pull's rate at its own noise floor (nothing rings, no gust pushes): with noisy telemetry the
    # equation's fit is rarely clean, but the pull's mean is the payload's weight whenever all is quiet
    aq = 1.0 - math.exp(-dt / quiet_window)
    st[RATE2] += aq * (f[1] * f[1] - st[RATE2])
    st[X2L] += aq * (x0 * x0 - st[X2L])
    st[RATE_FLOOR] = st[RATE2] if warm else min(st[RATE_FLOOR] * math.exp(dt / floor_rise_s), st[RATE2])
    quiet = known > 0.0 and st[RATE2] <= floor_mult * floor_mult * st[RATE_FLOOR] + min_res * min_res
    st[QUIET] = st[QUIET] + dt if quiet else 0.0
    if st[SINCE] < settle or (st[CLEAN] < hold and st[QUIET] < hold):
        st[REJECTED] += 1.0
        return False
    # the mass: sums of pull and acceleration over the used samples, forgotten over mass_window (no prior:
    # the first seconds of data outweigh any declared value)
    be = math.exp(-dt / mass_window)
    st[N_MEAN] = be * st[N_MEAN] + n_force * dt
    st[A_MEAN] = be * st[A_MEAN] + a_g * dt
    st[MASS_S] = be * st[MASS_S] + dt
    if st[CLEAN] < hold:  # quiet only: nothing for the spring's fit
        return True
    # the spring only from a local fit within the range the identification may reach (the payload on the
    # ground or a thrust at its limit fit some other "spring")
    if not w2_lo <= local_w2 <= w2_hi:
        return True
    w = 1.0 / (st[R2] + min_res * min_res)
    lam = math.exp(-dt / forget_s)
    # information form with forgetting of the data only (the prior is never forgotten)
    # the IMU's noise enters both sides of the equation (N holds -m a_z: x0 gets (m_p + m) s F n, y gets
    # -m s^3 F n) and biases w^2 up, towards the noise's own ratio (~180 1/s^2 at 50 Hz): a sample counts by
    # its share of signal over that noise, and the noise's moments (``noise``: the filter's response to the
    # declared white noise) are taken off it (bias-compensated least squares)
    m_sum = m_p + m_uav
    nxx = m_sum * m_sum * noise[0]
    nxy = -m_uav * m_sum * (noise[2] + c_over_m * noise[1])
    share = max(0.0, 1.0 - SNR_MARGIN * nxx / st[X2L]) if st[X2L] > 0.0 else 1.0
    w *= share
    st[INFO] = max(lam * (st[INFO] - prior[0]) + prior[0] + w * (x0 * x0 - nxx), prior[0])
    st[ETA] = lam * (st[ETA] - prior[1]) + prior[1] + w * (x0 * y - nxy)
    st[THETA] = st[ETA] / st[INFO]
    st[SAMPLES] += 1.0
    return True


class PayloadIdentifier:
    """Identifies (m_p, k) from the frames (``update``), the declared model as prior (``IdentifyParams``)."""

    def __init__(self, model: NominalModel, p: IdentifyParams) -> None:
        self.model = model
        self.p = p
        self._st = np.zeros(N_STATE)
        self._configure(model.payload_mass_kg, p.mass_rel_std)
        self._t = -math.inf
        self._g, self._m_uav, self._kd_u = model.g_m_s2, model.uav_mass_kg, model.drag_k[0]
        self._mats: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._hover_t0 = math.nan
        self._hover_sums = [0, 0.0, 0.0, 0.0]
        """Frames, sum of N, of N^2 and of a_z + g over the hover look (``hover_window_s``)."""
        self.hover: tuple[float, float] | None = None
        """The hover look's payload mass (kg) and relative 1-sigma (None: none, or not yet)."""
        self.hover_pending = p.hover_window_s > 0.0
        """The hover look is still open (its window has not ended)."""

    def _configure(self, mass_kg: float, mass_rel_std: float) -> None:
        """The fit's prior and constants for a payload of ``mass_kg`` known to ``mass_rel_std`` (the declared
        one, or the hover look's): the prior's w^2 = k / m_p from the declared stiffness. Only before the fit
        has data (the prior's information is reset)."""
        model, p = self.model, self.p
        w2 = model.stiffness_n_m / mass_kg
        c_m = model.damping_n_s_m / mass_kg
        # prior information: w^2 with the relative uncertainties of the declared stiffness and of the mass
        i00 = 1.0 / (w2 * math.hypot(p.stiffness_rel_std, mass_rel_std)) ** 2
        self._prior = (i00, i00 * w2)
        self._k = (p.gate_window_s, p.gate_rel_residual, p.min_residual_n_s2, p.settle_s, p.gate_hold_s,
                   p.mass_window_s, p.forget_s, mass_kg, c_m, w2 * p.min_ratio / p.max_ratio,
                   w2 * p.max_ratio / p.min_ratio, p.noise_floor_rise_s, p.noise_floor_factor, p.quiet_window_s,
                   model.uav_mass_kg)
        st = self._st
        st[INFO], st[ETA], st[THETA] = i00, i00 * w2, w2

    def _hover_look(self, t: float, n_force: float, a_g: float) -> None:
        """Sum the frames of the first ``hover_window_s``; at its end, the payload's mass N / (a_z + g) if the pull
        held still (its spread beyond the IMU's noise counts against it), within the identification's range of
        the declared mass (none if the pull is not positive: on the ground)."""
        if math.isnan(self._hover_t0):
            self._hover_t0 = t
        p = self.p
        acc = self._hover_sums
        if t - self._hover_t0 < p.hover_window_s:
            acc[0] += 1
            acc[1] += n_force
            acc[2] += n_force * n_force
            acc[3] += a_g
            return
        self.hover_pending = False
        n = acc[0]
        if n < MIN_HOVER_FRAMES or acc[1] <= 0.0 or acc[3] <= 0.0:
            return
        mean_n = acc[1] / n
        noise_var = (self._m_uav * p.accel_noise_std_m_s2) ** 2
        excess = math.sqrt(max(0.0, acc[2] / n - mean_n * mean_n - noise_var))
        m0 = self.model.payload_mass_kg
        mass = min(max(acc[1] / acc[3], p.min_ratio * m0), p.max_ratio * m0)
        rel = math.hypot(p.hover_rel_std, HOVER_SPREAD_SIGMAS * excess / mean_n,
                         math.sqrt(noise_var / n) / mean_n)
        self.hover = (mass, rel)
        if rel < p.mass_rel_std and self._st[MASS_S] == 0.0:
            self._configure(mass, rel)

    @property
    def samples(self) -> int:
        return int(self._st[SAMPLES])

    @property
    def rejected(self) -> int:
        return int(self._st[REJECTED])

    @property
    def theta(self) -> np.ndarray:
        """[w^2 (1/s^2)] as fitted."""
        return self._st[THETA:THETA + 1].copy()

    def _svf_mats(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The filter's discretisation for a sample interval and its response to the IMU's noise (cached per
        microsecond, as the Kalman filter's)."""
        key = round(dt * DT_KEY_SCALE)
        if len(self._mats) > MAX_CACHED_INTERVALS:
            self._mats.clear()
        phi, gam = _svf(self.p.svf_rad_s, key / DT_KEY_SCALE)
        noise = _noise_moments(phi, gam) * self.p.accel_noise_std_m_s2**2
        mats = self._mats[key] = (np.ascontiguousarray(phi), np.ascontiguousarray(gam), noise)
        return mats

    def update(self, tel: Telemetry) -> None:
        """Take one frame (``result`` gives the identification so far)."""
        if not math.isfinite(tel.accel_t_s):
            return
        u, a_z = vertical_inputs(tel, self._g)
        a_g = a_z + self._g
        n_force = net_vertical_force(u, a_z, tel.vel_m_s[2], self._m_uav, self._g, self._kd_u)
        if not (math.isfinite(n_force) and math.isfinite(a_g)):
            return
        t = tel.t_s
        if self.hover_pending:
            self._hover_look(t, n_force, a_g)
        dt = t - self._t
        st = self._st
        if not (0.0 < dt <= self.p.max_gap_s):
            # (re)start the filters at rest on this sample: no transient from zero
            st[F0:F0 + 4] = (n_force, 0.0, 0.0, 0.0)
            st[A0:A0 + 4] = (a_g, 0.0, 0.0, 0.0)
            st[PREV_N], st[PREV_A], st[SINCE], st[CLEAN] = n_force, a_g, 0.0, 0.0
            self._t = t
            return
        self._t = t
        key = round(dt * DT_KEY_SCALE)
        mats = self._mats.get(key)
        if mats is None:
            mats = self._svf_mats(dt)
        _step(st, mats[0], mats[1], mats[2], n_force, a_g, dt, self._prior, self._k)

    def result(self) -> Identified | None:
        """Mass from the used samples' mean pull over mean acceleration (quasi-static: robust, quick), the hover
        look's until those exist; stiffness = mass x the fitted w^2; each within [min_ratio, max_ratio] of the
        declared value."""
        st = self._st
        hov = self.hover
        if st[MASS_S] == 0.0 and hov is None:
            return None
        p = self.p
        m0, k0 = self.model.payload_mass_kg, self.model.stiffness_n_m
        w2 = float(st[THETA])
        var_w2 = 1.0 / st[INFO]
        if st[MASS_S] > 0.0:
            # (the hover look's mass is not mixed in: an IMU bias biases it, 2.4 % in a realistic case 2 flight,
            # and the stiffness made of it; the fit's own mass replaces it once it has data)
            m = st[N_MEAN] / st[A_MEAN] if st[A_MEAN] > 0.0 else m0
            # the mean pull over mean acceleration settles within a few spring periods of clean data
            sm = p.mass_rel_std * min(1.0, p.mass_settle_s / st[MASS_S])
        else:
            m, sm = hov  # type: ignore[misc]
        sk = math.hypot(sm, math.sqrt(var_w2) / max(w2, 1e-9))
        lo, hi = p.min_ratio, p.max_ratio
        return Identified(min(max(m, lo * m0), hi * m0), min(max(m * w2, lo * k0), hi * k0), sm, sk,
                          int(st[SAMPLES]), int(st[REJECTED]))
