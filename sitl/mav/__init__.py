"""The MAVLink side of the SITL: it translates between MAVLink (NED, ArduCopter semantics) and ``sitl.sim``.

No physics lives here. Modules, one concept each:

- ``links``: UDP endpoints in pymavlink notation, per-link parser/encoder, batching, tlog.
- ``params``: the ArduPilot-style parameter table mapped onto the scenario and flight settings.
- ``copter``: ArduCopter's flight logic as seen on MAVLink (modes, arming, takeoff, land, GUIDED targets).
- ``streams``: telemetry messages built from ``sitl.telemetry.Telemetry`` and per-link stream schedules.
- ``server``: the process loop (clocks, lockstep, command dispatch, parameters, missions, truth log).
- ``client``: a small pymavlink UDP client used by the tests and the benchmark.

pymavlink only speaks MAVLink 2 when ``MAVLINK20`` is set before it is imported, so it is set here.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

SYSTEM_ID = 1
COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1

__all__ = ["COMPONENT_ID", "SYSTEM_ID", "mavlink"]
