"""The checks ArduCopter makes on each uploaded mission item, in its order (AP_Mission's ``sanity_check_params`` and
``mavlink_int_to_mission_cmd``); the first failure ends the upload with that MISSION_ACK result.

1. params: a NaN is refused in any of param1..param4 (``MAV_MISSION_INVALID_PARAM1`` + index) except param4 of
   NAV_WAYPOINT, NAV_LAND, NAV_TAKEOFF and NAV_LOITER_UNLIM (a yaw); an infinity anywhere;
2. the command: one AUTO does not fly is ``MAV_MISSION_UNSUPPORTED`` (ArduPilot knows more commands than this
   SITL flies; it refuses the ones it does not know the same way);
3. for a command with a location: latitude/longitude out of range (``INVALID_PARAM5_X`` / ``PARAM6_Y``), altitude
   not finite or beyond 83 km (``INVALID_PARAM7``), and the frame: MISSION (as GLOBAL), GLOBAL, GLOBAL_RELATIVE_ALT,
   GLOBAL_TERRAIN_ALT and their _INT forms are accepted, anything else (LOCAL_NED, a body frame, ...) is
   ``MAV_MISSION_UNSUPPORTED_FRAME``. Commands without a location (DO_, CONDITION_) take any frame.

Only mission items (``MAV_MISSION_TYPE_MISSION``) are checked; fence and rally items are stored as sent.
Item 0 (home) is checked like the others.
"""

from __future__ import annotations

import math

from flightcore.wire import mavlink
from sitl.mav.auto import LOCATION_COMMANDS, SUPPORTED_COMMANDS
from sitl.mav.geo import MISSION_LOCATION_FRAMES, latlon_valid

C = mavlink
YAW_NAN_COMMANDS = frozenset({C.MAV_CMD_NAV_WAYPOINT, C.MAV_CMD_NAV_LAND, C.MAV_CMD_NAV_TAKEOFF,
                              C.MAV_CMD_NAV_LOITER_UNLIM})  # fmt: skip
"""Commands whose param4 (a yaw) may be NaN."""
ALT_MAX_M = 83000.0
"""ArduPilot's LOCATION_ALT_MAX_M."""


def item_problem(mission_type: int, frame: int, command: int, params: tuple[float, float, float, float],
                 x: int, y: int, z: float) -> int | None:  # fmt: skip
    """The MAV_MISSION_RESULT refusing an item (``x``, ``y`` as MISSION_ITEM_INT carries them), or None."""
    if mission_type != C.MAV_MISSION_TYPE_MISSION:
        return None
    for i, p in enumerate(params):
        if math.isinf(p) or (math.isnan(p) and not (i == 3 and command in YAW_NAN_COMMANDS)):
            return C.MAV_MISSION_INVALID_PARAM1 + i
    if command not in SUPPORTED_COMMANDS:
        return C.MAV_MISSION_UNSUPPORTED
    if command not in LOCATION_COMMANDS:
        return None
    if not latlon_valid(x, 0):
        return C.MAV_MISSION_INVALID_PARAM5_X
    if not latlon_valid(0, y):
        return C.MAV_MISSION_INVALID_PARAM6_Y
    if not (math.isfinite(z) and abs(z) < ALT_MAX_M):
        return C.MAV_MISSION_INVALID_PARAM7
    if frame not in MISSION_LOCATION_FRAMES:
        return C.MAV_MISSION_UNSUPPORTED_FRAME
    return None
