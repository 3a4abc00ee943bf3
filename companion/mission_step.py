"""A frame of the mission or the hold: the pipeline, the target (or the hold) sent, the frame's log record.

``companion.flight_state`` decides what a frame releases (``MissionFrame``: a target, the hold, the landing or just
the lockstep answer); this module gathers what that decision needs and carries it out. It owns the state that
outlives a frame: the mission clock, the last fresh position (where a hold holds), the law in use (off for good
once the estimator diverges or the telemetry goes stale; the estimator keeps running, logged and scored) and the
count of targets sent.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from companion import mavlink_io as mio
from companion.commander import CommanderParams, ForeignTargetWatch
from companion.failsafe import DivergenceMonitor, FailsafeParams, position_stale
from companion.flight_state import EXIT_TAKEN_OVER, Action, Limits, MissionFrame, Phase, transition
from companion.flightlog import FrameRecord, JsonlLog
from companion.laws import OffLaw
from companion.mavlink_io import MavlinkLink, mavlink
from companion.pipeline import CompanionPipeline
from companion.plan import FlightPlan
from companion.session import AutopilotSession
from companion.stats import LatencyStats
from flightcore.frames import ned_to_world
from flightcore.records import Target, Telemetry

Notify = Callable[[str, str, int | None], None]
"""Log an event: (text, level, the STATUSTEXT severity to send it to the autopilot with, or None)."""

MISSION_PHASES = frozenset({Phase.MISSION, Phase.HOLD})
"""Where every target the autopilot holds is the companion's own."""
SENT = {Action.LAND: "land", Action.SEND_HOLD: "hold", Action.SEND_TARGET: "target", Action.ANSWER: "answer"}
"""The ``sent`` of a frame record for the action that released the frame."""


class MissionStep:
    """The mission's frames through ``pipeline`` to ``session``'s autopilot; ``land(ms)`` lands on frame ``ms``."""

    def __init__(
        self,
        plan: FlightPlan,
        fs: FailsafeParams,
        limits: Limits,
        pipeline: CompanionPipeline,
        law_name: str,
        link: MavlinkLink,
        session: AutopilotSession,
        log: JsonlLog,
        note: Notify,
        land: Callable[[int], None],
        lockstep: Callable[[], bool] = lambda: False,
    ) -> None:
        self.plan = plan
        self.fs = fs
        self.limits = limits
        self.pipeline = pipeline
        self.law_name = law_name
        self.link = link
        self.session = session
        self.log = log
        self.note = note
        self.land = land
        self.lockstep = lockstep
        """Whether the autopilot runs in lockstep: then it waits for us and a frame's wall-clock arrival says
        nothing about its age (the supervisor is given none)."""
        self.last_lag_s = 0.0
        """Arrival to send of the previous frame (the supervisor's processing-lag figure)."""
        self.off_law = OffLaw()
        self.divergence = DivergenceMonitor(fs, plan.config.model)
        self.latency = LatencyStats()
        """Frame received -> its target sent."""
        self.t0_ms: int | None = None
        """Mission time zero (autopilot boot ms)."""
        self.t_m = math.nan
        """Mission time of the latest frame (s; NaN before the mission clock starts)."""
        self.last_pos: tuple[float, float, float] | None = None
        """The latest fresh position (and its time and the yaw with it): where a hold holds."""
        self.last_pos_t_s = -math.inf
        self.last_yaw = 0.0
        self.hold_pos: tuple[float, float, float] | None = None
        self.targets_sent = 0
        self.non_finite_targets = 0
        self.commander = ForeignTargetWatch(CommanderParams(tolerance_m=fs.foreign_target_m))
        """Our recent targets, against the one the autopilot reports holding."""
        self.contested: str | None = None
        """Why another system is known to command the vehicle (None: nobody is)."""
        self._stage_names = plan.reference.stage_names

    # ------------------------------------------------------------------ state the flight's phases change
    def set_t0(self, t0_ms: int) -> None:
        """Mission time zero := frame ``t0_ms`` (for the pipeline's reference too)."""
        self.t0_ms = t0_ms
        self.pipeline.mission_t0_s = t0_ms / mio.MS_PER_S

    def stage_name(self, t_m: float) -> str:
        return self._stage_names[self.plan.reference.stage_at(max(0.0, t_m))]

    def law_off(self) -> None:
        """No attenuation from now on (the estimator keeps running: it is logged and scored)."""
        if self.law_name != "off":
            self.pipeline.law = self.off_law
            self.law_name = "off"

    def hold_here(self) -> None:
        """Hold where the vehicle is once its position comes in again."""
        self.hold_pos = None

    def enter_hold(self, why: str) -> None:
        """Law off and hold at the last fresh position, with a warning (log and autopilot)."""
        self.law_off()
        self.hold_pos = self.last_pos
        self.note(f"{why}: correction off, holding position {self.hold_pos}", "warning", mavlink.MAV_SEVERITY_WARNING)

    def wall_hold(self, why: str, last_frame_ms: int | None) -> None:
        """Enter the hold on a wall tick and send the hold target at once: no frame is coming to carry it."""
        self.enter_hold(why)
        if self.hold_pos is not None and last_frame_ms is not None:
            self._send_hold(last_frame_ms)

    def check_commander(self, m: Any, phase: Phase, guided: bool) -> bool:
        """A POSITION_TARGET_LOCAL_NED of the autopilot seen in ``phase``: True (once, with a warning) if the
        target it holds is not ours, i.e. another system commands the vehicle."""
        if phase not in MISSION_PHASES or not guided or m.type_mask & mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE:
            return False  # only the mission's targets are all ours; a velocity target has nothing to compare
        why = self.commander.reported(int(m.time_boot_ms), ned_to_world(m.x, m.y, m.z))
        if why is None:
            return False
        self.contested = why
        act = "landing now" if self.limits.contested_land else "holding (law off), LAND at the land time"
        self.note(f"{why}: {act}; exit {EXIT_TAKEN_OVER} at the disarm", "warning", mavlink.MAV_SEVERITY_WARNING)
        return True

    # ------------------------------------------------------------------ one frame
    def fly(self, phase: Phase, ms: int, tel: Telemetry, frame_msg: Any | None) -> Phase:
        """Frame ``ms`` seen in ``phase`` (``tel``; ``frame_msg`` its SYSTEM_TIME, for the latency): the next phase."""
        assert self.t0_ms is not None
        t_m = (ms - self.t0_ms) / mio.MS_PER_S
        self.t_m = t_m
        stale = position_stale(tel.t_s, tel.pos_t_s, self.fs.stale_s)
        if not stale:
            self.last_pos, self.last_pos_t_s, self.last_yaw = tel.pos_m, tel.pos_t_s, tel.att_rad[2]
        obs = MissionFrame(stale, t_m >= self.plan.land_time_s, t_m < self.plan.handover_s,
                           self.hold_pos is not None or self.last_pos is not None, self.contested is not None)
        tr = transition(phase, obs, self.limits)
        if Action.ENTER_HOLD in tr.actions:
            stale_why = f"stale telemetry: no new LOCAL_POSITION_NED for {tel.t_s - tel.pos_t_s:.2f} s"
            self.enter_hold("another commander" if self.contested is not None and not stale else stale_why)
        target = None if stale else self._target(t_m, tel, frame_msg)
        if self.hold_pos is None and phase == Phase.HOLD and self.last_pos is not None:
            self.hold_pos = self.last_pos
        send = tr.actions[-1]
        self._release(send, ms, target, frame_msg)
        self._log_frame(ms, t_m, tr.next, tel.pos_m[2], target, SENT[send])
        return tr.next

    def _target(self, t_m: float, tel: Telemetry, frame_msg: Any | None) -> Target:
        """The pipeline's target, always finite; a divergence (or a non-finite target) switches the law off.

        In real time the supervisor sees when the frame arrived (on the frame's clock: the receive instant
        minus the frame's own time is its delay plus a constant offset) and our previous processing lag; a
        frame read behind older ones (``mavlink_io.newest_frame_only``) is as late as the oldest of them."""
        arrival, lag = None, 0.0  # in lockstep neither means anything: the simulation waits for us
        if frame_msg is not None and not self.lockstep():
            arrival, lag = getattr(frame_msg, "rx_s", None), self.last_lag_s
            if arrival is not None:
                arrival += getattr(frame_msg, "behind_s", 0.0)
        target = self.pipeline.on_frame(tel, arrival, lag)
        reason = self.divergence.update(self.pipeline.estimate)
        if not target.is_finite():
            self.non_finite_targets += 1
            reason = reason or "non-finite target"
        if reason is not None and self.law_name != "off":
            self.law_off()
            self.note(f"estimator diverged: {reason}: attenuation off", "warning", mavlink.MAV_SEVERITY_WARNING)
        if not target.is_finite():
            target = self.off_law.target(t_m, self.plan.reference.sample(max(0.0, t_m)), None)
        return target

    def _release(self, send: Action, ms: int, target: Target | None, frame_msg: Any | None) -> None:
        """Carry out the action that releases frame ``ms``."""
        if send == Action.LAND:
            self.land(ms)
        elif send == Action.SEND_HOLD:
            self._send_hold(ms)
        elif send == Action.SEND_TARGET:
            assert target is not None
            if self.link.send(mio.position_target(ms, target, *self.session.target_ids())) and frame_msg is not None:
                self.last_lag_s = self.link.last_send_s - frame_msg.rx_s
                self.latency.add(self.last_lag_s)
            self.targets_sent += 1
            v = target.vel_m_s
            self.commander.sent(ms, target.pos_m, math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]))
        else:
            self.link.send(mio.lockstep_answer(ms))

    def _send_hold(self, ms: int) -> None:
        if self.hold_pos is None:  # ``hold_here`` asked for the next position, and this frame brought it
            self.hold_pos = self.last_pos
        assert self.hold_pos is not None  # the transition sends a hold only with a position to hold
        self.link.send(mio.hold_target(ms, self.hold_pos, self.last_yaw, *self.session.target_ids()))
        self.commander.sent(ms, self.hold_pos, 0.0)

    def _log_frame(self, ms: int, t_m: float, phase: Phase, z: float, target: Target | None, sent: str) -> None:
        d = self.pipeline.diagnostics()
        est = self.pipeline.estimate
        self.log.write(FrameRecord(
            ms=ms, t=t_m, phase=phase.value, stage=self.stage_name(t_m), law=self.law_name, z=z,
            zp_hat=d["zp_hat_m"], vzp_hat=est.vzp_m_s if est else math.nan, gust_hat=d["gust_force_hat_n"],
            nis=d["nis"], d_est=d["d_est_m"], corr=d["correction_m"], weight=d["weight"], sent=sent,
            tgt=None if target is None else (*target.pos_m, *target.vel_m_s, *target.acc_m_s2),
            health=d["health"], cause=self.pipeline.health_cause(), ff=d["feed_forward"],
        ))  # fmt: skip
