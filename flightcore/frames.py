"""The one place where the physics frame meets MAVLink's NED.

Physics world frame (the paper's): x north, y west, z up ("NWU"); body frame forward-left-up (FLU); Euler angles
ZYX (yaw psi about z, pitch theta about y, roll phi about x), R = Rz(psi) Ry(theta) Rx(phi) maps body to world.
MAVLink local frame: NED, body FRD. The two are related by a rotation of pi about the north axis, so
(x, y, z)_NED = (x, -y, -z)_NWU, roll is the same, pitch and yaw change sign, and body vectors map the same way.
"""

from __future__ import annotations

import math


def world_to_ned(x: float, y: float, z: float) -> tuple[float, float, float]:
    """A position, velocity or acceleration in the z-up world frame as NED (same units)."""
    return x, -y, -z


def ned_to_world(n: float, e: float, d: float) -> tuple[float, float, float]:
    """A NED vector as z-up world coordinates (x north, y west, z up)."""
    return n, -e, -d


def body_flu_to_frd(x: float, y: float, z: float) -> tuple[float, float, float]:
    """A body vector (forward-left-up) as forward-right-down."""
    return x, -y, -z


def body_frd_to_flu(x: float, y: float, z: float) -> tuple[float, float, float]:
    """A body vector (forward-right-down) as forward-left-up."""
    return x, -y, -z


def euler_world_to_ned(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """ZYX Euler angles (rad) of the FLU body in NWU as those of the FRD body in NED; yaw wrapped to [-pi, pi)."""
    return roll, -pitch, wrap_pi(-yaw)


def euler_ned_to_world(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """ZYX Euler angles (rad) of the FRD body in NED as those of the FLU body in NWU."""
    return roll, -pitch, wrap_pi(-yaw)


def wrap_pi(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


EARTH_RADIUS_M = 6378137.0
"""WGS-84 equatorial radius of the flat-earth (local tangent plane) conversion about home."""


def latlon_to_ne(lat_deg: float, lon_deg: float, home_lat_deg: float, home_lon_deg: float) -> tuple[float, float]:
    """North and east of home (m) of a latitude/longitude (deg), flat earth about home (ArduPilot's small-area
    approximation; within 0.1 % over a few km)."""
    north = math.radians(lat_deg - home_lat_deg) * EARTH_RADIUS_M
    east = math.radians(lon_deg - home_lon_deg) * EARTH_RADIUS_M * math.cos(math.radians(home_lat_deg))
    return north, east


def ne_to_latlon(north_m: float, east_m: float, home_lat_deg: float, home_lon_deg: float) -> tuple[float, float]:
    """Latitude and longitude (deg) of a point ``north_m``, ``east_m`` of home: the inverse of ``latlon_to_ne``."""
    lat = home_lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
    lon = home_lon_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(home_lat_deg))))
    return lat, lon
