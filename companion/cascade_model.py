"""A linear model of ArduCopter's vertical GUIDED cascade with the payload on its spring, for the companion.

ArduCopter (AC_PosControl, GUIDED position + velocity + acceleration targets) turns the shaped vertical target
(q, q', q'': the held target moved towards within PSC_JERK_Z and WPNAV_ACCEL_Z) into thrust:

    a_t = q'' + Kv (q' - vz) + Kv Kp (q - z)     (PSC_VELZ_P, PSC_POSZ_P; the sqrt controller's linear range)
    dT  = Pa e + I,   I' = Ia e,   e = a_t - a   (PSC_ACCZ_P / _I: x 0.001 throttle per cm/s/s, x T_max in N)

dT being the thrust above the hover thrust. The UAV obeys m a = dT - (f_s - m_p g) + F and the payload
m_p a_p = f_s - m_p g + beta F, with the spring force f_s = k (z - z_p - l_b) and F the gust force on the UAV.
An acceleration target thus reaches the thrust only through Pa (3 N per m/s/s for the paper's vehicle against
its 2.64 kg on the sliding-mode autopilot), and the P terms pull the UAV back to the target's position and
velocity: a target whose position and velocity are not the integrals of its acceleration undoes its own
acceleration.

- ``CascadeGains``: the loop gains in SI from the autopilot's published parameters.
- ``CascadeInverse``: the exact inverse of the cascade. To make it deliver the thrust W (N) while the UAV follows
  a path, the target must lie o = s W / ((Pa s + Ia)(s^2 + Kv s + Kv Kp)) above that path; o, o', o'' come from
  one state-space filter, so the three are consistent, and the integrator then holds W - Pa (o'' + Kv o' + Kv Kp o).
- ``lqr_gain``: a state feedback u = -K x on x = [z, vz, z_p, vz_p, I, q, q', q'', F] (deviations from the
  nominal path), the input u being the target's jerk, so that the companion integrates the target it sends.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from companion.estimators import DT_KEY_SCALE
from companion.model import AutopilotModel, NominalModel

ACCZ_OUTPUT_SCALE = 0.001
"""ArduPilot's PSC_ACCZ PID works in cm/s/s and its output times 0.001 is throttle (0..1)."""
CM_PER_M = 100.0
N_STATES = 9
IZ, IVZ, IZP, IVZP, II, IQ, IQV, IQA, IF = range(N_STATES)
"""Indices of the feedback state: UAV height and rate, payload height and rate, the cascade's integrator (N),
the target offset and its two derivatives, the gust force on the UAV (N)."""


@dataclass(frozen=True)
class CascadeGains:
    """The vertical cascade's gains in SI and the shaping limits of its target."""

    accel_p_n_per_m_s2: float
    """Thrust (N) per m/s/s of acceleration error: PSC_ACCZ_P x 0.001 x 100 x T_max."""
    accel_i_n_per_m_s: float
    vel_p_1_s: float
    pos_p_1_s: float
    jerk_max_m_s3: float
    accel_max_m_s2: float

    @classmethod
    def from_autopilot(cls, ap: AutopilotModel, thrust_max_n: float) -> CascadeGains:
        n_per = ACCZ_OUTPUT_SCALE * CM_PER_M * thrust_max_n
        return cls(ap.PSC_ACCZ_P * n_per, ap.PSC_ACCZ_I * n_per, ap.PSC_VELZ_P, ap.PSC_POSZ_P, ap.PSC_JERK_Z,
                   ap.WPNAV_ACCEL_Z / CM_PER_M)

    def accel_target(self, q: float, qv: float, qa: float, z: float, vz: float) -> float:
        """The cascade's acceleration target (m/s/s) for the shaped target (q, q', q'') and the UAV at (z, vz)."""
        return qa + self.vel_p_1_s * (qv - vz) + self.vel_p_1_s * self.pos_p_1_s * (q - z)


class CascadeInverse:
    """Target offset (o, o', o'') above a path that makes the cascade deliver the thrust W (module docstring).

    ``update(w, dt)`` advances the filter over the interval since the last input (held constant over it, as the
    autopilot holds the target's acceleration) and returns the offset for the new input."""

    def __init__(self, g: CascadeGains) -> None:
        pa, ia, kv, kp = g.accel_p_n_per_m_s2, g.accel_i_n_per_m_s, g.vel_p_1_s, g.pos_p_1_s
        self.g = g
        den = np.polymul([pa, ia], [1.0, kv, kv * kp])
        d = den[1:] / den[0]  # s^3 + d0 s^2 + d1 s + d2; numerator s / den[0]
        self.a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-d[2], -d[1], -d[0]]])
        self.b = np.array([0.0, 0.0, 1.0])
        c = np.array([0.0, 1.0 / den[0], 0.0])  # controllable canonical form: o = x2 / den0
        self.rows = (c, c @ self.a, c @ self.a @ self.a)
        self.d_acc = float(c @ self.a @ self.b)
        """o'' = C A^2 x + C A B w (the filter has relative degree 2: o and o' do not see w directly)."""
        self.x = np.zeros(3)
        self.w = 0.0
        self._disc: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def reset(self) -> None:
        self.x[:] = 0.0
        self.w = 0.0

    def _discrete(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        key = round(dt * DT_KEY_SCALE)
        hit = self._disc.get(key)
        if hit is None:
            m = np.zeros((4, 4))
            m[:3, :3] = self.a * dt
            m[:3, 3] = self.b * dt
            e = scipy.linalg.expm(m)
            hit = self._disc[key] = (e[:3, :3], e[:3, 3])
        return hit

    def update(self, w: float, dt: float) -> tuple[float, float, float]:
        if dt > 0.0:
            ad, bd = self._discrete(dt)
            self.x = ad @ self.x + bd * self.w
        self.w = w
        r0, r1, r2 = self.rows
        return float(r0 @ self.x), float(r1 @ self.x), float(r2 @ self.x) + self.d_acc * w

    def integrator(self, o: tuple[float, float, float]) -> float:
        """What the cascade's integrator holds (N) while it delivers the last input through offset ``o``."""
        g = self.g
        kv, kp = g.vel_p_1_s, g.pos_p_1_s
        return self.w - g.accel_p_n_per_m_s2 * (o[2] + kv * o[1] + kv * kp * o[0])


def linear_model(g: CascadeGains, m: NominalModel, gust_tau_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of x' = A x + B u for the state of ``IZ``..``IF`` and u the target's jerk; the gust force is a
    first-order Markov process of correlation time ``gust_tau_s`` (uncontrollable: the gain on it is a
    feed-forward)."""
    n = N_STATES
    mu, mp, k, beta = m.uav_mass_kg, m.payload_mass_kg, m.stiffness_n_m, m.drag_ratio
    pa, ia, kv, kp = g.accel_p_n_per_m_s2, g.accel_i_n_per_m_s, g.vel_p_1_s, g.pos_p_1_s
    a_t = np.zeros(n)
    a_t[[IQA, IQV, IVZ, IQ, IZ]] = 1.0, kv, -kv, kv * kp, -kv * kp
    other = np.zeros(n)  # forces on the UAV besides the thrust: -(f_s - m_p g) + F, and minus the integrator's
    other[[IZ, IZP, II, IF]] = -k, k, 1.0, 1.0
    # e = a_t - a with m a = Pa e + I + other  =>  e = (m a_t - I - other_without_I) / (m + Pa)
    e = (mu * a_t - other) / (mu + pa)
    acc = (pa * e + other) / mu
    a = np.zeros((n, n))
    a[IZ, IVZ] = 1.0
    a[IVZ] = acc
    a[IZP, IVZP] = 1.0
    a[IVZP, [IZ, IZP, IF]] = k / mp, -k / mp, beta / mp
    a[II] = ia * e
    a[IQ, IQV] = 1.0
    a[IQV, IQA] = 1.0
    a[IF, IF] = -1.0 / gust_tau_s
    b = np.zeros(n)
    b[IQA] = 1.0
    return a, b


def payload_accel_row(m: NominalModel) -> np.ndarray:
    """The payload's acceleration about its static hanging as a row on the state (m/s/s)."""
    row = np.zeros(N_STATES)
    row[[IZ, IZP, IF]] = m.stiffness_n_m, -m.stiffness_n_m, m.drag_ratio
    return row / m.payload_mass_kg


def state_cost(m: NominalModel, weights: dict[int, float], payload_acc_weight: float) -> np.ndarray:
    """Q of the cost x' Q x: ``weights`` on the diagonal plus ``payload_acc_weight`` on the payload's
    acceleration (``payload_accel_row``)."""
    q = np.zeros((N_STATES, N_STATES))
    for i, w in weights.items():
        q[i, i] += w
    row = payload_accel_row(m)
    return q + payload_acc_weight * np.outer(row, row)


def lqr_gain(g: CascadeGains, m: NominalModel, weights: dict[int, float], payload_acc_weight: float,
             jerk_weight: float, gust_tau_s: float) -> np.ndarray:
    """K of u = -K x minimising the integral of sum w_i x_i^2 + w_a a_p^2 + w_u u^2 (continuous Riccati)."""
    a, b = linear_model(g, m, gust_tau_s)
    q = state_cost(m, weights, payload_acc_weight)
    x = scipy.linalg.solve_continuous_are(a, b[:, None], q, np.array([[jerk_weight]]))
    k = (b[None, :] @ x).ravel() / jerk_weight
    closed = np.linalg.eigvals(a - np.outer(b, k))
    if not np.all(closed.real < 0.0) or not all(map(math.isfinite, k)):
        raise ValueError("the cascade law's LQR gives no stable loop for this model and these weights")
    return k
