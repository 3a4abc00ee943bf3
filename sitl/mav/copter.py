"""ArduCopter's flight logic as MAVLink sees it: modes, arming, takeoff, LAND, GUID_TIMEOUT and failsafes.

The physics has no ground model, so this layer owns the landed state. On the ground (disarmed, armed waiting
for a takeoff, or landed) the vehicle is not ticked: it rests at its state and the published measurements are
those of a level vehicle at rest (exact: the sensor models run in flight only). Every arming builds a fresh
``sitl.sim.Vehicle`` from the current parameters and seed, at rest at the start state (home, z = 0 is the
ground; the payload hangs below it in the model), so each flight is a reproducible run whose physics time
starts at the takeoff. A takeoff starts on the next telemetry-frame boundary, so the sensors sample on the
frame clock. The vehicle is read through its frozen ``VehicleState`` only.

GUIDED targets are checked by ``sitl.mav.guided`` (refusals counted by reason and reported by a STATUSTEXT at
most once a second: ArduCopter does not acknowledge SET_POSITION_TARGET_LOCAL_NED) and kept in the flight envelope
by ``sitl.mav.limiter``; ``sitl.mav.crash`` disarms a crashed vehicle; stops and LAND's entry are
``sitl.mav.ramp.VelocityRamp``s; touchdown is ``sitl.mav.landing.LandDetector``'s. Failsafes on missing targets:
GUID_TIMEOUT (ArduCopter's) drops the velocity and acceleration of a target not renewed in time, so the vehicle
stops and holds; PLD_FS_GUID_TIME (this SITL's) lands a GUIDED flight that had targets once none came for that long.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from flightcore.records import ZERO3, Target, Telemetry, Vec3
from flightcore.trajectory import MinJerkLine, min_jerk_duration_s
from flightcore.units import US_PER_S
from flightcore.wire import mavlink
from sitl.mav import ground
from sitl.mav.crash import CRASH_TEXT, CrashCheck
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
from sitl.mav.landing import LAND_DETECT_Z_M, LandDetector, Landing
from sitl.mav.limiter import GuidedLimiter
from sitl.mav.params import ParamState
from sitl.mav.ramp import LAND_ACCEL_Z_M_S2, VelocityRamp
from sitl.sim import Vehicle

STABILIZE = mavlink.COPTER_MODE_STABILIZE
GUIDED = mavlink.COPTER_MODE_GUIDED
LAND = mavlink.COPTER_MODE_LAND
BRAKE = mavlink.COPTER_MODE_BRAKE
MODES = {STABILIZE: "STABILIZE", GUIDED: "GUIDED", LAND: "LAND", BRAKE: "BRAKE"}
ARMABLE_MODES = frozenset({STABILIZE, GUIDED})
"""ArduCopter's LAND and BRAKE do not allow arming."""
REJECT_TEXT_PERIOD_US = US_PER_S
"""At most one STATUSTEXT per second about rejected SET_POSITION_TARGET_LOCAL_NED messages."""
RESULT_ACCEPTED, RESULT_FAILED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_FAILED
SEV_INFO, SEV_WARNING = mavlink.MAV_SEVERITY_INFO, mavlink.MAV_SEVERITY_WARNING
SEV_CRITICAL = mavlink.MAV_SEVERITY_CRITICAL

Notify = Callable[[int, str], None]


class Copter:
    """The simulated ArduCopter: wraps a ``Vehicle`` and drives its GUIDED target from MAVLink events."""

    def __init__(self, params: ParamState, seed: int, notify: Notify) -> None:
        self.params = params
        self.seed = seed
        self.notify = notify
        self.vehicle = Vehicle(params.scenario, seed)
        sc = params.scenario
        self.tick_us = round(US_PER_S / self.vehicle.tick_rate_hz)
        self.frame_us = round(US_PER_S / sc.sensors.telemetry_rate_hz)
        self.mode = STABILIZE
        self.armed = self.flying = False
        self.flight = 0
        self.now_us = 0
        self.offset_us = 0
        """Boot time (µs) of the vehicle's t = 0: boot_us = round(t_s * 1e6) + offset_us."""
        self.takeoff: MinJerkLine | None = None
        self.takeoff_alt_m: float | None = None
        self.landing_ground_t_s: float | None = None
        self.shaping: VelocityRamp | None = None
        """A stop or LAND entry in progress: its target is set every tick until it is done."""
        self.landed_since_us: int | None = None
        self.target_kind = TargetKind.NONE
        self.target_t_s = 0.0
        self.setpoint_t_s: float | None = None
        """Vehicle time of the latest valid GUIDED target of this GUIDED flight (None: none yet)."""
        self.rejections = dict.fromkeys(REJECT_REASONS, 0)
        self.failsafe_lands = 0
        self.epoch = 0
        """Bumped on every mode change and disarm: a GUIDED claim (``sitl.mav.commander``) lasts one epoch."""
        self._takeoff_yaw = 0.0
        self._ground_pose = (0.0, 0.0, 0.0, 0.0)
        self._land_detector = LandDetector()
        self._last_reject_text_us = -REJECT_TEXT_PERIOD_US
        self.limiter = GuidedLimiter(self.tick_us / US_PER_S)  # the envelope between client targets and autopilot
        self.crash_check = CrashCheck()
        self.crash_reason: str | None = None  # why this flight crashed (None: it did not)

    # ----------------------------------------------------------------- state seen on MAVLink
    @property
    def landed_state(self) -> int:
        if not self.flying:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.takeoff is not None:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.mode == LAND:
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    @property
    def rejected_targets(self) -> int:
        return sum(self.rejections.values())

    def telemetry(self, now_us: int) -> Telemetry:
        """The published measurements at boot time ``now_us``, sample times in vehicle time.

        ``offset_us`` maps them to boot time; on the ground the samples are taken now.
        """
        g = self.params.scenario.plant.body.g_m_s2
        if not self.flying:
            t = self.vehicle.t_s
            self.offset_us = now_us - round(t * US_PER_S)
            return ground.at_rest(t, t, self._pose(), g)
        return ground.complete(self.vehicle.telemetry(), self._ground_pose, g)

    def _pose(self) -> ground.Pose:
        st = self.vehicle.state()
        return st.pos_m[0], st.pos_m[1], st.pos_m[2], st.yaw_rad

    # ----------------------------------------------------------------- commands
    def set_mode(self, mode: int) -> int:
        """SET_MODE / MAV_CMD_DO_SET_MODE with an ArduCopter custom mode number."""
        if mode not in MODES:
            self.notify(SEV_WARNING, f"Flight mode change failed: mode {mode} not available")
            return RESULT_FAILED
        if mode == self.mode:
            return RESULT_ACCEPTED
        self.mode = mode
        self.epoch += 1
        self.setpoint_t_s = None
        if self.flying:
            self.takeoff = None
            self.takeoff_alt_m = None
            if mode == LAND:
                self._begin_land()
            else:  # GUIDED / BRAKE stop and hold; STABILIZE with centred sticks (no RC here) holds too
                self._hold_here()
        elif mode == LAND and self.armed:
            self.takeoff_alt_m = None
            self._disarm_now("Disarming motors")
        return RESULT_ACCEPTED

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
        if self.mode not in ARMABLE_MODES:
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

    def _disarm_now(self, text: str, severity: int = SEV_INFO) -> None:
        self.limiter.reset()
        self.armed = False
        self.epoch += 1
        self.flying = False
        self.shaping = None
        self.takeoff = None
        self.takeoff_alt_m = None
        self.landed_since_us = None
        self.notify(severity, text)

    def request_takeoff(self, alt_m: float) -> int:
        """MAV_CMD_NAV_TAKEOFF (altitude above home, m): ArduCopter's ``do_user_takeoff`` conditions."""
        if not self.armed or self.flying or self.mode != GUIDED or self.takeoff_alt_m is not None:
            return RESULT_FAILED
        if not math.isfinite(alt_m) or alt_m <= self.vehicle.state().pos_m[2] + LAND_DETECT_Z_M:
            return RESULT_FAILED
        cfg = self.params.config
        if cfg.fence_enable and alt_m > cfg.fence_alt_max_m:
            self.rejections[FENCE] += 1
            self.notify(SEV_WARNING, f"Takeoff: {alt_m:g} m above fence {cfg.fence_alt_max_m:g} m")
            return RESULT_FAILED
        self.takeoff_alt_m = alt_m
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
        res = resolve(g, st := self.vehicle.state(), self.params.config)
        if isinstance(res, str):
            return self._reject(res)
        t = self.vehicle.t_s
        self.takeoff = None
        self.takeoff_alt_m = None
        self.vehicle.set_target(self.limiter.accept(res.target, res.kind, st, self.params))
        self.shaping = None
        self.target_kind = res.kind
        self.target_t_s = t
        self.setpoint_t_s = t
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

    def _hold_here(self) -> None:
        """Stop where the vehicle is (braking horizontally from its velocity) and hold."""
        st = self.vehicle.state()
        self._shape(st.pos_m, st.vel_m_s, ZERO3, None)

    def _shape(self, pos_m: Vec3, vel0_m_s: Vec3, vel1_m_s: Vec3, accel_z_m_s2: float | None) -> None:
        """Target ``pos_m`` moving at ``vel0_m_s`` now, at ``vel1_m_s`` after a ``VelocityRamp``."""
        t = self.vehicle.t_s
        ramp = VelocityRamp.start(t, pos_m, vel0_m_s, vel1_m_s, self.vehicle.state().target_yaw_rad, accel_z_m_s2)
        self.limiter.reset()
        self.shaping = None if ramp.done(t) else ramp
        self.vehicle.set_target(ramp.target(t))
        self.target_kind = TargetKind.NONE
        self.landing_ground_t_s = None

    def _begin_land(self) -> None:
        """LAND here: stop horizontally and ramp the descent rate up to LAND_SPEED."""
        st = self.vehicle.state()
        v = self.params.config.land_speed_cm_s / 100.0
        self._shape(st.pos_m, st.vel_m_s, (0.0, 0.0, -v), LAND_ACCEL_Z_M_S2)

    # ----------------------------------------------------------------- time
    def _start_flight(self) -> None:
        veh = self.vehicle
        st = veh.state()
        t = veh.t_s
        self.offset_us = self.now_us - round(t * US_PER_S)
        alt = self.takeoff_alt_m
        assert alt is not None
        self.takeoff_alt_m = None
        start = st.pos_m
        v = self.params.config.wpnav_speed_up_cm_s / 100.0
        self.takeoff = MinJerkLine(
            t, min_jerk_duration_s(alt - start[2], v), start, (start[0], start[1], alt), "takeoff"
        )
        self._takeoff_yaw = st.yaw_rad
        self._ground_pose = self._pose()
        veh.reset_attitude_command()
        self.flying = True
        self._land_detector.reset()
        self.flight += 1
        self.landed_since_us = None
        self.target_kind = TargetKind.NONE
        self.setpoint_t_s = None
        self.shaping = None
        self.limiter.reset()
        self.crash_check.reset()
        self.crash_reason = None

    def step(self, now_us: int) -> None:
        """One autopilot period starting at boot time ``now_us``: flight logic, then the physics if flying."""
        self.now_us = now_us
        if self.takeoff_alt_m is not None and now_us % self.frame_us == 0:
            self._start_flight()
        if not self.flying:
            delay = self.params.config.disarm_delay_s
            if (
                self.armed
                and delay > 0
                and self.landed_since_us is not None
                and now_us - self.landed_since_us >= delay * US_PER_S
                and self.takeoff_alt_m is None
            ):
                self._disarm_now("Disarming motors")
            return
        veh = self.vehicle
        t = veh.t_s
        tk = self.takeoff
        if tk is not None:
            pos, vel, acc = tk.state(t)
            veh.set_target(Target(pos, vel, acc, self._takeoff_yaw))
            if t >= tk.t0_s + tk.duration_s:
                self.takeoff = None
        else:
            ramp = self.shaping
            if ramp is not None:
                veh.set_target(ramp.target(t))
                if ramp.done(t):
                    self.shaping = None  # the held target goes on at the ramp's final velocity by itself
            if self.mode == LAND:
                self._land_logic(t)
            else:
                self._target_timeouts(t)
            if (limited := self.limiter.tick(veh.state(), self.params, now_us % self.frame_us == 0)) is not None:
                veh.set_target(limited)  # the envelope limits the client's target
        veh.tick()
        self._detect_landing()
        if self.flying and self.params.config.crash_check and now_us % self.frame_us == 0:
            self.crash_reason = self.crash_check.update(veh.state())
            if self.crash_reason is not None:
                self._disarm_now(CRASH_TEXT, SEV_CRITICAL)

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

    def _land_logic(self, t: float) -> None:
        """Once LAND's descending target reaches the ground, hold it there (the land detector takes over)."""
        st = self.vehicle.state()
        if self.landing_ground_t_s is None and st.target_pos_m[2] <= 0.0:
            p = st.target.pos_m
            self.vehicle.set_target(Target((p[0], p[1], 0.0), yaw_rad=st.target_yaw_rad))
            self.landing_ground_t_s = t
            self.shaping = None

    def _detect_landing(self) -> None:
        if self.takeoff is not None:
            return
        st = self.vehicle.state()
        seen = self._land_detector.update(st)
        if seen == Landing.HARD_TOUCHDOWN:
            self.notify(SEV_CRITICAL, f"Hard landing at {-st.vel_m_s[2]:.1f} m/s")
        if seen != Landing.LANDED:
            return
        self.flying = False
        self.landed_since_us = self.now_us + self.tick_us
        self.landing_ground_t_s = None
        self.target_kind = TargetKind.NONE
        self.notify(SEV_INFO, "Land complete")
        if self.mode == LAND:
            self._disarm_now("Disarming motors")
