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

from sitl.mav import mavlink
from sitl.params import Scenario

PARAM_ID_LEN = 16
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT8 = mavlink.MAV_PARAM_TYPE_INT8
INT32 = mavlink.MAV_PARAM_TYPE_INT32
NOW = "now"
AT_ARM = "arm"
_CHANNELS = ("position", "velocity", "attitude", "rates", "accel", "gyro", "thrust")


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
            _spec("WPNAV_SPEED_UP", "config.wpnav_speed_up_cm_s", 10, 1000, "cm/s", "takeoff climb speed"),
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


def decode_id(param_id: str | bytes) -> str:
    """A PARAM_* message's param_id as a plain string (NUL padding removed)."""
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", "replace")
    return param_id.split("\x00", 1)[0]
