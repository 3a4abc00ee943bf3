"""A small pymavlink peer on one UDP socket, for tests, the benchmark and scripts.

It binds a local port (what pymavlink calls ``udpin``): point the SITL's ``--out udpout:127.0.0.1:PORT``
at it.
Replies go to the address the vehicle last sent from. Not a ground station: it keeps the latest message of
each type and hands everything else to the caller.
"""

from __future__ import annotations

import math
import os
import select
import socket
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from flightcore.wire import mavlink
from flightcore.wire.fastparse import DatagramDecoder, new_parser
from flightcore.wire.protocol import (  # noqa: F401 - the masks are this client's API
    GCS_COMPONENT_ID,
    GCS_SYSTEM_ID,
    LOCKSTEP_NAME,
    LOCKSTEP_ON_TEXT,
    MASK_ACC,
    MASK_POS,
    MASK_POS_VEL,
    MASK_POS_VEL_ACC,
    MASK_VEL,
)

TARGET_SYSTEM = 1
TARGET_COMPONENT = 1
RECV_BYTES = 65535
MAX_DATAGRAMS_PER_POLL = 64
LAND_TIMEOUT_S = 120.0
"""``fly_lockstep`` gives up if the vehicle has not disarmed this long (simulation time) after its LAND."""
"""The STATUSTEXT a ``--lockstep`` SITL sends when a client's answer engages lockstep."""


class MavClient:
    """``port`` 0 binds an ephemeral port (then give ``peer``, e.g. the SITL's ``--listen`` address)."""

    def __init__(
        self,
        port: int = 0,
        host: str = "127.0.0.1",
        system: int = GCS_SYSTEM_ID,
        component: int = GCS_COMPONENT_ID,
        peer: tuple[str, int] | None = None,
        spin_s: float = 0.0,
    ) -> None:
        self.spin_s = spin_s
        """A wait polls the socket this long before it sleeps (waking from a sleep costs tens of µs)."""
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.mav = mavlink.MAVLink(None, system, component)
        self.parser = new_parser()
        self.decoder = DatagramDecoder(self.parser)
        self.peer = peer
        self.latest: dict[str, Any] = {}
        self._backlog: deque[Any] = deque()

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> MavClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------ receive
    def poll(self, timeout_s: float = 0.0) -> list[Any]:
        """Messages not yet handed out, waiting up to ``timeout_s`` for some if there are none."""
        out: list[Any] = list(self._backlog)
        self._backlog.clear()
        if not out and timeout_s > 0.0 and self.spin_s > 0.0:
            spin_until = time.perf_counter() + min(self.spin_s, timeout_s)
            while time.perf_counter() < spin_until:
                if self._drain(out) and out:
                    return out
                os.sched_yield()  # let whatever else wants this core run (2 shared cores)
        r, _, _ = select.select([self.sock], [], [], 0.0 if out else max(0.0, timeout_s))
        if r:
            self._drain(out)
        return out

    def _drain(self, out: list[Any]) -> bool:
        """Read the waiting datagrams (at most ``MAX_DATAGRAMS_PER_POLL``) into ``out``; whether there was any.

        Bounded, so a vehicle that sends faster than we read cannot keep us here.
        """
        got = False
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, addr = self.sock.recvfrom(RECV_BYTES)
            except BlockingIOError:
                return got
            got = True
            if self.peer is None:
                self.peer = addr
            for m in self.decoder.decode(data):
                if isinstance(m, mavlink.MAVLink_bad_data | mavlink.MAVLink_unknown):
                    continue
                self.latest[m.get_type()] = m
                out.append(m)
        return got

    def recv_match(
        self,
        types: str | Iterable[str] | None = None,
        cond: Callable[[Any], bool] | None = None,
        timeout_s: float = 5.0,
    ) -> Any | None:
        """The first message of one of ``types`` (and satisfying ``cond``) within ``timeout_s``, else None."""
        want = {types} if isinstance(types, str) else set(types) if types is not None else None
        deadline = time.monotonic() + timeout_s
        while True:
            msgs = self.poll(max(0.0, deadline - time.monotonic()))
            for i, m in enumerate(msgs):
                if (want is None or m.get_type() in want) and (cond is None or cond(m)):
                    self._backlog.extend(msgs[i + 1 :])
                    return m
            if time.monotonic() >= deadline:
                return None

    def frames(self, timeout_s: float = 5.0) -> Iterator[tuple[int, list[Any]]]:
        """Lockstep frames: (the frame's SYSTEM_TIME.time_boot_ms, its messages); ends on silence."""
        pending: list[Any] = []
        while True:
            msgs = self.poll(timeout_s)
            if not msgs:
                return
            for i, m in enumerate(msgs):
                pending.append(m)
                if m.get_type() == "SYSTEM_TIME":
                    self._backlog.extend(msgs[i + 1 :])
                    yield m.time_boot_ms, pending
                    pending = []
                    break

    def answer(self, time_boot_ms: int) -> None:
        """Release a lockstep frame without commanding anything (NAMED_VALUE_FLOAT "LOCKSTEP")."""
        self.send(mavlink.MAVLink_named_value_float_message(time_boot_ms, LOCKSTEP_NAME, 0.0))

    def wait_heartbeat(self, timeout_s: float = 5.0) -> Any | None:
        return self.recv_match("HEARTBEAT", timeout_s=timeout_s)

    # ------------------------------------------------------------ send
    def send(self, msg: Any) -> None:
        if self.peer is None:
            raise RuntimeError("no vehicle heard yet: wait for a heartbeat first")
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        self.sock.sendto(buf, self.peer)

    def command(self, cmd: int, *params: float, timeout_s: float = 5.0) -> int | None:
        """COMMAND_LONG and wait for its COMMAND_ACK; the MAV_RESULT, or None on timeout."""
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        self.send(mavlink.MAVLink_command_long_message(TARGET_SYSTEM, TARGET_COMPONENT, cmd, 0, *p))
        ack = self.recv_match("COMMAND_ACK", lambda m: m.command == cmd, timeout_s)
        return None if ack is None else ack.result

    def set_message_interval(self, msg_id: int, rate_hz: float, timeout_s: float = 5.0) -> int | None:
        interval = -1.0 if rate_hz <= 0 else 1e6 / rate_hz
        return self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval, timeout_s=timeout_s)

    def set_mode(self, custom_mode: int, timeout_s: float = 5.0) -> int | None:
        return self.command(
            mavlink.MAV_CMD_DO_SET_MODE,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            custom_mode,
            timeout_s=timeout_s,
        )

    def arm(self, arm: bool = True, force: bool = False, timeout_s: float = 5.0) -> int | None:
        return self.command(
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
            1.0 if arm else 0.0,
            21196.0 if force else 0.0,
            timeout_s=timeout_s,
        )

    def takeoff(self, alt_m: float, timeout_s: float = 5.0) -> int | None:
        return self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m, timeout_s=timeout_s)

    def position_target(
        self,
        time_boot_ms: int,
        type_mask: int,
        pos: Iterable[float] = (0.0, 0.0, 0.0),
        vel: Iterable[float] = (0.0, 0.0, 0.0),
        acc: Iterable[float] = (0.0, 0.0, 0.0),
        yaw: float = 0.0,
        yaw_rate: float = 0.0,
        frame: int = mavlink.MAV_FRAME_LOCAL_NED,
    ) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (NED)."""
        self.send(
            mavlink.MAVLink_set_position_target_local_ned_message(
                time_boot_ms,
                TARGET_SYSTEM,
                TARGET_COMPONENT,
                frame,
                type_mask,
                *pos,
                *vel,
                *acc,
                yaw,
                yaw_rate,
            )
        )

    def param_set(self, name: str, value: float, timeout_s: float = 5.0) -> Any | None:
        """PARAM_SET and the PARAM_VALUE that answers it (None on timeout)."""
        self.send(
            mavlink.MAVLink_param_set_message(
                TARGET_SYSTEM, TARGET_COMPONENT, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32
            )
        )
        return self.recv_match("PARAM_VALUE", lambda m: m.param_id == name, timeout_s)




Vec3 = tuple[float, float, float]
Follow = Callable[[float], tuple[Vec3, Vec3, Vec3]]
"""Time since the reference started (s) -> NED position, velocity, acceleration."""


def fly_lockstep(
    client: MavClient,
    stream_hz: float,
    follow: Follow,
    follow_s: float,
    alt_m: float = 10.0,
    timeout_s: float = 5.0,
    lockstep: bool = True,
) -> dict[str, float]:
    """A scripted GUIDED flight answering every frame (of a ``--lockstep`` SITL, or of a paced one).

    Streams ATTITUDE, LOCAL_POSITION_NED, HIGHRES_IMU and ATTITUDE_TARGET at ``stream_hz``; with ``lockstep``,
    answers until the SITL says lockstep is engaged; then GUIDED, arm, take off to ``alt_m``; once in the air,
    ``follow`` as position + velocity + acceleration targets for ``follow_s``; then LAND until disarmed. Every
    decision is taken on a frame, so a lockstep flight is reproducible. Returns the wall and simulation times
    from the arming frame to the disarm.
    """
    if client.wait_heartbeat(timeout_s) is None:
        raise TimeoutError("no heartbeat from the vehicle")
    for mid in (
        mavlink.MAVLINK_MSG_ID_ATTITUDE,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        mavlink.MAVLINK_MSG_ID_HIGHRES_IMU,
        mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET,
    ):
        client.set_message_interval(mid, stream_hz)
    client.set_message_interval(mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, stream_hz)  # the frame marker
    # decisions are taken on frames, so what they read must come every frame (a slower stream's phase is tied
    # to the boot clock, not to the flight)
    client.set_message_interval(mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, stream_hz)
    phase = "sync" if lockstep else "start"
    t_follow_ms = 0
    wall0 = time.perf_counter()
    first_ms = last_ms = -1
    frames = 0
    for frame_ms, msgs in client.frames(timeout_s):
        if phase == "start" and first_ms < 0:
            first_ms, wall0 = frame_ms, time.perf_counter()
        frames += first_ms >= 0
        last_ms = frame_ms
        if phase == "sync":  # command only once the vehicle waits for us
            if any(m.get_type() == "STATUSTEXT" and m.text == LOCKSTEP_ON_TEXT for m in msgs):
                phase = "start"
        elif phase == "start":
            ok = (client.set_mode(mavlink.COPTER_MODE_GUIDED), client.arm(), client.takeoff(alt_m))
            if ok != (mavlink.MAV_RESULT_ACCEPTED,) * 3:
                raise RuntimeError(f"GUIDED/arm/takeoff refused: {ok}")
            phase = "climb"
        elif phase == "climb":
            st = client.latest.get("EXTENDED_SYS_STATE")
            if st is not None and st.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR:
                phase, t_follow_ms = "follow", frame_ms
                client.set_message_interval(mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 0)  # not needed any more
        elif phase == "follow":
            t = (frame_ms - t_follow_ms) / 1000.0
            if t >= follow_s:
                client.command(mavlink.MAV_CMD_NAV_LAND)
                phase = "land"
            else:
                pos, vel, acc = follow(t)
                client.position_target(frame_ms, MASK_POS_VEL_ACC, pos, vel, acc)
                continue
        elif phase == "land":
            hb = next((m for m in msgs if m.get_type() == "HEARTBEAT"), None)
            if hb is not None and not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
                break
            if (frame_ms - t_follow_ms) / 1000.0 > follow_s + LAND_TIMEOUT_S:
                raise TimeoutError(f"still armed {LAND_TIMEOUT_S:g} s after LAND")
        client.answer(frame_ms)
    else:
        raise TimeoutError(f"lockstep frames stopped in phase {phase}")
    wall = time.perf_counter() - wall0
    sim = (last_ms - first_ms) / 1000.0
    return {
        "wall_s": wall,
        "sim_s": sim,
        "frames": float(frames),
        "rtf": sim / wall if wall > 0 else math.inf,
    }
