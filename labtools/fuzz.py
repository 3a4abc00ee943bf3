"""Seeded MAVLink fuzz datagrams for the SITL's and the companion's inputs: pure, bytes out, no sockets.

``FuzzStream(FuzzConfig(receiver, seed)).next()`` returns a labelled ``Datagram``; the same seed gives the same
bytes. Categories (``Category``):

- ``random``: random bytes of random length (some salted with MAVLink 1/2 start bytes, a few up to 64 kB);
- ``non_finite``: MAVLink 2 frames with a valid CRC whose decisive fields are NaN or infinite;
- ``out_of_range``: valid-CRC frames whose values are finite but outside what the receiver accepts (modes that do
  not exist, arm values other than 0/1, unknown parameter names or values beyond a parameter's bounds, unknown
  command, stream, frame and enum values);
- ``truncated``: a well-formed, *state-changing* frame (a forced disarm, LAND, ...) cut short;
- ``bad_crc``: such a frame with 1 or 3 bits flipped outside its length and message-id bytes (CRC-16/MCRF4XX
  detects every odd number of bit errors, so none of these can pass);
- ``overlong``: a payload longer than its message (valid CRC) or trailing bytes after a frame, on invalid content,
  and datagrams chained up to several kB;
- ``unknown_id``: valid framing and CRC for a message id the dialect does not have;
- ``wrong_target``: well-formed state-changing commands addressed to another system (2..255);
- ``dup_reorder``: bursts of invalid frames with duplicated and reordered sequence numbers, some datagrams sent
  twice;
- ``spoofed`` (companion only): well-formed autopilot messages claiming system 1 / component 1 (a disarmed or
  LAND heartbeat, SYSTEM_TIME going back, "Lockstep: no answer", a position 1 km away, a COMMAND_ACK...).
  They are only invalid because of where they come from: a receiver that trusts them from any address is wrong.

Invariant: for ``Receiver.VEHICLE`` no datagram holds a command the vehicle should act on (a valid arm, disarm,
mode change, take-off, land, parameter, stream, mission or position target for system 0 or 1). It does hold
invalid SET_POSITION_TARGET_LOCAL_NED for system 1 (``setpoints``): non-finite used fields, positions outside
the fence, velocities and accelerations beyond the limits (refused, the last valid target stays), and, with
``malformed_setpoints``, unknown frames, force targets and nothing used: ArduCopter stops and holds on those,
so they are the one invalid input with a documented effect on the vehicle.

Category weights are per draw: a ``dup_reorder`` draw yields several datagrams.

Long module: one catalogue of categories, each a handful of lines drawing from the same seeded stream and the
same frame builders; split, the invariant above would have to be checked across files.
"""

from __future__ import annotations

import math
import random
from collections import Counter, deque
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from flightcore.wire import mavlink
from flightcore.wire.framing import HEADER_V2_LEN, MAGIC_V1, MAGIC_V2, MAX_PAYLOAD_BYTES, frame_v2, payload_of
from flightcore.wire.protocol import COMPANION_COMPONENT_ID, FORCE_MAGIC
from sitl.mav import params as P

MAX_UDP_BYTES = 65507
VEHICLE_SYSTEM = 1
VEHICLE_COMPONENT = mavlink.MAV_COMP_ID_AUTOPILOT1
COMPANION_COMPONENT = COMPANION_COMPONENT_ID
FUZZ_SOURCES = ((255, 190), (254, 1), (42, 42), (200, 0))
"""(system, component) of the fuzz frames aimed at the vehicle: never the companion's 1/191."""
NON_FINITE = (math.nan, math.inf, -math.inf, -math.nan)
BAD_MODES = (100, 127, 255, 1000, 65535, 2**31, 2**32 - 1)
"""Custom modes no ArduCopter has (this SITL knows 0, 4, 9 and 17)."""
BAD_MODE_FLOATS = (-1.0, -1e6, 100.0, 1e6, 3.4e38)
BAD_ARM = (2.0, -1.0, 0.5, 7.0, 1e9, -3.4e38)
"""MAV_CMD_COMPONENT_ARM_DISARM param1 values that are neither 0 (disarm) nor 1 (arm)."""
BAD_MSG_IDS = (65536.0, -1.0, 1e9, 16777216.0, -3.4e38)
"""Message ids (command param1) outside MAVLink's 0..65535."""
UNKNOWN_COMMANDS = (1, 999, 12345, 40000, 65535)
BAD_FRAMES = (0, 3, 6, 11, 17, 200, 255)
"""coordinate_frame values that are not local frames (global, terrain, undefined)."""
BAD_STREAM_IDS = (3, 4, 5, 7, 8, 9, 13, 100, 255)
"""REQUEST_DATA_STREAM ids with no message group."""
SPEED_FIELDS = ("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate")
ALL_IGNORED = 0x0DFF
"""SET_POSITION_TARGET type_mask with position, velocity, acceleration, yaw and yaw rate all ignored."""
MASK_POS = 0x0DF8
"""Position only (velocity, acceleration, yaw and yaw rate ignored)."""
MASK_VEL = 0x0DC7
"""Velocity only."""
MASK_VEL_ACC = 0x0C07
"""Velocity and acceleration."""
FORCE_TARGET = mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET | 0x0007 | 0x0038
"""A force target (acceleration used as force): refused by ArduCopter."""


class Receiver(StrEnum):
    VEHICLE = "vehicle"
    COMPANION = "companion"


class Category(StrEnum):
    RANDOM = "random"
    NON_FINITE = "non_finite"
    OUT_OF_RANGE = "out_of_range"
    TRUNCATED = "truncated"
    BAD_CRC = "bad_crc"
    OVERLONG = "overlong"
    UNKNOWN_ID = "unknown_id"
    WRONG_TARGET = "wrong_target"
    DUP_REORDER = "dup_reorder"
    SPOOFED = "spoofed"


VEHICLE_WEIGHTS: Mapping[Category, float] = {
    Category.RANDOM: 0.16,
    Category.NON_FINITE: 0.14,
    Category.OUT_OF_RANGE: 0.14,
    Category.TRUNCATED: 0.10,
    Category.BAD_CRC: 0.10,
    Category.OVERLONG: 0.08,
    Category.UNKNOWN_ID: 0.08,
    Category.WRONG_TARGET: 0.12,
    Category.DUP_REORDER: 0.012,
}
COMPANION_WEIGHTS: Mapping[Category, float] = {
    Category.RANDOM: 0.14,
    Category.NON_FINITE: 0.12,
    Category.OUT_OF_RANGE: 0.10,
    Category.TRUNCATED: 0.08,
    Category.BAD_CRC: 0.08,
    Category.OVERLONG: 0.07,
    Category.UNKNOWN_ID: 0.07,
    Category.WRONG_TARGET: 0.08,
    Category.DUP_REORDER: 0.012,
    Category.SPOOFED: 0.18,
}


@dataclass(frozen=True, slots=True)
class Datagram:
    category: Category
    data: bytes


@dataclass(frozen=True)
class FuzzConfig:
    receiver: Receiver = Receiver.VEHICLE
    seed: int = 0
    setpoints: bool = True
    """Vehicle: include refused SET_POSITION_TARGET_LOCAL_NED for system 1 (non-finite, fence, limits)."""
    malformed_setpoints: bool = True
    """Vehicle: include malformed ones too (unknown frame, force, nothing used): the vehicle holds on those."""
    big_share: float = 0.005
    """Share of ``random`` datagrams that are 1.5..``max_datagram_bytes`` long (parsing cost ~0.15 µs/byte)."""
    max_datagram_bytes: int = MAX_UDP_BYTES
    weights: Mapping[Category, float] | None = None
    """Category weights (default ``VEHICLE_WEIGHTS`` / ``COMPANION_WEIGHTS``)."""
    sources: tuple[tuple[int, int], ...] = FUZZ_SOURCES
    """(system, component) that vehicle-side frames claim; companion-side ``spoofed`` ones claim 1/1."""


# ---------------------------------------------------------------- framing (pure)
def encode(cls: Any, values: Mapping[str, Any], seq: int, system: int, component: int, trim: bool = True) -> bytes:
    return frame_v2(cls.id, cls.crc_extra, payload_of(cls, values), seq, system, component, trim)


Spec = tuple[Any, dict[str, Any]]
"""A message class and its field values."""


def _cmd_long(ts: int, tc: int, command: int, *params: float) -> Spec:
    p = [*params, *([0.0] * (7 - len(params)))]
    vals: dict[str, Any] = {"target_system": ts, "target_component": tc, "command": command}
    vals.update({f"param{i + 1}": v for i, v in enumerate(p)})
    return mavlink.MAVLink_command_long_message, vals


def _cmd_int(ts: int, tc: int, command: int, p: tuple[float, ...], x: int = 0, y: int = 0, z: float = 0.0,
             frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) -> Spec:
    p = (*p, *([0.0] * (4 - len(p))))
    vals: dict[str, Any] = {"target_system": ts, "target_component": tc, "command": command, "frame": frame,
                            "x": x, "y": y, "z": z}
    vals.update({f"param{i + 1}": v for i, v in enumerate(p)})
    return mavlink.MAVLink_command_int_message, vals


def _setpoint(ts: int, tc: int, frame: int, mask: int, **f: float) -> Spec:
    vals: dict[str, Any] = {"time_boot_ms": 0, "target_system": ts, "target_component": tc,
                            "coordinate_frame": frame, "type_mask": mask}
    vals.update(f)
    return mavlink.MAVLink_set_position_target_local_ned_message, vals


def _param_set(ts: int, tc: int, name: str, value: float) -> Spec:
    return mavlink.MAVLink_param_set_message, {"target_system": ts, "target_component": tc,
                                                "param_id": name.encode(), "param_value": value,
                                                "param_type": mavlink.MAV_PARAM_TYPE_REAL32}


def vehicle_actions(ts: int, tc: int = VEHICLE_COMPONENT) -> list[Spec]:
    """Well-formed commands that change the vehicle's state when addressed to it (system ``ts``)."""
    return [
        _cmd_long(ts, tc, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, FORCE_MAGIC),
        _cmd_long(ts, tc, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, FORCE_MAGIC),
        _cmd_long(ts, tc, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                  mavlink.COPTER_MODE_LAND),
        _cmd_long(ts, tc, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                  mavlink.COPTER_MODE_BRAKE),
        _cmd_long(ts, tc, mavlink.MAV_CMD_NAV_LAND),
        _cmd_long(ts, tc, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 30.0),
        _cmd_long(ts, tc, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, -1.0),
        _cmd_int(ts, tc, mavlink.MAV_CMD_DO_SET_MODE,
                 (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mavlink.COPTER_MODE_LAND)),
        (mavlink.MAVLink_set_mode_message, {"target_system": ts, "base_mode": 1,
                                            "custom_mode": mavlink.COPTER_MODE_LAND}),
        _setpoint(ts, tc, mavlink.MAV_FRAME_LOCAL_NED, MASK_POS, x=20.0, y=20.0, z=-30.0),
        _param_set(ts, tc, "WPNAV_SPEED_UP", 777.0),
        _param_set(ts, tc, "SIM_PLD_MASS", 5.0),
        (mavlink.MAVLink_request_data_stream_message, {"target_system": ts, "target_component": tc,
                                                       "req_stream_id": 0, "req_message_rate": 0,
                                                       "start_stop": 0}),
        (mavlink.MAVLink_mission_clear_all_message, {"target_system": ts, "target_component": tc}),
        (mavlink.MAVLink_mission_count_message, {"target_system": ts, "target_component": tc, "count": 3}),
    ]


def autopilot_spoofs(rng: random.Random) -> list[Spec]:
    """Well-formed autopilot messages that would change what a companion does if it trusted them."""
    q = mavlink.MAV_TYPE_QUADROTOR
    apm = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    armed = custom | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    ms = rng.randrange(0, 2**32)
    return [
        (mavlink.MAVLink_heartbeat_message, {"type": q, "autopilot": apm, "base_mode": custom,
                                             "custom_mode": mavlink.COPTER_MODE_GUIDED, "system_status": 3,
                                             "mavlink_version": 3}),
        (mavlink.MAVLink_heartbeat_message, {"type": q, "autopilot": apm, "base_mode": armed,
                                             "custom_mode": mavlink.COPTER_MODE_LAND, "system_status": 4,
                                             "mavlink_version": 3}),
        (mavlink.MAVLink_system_time_message, {"time_unix_usec": 0, "time_boot_ms": rng.randrange(0, 1000)}),
        (mavlink.MAVLink_system_time_message, {"time_unix_usec": 0, "time_boot_ms": ms}),
        (mavlink.MAVLink_statustext_message, {"severity": 4, "text": b"Lockstep: no answer, real time"}),
        (mavlink.MAVLink_statustext_message, {"severity": 6, "text": b"Lockstep: engaged"}),
        (mavlink.MAVLink_extended_sys_state_message, {"vtol_state": 0,
                                                      "landed_state": mavlink.MAV_LANDED_STATE_ON_GROUND}),
        (mavlink.MAVLink_local_position_ned_message, {"time_boot_ms": ms, "x": 1000.0, "y": -1000.0,
                                                      "z": -500.0, "vx": 30.0}),
        (mavlink.MAVLink_attitude_message, {"time_boot_ms": ms, "roll": 3.0, "pitch": 1.5, "yaw": 2.0}),
        (mavlink.MAVLink_command_ack_message, {"command": mavlink.MAV_CMD_NAV_LAND, "result": 0,
                                               "target_system": 1, "target_component": COMPANION_COMPONENT}),
        (mavlink.MAVLink_param_value_message, {"param_id": b"MOT_THST_MAX_N", "param_value": 1.0,
                                               "param_type": mavlink.MAV_PARAM_TYPE_REAL32, "param_count": 30,
                                               "param_index": 4}),
    ]


# ---------------------------------------------------------------- the stream
class FuzzStream:
    """An endless, seeded sequence of labelled fuzz datagrams for one receiver (``counts`` by category)."""

    def __init__(self, config: FuzzConfig) -> None:
        self.cfg = config
        self.rng = random.Random(config.seed)
        w = config.weights or (VEHICLE_WEIGHTS if config.receiver == Receiver.VEHICLE else COMPANION_WEIGHTS)
        if config.receiver == Receiver.VEHICLE and Category.SPOOFED in w:
            raise ValueError("spoofed frames are a companion-side category")
        self._cats = [c for c, v in w.items() if v > 0]
        self._weights = [w[c] for c in self._cats]
        self._pending: deque[Datagram] = deque()
        self._seq = 0
        self.counts: Counter[Category] = Counter()
        self._makers: dict[Category, Callable[[], list[bytes]]] = {
            Category.RANDOM: self._random,
            Category.NON_FINITE: lambda: [self._frame(self._invalid(non_finite=True))],
            Category.OUT_OF_RANGE: lambda: [self._frame(self._invalid(non_finite=False))],
            Category.TRUNCATED: self._truncated,
            Category.BAD_CRC: self._bad_crc,
            Category.OVERLONG: self._overlong,
            Category.UNKNOWN_ID: self._unknown_id,
            Category.WRONG_TARGET: lambda: [self._frame(self._wrong_target(), source=self._foreign_source())],
            Category.DUP_REORDER: self._dup_reorder,
            Category.SPOOFED: lambda: [self._frame(self.rng.choice(autopilot_spoofs(self.rng)), spoof=True)],
        }

    def __iter__(self) -> Iterator[Datagram]:
        return self

    def __next__(self) -> Datagram:
        return self.next()

    def next(self) -> Datagram:
        if not self._pending:
            cat = self.rng.choices(self._cats, self._weights)[0]
            for data in self._makers[cat]():
                self._pending.append(Datagram(cat, data))
        d = self._pending.popleft()
        self.counts[d.category] += 1
        return d

    def take(self, n: int) -> list[Datagram]:
        return [self.next() for _ in range(n)]

    # ------------------------------------------------------------ helpers
    @property
    def vehicle(self) -> bool:
        return self.cfg.receiver == Receiver.VEHICLE

    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFF
        return self._seq

    def _source(self, spoof: bool) -> tuple[int, int]:
        if spoof or not self.vehicle:
            return VEHICLE_SYSTEM, VEHICLE_COMPONENT
        return self.rng.choice(self.cfg.sources)

    def _frame(self, spec: Spec, seq: int | None = None, spoof: bool = False, extra: bytes = b"",
               source: tuple[int, int] | None = None) -> bytes:
        cls, vals = spec
        system, component = source or self._source(spoof)
        pl = payload_of(cls, vals) + extra
        trim = not extra and self.rng.random() < 0.7
        return frame_v2(cls.id, cls.crc_extra, pl[:MAX_PAYLOAD_BYTES], self._next_seq() if seq is None else seq,
                        system, component, trim)

    def _nf(self) -> float:
        return self.rng.choice(NON_FINITE)

    def _target(self) -> tuple[int, int]:
        """Addressed to the vehicle: system 1 (or broadcast 0), any component."""
        return self.rng.choice((VEHICLE_SYSTEM, VEHICLE_SYSTEM, 0)), self.rng.choice((VEHICLE_COMPONENT, 0, 77))

    # ------------------------------------------------------------ categories
    def _random(self) -> list[bytes]:
        r = self.rng
        if r.random() < self.cfg.big_share:
            n = r.randint(1500, max(1500, self.cfg.max_datagram_bytes))
        elif r.random() < 0.8:
            n = r.randint(0, 300)
        else:
            n = r.randint(300, 1500)
        data = bytearray(r.randbytes(n))
        if n and r.random() < 0.5:  # salt with start bytes, so the parser tries (and fails) to frame
            for _ in range(r.randint(1, 1 + n // 20)):
                data[r.randrange(n)] = r.choice((MAGIC_V1, MAGIC_V2))
            data[0] = r.choice((MAGIC_V1, MAGIC_V2))
        return [bytes(data)]

    def _invalid(self, non_finite: bool) -> Spec:
        return self._vehicle_invalid(non_finite) if self.vehicle else self._companion_invalid(non_finite)

    def _vehicle_invalid(self, non_finite: bool) -> Spec:
        """A frame for system 1/0 the vehicle must not act on (except the documented hold on a bad setpoint)."""
        r = self.rng
        ts, tc = self._target()
        C = mavlink
        choices: list[Callable[[], Spec]]
        if non_finite:
            nf = self._nf
            choices = [
                lambda: _cmd_long(ts, tc, C.MAV_CMD_COMPONENT_ARM_DISARM, nf(), r.choice((0.0, FORCE_MAGIC, nf()))),
                lambda: _cmd_long(ts, tc, C.MAV_CMD_DO_SET_MODE, C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, nf()),
                lambda: _cmd_long(ts, tc, C.MAV_CMD_DO_SET_MODE, nf(), C.COPTER_MODE_LAND),
                lambda: _cmd_long(ts, tc, C.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, nf()),
                lambda: _cmd_long(ts, tc, C.MAV_CMD_SET_MESSAGE_INTERVAL, C.MAVLINK_MSG_ID_LOCAL_POSITION_NED, nf()),
                lambda: _cmd_long(ts, tc, C.MAV_CMD_SET_MESSAGE_INTERVAL, nf(), -1.0),
                lambda: _cmd_long(ts, tc, C.MAV_CMD_REQUEST_MESSAGE, nf()),
                lambda: _cmd_long(ts, tc, C.MAV_CMD_GET_MESSAGE_INTERVAL, nf()),
                lambda: _cmd_int(ts, tc, C.MAV_CMD_DO_SET_MODE, (C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, nf())),
                lambda: _cmd_int(ts, tc, C.MAV_CMD_NAV_TAKEOFF, (), z=nf()),
                lambda: _cmd_int(ts, tc, C.MAV_CMD_COMPONENT_ARM_DISARM, (nf(), FORCE_MAGIC)),
                lambda: _param_set(ts, tc, r.choice(P.PARAMS).name, nf()),
                lambda: (C.MAVLink_mission_item_message, {"target_system": ts, "target_component": tc, "seq": 0,
                                                          "frame": 1, "command": 16, "x": nf(), "y": nf(),
                                                          "z": nf()}),
            ]
            if self.cfg.setpoints:
                def bad_setpoint() -> Spec:
                    vals = {k: r.uniform(-5, 5) for k in SPEED_FIELDS}
                    for k in r.sample(SPEED_FIELDS, r.randint(1, 4)):
                        vals[k] = nf()
                    vals["x"] = nf()  # position used (mask 0): at least one used field is not finite
                    return _setpoint(ts, tc, C.MAV_FRAME_LOCAL_NED, 0, **vals)
                choices.append(bad_setpoint)
        else:
            def bad_param() -> Spec:
                spec = r.choice(P.PARAMS)
                span = max(1.0, abs(spec.hi), abs(spec.lo))
                return _param_set(ts, tc, spec.name, r.choice((spec.hi + span, spec.lo - span, 3.4e38, -3.4e38)))

            def unknown_param() -> Spec:
                return _param_set(ts, tc, r.choice(("NO_SUCH_PARAM", "SIM_PLD_MASSX", "", "WPNAV_SPEED_UP_")),
                                  r.uniform(-1e3, 1e3))

            choices = [
                lambda: _cmd_long(ts, tc, C.MAV_CMD_COMPONENT_ARM_DISARM, r.choice(BAD_ARM), FORCE_MAGIC),
                lambda: _cmd_long(ts, tc, C.MAV_CMD_DO_SET_MODE, C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                  r.choice(BAD_MODES)),
                lambda: _cmd_long(ts, tc, C.MAV_CMD_DO_SET_MODE, C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                  r.choice(BAD_MODE_FLOATS)),
                lambda: _cmd_long(ts, tc, C.MAV_CMD_DO_SET_MODE, 0.0, C.COPTER_MODE_LAND),  # no custom-mode flag
                lambda: _cmd_long(ts, tc, C.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, r.choice((-1e6, -10.0, 0.0))),
                lambda: _cmd_long(ts, tc, C.MAV_CMD_SET_MESSAGE_INTERVAL, r.choice((9999.0, 1e6, -5.0)), -1.0),
                lambda: _cmd_long(ts, tc, C.MAV_CMD_SET_MESSAGE_INTERVAL, C.MAVLINK_MSG_ID_HEARTBEAT, 5.0),
                lambda: _cmd_long(ts, tc, C.MAV_CMD_SET_MESSAGE_INTERVAL, r.choice(BAD_MSG_IDS), 1e4),
                lambda: _cmd_long(ts, tc, C.MAV_CMD_GET_MESSAGE_INTERVAL, r.choice(BAD_MSG_IDS)),
                lambda: _cmd_long(ts, tc, C.MAV_CMD_REQUEST_MESSAGE, r.choice(BAD_MSG_IDS)),
                lambda: _cmd_long(ts, tc, r.choice(UNKNOWN_COMMANDS), *(r.uniform(-1e9, 1e9) for _ in range(7))),
                lambda: _cmd_int(ts, tc, C.MAV_CMD_NAV_TAKEOFF, (), z=30.0, frame=r.choice((0, 1, 5, 200))),
                lambda: _cmd_int(ts, tc, C.MAV_CMD_DO_SET_MODE, (C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                                 r.choice(BAD_MODE_FLOATS))),
                lambda: (C.MAVLink_set_mode_message, {"target_system": ts, "base_mode": r.choice((0, 0x80, 0x40)),
                                                      "custom_mode": C.COPTER_MODE_LAND}),
                lambda: (C.MAVLink_set_mode_message, {"target_system": ts, "base_mode": 1,
                                                      "custom_mode": r.choice(BAD_MODES)}),
                bad_param,
                unknown_param,
                lambda: (C.MAVLink_request_data_stream_message, {"target_system": ts, "target_component": tc,
                                                                 "req_stream_id": r.choice(BAD_STREAM_IDS),
                                                                 "req_message_rate": r.randrange(65536),
                                                                 "start_stop": r.randrange(2)}),
                lambda: (C.MAVLink_param_request_read_message, {"target_system": ts, "target_component": tc,
                                                                "param_id": b"NO_SUCH", "param_index": 30000}),
                lambda: (C.MAVLink_mission_request_int_message, {"target_system": ts, "target_component": tc,
                                                                 "seq": r.randrange(1000, 65536)}),
            ]
            if self.cfg.setpoints:
                far = (1e6, -1e9, 3.4e38, -3.4e38)
                choices += [
                    lambda: _setpoint(ts, tc, C.MAV_FRAME_LOCAL_NED, MASK_POS, x=r.choice(far), y=0.0, z=-10.0),
                    lambda: _setpoint(ts, tc, C.MAV_FRAME_LOCAL_NED, MASK_POS, x=0.0, y=0.0, z=r.choice(far)),
                    lambda: _setpoint(ts, tc, C.MAV_FRAME_LOCAL_NED, MASK_VEL, vx=r.choice(far), vy=1.0),
                    lambda: _setpoint(ts, tc, C.MAV_FRAME_LOCAL_NED, MASK_VEL_ACC, vx=1.0, afz=r.choice(far)),
                ]
            if self.cfg.malformed_setpoints:
                choices += [
                    lambda: _setpoint(ts, tc, r.choice(BAD_FRAMES), MASK_POS, x=1.0, y=1.0, z=-10.0),
                    lambda: _setpoint(ts, tc, C.MAV_FRAME_LOCAL_NED, ALL_IGNORED),
                    lambda: _setpoint(ts, tc, C.MAV_FRAME_LOCAL_NED, FORCE_TARGET, afx=1.0),
                ]
        return r.choice(choices)()

    def _companion_invalid(self, non_finite: bool) -> Spec:
        """Autopilot-looking frames (claiming 1/1) with non-finite or out-of-range fields."""
        r = self.rng
        C = mavlink
        ms = r.randrange(2**32)
        if non_finite:
            nf = self._nf

            def f() -> float:
                return nf() if r.random() < 0.5 else r.uniform(-1e3, 1e3)

            choices: list[Spec] = [
                (C.MAVLink_local_position_ned_message, {"time_boot_ms": ms, "x": nf(), "y": f(), "z": f(),
                                                        "vx": f(), "vy": f(), "vz": nf()}),
                (C.MAVLink_attitude_message, {"time_boot_ms": ms, "roll": nf(), "pitch": f(), "yaw": f(),
                                              "rollspeed": f(), "pitchspeed": f(), "yawspeed": nf()}),
                (C.MAVLink_highres_imu_message, {"time_usec": ms * 1000, "xacc": nf(), "yacc": f(), "zacc": nf(),
                                                 "xgyro": f(), "ygyro": nf(), "zgyro": f()}),
                (C.MAVLink_attitude_target_message, {"time_boot_ms": ms, "thrust": nf(), "q": [nf(), 0, 0, 0]}),
                (C.MAVLink_param_value_message, {"param_id": b"MOT_THST_MAX_N", "param_value": nf(),
                                                 "param_type": 9, "param_count": 30, "param_index": 4}),
            ]
        else:
            choices = [
                (C.MAVLink_heartbeat_message, {"type": r.choice((2, 200, 255)), "autopilot": r.choice((3, 8, 99)),
                                               "base_mode": r.randrange(256), "custom_mode": r.choice(BAD_MODES),
                                               "system_status": r.randrange(256), "mavlink_version": 3}),
                (C.MAVLink_system_time_message, {"time_unix_usec": 2**64 - 1, "time_boot_ms": 2**32 - 1}),
                (C.MAVLink_extended_sys_state_message, {"vtol_state": 200, "landed_state": r.choice((5, 77, 255))}),
                (C.MAVLink_attitude_target_message, {"time_boot_ms": ms, "thrust": r.choice((3.4e38, -3.4e38))}),
                (C.MAVLink_highres_imu_message, {"time_usec": 2**64 - 1, "zacc": 3.4e38}),
                (C.MAVLink_local_position_ned_message, {"time_boot_ms": ms, "x": 3.4e38, "z": -3.4e38}),
                (C.MAVLink_command_ack_message, {"command": r.randrange(65536), "result": r.choice((5, 200, 255)),
                                                 "target_system": 1, "target_component": COMPANION_COMPONENT}),
                (C.MAVLink_statustext_message, {"severity": 255, "text": bytes(r.randbytes(50))}),
            ]
        return r.choice(choices)

    def _foreign_source(self) -> tuple[int, int] | None:
        """Companion side: a system other than the autopilot's (vehicle side: the usual fuzz sources)."""
        if self.vehicle:
            return None
        return self.rng.randint(2, 254), self.rng.choice((VEHICLE_COMPONENT, COMPANION_COMPONENT, 0))

    def _wrong_target(self) -> Spec:
        """State-changing commands for another system (vehicle); autopilot messages from others (companion)."""
        r = self.rng
        if self.vehicle:
            return r.choice(vehicle_actions(r.randint(2, 255), r.choice((VEHICLE_COMPONENT, 0))))
        cls, vals = r.choice(autopilot_spoofs(r))
        if "target_system" in vals:
            vals = {**vals, "target_system": r.randint(2, 255)}
        return cls, vals

    def _dangerous(self) -> Spec:
        """A well-formed frame that would act if it arrived intact (for the truncated / bad-CRC categories)."""
        if self.vehicle:
            ts, tc = self._target()
            return self.rng.choice(vehicle_actions(ts, tc))
        return self.rng.choice(autopilot_spoofs(self.rng))

    def _truncated(self) -> list[bytes]:
        f = self._frame(self._dangerous(), spoof=not self.vehicle)
        return [f[: self.rng.randrange(1, len(f))]]

    def _bad_crc(self) -> list[bytes]:
        f = bytearray(self._frame(self._dangerous(), spoof=not self.vehicle))
        # bytes 1 (length) and 7..9 (message id) are left alone: the CRC-16 covers everything else
        positions = [4, 5, 6, *range(HEADER_V2_LEN, len(f))]
        for pos in self.rng.sample(positions, self.rng.choice((1, 3)) if len(positions) >= 3 else 1):
            f[pos] ^= 1 << self.rng.randrange(8)
        return [bytes(f)]

    def _inert(self) -> bytes:
        """An invalid or foreign frame (safe to deliver intact, padded or chained)."""
        kind = self.rng.randrange(3)
        if kind == 0:
            return self._frame(self._invalid(non_finite=True))
        if kind == 1:
            return self._frame(self._invalid(non_finite=False))
        return self._frame(self._wrong_target(), source=self._foreign_source())

    def _overlong(self) -> list[bytes]:
        r = self.rng
        kind = r.randrange(3)
        if kind == 0:  # the payload is longer than the message: a valid CRC over extra bytes
            spec = self._inert_spec()
            cls = spec[0]
            room = MAX_PAYLOAD_BYTES - cls.unpacker.size
            extra = r.randbytes(r.randint(1, room)) if room > 0 else b""
            return [self._frame(spec, extra=extra)]
        if kind == 1:  # a frame then trailing bytes
            return [self._inert() + r.randbytes(r.randint(1, 400))]
        # frames chained in one datagram, beyond the usual 1200 bytes (a few distinct ones, repeated)
        parts = [self._inert() for _ in range(r.randint(2, 5))]
        out = bytearray()
        limit = r.randint(1500, 6000)
        while len(out) < limit:
            out += r.choice(parts)
        return [bytes(out)]

    def _inert_spec(self) -> Spec:
        kind = self.rng.randrange(3)
        if kind == 2:
            return self._wrong_target()
        return self._invalid(non_finite=kind == 0)

    def _unknown_id(self) -> list[bytes]:
        r = self.rng
        while True:
            mid = r.randrange(1 << 24)
            if mid not in mavlink.mavlink_map:
                break
        system, component = self._source(spoof=False)
        return [frame_v2(mid, r.randrange(256), r.randbytes(r.randint(1, MAX_PAYLOAD_BYTES)), self._next_seq(),
                         system, component, trim=False)]

    def _dup_reorder(self) -> list[bytes]:
        """2..8 invalid frames whose sequence numbers repeat and go backwards, as single datagrams (some sent
        twice) or chained in one."""
        r = self.rng
        base = self._seq
        n = r.randint(2, 8)
        seqs = [(base + i) & 0xFF for i in range(n)]
        seqs += r.choices(seqs, k=r.randint(1, n))
        r.shuffle(seqs)
        spoof = not self.vehicle
        frames = [self._frame(self._inert_spec() if self.vehicle or r.random() < 0.5
                              else r.choice(autopilot_spoofs(r)), seq=s, spoof=spoof) for s in seqs]
        self._seq = (base + n) & 0xFF
        if r.random() < 0.3:
            return [b"".join(frames)]
        out: list[bytes] = []
        for f in frames:
            out.append(f)
            if r.random() < 0.2:
                out.append(f)
        return out


def counts_line(counts: Mapping[Category, int] | Mapping[str, int]) -> str:
    """``random 1234, non_finite 567, ...`` in category order, then the total."""
    by = {str(k): v for k, v in counts.items()}
    parts = [f"{c.value} {by[c.value]}" for c in Category if by.get(c.value)]
    return ", ".join(parts) + f"; total {sum(by.values())}"

