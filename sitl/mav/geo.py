"""MAVLink global locations (latitude, longitude in degE7, altitude in one of the global frames) in the world frame.

The EKF origin is home (``SIM_OPOS_*``), and the one flat-earth conversion about it is
``flightcore.frames.latlon_to_ne``. Altitude frames as ArduPilot's ``Location``: GLOBAL (and _INT, and
MISSION for mission items) are metres above mean sea level, GLOBAL_RELATIVE_ALT above home, GLOBAL_TERRAIN_ALT
above the terrain. The SITL has no terrain model: the ground is flat at home's altitude, so a terrain altitude
is an altitude above home. World frame: x north, y west, z up, from home.
"""

from __future__ import annotations

from dataclasses import dataclass

from flightcore.frames import latlon_to_ne, ned_to_world
from flightcore.records import Vec3
from flightcore.wire import mavlink
from sitl.mav.params import FlightConfig

ABSOLUTE_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT})
RELATIVE_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
TERRAIN_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})
GLOBAL_FRAMES = ABSOLUTE_FRAMES | RELATIVE_FRAMES | TERRAIN_FRAMES
"""The frames of SET_POSITION_TARGET_GLOBAL_INT and of COMMAND_INT locations ArduCopter accepts."""
MISSION_LOCATION_FRAMES = GLOBAL_FRAMES | {mavlink.MAV_FRAME_MISSION}
"""The frames ArduCopter accepts for a mission item that carries a location (MISSION: as GLOBAL)."""
DEG_E7 = 1e7
LAT_MAX_E7 = 90 * 10**7
LON_MAX_E7 = 180 * 10**7


@dataclass(frozen=True, slots=True)
class Location:
    """A MAVLink location as sent: degE7 latitude/longitude and an altitude (m) in ``frame``."""

    frame: int
    lat_e7: int
    lon_e7: int
    alt_m: float

    @property
    def has_latlon(self) -> bool:
        """ArduPilot reads latitude = longitude = 0 as "the current (or default) position"."""
        return not (self.lat_e7 == 0 and self.lon_e7 == 0)


def latlon_valid(lat_e7: int, lon_e7: int) -> bool:
    """ArduPilot's ``check_latlng``."""
    return abs(lat_e7) <= LAT_MAX_E7 and abs(lon_e7) <= LON_MAX_E7


def world_z(frame: int, alt_m: float, cfg: FlightConfig) -> float:
    """World z (m above home) of an altitude in a global frame (absolute: above mean sea level)."""
    if frame in ABSOLUTE_FRAMES or frame == mavlink.MAV_FRAME_MISSION:
        return alt_m - cfg.home_alt_m
    return alt_m  # above home, or above the flat terrain at home's altitude


def world_xy(lat_e7: int, lon_e7: int, cfg: FlightConfig) -> tuple[float, float]:
    """World x, y (m north, west of home) of a degE7 latitude/longitude."""
    north, east = latlon_to_ne(lat_e7 / DEG_E7, lon_e7 / DEG_E7, cfg.home_lat_deg, cfg.home_lon_deg)
    x, y, _ = ned_to_world(north, east, 0.0)
    return x, y


def to_world(loc: Location, cfg: FlightConfig, default: Vec3) -> Vec3:
    """The world position of ``loc``; latitude = longitude = 0 takes ``default``'s x, y, altitude 0 its z
    (ArduCopter's ``loc_from_cmd`` for mission items)."""
    x, y = world_xy(loc.lat_e7, loc.lon_e7, cfg) if loc.has_latlon else (default[0], default[1])
    z = world_z(loc.frame, loc.alt_m, cfg) if loc.alt_m != 0.0 else default[2]
    return x, y, z
