"""ArduPilot-style parameters (names of at most 16 characters) mapped onto the scenario and flight settings.

Each parameter names one or more dotted paths into ``(scenario, config)``; setting it replaces the frozen
dataclasses along the path. ``when`` says when a change takes effect: ``now`` (plant parameters go to the
running simulation through ``Vehicle.replace_plant``; flight settings are read every tick) or ``arm`` (gust
and sensor models are built when the vehicle is armed, so changes apply from the next arming). Values out of
bounds are refused. Units are ArduPilot's where it has the parameter (LAND_SPEED, WPNAV_SPEED_UP in cm/s).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from flightcore.wire import mavlink
from sitl.mav.power import BatteryConfig
from sitl.mav.streamrates import SR_GROUPS, SR_LINKS, SR_RATE_MAX_HZ, StreamRates, field_name
from sitl.params import Scenario

PARAM_ID_LEN = 16
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT8 = mavlink.MAV_PARAM_TYPE_INT8
INT16 = mavlink.MAV_PARAM_TYPE_INT16
INT32 = mavlink.MAV_PARAM_TYPE_INT32
NOW = "now"
AT_ARM = "arm"
_CHANNELS = ("position", "velocity", "attitude", "rates", "accel", "gyro", "thrust")
FENCE_SPAN_M = 1e5
"""Bounds of the fence box edges and of the jump limit (m)."""
FENCE_ALT_SPAN_M = 1e4
FENCE_MARGIN_MAX_M = 100.0
MOTOR_LAG_MAX_S = 2.0
TARGET_LIMIT_MAX = 1000.0
"""Upper bound of PLD_TGT_VMAX (m/s) and PLD_TGT_AMAX (m/s/s)."""
FS_TIME_MAX_S = 600.0
BATT_CAPACITY_MAX_MAH = 1_000_000
BATT_VOLTAGE_MAX_V = 100.0
FENCE_PAIRS = (
    ("PLD_FENCE_NMIN", "PLD_FENCE_NMAX"),
    ("PLD_FENCE_EMIN", "PLD_FENCE_EMAX"),
    ("FENCE_ALT_MIN", "FENCE_ALT_MAX"),
)
"""(lower, upper) edges of the fence box: a change that puts one past the other is refused."""


@dataclass(frozen=True)
class FlightConfig:
    """Flight-logic settings that ArduCopter keeps as parameters."""

    arming_check: int = 1
    """ArduPilot's ARMING_CHECK bitmask: 0 skips the parameter pre-arm checks (the mode check stays)."""
    guid_timeout_s: float = 3.0
    land_speed_cm_s: float = 50.0
    wpnav_speed_up_cm_s: float = 250.0
    disarm_delay_s: float = 10.0
    home_lat_deg: float = -22.0
    home_lon_deg: float = -47.9
    home_alt_m: float = 0.0
    fence_enable: int = 1
    """FENCE_ENABLE: GUIDED targets are kept inside the fence, position targets outside it refused (0: no fence)."""
    fence_type: int = 15
    """FENCE_TYPE bits (ArduPilot's): 1 ceiling, 2 circle, 4 polygon (here the box), 8 floor. ArduPilot's default
    is 7; this SITL's box always had a floor, so 15."""
    fence_radius_m: float = 300.0
    fence_margin_m: float = 2.0
    """FENCE_MARGIN: the envelope keeps targets (and their stopping paths) this far inside the fence."""
    wpnav_accel_cm_s2: float = 250.0
    """Horizontal acceleration of a limited target (and its braking before the fence)."""
    wpnav_accel_z_cm_s2: float = 250.0
    """Vertical acceleration of a limited target (ArduPilot's default is 100; this SITL's stops use 250)."""
    crash_check: int = 1
    """FS_CRASH_CHECK: disarm on a crash (0: off)."""
    fence_north_min_m: float = -300.0
    """The box, north / east of home (NED) and altitude above home, m. ArduPilot's defaults are a 300 m radius
    and -10 .. 100 m of altitude (FENCE_RADIUS, FENCE_ALT_MIN/MAX); the shipped missions stay within 15 m."""
    fence_north_max_m: float = 300.0
    fence_east_min_m: float = -300.0
    fence_east_max_m: float = 300.0
    fence_alt_min_m: float = -10.0
    fence_alt_max_m: float = 100.0
    target_jump_max_m: float = 50.0
    """A position target further than this from the held target is refused (0: no limit)."""
    target_speed_max_m_s: float = 20.0
    """Largest target velocity magnitude accepted."""
    target_accel_max_m_s2: float = 20.0
    """Largest target acceleration magnitude accepted."""
    guided_fs_time_s: float = 0.0
    """No valid GUIDED target for this long in a GUIDED flight that had one -> LAND (0: off)."""
    commander_lock: int = 1
    """One commander at a time in GUIDED (``sitl.mav.commander``): 1 refuses other systems' targets and mode/arm
    commands while GUIDED is claimed; 0 accepts them from anyone (ArduCopter's default)."""
    gcs_sysid: int = 255
    """ArduPilot's SYSID_MYGCS: the ground station that may always take over by a mode change or a disarm."""
    wpnav_speed_cm_s: float = 1000.0
    """WPNAV_SPEED: horizontal speed of a position move (GUIDED position target, DO_REPOSITION, AUTO, RTL)."""
    wpnav_speed_dn_cm_s: float = 150.0
    """WPNAV_SPEED_DN: descent speed of AUTO's and RTL's legs (WPNAV_SPEED_UP the climb speed)."""
    wpnav_jerk_m_s3: float = 1.0
    """WPNAV_JERK: the jerk of the flight layer's legs (AUTO, RTL: jerk-limited S-curves, as WPNav)."""
    wpnav_radius_cm: float = 200.0
    """WPNAV_RADIUS: an AUTO waypoint is reached once the vehicle and its target are this close."""
    rtl_alt_cm: float = 1500.0
    """RTL_ALT: RTL climbs to this altitude above home first if it is lower (the fence ceiling caps it)."""
    rtl_speed_cm_s: float = 0.0
    """RTL_SPEED: horizontal speed of the return (0: WPNAV_SPEED)."""
    rtl_loit_time_ms: float = 5000.0
    """RTL_LOIT_TIME: RTL hovers this long over home before it lands."""
    auto_options: int = 0
    """AUTO_OPTIONS bits: 1 arming in AUTO allowed, 2 AUTO takes off without a throttle raise (no RC here)."""
    wp_yaw_behavior: int = 2
    """WP_YAW_BEHAVIOR: 0 keep the heading, 1 face the next waypoint, 2 as 1 except in RTL, 3 as 1."""
    circle_rate_deg_s: float = 20.0
    """CIRCLE_RATE: the largest turn rate of NAV_LOITER_TURNS (deg/s)."""
    circle_radius_cm: float = 1000.0
    """CIRCLE_RADIUS: the radius of a NAV_LOITER_TURNS whose radius is 0."""


@dataclass(frozen=True)
class ParamSpec:
    name: str
    paths: tuple[str, ...]
    lo: float
    hi: float
    unit: str
    doc: str
    when: str = NOW
    ptype: int = REAL32


def _spec(
    name: str,
    path: str | tuple[str, ...],
    lo: float,
    hi: float,
    unit: str,
    doc: str,
    when: str = NOW,
    ptype: int = REAL32,
) -> ParamSpec:
    paths = (path,) if isinstance(path, str) else path
    assert len(name) <= PARAM_ID_LEN, name
    return ParamSpec(name, paths, lo, hi, unit, doc, when, ptype)


_PL = "scenario.plant."
_SN = "scenario.sensors."
_GU = "scenario.gust."
PARAMS: tuple[ParamSpec, ...] = tuple(
    sorted(
        (
            _spec("ARMING_CHECK", "config.arming_check", 0, 2**24, "", "pre-arm checks (0: off)", ptype=INT32),
            _spec(
                "DISARM_DELAY",
                "config.disarm_delay_s",
                0,
                127,
                "s",
                "auto-disarm delay once landed (0: never)",
                ptype=INT8,
            ),
            _spec(
                "GUID_TIMEOUT",
                "config.guid_timeout_s",
                0.1,
                5.0,
                "s",
                "GUIDED velocity/acceleration target timeout",
            ),
            _spec("LAND_SPEED", "config.land_speed_cm_s", 30, 200, "cm/s", "LAND descent speed"),
            _spec(
                "MOT_THST_MAX_N",
                _PL + "actuator.thrust_max_n",
                1.0,
                1000.0,
                "N",
                "maximum collective thrust; ATTITUDE_TARGET.thrust = thrust / MOT_THST_MAX_N",
            ),
            _spec("SIM_ACC_BIAS", _SN + "accel.bias", -10.0, 10.0, "m/s/s", "accelerometer bias", AT_ARM),
            _spec(
                "SIM_ACC_NOISE",
                _SN + "accel.noise_std",
                0.0,
                50.0,
                "m/s/s",
                "accelerometer noise std",
                AT_ARM,
            ),
            _spec("SIM_ATT_NOISE", _SN + "attitude.noise_std", 0.0, 1.0, "rad", "attitude noise std", AT_ARM),
            _spec("SIM_GUST_ENABLE", _GU + "enabled", 0, 1, "", "Dryden gust on (1) or off (0)", AT_ARM, INT8),
            _spec("SIM_GUST_OFF", _GU + "t_off_s", 0.0, 1e5, "s", "gust window end (flight time)", AT_ARM),
            _spec("SIM_GUST_ON", _GU + "t_on_s", 0.0, 1e5, "s", "gust window start (flight time)", AT_ARM),
            _spec("SIM_GUST_RAMP", _GU + "ramp_s", 0.0, 100.0, "s", "gust on/off ramp", AT_ARM),
            _spec("SIM_GUST_SCALE", _GU + "scale", 0.0, 100.0, "", "gust intensity multiplier", AT_ARM),
            _spec(
                "SIM_GUST_SEED",
                _GU + "seed_offset",
                0,
                2**24,
                "",
                "added to the run seed for the gust",
                AT_ARM,
                INT32,
            ),
            _spec("SIM_GYR_BIAS", _SN + "gyro.bias", -1.0, 1.0, "rad/s", "gyro bias", AT_ARM),
            _spec("SIM_GYR_NOISE", _SN + "gyro.noise_std", 0.0, 10.0, "rad/s", "gyro noise std", AT_ARM),
            _spec("SIM_OPOS_ALT", "config.home_alt_m", -1000.0, 10000.0, "m", "home altitude AMSL"),
            _spec("SIM_OPOS_LAT", "config.home_lat_deg", -89.0, 89.0, "deg", "home latitude"),
            _spec("SIM_OPOS_LNG", "config.home_lon_deg", -180.0, 180.0, "deg", "home longitude"),
            _spec("SIM_PLD_C", _PL + "payload.damping_n_s_m", 0.0, 1000.0, "N.s/m", "attachment damping"),
            _spec(
                "SIM_PLD_CORD",
                _PL + "payload.cord",
                0,
                1,
                "",
                "1: elastic cord (no push), 0: spring",
                ptype=INT8,
            ),
            _spec("SIM_PLD_K", _PL + "payload.stiffness_n_m", 0.1, 1e4, "N/m", "attachment stiffness"),
            _spec("SIM_PLD_LEN", _PL + "payload.rest_length_m", 0.01, 10.0, "m", "attachment rest length"),
            _spec("SIM_PLD_MASS", _PL + "payload.mass_kg", 0.01, 10.0, "kg", "payload mass"),
            _spec("SIM_POS_NOISE", _SN + "position.noise_std", 0.0, 10.0, "m", "position noise std", AT_ARM),
            _spec("SIM_RATE_NOISE", _SN + "rates.noise_std", 0.0, 10.0, "rad/s", "body-rate noise std", AT_ARM),
            _spec(
                "SIM_SNS_LAT",
                tuple(_SN + f"{c}.latency_s" for c in _CHANNELS),
                0.0,
                1.0,
                "s",
                "latency of every sensor channel",
                AT_ARM,
            ),
            _spec("SIM_UAV_MASS", _PL + "body.mass_kg", 0.1, 50.0, "kg", "quadrotor mass (without payload)"),
            _spec("SIM_VEL_NOISE", _SN + "velocity.noise_std", 0.0, 10.0, "m/s", "velocity noise std", AT_ARM),
            _spec("WPNAV_SPEED_UP", "config.wpnav_speed_up_cm_s", 10, 1000, "cm/s",
                  "takeoff climb speed, and climb speed of AUTO and RTL legs"),
            _spec("WPNAV_SPEED", "config.wpnav_speed_cm_s", 20, 2000, "cm/s", "horizontal speed of position moves"),
            _spec("WPNAV_SPEED_DN", "config.wpnav_speed_dn_cm_s", 10, 500, "cm/s", "AUTO and RTL descent speed"),
            _spec("WPNAV_JERK", "config.wpnav_jerk_m_s3", 1, 20, "m/s/s/s", "jerk of AUTO and RTL legs"),
            _spec("WPNAV_RADIUS", "config.wpnav_radius_cm", 5, 1000, "cm", "AUTO waypoint acceptance radius"),
            _spec("RTL_ALT", "config.rtl_alt_cm", 30, 300000, "cm", "RTL return altitude above home (minimum)"),
            _spec("RTL_SPEED", "config.rtl_speed_cm_s", 0, 2000, "cm/s", "RTL return speed (0: WPNAV_SPEED)"),
            _spec("RTL_LOIT_TIME", "config.rtl_loit_time_ms", 0, 60000, "ms", "RTL hover over home before landing",
                  ptype=INT32),
            _spec("AUTO_OPTIONS", "config.auto_options", 0, 3, "", "1: arm in AUTO, 2: AUTO takeoff without throttle",
                  ptype=INT32),
            _spec("WP_YAW_BEHAVIOR", "config.wp_yaw_behavior", 0, 3, "",
                  "0 keep heading, 1 face next waypoint, 2 as 1 but not in RTL", ptype=INT8),
            _spec("CIRCLE_RATE", "config.circle_rate_deg_s", -90, 90, "deg/s", "NAV_LOITER_TURNS largest turn rate"),
            _spec("CIRCLE_RADIUS", "config.circle_radius_cm", 0, 200000, "cm",
                  "NAV_LOITER_TURNS radius when the item's is 0"),
            _spec("FENCE_ENABLE", "config.fence_enable", 0, 1, "", "fence on (targets kept inside it) or off (0)",
                  ptype=INT8),
            _spec("FENCE_TYPE", "config.fence_type", 0, 15, "", "fence bits: 1 ceiling, 2 circle, 4 box, 8 floor",
                  ptype=INT8),
            _spec("FENCE_RADIUS", "config.fence_radius_m", 1.0, FENCE_SPAN_M, "m", "circular fence radius about home"),
            _spec("FENCE_MARGIN", "config.fence_margin_m", 0.0, FENCE_MARGIN_MAX_M, "m",
                  "distance targets and their stopping paths keep from the fence"),
            _spec("WPNAV_ACCEL", "config.wpnav_accel_cm_s2", 50, 2000, "cm/s/s",
                  "horizontal acceleration of a limited GUIDED target"),
            _spec("WPNAV_ACCEL_Z", "config.wpnav_accel_z_cm_s2", 50, 2000, "cm/s/s",
                  "vertical acceleration of a limited GUIDED target"),
            _spec("FS_CRASH_CHECK", "config.crash_check", 0, 1, "", "disarm on a crash (0: off)", ptype=INT8),
            _spec("SIM_MOT_LAG", _PL + "actuator.lag_s", 0.0, MOTOR_LAG_MAX_S, "s",
                  "first-order lag of thrust and torques (slow motors)"),
            _spec("PLD_FENCE_NMIN", "config.fence_north_min_m", -FENCE_SPAN_M, FENCE_SPAN_M, "m",
                  "fence box south edge (north of home)"),
            _spec("PLD_FENCE_NMAX", "config.fence_north_max_m", -FENCE_SPAN_M, FENCE_SPAN_M, "m",
                  "fence box north edge (north of home)"),
            _spec("PLD_FENCE_EMIN", "config.fence_east_min_m", -FENCE_SPAN_M, FENCE_SPAN_M, "m",
                  "fence box west edge (east of home)"),
            _spec("PLD_FENCE_EMAX", "config.fence_east_max_m", -FENCE_SPAN_M, FENCE_SPAN_M, "m",
                  "fence box east edge (east of home)"),
            _spec("FENCE_ALT_MIN", "config.fence_alt_min_m", -FENCE_ALT_SPAN_M, FENCE_ALT_SPAN_M, "m",
                  "fence floor (above home; FENCE_TYPE bit 8)"),
            _spec("FENCE_ALT_MAX", "config.fence_alt_max_m", -FENCE_ALT_SPAN_M, FENCE_ALT_SPAN_M, "m",
                  "fence ceiling (above home; FENCE_TYPE bit 1); also caps the take-off altitude"),
            _spec("PLD_TGT_JUMP", "config.target_jump_max_m", 0.0, FENCE_SPAN_M, "m",
                  "largest distance of a position target from the held one (0: no limit)"),
            _spec("PLD_TGT_VMAX", "config.target_speed_max_m_s", 0.1, TARGET_LIMIT_MAX, "m/s",
                  "largest target velocity accepted"),
            _spec("PLD_TGT_AMAX", "config.target_accel_max_m_s2", 0.1, TARGET_LIMIT_MAX, "m/s/s",
                  "largest target acceleration accepted"),
            _spec("PLD_FS_GUID_TIME", "config.guided_fs_time_s", 0.0, FS_TIME_MAX_S, "s",
                  "no GUIDED target for this long in a GUIDED flight -> LAND (0: off)"),
            _spec("PLD_CMD_LOCK", "config.commander_lock", 0, 1, "",
                  "1: while a system holds GUIDED, refuse other systems' targets and mode/arm commands",
                  ptype=INT8),
            _spec("SYSID_MYGCS", "config.gcs_sysid", 1, 255, "",
                  "ground station that may always take over (mode change, disarm)", ptype=INT16),
            _spec("BATT_CAPACITY", "battery.capacity_mah", 1, BATT_CAPACITY_MAX_MAH, "mAh",
                  "battery capacity (BATTERY_STATUS, SYS_STATUS remaining)", ptype=INT32),
            _spec("SIM_BATT_VOLTAGE", "battery.full_voltage_v", 1.0, BATT_VOLTAGE_MAX_V, "V",
                  "battery voltage when full (cells: this / 4.2 V)"),
            *(
                _spec(f"SR{n}_{group}", f"streams.sr{n}.{field_name(group)}", 0, SR_RATE_MAX_HZ, "Hz",
                      f"link {n}{'+' if n == SR_LINKS - 1 else ''} default rate of the {group} messages",
                      ptype=INT16)
                for n in range(SR_LINKS)
                for group, _ in SR_GROUPS
            ),
        ),
        key=lambda s: s.name,
    )
)
BY_NAME = {s.name: i for i, s in enumerate(PARAMS)}


def _get(obj: Any, path: str) -> Any:
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def _replace(obj: Any, path: str, value: Any) -> Any:
    head, _, rest = path.partition(".")
    new = _replace(getattr(obj, head), rest, value) if rest else value
    return dataclasses.replace(obj, **{head: new})


@dataclass(frozen=True)
class ParamState:
    """Everything the parameters describe: the scenario and the flight settings."""

    scenario: Scenario
    config: FlightConfig
    battery: BatteryConfig = BatteryConfig()
    streams: StreamRates = StreamRates()

    def value(self, spec: ParamSpec) -> float:
        return float(_get(self, spec.paths[0]))

    def with_value(self, spec: ParamSpec, value: float) -> ParamState:
        """A copy with the parameter set (the caller checked the bounds)."""
        current = _get(self, spec.paths[0])
        v: Any
        if isinstance(current, bool):
            v = value >= 0.5
        elif isinstance(current, int):
            v = round(value)
        else:
            v = float(value)
        out: ParamState = self
        for path in spec.paths:
            out = _replace(out, path, v)
        return out


def check(spec: ParamSpec, value: float) -> str | None:
    """Why ``value`` is not acceptable for ``spec``, or None."""
    if not math.isfinite(value):
        return f"{spec.name}: value must be finite"
    if not spec.lo <= value <= spec.hi:
        return f"{spec.name}: {value:g} out of range [{spec.lo:g}, {spec.hi:g}]"
    return None


def inconsistency(state: ParamState) -> str | None:
    """Why a parameter set as a whole makes no sense (a fence edge past its opposite one), or None."""
    for lo, hi in FENCE_PAIRS:
        a, b = state.value(PARAMS[BY_NAME[lo]]), state.value(PARAMS[BY_NAME[hi]])
        if a >= b:
            return f"{lo} must be below {hi}"
    return None


def is_stream_rate(spec: ParamSpec) -> bool:
    """An SRn_ parameter: the links' stream schedules follow it."""
    return spec.paths[0].startswith("streams.")


def decode_id(param_id: str | bytes) -> str:
    """A PARAM_* message's param_id as a plain string (NUL padding removed)."""
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", "replace")
    return param_id.split("\x00", 1)[0]
