"""The companion's MAVLink edge: one UDP endpoint (pymavlink notation) and the message <-> type translation.

``MavlinkLink`` owns the socket: it parses each datagram on its own (a datagram never continues in the next),
counts and drops what does not parse, and remembers where each system/component last sent from, so replies go
to the autopilot and not to whoever else writes to our port. With a signing key it signs everything it sends and
drops (and counts) every message that is not signed with that key, replayed ones included (only RADIO_STATUS is
accepted unsigned, as ArduPilot does: a HEARTBEAT chooses the autopilot's address, so it must be signed); each
message it returns carries the signature's link id (``rx_link_id``, None unsigned), and with a ``TimestampStore``
the highest accepted timestamp is saved (at most once per second, and at ``close``) so that telemetry captured
before a restart is refused after it. The functions below it are pure: MAVLink messages
(NED, body FRD, ms/µs of boot time) in, ``flightcore.records`` types (z-up world, body FLU, seconds) out, and back.
Every frame conversion goes through ``flightcore.frames``.
"""

from __future__ import annotations

import contextlib
import math
import os
import select
import socket
import time
from collections.abc import Callable, Mapping
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # pymavlink speaks MAVLink 2 only if set before its import

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from flightcore.frames import body_frd_to_flu, euler_ned_to_world, euler_world_to_ned, ned_to_world, world_to_ned  # noqa: E402
from flightcore.records import Target, Telemetry  # noqa: E402
from flightcore.units import MS_PER_S, US_PER_S  # noqa: E402
from flightcore.wire.endpoint import Endpoint  # noqa: E402
from flightcore.wire.fastparse import DatagramDecoder, new_parser, reset_parser  # noqa: E402
from flightcore.wire.protocol import LOCKSTEP_NAME, MASK_POS_VEL_ACC_YAW, MASK_POS_YAW, STATUSTEXT_LEN  # noqa: E402
from flightcore.wire.signing import ACCEPTED, Signer, Verifier, signature_link_id  # noqa: E402
from flightcore.wire.signing_state import TimestampStore  # noqa: E402

RECV_BYTES = 65535
SOCKET_BUFFER_BYTES = 1 << 20
MAX_DATAGRAMS_PER_POLL = 512
UNSIGNED_ACCEPTED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS})
"""With a signing key, the only message accepted unsigned (a radio cannot sign; it commands nothing)."""
SIGNING_LINK_ID = 0
"""Our signature's link id (one link)."""

TELEMETRY_TYPES = ("ATTITUDE", "LOCAL_POSITION_NED", "HIGHRES_IMU", "ATTITUDE_TARGET")
"""The four streams a ``Telemetry`` frame is built from."""
STATE_TYPES = frozenset({*TELEMETRY_TYPES, "EXTENDED_SYS_STATE"})
"""The messages whose latest sample the daemon keeps."""
USED_FIELDS = {
    "ATTITUDE": ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"),
    "LOCAL_POSITION_NED": ("x", "y", "z", "vx", "vy", "vz"),
    "HIGHRES_IMU": ("xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro"),
    "ATTITUDE_TARGET": ("thrust",),
}
"""The telemetry fields the pipeline reads: a sample with any of them not finite is dropped (counted)."""


def sample_is_finite(msg: Any) -> bool:
    """Whether every field the pipeline reads from this message is finite."""
    return all(math.isfinite(getattr(msg, f)) for f in USED_FIELDS.get(msg.get_type(), ()))







class MavlinkLink:
    """One UDP endpoint. ``udpin`` binds HOST:PORT and answers whoever the caller says is the peer;
    ``udpout`` sends to HOST:PORT from an ephemeral port (where the replies come back).

    Every message returned by ``poll`` carries ``rx_s`` (perf_counter at its datagram's arrival) and
    ``rx_addr``. ``signing_key`` (32 bytes): sign what we send, return only what is signed with it.
    ``signing_state``: keeps the highest accepted timestamp across restarts (its ``load`` gives the floor).
    A ``udpout`` host is resolved here once (``EndpointError`` naming it if it does not resolve).
    """

    def __init__(self, endpoint: Endpoint, system_id: int, component_id: int, signing_key: bytes | None = None,
                 signing_state: TimestampStore | None = None) -> None:
        self.endpoint = endpoint
        peer = endpoint.resolve("ENDPOINT") if endpoint.kind == "udpout" else None
        self.signing_state = signing_state if signing_key is not None else None
        floor = self.signing_state.load() if self.signing_state is not None else 0  # SigningStateError
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for opt in (socket.SO_RCVBUF, socket.SO_SNDBUF):
            with contextlib.suppress(OSError):
                self.sock.setsockopt(socket.SOL_SOCKET, opt, SOCKET_BUFFER_BYTES)
        try:
            if endpoint.kind == "udpin":
                self.sock.bind((endpoint.host, endpoint.port))
            else:
                self.sock.bind(("", 0))
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)
        self.peer: tuple[str, int] | None = peer
        self.enc = mavlink.MAVLink(None, system_id, component_id)
        self.parser = new_parser()
        self.decoder = DatagramDecoder(self.parser)
        self.spin_s = 0.0
        """``poll`` first polls the socket this long before it sleeps (lockstep: waking from a sleep is slow)."""
        self.addr_of: dict[tuple[int, int], tuple[str, int]] = {}
        """Where each (system, component) last sent from."""
        self.rx_datagrams = 0
        self.rx_messages = 0
        self.bad_datagrams = 0
        self.tx_messages = 0
        self.tx_errors = 0
        self.signer = Signer(signing_key) if signing_key is not None else None
        self.verifier = Verifier(self.signer, UNSIGNED_ACCEPTED, floor) if self.signer is not None else None
        """With a key: every verdict counted (``verifier.rejected``: messages dropped as unsigned/forged/replayed)."""
        self.last_send_s = 0.0
        """perf_counter just before the latest sendto (the moment a setpoint leaves us)."""

    @property
    def local_port(self) -> int:
        return int(self.sock.getsockname()[1])

    def close(self) -> None:
        if self.signing_state is not None and self.verifier is not None:
            self.signing_state.save(self.verifier.highest)
        self.sock.close()

    def poll(self, timeout_s: float) -> list[Any]:
        """Every message waiting now, waiting up to ``timeout_s`` for the first datagram."""
        out = self._poll(timeout_s)
        if self.signing_state is not None and self.verifier is not None:
            self.signing_state.update(self.verifier.highest)
        return out

    def _poll(self, timeout_s: float) -> list[Any]:
        out: list[Any] = []
        if self.spin_s > 0.0 and timeout_s > 0.0:
            spin = min(self.spin_s, timeout_s)
            spin_until = time.perf_counter() + spin
            while not self._drain(out):
                if time.perf_counter() >= spin_until:
                    break
                os.sched_yield()  # let whatever else wants this core run
            else:
                return out
            timeout_s -= spin
        try:
            r, _, _ = select.select([self.sock], [], [], max(0.0, timeout_s))
        except InterruptedError:
            return out
        if r:
            self._drain(out)
        return out

    def _drain(self, out: list[Any]) -> bool:
        """Read the waiting datagrams (at most ``MAX_DATAGRAMS_PER_POLL``) into ``out``; whether there was any."""
        got = False
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, addr = self.sock.recvfrom(RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable reported on a udpout socket
                continue
            got = True
            self._parse(data, addr, time.perf_counter(), out)
        return got

    def _parse(self, data: bytes, addr: tuple[str, int], rx_s: float, out: list[Any]) -> None:
        self.rx_datagrams += 1
        p = self.parser
        try:
            msgs = self.decoder.decode(data)
        except Exception:  # noqa: BLE001 - a garbage datagram must never stop the companion
            self.bad_datagrams += 1
            reset_parser(p)
            return
        bad = p.buf_len() > 0
        if bad:
            reset_parser(p)
        for m in msgs:
            if isinstance(m, mavlink.MAVLink_bad_data | mavlink.MAVLink_unknown):
                bad = True
                continue
            buf = m.get_msgbuf()
            if self.verifier is not None and self.verifier.check(buf, m.get_msgId()) not in ACCEPTED:
                continue
            m.rx_s = rx_s
            m.rx_addr = addr
            m.rx_link_id = None if self.verifier is None else signature_link_id(buf)
            if self.verifier is None or m.rx_link_id is not None:  # an unsigned message places nobody
                self.addr_of[(m.get_srcSystem(), m.get_srcComponent())] = addr
            out.append(m)
            self.rx_messages += 1
        self.bad_datagrams += bad

    def send(self, msg: Any) -> bool:
        """Pack and send one message to the peer; False if there is none yet or the send failed."""
        if self.peer is None:
            return False
        if self.signer is not None:
            self.signer.prepare(self.enc, SIGNING_LINK_ID)
        buf = msg.pack(self.enc)
        self.enc.seq = (self.enc.seq + 1) & 0xFF
        self.last_send_s = time.perf_counter()
        try:
            self.sock.sendto(buf, self.peer)
        except OSError:
            self.tx_errors += 1
            return False
        self.tx_messages += 1
        return True


# ---------------------------------------------------------------- pure translation
def newest_frame_only(msgs: list[Any], ours: Callable[[Any], bool]) -> tuple[list[Any], int]:
    """The batch without the autopilot's SYSTEM_TIME frames but its last (``ours``: from the autopilot), and how
    many were dropped. In real time a companion that fell behind (starved, or stopped) reads several frames at
    once: working through each would cost a pipeline step apiece and send targets for moments already gone, so
    it acts on the newest one only, with every sample the batch carried (they are all dispatched, in order).
    The newest gets ``behind_s``, how much older the oldest frame of the batch is (s): the supervisor counts its
    delay as that one's, so a stall reads as the same delay as when every frame was worked through."""
    frames = [i for i, m in enumerate(msgs) if m.get_type() == "SYSTEM_TIME" and ours(m)]
    if len(frames) < 2:
        return msgs, 0
    newest = msgs[frames[-1]]
    newest.behind_s = (newest.time_boot_ms - msgs[frames[0]].time_boot_ms) / MS_PER_S
    stale = set(frames[:-1])
    return [m for i, m in enumerate(msgs) if i not in stale], len(stale)


def ms_to_s(ms: int) -> float:
    return ms / MS_PER_S


def telemetry_from(frame_ms: int, latest: Mapping[str, Any], thrust_max_n: float) -> Telemetry:
    """A ``Telemetry`` frame from the latest ATTITUDE, LOCAL_POSITION_NED, HIGHRES_IMU and ATTITUDE_TARGET.

    Each quantity keeps its own sample time (time_boot_ms / time_usec); a stream not heard yet has -inf.
    """
    kw: dict[str, Any] = {"t_s": ms_to_s(frame_ms)}
    lp = latest.get("LOCAL_POSITION_NED")
    if lp is not None:
        t = ms_to_s(lp.time_boot_ms)
        kw.update(pos_m=ned_to_world(lp.x, lp.y, lp.z), pos_t_s=t, vel_m_s=ned_to_world(lp.vx, lp.vy, lp.vz), vel_t_s=t)
    att = latest.get("ATTITUDE")
    if att is not None:
        t = ms_to_s(att.time_boot_ms)
        kw.update(
            att_rad=euler_ned_to_world(att.roll, att.pitch, att.yaw),
            att_t_s=t,
            rates_rad_s=body_frd_to_flu(att.rollspeed, att.pitchspeed, att.yawspeed),
            rates_t_s=t,
        )
    imu = latest.get("HIGHRES_IMU")
    if imu is not None:
        t = imu.time_usec / US_PER_S
        kw.update(
            accel_m_s2=body_frd_to_flu(imu.xacc, imu.yacc, imu.zacc),
            accel_t_s=t,
            gyro_rad_s=body_frd_to_flu(imu.xgyro, imu.ygyro, imu.zgyro),
            gyro_t_s=t,
        )
    at = latest.get("ATTITUDE_TARGET")
    if at is not None:
        kw.update(thrust_n=at.thrust * thrust_max_n, thrust_t_s=ms_to_s(at.time_boot_ms))
    return Telemetry(**kw)


def position_target(frame_ms: int, target: Target, system: int, component: int) -> Any:
    """SET_POSITION_TARGET_LOCAL_NED (LOCAL_NED, position + velocity + acceleration + yaw + yaw rate)."""
    x, y, z = world_to_ned(*target.pos_m)
    vx, vy, vz = world_to_ned(*target.vel_m_s)
    ax, ay, az = world_to_ned(*target.acc_m_s2)
    yaw = euler_world_to_ned(0.0, 0.0, target.yaw_rad)[2]
    yaw_rate = world_to_ned(0.0, 0.0, target.yaw_rate_rad_s)[2]
    return mavlink.MAVLink_set_position_target_local_ned_message(
        frame_ms, system, component, mavlink.MAV_FRAME_LOCAL_NED, MASK_POS_VEL_ACC_YAW,
        x, y, z, vx, vy, vz, ax, ay, az, yaw, yaw_rate,
    )  # fmt: skip


def hold_target(frame_ms: int, pos_m: tuple[float, float, float], yaw_rad: float, system: int, component: int) -> Any:
    """SET_POSITION_TARGET_LOCAL_NED holding a world position and heading (velocity/acceleration ignored)."""
    x, y, z = world_to_ned(*pos_m)
    yaw = euler_world_to_ned(0.0, 0.0, yaw_rad)[2]
    return mavlink.MAVLink_set_position_target_local_ned_message(
        frame_ms, system, component, mavlink.MAV_FRAME_LOCAL_NED, MASK_POS_YAW,
        x, y, z, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw, 0.0,
    )  # fmt: skip


def lockstep_answer(frame_ms: int) -> Any:
    """Releases a lockstep frame without commanding anything."""
    return mavlink.MAVLink_named_value_float_message(frame_ms, LOCKSTEP_NAME, 0.0)


def heartbeat() -> Any:
    """The companion's own HEARTBEAT: an onboard controller, not an autopilot."""
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
    )


def statustext(severity: int, text: str) -> Any:
    return mavlink.MAVLink_statustext_message(severity, text.encode()[:STATUSTEXT_LEN], 0, 0)


def command_long(system: int, component: int, command: int, *params: float) -> Any:
    p = [float(v) for v in params] + [0.0] * (7 - len(params))
    return mavlink.MAVLink_command_long_message(system, component, command, 0, *p)


def param_request_read(system: int, component: int, name: str) -> Any:
    return mavlink.MAVLink_param_request_read_message(system, component, name.encode(), -1)


def param_set(system: int, component: int, name: str, value: float) -> Any:
    return mavlink.MAVLink_param_set_message(system, component, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)


def param_name(msg: Any) -> str:
    """PARAM_VALUE.param_id as text (pymavlink may hand it over as bytes or str)."""
    pid = msg.param_id
    if isinstance(pid, bytes):
        pid = pid.decode(errors="replace")
    return pid.rstrip("\x00")


def text_of(msg: Any) -> str:
    """STATUSTEXT.text as str."""
    t = msg.text
    if isinstance(t, bytes):
        t = t.decode(errors="replace")
    return t.rstrip("\x00")


def message_interval_us(rate_hz: float) -> float:
    """MAV_CMD_SET_MESSAGE_INTERVAL param2 for a rate (-1 disables)."""
    return -1.0 if rate_hz <= 0 or not math.isfinite(rate_hz) else US_PER_S / rate_hz
