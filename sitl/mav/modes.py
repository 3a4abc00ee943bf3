"""ArduCopter's flight modes as this SITL has them: numbers (``mavlink.COPTER_MODE_*``), names and properties.

Which modes allow arming, which report ``MAV_MODE_FLAG_GUIDED_ENABLED`` in the HEARTBEAT (ArduCopter's
``base_mode``: every mode that navigates by itself) and which run the position controllers (SYS_STATUS) are
ArduCopter's. AUTO allows arming only with AUTO_OPTIONS bit 0 (``AUTO_OPTION_ALLOW_ARMING``), as ArduCopter.
"""

from __future__ import annotations

from flightcore.wire import mavlink

STABILIZE = mavlink.COPTER_MODE_STABILIZE
AUTO = mavlink.COPTER_MODE_AUTO
GUIDED = mavlink.COPTER_MODE_GUIDED
LOITER = mavlink.COPTER_MODE_LOITER
RTL = mavlink.COPTER_MODE_RTL
LAND = mavlink.COPTER_MODE_LAND
BRAKE = mavlink.COPTER_MODE_BRAKE
MODES = {STABILIZE: "STABILIZE", AUTO: "AUTO", GUIDED: "GUIDED", LOITER: "LOITER", RTL: "RTL", LAND: "LAND",
         BRAKE: "BRAKE"}  # fmt: skip
ARMABLE_MODES = frozenset({STABILIZE, GUIDED, LOITER})
"""ArduCopter's LAND, RTL and BRAKE never allow arming, AUTO only with AUTO_OPTIONS bit 0."""
TAKEOFF_MODES = frozenset({GUIDED, LOITER})
"""Modes whose ``has_user_takeoff`` is true (MAV_CMD_NAV_TAKEOFF accepted), of the ones this SITL has."""
GUIDED_FLAG_MODES = frozenset({AUTO, GUIDED, LOITER, RTL, BRAKE})
"""Modes ArduCopter reports with MAV_MODE_FLAG_GUIDED_ENABLED."""
POSITION_MODES = frozenset({AUTO, GUIDED, LOITER, RTL, LAND, BRAKE})
"""Modes that run the position controllers (SYS_STATUS enabled bits)."""
LANDING_DISARM_MODES = frozenset({AUTO, RTL, LAND})
"""Modes that disarm at touchdown when they land (GUIDED waits for DISARM_DELAY)."""
SPEED_MODES = frozenset({AUTO, GUIDED})
"""Modes whose ``set_speed_*`` accept MAV_CMD_DO_CHANGE_SPEED (the others answer MAV_RESULT_FAILED)."""
YAW_MODES = frozenset({AUTO, GUIDED})
"""Modes whose heading follows MAV_CMD_CONDITION_YAW (ArduCopter's ``auto_yaw``)."""

AUTO_OPTION_ALLOW_ARMING = 1
"""AUTO_OPTIONS bit 0: arming in AUTO is allowed."""
AUTO_OPTION_TAKEOFF_NO_THROTTLE = 2
"""AUTO_OPTIONS bit 1: AUTO takes off without the pilot raising the throttle (there is no RC here, so without
it an AUTO take-off from the ground waits for MAV_CMD_MISSION_START)."""


def mode_name(mode: int) -> str:
    return MODES.get(mode, f"mode {mode}")
