"""The MAVLink side of the SITL: it translates between MAVLink (NED, ArduCopter semantics) and ``sitl.sim``.

No physics lives here, and the vehicle is read only through its frozen records (``sitl.state``). Modules, one
concept each:

- ``server``: the process loop, wiring the pieces below.
- ``pacing``: real time / speedup / lockstep clocks and the lockstep handshake.
- ``commands``, ``param_protocol``, ``missions``, ``truthlog``: the protocol handlers and the truth outputs.
- ``copter``, ``flight``: ArduCopter's flight logic (modes, arming, takeoff, land, GUIDED targets, GUID_TIMEOUT,
  failsafes) and the flight itself (take-off climb, stops, LAND's descent, touchdown, the physics step);
  ``modes``: the mode table.
- ``navigator``: AUTO, RTL, headings and speeds carried out; ``auto``, ``rtl``, ``nav``: the mission executor and
  RTL (pure, over the state record) and their actions; ``scurve``, ``yaw``, ``geo``: legs, heading slews, global
  locations; ``missioncheck``: ArduCopter's checks of uploaded mission items.
- ``guided``: GUIDED target validation; ``landing``: the land detector; ``ramp``: shaped stops;
  ``ground``: the telemetry of a vehicle at rest.
- ``streams``: telemetry messages and per-link stream schedules; ``links``: UDP links, batching, tlog;
  ``params``: the ArduPilot-style parameter table mapped onto the scenario and flight settings.

The wire itself (dialect, framing, decoding, signing) is ``flightcore.wire``, shared with the companion.
"""
