"""Fast decoding of whole UDP datagrams of unsigned MAVLink 2 frames into pymavlink message objects.

pymavlink's ``parse_buffer`` walks a datagram byte-state by byte-state and re-derives each message type's layout
on every packet; a telemetry frame of half a dozen messages costs ~100 µs that way. ``DatagramDecoder`` frames
the packets of a datagram directly (a UDP datagram holds whole packets), checks each CRC and unpacks the payload
with a layout precomputed per message type, producing the same objects pymavlink would (fields, header, CRC,
message buffer). Anything it does not handle itself (MAVLink 1, signed frames, unknown ids, bad CRCs, truncated
or junk bytes) is handed, from that byte on, to the pymavlink parser it wraps, so those results, error counts
and signing checks are pymavlink's own.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from operator import itemgetter
from typing import Any

from flightcore.wire import mavlink
from flightcore.wire.framing import CRC, CRC_LEN, HEADER_V2, HEADER_V2_LEN, MAGIC_V2, crc16

PARSER_START_LEN = mavlink.HEADER_LEN_V1 + 2
"""What a fresh pymavlink parser waits for first."""


def new_parser() -> Any:
    """A pymavlink parser for datagrams: robust (bad bytes are reported, not raised)."""
    p = mavlink.MAVLink(None, 0, 0)
    p.robust_parsing = True
    return p


def reset_parser(p: Any) -> None:
    """Forget a partial packet: a UDP datagram never continues in the next one."""
    p.buf = bytearray()
    p.buf_index = 0
    p.expected_length = PARSER_START_LEN
    p.have_prefix_error = False


@dataclass(frozen=True, slots=True)
class _Layout:
    """How one message type's unpacked wire tuple becomes its constructor's arguments."""

    cls: Any
    unpacker: struct.Struct
    crc_extra: int
    scalar_order: Any  # itemgetter over the wire tuple, or None when the message has arrays
    spans: tuple[tuple[int, int], ...]  # (first wire index, length) per constructor argument
    has_text: bool

    @classmethod
    def of(cls, msgtype: Any) -> _Layout:
        orders, lengths = msgtype.orders, msgtype.lengths
        spans = tuple((sum(lengths[:o]), lengths[o]) for o in orders)
        scalar = sum(lengths) == len(lengths)
        getter = None
        if scalar:
            idx = list(orders)
            getter = itemgetter(*idx) if len(idx) > 1 else (lambda t, i=idx[0]: (t[i],))
        text = "s" in msgtype.unpacker.format
        return cls(msgtype, msgtype.unpacker, msgtype.crc_extra, getter, spans, text)


class DatagramDecoder:
    """Decode datagrams with ``fallback`` (a pymavlink ``MAVLink`` parser) for what is not plain MAVLink 2."""

    def __init__(self, fallback: Any) -> None:
        self.fallback = fallback
        self._layouts: dict[int, _Layout | None] = {}
        self.fast = 0
        """Packets decoded here (the rest went to the fallback parser)."""

    def _layout(self, msg_id: int) -> _Layout | None:
        try:
            return self._layouts[msg_id]
        except KeyError:
            t = mavlink.mavlink_map.get(msg_id)
            lay = self._layouts[msg_id] = _Layout.of(t) if t is not None else None
            return lay

    def decode(self, data: bytes) -> list[Any]:
        """The messages of one datagram, in order (pymavlink's ``MAVLink_bad_data`` for what does not parse)."""
        out: list[Any] = []
        n = len(data)
        i = 0
        while i < n:
            if data[i] != MAGIC_V2 or n - i < HEADER_V2_LEN + CRC_LEN:
                break
            _, mlen, incompat, compat, seq, src_sys, src_comp, id_lo, id_hi = HEADER_V2.unpack_from(data, i)
            end = i + HEADER_V2_LEN + mlen + CRC_LEN
            msg_id = id_lo | (id_hi << 16)
            lay = self._layout(msg_id)
            if incompat != 0 or end > n or lay is None:
                break
            body_end = end - CRC_LEN
            crc = CRC.unpack_from(data, body_end)[0]
            if crc != crc16(bytes(data[i + 1 : body_end]), lay.crc_extra):
                break
            size = lay.unpacker.size
            payload = data[i + HEADER_V2_LEN : body_end]
            if len(payload) < size:
                payload = payload + bytes(size - len(payload))
            elif len(payload) > size:
                payload = payload[:size]
            t = lay.unpacker.unpack(payload)
            if lay.scalar_order is not None:
                args = list(lay.scalar_order(t))
            else:
                args = [t[a] if ln == 1 else list(t[a : a + ln]) for a, ln in lay.spans]
            if lay.has_text:
                args = [a.rstrip(b"\0") if isinstance(a, bytes) else a for a in args]
            m = lay.cls(*args)
            msgbuf = bytearray(data[i:end])
            m._signed = False
            m._msgbuf = msgbuf
            m._payload = msgbuf[6:-CRC_LEN]
            m._crc = crc
            m._header = mavlink.MAVLink_header(msg_id, incompat, compat, mlen, seq, src_sys, src_comp)
            out.append(m)
            self.fast += 1
            i = end
        if i < n:
            out.extend(self.fallback.parse_buffer(data[i:]) or [])
        return out
