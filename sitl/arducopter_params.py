"""Parameters of the ArduCopter-like autopilot (``sitl.arducopter``): ArduCopter 4.x names, units and defaults.

Field names are ArduPilot's parameter names so that a scenario's ``[autopilot.arducopter]`` table, the MAVLink
PARAM protocol and an ArduPilot parameter file use the same words; units are ArduPilot's too (cm/s, cm/s/s,
centidegrees, the normalised rate-loop output), listed in ``RANGES`` and docs/sitl.md. Defaults are ArduCopter's
except where the plant of the paper (2.2 kg + 0.44 kg, I_zz = 0.0231 kg m^2, 0.5 N m of yaw torque) needs
another value: those are named in ``TUNED_FOR_PLANT`` with the reason.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

CM_PER_M = 100.0
CDEG_PER_DEG = 100.0

RANGES: dict[str, tuple[float, float, str]] = {
    "PSC_POSXY_P": (0.0, 10.0, "1/s"),
    "PSC_VELXY_P": (0.0, 20.0, "1/s"),
    "PSC_VELXY_I": (0.0, 20.0, "1/s/s"),
    "PSC_VELXY_D": (0.0, 5.0, ""),
    "PSC_VELXY_IMAX": (0.0, 4500.0, "cm/s/s"),
    "PSC_VELXY_FLTE": (0.1, 100.0, "Hz"),
    "PSC_VELXY_FLTD": (0.1, 100.0, "Hz"),
    "PSC_POSZ_P": (0.0, 10.0, "1/s"),
    "PSC_VELZ_P": (0.0, 20.0, "1/s"),
    "PSC_ACCZ_P": (0.0, 5.0, "d%/(cm/s/s)"),
    "PSC_ACCZ_I": (0.0, 20.0, "d%/(cm/s)"),
    "PSC_ACCZ_D": (0.0, 1.0, "d%.s/(cm/s/s)"),
    "PSC_ACCZ_IMAX": (0.0, 1000.0, "d%"),
    "PSC_ACCZ_FLTE": (0.1, 100.0, "Hz"),
    "PSC_JERK_XY": (0.5, 50.0, "m/s/s/s"),
    "PSC_JERK_Z": (0.5, 50.0, "m/s/s/s"),
    "PSC_ANGLE_MAX": (0.0, 45.0, "deg"),
    "ANGLE_MAX": (1000.0, 8000.0, "cdeg"),
    "ATC_ANG_RLL_P": (0.0, 20.0, "1/s"),
    "ATC_ANG_PIT_P": (0.0, 20.0, "1/s"),
    "ATC_ANG_YAW_P": (0.0, 20.0, "1/s"),
    "ATC_RAT_RLL_P": (0.0, 2.0, "1/(rad/s)"),
    "ATC_RAT_RLL_I": (0.0, 2.0, "1/rad"),
    "ATC_RAT_RLL_D": (0.0, 0.2, "s/rad"),
    "ATC_RAT_RLL_IMAX": (0.0, 1.0, ""),
    "ATC_RAT_RLL_FLTD": (1.0, 200.0, "Hz"),
    "ATC_RAT_PIT_P": (0.0, 2.0, "1/(rad/s)"),
    "ATC_RAT_PIT_I": (0.0, 2.0, "1/rad"),
    "ATC_RAT_PIT_D": (0.0, 0.2, "s/rad"),
    "ATC_RAT_PIT_IMAX": (0.0, 1.0, ""),
    "ATC_RAT_PIT_FLTD": (1.0, 200.0, "Hz"),
    "ATC_RAT_YAW_P": (0.0, 5.0, "1/(rad/s)"),
    "ATC_RAT_YAW_I": (0.0, 5.0, "1/rad"),
    "ATC_RAT_YAW_D": (0.0, 0.2, "s/rad"),
    "ATC_RAT_YAW_IMAX": (0.0, 1.0, ""),
    "ATC_RAT_YAW_FLTE": (0.1, 200.0, "Hz"),
    "ATC_ACCEL_R_MAX": (0.0, 180000.0, "cdeg/s/s"),
    "ATC_ACCEL_P_MAX": (0.0, 180000.0, "cdeg/s/s"),
    "ATC_ACCEL_Y_MAX": (0.0, 72000.0, "cdeg/s/s"),
    "ATC_INPUT_TC": (0.0, 1.0, "s"),
    "ATC_RATE_FF_ENAB": (0.0, 1.0, ""),
    "WPNAV_SPEED": (20.0, 2000.0, "cm/s"),
    "WPNAV_SPEED_UP": (10.0, 1000.0, "cm/s"),
    "WPNAV_SPEED_DN": (10.0, 500.0, "cm/s"),
    "WPNAV_ACCEL": (50.0, 500.0, "cm/s/s"),
    "WPNAV_ACCEL_Z": (50.0, 500.0, "cm/s/s"),
    "MOT_THST_HOVER": (0.125, 0.6875, ""),
    "MOT_HOVER_LEARN": (0.0, 2.0, ""),
}
"""Each parameter's bounds (ArduPilot's documented ranges where it has them) and unit."""

TUNED_FOR_PLANT: dict[str, str] = {
    "ATC_RAT_YAW_P": "0.18 in ArduCopter: with 0.5 N m over I_zz = 0.0231 kg m^2 a unit output is 21.6 rad/s/s, so "
    "0.18 gives a 3.9 rad/s yaw-rate loop, slower than ATC_ANG_YAW_P 4.5 (the angle loop then rings); 0.9 gives 19",
    "ATC_RAT_YAW_I": "0.018 in ArduCopter: kept at a tenth of ATC_RAT_YAW_P",
}
"""Defaults that differ from ArduCopter's, and why (docs/sitl.md repeats them)."""


@dataclass(frozen=True)
class ArduCopterParams:
    """AC_PosControl, AC_AttitudeControl, AC_WPNav limits and AP_Motors hover learning (ArduPilot units)."""

    PSC_POSXY_P: float = 1.0
    PSC_VELXY_P: float = 2.0
    PSC_VELXY_I: float = 1.0
    PSC_VELXY_D: float = 0.5
    PSC_VELXY_IMAX: float = 1000.0
    PSC_VELXY_FLTE: float = 5.0
    PSC_VELXY_FLTD: float = 5.0
    PSC_POSZ_P: float = 1.0
    PSC_VELZ_P: float = 5.0
    PSC_ACCZ_P: float = 0.5
    PSC_ACCZ_I: float = 1.0
    PSC_ACCZ_D: float = 0.0
    PSC_ACCZ_IMAX: float = 800.0
    PSC_ACCZ_FLTE: float = 20.0
    PSC_JERK_XY: float = 5.0
    PSC_JERK_Z: float = 5.0
    PSC_ANGLE_MAX: float = 0.0
    """Largest lean angle of the position controller, deg (0: ANGLE_MAX)."""
    ANGLE_MAX: int = 3000
    ATC_ANG_RLL_P: float = 4.5
    ATC_ANG_PIT_P: float = 4.5
    ATC_ANG_YAW_P: float = 4.5
    ATC_RAT_RLL_P: float = 0.135
    ATC_RAT_RLL_I: float = 0.135
    ATC_RAT_RLL_D: float = 0.0036
    ATC_RAT_RLL_IMAX: float = 0.5
    ATC_RAT_RLL_FLTD: float = 20.0
    ATC_RAT_PIT_P: float = 0.135
    ATC_RAT_PIT_I: float = 0.135
    ATC_RAT_PIT_D: float = 0.0036
    ATC_RAT_PIT_IMAX: float = 0.5
    ATC_RAT_PIT_FLTD: float = 20.0
    ATC_RAT_YAW_P: float = 0.9
    ATC_RAT_YAW_I: float = 0.09
    ATC_RAT_YAW_D: float = 0.0
    ATC_RAT_YAW_IMAX: float = 0.5
    ATC_RAT_YAW_FLTE: float = 2.5
    ATC_ACCEL_R_MAX: float = 110000.0
    ATC_ACCEL_P_MAX: float = 110000.0
    ATC_ACCEL_Y_MAX: float = 27000.0
    ATC_INPUT_TC: float = 0.15
    ATC_RATE_FF_ENAB: int = 1
    WPNAV_SPEED: float = 1000.0
    WPNAV_SPEED_UP: float = 250.0
    WPNAV_SPEED_DN: float = 150.0
    WPNAV_ACCEL: float = 250.0
    WPNAV_ACCEL_Z: float = 100.0
    MOT_THST_HOVER: float = 0.35
    """Throttle (0..1 of the plant's maximum thrust) that hovers; learned in flight if MOT_HOVER_LEARN."""
    MOT_HOVER_LEARN: int = 2
    """0: fixed MOT_THST_HOVER; 1 or 2: learned in level hover (2 also saves it in ArduCopter)."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            lo, hi, _unit = RANGES[f.name]
            v = getattr(self, f.name)
            if not lo <= v <= hi:
                raise ValueError(f"{f.name} must be in [{lo:g}, {hi:g}], got {v!r}")

    # ---- SI views of the limits (m, m/s, m/s/s, rad)
    @property
    def speed_xy_m_s(self) -> float:
        return self.WPNAV_SPEED / CM_PER_M

    @property
    def speed_up_m_s(self) -> float:
        return self.WPNAV_SPEED_UP / CM_PER_M

    @property
    def speed_down_m_s(self) -> float:
        return self.WPNAV_SPEED_DN / CM_PER_M

    @property
    def accel_xy_m_s2(self) -> float:
        return self.WPNAV_ACCEL / CM_PER_M

    @property
    def accel_z_m_s2(self) -> float:
        return self.WPNAV_ACCEL_Z / CM_PER_M

    @property
    def lean_max_rad(self) -> float:
        """The position controller's lean limit: PSC_ANGLE_MAX if set, never above ANGLE_MAX."""
        angle_max_deg = self.ANGLE_MAX / CDEG_PER_DEG
        deg = min(self.PSC_ANGLE_MAX, angle_max_deg) if self.PSC_ANGLE_MAX > 0.0 else angle_max_deg
        return math.radians(deg)
