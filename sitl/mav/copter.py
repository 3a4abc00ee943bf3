"""ArduCopter's flight logic as MAVLink sees it: modes, arming, takeoff, LAND, GUIDED targets, GUID_TIMEOUT.

The physics has no ground model, so this layer owns the landed state. On the ground (disarmed, armed waiting
for a takeoff, or landed) the vehicle is not ticked: it rests at its state and the published measurements are
those of a level vehicle at rest (exact: the sensor models run in flight only). Every arming builds a fresh
``sitl.sim.Vehicle`` from the current parameters and seed, at rest at the start state (home, z = 0 is the
ground; the payload hangs below it in the model), so each flight is a reproducible run whose physics time
starts at the takeoff. A takeoff starts on the next telemetry-frame boundary, so the sensors sample on the
frame clock.

GUIDED SET_POSITION_TARGET_LOCAL_NED follows ArduCopter's ``handle_message_set_position_target_local_ned``:
ignored outside GUIDED; frames LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED and BODY_OFFSET_NED; any of the x/y/z
(vx/vy/vz, afx/afy/afz) ignore bits ignores the whole vector; accepted combinations are position,
velocity(+acceleration), acceleration, and position+velocity(+acceleration); anything else, a force target or
an unknown frame stops the vehicle (hold position), as ArduCopter does. Values are validated too: a non-finite
used field, a velocity or acceleration above its limit (PLD_TGT_VMAX/AMAX), a position outside the fence box
(PLD_FENCE_*) or further than PLD_TGT_JUMP from the held target is refused and the vehicle keeps its last valid
target (ArduCopter refuses a destination outside its fence the same way). Refusals are counted by reason and
reported by a STATUSTEXT at most once a second (ArduCopter does not acknowledge SET_POSITION_TARGET_LOCAL_NED).

Failsafes on missing targets: GUID_TIMEOUT (ArduCopter's) drops the velocity and acceleration of a target not
renewed in time, so the vehicle stops and holds; PLD_FS_GUID_TIME (this SITL's) switches a GUIDED flight that
had targets to LAND once none came for that long. NED <-> world conversions go through ``flightcore.frames`` only.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

from flightcore.frames import euler_ned_to_world, euler_world_to_ned, ned_to_world, world_to_ned
from flightcore.records import ZERO3, Target, Telemetry
from flightcore.trajectory import MinJerkLine, min_jerk_duration_s
from flightcore.units import US_PER_S
from flightcore.wire import mavlink
from flightcore.wire.protocol import (
    ACC_IGNORE,
    FORCE_SET,
    POS_IGNORE,
    VEL_IGNORE,
    YAW_IGNORE,
    YAW_RATE_IGNORE,
)
from sitl.mav.params import FlightConfig, ParamState
from sitl.plant import IPSI, IVX, IVY, IVZ, IX, IY, IZ
from sitl.sim import Vehicle

STABILIZE = mavlink.COPTER_MODE_STABILIZE
GUIDED = mavlink.COPTER_MODE_GUIDED
LAND = mavlink.COPTER_MODE_LAND
BRAKE = mavlink.COPTER_MODE_BRAKE
MODES = {STABILIZE: "STABILIZE", GUIDED: "GUIDED", LAND: "LAND", BRAKE: "BRAKE"}
ARMABLE_MODES = frozenset({STABILIZE, GUIDED})
"""ArduCopter's LAND and BRAKE do not allow arming."""
"""param2 of MAV_CMD_COMPONENT_ARM_DISARM that forces arming/disarming (ArduPilot)."""

LAND_DETECT_Z_M = 0.05
"""Landed (the ground would hold the vehicle) once z (m above home) and the held target z are at most this,"""
LAND_DETECT_CLIMB_M_S = 0.1
"""... the vehicle is not climbing faster than this (m/s) and its target is not going up ..."""
LAND_DETECT_S = 1.0
"""... for this long (s; ArduCopter's land detector also waits 1 s)."""
CRASH_VZ_M_S = 1.5
"""A touchdown faster than this (m/s) is reported as a hard landing."""
SHAPE_ACCEL_XY_M_S2 = 2.5
"""Peak horizontal acceleration of a stop (GUID_TIMEOUT, a mode change in flight, a malformed target, LAND's
entry): ArduCopter's WPNAV_ACCEL default, 250 cm/s/s. ArduCopter shapes these transitions too; a step in the
horizontal target velocity drives the paper's autopilot into large oscillations (it cannot brake from 1 m/s
without overshooting by metres and swinging back)."""
LAND_ACCEL_Z_M_S2 = 2.5
"""Peak vertical acceleration of LAND's entry (ArduCopter's PILOT_ACCEL_Z default): a step to LAND_SPEED cuts the
thrust at once, and the paper's autopilot, which divides the lateral demand by the thrust, can then tilt past 90
degrees if the vehicle is still moving. A stop is a step vertically: the height loop brakes hardest, which keeps
the height closest to where the target was."""
SHAPE_MIN_DV_M_S = 0.05
"""A velocity change smaller than this is applied at once (no ramp)."""
REJECT_TEXT_PERIOD_US = US_PER_S
"""At most one STATUSTEXT per second about rejected SET_POSITION_TARGET_LOCAL_NED messages."""
REJECT_REASONS = ("mask/frame", "non-finite", "vel/acc", "fence", "jump")
"""Why a GUIDED target was refused: an unsupported combination/frame (ArduCopter: stop), a NaN/inf in a used
field, a velocity/acceleration above PLD_TGT_VMAX/AMAX, a position outside the fence box, a position further
than PLD_TGT_JUMP from the held target (these four keep the last valid target)."""
MALFORMED, NON_FINITE, LIMIT, FENCE, JUMP = REJECT_REASONS

LOCAL_FRAMES = frozenset(
    {
        mavlink.MAV_FRAME_LOCAL_NED,
        mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
        mavlink.MAV_FRAME_BODY_NED,
        mavlink.MAV_FRAME_BODY_OFFSET_NED,
    }
)
BODY_FRAMES = frozenset({mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED})
OFFSET_FRAMES = frozenset(
    {mavlink.MAV_FRAME_LOCAL_OFFSET_NED, mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED}
)

RESULT_ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
RESULT_FAILED = mavlink.MAV_RESULT_FAILED
SEV_INFO = mavlink.MAV_SEVERITY_INFO
SEV_WARNING = mavlink.MAV_SEVERITY_WARNING
SEV_CRITICAL = mavlink.MAV_SEVERITY_CRITICAL


@dataclass(frozen=True, slots=True)
class VelocityRamp:
    """A shaped target: from ``pos_m`` the velocity of each axis goes from ``vel0_m_s`` to ``vel1_m_s`` along a half
    cosine over that axis's ``durations_s`` (0: at once), then stays at ``vel1_m_s``. World frame, z up."""

    t0_s: float
    durations_s: tuple[float, float, float]
    pos_m: tuple[float, float, float]
    vel0_m_s: tuple[float, float, float]
    vel1_m_s: tuple[float, float, float]
    yaw_rad: float

    @staticmethod
    def start(
        t0_s: float,
        pos_m: tuple[float, float, float],
        vel0_m_s: tuple[float, float, float],
        vel1_m_s: tuple[float, float, float],
        yaw_rad: float,
        accel_z_m_s2: float | None,
    ) -> VelocityRamp:
        """Horizontally at peak ``SHAPE_ACCEL_XY_M_S2`` (x and y together: a straight path); vertically at peak
        ``accel_z_m_s2``, or at once if None. A change below ``SHAPE_MIN_DV_M_S`` is made at once."""
        dxy = math.hypot(vel1_m_s[0] - vel0_m_s[0], vel1_m_s[1] - vel0_m_s[1])
        dz = abs(vel1_m_s[2] - vel0_m_s[2])
        txy = math.pi * dxy / (2.0 * SHAPE_ACCEL_XY_M_S2) if dxy >= SHAPE_MIN_DV_M_S else 0.0
        tz = math.pi * dz / (2.0 * accel_z_m_s2) if accel_z_m_s2 is not None and dz >= SHAPE_MIN_DV_M_S else 0.0
        return VelocityRamp(t0_s, (txy, txy, tz), pos_m, vel0_m_s, vel1_m_s, yaw_rad)

    def target(self, t_s: float) -> Target:
        """The target at vehicle time ``t_s``."""
        tau = max(0.0, t_s - self.t0_s)
        pos, vel, acc = [0.0] * 3, [0.0] * 3, [0.0] * 3
        for i, dur in enumerate(self.durations_s):
            v1 = self.vel1_m_s[i]
            d = self.vel0_m_s[i] - v1
            pos[i] = self.pos_m[i] + v1 * tau
            vel[i] = v1
            if dur <= 0.0:
                continue
            k = math.pi / dur
            r = min(tau, dur)
            pos[i] += d * (0.5 * r + 0.5 * math.sin(k * r) / k)  # the integral of the blend below
            vel[i] += d * 0.5 * (1.0 + math.cos(k * r))
            acc[i] = -d * 0.5 * k * math.sin(k * r) if tau < dur else 0.0
        return Target((pos[0], pos[1], pos[2]), (vel[0], vel[1], vel[2]), (acc[0], acc[1], acc[2]), self.yaw_rad)

    def done(self, t_s: float) -> bool:
        return t_s >= self.t0_s + max(self.durations_s)


class TargetKind:
    """What the latest GUIDED target was (for GUID_TIMEOUT)."""

    NONE = 0
    POS = 1
    POS_VEL = 2
    VEL = 3
    ACC = 4


class TargetResult:
    IGNORED = 0
    APPLIED = 1
    REJECTED = 2


@dataclass(frozen=True, slots=True)
class GuidedTarget:
    """The fields of a SET_POSITION_TARGET_LOCAL_NED (NED, as sent)."""

    frame: int
    type_mask: int
    pos: tuple[float, float, float]
    vel: tuple[float, float, float]
    acc: tuple[float, float, float]
    yaw: float
    yaw_rate: float


Notify = Callable[[int, str], None]


def _rotate_ne(v: tuple[float, float, float], yaw_ned: float) -> tuple[float, float, float]:
    """A body-frame (forward, right, down) vector with its horizontal part turned to north/east by yaw."""
    c, s = math.cos(yaw_ned), math.sin(yaw_ned)
    return v[0] * c - v[1] * s, v[0] * s + v[1] * c, v[2]


def _finite(v: tuple[float, ...]) -> bool:
    return all(math.isfinite(c) for c in v)


def _norm(v: tuple[float, float, float]) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def _dist(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    return math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2)


def fence_violation(cfg: FlightConfig, pos_world: tuple[float, float, float]) -> str | None:
    """Which edge of the fence box a world position (x north, y west, z up, from home) is beyond, or None."""
    if not cfg.fence_enable:
        return None
    north, east, down = world_to_ned(*pos_world)
    for name, v, lo, hi in (
        ("north", north, cfg.fence_north_min_m, cfg.fence_north_max_m),
        ("east", east, cfg.fence_east_min_m, cfg.fence_east_max_m),
        ("altitude", -down, cfg.fence_alt_min_m, cfg.fence_alt_max_m),
    ):
        if not lo <= v <= hi:
            return f"{name} {v:.1f} m outside [{lo:g}, {hi:g}]"
    return None


class Copter:
    """The simulated ArduCopter: wraps a ``Vehicle`` and drives its GUIDED target from MAVLink events."""

    def __init__(self, params: ParamState, seed: int, notify: Notify) -> None:
        self.params = params
        self.seed = seed
        self.notify = notify
        self.vehicle = Vehicle(params.scenario, seed)
        sc = params.scenario
        self.tick_us = round(US_PER_S / sc.autopilot.rate_hz)
        self.frame_us = round(US_PER_S / sc.sensors.telemetry_rate_hz)
        self.mode = STABILIZE
        self.armed = False
        self.flying = False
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
        self._takeoff_yaw = 0.0
        self._ground_pose = (0.0, 0.0, 0.0, 0.0)
        self._touchdown_t_s: float | None = None
        self._last_reject_text_us = -REJECT_TEXT_PERIOD_US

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

    @property
    def flight_time_s(self) -> float:
        return self.vehicle.t_s

    def telemetry(self, now_us: int) -> Telemetry:
        """The published measurements at boot time ``now_us``, sample times in vehicle time.

        ``offset_us`` maps them to boot time; on the ground the samples are taken now.
        """
        if not self.flying:
            t = self.vehicle.t_s
            self.offset_us = now_us - round(t * US_PER_S)
            return self._ground_telemetry(t, t)
        tel = self.vehicle.telemetry()
        if (
            tel.pos_t_s == -math.inf
            or tel.att_t_s == -math.inf
            or tel.accel_t_s == -math.inf
            or tel.vel_t_s == -math.inf
            or tel.gyro_t_s == -math.inf
            or tel.rates_t_s == -math.inf
            or tel.thrust_t_s == -math.inf
        ):
            tel = self._fill_missing(tel)
        return tel

    def _ground_telemetry(self, t: float, ts: float) -> Telemetry:
        """A level vehicle at rest where the physics left it: frame time t, sample time ts (vehicle time)."""
        x, y, z, yaw = self._ground_pose if self.flying else self._pose()
        g = self.params.scenario.plant.body.g_m_s2
        return Telemetry(
            t, (x, y, z), ts, ZERO3, ts, (0.0, 0.0, yaw), ts, ZERO3, ts, (0.0, 0.0, g), ts, ZERO3, ts, 0.0, ts
        )

    def _pose(self) -> tuple[float, float, float, float]:
        s = self.vehicle.plant.state
        return s[IX], s[IY], s[IZ], s[IPSI]

    def _fill_missing(self, tel: Telemetry) -> Telemetry:
        """Fields whose first in-flight sample has not arrived yet keep their on-ground values (at t = 0)."""
        ground = self._ground_telemetry(tel.t_s, 0.0)
        repl = {}
        for key, tkey in (
            ("pos_m", "pos_t_s"),
            ("vel_m_s", "vel_t_s"),
            ("att_rad", "att_t_s"),
            ("rates_rad_s", "rates_t_s"),
            ("accel_m_s2", "accel_t_s"),
            ("gyro_rad_s", "gyro_t_s"),
            ("thrust_n", "thrust_t_s"),
        ):
            if getattr(tel, tkey) == -math.inf:
                repl[key] = getattr(ground, key)
                repl[tkey] = getattr(ground, tkey)
        return dataclasses.replace(tel, **repl)

    # ----------------------------------------------------------------- commands
    def set_mode(self, mode: int) -> int:
        """SET_MODE / MAV_CMD_DO_SET_MODE with an ArduCopter custom mode number."""
        if mode not in MODES:
            self.notify(SEV_WARNING, f"Flight mode change failed: mode {mode} not available")
            return RESULT_FAILED
        if mode == self.mode:
            return RESULT_ACCEPTED
        self.mode = mode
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

    def _disarm_now(self, text: str) -> None:
        self.armed = False
        self.flying = False
        self.shaping = None
        self.takeoff = None
        self.takeoff_alt_m = None
        self.landed_since_us = None
        self.notify(SEV_INFO, text)

    def request_takeoff(self, alt_m: float) -> int:
        """MAV_CMD_NAV_TAKEOFF (altitude above home, m): ArduCopter's ``do_user_takeoff`` conditions."""
        if not self.armed or self.flying or self.mode != GUIDED or self.takeoff_alt_m is not None:
            return RESULT_FAILED
        if not math.isfinite(alt_m) or alt_m <= self.vehicle.plant.state[IZ] + LAND_DETECT_Z_M:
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
        m = g.type_mask
        pos_ig, vel_ig, acc_ig = bool(m & POS_IGNORE), bool(m & VEL_IGNORE), bool(m & ACC_IGNORE)
        if g.frame not in LOCAL_FRAMES or (m & FORCE_SET and not acc_ig) or (pos_ig and vel_ig and acc_ig):
            return self._reject(MALFORMED, hold=True)
        finite = (pos_ig or _finite(g.pos)) and (vel_ig or _finite(g.vel)) and (acc_ig or _finite(g.acc))
        finite = finite and (m & YAW_IGNORE or math.isfinite(g.yaw))
        if not (finite and (m & YAW_RATE_IGNORE or math.isfinite(g.yaw_rate))):
            return self._reject(NON_FINITE)
        if not self.flying:
            return TargetResult.IGNORED  # on the ground GUIDED keeps the vehicle there
        s = self.vehicle.plant.state
        t = self.vehicle.t_s
        cur = (s[IX], s[IY], s[IZ])
        cur_ned = world_to_ned(*cur)
        yaw_ned = euler_world_to_ned(0.0, 0.0, s[IPSI])[2]
        body = g.frame in BODY_FRAMES
        pos = cur
        if not pos_ig:
            p = _rotate_ne(g.pos, yaw_ned) if body else g.pos
            if g.frame in OFFSET_FRAMES:
                p = (p[0] + cur_ned[0], p[1] + cur_ned[1], p[2] + cur_ned[2])
            pos = ned_to_world(*p)
        vel = ZERO3 if vel_ig else ned_to_world(*(_rotate_ne(g.vel, yaw_ned) if body else g.vel))
        acc = ZERO3 if acc_ig else ned_to_world(*(_rotate_ne(g.acc, yaw_ned) if body else g.acc))
        held = self.vehicle.autopilot.held
        yaw = held.target.yaw_rad + held.target.yaw_rate_rad_s * max(0.0, t - held.t_set_s)
        if not m & YAW_IGNORE:
            yaw = euler_ned_to_world(0.0, 0.0, g.yaw + (yaw_ned if body else 0.0))[2]
        yaw_rate = 0.0 if m & YAW_RATE_IGNORE else ned_to_world(0.0, 0.0, g.yaw_rate)[2]
        if not pos_ig:
            kind = TargetKind.POS if vel_ig and acc_ig else TargetKind.POS_VEL
            if vel_ig:
                acc = ZERO3  # ArduCopter: position-only when velocity is ignored
        elif not vel_ig:
            kind = TargetKind.VEL
        else:
            kind = TargetKind.ACC
            vel = (s[IVX], s[IVY], s[IVZ])
        if pos_ig and not vel_ig and acc_ig:
            acc = ZERO3
        problem = self._invalid(pos if not pos_ig else None, vel, acc, t)
        if problem is not None:
            return self._reject(problem)
        self.takeoff = None
        self.takeoff_alt_m = None
        self.vehicle.set_target(Target(pos, vel, acc, yaw, yaw_rate))
        self.shaping = None
        self.target_kind = kind
        self.target_t_s = t
        self.setpoint_t_s = t
        return TargetResult.APPLIED

    def _invalid(
        self,
        pos: tuple[float, float, float] | None,
        vel: tuple[float, float, float],
        acc: tuple[float, float, float],
        t: float,
    ) -> str | None:
        """Why a target (world frame) is refused by the value checks, or None."""
        cfg = self.params.config
        if _norm(vel) > cfg.target_speed_max_m_s or _norm(acc) > cfg.target_accel_max_m_s2:
            return LIMIT
        if pos is None:
            return None  # velocity/acceleration targets start from where the vehicle is: not fenced
        if fence_violation(cfg, pos) is not None:
            return FENCE
        if cfg.target_jump_max_m > 0.0:
            held = self.vehicle.autopilot.held.at(t)[0]
            if _dist(pos, held) > cfg.target_jump_max_m:
                return JUMP
        return None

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
        s = self.vehicle.plant.state
        self._shape((s[IX], s[IY], s[IZ]), (s[IVX], s[IVY], s[IVZ]), ZERO3, None)

    def _shape(
        self,
        pos_m: tuple[float, float, float],
        vel0_m_s: tuple[float, float, float],
        vel1_m_s: tuple[float, float, float],
        accel_z_m_s2: float | None,
    ) -> None:
        """Target ``pos_m`` moving at ``vel0_m_s`` now, at ``vel1_m_s`` after a ``VelocityRamp``."""
        t = self.vehicle.t_s
        ramp = VelocityRamp.start(t, pos_m, vel0_m_s, vel1_m_s, self._held_yaw(), accel_z_m_s2)
        self.shaping = None if ramp.done(t) else ramp
        self.vehicle.set_target(ramp.target(t))
        self.target_kind = TargetKind.NONE
        self.landing_ground_t_s = None

    def _held_yaw(self) -> float:
        held = self.vehicle.autopilot.held
        return held.target.yaw_rad + held.target.yaw_rate_rad_s * max(0.0, self.vehicle.t_s - held.t_set_s)

    def _begin_land(self) -> None:
        """LAND here: stop horizontally and ramp the descent rate up to LAND_SPEED."""
        s = self.vehicle.plant.state
        v = self.params.config.land_speed_cm_s / 100.0
        self._shape((s[IX], s[IY], s[IZ]), (s[IVX], s[IVY], s[IVZ]), (0.0, 0.0, -v), LAND_ACCEL_Z_M_S2)

    # ----------------------------------------------------------------- time
    def _start_flight(self) -> None:
        veh = self.vehicle
        s = veh.plant.state
        t = veh.t_s
        self.offset_us = self.now_us - round(t * US_PER_S)
        alt = self.takeoff_alt_m
        assert alt is not None
        self.takeoff_alt_m = None
        start = (s[IX], s[IY], s[IZ])
        v = self.params.config.wpnav_speed_up_cm_s / 100.0
        self.takeoff = MinJerkLine(
            t, min_jerk_duration_s(alt - start[2], v), start, (start[0], start[1], alt), "takeoff"
        )
        self._takeoff_yaw = s[IPSI]
        self._ground_pose = self._pose()
        veh.autopilot.reset_attitude_filters(s)
        self.flying = True
        self._touchdown_t_s = None
        self.flight += 1
        self.landed_since_us = None
        self.target_kind = TargetKind.NONE
        self.setpoint_t_s = None
        self.shaping = None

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
        veh.tick()
        self._detect_landing()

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
            pos, _, _ = self.vehicle.autopilot.held.at(t)
            s = self.vehicle.plant.state
            self._shape(pos, (s[IVX], s[IVY], s[IVZ]), ZERO3, None)
            self.notify(SEV_INFO, f"Guided: no target for {cfg.guid_timeout_s:g} s, stopping")

    def _land_logic(self, t: float) -> None:
        held = self.vehicle.autopilot.held
        if self.landing_ground_t_s is None and held.at(t)[0][2] <= 0.0:
            p = held.target.pos_m
            self.vehicle.set_target(Target((p[0], p[1], 0.0), yaw_rad=self._held_yaw()))
            self.landing_ground_t_s = t
            self.shaping = None

    def _detect_landing(self) -> None:
        veh = self.vehicle
        s = veh.plant.state
        t = veh.t_s
        if self.takeoff is not None:
            return
        tpos, tvel, _ = veh.autopilot.held.at(t)
        if s[IZ] > LAND_DETECT_Z_M or tpos[2] > LAND_DETECT_Z_M or tvel[2] > 0.0 or s[IVZ] > LAND_DETECT_CLIMB_M_S:
            self._touchdown_t_s = None
            return
        if self._touchdown_t_s is None:
            self._touchdown_t_s = t
            if s[IVZ] < -CRASH_VZ_M_S:
                self.notify(SEV_CRITICAL, f"Hard landing at {-s[IVZ]:.1f} m/s")
        if t - self._touchdown_t_s < LAND_DETECT_S:
            return
        self._touchdown_t_s = None
        self.flying = False
        self.landed_since_us = self.now_us + self.tick_us
        self.landing_ground_t_s = None
        self.target_kind = TargetKind.NONE
        self.notify(SEV_INFO, "Land complete")
        if self.mode == LAND:
            self._disarm_now("Disarming motors")
