"""Which autopilot flies a scenario (``[autopilot] kind``), and retuning the one that flies.

``make_autopilot`` is the one place ``sitl.sim.Vehicle`` gets its autopilot from; ``retune`` hands new
autopilot parameters to a running vehicle (a PARAM_SET over MAVLink), as ``Vehicle.replace_plant`` does for
the plant. The paper's sliding-mode autopilot has no parameters on the PARAM protocol, so it is never retuned.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

from flightcore.records import Target
from sitl.arducopter import ArduCopterAutopilot
from sitl.autopilot import Autopilot, HeldTarget
from sitl.params import AutopilotParams, PlantParams
from sitl.plant import State


class AutopilotLike(Protocol):
    """What ``sitl.sim.Vehicle`` needs of an autopilot."""

    held: HeldTarget
    last_thrust_n: float
    last_att_cmd: tuple[float, float, float]
    dt_s: float

    def set_target(self, target: Target, t_s: float) -> None: ...

    def reset_attitude_filters(self, s: State) -> None: ...

    def update(self, t_s: float, s: State) -> tuple[float, float, float, float]: ...


def make_autopilot(params: AutopilotParams, plant: PlantParams, initial_state: State) -> AutopilotLike:
    """The autopilot ``params.kind`` names, built for ``plant`` at ``initial_state``."""
    if params.kind == "arducopter":
        return ArduCopterAutopilot(params, plant, initial_state)
    return Autopilot(params, plant, initial_state)


class _HasAutopilot(Protocol):
    autopilot: AutopilotLike
    scenario: object


def retune(vehicle: _HasAutopilot, params: AutopilotParams) -> None:
    """Give ``vehicle``'s running autopilot new parameters of the same kind (from its next tick).

    Raises ``ValueError`` for a change of kind or rate, which needs a new vehicle (the next arming).
    """
    ap = vehicle.autopilot
    old = vehicle.scenario.autopilot  # type: ignore[attr-defined]
    if params.kind != old.kind or params.rate_hz != old.rate_hz:
        raise ValueError("the autopilot's kind and rate cannot change in flight")
    if isinstance(ap, ArduCopterAutopilot):
        ap.set_params(params.arducopter)
    vehicle.scenario = dataclasses.replace(vehicle.scenario, autopilot=params)  # type: ignore[arg-type]
