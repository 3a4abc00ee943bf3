"""MAVLink on the wire, shared by the vehicle (``sitl``) and the companion: one dialect, one framing, one decoder.

Modules, one concept each:

- ``framing``: MAVLink 2 header, CRC-16/MCRF4XX, frames built from packed payloads (the only copy of the framing).
- ``fastparse``: fast decoding of whole UDP datagrams into pymavlink message objects.
- ``signing``: MAVLink 2 signing (key files, signer, verifier).
- ``endpoint``: UDP endpoints in pymavlink's notation (``udpin:HOST:PORT``, ``udpout:HOST:PORT``).
- ``protocol``: identifiers, type masks and conventions both sides of the link agree on.

pymavlink only speaks MAVLink 2 when ``MAVLINK20`` is set before it is imported, so it is set here.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

SYSTEM_ID = 1
"""The vehicle's MAVLink system id (the companion shares it, as a component of the same vehicle)."""
COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1

__all__ = ["COMPONENT_ID", "SYSTEM_ID", "mavlink"]
