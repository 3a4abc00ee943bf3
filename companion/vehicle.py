"""The vehicle file: the companion's declared vehicle, as its user measures it on the bench.

It holds what is a property of the airframe and its payload, never of the day's weather: the UAV's mass, the
declared payload (mass, attachment stiffness, rest length, damping) with its uncertainty, drag areas, thrust
scale, the sensor profile of the autopilot's streams, and the autopilot the vehicle flies (its kind and the
published parameters of its vertical loops). Tuning that holds for every vehicle lives in
``companion/configs`` (``load_config`` layers the two). A vehicle is always chosen explicitly: by name from
``companion/vehicles`` or by path; a missing or unknown one is an error, never a silent default.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from typing import Any

from flightcore.config import ScenarioError, build_dataclass, check_ranges, read_toml

VEHICLE_PACKAGE = "companion.vehicles"
SENSOR_PROFILES = ("ideal", "realistic")
"""The sensor assumptions the companion ships (``companion/configs/sensors_<profile>.toml``)."""


@dataclass(frozen=True)
class Uncertainty:
    """1-sigma relative uncertainty of the declared payload (the identification's prior weight)."""

    payload_mass_rel: float = 0.15
    stiffness_rel: float = 0.15

    def __post_init__(self) -> None:
        check_ranges(self, positive=("payload_mass_rel", "stiffness_rel"))


@dataclass(frozen=True)
class VehicleFile:
    """A vehicle file's tables. ``model`` is ``companion.model.NominalModel``'s table, checked there."""

    name: str
    description: str = ""
    sensors: str = "ideal"
    """Sensor profile of the autopilot's streams (what the companion assumes of their noise)."""
    model: dict[str, Any] = field(default_factory=dict)
    uncertainty: Uncertainty = field(default_factory=Uncertainty)
    autopilot: dict[str, Any] = field(default_factory=dict)
    """``companion.model.AutopilotModel``'s table, checked there; empty: the paper's sliding-mode autopilot."""

    def __post_init__(self) -> None:
        if self.sensors not in SENSOR_PROFILES:
            raise ValueError(f"sensors must be one of {', '.join(SENSOR_PROFILES)}, got {self.sensors!r}")
        if not self.model:
            raise ValueError("a vehicle needs its [model] table (uav_mass_kg, payload_mass_kg, stiffness_n_m, ...)")


def shipped_vehicles() -> list[str]:
    """Names of the vehicle files that come with the companion."""
    return sorted(p.name[:-5] for p in resources.files(VEHICLE_PACKAGE).iterdir() if p.name.endswith(".toml"))


def load_vehicle(name_or_path: str | None) -> tuple[VehicleFile, str]:
    """The vehicle file by shipped name or TOML path, and where it came from (for messages)."""
    if not name_or_path:
        raise ScenarioError(
            f"no vehicle given: name the vehicle file (--vehicle FILE, or `vehicle = ...` in the scenario); "
            f"shipped: {', '.join(shipped_vehicles())}"
        )
    data, where = read_toml(VEHICLE_PACKAGE, name_or_path, "vehicle")
    if not isinstance(data.get("model"), dict):
        raise ScenarioError(f"{where}: a vehicle needs its [model] table")
    if not isinstance(data.get("autopilot", {}), dict):
        raise ScenarioError(f"{where}: autopilot must be a table ([autopilot] kind = ...)")
    return build_dataclass(VehicleFile, data, where), where
