"""Heading changes the flight layer makes (MAV_CMD_CONDITION_YAW, facing the next waypoint) as slews.

As ArduCopter's ``AutoYaw::set_fixed_yaw``: an absolute heading is reached the short way round unless a
direction is given (then the long way if need be), a relative one is an offset (clockwise unless told
otherwise), and the turn rate is the one asked for, at most ATC_SLEW_YAW (default when 0). ``YawSlew`` is a pure
function of time in the world frame (yaw about z up, so a clockwise turn seen from above is a negative rate);
MAVLink's NED degrees are converted here through ``flightcore.frames``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flightcore.frames import euler_ned_to_world, wrap_pi

SLEW_YAW_MAX_RAD_S = math.radians(60.0)
"""ArduCopter's ATC_SLEW_YAW default, 6000 cdeg/s: the default and largest turn rate of a heading change."""
YAW_DONE_RAD = math.radians(2.0)
"""CONDITION_YAW is complete once the vehicle points within this of the heading (ArduCopter's 2 degrees)."""
FULL_TURN_RAD = 2.0 * math.pi


@dataclass(frozen=True, slots=True)
class YawSlew:
    """From ``yaw0_rad`` at ``t0_s`` by ``delta_rad`` (signed, world) at ``rate_rad_s`` (> 0)."""

    t0_s: float
    yaw0_rad: float
    delta_rad: float
    rate_rad_s: float

    @property
    def duration_s(self) -> float:
        return abs(self.delta_rad) / self.rate_rad_s

    @property
    def final_rad(self) -> float:
        return wrap_pi(self.yaw0_rad + self.delta_rad)

    def yaw(self, t_s: float) -> float:
        tau = min(max(0.0, t_s - self.t0_s), self.duration_s)
        return wrap_pi(self.yaw0_rad + math.copysign(self.rate_rad_s * tau, self.delta_rad))

    def rate(self, t_s: float) -> float:
        """The yaw rate at ``t_s`` (0 once the heading is reached)."""
        return 0.0 if self.done(t_s) else math.copysign(self.rate_rad_s, self.delta_rad)

    def done(self, t_s: float) -> bool:
        return t_s - self.t0_s >= self.duration_s


def slew_rate(rate_deg_s: float) -> float:
    """The turn rate (rad/s) of a request: the default if it is not positive, never above the default."""
    if not (math.isfinite(rate_deg_s) and rate_deg_s > 0.0):
        return SLEW_YAW_MAX_RAD_S
    return min(SLEW_YAW_MAX_RAD_S, math.radians(rate_deg_s))


def condition_yaw(t_s: float, yaw_now_rad: float, angle_deg: float, rate_deg_s: float, direction: int,
                  relative: bool) -> YawSlew:  # fmt: skip
    """The slew of a CONDITION_YAW (NED degrees, clockwise positive) from the world heading ``yaw_now_rad``."""
    angle = math.radians(angle_deg)
    if relative:
        delta_ned = angle if direction == 0 else angle * direction
    else:
        now_ned = euler_ned_to_world(0.0, 0.0, yaw_now_rad)[2]  # the same map both ways: yaw changes sign
        delta_ned = wrap_pi(angle - now_ned)
        if direction < 0 < delta_ned:
            delta_ned -= FULL_TURN_RAD
        elif direction > 0 > delta_ned:
            delta_ned += FULL_TURN_RAD
    return YawSlew(t_s, yaw_now_rad, -delta_ned, slew_rate(rate_deg_s))


def turn_to(t_s: float, yaw_now_rad: float, heading_rad: float) -> YawSlew:
    """The short way to a world heading at the default rate."""
    return YawSlew(t_s, yaw_now_rad, wrap_pi(heading_rad - yaw_now_rad), SLEW_YAW_MAX_RAD_S)
