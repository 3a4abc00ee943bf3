"""The shaped stops the SITL makes itself (GUID_TIMEOUT, a mode change in flight, a malformed target, LAND).

ArduCopter's position controller shapes these transitions; the paper's autopilot needs it: a step in the
horizontal target velocity drives it into large oscillations (it cannot brake from 1 m/s without overshooting
by metres and swinging back). ``VelocityRamp`` is a pure function of time, world frame, z up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flightcore.records import Target, Vec3

SHAPE_ACCEL_XY_M_S2 = 2.5
"""Peak horizontal acceleration of a stop or of LAND's entry: ArduCopter's WPNAV_ACCEL default, 250 cm/s/s."""
LAND_ACCEL_Z_M_S2 = 2.5
"""Peak vertical acceleration of LAND's entry (ArduCopter's PILOT_ACCEL_Z default): a step to LAND_SPEED cuts the
thrust at once, and the paper's autopilot, which divides the lateral demand by the thrust, can then tilt past 90
degrees if the vehicle is still moving. A stop is a step vertically: the height loop brakes hardest, which keeps
the height closest to where the target was."""
SHAPE_MIN_DV_M_S = 0.05
"""A velocity change smaller than this is applied at once (no ramp)."""


@dataclass(frozen=True, slots=True)
class VelocityRamp:
    """A shaped target: from ``pos_m`` the velocity of each axis goes from ``vel0_m_s`` to ``vel1_m_s`` along a half
    cosine over that axis's ``durations_s`` (0: at once), then stays at ``vel1_m_s``. World frame, z up."""

    t0_s: float
    durations_s: Vec3
    pos_m: Vec3
    vel0_m_s: Vec3
    vel1_m_s: Vec3
    yaw_rad: float

    @staticmethod
    def start(
        t0_s: float,
        pos_m: Vec3,
        vel0_m_s: Vec3,
        vel1_m_s: Vec3,
        yaw_rad: float,
        accel_z_m_s2: float | None,
    ) -> VelocityRamp:
        """Horizontally at peak ``SHAPE_ACCEL_XY_M_S2`` (x and y together: a straight path); vertically at peak
        ``accel_z_m_s2``, or at once if None. A change below ``SHAPE_MIN_DV_M_S`` is made at once."""
        dxy = math.hypot(vel1_m_s[0] - vel0_m_s[0], vel1_m_s[1] - vel0_m_s[1])
        dz = abs(vel1_m_s[2] - vel0_m_s[2])
        txy = math.pi * dxy / (2.0 * SHAPE_ACCEL_XY_M_S2) if dxy >= SHAPE_MIN_DV_M_S else 0.0
        tz = math.pi * dz / (2.0 * accel_z_m_s2) if accel_z_m_s2 is not None and dz >= SHAPE_MIN_DV_M_S else 0.0
        return VelocityRamp(t0_s, (txy, txy, tz), pos_m, vel0_m_s, vel1_m_s, yaw_rad)

    def target(self, t_s: float) -> Target:
        """The target at vehicle time ``t_s``."""
        tau = max(0.0, t_s - self.t0_s)
        pos, vel, acc = [0.0] * 3, [0.0] * 3, [0.0] * 3
        for i, dur in enumerate(self.durations_s):
            v1 = self.vel1_m_s[i]
            d = self.vel0_m_s[i] - v1
            pos[i] = self.pos_m[i] + v1 * tau
            vel[i] = v1
            if dur <= 0.0:
                continue
            k = math.pi / dur
            r = min(tau, dur)
            pos[i] += d * (0.5 * r + 0.5 * math.sin(k * r) / k)  # the integral of the blend below
            vel[i] += d * 0.5 * (1.0 + math.cos(k * r))
            acc[i] = -d * 0.5 * k * math.sin(k * r) if tau < dur else 0.0
        return Target((pos[0], pos[1], pos[2]), (vel[0], vel[1], vel[2]), (acc[0], acc[1], acc[2]), self.yaw_rad)

    def done(self, t_s: float) -> bool:
        return t_s >= self.t0_s + max(self.durations_s)
