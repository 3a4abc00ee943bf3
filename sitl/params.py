"""Scenario parameters: frozen dataclasses loaded from TOML files shipped in ``sitl/scenarios``.

Every physical value carries its unit in its name. Values the paper does not give are chosen and justified in
``docs/model.md``. Nothing here holds state: a scenario is a value.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from flightcore.config import ScenarioError, build_dataclass, check_ranges, merge_tables, read_toml
from sitl.arducopter_params import ArduCopterParams

__all__ = ["ScenarioError", "Scenario", "load_scenario", "sensor_profile"]

SCENARIO_PACKAGE = "sitl.scenarios"


@dataclass(frozen=True)
class BodyParams:
    """Rigid quadrotor (paper Table 1)."""

    mass_kg: float = 2.2
    arm_m: float = 0.1725
    ixx_kg_m2: float = 0.0167
    iyy_kg_m2: float = 0.0167
    izz_kg_m2: float = 0.0231
    g_m_s2: float = 9.81

    def __post_init__(self) -> None:
        check_ranges(self, positive=("mass_kg", "arm_m", "ixx_kg_m2", "iyy_kg_m2", "izz_kg_m2", "g_m_s2"))


@dataclass(frozen=True)
class PayloadParams:
    """Payload on a flexible vertical attachment (spring k_p, rest length l_b, optional damping c_p)."""

    mass_kg: float = 0.44
    stiffness_n_m: float = 15.0
    damping_n_s_m: float = 0.0
    rest_length_m: float = 0.20
    cord: bool = False
    """True: an elastic cord that cannot push (tension >= 0); slack events are counted."""


    def __post_init__(self) -> None:
        check_ranges(self, positive=("mass_kg", "stiffness_n_m", "rest_length_m"), non_negative=("damping_n_s_m",))

    def sag_m(self, g_m_s2: float) -> float:
        """Static sag delta = m_p g / k_p below the rest length."""
        return self.mass_kg * g_m_s2 / self.stiffness_n_m


@dataclass(frozen=True)
class AeroParams:
    """Quadratic drag F = -1/2 rho Cd A (v - v_air)|v - v_air| on each body, per world axis."""

    air_density_kg_m3: float = 1.225
    uav_cd: float = 1.2
    uav_area_xy_m2: float = 0.02
    uav_area_z_m2: float = 0.20
    payload_cd: float = 1.05
    payload_area_xy_m2: float = 0.01
    payload_area_z_m2: float = 0.0225

    def __post_init__(self) -> None:
        check_ranges(
            self,
            non_negative=(
                "air_density_kg_m3", "uav_cd", "uav_area_xy_m2", "uav_area_z_m2", "payload_cd", "payload_area_xy_m2",
                "payload_area_z_m2",
            ),
        )


@dataclass(frozen=True)
class ActuatorParams:
    """Actuator limits and an optional first-order lag on thrust and torques (lag 0 = ideal)."""

    thrust_min_n: float = 0.0
    thrust_max_n: float = 60.0
    torque_max_rp_n_m: float = 2.0
    torque_max_yaw_n_m: float = 0.5
    lag_s: float = 0.0

    def __post_init__(self) -> None:
        check_ranges(
            self,
            positive=("thrust_max_n", "torque_max_rp_n_m", "torque_max_yaw_n_m"),
            non_negative=("thrust_min_n", "lag_s"),
        )
        if self.thrust_max_n <= self.thrust_min_n:
            raise ValueError(f"thrust_max_n {self.thrust_max_n} must be above thrust_min_n {self.thrust_min_n}")


@dataclass(frozen=True)
class PlantParams:
    body: BodyParams = field(default_factory=BodyParams)
    payload: PayloadParams = field(default_factory=PayloadParams)
    aero: AeroParams = field(default_factory=AeroParams)
    actuator: ActuatorParams = field(default_factory=ActuatorParams)
    dt_s: float = 0.001
    """Fixed physics step (RK4)."""

    def __post_init__(self) -> None:
        check_ranges(self, positive=("dt_s",))


@dataclass(frozen=True)
class GustParams:
    """MIL-F-8785C low-altitude Dryden turbulence, three axes, with an on/off window and smooth ramps.

    Intensity: ``sigma_w_m_s`` if set, else ``0.1 * W20`` with W20 from ``w20_kt`` if set, else from
    ``intensity`` (light 15 kt, moderate 30 kt, severe 45 kt). ``scale`` multiplies every sigma.
    """

    enabled: bool = True
    altitude_m: float = 10.0
    airspeed_m_s: float = 5.0
    """Speed V of the air past the vehicle that converts the spatial spectra to time (> 0)."""
    intensity: str = "light"
    w20_kt: float | None = None
    sigma_w_m_s: float | None = None
    scale: float = 1.0
    axes: tuple[str, ...] = ("u", "v", "w")
    """Which components are generated; u, v along world x, y and w along world z (up)."""
    t_on_s: float = 30.0
    t_off_s: float = 45.0
    ramp_s: float = 1.0
    grid_dt_s: float = 0.01
    """Fixed time grid of the gust generator, independent of the physics step."""
    mean_wind_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Steady wind added to the gust, world frame (always on)."""
    seed_offset: int = 0

    def __post_init__(self) -> None:
        check_ranges(self, positive=("grid_dt_s",), non_negative=("scale", "ramp_s"))
        if self.enabled:  # a disabled gust is only the mean wind: its spectrum's parameters do not matter
            check_ranges(self, positive=("altitude_m", "airspeed_m_s", "w20_kt", "sigma_w_m_s"))
        if self.t_off_s < self.t_on_s:
            raise ValueError(f"t_off_s {self.t_off_s} must not be before t_on_s {self.t_on_s}")


@dataclass(frozen=True)
class SmcAxisGains:
    """Sliding surface s = lam e + de/dt, reaching law ds/dt = -eps sat(s/phi) - eta s."""

    lam: float
    eta: float
    eps: float


AUTOPILOT_KINDS = ("smc", "arducopter")


@dataclass(frozen=True)
class AutopilotParams:
    """Sliding-mode position (outer) and attitude (inner) control, paper Table 2 gains by default."""

    x: SmcAxisGains = SmcAxisGains(lam=3.0, eta=0.4, eps=2.2)
    y: SmcAxisGains = SmcAxisGains(lam=3.2, eta=0.4, eps=1.8)
    z: SmcAxisGains = SmcAxisGains(lam=3.2, eta=0.4, eps=1.8)
    phi: SmcAxisGains = SmcAxisGains(lam=1.5, eta=0.04, eps=1.5)
    theta: SmcAxisGains = SmcAxisGains(lam=1.5, eta=0.04, eps=1.1)
    psi: SmcAxisGains = SmcAxisGains(lam=1.5, eta=0.04, eps=1.1)
    boundary_pos_m_s: float = 0.2
    """Boundary layer of sat() for the position surfaces (units of s: m/s)."""
    boundary_att_rad_s: float = 0.05
    """Boundary layer of sat() for the attitude surfaces (rad/s)."""
    cmd_filter_omega_rad_s: float = 25.0
    cmd_filter_zeta: float = 1.0
    tilt_max_rad: float = 0.6
    lean_thrust_floor_ratio: float = 0.5
    """The lean angles come from the lateral acceleration against at least this fraction of the hover thrust:
    the paper's asin(m~ a_x / U1) is singular as U1 -> 0 (a gust stronger than the weight), where it would
    command full tilt for any small error and throw the vehicle sideways when the thrust returns; ArduCopter and
    PX4 likewise keep the lean angle from following a collapsing throttle."""
    rate_hz: float = 500.0
    total_mass_kg: float | None = None
    """The autopilot's m~ = m + m_p; None: the plant's true total mass (the paper's assumption)."""
    kind: str = "smc"
    """Which autopilot flies: ``smc`` (the paper's sliding mode, ``sitl.autopilot``; the fields above) or
    ``arducopter`` (``sitl.arducopter``, ArduCopter's cascade; the ``arducopter`` table). ``rate_hz`` is both's."""
    arducopter: ArduCopterParams = field(default_factory=ArduCopterParams)

    def __post_init__(self) -> None:
        if self.kind not in AUTOPILOT_KINDS:
            raise ValueError(f"kind must be one of {', '.join(AUTOPILOT_KINDS)}, got {self.kind!r}")
        check_ranges(
            self,
            positive=(
                "boundary_pos_m_s", "boundary_att_rad_s", "cmd_filter_omega_rad_s", "cmd_filter_zeta", "tilt_max_rad",
                "rate_hz", "total_mass_kg",
            ),
            non_negative=("lean_thrust_floor_ratio",),
        )


@dataclass(frozen=True)
class SensorChannel:
    """One published measurement: its rate, white noise, constant bias and latency."""

    rate_hz: float = 100.0
    noise_std: float = 0.0
    bias: float = 0.0
    latency_s: float = 0.0

    def __post_init__(self) -> None:
        check_ranges(self, positive=("rate_hz",), non_negative=("noise_std", "latency_s"))


@dataclass(frozen=True)
class SensorParams:
    """What an autopilot publishes. Units: m, m/s, rad, rad/s, m/s^2, N."""

    profile: str = "ideal"
    telemetry_rate_hz: float = 100.0
    """Rate at which a companion receives telemetry frames and answers with setpoints."""
    position: SensorChannel = field(default_factory=SensorChannel)
    velocity: SensorChannel = field(default_factory=SensorChannel)
    attitude: SensorChannel = field(default_factory=SensorChannel)
    rates: SensorChannel = field(default_factory=SensorChannel)
    accel: SensorChannel = field(default_factory=SensorChannel)
    gyro: SensorChannel = field(default_factory=SensorChannel)
    thrust: SensorChannel = field(default_factory=SensorChannel)

    def __post_init__(self) -> None:
        check_ranges(self, positive=("telemetry_rate_hz",))


@dataclass(frozen=True)
class Scenario:
    name: str = "case1"
    description: str = ""
    duration_s: float = 100.0
    mission: str = "five_stage.waypoints"
    """Mission file in the ``mission`` package (or a path) that gives the reference."""
    vehicle: str = ""
    """The companion's vehicle file for this vehicle (a ``companion/vehicles`` name, or a TOML path; relative to
    the scenario file): what its user declares of it. The SITL never reads it; the runners hand it on."""
    initial_yaw_rad: float = 0.5
    log_rate_hz: float = 250.0
    plant: PlantParams = field(default_factory=PlantParams)
    gust: GustParams = field(default_factory=GustParams)
    autopilot: AutopilotParams = field(default_factory=AutopilotParams)
    sensors: SensorParams = field(default_factory=SensorParams)

    def __post_init__(self) -> None:
        check_ranges(self, positive=("duration_s", "log_rate_hz"))

    @property
    def total_mass_kg(self) -> float:
        return self.plant.body.mass_kg + self.plant.payload.mass_kg

    @property
    def sag_m(self) -> float:
        return self.plant.payload.sag_m(self.plant.body.g_m_s2)


def sensor_profile(profile: str) -> SensorParams:
    """The named sensor profile from ``sitl/scenarios/sensor_profiles.toml`` ('ideal' or 'realistic')."""
    data = tomllib.loads(resources.files(SCENARIO_PACKAGE).joinpath("sensor_profiles.toml").read_text())
    if profile not in data:
        raise ScenarioError(f"unknown sensor profile {profile!r}; available: {', '.join(sorted(data))}")
    return build_dataclass(SensorParams, {"profile": profile, **data[profile]}, f"sensor_profiles.{profile}")


def load_scenario(
    name_or_path: str, sensors: str | None = None, overrides: dict[str, Any] | None = None
) -> Scenario:
    """Load a scenario by package name (``case1``) or TOML path, optionally with another sensor profile.

    A scenario may start with ``extends = "other"`` to inherit another scenario's tables.
    """
    data, where = read_toml(SCENARIO_PACKAGE, name_or_path, "scenario")
    if overrides:
        data = merge_tables(data, overrides)
    profile_name = sensors or data.pop("sensor_profile", "ideal")
    data.pop("sensor_profile", None)
    vehicle = data.get("vehicle")
    if isinstance(vehicle, str) and vehicle.endswith(".toml") and Path(where).is_file():
        data["vehicle"] = str((Path(where).parent / vehicle).resolve())  # relative to the file that names it
    prof = dataclasses.asdict(sensor_profile(profile_name))
    data["sensors"] = merge_tables(prof, data.get("sensors", {}))
    data["sensors"]["profile"] = profile_name
    return build_dataclass(Scenario, data, where)
