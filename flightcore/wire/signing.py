"""MAVLink 2 signing keys: one file format shared by the SITL and the companion (``--signing-key FILE``).

A key file holds the 32-byte secret in one of three forms (and, on POSIX, must not be accessible by group or
others, as ssh requires of a private key):

- 64 hexadecimal characters (whitespace around them ignored);
- exactly 32 raw bytes;
- any other text: a passphrase, hashed with SHA-256 as MAVProxy's ``signing setup PASSPHRASE`` does, so a
  ground station set up with the same passphrase signs with the same key.

``Signer`` signs outgoing packets and ``Verifier`` checks incoming ones, per the MAVLink 2 signing spec: the
signature is the first 48 bits of SHA-256(key + header + payload + CRC + link id + timestamp), the timestamp
counts 10 µs since 2015-01-01 and must increase per (system, component, link id) stream. Pure: no sockets,
the wall clock is injectable.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import os
import stat
import string
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

KEY_BYTES = 32
HEX_CHARS = 2 * KEY_BYTES


PRIVATE_MODE_BITS = stat.S_IRWXG | stat.S_IRWXO
"""Permission bits a key file must not have: any access for group or others."""


class SigningKeyError(ValueError):
    """A key file that is missing, unreadable, empty or open to others (the message names the file and why)."""


def parse_key(data: bytes) -> bytes:
    """The 32-byte secret from a key file's contents (see the module docstring for the forms)."""
    try:
        text: str | None = data.decode("utf-8").strip()
    except UnicodeDecodeError:
        text = None
    if text is None or not text.isprintable():
        if len(data) == KEY_BYTES:
            return bytes(data)
        raise SigningKeyError(f"not 32 raw bytes, 64 hex digits or a one-line passphrase ({len(data)} bytes)")
    if not text:
        raise SigningKeyError("empty key")
    if len(text) == HEX_CHARS and all(ch in string.hexdigits for ch in text):
        return bytes.fromhex(text)
    return hashlib.sha256(text.encode("utf-8")).digest()


def load_key(path: str | Path) -> bytes:
    """Read and parse a key file; ``SigningKeyError`` names the file and what is wrong with it."""
    try:
        with open(path, "rb") as f:
            mode = os.fstat(f.fileno()).st_mode
            if os.name == "posix" and mode & PRIVATE_MODE_BITS:
                raise SigningKeyError(
                    f"signing key {path}: permissions {stat.S_IMODE(mode):04o} are too open (group or others may "
                    f"access it); chmod 600 {path}"
                )
            data = f.read()
    except OSError as exc:
        raise SigningKeyError(f"signing key {path}: {exc.strerror or exc}") from None
    try:
        return parse_key(data)
    except SigningKeyError as exc:
        raise SigningKeyError(f"signing key {path}: {exc}") from None


# ---------------------------------------------------------------- packets (MAVLink 2 signing, as the spec)
IFLAG_SIGNED = 0x01
"""MAVLink 2 incompat_flags bit: a 13-byte signature block follows the CRC."""
V2_MAGIC = 0xFD
V2_HEADER_BYTES = 10
CRC_BYTES = 2
LINK_ID_BYTES = 1
TIMESTAMP_BYTES = 6
SIGNATURE_BYTES = 6
SIGNATURE_BLOCK_BYTES = LINK_ID_BYTES + TIMESTAMP_BYTES + SIGNATURE_BYTES
_SYSID_AT = 5
_COMPID_AT = 6
EPOCH_UNIX_S = 1_420_070_400
"""Signing timestamps count from 2015-01-01T00:00:00Z ..."""
TICKS_PER_S = 100_000
"""... in units of 10 µs."""
NEW_STREAM_MAX_AGE_TICKS = 60 * TICKS_PER_S
"""A stream not seen before is accepted only if its timestamp is at most a minute behind our clock (the spec)."""
MAX_STREAMS = 32
"""Signed (system, component, link id) streams remembered; a further new one is refused (ArduPilot keeps 16)."""
TIMESTAMP_MASK = (1 << (8 * TIMESTAMP_BYTES)) - 1


def signature_link_id(packet: bytes | bytearray) -> int | None:
    """The link id of a signed MAVLink 2 packet (the sender's channel), None if it is not signed."""
    if len(packet) < V2_HEADER_BYTES + CRC_BYTES + SIGNATURE_BLOCK_BYTES or packet[0] != V2_MAGIC:
        return None
    if not packet[2] & IFLAG_SIGNED:
        return None
    return int(packet[len(packet) - SIGNATURE_BLOCK_BYTES])


def ticks_now(clock: Callable[[], float] = time.time) -> int:
    """The wall clock as a signing timestamp (10 µs since 2015-01-01)."""
    return max(0, int((clock() - EPOCH_UNIX_S) * TICKS_PER_S))


class Signer:
    """Signs outgoing packets with one key and one timestamp clock shared by every link of the process.

    Each packet gets a timestamp one tick above the previous one, or the wall clock if that is later; a
    timestamp accepted from a peer moves the clock forward too (the spec: never send older than you heard).
    """

    def __init__(self, key: bytes, clock: Callable[[], float] = time.time) -> None:
        if len(key) != KEY_BYTES:
            raise SigningKeyError(f"a signing key has {KEY_BYTES} bytes, got {len(key)}")
        self.key = bytes(key)
        self._keyed = hashlib.sha256(self.key)
        """SHA-256 state after the key: copied for each packet instead of hashing the key again."""
        self._clock = clock
        self._last = 0

    def current(self) -> int:
        """Our clock now (not consumed)."""
        return max(self._last, ticks_now(self._clock))

    def next_timestamp(self) -> int:
        self._last = max(self._last + 1, ticks_now(self._clock)) & TIMESTAMP_MASK
        return self._last

    def observe(self, timestamp: int) -> None:
        self._last = max(self._last, timestamp)

    def signature(self, frame: bytes | bytearray, link_id: int, timestamp: int) -> bytes:
        """The 13-byte block for ``frame`` (header with IFLAG_SIGNED set, payload, CRC)."""
        head = bytes((link_id & 0xFF,)) + timestamp.to_bytes(TIMESTAMP_BYTES, "little")
        h = self._keyed.copy()
        h.update(frame)
        h.update(head)
        return head + h.digest()[:SIGNATURE_BYTES]

    def sign(self, frame: bytes | bytearray, link_id: int) -> bytes:
        """``frame`` with its signature block appended (the next timestamp)."""
        return bytes(frame) + self.signature(frame, link_id, self.next_timestamp())

    def prepare(self, enc: Any, link_id: int) -> None:
        """Make a pymavlink ``MAVLink`` encoder sign its next ``pack`` with our key and next timestamp."""
        s = enc.signing
        s.secret_key = self.key
        s.sign_outgoing = True
        s.link_id = link_id & 0xFF
        s.timestamp = self.next_timestamp()


class Verdict(enum.Enum):
    """What the verifier made of one incoming packet."""

    SIGNED = "signed"
    UNSIGNED_ALLOWED = "unsigned allowed"
    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad signature"
    REPLAY = "replayed"
    OLD_STREAM = "old timestamp"
    BEFORE_RESTART = "before restart"
    """Signed at or before the highest timestamp saved by an earlier run (``Verifier.floor``)."""
    TOO_MANY_STREAMS = "too many streams"


ACCEPTED = frozenset({Verdict.SIGNED, Verdict.UNSIGNED_ALLOWED})
REJECTED = tuple(v for v in Verdict if v not in ACCEPTED)


class Verifier:
    """Checks incoming packets against the key: signature first, then the stream's timestamp.

    A stream is (system id, component id, link id) of the sender; its timestamps must increase, so a packet
    replayed from any address is refused. Unsigned packets are accepted only for the message ids in
    ``unsigned_ok`` (for state-free messages such as RADIO_STATUS). ``counts`` has every verdict.
    ``floor``: the highest timestamp an earlier run accepted (``signing_state``); a new stream at or below it is
    refused, so a packet captured before a restart stays refused after it. ``highest``: the newest accepted.
    """

    def __init__(self, signer: Signer, unsigned_ok: frozenset[int] = frozenset(), floor: int = 0) -> None:
        self.signer = signer
        self.unsigned_ok = unsigned_ok
        self.floor = floor
        self.highest = floor
        signer.observe(floor)
        self.streams: dict[tuple[int, int, int], int] = {}
        self.counts: dict[Verdict, int] = dict.fromkeys(Verdict, 0)
        self.rejected = 0
        self.last_rejected: Verdict | None = None

    def check(self, packet: bytes | bytearray, msg_id: int) -> Verdict:
        v = self._verdict(packet, msg_id)
        self.counts[v] += 1
        if v not in ACCEPTED:
            self.rejected += 1
            self.last_rejected = v
        return v

    def _verdict(self, packet: bytes | bytearray, msg_id: int) -> Verdict:
        signed = (
            len(packet) >= V2_HEADER_BYTES + CRC_BYTES + SIGNATURE_BLOCK_BYTES
            and packet[0] == V2_MAGIC
            and packet[2] & IFLAG_SIGNED
        )
        if not signed:
            return Verdict.UNSIGNED_ALLOWED if msg_id in self.unsigned_ok else Verdict.UNSIGNED
        frame_end = len(packet) - SIGNATURE_BLOCK_BYTES
        link_id = packet[frame_end]
        ts = int.from_bytes(packet[frame_end + LINK_ID_BYTES : frame_end + LINK_ID_BYTES + TIMESTAMP_BYTES], "little")
        want = self.signer.signature(packet[:frame_end], link_id, ts)
        if not hmac.compare_digest(want, bytes(packet[frame_end:])):
            return Verdict.BAD_SIGNATURE
        stream = (packet[_SYSID_AT], packet[_COMPID_AT], link_id)
        last = self.streams.get(stream)
        if last is None:
            if ts <= self.floor:
                return Verdict.BEFORE_RESTART
            if len(self.streams) >= MAX_STREAMS:
                return Verdict.TOO_MANY_STREAMS
            if ts + NEW_STREAM_MAX_AGE_TICKS < self.signer.current():
                return Verdict.OLD_STREAM
        elif ts <= last:
            return Verdict.REPLAY
        self.streams[stream] = ts
        self.signer.observe(ts)
        self.highest = max(self.highest, ts)
        return Verdict.SIGNED

    def summary(self) -> str:
        """One line: what was accepted and what was rejected, by reason."""
        c = self.counts
        rej = ", ".join(f"{v.value} {c[v]}" for v in REJECTED if c[v]) or "none"
        return (f"signing: {c[Verdict.SIGNED]} signed, {c[Verdict.UNSIGNED_ALLOWED]} unsigned allowed; "
                f"rejected {self.rejected} ({rej})")
