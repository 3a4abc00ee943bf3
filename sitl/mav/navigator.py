"""The flight layer's own navigation: AUTO's mission, RTL, headings (CONDITION_YAW) and speeds (DO_CHANGE_SPEED).

``sitl.mav.auto`` and ``sitl.mav.rtl`` decide, from a ``NavView`` each telemetry frame, what to fly; this module
carries their actions out on the ``Copter``: each ``Goto`` is a leg (``sitl.mav.scurve``, a jerk-limited S-curve
at the ``NavSpeeds``, WPNAV_ACCEL and WPNAV_JERK) whose target goes every frame the path of a GUIDED target
(``Copter.nav_target``: the flight envelope); it keeps the heading slew (``sitl.mav.yaw``) on whatever target is
held, and sends MISSION_CURRENT / MISSION_ITEM_REACHED. The speeds are WPNAV_SPEED, WPNAV_SPEED_UP and
WPNAV_SPEED_DN (read when used); DO_CHANGE_SPEED overrides them until the next mode change (ArduCopter
re-initialises its navigation with each mode). It is also the mission protocol's ``MissionListener``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from flightcore.frames import world_to_ned
from flightcore.records import Target, Vec3
from flightcore.wire import mavlink
from flightcore.wire.protocol import MASK_POS
from sitl.mav import nav as N
from sitl.mav.auto import MissionRunner
from sitl.mav.geo import MISSION_LOCATION_FRAMES, Location, latlon_valid, to_world
from sitl.mav.guided import GuidedTarget, TargetKind, TargetResult
from sitl.mav.modes import AUTO, AUTO_OPTION_TAKEOFF_NO_THROTTLE, GUIDED, RTL, YAW_MODES
from sitl.mav.rtl import RtlPlan
from sitl.mav.scurve import LineLeg
from sitl.mav.yaw import YawSlew, condition_yaw, turn_to

if TYPE_CHECKING:
    from sitl.mav.copter import Copter

C = mavlink
SPEED_TYPES_XY = frozenset({C.SPEED_TYPE_AIRSPEED, C.SPEED_TYPE_GROUNDSPEED})
UINT16_NONE = 0xFFFF
"""MISSION_CURRENT.total when there is no mission."""
MISSION_MODE_AUTO, MISSION_MODE_SUSPENDED = 1, 2


class Navigator:
    """AUTO, RTL, heading slews and speeds of one ``Copter``."""

    def __init__(self, copter: Copter) -> None:
        self.c = copter
        self.mission = MissionRunner()
        self.rtl: RtlPlan | None = None
        self.goal: Vec3 | None = None
        """The position the flight layer flies to now (a Goto), re-sent with the heading while it turns."""
        self.leg: LineLeg | None = None
        """The S-curve to ``goal`` while it is flown; its target goes out every frame."""
        self.pending: N.Goto | None = None
        """A Goto waiting for the vehicle to finish the stop of a mode change."""
        self.yaw: YawSlew | None = None
        self.overrides = N.SpeedOverrides()

    # ------------------------------------------------------------------ views
    def view(self) -> N.NavView:
        c = self.c
        cfg = c.params.config
        auto_armed = c.auto_armed or (c.mode == AUTO and bool(cfg.auto_options & AUTO_OPTION_TAKEOFF_NO_THROTTLE))
        return N.NavView(c.vehicle.state(), cfg, c.flying, c.takeoff is not None or c.takeoff_alt_m is not None,
                         auto_armed and c.armed, self.speeds)  # fmt: skip

    def mission_current(self) -> Any:
        m = self.mission
        total = m.total if m.total > 0 else UINT16_NONE
        mode = MISSION_MODE_AUTO if self.c.mode == AUTO else MISSION_MODE_SUSPENDED
        return C.MAVLink_mission_current_message(m.current, total, m.state, mode)

    # ------------------------------------------------------------------ modes
    def enter(self, mode: int) -> None:
        """The copter has just changed to ``mode`` (and, in the air, started to stop where it is)."""
        self.goal = self.yaw = self.rtl = self.leg = self.pending = None
        self.set_overrides(N.SpeedOverrides())
        if mode == AUTO:
            self.apply(self.mission.start_or_resume(self.view()))
        elif mode == RTL and self.c.flying:
            self.rtl = RtlPlan()
            self.apply(self.rtl.start(self.view()))

    def leave(self, mode: int) -> None:
        if mode == AUTO:
            self.mission.stop()
            self.c.broadcast(self.mission_current())
        self.rtl = None

    def frame(self) -> None:
        """Once per telemetry frame while armed: the mission or RTL, then the leg and the heading."""
        c = self.c
        if c.mode == AUTO and self.mission.running:
            self.apply(self.mission.update(self.view()))
        elif c.mode == RTL and self.rtl is not None and c.flying:
            self.apply(self.rtl.update(self.view()))
        self._fly()

    def touchdown(self) -> None:
        """The land detector saw the vehicle land in AUTO or RTL."""
        if self.c.mode == AUTO:
            self.apply(self.mission.landed(self.view()))
        elif self.c.mode == RTL and self.rtl is not None:
            self.rtl.landed()
            self.apply([N.Finished()])

    # ------------------------------------------------------------------ actions
    def apply(self, actions: Sequence[N.Action]) -> None:
        c = self.c
        for a in actions:
            if isinstance(a, N.Goto):
                self._goto(a)
            elif isinstance(a, N.Follow):
                self.goal = self.leg = self.pending = None
                c.nav_target(self._headed(a.target), TargetKind.POS_VEL)
            elif isinstance(a, N.TakeOff):
                c.queue_takeoff(a.alt_m)
            elif isinstance(a, N.Land):
                self.goal = self.yaw = self.leg = self.pending = None
                c.begin_land()
            elif isinstance(a, N.Hold):
                self.goal = self.leg = self.pending = None
                if c.flying:
                    c.hold_here()
            elif isinstance(a, N.Yaw):
                self.yaw = condition_yaw(c.vehicle.t_s, c.vehicle.state().target_yaw_rad, a.angle_deg,
                                         a.rate_deg_s, a.direction, a.relative)  # fmt: skip
            elif isinstance(a, N.Speed):
                self.change_speed(a.kind, a.m_s)
            elif isinstance(a, N.Say):
                c.notify(a.severity, a.text)
            elif isinstance(a, N.Reached):
                c.broadcast(C.MAVLink_mission_item_reached_message(a.seq))
            elif isinstance(a, N.Current):
                c.broadcast(self.mission_current())
            elif isinstance(a, N.Finished):
                self.goal = self.leg = self.pending = None
                if c.flying:
                    c.hold_here()
                elif c.armed:
                    c.disarm_landed()

    def _goto(self, a: N.Goto) -> None:
        """Fly a leg to the point: from the held target once it is at rest (after the stop a mode change makes)."""
        c = self.c
        self.goal, self.leg, self.pending = a.pos_m, None, a
        if c.flying and c.shaping is None:
            self._start_leg()

    def _start_leg(self) -> None:
        c, a = self.c, self.pending
        assert a is not None
        self.pending = None
        st, cfg = c.vehicle.state(), c.params.config
        if a.heading_rad is not None:
            self.yaw = turn_to(st.t_s, st.target_yaw_rad, a.heading_rad)
        self.leg = LineLeg.plan(st.t_s, st.target_pos_m, a.pos_m, self.speeds, cfg.wpnav_accel_cm_s2 / N.CM_PER_M,
                                cfg.wpnav_accel_z_cm_s2 / N.CM_PER_M, cfg.wpnav_jerk_m_s3)  # fmt: skip

    def _headed(self, target: Target) -> Target:
        """``target`` with the heading of the slew in progress, or the heading held now."""
        t = self.c.vehicle.t_s
        if self.yaw is None:
            return dataclasses.replace(target, yaw_rad=self.c.vehicle.state().target_yaw_rad, yaw_rate_rad_s=0.0)
        return dataclasses.replace(target, yaw_rad=self.yaw.yaw(t), yaw_rate_rad_s=self.yaw.rate(t))

    def _fly(self) -> None:
        """The leg's target and the heading slew, every frame in the air."""
        c = self.c
        if not c.flying or c.takeoff is not None or c.landing:
            return
        t = c.vehicle.t_s
        if self.pending is not None and c.shaping is None:
            self._start_leg()
        if self.leg is not None:
            done = self.leg.done(t)
            c.nav_target(self._headed(Target(*self.leg.state(t))), TargetKind.POS if done else TargetKind.POS_VEL)
            self.leg = None if done else self.leg
        elif self.yaw is not None and self.pending is None:
            if self.goal is not None:
                c.nav_target(self._headed(Target(self.goal)), TargetKind.POS)
            else:
                c.set_heading(self.yaw.yaw(t), self.yaw.rate(t))
        if self.yaw is not None and self.yaw.done(t):
            self.yaw = None

    # ------------------------------------------------------------------ commands
    @property
    def speeds(self) -> N.NavSpeeds:
        """The navigation speeds now: the parameters', or DO_CHANGE_SPEED's in this mode."""
        return self.overrides.speeds(self.c.params.config)

    def set_overrides(self, overrides: N.SpeedOverrides) -> None:
        self.overrides = overrides
        self.c.limiter.set_overrides(overrides)

    def change_speed(self, kind: int, m_s: float) -> None:
        o = self.overrides
        if kind == C.SPEED_TYPE_CLIMB_SPEED:
            o = dataclasses.replace(o, up_m_s=m_s)
        elif kind == C.SPEED_TYPE_DESCENT_SPEED:
            o = dataclasses.replace(o, down_m_s=m_s)
        elif kind in SPEED_TYPES_XY:
            o = dataclasses.replace(o, xy_m_s=m_s)
        self.set_overrides(o)

    def condition_yaw(self, angle_deg: float, rate_deg_s: float, direction: int, relative: bool) -> None:
        """MAV_CMD_CONDITION_YAW as a command: turns the held target in GUIDED and AUTO, in the air."""
        c = self.c
        if c.mode in YAW_MODES and c.flying:
            self.apply([N.Yaw(angle_deg, rate_deg_s, direction, relative)])

    def mission_start(self) -> None:
        """MAV_CMD_MISSION_START in AUTO: the take-off may start, and the mission runs (again)."""
        self.c.auto_armed = True
        if not self.mission.running:
            self.apply(self.mission.start_or_resume(self.view()))

    # ------------------------------------------------------------------ MissionListener
    def mission_changed(self, items: Sequence[tuple]) -> bool:
        m = self.mission
        if not items and m.running:
            return False  # ArduPilot does not clear a running mission
        seq, running = m.nav.seq if m.nav is not None else None, m.running
        m.load(items)
        if running and seq is not None and self.c.mode == AUTO:  # ArduCopter restarts the current command
            self.c.notify(C.MAV_SEVERITY_CRITICAL, "Auto mission changed, restarted command")
            if m.set_current(seq, None) is None:
                m.set_current(len(items) - 1, None)
            self.apply(m.start_or_resume(self.view()))
        self.c.broadcast(self.mission_current())
        return True

    def set_current(self, seq: int) -> bool:
        acts = self.mission.set_current(seq, self.view() if self.c.mode == AUTO else None)
        if acts is None:
            return False
        self.apply(acts)
        return True

    def guided_item(self, frame: int, command: int, params: tuple[float, ...], x: int, y: int, z: float) -> int:
        """A MISSION_ITEM with current 2 (ArduCopter's ``do_guided``): in GUIDED, NAV_WAYPOINT flies there,
        CONDITION_YAW turns; anything else, or another mode, is MAV_MISSION_ERROR."""
        c = self.c
        if c.mode != GUIDED:
            return C.MAV_MISSION_ERROR
        if command == C.MAV_CMD_CONDITION_YAW:
            self.condition_yaw(params[0], params[1], 0 if params[2] == 0.0 else int(math.copysign(1.0, params[2])),
                               params[3] > 0.0)  # fmt: skip
            return C.MAV_MISSION_ACCEPTED
        if command != C.MAV_CMD_NAV_WAYPOINT:
            return C.MAV_MISSION_ERROR
        if frame not in MISSION_LOCATION_FRAMES:
            return C.MAV_MISSION_UNSUPPORTED_FRAME
        if not latlon_valid(x, y):
            return C.MAV_MISSION_INVALID_PARAM5_X
        here = c.vehicle.state().target_pos_m
        pos = to_world(Location(frame, x, y, z), c.params.config, here)
        result = c.guided_target(GuidedTarget(C.MAV_FRAME_LOCAL_NED, MASK_POS, world_to_ned(*pos), (0.0,) * 3,
                                              (0.0,) * 3, 0.0, 0.0))  # fmt: skip
        return C.MAV_MISSION_ERROR if result == TargetResult.REJECTED else C.MAV_MISSION_ACCEPTED
