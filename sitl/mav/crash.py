"""The crash check, as ArduCopter's ``crash_check``: a vehicle that cannot hold its attitude, or hit the ground.

Armed and flying (not in ACRO: this SITL has none), a crash is either an attitude error (the angle between the
commanded and the actual thrust axis) above ``CRASH_ANGLE_DEVIATION_RAD`` for ``CRASH_TRIGGER_S`` of vehicle time
(ArduCopter: CRASH_CHECK_ANGLE_DEVIATION_DEG 30, CRASH_CHECK_TRIGGER_SEC 2), or at once an impact: the vehicle
upside down (tilt past ``INVERTED_TILT_RAD``) or at the ground descending faster than ``IMPACT_SPEED_M_S`` (the
physics has no ground model, so a fall would go on through it). ArduCopter also waits for the vehicle to stop
accelerating; here the record carries no acceleration, and a 2 s attitude error is a lost vehicle anyway.
The caller disarms (``Crash: Disarming``); FS_CRASH_CHECK 0 turns the check off. Pure: reads ``VehicleState``.
"""

from __future__ import annotations

import math

from sitl.mav.landing import LAND_DETECT_Z_M
from sitl.state import VehicleState

CRASH_ANGLE_DEVIATION_RAD = math.radians(30.0)
CRASH_TRIGGER_S = 2.0
INVERTED_TILT_RAD = math.pi / 2
"""Tilt of the thrust axis from vertical past which the vehicle is upside down."""
IMPACT_SPEED_M_S = 3.0
"""Descent speed at the ground above which the touchdown is an impact (twice a hard landing)."""
CRASH_TEXT = "Crash: Disarming"


def thrust_axis(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float]:
    """The body z axis in the world frame for z-up ZYX Euler angles."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr


def tilt_rad(roll_rad: float, pitch_rad: float) -> float:
    """Angle of the thrust axis from vertical."""
    return math.acos(max(-1.0, min(1.0, math.cos(roll_rad) * math.cos(pitch_rad))))


def attitude_error_rad(st: VehicleState) -> float:
    """Angle between the commanded and the actual thrust axis."""
    a, b = thrust_axis(*st.att_rad), thrust_axis(*st.att_cmd_rad)
    return math.acos(max(-1.0, min(1.0, a[0] * b[0] + a[1] * b[1] + a[2] * b[2])))


def impact(z_m: float, vz_m_s: float, roll_rad: float, pitch_rad: float) -> bool:
    """Upside down, or at the ground descending faster than ``IMPACT_SPEED_M_S`` (also used on logs)."""
    return tilt_rad(roll_rad, pitch_rad) > INVERTED_TILT_RAD or (z_m <= LAND_DETECT_Z_M and vz_m_s < -IMPACT_SPEED_M_S)


class CrashCheck:
    """Feed it every state in flight; it says why the vehicle crashed, once."""

    def __init__(self) -> None:
        self.since_s: float | None = None

    def reset(self) -> None:
        self.since_s = None

    def update(self, st: VehicleState) -> str | None:
        """None, or the reason of a crash seen now."""
        roll, pitch, _ = st.att_rad
        if impact(st.pos_m[2], st.vel_m_s[2], roll, pitch):
            return "impact"
        if attitude_error_rad(st) <= CRASH_ANGLE_DEVIATION_RAD:
            self.since_s = None
            return None
        if self.since_s is None:
            self.since_s = st.t_s
        return "attitude" if st.t_s - self.since_s >= CRASH_TRIGGER_S else None
