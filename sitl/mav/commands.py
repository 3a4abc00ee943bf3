"""Command dispatch: COMMAND_LONG/INT, SET_MODE, REQUEST_DATA_STREAM, SET_POSITION_TARGET_LOCAL_NED/GLOBAL_INT,
TIMESYNC.

Each message is turned into a call on the ``Copter`` (flight logic) or on the link's stream schedule, and
answered as ArduCopter answers it: a COMMAND_ACK to the sender's link (SET_MODE acked with command = 11, its
message id), then any reply message (MESSAGE_INTERVAL, a requested message). Commands not listed are
``MAV_RESULT_UNSUPPORTED``. The link's ``state.streams`` is its ``StreamSchedule``. A COMMAND_LONG carrying a
location (DO_REPOSITION) is read as ArduPilot converts it to a COMMAND_INT: latitude/longitude in degrees in
params 5/6, the altitude in param 7 in MAV_FRAME_GLOBAL (above mean sea level).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from flightcore.wire import mavlink
from flightcore.wire.protocol import FORCE_MAGIC
from sitl.mav.commander import LOCKED_COMMANDS, SET_MODE_MESSAGE, TARGET, CommanderLock
from sitl.mav.copter import GUIDED, LOITER, RTL, SEV_WARNING, Copter
from sitl.mav.geo import DEG_E7, Location
from sitl.mav.guided import GuidedTarget, TargetResult, from_global
from sitl.mav.links import Link
from sitl.mav.streamrates import DATA_STREAMS
from sitl.mav.streams import (
    HEARTBEAT_US,
    ID_AUTOPILOT_VERSION,
    ID_HEARTBEAT,
    ID_HOME_POSITION,
    REQUESTABLE,
    STREAMABLE,
    MessageBuilder,
)

TAKEOFF_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
"""COMMAND_INT frames a MAV_CMD_NAV_TAKEOFF may come in (param7 is the altitude above home)."""
MSG_ID_MAX = 0xFFFF
"""MESSAGE_INTERVAL.message_id is a uint16: larger ids in the interval commands are refused."""
INT32_MAX = (1 << 31) - 1
"""MESSAGE_INTERVAL.interval_us is an int32."""
LONG_LOCATION_FRAME = mavlink.MAV_FRAME_GLOBAL
"""The frame ArduPilot gives a location that came in a COMMAND_LONG (DO_REPOSITION)."""

Handler = Callable[[Link, Any], None]


class CommandHandlers:
    """The command and mode messages of one vehicle; ``clock_us`` is the loop's simulation time (boot, µs)."""

    def __init__(self, copter: Copter, builder: MessageBuilder, clock_us: Callable[[], int]) -> None:
        self.copter = copter
        self.builder = builder
        self.clock_us = clock_us
        self.lock = CommanderLock()

    def handlers(self) -> dict[str, Handler]:
        return {
            "SET_POSITION_TARGET_LOCAL_NED": self.on_set_position_target,
            "SET_POSITION_TARGET_GLOBAL_INT": self.on_set_position_target_global,
            "COMMAND_LONG": self.on_command_long,
            "COMMAND_INT": self.on_command_int,
            "SET_MODE": self.on_set_mode,
            "REQUEST_DATA_STREAM": self.on_request_data_stream,
            "TIMESYNC": self.on_timesync,
        }

    # ------------------------------------------------------------------ one commander (sitl.mav.commander)
    def _allowed(self, m: Any, command: int) -> bool:
        """Whether the sender may send ``command`` now; a refusal is counted and reported."""
        c, cfg = self.copter, self.copter.params.config
        sysid = m.get_srcSystem()
        if self.lock.allowed(sysid, command, c.mode == GUIDED, c.epoch, bool(cfg.commander_lock), cfg.gcs_sysid):
            return True
        text = self.lock.refuse(sysid, self.clock_us())
        if text is not None:
            c.notify(SEV_WARNING, text)
        return False

    def _accepted(self, m: Any) -> None:
        c = self.copter
        self.lock.accepted(m.get_srcSystem(), c.mode == GUIDED, c.epoch)

    def on_set_position_target(self, link: Link, m: Any) -> None:
        if not self._allowed(m, TARGET):
            return
        result = self.copter.guided_target(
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
        if result == TargetResult.APPLIED:
            self._accepted(m)

    def on_set_position_target_global(self, link: Link, m: Any) -> None:
        if not self._allowed(m, TARGET):
            return
        g = from_global(m.coordinate_frame, m.type_mask, m.lat_int, m.lon_int, m.alt, (m.vx, m.vy, m.vz),
                        (m.afx, m.afy, m.afz), m.yaw, m.yaw_rate, self.copter.params.config)  # fmt: skip
        if self.copter.guided_target(g) == TargetResult.APPLIED:
            self._accepted(m)

    def on_command_long(self, link: Link, m: Any) -> None:
        self.command(link, m, m.command, (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7), None)

    def on_command_int(self, link: Link, m: Any) -> None:
        self.command(link, m, m.command, (m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z), m.frame)

    def _requested(self, mid: int) -> Any:
        return self.builder.build(mid, self.builder.snapshot(self.clock_us()))

    def command(self, link: Link, m: Any, cmd: int, p: tuple[float, ...], frame: int | None) -> None:
        """One MAV_CMD with params ``p`` (COMMAND_INT's x/y/z as params 5-7, its ``frame``): ack, then reply."""
        c = self.copter
        result = mavlink.MAV_RESULT_UNSUPPORTED
        after: Any = None
        if cmd in LOCKED_COMMANDS and not self._allowed(m, cmd):
            result = mavlink.MAV_RESULT_DENIED
        elif cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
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
        elif cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = c.set_mode(RTL)
        elif cmd == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
            result = c.set_mode(LOITER)
        elif cmd == mavlink.MAV_CMD_DO_REPOSITION:
            result = self._reposition(p, frame)
        elif cmd == mavlink.MAV_CMD_MISSION_START:
            result = mavlink.MAV_RESULT_DENIED if p[0] or p[1] else c.mission_start()
        elif cmd == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            ok = math.isfinite(p[0]) and c.nav.set_current(round(p[0]))
            result = mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_FAILED
        elif cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            result = c.change_speed(round(p[0]) if math.isfinite(p[0]) else -1, p[1])
        elif cmd == mavlink.MAV_CMD_CONDITION_YAW:
            result = c.condition_yaw(p[0], p[1], p[2], p[3])
        elif cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self.set_message_interval(link, round(p[0]), p[1])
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
                after = self._requested(mid)
                result = mavlink.MAV_RESULT_ACCEPTED
            else:
                result = mavlink.MAV_RESULT_FAILED
        elif cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            after = self._requested(ID_AUTOPILOT_VERSION)
            result = mavlink.MAV_RESULT_ACCEPTED
        elif cmd == mavlink.MAV_CMD_GET_HOME_POSITION:
            after = self._requested(ID_HOME_POSITION)
            result = mavlink.MAV_RESULT_ACCEPTED
        if cmd in LOCKED_COMMANDS and result == mavlink.MAV_RESULT_ACCEPTED:
            self._accepted(m)
        link.queue(mavlink.MAVLink_command_ack_message(cmd, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()))
        if after is not None:
            link.queue(after)

    def _reposition(self, p: tuple[float, ...], frame: int | None) -> int:
        """DO_REPOSITION: param2 the flags, x/y/z (params 5-7) the location."""
        change_mode = math.isfinite(p[1]) and round(p[1]) & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
        if frame is None:  # COMMAND_LONG: degrees, above mean sea level
            if not (math.isfinite(p[4]) and math.isfinite(p[5])):
                return mavlink.MAV_RESULT_DENIED
            loc = Location(LONG_LOCATION_FRAME, round(p[4] * DEG_E7), round(p[5] * DEG_E7), p[6])
        else:
            loc = Location(frame, int(p[4]), int(p[5]), p[6])
        return self.copter.reposition(loc, bool(change_mode))

    def set_message_interval(self, link: Link, mid: int, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL on this link (0: the default rate, the link's SRn_ one; < 0: off);
        HEARTBEAT stays 1 Hz."""
        if mid == ID_HEARTBEAT:
            return mavlink.MAV_RESULT_ACCEPTED if interval_us in (0.0, HEARTBEAT_US) else mavlink.MAV_RESULT_DENIED
        if mid not in STREAMABLE or not math.isfinite(interval_us) or interval_us > INT32_MAX:
            return mavlink.MAV_RESULT_FAILED
        if interval_us == 0.0:
            link.state.streams.reset_interval(mid, self.clock_us())
        else:
            link.state.streams.set_interval(mid, round(interval_us), self.clock_us())
        return mavlink.MAV_RESULT_ACCEPTED

    def on_set_mode(self, link: Link, m: Any) -> None:
        if not self._allowed(m, SET_MODE_MESSAGE):
            result = mavlink.MAV_RESULT_DENIED
        elif m.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = self.copter.set_mode(m.custom_mode)
            if result == mavlink.MAV_RESULT_ACCEPTED:
                self._accepted(m)
        else:
            result = mavlink.MAV_RESULT_DENIED
        link.queue(
            mavlink.MAVLink_command_ack_message(
                mavlink.MAVLINK_MSG_ID_SET_MODE, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()
            )
        )

    def on_request_data_stream(self, link: Link, m: Any) -> None:
        ids = DATA_STREAMS.get(m.req_stream_id)
        if ids is None:
            return
        rate = m.req_message_rate
        iv = round(1e6 / rate) if m.start_stop and rate > 0 else -1
        for mid in ids:
            link.state.streams.set_interval(mid, iv, self.clock_us())

    def on_timesync(self, link: Link, m: Any) -> None:
        if m.tc1 == 0:  # a request: answer as ArduPilot, tc1 = our time (ns), ts1 echoed
            link.queue(mavlink.MAVLink_timesync_message(self.clock_us() * 1000, m.ts1))
