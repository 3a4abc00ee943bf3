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
from collections.abc import Callable
from importlib import resources
from pathlib import Path

from flightcore.frames import latlon_to_ne, ned_to_world
from flightcore.missionitems import (
    CLIMB_SPEED_TYPE,
    CMD_CHANGE_SPEED,
    CMD_LAND,
    CMD_LOITER_TURNS,
    CMD_TAKEOFF,
    CMD_WAYPOINT,
    DESCENT_SPEED_TYPE,
    FRAME_GLOBAL,
    FRAME_LOCAL_NED,
    HOME_COMMANDS,
    HOME_INDEX,
    HORIZONTAL_SPEED_TYPES,
    KNOWN_FRAMES,
    NAV_COMMANDS,
    NAV_FRAMES,
    SUPPORTED_COMMANDS,
    Mission,
    MissionError,
    MissionItem,
    command_name,
    frame_name,
)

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
MAX_FILE_BYTES = 1 << 20
"""Largest mission file read (1 MiB, ~15,000 items; ArduCopter stores at most a few hundred)."""
MAX_RADIUS_M = 300.0
"""Farthest a location may be from home, horizontally (ArduPilot's FENCE_RADIUS default)."""
MAX_ALT_M = 100.0
"""Highest altitude above home (ArduPilot's FENCE_ALT_MAX default)."""
MAX_SPEED_M_S = 20.0
"""Fastest DO_CHANGE_SPEED accepted (ArduCopter's WPNAV_SPEED range ends at 2000 cm/s)."""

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
        raise fail(f"{command_name(cmd)} is {math.hypot(*xy):.6g} m from home, outside the {MAX_RADIUS_M:g} m "
                   f"fence radius")
    if cmd != CMD_LAND and alt < 0.0:
        raise fail(f"{command_name(cmd)} altitude {alt:.6g} m is below home")
    if alt > MAX_ALT_M:
        raise fail(f"{command_name(cmd)} altitude {alt:.6g} m is above the {MAX_ALT_M:g} m ceiling")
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
                raise fail(f"home (item 0) must be NAV_WAYPOINT, got command {cmd} ({command_name(cmd)})")
            if frame != FRAME_GLOBAL:
                raise fail(f"home (item 0) must use frame {FRAME_GLOBAL} (MAV_FRAME_GLOBAL), got {frame}")
            if abs(x) > MAX_LAT_DEG or abs(y) > MAX_LON_DEG:
                raise fail(f"home latitude/longitude out of range: {x}, {y}")
            home = (x, y, z)
        else:
            if cmd not in SUPPORTED_COMMANDS:
                raise fail(f"unsupported command {cmd} ({command_name(cmd)})")
            if cmd in NAV_COMMANDS:
                if frame not in NAV_FRAMES:
                    raise fail(f"unsupported frame {frame} ({frame_name(frame)}) for {command_name(cmd)}; "
                               f"use one of {sorted(NAV_FRAMES)}")
                if land_line is not None:
                    raise fail(f"{command_name(cmd)} after NAV_LAND (line {land_line}) would never be flown")
                if not seen_nav and cmd != CMD_TAKEOFF:
                    raise fail(f"first navigation command must be NAV_TAKEOFF, got {command_name(cmd)}")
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
