"""The PARAM table of a vehicle: ``sitl.mav.params.PARAMS``, plus the ArduCopter-like autopilot's parameters when
the scenario flies it (``[autopilot] kind = "arducopter"``).

Every field of ``sitl.arducopter_params.ArduCopterParams`` is a parameter of the same name, bounds and unit
(ArduPilot's); a change applies to the running controller at once (``sitl.autopilots.retune``) and to every later
arming. WPNAV_SPEED_UP is then both the take-off climb rate (as before) and the shaping limit of climbs; WPNAV_SPEED,
WPNAV_SPEED_UP and WPNAV_SPEED_DN are also the speeds of the flight layer's position moves (one parameter each).
"""

from __future__ import annotations

import dataclasses
from functools import cache

from sitl.arducopter_params import RANGES, ArduCopterParams
from sitl.mav import params as P
from sitl.params import Scenario

AC_PATH = "scenario.autopilot.arducopter."
_INT_TYPES = {"ANGLE_MAX": P.INT16, "ATC_RATE_FF_ENAB": P.INT8, "MOT_HOVER_LEARN": P.INT8}
SHARED = {
    "WPNAV_SPEED_UP": "config.wpnav_speed_up_cm_s",
    "WPNAV_SPEED": "config.wpnav_speed_cm_s",
    "WPNAV_SPEED_DN": "config.wpnav_speed_dn_cm_s",
}
"""ArduCopter parameters that a flight setting already had: set together, read from the autopilot's."""


def arducopter_specs() -> tuple[P.ParamSpec, ...]:
    """One spec per ``ArduCopterParams`` field."""
    out = []
    for f in dataclasses.fields(ArduCopterParams):
        lo, hi, unit = RANGES[f.name]
        paths = (AC_PATH + f.name, SHARED[f.name]) if f.name in SHARED else AC_PATH + f.name
        ptype = _INT_TYPES.get(f.name, P.REAL32)
        out.append(P._spec(f.name, paths, lo, hi, unit, f"ArduCopter's {f.name}", ptype=ptype))
    return tuple(out)


@cache
def _table(kind: str) -> tuple[tuple[P.ParamSpec, ...], dict[str, int]]:
    if kind != "arducopter":
        return P.PARAMS, P.BY_NAME
    ours = arducopter_specs()
    names = {s.name for s in ours}
    specs = tuple(sorted((*(s for s in P.PARAMS if s.name not in names), *ours), key=lambda s: s.name))
    return specs, {s.name: i for i, s in enumerate(specs)}


def synced(state: P.ParamState) -> P.ParamState:
    """``state`` with each SHARED flight setting equal to the autopilot's parameter (a scenario's override)."""
    specs, by_name = table_for(state.scenario)
    for name in SHARED:
        idx = by_name[name]
        spec = specs[idx]
        if len(spec.paths) > 1:
            state = state.with_value(spec, state.value(spec))
    return state


def table_for(scenario: Scenario) -> tuple[tuple[P.ParamSpec, ...], dict[str, int]]:
    """(specs, index by name) of the parameters a vehicle flying ``scenario`` has."""
    return _table(scenario.autopilot.kind)
