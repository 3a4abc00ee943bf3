"""Estimators of the payload the companion cannot measure, from what an autopilot streams.

Both work on the vertical channel (z up): the payload's coordinate z_p couples to the rest of the vehicle only
through the UAV's vertical equation, so the paper's 12-output observer reduces exactly to y = [vz, z] (every
other column of its LQR gain is zero by the structure of A12; see docs/estimation.md).

- ``companion.observer.ReducedOrderObserver``: the paper's reduced-dimension observer (Section 2.1.2, Appendix
  A.2) in the form that never differentiates y, with the affine terms (gravity, spring preload) the printed
  matrices omit, its gain from LQR by duality (python-control), discretised exactly with a first-order hold.
- ``companion.kalman.PayloadKalman``: a Kalman filter on [z, vz, z_p, vz_p, F_gust] that also uses the IMU's
  specific force and the commanded thrust, with the gust force on the UAV as an extended (random-walk) state.
  Samples are processed in timestamp order; the estimate is predicted forward to the frame time to undo the
  link latency.

This module holds what they share: the ``Estimate`` record, the ``Estimator`` interface and the input helpers.

Inputs are ``Telemetry`` frames only: no payload field exists there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from flightcore.records import Telemetry

DT_KEY_SCALE = 1e6
"""Discretisations are cached per sample interval rounded to a microsecond."""
MIN_DT_S = 1e-6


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
    swing_m: float = 0.0
    """Payload error a two-filter Kalman estimate hides in its fast filter's gust force as a tone at the payload's
    frequency, times that filter's share of the estimate (``companion.swing``; 0 for the other estimators)."""


class Estimator(Protocol):
    def update(self, tel: Telemetry) -> Estimate | None: ...


def finite_samples(tel: Telemetry) -> bool:
    """Whether every measured value an estimator uses is finite (a garbage sample is skipped, not ingested)."""
    vals = (*tel.pos_m, *tel.vel_m_s, *tel.att_rad, tel.thrust_n)
    if math.isfinite(tel.accel_t_s):
        vals = (*vals, *tel.accel_m_s2)
    return all(map(math.isfinite, vals))


def vertical_inputs(tel: Telemetry, g_m_s2: float) -> tuple[float, float]:
    """Vertical thrust u = U1 cos(phi) cos(theta) (N) and world vertical acceleration a_z (m/s^2) of a frame."""
    ph, th = tel.att_rad[0], tel.att_rad[1]
    cph, sph, cth, sth = math.cos(ph), math.sin(ph), math.cos(th), math.sin(th)
    fx, fy, fz = tel.accel_m_s2
    a_z = -sth * fx + sph * cth * fy + cph * cth * fz - g_m_s2
    return tel.thrust_n * cph * cth, a_z


def net_vertical_force(u_z: float, a_z: float, vz: float, uav_mass_kg: float, g: float, kd_u: float) -> float:
    """The net vertical force on the UAV besides its weight and still-air drag (N): the attachment's pull minus
    the gust force, from the vertical thrust u_z (N), the world vertical acceleration a_z (m/s^2) and vz (m/s)."""
    return u_z - uav_mass_kg * (a_z + g) - kd_u * vz * abs(vz)


def known_inputs(thrust_z_n: float, vz_m_s: float) -> np.ndarray:
    """The known input vector [vertical thrust (N), 1 (affine terms), vz |vz| (still-air drag)]."""
    return np.array([thrust_z_n, 1.0, vz_m_s * abs(vz_m_s)])
