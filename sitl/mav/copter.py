"""ArduCopter's flight logic as MAVLink sees it: modes, arming, takeoff, LAND, GUID_TIMEOUT and failsafes.

Every arming builds a fresh ``sitl.sim.Vehicle`` from the current parameters and seed, at rest at the start
state (home, z = 0 is the ground; the payload hangs below it in the model), so each flight is a reproducible run
whose physics time starts at the takeoff; the flight itself (take-off climb, stops, LAND's descent, touchdown,
the physics step) is ``sitl.mav.flight.Flight``'s, the base of ``Copter``.

GUIDED targets are checked by ``sitl.mav.guided`` (refusals counted by reason and reported by a STATUSTEXT at
most once a second: ArduCopter does not acknowledge SET_POSITION_TARGET_LOCAL_NED) and kept in the flight envelope
by ``sitl.mav.limiter``. Failsafes on missing targets: GUID_TIMEOUT (ArduCopter's) drops the velocity and
acceleration of a target not renewed in time, so the vehicle stops and holds; PLD_FS_GUID_TIME (this SITL's)
lands a GUIDED flight that had targets once none came for that long. AUTO, RTL, headings and navigation speeds
are ``sitl.mav.navigator``'s, whose position targets take the GUIDED path (``nav_target``); the modes and their
properties are ``sitl.mav.modes``'.
"""

from __future__ import annotations

import math

from flightcore.frames import world_to_ned
from flightcore.records import ZERO3
from flightcore.units import US_PER_S
from flightcore.wire import mavlink
from flightcore.wire.protocol import MASK_POS, YAW_IGNORE
from sitl.mav.flight import SEV_CRITICAL, SEV_INFO, SEV_WARNING, Broadcast, Flight, Notify
from sitl.mav.geo import GLOBAL_FRAMES, RELATIVE_FRAMES, TERRAIN_FRAMES, Location, latlon_valid, to_world
from sitl.mav.guided import (
    FENCE,
    MALFORMED,
    REJECT_REASONS,
    GuidedTarget,
    TargetKind,
    TargetResult,
    message_problem,
    resolve,
)
from sitl.mav.landing import LAND_DETECT_Z_M
from sitl.mav.modes import (
    ARMABLE_MODES,
    AUTO,
    AUTO_OPTION_ALLOW_ARMING,
    BRAKE,
    GUIDED,
    LAND,
    LOITER,
    MODES,
    RTL,
    SPEED_MODES,
    STABILIZE,
    TAKEOFF_MODES,
    mode_name,
)
from sitl.mav.params import ParamState
from sitl.sim import Vehicle

__all__ = ["AUTO", "BRAKE", "GUIDED", "LAND", "LOITER", "MODES", "RTL", "SEV_WARNING", "STABILIZE", "Copter"]
REJECT_TEXT_PERIOD_US = US_PER_S
"""At most one STATUSTEXT per second about rejected SET_POSITION_TARGET_LOCAL_NED messages."""
RESULT_ACCEPTED, RESULT_FAILED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_FAILED
RESULT_DENIED = mavlink.MAV_RESULT_DENIED
SPEED_TYPES = frozenset({mavlink.SPEED_TYPE_AIRSPEED, mavlink.SPEED_TYPE_GROUNDSPEED, mavlink.SPEED_TYPE_CLIMB_SPEED,
                         mavlink.SPEED_TYPE_DESCENT_SPEED})  # fmt: skip
FULL_CIRCLE_DEG = 360.0
UNCHANGED_ALT_FRAMES = RELATIVE_FRAMES | TERRAIN_FRAMES
"""Frames in which a DO_REPOSITION altitude of 0 means "the current altitude" (ArduPilot then refuses it)."""


class Copter(Flight):
    """The simulated ArduCopter: wraps a ``Vehicle`` and drives its target from MAVLink events."""

    def __init__(self, params: ParamState, seed: int, notify: Notify, broadcast: Broadcast | None = None) -> None:
        super().__init__(params, seed, notify, broadcast)
        self.rejections = dict.fromkeys(REJECT_REASONS, 0)
        self.failsafe_lands = 0
        self._last_reject_text_us = -REJECT_TEXT_PERIOD_US

    @property
    def rejected_targets(self) -> int:
        return sum(self.rejections.values())

    # ----------------------------------------------------------------- commands
    def set_mode(self, mode: int) -> int:
        """SET_MODE / MAV_CMD_DO_SET_MODE with an ArduCopter custom mode number."""
        if mode not in MODES:
            self.notify(SEV_WARNING, f"Flight mode change failed: mode {mode} not available")
            return RESULT_FAILED
        if mode == self.mode:
            return RESULT_ACCEPTED
        if mode == AUTO and self.armed and not self._auto_ok():
            self.notify(SEV_WARNING, f"Flight mode change failed {mode_name(mode)}")
            return RESULT_FAILED
        self.nav.leave(self.mode)
        self.mode = mode
        self.epoch += 1
        self.setpoint_t_s = None
        self.landing = False
        self.takeoff_alt_m = None
        if self.flying:
            self.takeoff = None
            if mode == LAND:
                self._begin_land()
            else:  # stop and hold; STABILIZE with centred sticks (no RC here) too; AUTO and RTL then navigate
                self._hold_here()
        elif mode in (LAND, RTL) and self.armed:
            self._disarm_now("Disarming motors")
        self.nav.enter(mode)
        return RESULT_ACCEPTED

    def _auto_ok(self) -> bool:
        """ArduCopter's ``ModeAuto::init`` when armed: a mission, and on the ground one that starts with a take-off."""
        mission = self.nav.mission
        if mission.total == 0:
            return False
        if not self.flying and not mission.starts_with_takeoff():
            self.notify(SEV_CRITICAL, "Auto: Missing Takeoff Cmd")
            return False
        return True

    def prearm_problems(self) -> list[str]:
        sc = self.params.scenario
        out = []
        hover_n = (sc.plant.body.mass_kg + sc.plant.payload.mass_kg) * sc.plant.body.g_m_s2
        if sc.plant.actuator.thrust_max_n <= hover_n:
            out.append(f"MOT_THST_MAX_N {sc.plant.actuator.thrust_max_n:g} N below hover thrust {hover_n:.1f} N")
        if sc.gust.enabled and sc.gust.t_off_s < sc.gust.t_on_s:
            out.append("SIM_GUST_OFF before SIM_GUST_ON")
        return out

    def arm(self, force: bool = False) -> int:
        if self.armed:
            return RESULT_ACCEPTED
        in_auto = self.mode == AUTO and self.params.config.auto_options & AUTO_OPTION_ALLOW_ARMING
        if self.mode not in ARMABLE_MODES and not in_auto:
            self.notify(SEV_CRITICAL, "Arm: Mode not armable")
            return RESULT_FAILED
        problems = [] if force or not self.params.config.arming_check else self.prearm_problems()
        for p in problems:
            self.notify(SEV_CRITICAL, f"PreArm: {p}")
        if problems:
            return RESULT_FAILED
        try:
            vehicle = Vehicle(self.params.scenario, self.seed)
        except ValueError as exc:
            self.notify(SEV_CRITICAL, f"PreArm: {exc}"[:50])
            return RESULT_FAILED
        self.vehicle = vehicle
        self.armed = True
        self.landed_since_us = self.now_us
        self.target_kind = TargetKind.NONE
        self.notify(SEV_INFO, "Arming motors")
        return RESULT_ACCEPTED

    def disarm(self, force: bool = False) -> int:
        if not self.armed:
            return RESULT_ACCEPTED
        if self.flying and not force:
            self.notify(SEV_WARNING, "Disarm refused: flying (force with 21196)")
            return RESULT_FAILED
        self._disarm_now("Disarming motors")
        return RESULT_ACCEPTED

    def request_takeoff(self, alt_m: float) -> int:
        """MAV_CMD_NAV_TAKEOFF (altitude above home, m): ArduCopter's ``do_user_takeoff`` conditions."""
        if not self.armed or self.flying or self.mode not in TAKEOFF_MODES or self.takeoff_alt_m is not None:
            return RESULT_FAILED
        if not math.isfinite(alt_m) or alt_m <= self.vehicle.state().pos_m[2] + LAND_DETECT_Z_M:
            return RESULT_FAILED
        cfg = self.params.config
        if cfg.fence_enable and alt_m > cfg.fence_alt_max_m:
            self.rejections[FENCE] += 1
            self.notify(SEV_WARNING, f"Takeoff: {alt_m:g} m above fence {cfg.fence_alt_max_m:g} m")
            return RESULT_FAILED
        self.queue_takeoff(alt_m)
        return RESULT_ACCEPTED

    def request_land(self) -> int:
        """MAV_CMD_NAV_LAND: switch to LAND (land here)."""
        return self.set_mode(LAND)

    # ----------------------------------------------------------------- GUIDED targets
    def guided_target(self, g: GuidedTarget) -> int:
        """Apply a SET_POSITION_TARGET_LOCAL_NED as ArduCopter does; returns a ``TargetResult``."""
        if self.mode != GUIDED:
            return TargetResult.IGNORED
        problem = message_problem(g)
        if problem is not None:
            return self._reject(problem, hold=problem == MALFORMED)
        if not self.flying:
            return TargetResult.IGNORED  # on the ground GUIDED keeps the vehicle there
        res = resolve(g, self.vehicle.state(), self.params.config)
        if isinstance(res, str):
            return self._reject(res)
        if not g.type_mask & YAW_IGNORE:
            self.nav.yaw = None  # a heading of the client's ends a CONDITION_YAW
        self.nav_target(res.target, res.kind)
        self.setpoint_t_s = self.vehicle.t_s
        return TargetResult.APPLIED

    def _reject(self, reason: str, hold: bool = False) -> int:
        """Count a refused target; ``hold`` stops the vehicle (ArduCopter's answer to a malformed one), else the
        last valid target stays."""
        self.rejections[reason] += 1
        if hold and self.flying:
            self._hold_here()
        if self.now_us - self._last_reject_text_us >= REJECT_TEXT_PERIOD_US:
            self._last_reject_text_us = self.now_us
            self.notify(SEV_WARNING, f"Guided: bad SET_POSITION_TARGET {reason} ({self.rejected_targets})")
        return TargetResult.REJECTED

    def _target_timeouts(self, t: float) -> None:
        """GUID_TIMEOUT (stop: velocity and acceleration dropped) and PLD_FS_GUID_TIME (LAND)."""
        cfg = self.params.config
        if (
            self.mode == GUIDED
            and cfg.guided_fs_time_s > 0.0
            and self.setpoint_t_s is not None
            and t - self.setpoint_t_s >= cfg.guided_fs_time_s
        ):
            self.failsafe_lands += 1
            self.notify(SEV_CRITICAL, f"Failsafe: no GUIDED target for {cfg.guided_fs_time_s:g} s, LAND")
            self.set_mode(LAND)
            return
        if (
            self.target_kind != TargetKind.NONE
            and self.target_kind != TargetKind.POS
            and t - self.target_t_s > cfg.guid_timeout_s
        ):
            # ArduCopter: velocity and acceleration zeroed, position kept; the brake starts from the vehicle's
            # velocity (what it can stop from: a target accelerating for GUID_TIMEOUT may be far faster)
            st = self.vehicle.state()
            self._shape(st.target_pos_m, st.vel_m_s, ZERO3, None)
            self.notify(SEV_INFO, f"Guided: no target for {cfg.guid_timeout_s:g} s, stopping")


    def _touchdown(self) -> None:
        """LAND disarms at touchdown; AUTO's and RTL's landings end their command (and then disarm)."""
        if self.mode == LAND:
            self._disarm_now("Disarming motors")
        elif self.mode in (AUTO, RTL):
            self.nav.touchdown()

    # ----------------------------------------------------------------- global positions, AUTO
    def reposition(self, loc: Location, change_mode: bool) -> int:
        """MAV_CMD_DO_REPOSITION as ArduCopter's ``handle_command_int_do_reposition``: outside GUIDED only with
        MAV_DO_REPOSITION_FLAGS_CHANGE_MODE (the mode then changes to GUIDED), a location that needs the current
        position filled in (latitude = longitude = 0, or a relative altitude 0) is refused, and the target takes
        the path of a GUIDED position target (fence, PLD_TGT_JUMP, the envelope's shaped move at WPNAV_SPEED)."""
        if self.mode != GUIDED and not change_mode:
            return RESULT_DENIED
        if loc.frame not in GLOBAL_FRAMES or not latlon_valid(loc.lat_e7, loc.lon_e7) or not loc.has_latlon:
            return RESULT_DENIED
        if not math.isfinite(loc.alt_m) or (loc.alt_m == 0.0 and loc.frame in UNCHANGED_ALT_FRAMES):
            return RESULT_DENIED
        pos = to_world(loc, self.params.config, self.vehicle.state().target_pos_m)
        g = GuidedTarget(mavlink.MAV_FRAME_LOCAL_NED, MASK_POS, world_to_ned(*pos), ZERO3, ZERO3, 0.0, 0.0)
        if self.flying and isinstance(resolve(g, self.vehicle.state(), self.params.config), str):
            return RESULT_FAILED  # checked before the mode changes, as ArduCopter's set_destination
        if self.mode != GUIDED and self.set_mode(GUIDED) != RESULT_ACCEPTED:
            return RESULT_FAILED
        return RESULT_FAILED if self.guided_target(g) == TargetResult.REJECTED else RESULT_ACCEPTED

    def mission_start(self) -> int:
        """MAV_CMD_MISSION_START: AUTO, the mission (re)started, and an AUTO take-off allowed (auto_armed)."""
        if self.set_mode(AUTO) != RESULT_ACCEPTED:
            return RESULT_FAILED
        self.nav.mission_start()
        return RESULT_ACCEPTED

    def change_speed(self, kind: int, m_s: float) -> int:
        """MAV_CMD_DO_CHANGE_SPEED: a speed type and a speed > 0, in the modes that take it (AUTO, GUIDED)."""
        if not (math.isfinite(m_s) and m_s > 0.0) or kind not in SPEED_TYPES:
            return RESULT_DENIED
        if self.mode not in SPEED_MODES:
            return RESULT_FAILED
        self.nav.change_speed(kind, m_s)
        return RESULT_ACCEPTED

    def condition_yaw(self, angle_deg: float, rate_deg_s: float, direction: float, relative: float) -> int:
        """MAV_CMD_CONDITION_YAW as a command: angle 0..360, relative 0 or 1 (ArduCopter's checks)."""
        if not (0.0 <= angle_deg <= FULL_CIRCLE_DEG and relative in (0.0, 1.0) and math.isfinite(rate_deg_s)):
            return RESULT_FAILED
        if not math.isfinite(direction):
            return RESULT_FAILED
        turn = 0 if direction == 0.0 else int(math.copysign(1.0, direction))
        self.nav.condition_yaw(angle_deg, rate_deg_s, turn, relative > 0.0)
        return RESULT_ACCEPTED
