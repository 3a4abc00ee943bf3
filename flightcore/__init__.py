"""The contracts the vehicle (``sitl``) and the companion share, and nothing else.

- ``records``: what crosses the autopilot/companion boundary (``Telemetry`` frames in, ``Target`` out).
- ``frames``: the one place the physics' z-up world meets MAVLink's NED.
- ``trajectory``: references and their samples (min-jerk line, hold; ``helix``: the circle segment);
  ``legs``: mission legs (``Waypoint``, ``HelixLeg``) into a trajectory; ``shaping``: the command filter.
- ``missionitems``: a validated mission and the trajectory it makes; ``missionfile``: the QGC WPL 110 reader and
  checker, and the shipped missions (``missions/``).
- ``config``: TOML into frozen dataclasses, with errors naming the file and key.
- ``units``: conversion factors; ``wire``: MAVLink framing, decoding, signing, endpoints, protocol constants.

``sitl`` and ``companion`` depend on this package and never on each other; ``mission`` and ``labtools`` sit on
top (docs/architecture.md).
"""
