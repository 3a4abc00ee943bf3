"""What both ends of the link agree on beyond the MAVLink dialect: ids, type masks and the SITL's conventions.

The SITL (``sitl.mav``), the companion (``companion.mavlink_io``) and the lab tools read these from here, so a
convention (the lockstep handshake's names, the force-arm magic number, a type mask) is written once.
"""

from __future__ import annotations

from flightcore.wire import mavlink

COMPANION_SYSTEM_ID = 1
"""The companion is a component of the vehicle's system (as on a real companion computer)."""
COMPANION_COMPONENT_ID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = mavlink.MAV_COMP_ID_MISSIONPLANNER

STATUSTEXT_LEN = 50
"""Characters in one STATUSTEXT (longer texts are cut)."""
FORCE_MAGIC = 21196
"""COMMAND_LONG param2 that forces an arm/disarm (ArduPilot's convention)."""
LOCKSTEP_NAME = b"LOCKSTEP"
"""NAMED_VALUE_INT the companion sends after each frame in lockstep: the frame's boot time, ms."""
LOCKSTEP_ON_TEXT = "Lockstep: engaged"
LOCKSTEP_OFF_TEXT = "Lockstep: no answer, real time"

POS_IGNORE = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
VEL_IGNORE = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
)
ACC_IGNORE = (
    mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
)
FORCE_SET = mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET
YAW_IGNORE = mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
YAW_RATE_IGNORE = mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
_NO_YAW = YAW_IGNORE | YAW_RATE_IGNORE

# type_mask values of SET_POSITION_TARGET_LOCAL_NED
MASK_POS = VEL_IGNORE | ACC_IGNORE | _NO_YAW
MASK_VEL = POS_IGNORE | ACC_IGNORE | _NO_YAW
MASK_ACC = POS_IGNORE | VEL_IGNORE | _NO_YAW
MASK_POS_VEL = ACC_IGNORE | _NO_YAW
MASK_POS_VEL_ACC = _NO_YAW
MASK_POS_VEL_ACC_YAW = 0
"""Position, velocity, acceleration, yaw and yaw rate all used (force bit clear)."""
MASK_POS_YAW = VEL_IGNORE | ACC_IGNORE | YAW_RATE_IGNORE
"""A position hold with a heading."""
