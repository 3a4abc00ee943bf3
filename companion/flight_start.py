"""How a flight starts: the take-off from the ground, or the take-over of a vehicle found armed (a restart).

Both run on the frame that ends the sync (a lockstep SITL waits for our answer meanwhile) and come back to
``companion.flight_state`` as an observation: ``TakeoffAnswered``, or ``TakeoverSeen`` with the decision of
``companion.failsafe.takeover``. A take-over continues the mission clock of an interrupted log of the same mission
when there is one (``PreviousRun``); the mission itself is never resumed, only held, landed or left alone.
"""

from __future__ import annotations

from companion import mavlink_io as mio
from companion.autopilot_state import IN_AIR_STATES, AutopilotState, airborne
from companion.failsafe import Takeover, takeover
from companion.flight_state import TakeoffAnswered, TakeoverSeen
from companion.flightlog import GroundedRecord, JsonlLog
from companion.mavlink_io import mavlink
from companion.plan import FlightPlan
from companion.session import AutopilotSession
from flightcore.units import CM_PER_M

ADOPT_ALTITUDE_M = 0.5
"""Without EXTENDED_SYS_STATE, an armed vehicle this high above home counts as flying (take-over)."""


class FlightStart:
    """The start of ``plan``'s flight with ``session``'s autopilot; ``previous``: an interrupted log to continue."""

    def __init__(self, plan: FlightPlan, session: AutopilotSession, log: JsonlLog, resume: bool = False) -> None:
        self.plan = plan
        self.session = session
        self.log = log
        self.previous = log.previous
        self.resume = resume
        """``--resume``: fly even after an interrupted flight that the autopilot landed."""
        self.takeoff_cmd_ms: int | None = None
        """The frame the take-off was accepted on (its deadline and the mission clock run from it)."""
        self.adopted: Takeover | None = None
        """What was decided for a vehicle found armed (None: no take-over)."""

    # ------------------------------------------------------------------ take-off
    def take_off(self, ms: int, ap: AutopilotState) -> TakeoffAnswered | TakeoverSeen:
        """GUIDED, arm, take off on frame ``ms``; or, on the ground after an interrupted flight, refuse to (with
        a ``grounded`` record that the next start reads too) unless ``resume``."""
        if self.previous is not None and self.previous.flew and not self.resume:
            self.adopted = Takeover.GROUNDED
            self.log.write(GroundedRecord(ms, "interrupted flight, vehicle on the ground: start with --resume"))
            return TakeoverSeen(Takeover.GROUNDED)
        plan, s = self.plan, self.session
        if plan.handover_s > 0.0:
            s.climb_speed(plan.climb_speed_m_s * CM_PER_M)
        refused, r = s.take_off(plan.takeoff_alt_m, lambda: self._taking_off(ap))
        if refused is not None:
            return TakeoffAnswered(refused, r)
        # the take-off deadline runs from the frame the take-off was accepted on: frames queued while lost
        # commands were retried are older than that
        queued = [int(m.time_boot_ms) for m in s.backlog if m.get_type() == "SYSTEM_TIME"]
        self.takeoff_cmd_ms = max([ms, *queued])
        return TakeoffAnswered(None)

    def _taking_off(self, ap: AutopilotState) -> bool:
        """Whether the latest EXTENDED_SYS_STATE (handled or still queued) says the vehicle is taking off or up."""
        s = self.session
        states = [m for m in s.backlog if m.get_type() == "EXTENDED_SYS_STATE" and s.from_autopilot(m)]
        return airborne(states[-1]) if states else ap.in_air()

    def since_takeoff_s(self, ms: int) -> float:
        """Frame time from the accepted take-off to frame ``ms`` (0 before it)."""
        return 0.0 if self.takeoff_cmd_ms is None else (ms - self.takeoff_cmd_ms) / mio.MS_PER_S

    def mission_t0(self, prev_frame_ms: int | None) -> int:
        """Mission time zero once in the air: the frame before the first one in the air, else the take-off's."""
        assert self.takeoff_cmd_ms is not None
        return prev_frame_ms if prev_frame_ms is not None else self.takeoff_cmd_ms

    # ------------------------------------------------------------------ take-over
    def mission_clock(self, ms: int) -> int | None:
        """Mission time zero from an interrupted log of this mission, if frame ``ms`` is later than its last."""
        return None if self.previous is None else self.previous.mission_clock(self.plan.mission.source, ms)

    def take_over(self, ms: int, ap: AutopilotState) -> tuple[TakeoverSeen, float | None]:
        """Started next to an armed vehicle: the decision, and the mission time of frame ``ms`` (None: unknown)."""
        t0 = self.mission_clock(ms)
        t_m = None if t0 is None else (ms - t0) / mio.MS_PER_S
        self.adopted = takeover(ap.armed, self._flying(ap), ap.guided, ap.mode == mavlink.COPTER_MODE_LAND, t_m,
                                self.plan.land_time_s)
        return TakeoverSeen(self.adopted), t_m

    @staticmethod
    def _flying(ap: AutopilotState) -> bool:
        st = ap.latest.get("EXTENDED_SYS_STATE")
        if st is not None:
            return st.landed_state in (*IN_AIR_STATES, mavlink.MAV_LANDED_STATE_LANDING)
        lp = ap.latest.get("LOCAL_POSITION_NED")
        return lp is not None and -lp.z > ADOPT_ALTITUDE_M

    def adoption(self, ms: int, t_m: float, ap: AutopilotState) -> tuple[str, int | None]:
        """The warning for the vehicle found flying, and its mission time zero from the interrupted log (None:
        unknown)."""
        assert self.adopted is not None
        t0 = self.mission_clock(ms)
        clock = "unknown" if t0 is None else f"t = {t_m:.2f} s (mission time zero {t0} ms, from the log)"
        return f"vehicle already flying (mode {ap.mode}), mission clock {clock}: {self.adopted.value}", t0
