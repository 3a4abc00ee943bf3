"""The MAVLink side of the SITL: it translates between MAVLink (NED, ArduCopter semantics) and ``sitl.sim``.

No physics lives here. Modules, one concept each:

- ``links``: UDP links in pymavlink notation, per-link parser/encoder, batching, tlog.
- ``params``: the ArduPilot-style parameter table mapped onto the scenario and flight settings.
- ``copter``: ArduCopter's flight logic as seen on MAVLink (modes, arming, takeoff, land, GUIDED targets).
- ``streams``: telemetry messages built from ``flightcore.records.Telemetry`` and per-link stream schedules.
- ``server``: the process loop (clocks, lockstep, command dispatch, parameters, missions, truth log).

The wire itself (dialect, framing, decoding, signing) is ``flightcore.wire``, shared with the companion.
"""
