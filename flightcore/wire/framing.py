"""MAVLink 2 framing: header, CRC-16/MCRF4XX and frames from packed payloads (the project's only copy).

Used by the SITL's links to frame pre-packed telemetry, by ``fastparse`` to check received frames, and by the lab
tools to build valid and deliberately broken frames. pymavlink's own ``pack`` gives the same bytes; this path
skips its per-message header objects and copies (measured ~3x cheaper for the hot telemetry messages).
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from flightcore.wire import mavlink

MAGIC_V1 = mavlink.PROTOCOL_MARKER_V1
MAGIC_V2 = mavlink.PROTOCOL_MARKER_V2
HEADER_V2 = struct.Struct("<BBBBBBBHB")
"""magic, payload length, incompat flags, compat flags, seq, system, component, msg id (low 16, high 8)."""
HEADER_V2_LEN = HEADER_V2.size
CRC = struct.Struct("<H")
CRC_LEN = CRC.size
CRC_INIT = 0xFFFF
MAX_PAYLOAD_BYTES = 255
_mcrf4xx = getattr(mavlink, "mcrf4xx", None)
"""fastcrc's CRC when pymavlink found it (same values as its pure-Python ``x25crc``)."""


def crc16(data: bytes, extra: int | None = None) -> int:
    """MAVLink's CRC-16/MCRF4XX of ``data``, followed by the message's CRC_EXTRA byte when given."""
    if _mcrf4xx is not None:
        crc = _mcrf4xx(data, CRC_INIT)
        return crc if extra is None else _mcrf4xx(bytes((extra,)), crc)
    acc = mavlink.x25crc(data)
    if extra is not None:
        acc.accumulate(bytes((extra,)))
    return int(acc.crc)


def frame_v2(msg_id: int, crc_extra: int, payload: bytes, seq: int, system: int, component: int,
             trim: bool = True, incompat_flags: int = 0) -> bytes:
    """An unsigned MAVLink 2 frame with a correct CRC. ``trim`` drops trailing zero bytes of the payload, as
    MAVLink 2 senders do (at least one byte stays). A signer appends the signature afterwards."""
    if trim:
        payload = payload.rstrip(b"\0") or b"\0"
    head = HEADER_V2.pack(MAGIC_V2, len(payload), incompat_flags, 0, seq & 0xFF, system, component,
                          msg_id & 0xFFFF, msg_id >> 16)
    body = head + payload
    return body + CRC.pack(crc16(body[1:], crc_extra))


def payload_of(cls: Any, values: Mapping[str, Any]) -> bytes:
    """The wire payload of pymavlink message class ``cls`` with ``values`` by field name (others zero), packed
    with the class's own struct, so float fields may hold NaN and infinities. Extension fields included."""
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    vals: list[Any] = []
    for name, n in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True):
        v = values.get(name)
        if types[name] == "char":
            vals.append(v if isinstance(v, bytes) else (v or "").encode())
        elif n:
            seq = list(v) if v is not None else []
            vals.extend((seq + [0] * n)[:n])
        else:
            vals.append(0 if v is None else v)
    return cls.unpacker.pack(*vals)


@dataclass(frozen=True, slots=True)
class Packed:
    """A message whose payload is packed once; each link frames it with its own sequence number."""

    msg_id: int
    crc_extra: int
    payload: bytes


class PayloadPacker:
    """Packs the payload of one pymavlink message type from its constructor arguments (MAVLink 2 truncated).

    The hot telemetry messages go through this instead of pymavlink's ``pack``, which rebuilds a header
    object and copies the packet several times per message; the bytes on the wire are the same.
    """

    __slots__ = ("_fields", "_struct", "msg_id", "crc_extra")

    def __init__(self, cls: Any) -> None:
        names = list(cls.fieldnames)
        self._fields = tuple((names.index(f), n) for f, n in zip(cls.ordered_fieldnames, cls.array_lengths,
                                                                  strict=True))
        self._struct = cls.unpacker
        self.msg_id = cls.id
        self.crc_extra = cls.crc_extra

    def __call__(self, *args: Any) -> Packed:
        vals: list[Any] = []
        for i, n in self._fields:
            if n:
                vals.extend(args[i])
            else:
                vals.append(args[i])
        payload = self._struct.pack(*vals).rstrip(b"\0") or b"\0"
        return Packed(self.msg_id, self.crc_extra, payload)
