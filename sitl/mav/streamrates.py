"""Stream groups, the default stream rates (ArduPilot's SRn_ parameters) and the per-link stream schedule.

Each link starts with the rates of its ``SRn_`` parameters (n = the link's number, in the order links appear:
``--out`` endpoints first, then ``--listen`` peers; links past the last set share it), one rate (Hz) per
REQUEST_DATA_STREAM group, as ArduPilot's GCS links do. A client's own requests win: SET_MESSAGE_INTERVAL and
REQUEST_DATA_STREAM set the messages they name on their link, whatever the parameters say, until the message is
set back to its default (SET_MESSAGE_INTERVAL interval 0). Setting an ``SRn_`` parameter changes the rate of
the messages of that group on link n that no request named.

SYSTEM_TIME is this SITL's lockstep frame marker, so the defaults never stream it: it comes only when a client
asks (REQUEST_DATA_STREAM EXTRA3 or ALL, SET_MESSAGE_INTERVAL), as before. Likewise the lockstep marker goes
only to links whose client asked for a stream (``StreamSchedule.active``): the defaults change nothing in the
lockstep protocol.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from flightcore.units import US_PER_S
from flightcore.wire import mavlink

NO_EVENT_US = 1 << 62
"""``earliest_us`` of a schedule with nothing to send."""

ID_SYSTEM_TIME = mavlink.MAVLINK_MSG_ID_SYSTEM_TIME
DATA_STREAMS: dict[int, tuple[int, ...]] = {
    mavlink.MAV_DATA_STREAM_RAW_SENSORS: (mavlink.MAVLINK_MSG_ID_HIGHRES_IMU,),
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (
        mavlink.MAVLINK_MSG_ID_SYS_STATUS,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
        mavlink.MAVLINK_MSG_ID_MISSION_CURRENT,
    ),
    mavlink.MAV_DATA_STREAM_RC_CHANNELS: (),
    mavlink.MAV_DATA_STREAM_POSITION: (
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    ),
    mavlink.MAV_DATA_STREAM_EXTRA1: (mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET),
    mavlink.MAV_DATA_STREAM_EXTRA2: (mavlink.MAVLINK_MSG_ID_VFR_HUD,),
    mavlink.MAV_DATA_STREAM_EXTRA3: (
        ID_SYSTEM_TIME,
        mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
        mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
    ),
}
"""REQUEST_DATA_STREAM groups (ArduCopter's SRn_ groups, with this SITL's messages; no RC here)."""
DATA_STREAMS[mavlink.MAV_DATA_STREAM_ALL] = tuple(i for g in DATA_STREAMS.values() for i in g)

SR_GROUPS: tuple[tuple[str, int], ...] = (
    ("RAW_SENS", mavlink.MAV_DATA_STREAM_RAW_SENSORS),
    ("EXT_STAT", mavlink.MAV_DATA_STREAM_EXTENDED_STATUS),
    ("RC_CHAN", mavlink.MAV_DATA_STREAM_RC_CHANNELS),
    ("POSITION", mavlink.MAV_DATA_STREAM_POSITION),
    ("EXTRA1", mavlink.MAV_DATA_STREAM_EXTRA1),
    ("EXTRA2", mavlink.MAV_DATA_STREAM_EXTRA2),
    ("EXTRA3", mavlink.MAV_DATA_STREAM_EXTRA3),
    ("PARAMS", -1),
)
"""``SRn_<name>`` and the REQUEST_DATA_STREAM group it rates (PARAMS: none, the list goes out at once)."""
SR_LINKS = 4
"""SR0_ .. SR3_: links 3 and beyond share SR3_."""
SR_RATE_MAX_HZ = 50
"""ArduPilot's range of an SRn_ parameter (0 .. 50 Hz); a client asks faster with SET_MESSAGE_INTERVAL."""


@dataclass(frozen=True)
class LinkRates:
    """One link's default rates (Hz; 0: off). MAVProxy asks ArduCopter SITL for 4 Hz of every group: the same
    for position, attitude and the HUD, half of it for the sensors, the status and the battery."""

    raw_sens_hz: int = 2
    ext_stat_hz: int = 2
    rc_chan_hz: int = 0
    position_hz: int = 4
    extra1_hz: int = 4
    extra2_hz: int = 4
    extra3_hz: int = 2
    params_hz: int = 0


@dataclass(frozen=True)
class StreamRates:
    """The SRn_ parameters of every link set."""

    sr0: LinkRates = LinkRates()
    sr1: LinkRates = LinkRates()
    sr2: LinkRates = LinkRates()
    sr3: LinkRates = LinkRates()

    def for_link(self, link_id: int) -> LinkRates:
        return getattr(self, f"sr{min(link_id, SR_LINKS - 1)}")


def field_name(group: str) -> str:
    """The ``LinkRates`` field of an SRn_ group name."""
    return group.lower() + "_hz"


def default_intervals(rates: LinkRates) -> dict[int, int]:
    """Message -> interval (µs) that ``rates`` give (SYSTEM_TIME never: it is the lockstep marker)."""
    out: dict[int, int] = {}
    for group, stream_id in SR_GROUPS:
        hz = getattr(rates, field_name(group))
        for mid in DATA_STREAMS.get(stream_id, ()):
            if hz > 0 and mid != ID_SYSTEM_TIME:
                out[mid] = round(US_PER_S / hz)
    return out


assert [f.name for f in dataclasses.fields(LinkRates)] == [field_name(g) for g, _ in SR_GROUPS]


class StreamSchedule:
    """One link's message intervals (µs of simulation time) and when each is next due.

    Two layers: ``defaults`` (the link's SRn_ rates) and ``requested`` (what its client asked for; an interval
    <= 0 there is "off"); ``interval_us`` is the result. A message at interval T is due at the multiples of T,
    so streams at the telemetry rate (or a divisor of it) come out on the telemetry frames, and any rate is
    exact on average at the autopilot-period grid.
    """

    __slots__ = ("interval_us", "next_us", "earliest_us", "min_interval_us", "defaults", "requested")

    def __init__(self, min_interval_us: int, defaults: dict[int, int] | None = None, now_us: int = 0) -> None:
        self.min_interval_us = min_interval_us
        self.defaults: dict[int, int] = {}
        self.requested: dict[int, int] = {}
        self.interval_us: dict[int, int] = {}
        self.next_us: dict[int, int] = {}
        self.earliest_us = NO_EVENT_US
        self.set_defaults(defaults or {}, now_us)

    @property
    def active(self) -> bool:
        """The client asked for at least one stream that is on (the lockstep marker goes to such links)."""
        return any(iv > 0 for iv in self.requested.values())

    def set_interval(self, msg_id: int, interval_us: int, now_us: int) -> None:
        """The client asks for ``msg_id`` every ``interval_us`` (<= 0 stops it); intervals are at least one tick."""
        self.requested[msg_id] = int(interval_us)
        self._apply(msg_id, now_us)

    def reset_interval(self, msg_id: int, now_us: int) -> None:
        """Back to the default rate (the SRn_ one, or off)."""
        self.requested.pop(msg_id, None)
        self._apply(msg_id, now_us)

    def set_defaults(self, defaults: dict[int, int], now_us: int) -> None:
        """New SRn_ rates; the messages the client asked for keep their rates."""
        changed = set(self.defaults) | set(defaults)
        self.defaults = dict(defaults)
        for mid in sorted(changed):
            self._apply(mid, now_us)

    def _apply(self, msg_id: int, now_us: int) -> None:
        iv = self.requested.get(msg_id, self.defaults.get(msg_id, -1))
        if iv <= 0:
            self.interval_us.pop(msg_id, None)
            self.next_us.pop(msg_id, None)
        else:
            iv = max(iv, self.min_interval_us)
            self.interval_us[msg_id] = iv
            self.next_us[msg_id] = -(-now_us // iv) * iv
        self.earliest_us = min(self.next_us.values(), default=NO_EVENT_US)

    def due(self, now_us: int) -> list[int]:
        """Messages due at ``now_us`` (each is then scheduled for its next slot)."""
        if now_us < self.earliest_us:
            return []
        out = []
        nxt = self.next_us
        for mid, t in nxt.items():
            if t <= now_us:
                out.append(mid)
                iv = self.interval_us[mid]
                t += iv
                if t <= now_us:
                    t = (now_us // iv + 1) * iv
                nxt[mid] = t
        self.earliest_us = min(nxt.values(), default=NO_EVENT_US)
        return out
