"""The MAVLink mission protocol: uploads, downloads and clears for every mission type. Missions are stored only.

Upload: MISSION_COUNT -> MISSION_REQUEST_INT per item -> MISSION_ACK; an item out of sequence is requested
again. Download: MISSION_REQUEST_LIST -> MISSION_COUNT, then MISSION_REQUEST_INT or MISSION_REQUEST per item.
Items are stored as MISSION_ITEM_INT fields; a float MISSION_ITEM whose x or y does not fit their int32 (or is
not finite) ends the upload with MAV_MISSION_INVALID_PARAM5_X / PARAM6_Y. The upload in progress is per link
(``link.state.upload``: mission type, count, items so far), so two ground stations do not mix their items.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from flightcore.wire import mavlink
from sitl.mav.links import Link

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
GLOBAL_XY_SCALE = 1e7
"""MISSION_ITEM_INT x/y of global frames are degrees * 1e7."""
LOCAL_XY_SCALE = 1e4
"""MISSION_ITEM_INT x/y of local frames are metres * 1e4."""
INT32_MIN, INT32_MAX = -(1 << 31), (1 << 31) - 1
"""MISSION_ITEM_INT.x/y are int32."""

Item = tuple
"""(frame, command, current, autocontinue, param1..param4, x, y, z) with MISSION_ITEM_INT's x/y."""


def _xy_scale(frame: int) -> float:
    return GLOBAL_XY_SCALE if frame in GLOBAL_FRAMES else LOCAL_XY_SCALE


class MissionHandlers:
    """The vehicle's stored missions (``missions``: mission type -> items) and the messages that move them."""

    def __init__(self) -> None:
        self.missions: dict[int, list[Item]] = {}

    def handlers(self) -> dict[str, Callable[[Link, Any], None]]:
        return {
            "MISSION_REQUEST_LIST": self.on_mission_request_list,
            "MISSION_COUNT": self.on_mission_count,
            "MISSION_ITEM_INT": self.on_mission_item,
            "MISSION_ITEM": self.on_mission_item,
            "MISSION_REQUEST_INT": self.on_mission_request,
            "MISSION_REQUEST": self.on_mission_request,
            "MISSION_CLEAR_ALL": self.on_mission_clear_all,
        }

    def on_mission_request_list(self, link: Link, m: Any) -> None:
        mt = getattr(m, "mission_type", 0)
        link.queue(
            mavlink.MAVLink_mission_count_message(
                m.get_srcSystem(), m.get_srcComponent(), len(self.missions.get(mt, ())), mt
            )
        )

    def _ack(self, link: Link, m: Any, result: int, mt: int) -> None:
        link.queue(mavlink.MAVLink_mission_ack_message(m.get_srcSystem(), m.get_srcComponent(), result, mt))

    def _request(self, link: Link, m: Any, seq: int, mt: int) -> None:
        link.queue(mavlink.MAVLink_mission_request_int_message(m.get_srcSystem(), m.get_srcComponent(), seq, mt))

    def on_mission_count(self, link: Link, m: Any) -> None:
        mt = getattr(m, "mission_type", 0)
        if m.count == 0:
            self.missions[mt] = []
            link.state.upload = None
            self._ack(link, m, mavlink.MAV_MISSION_ACCEPTED, mt)
            return
        link.state.upload = (mt, m.count, [])
        self._request(link, m, 0, mt)

    def on_mission_item(self, link: Link, m: Any) -> None:
        up = link.state.upload
        mt = getattr(m, "mission_type", 0)
        if up is None or up[0] != mt:
            return
        _, count, items = up
        if m.seq != len(items):
            self._request(link, m, len(items), mt)
            return
        x, y = m.x, m.y
        if m.get_type() == "MISSION_ITEM":
            scale = _xy_scale(m.frame)
            fx, fy = x * scale, y * scale
            bad = next((r for v, r in ((fx, mavlink.MAV_MISSION_INVALID_PARAM5_X),
                                       (fy, mavlink.MAV_MISSION_INVALID_PARAM6_Y))
                        if not (math.isfinite(v) and INT32_MIN <= v <= INT32_MAX)), None)  # fmt: skip
            if bad is not None:  # it could not be stored as a MISSION_ITEM_INT
                link.state.upload = None
                self._ack(link, m, bad, mt)
                return
            x, y = round(fx), round(fy)
        items.append((m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2, m.param3, m.param4, x, y, m.z))
        if len(items) < count:
            self._request(link, m, len(items), mt)
            return
        self.missions[mt] = items
        link.state.upload = None
        self._ack(link, m, mavlink.MAV_MISSION_ACCEPTED, mt)

    def on_mission_request(self, link: Link, m: Any) -> None:
        mt = getattr(m, "mission_type", 0)
        items = self.missions.get(mt, [])
        if not 0 <= m.seq < len(items):
            self._ack(link, m, mavlink.MAV_MISSION_INVALID_SEQUENCE, mt)
            return
        frame, cmd, cur, auto, p1, p2, p3, p4, x, y, z = items[m.seq]
        src, comp = m.get_srcSystem(), m.get_srcComponent()
        if m.get_type() == "MISSION_REQUEST":
            scale = _xy_scale(frame)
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

    def on_mission_clear_all(self, link: Link, m: Any) -> None:
        mt = getattr(m, "mission_type", 0)
        self.missions[mt] = []
        self._ack(link, m, mavlink.MAV_MISSION_ACCEPTED, mt)
