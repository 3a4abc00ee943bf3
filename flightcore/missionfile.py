"""QGC WPL 110 mission files (as written by MAVProxy / Mission Planner, read by pymavlink's ``mavwp``).

Format: a first line ``QGC WPL 110``, then one item per line, 12 whitespace-separated columns
``INDEX CURRENT FRAME COMMAND P1 P2 P3 P4 X/LAT Y/LON Z/ALT AUTOCONTINUE``. Lines starting with ``#`` in the
first column are comments (``mavwp`` reads them as a comment on the next item); blank lines are skipped.
Item 0 is home (ArduPilot convention, frame MAV_FRAME_GLOBAL, absolute lat/lon/alt).

Geometry: home is the world origin. MAV_FRAME_LOCAL_NED items are metres north/east/down of home;
MAV_FRAME_GLOBAL_RELATIVE_ALT(_INT) items are degrees lat/lon (flat earth about home, ``flightcore.frames``) and
metres above home. Both map to the world frame (x north, y west, z up) through ``flightcore.frames.ned_to_world``.
As in ArduPilot, a global-frame location of lat = lon = 0 means "the vehicle's current horizontal position";
for NAV_LAND a location of (0, 0) in any frame means "land where you are".

The whole file is parsed and validated by ``load_mission`` / ``parse_mission``; nothing is left for later.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from flightcore.frames import latlon_to_ne, ned_to_world
from flightcore.legs import HelixLeg, Waypoint, from_waypoints
from flightcore.trajectory import Trajectory, Vec3

MISSION_PACKAGE = "flightcore.missions"
MISSION_SUFFIX = ".waypoints"
HEADER = "QGC WPL 110"
COMMENT_PREFIX = "#"
COLUMNS = ("INDEX", "CURRENT", "FRAME", "COMMAND", "P1", "P2", "P3", "P4", "X", "Y", "Z", "AUTOCONTINUE")
INT_COLUMNS = frozenset({0, 1, 2, 3, 11})
FLAGS = (0, 1)
"""Allowed values of CURRENT and AUTOCONTINUE."""
MAX_LAT_DEG = 90.0
MAX_LON_DEG = 180.0
HOME_INDEX = 0
MAX_FILE_BYTES = 1 << 20
"""Largest mission file read (1 MiB, ~15,000 items; ArduCopter stores at most a few hundred)."""
MAX_RADIUS_M = 300.0
"""Farthest a location may be from home, horizontally (ArduPilot's FENCE_RADIUS default)."""
MAX_ALT_M = 100.0
"""Highest altitude above home (ArduPilot's FENCE_ALT_MAX default)."""
MAX_SPEED_M_S = 20.0
"""Fastest DO_CHANGE_SPEED accepted (ArduCopter's WPNAV_SPEED range ends at 2000 cm/s)."""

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
        return _command_name(self.command)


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


def _command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else "unknown"


def _frame_name(frame: int) -> str:
    entry = mavlink.enums["MAV_FRAME"].get(frame)
    return entry.name if entry is not None else "unknown"


def _parse_fields(tokens: list[str], fail: Callable[[str], MissionError]) -> tuple[list[int], list[float]]:
    ints: list[int] = []
    floats: list[float] = []
    for col, tok in enumerate(tokens):
        if col in INT_COLUMNS:
            try:
                ints.append(int(tok))
            except ValueError:
                raise fail(f"column {col + 1} ({COLUMNS[col]}): not an integer: {tok!r}") from None
        else:
            try:
                v = float(tok)
            except ValueError:
                raise fail(f"column {col + 1} ({COLUMNS[col]}): not a number: {tok!r}") from None
            if not math.isfinite(v):
                raise fail(f"column {col + 1} ({COLUMNS[col]}): not finite: {tok!r}")
            floats.append(v)
    return ints, floats


def _location(frame: int, command: int, x: float, y: float, z: float, home: tuple[float, float, float],
              fail: Callable[[str], MissionError]) -> tuple[tuple[float, float] | None, float]:
    """World (x, y) location or None ("current position") and world altitude (m) of a NAV item."""
    if frame == FRAME_LOCAL_NED:
        wx, wy, wz = ned_to_world(x, y, z)
        here = command == CMD_LAND and x == 0.0 and y == 0.0
        return (None if here else (wx, wy)), wz
    if x == 0.0 and y == 0.0:
        return None, z
    if abs(x) > MAX_LAT_DEG or abs(y) > MAX_LON_DEG:
        raise fail(f"latitude/longitude out of range: {x}, {y} (degrees expected)")
    lat0, lon0, _ = home
    north, east = latlon_to_ne(x, y, lat0, lon0)
    wx, wy, wz = ned_to_world(north, east, -z)
    return (wx, wy), wz


def _check_envelope(cmd: int, xy: tuple[float, float] | None, alt: float, p: list[float],
                    fail: Callable[[str], MissionError]) -> None:
    """A NAV item inside the fence: within ``MAX_RADIUS_M`` of home, not below home, not above ``MAX_ALT_M``."""
    if xy is not None and math.hypot(*xy) > MAX_RADIUS_M:
        raise fail(f"{_command_name(cmd)} is {math.hypot(*xy):.6g} m from home, outside the {MAX_RADIUS_M:g} m "
                   f"fence radius")
    if cmd != CMD_LAND and alt < 0.0:
        raise fail(f"{_command_name(cmd)} altitude {alt:.6g} m is below home")
    if alt > MAX_ALT_M:
        raise fail(f"{_command_name(cmd)} altitude {alt:.6g} m is above the {MAX_ALT_M:g} m ceiling")
    if cmd == CMD_LOITER_TURNS and xy is not None and math.hypot(*xy) + abs(p[2]) > MAX_RADIUS_M:
        raise fail(f"NAV_LOITER_TURNS circle of radius {abs(p[2]):.6g} m leaves the {MAX_RADIUS_M:g} m fence")


def _check_item(cmd: int, p: list[float], fail: Callable[[str], MissionError]) -> None:
    """Parameter checks per command (P1..P4)."""
    if cmd == CMD_WAYPOINT and p[0] < 0.0:
        raise fail(f"NAV_WAYPOINT hold time P1 must be >= 0 s, got {p[0]}")
    if cmd == CMD_LOITER_TURNS:
        if p[0] <= 0.0:
            raise fail(f"NAV_LOITER_TURNS turns P1 must be > 0, got {p[0]}")
        if p[2] == 0.0:
            raise fail("NAV_LOITER_TURNS radius P3 must not be zero")
    if cmd == CMD_CHANGE_SPEED:
        kinds = HORIZONTAL_SPEED_TYPES | {CLIMB_SPEED_TYPE, DESCENT_SPEED_TYPE}
        if p[0] != int(p[0]) or int(p[0]) not in kinds:
            raise fail(f"DO_CHANGE_SPEED speed type P1 must be one of {sorted(kinds)}, got {p[0]}")
        if p[1] <= 0.0:
            raise fail(f"DO_CHANGE_SPEED speed P2 must be > 0 m/s, got {p[1]}")
        if p[1] > MAX_SPEED_M_S:
            raise fail(f"DO_CHANGE_SPEED speed P2 {p[1]:.6g} m/s is above the {MAX_SPEED_M_S:g} m/s limit")


def parse_mission(text: str, source: str, name: str | None = None) -> Mission:
    """Parse and validate QGC WPL 110 text; ``source`` names the file in error messages."""
    lines = text.splitlines()
    if not lines or lines[0].strip() != HEADER:
        got = lines[0].strip() if lines else ""
        raise MissionError(source, 1, f"expected header {HEADER!r}, got {got!r}")
    items: list[MissionItem] = []
    home: tuple[float, float, float] | None = None
    seen_nav = False
    land_line: int | None = None
    for lineno, raw in enumerate(lines[1:], start=2):
        if raw.startswith(COMMENT_PREFIX) or not raw.strip():
            continue

        def fail(reason: str, _line: int = lineno) -> MissionError:
            return MissionError(source, _line, reason)

        tokens = raw.split()
        if len(tokens) != len(COLUMNS):
            raise fail(f"expected {len(COLUMNS)} columns, got {len(tokens)}")
        (index, current, frame, cmd, autocontinue), floats = _parse_fields(tokens, fail)
        p, (x, y, z) = floats[:4], floats[4:]
        if index != len(items):
            raise fail(f"index {index} out of sequence, expected {len(items)}")
        if current not in FLAGS or autocontinue not in FLAGS:
            raise fail(f"CURRENT and AUTOCONTINUE must be 0 or 1, got {current}, {autocontinue}")
        xy: tuple[float, float] | None = None
        alt: float | None = None
        if index == HOME_INDEX:
            if cmd not in HOME_COMMANDS:
                raise fail(f"home (item 0) must be NAV_WAYPOINT, got command {cmd} ({_command_name(cmd)})")
            if frame != FRAME_GLOBAL:
                raise fail(f"home (item 0) must use frame {FRAME_GLOBAL} (MAV_FRAME_GLOBAL), got {frame}")
            if abs(x) > MAX_LAT_DEG or abs(y) > MAX_LON_DEG:
                raise fail(f"home latitude/longitude out of range: {x}, {y}")
            home = (x, y, z)
        else:
            if cmd not in SUPPORTED_COMMANDS:
                raise fail(f"unsupported command {cmd} ({_command_name(cmd)})")
            if cmd in NAV_COMMANDS:
                if frame not in NAV_FRAMES:
                    raise fail(f"unsupported frame {frame} ({_frame_name(frame)}) for {_command_name(cmd)}; "
                               f"use one of {sorted(NAV_FRAMES)}")
                if land_line is not None:
                    raise fail(f"{_command_name(cmd)} after NAV_LAND (line {land_line}) would never be flown")
                if not seen_nav and cmd != CMD_TAKEOFF:
                    raise fail(f"first navigation command must be NAV_TAKEOFF, got {_command_name(cmd)}")
                if seen_nav and cmd == CMD_TAKEOFF:
                    raise fail("NAV_TAKEOFF must be the first navigation command (only one is supported)")
                seen_nav = True
                assert home is not None
                xy, alt = _location(frame, cmd, x, y, z, home, fail)
                _check_envelope(cmd, xy, alt, p, fail)
                if cmd == CMD_TAKEOFF and alt <= 0.0:
                    raise fail(f"NAV_TAKEOFF altitude must be above home, got {alt} m")
                if cmd == CMD_LAND:
                    land_line = lineno
            elif frame not in KNOWN_FRAMES:
                raise fail(f"unsupported frame {frame}")
            _check_item(cmd, p, fail)
        items.append(MissionItem(lineno, index, current, frame, cmd, (p[0], p[1], p[2], p[3]), x, y, z,
                                 autocontinue, xy, alt))
    last_line = len(lines)
    if home is None:
        raise MissionError(source, last_line, "no items (item 0, home, is required)")
    if not seen_nav:
        raise MissionError(source, last_line, "no NAV_TAKEOFF")
    return Mission(name or Path(source).name, source, tuple(items), home)


def shipped_missions() -> list[str]:
    """Names of the mission files shipped in the ``mission`` package."""
    root = resources.files(MISSION_PACKAGE)
    return sorted(p.name for p in root.iterdir() if p.name.endswith(MISSION_SUFFIX))


def load_mission(path_or_name: str | os.PathLike[str]) -> Mission:
    """Load a mission: a bare name (``five_stage.waypoints``) from the package, else a file path."""
    text_name = os.fspath(path_or_name)
    bare = os.sep not in text_name and (os.altsep is None or os.altsep not in text_name)
    if bare:
        res = resources.files(MISSION_PACKAGE).joinpath(text_name)
        if res.is_file():
            return parse_mission(res.read_text(encoding="utf-8"), f"{MISSION_PACKAGE}/{text_name}", text_name)
    path = Path(text_name)
    if not path.is_file():
        raise MissionError(text_name, None, f"no such mission file; shipped missions: "
                                            f"{', '.join(shipped_missions())}")
    with open(path, "rb") as f:  # read at most the limit: a huge file is refused, not loaded
        data = f.read(MAX_FILE_BYTES + 1)
    if len(data) > MAX_FILE_BYTES:
        raise MissionError(str(path), None, f"larger than the {MAX_FILE_BYTES} byte limit for a mission file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MissionError(str(path), None, f"not UTF-8 text (byte {exc.start})") from None
    return parse_mission(text, str(path), path.name)
