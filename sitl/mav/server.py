"""The SITL process loop: clocks, lockstep, streams, command dispatch, parameters, missions, truth log.

Time is simulation time: the loop advances one autopilot period (``tick_us``) at a time; a telemetry frame is
every ``frame_us`` (1 / telemetry_rate_hz). Pacing:

- real time / ``speedup``: tick k is run when the wall clock reaches start + k * tick / speedup; incoming
  messages are handled as they arrive (a takeoff starts on the next frame boundary).
- ``lockstep``: after each frame the loop waits until a client answers it. The answer is any message whose
  ``time_boot_ms`` equals the frame's SYSTEM_TIME.time_boot_ms (a SET_POSITION_TARGET_LOCAL_NED, normally):
  every frame ends with a SYSTEM_TIME on each link that has a stream enabled. Messages are read only at frame
  boundaries, so what a client sends before its answer applies at that frame: two runs with the same client
  are identical. With no answer for ``lockstep_timeout_s`` of wall time the loop falls back to real-time
  pacing until an answer for the latest frame arrives.
"""

from __future__ import annotations

import math
import os
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from flightcore.wire import SYSTEM_ID, mavlink
from flightcore.wire.endpoint import Endpoint
from flightcore.wire.protocol import FORCE_MAGIC, LOCKSTEP_OFF_TEXT, LOCKSTEP_ON_TEXT, STATUSTEXT_LEN
from flightcore.wire.signing import Signer, Verifier
from sitl.mav import params as P
from sitl.mav.copter import Copter, GuidedTarget
from sitl.mav.links import Link, LinkSet, Security, TLog, out_link
from sitl.mav.streams import (
    DATA_STREAMS,
    DEFAULT_INTERVAL_US,
    ID_AUTOPILOT_VERSION,
    ID_HEARTBEAT,
    ID_HOME_POSITION,
    ID_SYSTEM_TIME,
    REQUESTABLE,
    SIM_EPOCH_UNIX_US,
    STREAMABLE,
    MessageBuilder,
    Snapshot,
    StreamSchedule,
)
from sitl.params import Scenario
from sitl.plant import IPHI, IPSI, ITHETA, IVX, IVY, IVZ, IX, IY, IZ

HEARTBEAT_US = 1_000_000
LOCKSTEP_SPIN_S = 0.001
"""A lockstep wait polls this long before it sleeps (the answer usually comes sooner; waking up is slow)."""
FRAME_SPIN_S = 0.0005
"""Real-time pacing polls the clock for the last this-many seconds before a telemetry frame."""
WAIT_SLICE_S = 0.1
"""Longest single sleep of a lockstep wait, so a signal stops the process promptly."""
MAX_LAG_S = 0.1
"""Real-time pacing that falls further behind than this resynchronises instead of bursting."""
TRUTH_COLUMNS = (
    "flight",
    "t_s",
    "x",
    "y",
    "z",
    "vx",
    "vy",
    "vz",
    "phi",
    "theta",
    "psi",
    "zp",
    "vzp",
    "azp",
    "tension",
    "tgt_x",
    "tgt_y",
    "tgt_z",
    "armed",
    "mode",
)
"""Truth log columns: world frame (x north, y west, z up), SI; t_s is the physics time since takeoff."""
TRUTH_VECT_NAME = b"PLDTRU"
TRUTH_TENSION_NAME = b"PLDTEN"
GLOBAL_FRAMES = frozenset(
    {
        mavlink.MAV_FRAME_GLOBAL,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mavlink.MAV_FRAME_GLOBAL_INT,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
        mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
)
TAKEOFF_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
LOCAL_XY_SCALE = 1e4
"""MISSION_ITEM_INT x/y of local frames are metres * 1e4."""
MSG_ID_MAX = 0xFFFF
"""MESSAGE_INTERVAL.message_id is a uint16: larger ids in the interval commands are refused."""
INT32_MIN, INT32_MAX = -(1 << 31), (1 << 31) - 1
"""MESSAGE_INTERVAL.interval_us and MISSION_ITEM_INT.x/y are int32."""
UNSIGNED_ACCEPTED = frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_RADIO_STATUS})
"""With a signing key, the only messages accepted unsigned: they change nothing in the vehicle. RADIO_STATUS as
ArduPilot (radios cannot sign); HEARTBEAT so that a ``--listen`` peer without the key can still become a link
and watch (signing authenticates, it does not hide the telemetry)."""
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
    truth_out: Endpoint | None = None
    tlog: str | None = None
    duration_s: float | None = None
    lockstep_timeout_s: float = 1.0
    config: P.FlightConfig = field(default_factory=P.FlightConfig)
    signing_key: bytes | None = None
    """32-byte MAVLink 2 signing key: sign everything sent, accept only signed input (``UNSIGNED_ACCEPTED``)."""


class TruthLog:
    """CSV, one whole line per telemetry frame in flight, each with a single write (never truncated)."""

    def __init__(self, path: str) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self.rows = 0
        self._write(",".join(TRUTH_COLUMNS))

    def _write(self, line: str) -> None:
        os.write(self._fd, (line + "\n").encode())

    def record(self, row: list[Any]) -> None:
        self._write(",".join(map(repr, row)))
        self.rows += 1

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


@dataclass
class LinkState:
    streams: StreamSchedule
    upload: tuple[int, int, list[tuple]] | None = None
    """Mission upload in progress: (mission_type, count, items so far)."""


class SitlServer:
    """One simulated ArduCopter on its MAVLink links."""

    def __init__(self, opts: ServerOptions, log: Callable[[str], None] | None = None) -> None:
        self.opts = opts
        self.log = log or (lambda _s: None)
        self.copter = Copter(P.ParamState(opts.scenario, opts.config), opts.seed, self._notify)
        self.builder = MessageBuilder(self.copter)
        self.now_us = 0
        self.stop = False
        self.missions: dict[int, list[tuple]] = {}
        self.answers = 0
        self.cpu_s = 0.0
        self.bad_messages = 0
        self.bad_telemetry = 0
        """Stream messages not sent because the state did not fit their fields."""
        self.fallbacks = 0
        self.locked = False
        self.latest_frame_ms = -1
        self.tlog = TLog(opts.tlog, lambda: SIM_EPOCH_UNIX_US + self.now_us) if opts.tlog else None
        self.security: Security | None = None
        if opts.signing_key is not None:
            signer = Signer(opts.signing_key)
            self.security = Security(signer, Verifier(signer, UNSIGNED_ACCEPTED))
        self._signing_reported = 0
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
        self.truth = TruthLog(opts.truth_log) if opts.truth_log else None
        self.truth_link = out_link(opts.truth_out, None, self.security) if opts.truth_out else None
        self._wall_ref = time.perf_counter()
        self._sim_ref_us = 0
        self._handlers: dict[str, Callable[[Link, Any], None]] = {
            "SET_POSITION_TARGET_LOCAL_NED": self._on_set_position_target,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_COUNT": self._on_mission_count,
            "MISSION_ITEM_INT": self._on_mission_item,
            "MISSION_ITEM": self._on_mission_item,
            "MISSION_REQUEST_INT": self._on_mission_request,
            "MISSION_REQUEST": self._on_mission_request,
            "MISSION_CLEAR_ALL": self._on_mission_clear_all,
            "TIMESYNC": self._on_timesync,
        }

    # ------------------------------------------------------------------ plumbing
    def _init_link(self, link: Link) -> None:
        link.state = LinkState(StreamSchedule(self.copter.tick_us))

    def _notify(self, severity: int, text: str) -> None:
        """A STATUSTEXT to every link, queued now (so it precedes the COMMAND_ACK it explains)."""
        self.log(f"STATUSTEXT {text}")
        msg = mavlink.MAVLink_statustext_message(severity, text.encode()[:STATUSTEXT_LEN], 0, 0)
        for link in self.links.links:
            link.queue(msg)

    def _broadcast(self, msg: Any) -> None:
        for link in self.links.links:
            link.queue(msg)

    def close(self) -> None:
        for res in (self.truth, self.tlog):
            if res is not None:
                res.close()
        self.links.close()
        if self.truth_link is not None:
            self.truth_link.sock.close()

    # ------------------------------------------------------------------ main loop
    def run(self) -> None:
        """Run until ``stop`` is set or ``duration_s`` of simulation time has passed."""
        opts = self.opts
        c = self.copter
        tick_us, frame_us = c.tick_us, c.frame_us
        end_us = None if opts.duration_s is None else round(opts.duration_s * 1e6)
        self._wall_ref, self._sim_ref_us = time.perf_counter(), self.now_us
        cpu0 = time.process_time()
        try:
            self._loop(c, tick_us, frame_us, end_us)
        finally:
            self.cpu_s += time.process_time() - cpu0

    def summary(self) -> str:
        """One line of run statistics (printed at exit)."""
        c = self.copter
        why = ", ".join(f"{k} {n}" for k, n in c.rejections.items() if n)
        line = (f"stopped at {self.now_us / 1e6:.2f} s; loop cpu {self.cpu_s:.3f} s; {c.flight} flight(s); "
                f"lockstep answers {self.answers}, fallbacks {self.fallbacks}; bad datagrams {self.links.rx_errors}, "
                f"bad messages {self.bad_messages}, rejected targets {c.rejected_targets}"
                + (f" ({why})" if why else "") + f"; failsafe LAND {c.failsafe_lands}")
        if self.bad_telemetry:
            line += f"; unsendable telemetry {self.bad_telemetry}"
        if self.links.evicted:
            line += f"; peers evicted {self.links.evicted}"
        if self.security is not None:
            line += "; " + self.security.verifier.summary()
        return line

    def _loop(self, c: Copter, tick_us: int, frame_us: int, end_us: int | None) -> None:
        opts = self.opts
        while not self.stop:
            now = self.now_us
            frame = now % frame_us == 0
            self._emit(now, frame)
            if end_us is not None and now >= end_us:
                break
            if opts.lockstep and self.locked:
                if frame:
                    self._wait_answer(now // 1000)
                c.step(now)
                self.now_us = now + tick_us
            else:  # the physics runs while we are early, then we wait for the wall clock
                c.step(now)
                self.now_us = now + tick_us
                self._pace(now + tick_us, frame, (now + tick_us) % frame_us == 0)

    def _emit(self, now: int, frame: bool) -> None:
        """Everything due at ``now``: heartbeat, streams, lockstep marker, truth."""
        built: dict[int, Any] = {}
        snap: Snapshot | None = None
        heartbeat = now % HEARTBEAT_US == 0
        marker = frame and self.opts.lockstep
        if marker:
            self.latest_frame_ms = now // 1000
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
                    link.queue(msg)
            link.flush()
        if frame and self.copter.flying and (self.truth is not None or self.truth_link is not None):
            self._record_truth(now)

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

    def _record_truth(self, now: int) -> None:
        c = self.copter
        veh = c.vehicle
        s = veh.plant.state
        tr = veh.truth()
        if self.truth is not None:
            tgt = veh.autopilot.held.at(veh.t_s)[0]
            self.truth.record(
                [
                    c.flight,
                    veh.t_s,
                    s[IX],
                    s[IY],
                    s[IZ],
                    s[IVX],
                    s[IVY],
                    s[IVZ],
                    s[IPHI],
                    s[ITHETA],
                    s[IPSI],
                    tr["zp"],
                    tr["vzp"],
                    tr["azp"],
                    tr["tension"],
                    tgt[0],
                    tgt[1],
                    tgt[2],
                    int(c.armed),
                    c.mode,
                ]
            )
        if self.truth_link is not None:
            self.truth_link.queue(
                mavlink.MAVLink_debug_vect_message(TRUTH_VECT_NAME, now, tr["zp"], tr["vzp"], tr["azp"])
            )
            self.truth_link.queue(
                mavlink.MAVLink_named_value_float_message(now // 1000, TRUTH_TENSION_NAME, tr["tension"])
            )
            self.truth_link.flush()

    def _pace(self, next_us: int, frame: bool, next_is_frame: bool) -> None:
        """Sleep until the wall clock reaches simulation time ``next_us``, handling input as it arrives.

        Input is also read on every frame, so a run that cannot keep up still hears its clients. Before a
        telemetry frame the last ``FRAME_SPIN_S`` are spent polling the clock instead of sleeping, so the frame
        goes out on time even when waking up is slow.
        """
        speed = 1.0 if self.opts.lockstep else self.opts.speedup
        target = self._wall_ref + (next_us - self._sim_ref_us) * 1e-6 / speed
        if frame:
            ready = self.links.wait(0.0)
            if ready:
                self._poll_input(ready)
        while not self.stop and not (self.opts.lockstep and self.locked):
            now = time.perf_counter()
            if now >= target:
                if now - target > MAX_LAG_S:
                    self._wall_ref, self._sim_ref_us = now, next_us
                return
            sleep = target - now - (FRAME_SPIN_S if next_is_frame else 0.0)
            if sleep <= 0.0:
                continue
            ready = self.links.wait(sleep)
            if ready:
                self._poll_input(ready)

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
        self.links.flush()
        return answered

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

    def _wait_answer(self, frame_ms: int) -> None:
        start = time.perf_counter()
        deadline = start + self.opts.lockstep_timeout_s
        spin_until = start + LOCKSTEP_SPIN_S
        remaining = self.opts.lockstep_timeout_s
        while not self.stop:
            ready = self.links.wait(0.0 if time.perf_counter() < spin_until else min(remaining, WAIT_SLICE_S))
            if ready and self._poll_input(ready, frame_ms):
                return
            remaining = deadline - time.perf_counter()
            if remaining <= 0.0:
                self.locked = False
                self.fallbacks += 1
                self._wall_ref, self._sim_ref_us = time.perf_counter(), self.now_us
                self._notify(mavlink.MAV_SEVERITY_WARNING, LOCKSTEP_OFF_TEXT)
                return

    # ------------------------------------------------------------------ input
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
        if self.opts.lockstep and getattr(m, "time_boot_ms", None) == self.latest_frame_ms >= 0:
            self.answers += 1
            if not self.locked:
                self.locked = True
                self._notify(mavlink.MAV_SEVERITY_INFO, LOCKSTEP_ON_TEXT)
            return True
        return False

    def _on_set_position_target(self, link: Link, m: Any) -> None:
        self.copter.guided_target(
            GuidedTarget(
                m.coordinate_frame,
                m.type_mask,
                (m.x, m.y, m.z),
                (m.vx, m.vy, m.vz),
                (m.afx, m.afy, m.afz),
                m.yaw,
                m.yaw_rate,
            )
        )

    def _ack(self, link: Link, command: int, result: int, m: Any) -> None:
        link.queue(mavlink.MAVLink_command_ack_message(command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()))

    def _on_command_long(self, link: Link, m: Any) -> None:
        self._command(link, m, m.command, (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7), None)

    def _on_command_int(self, link: Link, m: Any) -> None:
        self._command(link, m, m.command, (m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z), m.frame)

    def _command(self, link: Link, m: Any, cmd: int, p: tuple[float, ...], frame: int | None) -> None:
        c = self.copter
        result = mavlink.MAV_RESULT_UNSUPPORTED
        after: Any = None
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            force = round(p[1]) == FORCE_MAGIC
            if p[0] == 1.0:
                result = c.arm(force)
            elif p[0] == 0.0:
                result = c.disarm(force)
        elif cmd == mavlink.MAV_CMD_DO_SET_MODE:
            if round(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                result = c.set_mode(round(p[1]))
            else:
                result = mavlink.MAV_RESULT_DENIED
        elif cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            if frame is not None and frame not in TAKEOFF_FRAMES:
                result = mavlink.MAV_RESULT_DENIED
            else:
                result = c.request_takeoff(p[6])
        elif cmd == mavlink.MAV_CMD_NAV_LAND:
            result = c.request_land()
        elif cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_message_interval(link, round(p[0]), p[1])
        elif cmd == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = round(p[0])
            if 0 <= mid <= MSG_ID_MAX:
                iv = link.state.streams.interval_us.get(mid, -1) if mid in STREAMABLE else 0
                if mid == ID_HEARTBEAT:
                    iv = HEARTBEAT_US
                after = mavlink.MAVLink_message_interval_message(mid, iv)
                result = mavlink.MAV_RESULT_ACCEPTED
            else:
                result = mavlink.MAV_RESULT_FAILED
        elif cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            mid = round(p[0])
            if mid in REQUESTABLE:
                after = self.builder.build(mid, self.builder.snapshot(self.now_us))
                result = mavlink.MAV_RESULT_ACCEPTED
            else:
                result = mavlink.MAV_RESULT_FAILED
        elif cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            after = self.builder.build(ID_AUTOPILOT_VERSION, self.builder.snapshot(self.now_us))
            result = mavlink.MAV_RESULT_ACCEPTED
        elif cmd == mavlink.MAV_CMD_GET_HOME_POSITION:
            after = self.builder.build(ID_HOME_POSITION, self.builder.snapshot(self.now_us))
            result = mavlink.MAV_RESULT_ACCEPTED
        self._ack(link, cmd, result, m)
        if after is not None:
            link.queue(after)

    def _set_message_interval(self, link: Link, mid: int, interval_us: float) -> int:
        if mid == ID_HEARTBEAT:
            return mavlink.MAV_RESULT_ACCEPTED if interval_us in (0.0, HEARTBEAT_US) else mavlink.MAV_RESULT_DENIED
        if mid not in STREAMABLE or not math.isfinite(interval_us) or interval_us > INT32_MAX:
            return mavlink.MAV_RESULT_FAILED
        iv = DEFAULT_INTERVAL_US.get(mid, -1) if interval_us == 0.0 else round(interval_us)
        link.state.streams.set_interval(mid, iv, self.now_us)
        return mavlink.MAV_RESULT_ACCEPTED

    def _on_set_mode(self, link: Link, m: Any) -> None:
        if m.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = self.copter.set_mode(m.custom_mode)
        else:
            result = mavlink.MAV_RESULT_DENIED
        link.queue(
            mavlink.MAVLink_command_ack_message(
                mavlink.MAVLINK_MSG_ID_SET_MODE, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()
            )
        )

    def _on_request_data_stream(self, link: Link, m: Any) -> None:
        ids = DATA_STREAMS.get(m.req_stream_id)
        if ids is None:
            return
        rate = m.req_message_rate
        iv = round(1e6 / rate) if m.start_stop and rate > 0 else -1
        for mid in ids:
            link.state.streams.set_interval(mid, iv, self.now_us)

    # ------------------------------------------------------------------ parameters
    def _param_value(self, idx: int) -> Any:
        spec = P.PARAMS[idx]
        return mavlink.MAVLink_param_value_message(
            spec.name.encode(), self.copter.params.value(spec), spec.ptype, len(P.PARAMS), idx
        )

    def _on_param_request_list(self, link: Link, m: Any) -> None:
        for i in range(len(P.PARAMS)):
            link.queue(self._param_value(i))

    def _on_param_request_read(self, link: Link, m: Any) -> None:
        idx = m.param_index if m.param_index >= 0 else P.BY_NAME.get(P.decode_id(m.param_id), -1)
        if 0 <= idx < len(P.PARAMS):
            link.queue(self._param_value(idx))

    def _on_param_set(self, link: Link, m: Any) -> None:
        name = P.decode_id(m.param_id)
        idx = P.BY_NAME.get(name)
        if idx is None:
            self._notify(mavlink.MAV_SEVERITY_WARNING, f"Unknown parameter {name}")
            return
        spec = P.PARAMS[idx]
        value = float(m.param_value)
        problem = P.check(spec, value)
        c = self.copter
        if problem is None:
            new = c.params.with_value(spec, value)
            problem = P.inconsistency(new)
        if problem is None:
            try:
                if new.scenario.plant != c.params.scenario.plant:
                    c.vehicle.replace_plant(new.scenario.plant)
                c.params = new
            except ValueError as exc:
                problem = f"{name}: {exc}"
        if problem is not None:
            self._notify(mavlink.MAV_SEVERITY_WARNING, problem)
        elif spec.when == P.AT_ARM and c.armed:
            self._notify(mavlink.MAV_SEVERITY_INFO, f"{name} applies at next arming")
        self._broadcast(self._param_value(idx))

    # ------------------------------------------------------------------ missions
    def _on_mission_request_list(self, link: Link, m: Any) -> None:
        mt = getattr(m, "mission_type", 0)
        link.queue(
            mavlink.MAVLink_mission_count_message(
                m.get_srcSystem(), m.get_srcComponent(), len(self.missions.get(mt, ())), mt
            )
        )

    def _mission_ack(self, link: Link, m: Any, result: int, mt: int) -> None:
        link.queue(mavlink.MAVLink_mission_ack_message(m.get_srcSystem(), m.get_srcComponent(), result, mt))

    def _on_mission_count(self, link: Link, m: Any) -> None:
        mt = getattr(m, "mission_type", 0)
        if m.count == 0:
            self.missions[mt] = []
            link.state.upload = None
            self._mission_ack(link, m, mavlink.MAV_MISSION_ACCEPTED, mt)
            return
        link.state.upload = (mt, m.count, [])
        link.queue(mavlink.MAVLink_mission_request_int_message(m.get_srcSystem(), m.get_srcComponent(), 0, mt))

    def _on_mission_item(self, link: Link, m: Any) -> None:
        up = link.state.upload
        mt = getattr(m, "mission_type", 0)
        if up is None or up[0] != mt:
            return
        _, count, items = up
        if m.seq != len(items):
            link.queue(
                mavlink.MAVLink_mission_request_int_message(m.get_srcSystem(), m.get_srcComponent(), len(items), mt)
            )
            return
        x, y = m.x, m.y
        if m.get_type() == "MISSION_ITEM":
            scale = 1e7 if m.frame in GLOBAL_FRAMES else LOCAL_XY_SCALE
            fx, fy = x * scale, y * scale
            bad = next((r for v, r in ((fx, mavlink.MAV_MISSION_INVALID_PARAM5_X),
                                       (fy, mavlink.MAV_MISSION_INVALID_PARAM6_Y))
                        if not (math.isfinite(v) and INT32_MIN <= v <= INT32_MAX)), None)  # fmt: skip
            if bad is not None:  # it could not be stored as a MISSION_ITEM_INT
                link.state.upload = None
                self._mission_ack(link, m, bad, mt)
                return
            x, y = round(fx), round(fy)
        items.append((m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2, m.param3, m.param4, x, y, m.z))
        if len(items) < count:
            link.queue(
                mavlink.MAVLink_mission_request_int_message(m.get_srcSystem(), m.get_srcComponent(), len(items), mt)
            )
            return
        self.missions[mt] = items
        link.state.upload = None
        self._mission_ack(link, m, mavlink.MAV_MISSION_ACCEPTED, mt)

    def _on_mission_request(self, link: Link, m: Any) -> None:
        mt = getattr(m, "mission_type", 0)
        items = self.missions.get(mt, [])
        if not 0 <= m.seq < len(items):
            self._mission_ack(link, m, mavlink.MAV_MISSION_INVALID_SEQUENCE, mt)
            return
        frame, cmd, cur, auto, p1, p2, p3, p4, x, y, z = items[m.seq]
        src, comp = m.get_srcSystem(), m.get_srcComponent()
        if m.get_type() == "MISSION_REQUEST":
            scale = 1e7 if frame in GLOBAL_FRAMES else LOCAL_XY_SCALE
            link.queue(
                mavlink.MAVLink_mission_item_message(
                    src, comp, m.seq, frame, cmd, cur, auto, p1, p2, p3, p4, x / scale, y / scale, z, mt
                )
            )
        else:
            link.queue(
                mavlink.MAVLink_mission_item_int_message(
                    src, comp, m.seq, frame, cmd, cur, auto, p1, p2, p3, p4, x, y, z, mt
                )
            )

    def _on_mission_clear_all(self, link: Link, m: Any) -> None:
        mt = getattr(m, "mission_type", 0)
        self.missions[mt] = []
        self._mission_ack(link, m, mavlink.MAV_MISSION_ACCEPTED, mt)

    def _on_timesync(self, link: Link, m: Any) -> None:
        if m.tc1 == 0:  # a request: answer as ArduPilot, tc1 = our time (ns), ts1 echoed
            link.queue(mavlink.MAVLink_timesync_message(self.now_us * 1000, m.ts1))
