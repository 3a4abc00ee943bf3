"""The companion's failsafe decisions, as pure logic: no sockets, no clocks (times are passed in).

- stale telemetry: no new LOCAL_POSITION_NED sample for more than ``stale_s`` of frame time (or of wall time
  when frames stop coming too) -> stop correcting and hold;
- estimator divergence: the estimate is not finite, or the payload estimate is further than ``zp_bound_m`` from
  the hanging position of the companion's own model for ``zp_bound_frames`` frames, or the median NIS over the
  last ``nis_window_frames`` frames exceeds ``nis_limit`` -> attenuation off;
- link: no autopilot HEARTBEAT for ``heartbeat_timeout_s`` (wall time in real time, the autopilot's frame time in
  lockstep, with ``lockstep_dead_man_s`` of wall time as the last resort), or SYSTEM_TIME going backwards by more
  than ``reboot_backstep_ms`` (the autopilot rebooted) -> reconnect (for at most ``link_wait_s``) or exit;
- take-over (``takeover``): what a companion started next to a vehicle that is already armed does (a restart);
- another commander (``companion.commander``): a target the autopilot holds that the companion did not send ->
  land (or hold, ``foreign_action``); a mode change it did not ask for -> passive; both end in exit 6.

Why a windowed NIS median and not the Kalman filter's own gate: the filter's assumed measurement noise is tiny
(the ``ideal`` profile), so single-frame NIS values of 10^3..10^4 are normal inside a gust; a median over 2 s
stays below 470 in every nominal case 1 flight (seeds 0-4, off/paper/improved, ideal and realistic sensors; the
payload estimate stays within 1.2 m of its hanging position there), and only a filter that has lost the
payload stays above 10^4.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import StrEnum

from companion.estimators import Estimate
from companion.model import NominalModel
from flightcore.units import MS_PER_S

LOCKSTEP_DEAD_MAN_S = 60.0
"""In lockstep, wall time without an autopilot HEARTBEAT after which it is gone whatever its clock says. In
lockstep the heartbeat timeout counts the autopilot's (simulated) time, which stops when either process is
starved or stopped; only a vehicle that is truly gone (killed, unplugged) is silent this long, since a lockstep
SITL repeats its HEARTBEAT every wall second while it waits for an answer."""


@dataclass(frozen=True)
class FailsafeParams:
    stale_s: float = 0.5
    """Age (s) of the latest position sample beyond which telemetry is stale."""
    heartbeat_timeout_s: float = 5.0
    """Time (s) without an autopilot HEARTBEAT that counts as a lost link (ArduPilot's FS_GCS_TIMEOUT): wall time
    in real time, the autopilot's frame time in lockstep (``companion.flight_state.heartbeat_silence``)."""
    lockstep_dead_man_s: float = LOCKSTEP_DEAD_MAN_S
    """In lockstep, wall time (s) without an autopilot HEARTBEAT that is a lost link whatever the frames say."""
    reboot_backstep_ms: int = 1000
    """SYSTEM_TIME going back by more than this (ms) is a reboot (loopback UDP does not reorder that much)."""
    nis_limit: float = 1.0e4
    """Median NIS over the window above which the estimator is declared diverged."""
    nis_window_frames: int = 200
    zp_bound_m: float = 2.0
    """Payload estimate further than this (m) from the model's hanging position: diverged (a 2 m stretch of a
    15 N/m attachment is a 30 N pull, far beyond anything the vehicle can do to a 0.44 kg payload)."""
    zp_bound_frames: int = 10
    link_wait_s: float = math.inf
    """Wall time (s) the companion waits for a lost autopilot to come back before it exits 3 (inf: for ever;
    ``exit_on_link_loss`` exits at once)."""
    guid_timeout_s: float = 0.2
    """GUID_TIMEOUT set on the autopilot for the flight (0: leave it). ArduCopter's 3 s default lets a dead
    companion's last target (its velocity and acceleration feed-forward) carry the vehicle for 3 s; at 50-100 Hz
    setpoints 0.2 s is 10-20 lost frames."""
    autopilot_land_s: float = 5.0
    """PLD_FS_GUID_TIME set on the autopilot: LAND after this long in GUIDED without a target (0: leave it).
    The SITL's own parameter; an autopilot without it is told nothing."""
    foreign_target_m: float = 2.0
    """A target the autopilot reports holding (POSITION_TARGET_LOCAL_NED) this far from every target sent in the
    last second is another system's (``companion.commander``; 0: not checked)."""
    foreign_action: str = "land"
    """What the companion does then: ``land`` now, or ``hold`` (law off, hold, LAND at the land time)."""


def position_stale(frame_s: float, pos_t_s: float, stale_s: float) -> bool:
    """Whether the latest position sample (time ``pos_t_s``) is too old at frame time ``frame_s``."""
    return not math.isfinite(pos_t_s) or frame_s - pos_t_s > stale_s


class DivergenceMonitor:
    """Watches the estimates; ``update`` returns the reason the first time the estimator is declared diverged."""

    def __init__(self, params: FailsafeParams, model: NominalModel) -> None:
        self.p = params
        self.hang_m = model.rest_length_m + model.sag_m
        self._nis: deque[float] = deque(maxlen=max(1, params.nis_window_frames))
        self._far = 0
        self.tripped = False
        self.reason = ""

    def update(self, est: Estimate | None) -> str | None:
        if est is None or self.tripped:
            return None
        reason = None
        if not all(math.isfinite(v) for v in (est.zp_m, est.vzp_m_s, est.z_m)):
            reason = "estimate not finite"
        else:
            dev = est.zp_m - (est.z_m - self.hang_m)
            self._far = self._far + 1 if abs(dev) > self.p.zp_bound_m else 0
            if self._far >= self.p.zp_bound_frames:
                reason = f"payload estimate {dev:+.2f} m from its hanging position (bound {self.p.zp_bound_m} m)"
            if math.isfinite(est.nis):
                self._nis.append(est.nis)
            if reason is None and len(self._nis) == self._nis.maxlen:
                med = sorted(self._nis)[len(self._nis) // 2]
                if med > self.p.nis_limit:
                    reason = f"median NIS {med:.0f} over {len(self._nis)} frames above {self.p.nis_limit:g}"
        if reason is not None:
            self.tripped, self.reason = True, reason
        return reason


class LinkWatch:
    """Heartbeat ages (wall and autopilot time) and reboot detection on the autopilot's messages (times passed in).

    A HEARTBEAT carries no time of its own: its wall time is its arrival (``heartbeat``, also while a request
    waits), its autopilot time that of the first frame handled after it (``heartbeat_in_order``, when the daemon
    handles it among the frames)."""

    def __init__(self, params: FailsafeParams) -> None:
        self.p = params
        self.last_heartbeat_s: float | None = None
        self.last_heartbeat_ms: int | None = None
        """Autopilot time (frame ms) of the latest HEARTBEAT (None: no frame after it yet)."""
        self._heartbeat_pending = False
        self.last_frame_ms: int | None = None

    def heartbeat(self, wall_s: float) -> None:
        self.last_heartbeat_s = wall_s

    def heartbeat_in_order(self) -> None:
        """The daemon handles a HEARTBEAT: the next frame gives its autopilot time."""
        self._heartbeat_pending = True

    def frame(self, frame_ms: int) -> bool:
        """Record a SYSTEM_TIME; True if it went backwards (a reboot)."""
        back = self.last_frame_ms is not None and frame_ms + self.p.reboot_backstep_ms < self.last_frame_ms
        self.last_frame_ms = frame_ms
        if self._heartbeat_pending:
            self.last_heartbeat_ms, self._heartbeat_pending = frame_ms, False
        return back

    def heartbeat_age_s(self, wall_s: float) -> float | None:
        """Wall time since the latest HEARTBEAT (None: none yet)."""
        return None if self.last_heartbeat_s is None else wall_s - self.last_heartbeat_s

    def heartbeat_age_frame_s(self) -> float | None:
        """Autopilot time since the latest HEARTBEAT: frames since it, in seconds (None: unknown yet)."""
        if self.last_heartbeat_ms is None or self.last_frame_ms is None:
            return None
        return (self.last_frame_ms - self.last_heartbeat_ms) / MS_PER_S

    def lost(self, wall_s: float) -> bool:
        """Real-time rule only (no lockstep): ``heartbeat_timeout_s`` of wall time."""
        age = self.heartbeat_age_s(wall_s)
        return age is not None and age > self.p.heartbeat_timeout_s

    def reset(self) -> None:
        self.last_heartbeat_s = None
        self.last_heartbeat_ms = None
        self._heartbeat_pending = False
        self.last_frame_ms = None


class Takeover(StrEnum):
    """What a companion that (re)starts does with the vehicle it finds (``takeover``)."""

    FLY = "fly"
    """Disarmed: fly the mission from the ground."""
    GROUNDED = "grounded"
    """Disarmed after an interrupted flight of this log (the autopilot's failsafe landed it): do not fly again
    unless told (``--resume``); exit 4, and the log keeps the fact for the next start."""
    REFUSE = "refuse"
    """Armed on the ground: someone else is about to fly it; exit 4."""
    HOLD = "hold"
    """In the air in GUIDED, the mission clock known and before the land time: hold position (law off), LAND at
    the mission's land time. The mission is never resumed (the vehicle has drifted, the estimator restarts)."""
    LAND = "land"
    """In the air in GUIDED without a mission clock, or past the land time: LAND now."""
    LANDING = "landing"
    """Already in LAND past the mission's land time (our own landing): wait for the disarm, exit 0."""
    PASSIVE = "passive"
    """Any other mode in the air: the pilot has it; no commands, exit 5 at the disarm."""


def takeover(armed: bool, in_air: bool, guided: bool, land_mode: bool, t_m: float | None,
             land_time_s: float) -> Takeover:
    """The take-over decision; ``t_m`` is the mission time from an interrupted log (None: unknown)."""
    if not armed:
        return Takeover.FLY
    if not in_air:
        return Takeover.REFUSE
    past_land = t_m is not None and t_m >= land_time_s
    if guided:
        return Takeover.HOLD if t_m is not None and not past_land else Takeover.LAND
    if land_mode and past_land:
        return Takeover.LANDING
    return Takeover.PASSIVE
