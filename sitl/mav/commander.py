"""One commander at a time in GUIDED: who may send targets and mode/arm commands while a companion flies.

ArduPilot accepts GUIDED targets and mode changes from any system on any link (``SYSID_ENFORCE`` / the newer
``MAV_OPTIONS`` bit restrict a link to the ground station of ``SYSID_MYGCS``, now ``MAV_GCS_SYSID``, and are off by
default), so a second ground station can fight a companion target for target. This SITL's rule (``PLD_CMD_LOCK``
1, the default):

- the first system that, in GUIDED, has a mode change to GUIDED, an arming, a take-off or a target accepted
  *claims* GUIDED; the claim ends when the mode changes (whoever changes it, the vehicle's own failsafes too)
  or the vehicle disarms;
- while the claim holds, GUIDED targets (SET_POSITION_TARGET_LOCAL_NED and _GLOBAL_INT) and the mode, arm and
  GUIDED commands (SET_MODE, COMMAND_LONG/INT DO_SET_MODE, COMPONENT_ARM_DISARM, NAV_TAKEOFF, NAV_LAND,
  NAV_RETURN_TO_LAUNCH, NAV_LOITER_UNLIM, MISSION_START, DO_REPOSITION, DO_CHANGE_SPEED, CONDITION_YAW) of every
  other system id are refused: a COMMAND_ACK ``MAV_RESULT_DENIED`` where the message has one, and a STATUSTEXT
  at most once a second (a MISSION_ITEM "fly to", ``current`` 2, is not checked);
- except the ground station named by ``SYSID_MYGCS`` (255, ArduPilot's default): it may always take over by a
  mode change (SET_MODE, DO_SET_MODE, NAV_LAND, NAV_RETURN_TO_LAUNCH, NAV_LOITER_UNLIM, MISSION_START) or a
  disarm; the mode change ends the claim (and in GUIDED, the taker holds the new one), so the companion's targets
  are refused from then on (and ignored outside GUIDED).

Pure logic on the sender's system id and the vehicle's mode and arming; ``epoch`` (bumped by ``Copter`` on
each mode change and disarm) tells a claim that outlived its GUIDED session.
"""

from __future__ import annotations

from dataclasses import dataclass

from flightcore.units import US_PER_S
from flightcore.wire import mavlink

LOCKED_COMMANDS = frozenset(
    {
        mavlink.MAV_CMD_DO_SET_MODE,
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
        mavlink.MAV_CMD_NAV_TAKEOFF,
        mavlink.MAV_CMD_NAV_LAND,
        mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
        mavlink.MAV_CMD_NAV_LOITER_UNLIM,
        mavlink.MAV_CMD_MISSION_START,
        mavlink.MAV_CMD_DO_REPOSITION,
        mavlink.MAV_CMD_DO_CHANGE_SPEED,
        mavlink.MAV_CMD_CONDITION_YAW,
    }
)
"""Commands that only the commander (or ``SYSID_MYGCS``, for a take-over) may send while GUIDED is claimed."""
TAKEOVER_COMMANDS = frozenset(
    {mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
     mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_NAV_LOITER_UNLIM, mavlink.MAV_CMD_MISSION_START}
)  # fmt: skip
"""What ``SYSID_MYGCS`` may always send: a mode change (LAND, RTL, LOITER, AUTO by MISSION_START too), arm/disarm
(in the air a disarm needs force)."""
SET_MODE_MESSAGE = mavlink.MAVLINK_MSG_ID_SET_MODE
"""SET_MODE counts as a mode command (acked with this id as the command)."""
TARGET = -1
"""The ``command`` of a GUIDED target in ``CommanderLock.allowed``."""
REFUSE_TEXT_PERIOD_US = US_PER_S
"""At most one STATUSTEXT per second about refused commanders."""


@dataclass(frozen=True, slots=True)
class Claim:
    """The system that commands GUIDED, and the vehicle's mode/arming epoch it claimed it in."""

    sysid: int
    epoch: int


class CommanderLock:
    """The GUIDED claim and the refusals it caused (counted, reported by a rate-limited STATUSTEXT)."""

    def __init__(self) -> None:
        self.claim: Claim | None = None
        self.refused = 0
        self.last_refused_sysid: int | None = None
        self._text_us = -REFUSE_TEXT_PERIOD_US

    def holder(self, guided: bool, epoch: int) -> int | None:
        """The system id that holds GUIDED now (None: nobody; a claim of another epoch or mode has lapsed)."""
        c = self.claim
        if c is None or not guided or c.epoch != epoch:
            self.claim = None
            return None
        return c.sysid

    def allowed(self, sysid: int, command: int, guided: bool, epoch: int, enabled: bool, my_gcs: int) -> bool:
        """Whether ``sysid`` may send ``command`` (a MAV_CMD, ``SET_MODE_MESSAGE`` or ``TARGET``) now."""
        if not enabled:
            return True
        holder = self.holder(guided, epoch)
        if holder is None or holder == sysid:
            return True
        if command == TARGET:
            return False
        mode_cmd = command == SET_MODE_MESSAGE or command in TAKEOVER_COMMANDS
        return sysid == my_gcs and mode_cmd

    def accepted(self, sysid: int, guided: bool, epoch: int) -> None:
        """A command or target of ``sysid`` was accepted (``guided``, ``epoch``: after it): claim GUIDED if free."""
        if guided and self.holder(guided, epoch) is None:
            self.claim = Claim(sysid, epoch)

    def refuse(self, sysid: int, now_us: int) -> str | None:
        """Count a refusal; the STATUSTEXT to send (None: one went out less than a second ago)."""
        self.refused += 1
        self.last_refused_sysid = sysid
        if now_us - self._text_us < REFUSE_TEXT_PERIOD_US:
            return None
        self._text_us = now_us
        holder = "?" if self.claim is None else self.claim.sysid
        return f"Commander: sysid {sysid} refused, GUIDED held by {holder} ({self.refused})"
