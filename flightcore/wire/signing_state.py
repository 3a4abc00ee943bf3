"""The newest signing timestamp accepted with a key, kept in a small file so that a restart reopens no replay window.

MAVLink signing accepts a stream it has not seen if its timestamp is at most a minute behind our clock; a process
that has just started has seen no stream, so packets captured in the minute before a restart would be obeyed
again. ArduPilot keeps its signing timestamp in persistent storage (saved every 30 s, and when GPS time comes) and
restarts its clock a minute past it. Here the highest timestamp accepted from any peer is saved to ``path`` (at
most once per ``save_period_s`` of wall time while it grows, and at exit) and, on start, becomes the verifier's
``floor``: nothing signed at or below it is accepted again.

The file is one line of JSON, ``{"timestamp": N, "key": "<fingerprint>"}``; the fingerprint (a hash of the key,
not the key) makes a state file of another key an error rather than a silent reset. Writes go to a temporary
file in the same folder, then ``os.replace``: a crash leaves the old file or the new one, never half of one.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

SAVE_PERIOD_S = 1.0
"""At most one write per second while the timestamp grows: a SIGKILL loses at most this much (ArduPilot: 30 s)."""
FINGERPRINT_DOMAIN = b"payload-attenuation signing state\n"
FINGERPRINT_HEX = 16


class SigningStateError(ValueError):
    """A state file that cannot be read, parsed or written (the message names the file)."""


def key_fingerprint(key: bytes) -> str:
    """A short public identifier of ``key`` (SHA-256 of a domain string and the key)."""
    return hashlib.sha256(FINGERPRINT_DOMAIN + key).hexdigest()[:FINGERPRINT_HEX]


def default_state_path(key_path: str | Path, program: str) -> Path:
    """Where a program keeps the timestamp of the key in ``key_path`` by default: next to the key file, so a
    restart with the same key finds it (``key.txt`` -> ``key.txt.sitl-timestamp``)."""
    return Path(f"{key_path}.{program}-timestamp")


class TimestampStore:
    """The saved highest accepted timestamp of one key: ``load`` at start, ``update`` often, ``save`` at exit.

    ``update`` never raises: a failed periodic write is counted (``errors``, ``last_error``) and tried again
    later, so a full disk never stops the vehicle. ``clock`` (monotonic seconds) paces the writes.
    """

    def __init__(self, path: str | Path, key: bytes, option: str, save_period_s: float = SAVE_PERIOD_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.path = Path(path)
        self.fingerprint = key_fingerprint(key)
        self.option = option
        """The command-line option that names the file (for messages)."""
        self.save_period_s = save_period_s
        self._clock = clock
        self.saved = 0
        self._saved_at = -float("inf")
        self.writes = 0
        self.errors = 0
        self.last_error: str | None = None

    def _where(self) -> str:
        return f"signing state {self.path} ({self.option})"

    def load(self) -> int:
        """The saved timestamp (0 if there is no file yet); then checks that the file can be written."""
        try:
            text = self.path.read_text(encoding="utf-8")
        except FileNotFoundError:
            text = None
        except OSError as exc:
            raise SigningStateError(f"{self._where()}: {exc.strerror or exc}") from None
        if text is not None:
            self.saved = self._parse(text)
        try:
            self._write(self.saved, durable=False)
        except OSError as exc:
            raise SigningStateError(f"{self._where()}: cannot write: {exc.strerror or exc}") from None
        return self.saved

    def _parse(self, text: str) -> int:
        try:
            data = json.loads(text)
            ts, fp = data["timestamp"], data["key"]
        except (ValueError, TypeError, KeyError):
            raise SigningStateError(f'{self._where()}: not {{"timestamp": N, "key": "..."}}') from None
        if not isinstance(ts, int) or isinstance(ts, bool) or ts < 0:
            raise SigningStateError(f"{self._where()}: timestamp {ts!r} is not a whole number >= 0")
        if fp != self.fingerprint:
            raise SigningStateError(f"{self._where()}: written for another key (fingerprint {fp}, this key "
                                    f"{self.fingerprint}); remove it or name another file")
        return ts

    def update(self, highest: int) -> None:
        """Save ``highest`` if it grew and the last write is at least ``save_period_s`` old."""
        if highest <= self.saved or self._clock() - self._saved_at < self.save_period_s:
            return
        self._try(highest, durable=False)

    def save(self, highest: int) -> None:
        """Save ``highest`` now if it grew (at exit; flushed to disk)."""
        if highest > self.saved:
            self._try(highest, durable=True)

    def _try(self, ts: int, durable: bool) -> None:
        try:
            self._write(ts, durable)
        except OSError as exc:
            self.errors += 1
            self.last_error = f"{self._where()}: cannot write: {exc.strerror or exc}"
            self._saved_at = self._clock()  # try again a period later, not on every packet

    def _write(self, ts: int, durable: bool) -> None:
        line = json.dumps({"timestamp": ts, "key": self.fingerprint}) + "\n"
        folder = self.path.parent
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=folder)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(line)
                if durable:
                    f.flush()
                    os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except OSError:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
        self.saved = ts
        self._saved_at = self._clock()
        self.writes += 1
