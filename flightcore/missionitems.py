"""A mission as the project flies it: validated items (home first) and the reference trajectory they make.

``flightcore.missionfile`` reads and checks QGC WPL 110 files into a ``Mission``; the SITL's mission protocol and
the companion use the same record. ``Mission.to_trajectory`` turns the navigation items into legs
(``flightcore.legs``): a min-jerk move per waypoint at the speeds DO_CHANGE_SPEED set, holds, circles, the
landing.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from flightcore.legs import HelixLeg, Waypoint, from_waypoints
from flightcore.trajectory import Trajectory, Vec3

HOME_INDEX = 0
CMD_WAYPOINT = mavlink.MAV_CMD_NAV_WAYPOINT
CMD_LOITER_TURNS = mavlink.MAV_CMD_NAV_LOITER_TURNS
CMD_LAND = mavlink.MAV_CMD_NAV_LAND
CMD_TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF
CMD_CHANGE_SPEED = mavlink.MAV_CMD_DO_CHANGE_SPEED
NAV_COMMANDS = frozenset({CMD_WAYPOINT, CMD_LOITER_TURNS, CMD_LAND, CMD_TAKEOFF})
SUPPORTED_COMMANDS = NAV_COMMANDS | {CMD_CHANGE_SPEED}
HOME_COMMANDS = frozenset({CMD_WAYPOINT, 0})
"""Mission Planner may write command 0 for home; ``mavwp`` turns it into NAV_WAYPOINT."""

FRAME_GLOBAL = mavlink.MAV_FRAME_GLOBAL
FRAME_LOCAL_NED = mavlink.MAV_FRAME_LOCAL_NED
GLOBAL_REL_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                               mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
NAV_FRAMES = GLOBAL_REL_FRAMES | {FRAME_LOCAL_NED}
KNOWN_FRAMES = frozenset(mavlink.enums["MAV_FRAME"]) - {mavlink.MAV_FRAME_ENUM_END}
"""DO_ commands carry no location; any defined frame number is accepted for them."""

HORIZONTAL_SPEED_TYPES = frozenset({mavlink.SPEED_TYPE_AIRSPEED, mavlink.SPEED_TYPE_GROUNDSPEED})
CLIMB_SPEED_TYPE = mavlink.SPEED_TYPE_CLIMB_SPEED
DESCENT_SPEED_TYPE = mavlink.SPEED_TYPE_DESCENT_SPEED

TAKEOFF_STAGE = "takeoff"
LAND_STAGE = "land"
CIRCLE_STAGE = "circle"
CLIMB_STAGE = "climb"
DESCEND_STAGE = "descend"
CRUISE_PREFIX = "cruise"
AXIS_NAMES = ("x", "y", "z")
MIN_MOVE_M = 1e-6
"""Moves shorter than this (m) are holds in the current stage."""



class MissionError(ValueError):
    """A mission file that cannot be flown; the message is ``"{file}:{line}: {reason}"``."""

    def __init__(self, file: str, line: int | None, reason: str) -> None:
        super().__init__(f"{file}:{line}: {reason}" if line is not None else f"{file}: {reason}")
        self.file = file
        self.line = line
        self.reason = reason


@dataclass(frozen=True)
class MissionItem:
    """One parsed, validated mission line.

    ``xy_m`` is the world (x north, y west) location in m, None for "the current position" or for items
    without a location; ``alt_m`` is world z (up, m above home) for NAV items, None otherwise.
    """

    line: int
    index: int
    current: int
    frame: int
    command: int
    params: tuple[float, float, float, float]
    x: float
    y: float
    z: float
    autocontinue: int
    xy_m: tuple[float, float] | None = None
    alt_m: float | None = None

    @property
    def is_nav(self) -> bool:
        return self.index != HOME_INDEX and self.command in NAV_COMMANDS

    @property
    def command_name(self) -> str:
        return command_name(self.command)


@dataclass(frozen=True)
class Mission:
    """A validated mission: all items (home first) with their file line numbers."""

    name: str
    """File name, e.g. ``five_stage.waypoints``."""
    source: str
    """Where it was read from (used in error messages)."""
    items: tuple[MissionItem, ...]
    home: tuple[float, float, float]
    """Home latitude (deg), longitude (deg), altitude (m AMSL) from item 0."""

    @property
    def has_land(self) -> bool:
        return any(it.command == CMD_LAND for it in self.items[1:])

    def to_trajectory(self, default_speed_m_s: float = 1.5, climb_speed_m_s: float = 1.5,
                      descent_speed_m_s: float = 1.0, start_m: Sequence[float] = (0.0, 0.0, 0.0),
                      until_land: bool = True, yaw_rad: float = 0.0) -> Trajectory:
        """The reference trajectory, t = 0 s at rest on the ground at ``start_m`` (world, m).

        Speeds (m/s) are the peak speeds of the min-jerk moves until a DO_CHANGE_SPEED changes them: a move
        takes the longer of its horizontal (``default``) and vertical (``climb``/``descent``) min-jerk times.
        TAKEOFF climbs vertically ("takeoff"); WAYPOINT moves then holds P1 s (stage named after the move's
        dominant world axis, a zero-length move keeps the current stage); LOITER_TURNS flies a helix
        ("circle") ending at its altitude; LAND descends vertically to the start altitude ("land"), after a
        horizontal move at the current altitude if it has a location. ``until_land=False`` ends the
        trajectory (and holds) where LAND begins.
        """
        start = tuple(float(c) for c in start_m)
        if len(start) != len(AXIS_NAMES) or not all(math.isfinite(c) for c in start):
            raise ValueError(f"start_m must be three finite numbers, got {start_m!r}")
        speeds = {"h": default_speed_m_s, "up": climb_speed_m_s, "down": descent_speed_m_s}
        if not all(math.isfinite(v) and v > 0.0 for v in speeds.values()):
            raise ValueError(f"speeds must be finite and > 0 m/s, got {speeds}")
        legs: list[Waypoint | HelixLeg] = []
        pos: Vec3 = (start[0], start[1], start[2])
        stage = TAKEOFF_STAGE
        for it in self.items[1:]:
            if it.command == CMD_CHANGE_SPEED:
                kind = int(it.params[0])
                key = "up" if kind == CLIMB_SPEED_TYPE else "down" if kind == DESCENT_SPEED_TYPE else "h"
                speeds[key] = it.params[1]
                continue
            assert it.alt_m is not None
            if it.command == CMD_TAKEOFF:
                if it.alt_m <= pos[2] + MIN_MOVE_M:
                    raise MissionError(self.source, it.line, f"takeoff altitude {it.alt_m} m is not above "
                                                             f"the start altitude {pos[2]} m")
                target = (pos[0], pos[1], it.alt_m)
                legs.append(Waypoint(target, 0.0, _move_speed(pos, target, speeds), TAKEOFF_STAGE))
                pos, stage = target, TAKEOFF_STAGE
            elif it.command == CMD_WAYPOINT:
                xy = it.xy_m if it.xy_m is not None else (pos[0], pos[1])
                target = (xy[0], xy[1], it.alt_m)
                if math.dist(pos, target) > MIN_MOVE_M:
                    stage = _move_stage(pos, target)
                    legs.append(Waypoint(target, it.params[0], _move_speed(pos, target, speeds), stage))
                    pos = target
                elif it.params[0] > 0.0:
                    legs.append(Waypoint(pos, it.params[0], speeds["h"], stage))
            elif it.command == CMD_LOITER_TURNS:
                centre = it.xy_m if it.xy_m is not None else (pos[0], pos[1])
                radius = it.params[2]
                leg = HelixLeg(centre, abs(radius), it.params[0], it.alt_m, speeds["h"], CIRCLE_STAGE,
                               clockwise=radius > 0.0)
                legs.append(leg)
                stage = CIRCLE_STAGE
                pos = from_waypoints(pos, [leg]).end_pos_m
            elif it.command == CMD_LAND:
                if not until_land:
                    break
                if it.xy_m is not None and math.hypot(it.xy_m[0] - pos[0], it.xy_m[1] - pos[1]) > MIN_MOVE_M:
                    above = (it.xy_m[0], it.xy_m[1], pos[2])
                    legs.append(Waypoint(above, 0.0, _move_speed(pos, above, speeds), LAND_STAGE))
                    pos = above
                ground = (pos[0], pos[1], start[2])
                legs.append(Waypoint(ground, 0.0, _move_speed(pos, ground, speeds), LAND_STAGE))
                pos, stage = ground, LAND_STAGE
        return from_waypoints(start, legs, yaw_rad)

    def land_time_s(self, default_speed_m_s: float = 1.5, climb_speed_m_s: float = 1.5,
                    start_m: Sequence[float] = (0.0, 0.0, 0.0)) -> float | None:
        """Time (s) at which LAND begins with these speeds, None if the mission has no LAND."""
        if not self.has_land:
            return None
        before_land = self.to_trajectory(default_speed_m_s, climb_speed_m_s, start_m=start_m,
                                         until_land=False)
        return before_land.t_end_s


def _move_speed(a: Vec3, b: Vec3, speeds: dict[str, float]) -> float:
    """Peak 3-D speed (m/s) of the min-jerk move a -> b that respects the horizontal and vertical limits."""
    horiz = math.hypot(b[0] - a[0], b[1] - a[1])
    dz = b[2] - a[2]
    slowest_s = max(horiz / speeds["h"], abs(dz) / (speeds["up"] if dz > 0.0 else speeds["down"]))
    dist = math.dist(a, b)
    return dist / slowest_s if slowest_s > 0.0 else speeds["h"]


def _move_stage(a: Vec3, b: Vec3) -> str:
    """Stage name from the dominant world axis of the move a -> b: 'cruise +x', ..., 'climb', 'descend'."""
    d = [b[i] - a[i] for i in range(len(AXIS_NAMES))]
    axis = max(range(len(d)), key=lambda i: abs(d[i]))
    if axis == len(d) - 1:
        return CLIMB_STAGE if d[axis] > 0.0 else DESCEND_STAGE
    return f"{CRUISE_PREFIX} {'+' if d[axis] > 0.0 else '-'}{AXIS_NAMES[axis]}"


def command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else "unknown"


def frame_name(frame: int) -> str:
    entry = mavlink.enums["MAV_FRAME"].get(frame)
    return entry.name if entry is not None else "unknown"
