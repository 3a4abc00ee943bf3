"""The autopilot session: who the autopilot is, how to talk to it, and what to put back when we leave.

Trust and addressing: the autopilot is the system/component of the first autopilot HEARTBEAT, at the address it
came from, and with signing on the signature's link id too (the autopilot's channel towards us). Messages with
its ids from any other address, or signed for another of its links, are counted (``spoofed_messages``) and
ignored; the address only changes while the link is lost (an autopilot restarted on another port), and then
only to a HEARTBEAT of the same link id: a peer without the key that relays what the autopilot signed for
another link (a ground-station port it bound) never becomes our autopilot. Messages of any other system are
counted as ``foreign_messages``.

Protocol: COMMAND_LONG -> COMMAND_ACK and PARAM_REQUEST_READ / PARAM_SET -> PARAM_VALUE, each sent again after
``REQUEST_TIMEOUT_S`` up to ``REQUEST_RETRIES`` times; whatever else arrives meanwhile is kept in ``backlog`` for
the daemon. Parameters set for the flight are remembered and restored by ``restore_params``. Our own HEARTBEAT
goes out once per ``HEARTBEAT_PERIOD_S`` (``heartbeat_due``, ``send_heartbeat``): the autopilot's GCS failsafe
watches it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

from companion import mavlink_io as mio
from companion.failsafe import FailsafeParams, LinkWatch
from companion.mavlink_io import MavlinkLink, mavlink
from companion.model import PUBLISHED_PARAMS, AutopilotModel

REQUEST_TIMEOUT_S = 1.0
REQUEST_RETRIES = 3
HEARTBEAT_PERIOD_S = 1.0
HEARTBEAT_LATE_PERIODS = 2.0
"""A HEARTBEAT this many periods after the last one restarts the schedule (rather than catching up)."""
PARAM_THRUST_MAX = "MOT_THST_MAX_N"
PARAM_SPEED_UP = "WPNAV_SPEED_UP"
PARAM_GUID_TIMEOUT = "GUID_TIMEOUT"
PARAM_FS_LAND = "PLD_FS_GUID_TIME"
PARAM_TOL = 1e-6
SPEED_TOL_CM_S = 1e-3
NOT_AUTOPILOTS = frozenset({mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER})
STREAMS = (
    mavlink.MAVLINK_MSG_ID_ATTITUDE,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink.MAVLINK_MSG_ID_HIGHRES_IMU,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME,
)
"""Requested in this order: SYSTEM_TIME last, so it closes each frame (the lockstep SITL forces that anyway)."""
TARGET_REPORT = mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED
TARGET_REPORT_HZ = 10.0
"""The target the autopilot holds, requested at this rate for ``companion.commander`` (ArduCopter streams it in
GUIDED); not requested when that check is off."""
GUIDED = mavlink.COPTER_MODE_GUIDED

Note = Callable[[str, str], None]
"""Log an event: (text, level)."""


class AutopilotSession:
    """The trusted autopilot on ``link``: its ids and address, requests to it, parameters to restore.

    ``following`` says whether the autopilot's address may move (the link is lost); ``stopping`` whether a
    request should give up (a signal came); ``note`` logs an event."""

    def __init__(
        self,
        link: MavlinkLink,
        fs: FailsafeParams,
        ids: tuple[int, int],
        clock: Callable[[], float],
        following: Callable[[], bool],
        stopping: Callable[[], bool],
        note: Note,
    ) -> None:
        self.link = link
        self.ids = ids
        """Our own system and component ids."""
        self.clock = clock
        self.following = following
        self.stopping = stopping
        self.note = note
        self.watch = LinkWatch(fs)
        self.ap: tuple[int, int] | None = None
        self.ap_addr: tuple[str, int] | None = None
        """Where the autopilot's first HEARTBEAT came from: its messages from anywhere else are spoofed (the
        address changes only while the link is lost, to the address of the heartbeat that ends the loss)."""
        self.ap_link_id: int | None = None
        """With signing: the link id the autopilot's first HEARTBEAT was signed with (``rx_link_id``); fixed."""
        self.foreign_messages = 0
        self.spoofed_messages = 0
        self.backlog: list[Any] = []
        """Messages received while a request waited, for the daemon to handle next."""
        self.speed_up_orig: float | None = None
        self.speed_up_set = False
        self.param_orig: dict[str, float] = {}
        """Autopilot parameters set for the flight, with the values to restore after it."""
        self._hb_sent_s = -math.inf

    # ------------------------------------------------------------------ trust
    def receive(self, timeout_s: float) -> list[Any]:
        """Poll the link; heartbeat bookkeeping happens on arrival (also while a request waits)."""
        msgs = self.link.poll(timeout_s)
        for m in msgs:
            if m.get_type() != "HEARTBEAT":
                continue
            ids = (m.get_srcSystem(), m.get_srcComponent())
            addr = getattr(m, "rx_addr", None)
            link_id = getattr(m, "rx_link_id", None)
            if self.ap is None and m.type not in NOT_AUTOPILOTS and m.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
                self.ap, self.ap_addr, self.ap_link_id = ids, addr, link_id
            if self.ap != ids or link_id != self.ap_link_id:
                continue  # another system, or the autopilot's packets for another link (relayed: spoofed)
            if addr != self.ap_addr:
                if not self.following():
                    continue  # spoofed (counted when screened)
                self.note(f"autopilot heartbeat from {addr} (was {self.ap_addr}): following it", "warning")
                self.ap_addr = addr
            self.watch.heartbeat(self.clock())
            if self.link.endpoint.kind == "udpin":
                self.link.peer = addr
        return msgs

    def from_autopilot(self, m: Any) -> bool:
        return (
            self.ap is not None
            and (m.get_srcSystem(), m.get_srcComponent()) == self.ap
            and getattr(m, "rx_addr", None) == self.ap_addr
            and getattr(m, "rx_link_id", None) == self.ap_link_id
        )

    def screen(self, m: Any) -> bool:
        """Whether ``m`` is the trusted autopilot's; anything else is counted (once there is an autopilot)."""
        if self.from_autopilot(m):
            return True
        if self.ap is None:
            return False  # nobody to compare with yet
        if (m.get_srcSystem(), m.get_srcComponent()) == self.ap:
            self.spoofed_messages += 1
        else:
            self.foreign_messages += 1
        return False

    def target_ids(self) -> tuple[int, int]:
        assert self.ap is not None
        return self.ap

    # ------------------------------------------------------------------ our heartbeat
    def heartbeat_due(self, wall: float) -> bool:
        return self.link.peer is not None and wall - self._hb_sent_s >= HEARTBEAT_PERIOD_S

    def send_heartbeat(self, wall: float) -> None:
        """One HEARTBEAT; the next is due a period after this one was (not after it went): no drift below 1 Hz."""
        if self.link.send(mio.heartbeat()):
            late = wall - self._hb_sent_s > HEARTBEAT_LATE_PERIODS * HEARTBEAT_PERIOD_S
            self._hb_sent_s = wall if late else self._hb_sent_s + HEARTBEAT_PERIOD_S

    # ------------------------------------------------------------------ requests (synchronous)
    def request(self, msg: Any, match: Callable[[Any], bool], timeout_s: float = REQUEST_TIMEOUT_S) -> Any | None:
        """Send ``msg`` (again after each timeout) until a message satisfying ``match`` comes; others are kept."""
        for _ in range(REQUEST_RETRIES):
            self.link.send(msg)
            deadline = self.clock() + timeout_s
            while not self.stopping():
                left = deadline - self.clock()
                if left <= 0.0:
                    break
                msgs = self.receive(left)
                for i, m in enumerate(msgs):
                    if self.from_autopilot(m) and match(m):
                        self.backlog.extend(msgs[i + 1 :])
                        return m
                    self.backlog.append(m)
        return None

    def command(self, cmd: int, *params: float) -> int | None:
        """COMMAND_LONG to the autopilot; its MAV_RESULT (None: no COMMAND_ACK)."""
        ack = self.request(
            mio.command_long(*self.target_ids(), cmd, *params),
            lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd and self._for_us(m),
        )
        return None if ack is None else int(ack.result)

    def _for_us(self, m: Any) -> bool:
        """A reply addressed to us (or to nobody in particular): not the ACK of someone else's command."""
        system, component = getattr(m, "target_system", 0), getattr(m, "target_component", 0)
        return system in (0, self.ids[0]) and component in (0, self.ids[1])

    def _param_request(self, msg: Any, name: str) -> float | None:
        pv = self.request(msg, lambda m: m.get_type() == "PARAM_VALUE" and mio.param_name(m) == name)
        return None if pv is None else float(pv.param_value)

    def read_param(self, name: str) -> float | None:
        return self._param_request(mio.param_request_read(*self.target_ids(), name), name)

    def set_param(self, name: str, value: float) -> float | None:
        return self._param_request(mio.param_set(*self.target_ids(), name, value), name)

    # ------------------------------------------------------------------ parameters for the flight
    def flight_param(self, name: str, value: float, why: str) -> None:
        """Set an autopilot parameter for the flight (``value`` 0: leave it), remembering what to restore."""
        if value <= 0.0:
            return
        orig = self.read_param(name)
        if orig is None:
            self.note(f"autopilot has no {name}: left as it is", "info")
            return
        if abs(orig - value) <= PARAM_TOL:
            return
        got = self.set_param(name, value)
        if got is None or abs(got - value) > PARAM_TOL:
            self.note(f"{name} {orig:g} -> {value:g} refused (now {got})", "warning")
            return
        self.param_orig.setdefault(name, orig)
        self.note(f"{name} {orig:g} -> {value:g} {why}", "info")

    def climb_speed(self, want_cm_s: float) -> None:
        """WPNAV_SPEED_UP := the mission's climb speed for a take-off handover (restored after the flight)."""
        if self.speed_up_orig is None or abs(self.speed_up_orig - want_cm_s) <= SPEED_TOL_CM_S:
            return
        got = self.set_param(PARAM_SPEED_UP, want_cm_s)
        self.speed_up_set = got is not None
        self.note(f"{PARAM_SPEED_UP} {self.speed_up_orig:g} -> {got} cm/s (the mission's climb speed)", "info")

    def restore_params(self) -> None:
        """Put back every autopilot parameter set for the flight."""
        if self.speed_up_set and self.speed_up_orig is not None:
            self.set_param(PARAM_SPEED_UP, self.speed_up_orig)
            self.speed_up_set = False
        for name, v in self.param_orig.items():
            self.set_param(name, v)
        self.param_orig.clear()

    # ------------------------------------------------------------------ the flight's commands
    def prepare(self, rate_hz: float, handover: bool, fs: FailsafeParams, thrust_max_n: float) -> float:
        """Setup: the thrust normalisation (returned: MOT_THST_MAX_N, else ``thrust_max_n``), WPNAV_SPEED_UP for
        a handover, the flight's failsafe parameters and the telemetry streams at ``rate_hz``."""
        v = self.read_param(PARAM_THRUST_MAX)
        if v is not None and math.isfinite(v) and v > 0.0:
            thrust_max_n = v
            self.note(f"{PARAM_THRUST_MAX} = {v:g} N", "info")
        else:
            self.note(f"no {PARAM_THRUST_MAX} from the autopilot: thrust normalised by the config's "
                      f"thrust_max_n = {thrust_max_n:g} N", "warning")
        if handover:
            self.speed_up_orig = self.read_param(PARAM_SPEED_UP)
        self.flight_param(PARAM_GUID_TIMEOUT, fs.guid_timeout_s, "s: a dead companion's last target stops soon")
        self.flight_param(PARAM_FS_LAND, fs.autopilot_land_s, "s without targets: the autopilot lands")
        for mid in STREAMS:
            if mid == mavlink.MAVLINK_MSG_ID_SYSTEM_TIME and fs.foreign_target_m > 0.0:
                self._stream(TARGET_REPORT, TARGET_REPORT_HZ)
            self._stream(mid, rate_hz)
        return thrust_max_n

    def autopilot_model(self, declared: AutopilotModel) -> AutopilotModel:
        """The vehicle file's autopilot with the autopilot's own published vertical-loop parameters (an
        ``arducopter`` one: ``model.PUBLISHED_PARAMS``): the law must model the cascade it commands, not the one
        its user wrote down. Each one differing from the file is logged; one not published keeps the file's value;
        values out of range keep the file's whole set. ``smc``: nothing is read."""
        if declared.kind != "arducopter":
            return declared
        got: dict[str, float] = {}
        missing, differ = [], []
        for name in PUBLISHED_PARAMS:
            v = self.read_param(name)
            want = getattr(declared, name)
            if v is None or not math.isfinite(v):
                missing.append(name)
                continue
            got[name] = v
            if abs(v - want) > PARAM_TOL * max(1.0, abs(want)):
                differ.append(f"{name} {v:g} (vehicle file {want:g})")
        if missing:
            self.note(f"autopilot has no {', '.join(missing)}: the vehicle file's value(s) assumed", "warning")
        try:
            ap = dataclasses.replace(declared, **got)
        except ValueError as exc:
            self.note(f"autopilot's vertical-loop parameters unusable ({exc}): the vehicle file's kept", "warning")
            return declared
        if differ:
            self.note(f"autopilot's {', '.join(differ)}: flying with the autopilot's", "warning")
        elif got:
            self.note(f"autopilot's {', '.join(got)} as the vehicle file says", "info")
        return ap

    def _stream(self, mid: int, rate_hz: float) -> None:
        r = self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, mio.message_interval_us(rate_hz))
        if r != mavlink.MAV_RESULT_ACCEPTED:
            self.note(f"stream {mavlink.mavlink_map[mid].msgname} at {rate_hz:g} Hz refused (result {r})", "warning")

    def take_off(self, alt_m: float, taking_off: Callable[[], bool]) -> tuple[str | None, int | None]:
        """GUIDED, arm, take-off to ``alt_m``: the first step refused and its result, or (None, ACCEPTED).

        ``taking_off`` says whether the vehicle is already climbing: a take-off whose first ACK was lost is
        refused when sent again, and counts as accepted."""
        steps = (
            ("GUIDED", mavlink.MAV_CMD_DO_SET_MODE, (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)),
            ("arm", mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,)),
            ("take-off", mavlink.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, alt_m)),
        )
        r: int | None = mavlink.MAV_RESULT_ACCEPTED
        for name, cmd, params in steps:
            r = self.command(cmd, *params)
            if r != mavlink.MAV_RESULT_ACCEPTED and cmd == mavlink.MAV_CMD_NAV_TAKEOFF and taking_off():
                self.note(f"take-off answered {r}, but the vehicle is taking off: its first ACK was lost", "warning")
                r = mavlink.MAV_RESULT_ACCEPTED
            if r != mavlink.MAV_RESULT_ACCEPTED:
                return name, r
        return None, r

    def land(self) -> int | None:
        """MAV_CMD_NAV_LAND, else mode LAND; the last result."""
        r = self.command(mavlink.MAV_CMD_NAV_LAND)
        if r != mavlink.MAV_RESULT_ACCEPTED:
            r = self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                             mavlink.COPTER_MODE_LAND)
        return r
