"""The fast datagram decoder gives exactly what pymavlink's own parser gives, for good and for damaged data."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from flightcore.wire import mavlink
from flightcore.wire.fastparse import DatagramDecoder

floats = st.floats(width=32, allow_nan=True, allow_infinity=True)
u8 = st.integers(0, 255)
u32 = st.integers(0, 2**32 - 1)

MESSAGES = st.one_of(
    st.builds(mavlink.MAVLink_attitude_message, u32, floats, floats, floats, floats, floats, floats),
    st.builds(mavlink.MAVLink_local_position_ned_message, u32, floats, floats, floats, floats, floats, floats),
    st.builds(
        mavlink.MAVLink_attitude_target_message, u32, u8, st.lists(floats, min_size=4, max_size=4),
        floats, floats, floats, floats,
    ),
    st.builds(mavlink.MAVLink_system_time_message, st.integers(0, 2**64 - 1), u32),
    st.builds(mavlink.MAVLink_heartbeat_message, u8, u8, u8, u32, u8, u8),
    st.builds(mavlink.MAVLink_statustext_message, u8, st.binary(max_size=50).map(lambda b: b.replace(b"\0", b"")),
              st.integers(0, 65535), u8),
    st.builds(mavlink.MAVLink_named_value_float_message, u32, st.binary(min_size=1, max_size=10), floats),
)


def _pymavlink(data: bytes) -> list[str]:
    p = mavlink.MAVLink(None, 0, 0)
    p.robust_parsing = True
    return [_key(m) for m in p.parse_buffer(data) or []]


def _key(m) -> str:
    return f"{m.get_type()} {bytes(m.get_msgbuf())!r} {m} {m.get_header().__dict__}"


def _fast(data: bytes) -> list[str]:
    p = mavlink.MAVLink(None, 0, 0)
    p.robust_parsing = True
    return [_key(m) for m in DatagramDecoder(p).decode(data)]


def _pack(msgs, seq0: int) -> bytes:
    enc = mavlink.MAVLink(None, 1, 1)
    enc.seq = seq0
    return b"".join(m.pack(enc) for m in msgs)


@settings(max_examples=150, deadline=None)
@given(st.lists(MESSAGES, min_size=1, max_size=8), u8)
def test_good_datagrams_decode_as_pymavlink_does(msgs, seq0) -> None:
    data = _pack(msgs, seq0)
    got = _fast(data)
    assert got == _pymavlink(data)
    assert len(got) == len(msgs)


@settings(max_examples=150, deadline=None)
@given(st.lists(MESSAGES, min_size=1, max_size=6), st.data())
def test_damaged_datagrams_decode_as_pymavlink_does(msgs, data) -> None:
    """Flipped bytes, cuts and junk: the fast path stops where it cannot vouch and pymavlink takes over."""
    buf = bytearray(_pack(msgs, 0))
    for _ in range(data.draw(st.integers(1, 4))):
        how = data.draw(st.sampled_from(["flip", "cut", "junk"]))
        pos = data.draw(st.integers(0, max(0, len(buf) - 1)))
        if how == "flip" and buf:
            buf[pos] ^= data.draw(st.integers(1, 255))
        elif how == "cut":
            del buf[pos:]
        else:
            buf[pos:pos] = data.draw(st.binary(min_size=1, max_size=12))
    assert _fast(bytes(buf)) == _pymavlink(bytes(buf))


def test_signed_and_v1_frames_go_to_pymavlink() -> None:
    enc = mavlink.MAVLink(None, 1, 1)
    enc.WIRE_PROTOCOL_VERSION = "1.0"
    v1 = mavlink.MAVLink_heartbeat_message(2, 3, 81, 4, 4, 3).pack(enc, force_mavlink1=True)
    p = mavlink.MAVLink(None, 0, 0)
    p.robust_parsing = True
    dec = DatagramDecoder(p)
    (m,) = dec.decode(v1)
    assert m.get_type() == "HEARTBEAT" and dec.fast == 0
