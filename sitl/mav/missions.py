"""The MAVLink mission protocol: uploads, downloads and clears for every mission type; the mission goes to AUTO.

Upload: MISSION_COUNT -> MISSION_REQUEST_INT per item -> MISSION_ACK; an item out of sequence is requested
again. Download: MISSION_REQUEST_LIST -> MISSION_COUNT, then MISSION_REQUEST_INT or MISSION_REQUEST per item.
Items are stored as MISSION_ITEM_INT fields; a float MISSION_ITEM whose x or y does not fit their int32 (or is
not finite) ends the upload with MAV_MISSION_INVALID_PARAM5_X / PARAM6_Y, and every mission item passes
ArduCopter's checks (``sitl.mav.missioncheck``: NaN params, unsupported commands and frames); a refused item ends
the upload with its MISSION_ACK result and the stored mission stays. The upload in progress is per link
(``link.state.upload``: mission type, count, items so far), so two ground stations do not mix their items.

As ArduPilot's ``handle_mission_item``, a MISSION_ITEM(_INT) with ``current`` 2 is not part of an upload but a
GUIDED "fly to" (MAVProxy's and Mission Planner's older guided request), answered with MISSION_ACK; MISSION_SET_CURRENT
sets the current item. The ``MissionListener`` (the vehicle's ``Navigator``) gets the completed mission (type 0),
the guided requests and the current-item changes.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, Protocol

from flightcore.wire import mavlink
from sitl.mav.links import Link
from sitl.mav.missioncheck import item_problem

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
GUIDED_REQUEST = 2
"""MISSION_ITEM.current of a GUIDED "fly to" request."""
MISSION = mavlink.MAV_MISSION_TYPE_MISSION


class MissionListener(Protocol):
    """Who flies the mission (``sitl.mav.navigator.Navigator``)."""

    def mission_changed(self, items: Sequence[Item]) -> bool:
        """A new mission (type 0) was uploaded or cleared; False refuses a clear (AUTO is running it)."""
        ...

    def guided_item(self, frame: int, command: int, params: tuple[float, ...], x: int, y: int, z: float) -> int:
        """A ``current`` 2 item: the MISSION_ACK result."""
        ...

    def set_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT; False if there is no such item."""
        ...


def _xy_scale(frame: int) -> float:
    return GLOBAL_XY_SCALE if frame in GLOBAL_FRAMES else LOCAL_XY_SCALE


class MissionHandlers:
    """The vehicle's stored missions (``missions``: mission type -> items) and the messages that move them."""

    def __init__(self, listener: MissionListener | None = None) -> None:
        self.missions: dict[int, list[Item]] = {}
        self.listener = listener

    def handlers(self) -> dict[str, Callable[[Link, Any], None]]:
        return {
            "MISSION_REQUEST_LIST": self.on_mission_request_list,
            "MISSION_COUNT": self.on_mission_count,
            "MISSION_ITEM_INT": self.on_mission_item,
            "MISSION_ITEM": self.on_mission_item,
            "MISSION_REQUEST_INT": self.on_mission_request,
            "MISSION_REQUEST": self.on_mission_request,
            "MISSION_CLEAR_ALL": self.on_mission_clear_all,
            "MISSION_SET_CURRENT": self.on_mission_set_current,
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
            link.state.upload = None
            self._ack(link, m, mavlink.MAV_MISSION_ACCEPTED if self._store(mt, []) else mavlink.MAV_MISSION_ERROR, mt)
            return
        link.state.upload = (mt, m.count, [])
        self._request(link, m, 0, mt)

    def _store(self, mt: int, items: list[Item]) -> bool:
        """Keep a completed mission (and hand type 0 to the listener); False if the listener refused it."""
        if mt == MISSION and self.listener is not None and not self.listener.mission_changed(items):
            return False
        self.missions[mt] = items
        return True

    def on_mission_item(self, link: Link, m: Any) -> None:
        mt = getattr(m, "mission_type", 0)
        if mt == MISSION and m.current == GUIDED_REQUEST:
            self._guided_request(link, m)
            return
        up = link.state.upload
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
        problem = item_problem(mt, m.frame, m.command, (m.param1, m.param2, m.param3, m.param4), x, y, m.z)
        if problem is not None:
            link.state.upload = None
            self._ack(link, m, problem, mt)
            return
        items.append((m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2, m.param3, m.param4, x, y, m.z))
        if len(items) < count:
            self._request(link, m, len(items), mt)
            return
        link.state.upload = None
        self._ack(link, m, mavlink.MAV_MISSION_ACCEPTED if self._store(mt, items) else mavlink.MAV_MISSION_ERROR, mt)

    def _guided_request(self, link: Link, m: Any) -> None:
        x, y = m.x, m.y
        if m.get_type() == "MISSION_ITEM":
            if not (math.isfinite(x) and math.isfinite(y)):
                self._ack(link, m, mavlink.MAV_MISSION_INVALID_PARAM5_X, MISSION)
                return
            x, y = round(x * GLOBAL_XY_SCALE), round(y * GLOBAL_XY_SCALE)
        result = mavlink.MAV_MISSION_UNSUPPORTED
        if self.listener is not None:
            params = (m.param1, m.param2, m.param3, m.param4)
            if not all(map(math.isfinite, params)):
                self._ack(link, m, mavlink.MAV_MISSION_INVALID_PARAM1, MISSION)
                return
            result = self.listener.guided_item(m.frame, m.command, params, x, y, m.z)
        self._ack(link, m, result, MISSION)

    def on_mission_set_current(self, link: Link, m: Any) -> None:
        """ArduPilot answers with MISSION_CURRENT (the listener broadcasts it), an unknown item with nothing."""
        if self.listener is not None:
            self.listener.set_current(m.seq)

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
        self._ack(link, m, mavlink.MAV_MISSION_ACCEPTED if self._store(mt, []) else mavlink.MAV_MISSION_ERROR, mt)
