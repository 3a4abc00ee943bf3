"""The flight in progress: the take-off climb, stops and LAND's descent, the physics step, touchdown.

The physics has no ground model, so this layer owns the landed state. On the ground (disarmed, armed waiting
for a takeoff, or landed) the vehicle is not ticked: it rests at its state and the published measurements are
those of a level vehicle at rest (exact: the sensor models run in flight only). A takeoff starts on the next
telemetry-frame boundary, so the sensors sample on the frame clock. Stops and LAND's entry are
``sitl.mav.ramp.VelocityRamp``s, touchdown is ``sitl.mav.landing.LandDetector``'s, ``sitl.mav.crash`` disarms a
crashed vehicle; targets reach the autopilot through the flight envelope (``sitl.mav.limiter``). ``Flight`` is the
base of ``sitl.mav.copter.Copter``, which adds the commands (modes, arming, GUIDED targets, failsafes) and
implements the two hooks, ``_target_timeouts`` and ``_touchdown``. The vehicle is read through its frozen
``VehicleState`` only.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

from flightcore.records import ZERO3, Target, Telemetry, Vec3
from flightcore.trajectory import MinJerkLine, min_jerk_duration_s
from flightcore.units import US_PER_S
from flightcore.wire import mavlink
from sitl.mav import ground
from sitl.mav.crash import CRASH_TEXT, CrashCheck
from sitl.mav.guided import TargetKind
from sitl.mav.landing import LandDetector, Landing
from sitl.mav.limiter import GuidedLimiter
from sitl.mav.modes import STABILIZE
from sitl.mav.navigator import Navigator
from sitl.mav.params import ParamState
from sitl.mav.ramp import LAND_ACCEL_Z_M_S2, VelocityRamp
from sitl.sim import Vehicle

SEV_INFO, SEV_WARNING = mavlink.MAV_SEVERITY_INFO, mavlink.MAV_SEVERITY_WARNING
SEV_CRITICAL = mavlink.MAV_SEVERITY_CRITICAL
CM_PER_M = 100.0

Notify = Callable[[int, str], None]
Broadcast = Callable[[Any], None]


class Flight:
    """A ``Vehicle`` and the state of its flight; ticked by ``step``."""

    def __init__(self, params: ParamState, seed: int, notify: Notify, broadcast: Broadcast | None = None) -> None:
        self.params = params
        self.seed = seed
        self.notify = notify
        self.broadcast: Broadcast = broadcast or (lambda _msg: None)
        """Sends a MAVLink message to every link (MISSION_CURRENT, MISSION_ITEM_REACHED)."""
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
        self.epoch = 0
        """Bumped on every mode change and disarm: a GUIDED claim (``sitl.mav.commander``) lasts one epoch."""
        self._takeoff_yaw = 0.0
        self._ground_pose = (0.0, 0.0, 0.0, 0.0)
        self._land_detector = LandDetector()
        self.limiter = GuidedLimiter(self.tick_us / US_PER_S)  # the envelope between client targets and autopilot
        self.crash_check = CrashCheck()
        self.crash_reason: str | None = None  # why this flight crashed (None: it did not)
        self.landing = False
        """LAND's descent is under way (LAND, or AUTO's and RTL's landing)."""
        self.auto_armed = False
        """ArduCopter's ``ap.auto_armed``: set by a take-off or MISSION_START, cleared at disarm (no RC here)."""
        self.nav = Navigator(self)  # type: ignore[arg-type]  # a Copter: the navigator changes modes too

    # ----------------------------------------------------------------- hooks (``Copter``'s)
    def _target_timeouts(self, t: float) -> None:
        """Failsafes on missing targets, every tick in flight (not while landing)."""

    def _touchdown(self) -> None:
        """The land detector has just seen the vehicle land."""

    # ----------------------------------------------------------------- state seen on MAVLink
    @property
    def landed_state(self) -> int:
        if not self.flying:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.takeoff is not None:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.landing:
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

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

    def _disarm_now(self, text: str, severity: int = SEV_INFO) -> None:
        self.limiter.reset()
        self.armed = False
        self.epoch += 1
        self.flying = False
        self.shaping = None
        self.takeoff = None
        self.takeoff_alt_m = None
        self.landed_since_us = None
        self.landing = self.auto_armed = False
        self.notify(severity, text)

    def disarm_landed(self) -> None:
        """Disarm on the ground (AUTO's mission over, RTL landed)."""
        self._disarm_now("Disarming motors")

    def queue_takeoff(self, alt_m: float) -> None:
        """Take off to ``alt_m`` at the next telemetry frame (GUIDED/LOITER's take-off, AUTO's NAV_TAKEOFF)."""
        if self.armed and not self.flying:
            self.takeoff_alt_m = alt_m
            self.auto_armed = True

    # ----------------------------------------------------------------- targets
    def nav_target(self, target: Target, kind: int) -> None:
        """Hand a position/velocity target to the autopilot through the flight envelope (a GUIDED client's, or
        the flight layer's own navigation: AUTO, RTL, DO_REPOSITION)."""
        if not self.flying:
            return
        self.takeoff = None
        self.takeoff_alt_m = None
        self.vehicle.set_target(self.limiter.accept(target, kind, self.vehicle.state(), self.params))
        self.shaping = None
        self.landing = False
        self.target_kind = kind
        self.target_t_s = self.vehicle.t_s

    def set_heading(self, yaw_rad: float, yaw_rate_rad_s: float) -> None:
        """Turn whatever target is held to this heading and yaw rate now (a heading slew)."""
        st = self.vehicle.state()
        self.limiter.set_heading(yaw_rad, yaw_rate_rad_s, st.t_s)
        if self.shaping is not None:
            self.shaping = replace(self.shaping, yaw_rad=yaw_rad)
        if self.limiter.track is None:
            self.vehicle.set_target(Target(st.target_pos_m, st.target_vel_m_s, st.target_acc_m_s2, yaw_rad,
                                           yaw_rate_rad_s))  # fmt: skip

    def hold_here(self) -> None:
        """Stop where the vehicle is (braking horizontally from its velocity) and hold."""
        st = self.vehicle.state()
        self._shape(st.pos_m, st.vel_m_s, ZERO3, None)

    _hold_here = hold_here

    def _shape(self, pos_m: Vec3, vel0_m_s: Vec3, vel1_m_s: Vec3, accel_z_m_s2: float | None) -> None:
        """Target ``pos_m`` moving at ``vel0_m_s`` now, at ``vel1_m_s`` after a ``VelocityRamp``."""
        t = self.vehicle.t_s
        ramp = VelocityRamp.start(t, pos_m, vel0_m_s, vel1_m_s, self.vehicle.state().target_yaw_rad, accel_z_m_s2)
        self.limiter.reset()
        self.shaping = None if ramp.done(t) else ramp
        self.vehicle.set_target(ramp.target(t))
        self.target_kind = TargetKind.NONE
        self.landing_ground_t_s = None

    def begin_land(self) -> None:
        """LAND here: stop horizontally and ramp the descent rate up to LAND_SPEED."""
        st = self.vehicle.state()
        v = self.params.config.land_speed_cm_s / CM_PER_M
        self._shape(st.pos_m, st.vel_m_s, (0.0, 0.0, -v), LAND_ACCEL_Z_M_S2)
        self.landing = True

    _begin_land = begin_land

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
        v = self.nav.speeds.up_m_s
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
        frame = now_us % self.frame_us == 0
        if self.takeoff_alt_m is not None and frame:
            self._start_flight()
        if frame and self.armed:
            self.nav.frame()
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
            if self.landing:
                self._land_logic(t)
            else:
                self._target_timeouts(t)
            if (limited := self.limiter.tick(veh.state(), self.params, frame)) is not None:
                veh.set_target(limited)  # the envelope limits the client's target
        veh.tick()
        self._detect_landing()
        if self.flying and self.params.config.crash_check and frame:
            self.crash_reason = self.crash_check.update(veh.state())
            if self.crash_reason is not None:
                self._disarm_now(CRASH_TEXT, SEV_CRITICAL)

    def _land_logic(self, t: float) -> None:
        """Once the descending target reaches the ground, hold it there (the land detector takes over)."""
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
        self.landing = False
        self.notify(SEV_INFO, "Land complete")
        self._touchdown()
