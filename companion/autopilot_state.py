"""What the trusted autopilot last reported: its latest samples, armed and mode, whether it runs in lockstep.

The daemon hands each screened message of the autopilot here before it decides anything. A non-finite sample is
counted and dropped (it never reaches the estimator); the wall time of the latest new position is kept for the
staleness check when frames stop coming. Nothing here decides: ``companion.flight_state`` does, from these.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from companion import mavlink_io as mio
from companion.mavlink_io import mavlink
from flightcore.records import Telemetry
from flightcore.wire.protocol import LOCKSTEP_OFF_TEXT, LOCKSTEP_ON_TEXT

IN_AIR_STATES = frozenset({mavlink.MAV_LANDED_STATE_TAKEOFF, mavlink.MAV_LANDED_STATE_IN_AIR})


def airborne(ext_state: Any | None) -> bool:
    """Whether an EXTENDED_SYS_STATE (None: none yet) says taking off or in the air."""
    return ext_state is not None and ext_state.landed_state in IN_AIR_STATES


class AutopilotState:
    """The autopilot's latest reports (empty until the first ones come)."""

    def __init__(self) -> None:
        self.latest: dict[str, Any] = {}
        """The latest sample of each telemetry stream and EXTENDED_SYS_STATE."""
        self.non_finite_samples = 0
        self.last_pos_wall: float | None = None
        """Wall time the latest new LOCAL_POSITION_NED came (None: none yet)."""
        self.armed = False
        self.mode: int | None = None
        self.lockstep = False

    def sample(self, m: Any, clock: Callable[[], float]) -> None:
        """Keep a state sample (a type of ``mio.STATE_TYPES``); a new position is stamped with ``clock``."""
        if not mio.sample_is_finite(m):
            self.non_finite_samples += 1
            return
        t = m.get_type()
        if t == "LOCAL_POSITION_NED":
            prev = self.latest.get(t)
            if prev is None or m.time_boot_ms != prev.time_boot_ms:
                self.last_pos_wall = clock()
        self.latest[t] = m

    def heartbeat(self, m: Any) -> None:
        self.armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        self.mode = int(m.custom_mode)

    def statustext(self, text: str) -> bool | None:
        """Follow the lockstep announcements: the new lockstep if ``text`` is one, else None."""
        if text in (LOCKSTEP_ON_TEXT, LOCKSTEP_OFF_TEXT):
            self.lockstep = text == LOCKSTEP_ON_TEXT
            return self.lockstep
        return None

    @property
    def guided(self) -> bool:
        return self.mode == mavlink.COPTER_MODE_GUIDED

    def missing_streams(self) -> tuple[str, ...]:
        return tuple(t for t in mio.TELEMETRY_TYPES if t not in self.latest)

    def in_air(self) -> bool:
        return airborne(self.latest.get("EXTENDED_SYS_STATE"))

    def position_age_s(self, wall: float) -> float | None:
        """Wall time since the latest new position (None: none yet)."""
        return None if self.last_pos_wall is None else wall - self.last_pos_wall

    def telemetry(self, frame_ms: int, thrust_max_n: float) -> Telemetry:
        """The pipeline's input for frame ``frame_ms`` from the latest samples."""
        return mio.telemetry_from(frame_ms, self.latest, thrust_max_n)
