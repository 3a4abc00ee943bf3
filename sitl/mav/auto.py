"""AUTO: the uploaded mission flown as ArduCopter's AP_Mission and ModeAuto fly it, as a pure state machine.

Item 0 is home; the mission runs from item 1 (or the item MISSION_SET_CURRENT chose). As AP_Mission:

- one navigation command runs at a time; MISSION_CURRENT is its index. When it completes, the commands up to the
  next navigation command run: DO_CHANGE_SPEED at once, then a condition (CONDITION_YAW, CONDITION_DELAY) holds
  the ones after it until it completes, while the next navigation command flies; when that completes, the
  conditions and DO commands not yet run are dropped (``advance_current_nav_cmd``);
- every completed command sends MISSION_ITEM_REACHED with its index (ModeAuto's ``verify_command``);
- after the last command the mission is complete: a vehicle in the air holds where it is (still in AUTO), one
  on the ground disarms (``exit_mission``); entering AUTO again resumes the current command (MIS_RESTART 0) or,
  after a complete mission, starts over.

Navigation commands (``NavView`` in, ``sitl.mav.nav`` actions out):

- NAV_TAKEOFF: on the ground a take-off to the item's altitude (at least 1 m up) once ``auto_armed``; in the
  air a climb to it (none if higher already); complete when the target is there;
- NAV_WAYPOINT: to the item (latitude = longitude = 0: the previous destination; altitude 0: its altitude);
  reached within WPNAV_RADIUS, then held ``param1`` whole seconds (ArduCopter keeps an integer);
- NAV_LOITER_TIME: the same, holding ``param1`` whole seconds; NAV_LOITER_UNLIM: to the item, for ever;
- NAV_LOITER_TURNS: ``param1`` (whole) turns of radius abs(``param3``) m (0: CIRCLE_RADIUS) about the item,
  clockwise if ``param3`` >= 0, from the nearest point of the circle (flown to first if more than 3 m away), at
  min(speed, CIRCLE_RATE r, sqrt(WPNAV_ACCEL r / 2)); the height goes to the item's smoothly over the turns;
- NAV_DELAY: holds ``param1`` s (a time of day, ``param1`` < 0, is not supported: no delay);
- NAV_LAND: to the item's position at the current altitude if it has one, then LAND's descent; complete at
  touchdown; NAV_RETURN_TO_LAUNCH: ``sitl.mav.rtl``, complete at touchdown.

Headings: with WP_YAW_BEHAVIOR 1, 2 or 3 a waypoint leg longer than 2 m turns to face it (a CONDITION_YAW holds
until the next waypoint); circles keep the heading (ArduCopter faces the centre).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from flightcore.helix import Helix
from flightcore.records import Target, Vec3
from flightcore.trajectory import DEFAULT_HELIX_RAMP_S
from flightcore.wire import mavlink
from sitl.mav.geo import Location, to_world
from sitl.mav.nav import (
    CM_PER_M,
    Action,
    Current,
    Finished,
    Follow,
    Goto,
    Hold,
    Land,
    NavView,
    Reached,
    Say,
    Speed,
    TakeOff,
    Yaw,
    arrived,
    heading_to,
    stopping_point,
)
from sitl.mav.rtl import RtlPlan
from sitl.mav.yaw import YAW_DONE_RAD, condition_yaw

C = mavlink
NAV_COMMANDS = frozenset({C.MAV_CMD_NAV_WAYPOINT, C.MAV_CMD_NAV_LOITER_UNLIM, C.MAV_CMD_NAV_LOITER_TURNS,
                          C.MAV_CMD_NAV_LOITER_TIME, C.MAV_CMD_NAV_RETURN_TO_LAUNCH, C.MAV_CMD_NAV_LAND,
                          C.MAV_CMD_NAV_TAKEOFF, C.MAV_CMD_NAV_DELAY})  # fmt: skip
DO_COMMANDS = frozenset({C.MAV_CMD_DO_CHANGE_SPEED})
CONDITION_COMMANDS = frozenset({C.MAV_CMD_CONDITION_YAW, C.MAV_CMD_CONDITION_DELAY})
SUPPORTED_COMMANDS = NAV_COMMANDS | DO_COMMANDS | CONDITION_COMMANDS
LOCATION_COMMANDS = NAV_COMMANDS - {C.MAV_CMD_NAV_RETURN_TO_LAUNCH, C.MAV_CMD_NAV_DELAY}
"""The supported commands that carry a location (their frame is checked at upload)."""
FIRST_ITEM = 1
"""Item 0 is home."""
TAKEOFF_MIN_CLIMB_M = 1.0
"""A take-off from the ground climbs at least this far (ArduCopter's 100 cm)."""
TAKEOFF_DONE_M = 0.1
"""A take-off in the air is complete once the target is this close to the altitude."""
CIRCLE_EDGE_M = 3.0
"""NAV_LOITER_TURNS flies to the circle first if the vehicle is further than this from it."""
TURNS_MAX = 255
FULL_TURN_RAD = 2.0 * math.pi

Item = tuple
"""The stored MISSION_ITEM_INT fields: (frame, command, current, autocontinue, p1..p4, x, y, z)."""


def _whole_s(v: float) -> float:
    """ArduCopter stores hold times as whole seconds (uint16)."""
    return float(math.trunc(v)) if math.isfinite(v) and v > 0.0 else 0.0


@dataclass
class _Nav:
    """The navigation command being flown."""

    seq: int
    cmd: int
    stage: int = 0
    dest: Vec3 | None = None
    hold_s: float = 0.0
    since_s: float | None = None
    helix: Helix | None = None
    rtl: RtlPlan | None = None
    alt_m: float = 0.0


class MissionRunner:
    """The mission of one vehicle: its items, where it is in them, and the commands being run."""

    NO_MISSION, NOT_STARTED, ACTIVE, PAUSED, COMPLETE = (C.MISSION_STATE_NO_MISSION, C.MISSION_STATE_NOT_STARTED,
                                                         C.MISSION_STATE_ACTIVE, C.MISSION_STATE_PAUSED,
                                                         C.MISSION_STATE_COMPLETE)  # fmt: skip

    def __init__(self) -> None:
        self.items: list[Item] = []
        self.running = False
        self.complete = False
        self.nav: _Nav | None = None
        self.current = 0
        """The current navigation command's index (MISSION_CURRENT.seq); 0 before the mission started."""
        self._next = FIRST_ITEM
        self._queue: list[int] = []
        """Indices of the DO/condition commands still to run during ``nav``; the first may be waiting."""
        self._cond_until_s: float | None = None
        """When the condition at the head of the queue may complete (None: it has not started)."""
        self._yaw_final = 0.0
        """The heading a CONDITION_YAW at the head of the queue turns to (world yaw)."""
        self._prev_dest: Vec3 | None = None

    # ------------------------------------------------------------------ mission state (MISSION_CURRENT)
    @property
    def total(self) -> int:
        return max(0, len(self.items) - 1)

    @property
    def state(self) -> int:
        if self.total == 0:
            return MissionRunner.NO_MISSION
        if self.complete:
            return MissionRunner.COMPLETE
        if self.running:
            return MissionRunner.ACTIVE
        return MissionRunner.PAUSED if self.nav is not None else MissionRunner.NOT_STARTED

    def load(self, items: Sequence[Item]) -> None:
        """A new mission: it starts from its first item (a running one stops: the flight layer holds)."""
        self.items = list(items)
        self.stop()
        self._reset()

    def _reset(self) -> None:
        self.nav, self.current, self._next, self.complete = None, 0, FIRST_ITEM, False
        self._queue, self._cond_until_s, self._prev_dest = [], None, None

    def starts_with_takeoff(self) -> bool:
        """AP_Mission's ``starts_with_takeoff_cmd`` from where the mission would start (NAV_DELAY skipped)."""
        i = self.nav.seq if self.nav is not None and not self.complete else self._next
        for it in self.items[i:]:
            if it[1] in NAV_COMMANDS and it[1] != C.MAV_CMD_NAV_DELAY:
                return bool(it[1] == C.MAV_CMD_NAV_TAKEOFF)
        return False

    def set_current(self, seq: int, view: NavView | None) -> list[Action] | None:
        """MISSION_SET_CURRENT: continue from ``seq`` (now if running); None if there is no such item."""
        if not FIRST_ITEM <= seq < len(self.items):
            return None
        self.complete = False
        self.nav, self._next, self._queue = None, seq, []
        if self.running and view is not None:
            return self._advance(view)
        self.current = seq
        return [Current(seq)]

    def start_or_resume(self, view: NavView) -> list[Action]:
        """Entering AUTO: resume the current command (restart it), or start over after a complete mission."""
        if self.total == 0:
            return [Say(C.MAV_SEVERITY_WARNING, "Auto: no mission"), Finished()]
        if self.complete:
            self._reset()
        self.running = True
        if self.nav is not None:
            self._next, self.nav = self.nav.seq, None
        return self._advance(view)

    def stop(self) -> None:
        """Leaving AUTO (the current command restarts when AUTO resumes)."""
        self.running = False

    # ------------------------------------------------------------------ every frame
    def update(self, view: NavView) -> list[Action]:
        if not self.running or self.nav is None:
            return []
        out = self._run_queue(view)
        done, acts = self._verify(view, self.nav)
        out += acts
        if done:
            out.append(Reached(self.nav.seq))
            out += self._advance(view)
        return out

    def landed(self, view: NavView) -> list[Action]:
        """Touchdown in AUTO (a NAV_LAND or the landing of a NAV_RETURN_TO_LAUNCH)."""
        nav = self.nav
        if not self.running or nav is None or nav.cmd not in (C.MAV_CMD_NAV_LAND, C.MAV_CMD_NAV_RETURN_TO_LAUNCH):
            return []
        return [Reached(nav.seq), *self._advance(view)]

    # ------------------------------------------------------------------ sequencing
    def _advance(self, view: NavView) -> list[Action]:
        """Run the DO commands up to the next navigation command and start it, or complete the mission."""
        if self.nav is not None:
            self._prev_dest = self.nav.dest or self._prev_dest
            self._next = self.nav.seq + 1
        self.nav, self._queue, self._cond_until_s = None, [], None
        i = self._next
        while i < len(self.items) and self.items[i][1] not in NAV_COMMANDS:
            self._queue.append(i)
            i += 1
        if i >= len(self.items):
            out = self._run_queue(view)
            self.running, self.complete = False, True
            self._queue = []
            return [*out, Finished()]
        # the DO commands up to the first condition run before the navigation command starts (its leg takes
        # their speeds); a condition starts after it, so that a CONDITION_YAW wins over the leg's heading (as
        # ArduCopter's verify_yaw takes the heading back from the waypoint controller)
        out = self._run_queue(view, conditions=False)
        self.nav = _Nav(i, self.items[i][1])
        self.current = i
        out += [Current(i), *self._start(view, self.nav)]
        return out + self._run_queue(view)

    def _run_queue(self, view: NavView, conditions: bool = True) -> list[Action]:
        """The DO commands at the head of the queue, up to a condition that has not completed (or, without
        ``conditions``, up to the first condition)."""
        out: list[Action] = []
        while self._queue:
            i = self._queue[0]
            frame, cmd, _cur, _auto, p1, p2, p3, p4, *_xyz = self.items[i]
            if not conditions and cmd in CONDITION_COMMANDS:
                return out
            if cmd == C.MAV_CMD_CONDITION_DELAY:
                if self._cond_until_s is None:
                    self._cond_until_s = view.state.t_s + max(0.0, p1)
                if view.state.t_s < self._cond_until_s:
                    return out
            elif cmd == C.MAV_CMD_CONDITION_YAW:
                if self._cond_until_s is None:  # the heading to reach, as the slew will (verify_yaw)
                    turn = 0 if p3 == 0.0 else int(math.copysign(1.0, p3))
                    slew = condition_yaw(view.state.t_s, view.state.target_yaw_rad, p1, p2, turn, p4 > 0.0)
                    self._cond_until_s, self._yaw_final = slew.t0_s + slew.duration_s, slew.final_rad
                    out.append(Yaw(p1, p2, turn, p4 > 0.0))
                    return out
                off = abs(math.remainder(view.state.yaw_rad - self._yaw_final, FULL_TURN_RAD))
                if view.state.t_s < self._cond_until_s or off > YAW_DONE_RAD:
                    return out
            elif cmd == C.MAV_CMD_DO_CHANGE_SPEED and p2 > 0.0:
                out.append(Speed(round(p1), p2))
            self._queue.pop(0)
            self._cond_until_s = None
            out.append(Reached(i))
        return out

    # ------------------------------------------------------------------ navigation commands
    def _location(self, nav: _Nav, view: NavView) -> Vec3:
        frame, _cmd, _cur, _auto, _p1, _p2, _p3, _p4, x, y, z = self.items[nav.seq]
        default = self._prev_dest if self._prev_dest is not None else stopping_point(view)
        return to_world(Location(frame, x, y, z), view.cfg, default)

    def _goto(self, view: NavView, dest: Vec3) -> Goto:
        face = view.cfg.wp_yaw_behavior != 0
        return Goto(dest, heading_to(stopping_point(view), dest) if face else None)

    def _start(self, view: NavView, nav: _Nav) -> list[Action]:
        p1, p3 = self.items[nav.seq][4], self.items[nav.seq][6]
        cmd = nav.cmd
        if cmd == C.MAV_CMD_NAV_TAKEOFF:
            z_now = view.state.pos_m[2]
            alt = self._location(nav, view)[2]
            nav.alt_m = max(alt, z_now + TAKEOFF_MIN_CLIMB_M) if not view.flying else max(alt, z_now)
            return self._takeoff(view, nav)
        if cmd in (C.MAV_CMD_NAV_WAYPOINT, C.MAV_CMD_NAV_LOITER_TIME, C.MAV_CMD_NAV_LOITER_UNLIM):
            nav.dest = self._location(nav, view)
            nav.hold_s = _whole_s(p1) if cmd != C.MAV_CMD_NAV_LOITER_UNLIM else math.inf
            return [self._goto(view, nav.dest)]
        if cmd == C.MAV_CMD_NAV_LOITER_TURNS:
            return self._circle_start(view, nav, p1, p3)
        if cmd == C.MAV_CMD_NAV_DELAY:
            nav.hold_s, nav.since_s = max(0.0, p1), view.state.t_s
            return [Hold()]
        if cmd == C.MAV_CMD_NAV_LAND:
            frame, _c, _cu, _a, _p1, _p2, _p3, _p4, x, y, _z = self.items[nav.seq]
            here = stopping_point(view)
            dest = to_world(Location(frame, x, y, 0.0), view.cfg, here)
            if math.hypot(dest[0] - here[0], dest[1] - here[1]) > view.radius_m:
                nav.dest, nav.stage = (dest[0], dest[1], here[2]), 1
                return [self._goto(view, nav.dest)]
            return [Land()]
        # NAV_RETURN_TO_LAUNCH
        nav.rtl = RtlPlan()
        return nav.rtl.start(view)

    def _takeoff(self, view: NavView, nav: _Nav) -> list[Action]:
        if not view.flying:
            if not view.auto_armed or nav.stage:
                return []
            nav.stage = 1
            return [TakeOff(nav.alt_m)]
        stop = stopping_point(view)
        nav.dest = (stop[0], stop[1], nav.alt_m)
        return [Goto(nav.dest)]

    def _circle_start(self, view: NavView, nav: _Nav, turns: float, radius: float) -> list[Action]:
        cfg = view.cfg
        centre = self._location(nav, view)
        r = float(math.trunc(abs(radius))) if math.isfinite(radius) else 0.0
        r = r if r > 0.0 else cfg.circle_radius_cm / CM_PER_M
        nav.alt_m = centre[2]
        here = stopping_point(view)
        dx, dy = here[0] - centre[0], here[1] - centre[1]
        d = math.hypot(dx, dy)
        ux, uy = (dx / d, dy / d) if d > 0.0 else (1.0, 0.0)
        edge = (centre[0] + r * ux, centre[1] + r * uy, centre[2])
        n = min(TURNS_MAX, math.trunc(turns)) if math.isfinite(turns) and turns > 0.0 else 0
        speed = min(view.speeds.xy_m_s, abs(math.radians(cfg.circle_rate_deg_s)) * r,
                    math.sqrt(0.5 * cfg.wpnav_accel_cm_s2 / CM_PER_M * r))  # fmt: skip
        sweep = (-1.0 if radius >= 0.0 else 1.0) * FULL_TURN_RAD * n
        nav.helix = None
        if n > 0 and speed > 0.0:
            cruise_s = r * abs(sweep) / speed
            ramp = min(DEFAULT_HELIX_RAMP_S, cruise_s)
            nav.helix = Helix(0.0, cruise_s + ramp, (centre[0], centre[1]), r, math.atan2(uy, ux), sweep,
                              here[2], centre[2], ramp)  # fmt: skip
        if abs(d - r) > CIRCLE_EDGE_M:
            nav.dest, nav.stage = edge, 1  # fly to the edge first (ArduCopter: at the circle's altitude)
            return [self._goto(view, edge)]
        return self._circle_begin(view, nav)

    def _circle_begin(self, view: NavView, nav: _Nav) -> list[Action]:
        nav.stage, nav.since_s = 2, view.state.t_s
        if nav.helix is not None:  # it starts from where the vehicle is now
            h = nav.helix
            here = stopping_point(view)
            start = math.atan2(here[1] - h.centre_m[1], here[0] - h.centre_m[0])
            nav.helix = Helix(0.0, h.duration_s, h.centre_m, h.radius_m, start, h.sweep_rad, here[2], nav.alt_m,
                              h.ramp_s)  # fmt: skip
        return self._circle_step(view, nav)

    def _circle_step(self, view: NavView, nav: _Nav) -> list[Action]:
        if nav.helix is None or nav.since_s is None:
            return []
        pos, vel, acc = nav.helix.state(view.state.t_s - nav.since_s)
        return [Follow(Target(pos, vel, acc, view.state.target_yaw_rad))]

    # ------------------------------------------------------------------ verify
    def _verify(self, view: NavView, nav: _Nav) -> tuple[bool, list[Action]]:
        """(complete, actions) of the running navigation command this frame."""
        t = view.state.t_s
        cmd = nav.cmd
        if cmd == C.MAV_CMD_NAV_TAKEOFF:
            if not view.flying or view.climbing:
                return False, (self._takeoff(view, nav) if not view.flying else [])
            if nav.dest is None:  # the climb from the ground is over
                return True, []
            return abs(view.state.target_pos_m[2] - nav.alt_m) <= TAKEOFF_DONE_M, []
        if cmd in (C.MAV_CMD_NAV_WAYPOINT, C.MAV_CMD_NAV_LOITER_TIME, C.MAV_CMD_NAV_LOITER_UNLIM):
            assert nav.dest is not None
            if nav.since_s is None and arrived(view, nav.dest):
                nav.since_s = t
            done = nav.since_s is not None and t - nav.since_s >= nav.hold_s
            return done, ([Say(C.MAV_SEVERITY_INFO, f"Reached command #{nav.seq}")] if done else [])
        if cmd == C.MAV_CMD_NAV_DELAY:
            return nav.since_s is not None and t - nav.since_s >= nav.hold_s, []
        if cmd == C.MAV_CMD_NAV_LOITER_TURNS:
            if nav.stage == 1:
                assert nav.dest is not None
                return False, (self._circle_begin(view, nav) if arrived(view, nav.dest) else [])
            if nav.helix is None or nav.since_s is None or t - nav.since_s >= nav.helix.duration_s:
                return True, []
            return False, self._circle_step(view, nav)
        if cmd == C.MAV_CMD_NAV_LAND:
            if nav.stage == 1 and nav.dest is not None and arrived(view, nav.dest):
                nav.stage = 2
                return False, [Land()]
            return False, []  # complete at touchdown (``landed``)
        assert nav.rtl is not None
        return False, nav.rtl.update(view)  # complete at touchdown
