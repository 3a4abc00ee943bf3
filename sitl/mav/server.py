"""The SITL process loop: it wires the vehicle, the links, the pacing and the protocol handlers together.

Time is simulation time: the loop advances one autopilot period (``tick_us``) at a time; a telemetry frame is
every ``frame_us`` (1 / telemetry_rate_hz). Each iteration emits what is due (heartbeat, streams, the lockstep
marker, the truth), steps the ``Copter`` and lets the ``Pacer`` (``sitl.mav.pacing``) decide when the next tick
may run, handling input meanwhile. Input goes through signing, then to the handlers of ``commands``,
``param_protocol`` and ``missions`` by message type; a message that breaks a handler is counted, never fatal.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from flightcore.heap import freeze_heap
from flightcore.rotlog import LogCap
from flightcore.wire import SYSTEM_ID, mavlink
from flightcore.wire.endpoint import Endpoint
from flightcore.wire.protocol import STATUSTEXT_LEN
from flightcore.wire.signing import Signer, Verifier
from flightcore.wire.signing_state import TimestampStore
from sitl.mav import params as P
from sitl.mav.commands import CommandHandlers
from sitl.mav.copter import Copter
from sitl.mav.ftp import FtpHandlers
from sitl.mav.links import Link, LinkSet, Security, TLog, out_link
from sitl.mav.missions import MissionHandlers
from sitl.mav.pacing import LOCKSTEP_DEAD_MAN_S, Pacer
from sitl.mav.param_protocol import ParamHandlers
from sitl.mav.streamrates import StreamSchedule, default_intervals
from sitl.mav.streams import (
    HEARTBEAT_US,
    ID_HEARTBEAT,
    ID_SYSTEM_TIME,
    SIM_EPOCH_UNIX_US,
    MessageBuilder,
    Snapshot,
)
from sitl.mav.truthlog import TruthLog, TruthOutputs
from sitl.params import Scenario

UNSIGNED_ACCEPTED = frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_RADIO_STATUS})
"""With a signing key, the only messages accepted unsigned: they change nothing in the vehicle. RADIO_STATUS as
ArduPilot (radios cannot sign); HEARTBEAT from a peer that is already a link. An unsigned peer never becomes a
``--listen`` link (``LinkSet``): it would get signed telemetry to relay to the companion as if it were us."""
SIGNING_STATE_OPTION = "--signing-state"
SIGNING_TEXT_PERIOD_US = 1_000_000
"""At most one STATUSTEXT per second (simulation time) about refused packets."""


@dataclass(frozen=True)
class ServerOptions:
    scenario: Scenario
    seed: int = 0
    lockstep: bool = False
    speedup: float = 1.0
    outs: tuple[Endpoint, ...] = ()
    listens: tuple[Endpoint, ...] = ()
    truth_log: str | None = None
    log_cap: LogCap = field(default_factory=LogCap)
    """The truth log's size cap (``flightcore.rotlog``)."""
    truth_out: Endpoint | None = None
    tlog: str | None = None
    duration_s: float | None = None
    lockstep_timeout_s: float = LOCKSTEP_DEAD_MAN_S
    config: P.FlightConfig = field(default_factory=P.FlightConfig)
    signing_key: bytes | None = None
    """32-byte MAVLink 2 signing key: sign everything sent, accept only signed input (``UNSIGNED_ACCEPTED``)."""
    signing_state: str | None = None
    """With a key: the file keeping the highest accepted signing timestamp across restarts (``signing_state``)."""


@dataclass
class LinkState:
    """What the server keeps per link (``Link.state``)."""

    streams: StreamSchedule
    upload: tuple[int, int, list[tuple]] | None = None
    """Mission upload in progress: (mission_type, count, items so far)."""


class SitlServer:
    """One simulated ArduCopter on its MAVLink links."""

    def __init__(self, opts: ServerOptions, log: Callable[[str], None] | None = None) -> None:
        self.opts = opts
        self.log = log or (lambda _s: None)
        self.copter = Copter(P.ParamState(opts.scenario, opts.config), opts.seed, self._notify,
                             lambda msg: self._broadcast(msg))  # fmt: skip
        self.builder = MessageBuilder(self.copter)
        self.now_us = 0
        self.stop = False
        self.cpu_s = 0.0
        self.bad_messages = 0
        self.bad_telemetry = 0
        """Stream messages not sent because the state did not fit their fields."""
        self.security: Security | None = None
        self.signing_state: TimestampStore | None = None
        if opts.signing_key is not None:
            floor = 0
            if opts.signing_state is not None:
                self.signing_state = TimestampStore(opts.signing_state, opts.signing_key, SIGNING_STATE_OPTION)
                floor = self.signing_state.load()  # SigningStateError: the caller's usage error
            signer = Signer(opts.signing_key)
            self.security = Security(signer, Verifier(signer, UNSIGNED_ACCEPTED, floor))
        self.tlog = TLog(opts.tlog, lambda: SIM_EPOCH_UNIX_US + self.now_us, opts.log_cap) if opts.tlog else None
        self._signing_reported = 0
        self._crash_logged = 0
        """The last flight whose crash is in the truth log."""
        self._signing_text_us = -SIGNING_TEXT_PERIOD_US
        try:
            self.links = LinkSet(list(opts.outs), list(opts.listens), self.tlog, self.security)
        except OSError:
            if self.tlog is not None:
                self.tlog.close()
            raise
        self.links.on_new_link = self._init_link
        for link in self.links.links:
            self._init_link(link)
        self.truth = TruthOutputs(
            TruthLog(opts.truth_log, opts.log_cap) if opts.truth_log else None,
            out_link(opts.truth_out, None, self.security) if opts.truth_out else None,
        )
        self.pacer = Pacer(
            opts.lockstep,
            opts.speedup,
            opts.lockstep_timeout_s,
            self.links.wait,
            self._poll_input,
            self._notify,
            lambda: self.stop,
            repeat=self._repeat_frame,
        )
        mission_handlers = MissionHandlers(self.copter.nav)
        self.missions = mission_handlers.missions
        self.ftp = FtpHandlers()
        self.commands = CommandHandlers(self.copter, self.builder, lambda: self.now_us)
        self._handlers: dict[str, Callable[[Link, Any], None]] = {
            **self.commands.handlers(),
            **ParamHandlers(self.copter, self._notify, self._broadcast, self._param_changed).handlers(),
            **mission_handlers.handlers(),
            **self.ftp.handlers(),
        }

    # ------------------------------------------------------------------ plumbing
    def _init_link(self, link: Link) -> None:
        link.state = LinkState(StreamSchedule(self.copter.tick_us, self._default_intervals(link), self.now_us))

    def _default_intervals(self, link: Link) -> dict[int, int]:
        """The link's SRn_ rates (n: its link number)."""
        return default_intervals(self.copter.params.streams.for_link(link.link_id))

    def _param_changed(self, spec: P.ParamSpec) -> None:
        if P.is_stream_rate(spec):
            for link in self.links.links:
                link.state.streams.set_defaults(self._default_intervals(link), self.now_us)

    def _notify(self, severity: int, text: str) -> None:
        """A STATUSTEXT to every link, queued now (so it precedes the COMMAND_ACK it explains)."""
        self.log(f"STATUSTEXT {text}")
        self._broadcast(mavlink.MAVLink_statustext_message(severity, text.encode()[:STATUSTEXT_LEN], 0, 0))

    def _broadcast(self, msg: Any) -> None:
        for link in self.links.links:
            link.queue(msg)

    def close(self) -> None:
        if self.signing_state is not None and self.security is not None:
            self.signing_state.save(self.security.verifier.highest)
        self.truth.close()
        if self.tlog is not None:
            self.tlog.close()
        self.links.close()

    # ------------------------------------------------------------------ main loop
    def run(self) -> None:
        """Run until ``stop`` is set or ``duration_s`` of simulation time has passed."""
        c = self.copter
        end_us = None if self.opts.duration_s is None else round(self.opts.duration_s * 1e6)
        freeze_heap()  # no 300 ms garbage collection of the start-up's objects mid-flight
        self.pacer.sync(self.now_us)
        cpu0 = time.process_time()
        try:
            self._loop(c, c.tick_us, c.frame_us, end_us)
        finally:
            self.cpu_s += time.process_time() - cpu0

    def summary(self) -> str:
        """One line of run statistics (printed at exit)."""
        c, pacer = self.copter, self.pacer
        why = ", ".join(f"{k} {n}" for k, n in c.rejections.items() if n)
        line = (f"stopped at {self.now_us / 1e6:.2f} s; loop cpu {self.cpu_s:.3f} s; {c.flight} flight(s); "
                f"lockstep answers {pacer.answers}, fallbacks {pacer.fallbacks}; bad datagrams {self.links.rx_errors}, "
                f"bad messages {self.bad_messages}, rejected targets {c.rejected_targets}"
                + (f" ({why})" if why else "") + f"; failsafe LAND {c.failsafe_lands}"
                + f"; limited targets {c.limiter.engagements}")
        if c.crash_reason is not None:
            line += f"; crashed ({c.crash_reason})"
        if self.bad_telemetry:
            line += f"; unsendable telemetry {self.bad_telemetry}"
        if self.links.evicted:
            line += f"; peers evicted {self.links.evicted}"
        if self.commands.lock.refused:
            line += f"; other commanders refused {self.commands.lock.refused}"
        if self.ftp.refused:
            line += f"; FTP requests refused {self.ftp.refused}"
        if self.security is not None:
            line += "; " + self.security.verifier.summary()
        st = self.signing_state
        if st is not None and st.errors:
            line += f"; signing state not saved {st.errors} time(s): {st.last_error}"
        return line

    def _loop(self, c: Copter, tick_us: int, frame_us: int, end_us: int | None) -> None:
        pacer = self.pacer
        while not self.stop:
            now = self.now_us
            frame = now % frame_us == 0
            self._emit(now, frame)
            if end_us is not None and now >= end_us:
                break
            if pacer.waiting_for_answers:
                if frame:
                    pacer.wait_answer(now // 1000, now)
                c.step(now)
                self.now_us = now + tick_us
            else:  # the physics runs while we are early, then we wait for the wall clock
                c.step(now)
                self.now_us = now + tick_us
                pacer.pace(now + tick_us, frame, (now + tick_us) % frame_us == 0)

    def _emit(self, now: int, frame: bool) -> None:
        """Everything due at ``now``: heartbeat, streams, lockstep marker, truth."""
        built: dict[int, Any] = {}
        snap: Snapshot | None = None
        heartbeat = now % HEARTBEAT_US == 0
        marker = frame and self.opts.lockstep
        if heartbeat:
            self._save_signing_state()
        if marker:
            self.pacer.mark_frame(now)
        for link in self.links.links:
            st: LinkState = link.state
            ids = st.streams.due(now)
            if heartbeat:
                ids.insert(0, ID_HEARTBEAT)
            if marker and st.streams.active:
                if ID_SYSTEM_TIME in ids:
                    ids.remove(ID_SYSTEM_TIME)
                ids.append(ID_SYSTEM_TIME)
            if not ids:
                continue
            if snap is None:
                snap = self.builder.snapshot(now)
            for mid in ids:
                if mid in built:
                    msg = built[mid]
                else:
                    msg = built[mid] = self._build(mid, snap)
                if msg is not None:
                    try:
                        link.queue(msg)
                    except (struct.error, ValueError, OverflowError):  # a field out of its range once packed
                        self.bad_telemetry += 1
                        built[mid] = None
            link.flush()
        c = self.copter
        crash_row = c.crash_reason is not None and self._crash_logged < c.flight  # the crashed state, once
        if frame and (c.flying or crash_row) and self.truth.active:
            veh = c.vehicle
            self.truth.record(now, c.flight, veh.state(), veh.truth(), c.armed, c.mode, crash_row)
            self._crash_logged = c.flight if crash_row else self._crash_logged

    def _repeat_frame(self) -> None:
        """The frame being waited at, again (lockstep): HEARTBEAT to every link, SYSTEM_TIME (the frame marker)
        to those with streams, so a client that lost the frame or has just started can find us and answer it."""
        self._save_signing_state()
        snap = self.builder.snapshot(self.now_us)
        hb, marker = self._build(ID_HEARTBEAT, snap), self._build(ID_SYSTEM_TIME, snap)
        for link in self.links.links:
            for msg in (hb, marker if link.state.streams.active else None):
                if msg is not None:
                    link.queue(msg)
            link.flush()

    def _build(self, mid: int, snap: Snapshot) -> Any:
        """A stream message, or None (counted) if the state does not fit its fields (e.g. a vehicle that flew
        off the int32 range of GLOBAL_POSITION_INT, or a NaN): the loop must go on."""
        try:
            return self.builder.build(mid, snap)
        except (struct.error, ValueError, OverflowError) as exc:
            self.bad_telemetry += 1
            if self.bad_telemetry == 1:
                self.log(f"cannot send message {mid}: {type(exc).__name__}: {exc}")
            return None

    # ------------------------------------------------------------------ input
    def _poll_input(self, sockets: list[Any] | None = None, answer_ms: int | None = None) -> bool:
        """Handle the waiting datagrams; with ``answer_ms``, stop after the one that answers that frame."""
        answered = False
        for link, msgs in self.links.receive(sockets):
            for m in msgs:
                if self._handle(link, m):
                    answered = True
            if answered and answer_ms is not None:
                break
        if self.security is not None:
            self._report_signing(self.security.verifier)
            self._save_signing_state()
        self.links.flush()
        return answered

    def _save_signing_state(self) -> None:
        """Save the highest accepted signing timestamp if it grew (at most once per ``SAVE_PERIOD_S`` of wall
        time): after input, and with every HEARTBEAT, so the last command before a quiet spell is saved too."""
        if self.signing_state is not None and self.security is not None:
            self.signing_state.update(self.security.verifier.highest)

    def _report_signing(self, v: Verifier) -> None:
        """A STATUSTEXT about newly refused packets, at most once per ``SIGNING_TEXT_PERIOD_US``."""
        if (
            v.rejected == self._signing_reported
            or v.last_rejected is None
            or self.now_us - self._signing_text_us < SIGNING_TEXT_PERIOD_US
        ):
            return
        self._signing_text_us = self.now_us
        self._signing_reported = v.rejected
        self._notify(mavlink.MAV_SEVERITY_WARNING, f"Signing: {v.rejected} rejected, last {v.last_rejected.value}")

    def _handle(self, link: Link, m: Any) -> bool:
        """Dispatch one message; True if it answers the latest lockstep frame."""
        ts = getattr(m, "target_system", 0)
        if ts not in (0, SYSTEM_ID):
            return False
        fn = self._handlers.get(m.get_type())
        if fn is not None:
            try:
                fn(link, m)
            except Exception as exc:  # noqa: BLE001 - e.g. a NaN where an int goes: a message never stops the vehicle
                self.bad_messages += 1
                self.log(f"ignored {m.get_type()} from {link.name}: {type(exc).__name__}: {exc}")
        return self.pacer.is_answer(m)
