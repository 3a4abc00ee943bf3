"""The companion's JSONL log: typed records, one whole line per ``os.write``.

Each record type is a frozen dataclass whose ``as_dict`` gives the exact JSON object written (key order
included): ``mission/fly.py`` and ``bench/`` read these files, so the keys and values are a contract. Floats of
the ``event`` and ``frame`` records are rounded to ``LOG_DIGITS`` here, not by the callers.

A log that ends without an ``end`` record belongs to a companion that was killed: ``JsonlLog`` continues it
(after cutting any partial last line) and ``previous`` describes it. So does a log whose last run wrote a
``grounded`` record (it refused to fly again after an interrupted flight): the fact outlives that run, until a
run started with ``--resume`` flies. Any other existing log is replaced (with its rotated files).

The log is size-capped (``flightcore.rotlog``, ``--log-max-mb`` / ``--log-keep``): a full ``NAME`` becomes
``NAME.1`` and the new ``NAME`` begins with a ``rotated`` record and copies of the run's latest ``start``,
``flight``, ``grounded`` and ``frame`` records, so that the current file alone tells a restarted companion what
``PreviousRun`` needs, and ``log_lines`` gives readers the whole log, oldest first, without those copies.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from flightcore.rotlog import LogCap, RotatingLog, log_files, recover

LOG_DIGITS = 6
FRAME_PREFIX = b'{"type": "frame"'
"""How every frame line starts (``type`` is the first key): the scan skips decoding them."""
ROTATED_PREFIX = b'{"type": "rotated"'
COPIED_TYPES = ("start", "flight", "grounded", "frame")
"""The run's records a rotated file begins with (the latest of each, in this order): what ``scan_log`` reads."""


def rounded(v: float) -> float:
    """A logged float: ``LOG_DIGITS`` decimals (non-finite values as they are)."""
    return round(v, LOG_DIGITS) if math.isfinite(v) else v


@dataclass(frozen=True)
class LogRecord:
    """A log line: ``{"type": TYPE, <fields in declaration order>}``."""

    TYPE: ClassVar[str] = ""

    def as_dict(self) -> dict[str, Any]:
        return {"type": self.TYPE, **self.__dict__}


@dataclass(frozen=True)
class StartRecord(LogRecord):
    """What this run flies: the plan, the model and failsafe parameters, the interrupted run it continues."""

    TYPE: ClassVar[str] = "start"
    mission: str
    source: str
    attenuation: str
    estimator: str
    vehicle: str
    tuning: str | None
    sensors: str
    endpoint: str
    rate_hz: float
    land_time_s: float
    handover_s: float
    takeoff_alt_m: float
    climb_speed_m_s: float
    model: dict[str, Any]
    failsafe: dict[str, Any]
    stages: Sequence[str]
    continues: dict[str, Any] | None


@dataclass(frozen=True)
class EventRecord(LogRecord):
    """Something the companion did or noticed, at frame ``ms`` (mission time ``t``)."""

    TYPE: ClassVar[str] = "event"
    ms: int | None
    t: float
    level: str
    text: str

    def as_dict(self) -> dict[str, Any]:
        return {"type": self.TYPE, "ms": self.ms, "t": rounded(self.t), "level": self.level, "text": self.text}


@dataclass(frozen=True)
class ErrorRecord(LogRecord):
    """An internal error's traceback (an ``event`` without mission time)."""

    TYPE: ClassVar[str] = "event"
    ms: int | None
    level: str
    text: str


@dataclass(frozen=True)
class AutopilotRecord(LogRecord):
    """One STATUSTEXT of the autopilot."""

    TYPE: ClassVar[str] = "autopilot"
    ms: int | None
    severity: int
    text: str


@dataclass(frozen=True)
class FlightRecord(LogRecord):
    """Mission time zero and the take-off frames (autopilot boot ms); ``adopted`` only after a take-over."""

    TYPE: ClassVar[str] = "flight"
    mission_t0_ms: int
    takeoff_ms: int
    takeoff_cmd_ms: int | None
    first_frame_ms: int
    thrust_max_n: float
    lockstep: bool
    wall_s: float
    adopted: str | None = None

    def as_dict(self) -> dict[str, Any]:
        d = super().as_dict()
        if self.adopted is None:
            del d["adopted"]
        return d


@dataclass(frozen=True)
class GroundedRecord(LogRecord):
    """The vehicle is on the ground after an interrupted flight: no mission is flown again without ``--resume``."""

    TYPE: ClassVar[str] = "grounded"
    ms: int | None
    reason: str


@dataclass(frozen=True)
class RotatedRecord(LogRecord):
    """The first line of a file started by a rotation: the ``copied`` records after it repeat the run's latest
    ``COPIED_TYPES`` records (the older file holds the originals), under the cap ``max_mb`` x ``keep``."""

    TYPE: ClassVar[str] = "rotated"
    copied: int
    max_mb: float
    keep: int


@dataclass(frozen=True)
class FrameRecord(LogRecord):
    """One frame flown: the measured height, the estimate, the law's correction and what was sent."""

    TYPE: ClassVar[str] = "frame"
    ms: int
    t: float
    phase: str
    stage: str
    law: str
    z: float
    zp_hat: float
    vzp_hat: float
    gust_hat: float
    nis: float
    d_est: float
    corr: float
    weight: float
    """The supervisor's weight of the correction (1 all of it, 0 none: the mission reference)."""
    sent: str
    tgt: Sequence[float] | None
    """Position, velocity and acceleration of the pipeline's target (world frame), or None."""
    health: float = 1.0
    """The supervisor's health figure of the frame (its lowest input health; the weight follows it)."""
    cause: str = ""
    """The supervisor's input with the lowest health ('' when all are whole)."""
    ff: float = 1.0
    """Share of the correction's velocity and acceleration sent beside the weighted position correction."""

    def as_dict(self) -> dict[str, Any]:
        r = rounded
        return {
            "type": self.TYPE, "ms": self.ms, "t": r(self.t), "phase": self.phase, "stage": self.stage,
            "law": self.law, "z": r(self.z), "zp_hat": r(self.zp_hat), "vzp_hat": r(self.vzp_hat),
            "gust_hat": r(self.gust_hat), "nis": r(self.nis), "d_est": r(self.d_est), "corr": r(self.corr),
            "weight": r(self.weight), "health": r(self.health), "cause": self.cause, "ff": r(self.ff),
            "sent": self.sent, "tgt": None if self.tgt is None else [r(v) for v in self.tgt],
        }  # fmt: skip


@dataclass(frozen=True)
class EndRecord(LogRecord):
    """How the run ended, with the link and failsafe counters and the latency summary."""

    TYPE: ClassVar[str] = "end"
    exit_code: int | None
    phase: str
    frames: int
    frames_skipped: int
    """Real-time frames read in a batch behind a newer one and not acted on (the companion was behind)."""
    targets_sent: int
    non_finite_targets: int
    bad_datagrams: int
    rx_datagrams: int
    rx_messages: int
    foreign_messages: int
    spoofed_messages: int
    non_finite_samples: int
    latency_us: dict[str, float]
    diverged: str | None
    last_frame_ms: int | None
    wall_s: float
    cpu_s: float


@dataclass(frozen=True)
class PreviousRun:
    """What an interrupted log (no ``end`` record: the companion was killed) says about its flight."""

    records: int
    source: str | None
    """The mission file of its last ``start`` record."""
    mission_t0_ms: int | None
    """Mission time zero (autopilot boot ms) of its last ``flight`` record after that start."""
    last_frame_ms: int | None
    """The latest frame it logged (autopilot boot ms)."""
    grounded: bool = False
    """Its last run refused to fly again (a ``grounded`` record): so does the next, without ``--resume``."""

    @property
    def flew(self) -> bool:
        """It was interrupted in the air (a mission clock or a flown frame), or it was grounded itself."""
        return self.mission_t0_ms is not None or self.last_frame_ms is not None or self.grounded

    def mission_clock(self, source: str, frame_ms: int) -> int | None:
        """Its mission time zero, if it flew ``source`` and ``frame_ms`` is later than its last frame (else the
        autopilot has rebooted since, or it is another mission: None)."""
        if self.mission_t0_ms is None or self.source != source:
            return None
        if self.last_frame_ms is None or frame_ms < self.last_frame_ms or frame_ms < self.mission_t0_ms:
            return None  # another autopilot boot
        return self.mission_t0_ms


def scan_log(data: bytes) -> tuple[int, PreviousRun | None]:
    """The length of the whole-line prefix of a log, and its ``PreviousRun`` if it was interrupted.

    Only the start, flight and end records and the last frame are decoded (a long flight logs ~45 kB/s)."""
    whole = data.rfind(b"\n") + 1
    records = 0
    last_type: str | None = None
    source: str | None = None
    t0: int | None = None
    grounded = False
    last_frame = b""
    for line in data[:whole].splitlines():
        if line.startswith(FRAME_PREFIX):
            records += 1
            last_type, last_frame = "frame", line
            continue
        try:
            rec = json.loads(line)
        except ValueError:
            continue  # never written by JsonlLog: skip it
        if not isinstance(rec, dict):
            continue
        records += 1
        last_type = rec.get("type")
        if last_type == "start":
            source, t0, grounded = rec.get("source"), None, False
        elif last_type == "grounded":
            grounded = True
        elif last_type == "flight" and isinstance(rec.get("mission_t0_ms"), int):
            t0 = rec["mission_t0_ms"]
    if records == 0 or (last_type == "end" and not grounded):
        return whole, None
    last_ms = None
    if last_frame:
        try:
            ms = json.loads(last_frame).get("ms")
            last_ms = ms if isinstance(ms, int) else None
        except ValueError:
            last_ms = None
    return whole, PreviousRun(records, source, t0, last_ms, grounded)


class JsonlLog:
    """The companion log: one JSON object per line, each written with a single ``write`` of the whole line
    (unbuffered: a kill at any moment leaves whole lines only), rotated under ``cap``."""

    def __init__(self, path: str | None, cap: LogCap | None = None) -> None:
        self._file: RotatingLog | None = None
        self.previous: PreviousRun | None = None
        self.cap = cap or LogCap()
        self._run: dict[str, bytes] = {}
        """The latest line of each ``COPIED_TYPES`` record since the latest start (what a rotation copies)."""
        if not path:
            return
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        recover(p)
        whole, prev = scan_log(p.read_bytes()) if p.is_file() else (0, None)
        self.previous = prev
        self._file = RotatingLog(p, self.cap, self._header, None if prev is None else whole)

    @property
    def rotations(self) -> int:
        return 0 if self._file is None else self._file.rotations

    def _header(self) -> bytes:
        """A rotated file's first lines: the ``rotated`` record, then the run's records ``scan_log`` needs."""
        copies = [self._run[k] for k in COPIED_TYPES if k in self._run]
        mark = RotatedRecord(len(copies), self.cap.max_mb, self.cap.keep)
        return (json.dumps(mark.as_dict()) + "\n").encode() + b"".join(copies)

    def write(self, rec: LogRecord | Mapping[str, Any]) -> None:
        """Append one record (a typed record, or a plain mapping with a ``type`` key first)."""
        if self._file is None:
            return
        obj = rec.as_dict() if isinstance(rec, LogRecord) else rec
        line = (json.dumps(obj) + "\n").encode()
        self._file.write(line)
        kind = obj.get("type")
        if kind == "start":
            self._run = {}
        if kind in COPIED_TYPES:
            self._run[kind] = line

    def close(self) -> None:
        if self._file is not None:
            self._file.close()  # later writes are dropped


def log_lines(path: str | Path) -> Iterator[bytes]:
    """Every whole line of the log at ``path`` and its rotated files, oldest first, without the records a
    rotation copied (kept in the oldest file there is: their originals are gone with the files before it)."""
    for i, f in enumerate(log_files(path)):
        skip = 0
        with open(f, "rb") as fh:
            for n, line in enumerate(fh):
                if not line.endswith(b"\n"):
                    break  # a line cut by a kill (only ever the last of the current file)
                if n == 0 and i > 0 and line.startswith(ROTATED_PREFIX):
                    copied = json.loads(line).get("copied")
                    skip = 1 + (copied if isinstance(copied, int) else 0)
                if skip > 0:
                    skip -= 1
                    continue
                yield line
