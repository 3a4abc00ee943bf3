"""The companion daemon: MAVLink in, ``CompanionPipeline`` in the middle, GUIDED targets out.

Long module: it is the one place where the state machine's actions meet the link, the pipeline and the log
(the mission frame, the take-off and take-over procedures); the concepts themselves live in the modules below.

This module wires the parts of one flight (``docs/companion.md``):

- ``companion.plan``: the options and the flight plan (mission, reference, config), checked before connecting;
- ``companion.session``: the trusted autopilot, its command and parameter protocol, parameters to restore;
- ``companion.flight_state``: the phases (connect, setup, sync, takeoff, mission, hold, landing, passive,
  link-lost, idle) as a pure transition function; the daemon turns messages and wall ticks into its
  observations and carries out the actions it returns;
- ``companion.flightlog``: the JSONL log's typed records; ``companion.console``: the status line;
  ``companion.stats``: the latency histogram.

Time: every decision is taken on a frame (SYSTEM_TIME) with the messages' timestamps; the wall clock only paces
heartbeats, the status line and the link/stale timeouts. Failsafes are in ``companion.failsafe``.
"""

from __future__ import annotations

import math
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import asdict
from typing import IO, Any

from companion import mavlink_io as mio
from companion.console import Console, StatusLine
from companion.failsafe import DivergenceMonitor, Takeover, position_stale, takeover
from companion.flight_state import (
    EXIT_ABORTED,
    EXIT_ERROR,
    EXIT_LINK_LOST,
    EXIT_OK,
    EXIT_REFUSED,
    EXIT_USAGE,
    FLYING_PHASES,
    Action,
    FrameSeen,
    HeartbeatSeen,
    Limits,
    MissionFrame,
    Observation,
    Phase,
    SetupDone,
    TakeoffAnswered,
    TakeoverSeen,
    Transition,
    WallTick,
    transition,
)
from companion.flightlog import (
    AutopilotRecord,
    EndRecord,
    ErrorRecord,
    EventRecord,
    FlightRecord,
    FrameRecord,
    JsonlLog,
    PreviousRun,
    StartRecord,
)
from companion.laws import OffLaw
from companion.mavlink_io import MavlinkLink, mavlink
from companion.pipeline import CompanionPipeline
from companion.plan import (
    DEFAULT_ENDPOINT,
    DEFAULT_HANDOVER_M,
    DaemonOptions,
    FlightPlan,
    build_plan,
    config_for_scenario,
)
from companion.session import AutopilotSession
from companion.stats import LatencyStats
from flightcore.records import Target
from flightcore.units import CM_PER_M
from flightcore.wire.protocol import LOCKSTEP_OFF_TEXT, LOCKSTEP_ON_TEXT

__all__ = [
    "DEFAULT_ENDPOINT", "DEFAULT_HANDOVER_M", "EXIT_ABORTED", "EXIT_ERROR", "EXIT_LINK_LOST", "EXIT_OK",
    "EXIT_REFUSED", "EXIT_USAGE", "CompanionDaemon", "DaemonOptions", "FlightPlan", "JsonlLog", "Phase",
    "PreviousRun", "build_plan", "config_for_scenario",
]  # fmt: skip

POLL_S = 0.05
HEARTBEAT_PERIOD_S = 1.0
ADOPT_ALTITUDE_M = 0.5
"""Without EXTENDED_SYS_STATE, an armed vehicle this high above home counts as flying (take-over)."""
LOCKSTEP_SPIN_S = 0.001
"""In lockstep the link polls this long before sleeping: the next frame comes within a few hundred µs."""
GUIDED = mavlink.COPTER_MODE_GUIDED
IN_AIR_STATES = frozenset({mavlink.MAV_LANDED_STATE_TAKEOFF, mavlink.MAV_LANDED_STATE_IN_AIR})


def _session_attr(name: str) -> Any:
    """A daemon attribute that is the session's ``name``."""
    return property(lambda d: getattr(d.session, name), lambda d, v: setattr(d.session, name, v))


class CompanionDaemon:
    """One flight of ``plan`` over ``link``; ``run`` returns the exit status."""

    def __init__(
        self,
        opts: DaemonOptions,
        plan: FlightPlan,
        link: MavlinkLink,
        log: JsonlLog,
        clock: Callable[[], float] = time.monotonic,
        console: IO[str] | None = None,
    ) -> None:
        self.opts = opts
        self.plan = plan
        self.link = link
        self.log = log
        self.clock = clock
        self.console = Console(console if console is not None else sys.stderr, opts.quiet)
        self.fs = opts.failsafe
        self.limits = Limits(opts.exit_on_link_loss, self.fs.link_wait_s, self.fs.heartbeat_timeout_s, self.fs.stale_s)
        self.session = AutopilotSession(
            link, self.fs, (opts.system_id, opts.component_id), clock,
            following=lambda: self.phase == Phase.LINK_LOST, stopping=lambda: self.stop_requested, note=self.event,
        )  # fmt: skip
        self.pipeline = CompanionPipeline(plan.config, plan.reference, opts.attenuation, opts.estimator)
        self.law_name = opts.attenuation
        self.off_law = OffLaw()
        self.divergence = DivergenceMonitor(self.fs, plan.config.model)
        self.latency = LatencyStats()
        self.phase = Phase.CONNECT
        self.exit_code: int | None = None
        self.stop_requested = False
        self.previous = log.previous
        self.latest: dict[str, Any] = {}
        """The latest sample of each telemetry stream and EXTENDED_SYS_STATE."""
        self.armed = False
        self.mode: int | None = None
        self.lockstep = False
        self.seen_guided = False
        self.adopted: Takeover | None = None
        self.thrust_max_n = plan.config.model.thrust_max_n
        self.sync_since_s: float | None = None
        self.link_lost_wall: float | None = None
        self.resume_phase: Phase | None = None
        # frames and the mission clock (autopilot boot ms)
        self.takeoff_cmd_ms: int | None = None
        self.prev_frame_ms: int | None = None
        self.last_frame_ms: int | None = None
        self.t0_ms: int | None = None
        self.t_m = math.nan
        # the position to hold and how fresh it is
        self.last_pos: tuple[float, float, float] | None = None
        self.last_pos_t_s = -math.inf
        self.last_pos_wall: float | None = None
        self.last_yaw = 0.0
        self.hold_pos: tuple[float, float, float] | None = None
        # counters
        self.frames = 0
        self.targets_sent = 0
        self.non_finite_targets = 0
        self.non_finite_samples = 0
        self._hb_sent_s = -math.inf
        self._stage_names = plan.reference.stage_names

    # the session's view, under the names tests and benches read (and set)
    ap = _session_attr("ap")
    ap_addr = _session_attr("ap_addr")
    watch = _session_attr("watch")
    spoofed_messages = _session_attr("spoofed_messages")
    foreign_messages = _session_attr("foreign_messages")

    # ------------------------------------------------------------------ log and console
    def event(self, text: str, level: str = "info", statustext: int | None = None) -> None:
        """A log event (and, with ``statustext`` severity, a STATUSTEXT to the autopilot)."""
        self.log.write(EventRecord(self.last_frame_ms, self.t_m, level, text))
        self.console.message(text, level)
        if statustext is not None:
            self.link.send(mio.statustext(statustext, f"Companion: {text}"))

    def _status(self, wall: float) -> None:
        if not self.console.status_due(wall):
            return
        est = self.pipeline.estimate
        self.console.status(wall, StatusLine(
            phase=self.phase.value, frames=self.frames, boot_s=(self.last_frame_ms or 0) / mio.MS_PER_S,
            t_m=self.t_m, stage=self._stage_name(self.t_m) if math.isfinite(self.t_m) else "-", law=self.law_name,
            zp_m=est.zp_m if est else None, dev_m=est.zp_m - (est.z_m - self.divergence.hang_m) if est else None,
        ))  # fmt: skip

    def _stage_name(self, t_m: float) -> str:
        return self._stage_names[self.plan.reference.stage_at(max(0.0, t_m))]

    def _start_record(self) -> StartRecord:
        plan, opts = self.plan, self.opts
        return StartRecord(
            mission=plan.mission.name, source=plan.mission.source, attenuation=opts.attenuation,
            estimator=self.pipeline.estimator_kind, config=plan.config.name, sensors=opts.sensors,
            endpoint=opts.endpoint, rate_hz=plan.rate_hz, land_time_s=plan.land_time_s, handover_s=plan.handover_s,
            takeoff_alt_m=plan.takeoff_alt_m, climb_speed_m_s=plan.climb_speed_m_s, model=asdict(plan.config.model),
            failsafe=asdict(self.fs), stages=self._stage_names,
            continues=asdict(self.previous) if self.previous else None,
        )  # fmt: skip

    def _end_record(self) -> EndRecord:
        s = self.session
        return EndRecord(
            exit_code=self.exit_code, phase=self.phase.value, frames=self.frames, targets_sent=self.targets_sent,
            non_finite_targets=self.non_finite_targets, bad_datagrams=self.link.bad_datagrams,
            rx_datagrams=self.link.rx_datagrams, rx_messages=self.link.rx_messages,
            foreign_messages=s.foreign_messages, spoofed_messages=s.spoofed_messages,
            non_finite_samples=self.non_finite_samples, latency_us=self.latency.summary_us(),
            diverged=self.divergence.reason or None, last_frame_ms=self.last_frame_ms, wall_s=self.clock(),
            cpu_s=time.process_time(),
        )  # fmt: skip

    def _flight_record(self, t0: int, takeoff_cmd_ms: int | None, first_ms: int, adopted: str | None) -> None:
        self.log.write(FlightRecord(t0, t0, takeoff_cmd_ms, first_ms, self.thrust_max_n, self.lockstep, self.clock(),
                                    adopted))

    # ------------------------------------------------------------------ main loop
    def run(self) -> int:
        self.log.write(self._start_record())
        if self.previous is not None:
            self.event(f"continuing the log of an interrupted run ({self.previous.records} records)", "warning")
        self.event(f"waiting for an autopilot on {self.opts.endpoint}")
        s = self.session
        try:
            while self.exit_code is None:
                if self.stop_requested:
                    self.finish(EXIT_OK, "stopped by signal")
                    break
                msgs, s.backlog = (s.backlog, []) if s.backlog else (s.receive(POLL_S), [])
                for m in msgs:
                    self._dispatch(m)
                    if self.exit_code is not None:
                        break
                if self.exit_code is None:
                    self._on_wall(self.clock())
        except Exception as exc:  # noqa: BLE001 - log it whole, then fail
            self.log.write(ErrorRecord(self.last_frame_ms, "error", traceback.format_exc()))
            self.finish(EXIT_ERROR, f"internal error: {exc!r}")
        finally:
            self.console.clear()
            self.log.write(self._end_record())
            self.log.close()
        assert self.exit_code is not None
        return self.exit_code

    def finish(self, code: int, text: str) -> None:
        """Set the exit status once (a signal wins: a request it interrupted is not a refusal)."""
        if self.stop_requested:
            code, text = EXIT_OK, "stopped by signal"
        if self.exit_code is None:
            self.exit_code = code
            self.event(text, "info" if code == EXIT_OK else "error")

    def _receive(self, timeout_s: float) -> list[Any]:
        return self.session.receive(timeout_s)

    def _dispatch(self, m: Any) -> None:
        if not self.session.screen(m):
            return
        t = m.get_type()
        if t in mio.STATE_TYPES:
            if not mio.sample_is_finite(m):
                self.non_finite_samples += 1
                return
            if t == "LOCAL_POSITION_NED":
                prev = self.latest.get(t)
                if prev is None or m.time_boot_ms != prev.time_boot_ms:
                    self.last_pos_wall = self.clock()
            self.latest[t] = m
        elif t == "SYSTEM_TIME":
            self._on_frame(m)
        elif t == "HEARTBEAT":
            self._on_heartbeat(m)
        elif t == "STATUSTEXT":
            self._on_statustext(m)

    # ------------------------------------------------------------------ the state machine's actions
    def _step(self, obs: Observation, ms: int | None = None, msg: Any | None = None) -> Transition:
        """Ask ``flight_state.transition`` and carry out its answer (``ms``/``msg``: the frame, if any)."""
        tr = transition(self.phase, obs, self.limits)
        before, self.phase = self.phase, tr.next
        for a in tr.actions:
            self._act(a, before, ms, msg)
        if tr.event is not None:
            self.event(*tr.event)
        if tr.exit is not None:
            self.finish(tr.exit.code, tr.exit.text)
        return tr

    def _act(self, a: Action, before: Phase, ms: int | None, msg: Any | None) -> None:
        if a == Action.SETUP:
            self._setup(msg)
        elif a == Action.COUNT_FRAME:
            assert ms is not None
            self.frames += 1
            self.last_frame_ms = ms
        elif a == Action.END_FRAME:
            self.prev_frame_ms = ms
        elif a == Action.ANSWER:
            assert ms is not None
            self._answer(ms)
        elif a == Action.START_FLIGHT:
            assert ms is not None
            self._start_flight(ms)
        elif a == Action.TAKEOFF_STARTED:
            self.event(f"GUIDED, armed, take-off to {self.plan.takeoff_alt_m:g} m at frame {ms} ms "
                       f"({'lockstep' if self.lockstep else 'real time'})")
        elif a == Action.ADOPT:
            assert ms is not None
            self._adopt(ms)
        elif a == Action.BEGIN_MISSION:
            assert ms is not None and self.takeoff_cmd_ms is not None
            t0 = self.prev_frame_ms if self.prev_frame_ms is not None else self.takeoff_cmd_ms
            self._set_mission_t0(t0)
            self._flight_record(t0, self.takeoff_cmd_ms, ms, None)
            self.event(f"in the air: mission time zero = frame {t0} ms")
        elif a == Action.FLY_FRAME:
            assert ms is not None
            self._mission_frame(ms, msg)
        elif a == Action.LAND:
            assert ms is not None
            self._land(ms)
        elif a == Action.LAW_OFF:
            self._switch_law_off()
        elif a == Action.HOLD_HERE:
            self.hold_pos = None  # hold where the vehicle is once its position comes in again
        elif a == Action.MARK_GUIDED:
            self.seen_guided = True
        elif a == Action.ENTER_LINK_LOST:
            self.resume_phase = before
            self.link_lost_wall = self.clock()
            self.watch.reset()
        elif a == Action.RECONNECTED:
            self.link_lost_wall = None
        elif a == Action.RESTORE_PARAMS:
            self.session.restore_params()
        # SEND_TARGET, SEND_HOLD, ENTER_HOLD (a mission frame's) and WALL_HOLD (a wall tick's): by the caller

    def _switch_law_off(self) -> None:
        """No attenuation from now on (the estimator keeps running: it is logged and scored)."""
        if self.law_name != "off":
            self.pipeline.law = self.off_law
            self.law_name = "off"

    def _set_mission_t0(self, t0_ms: int) -> None:
        self.t0_ms = t0_ms
        self.pipeline.mission_t0_s = t0_ms / mio.MS_PER_S

    def _answer(self, frame_ms: int) -> None:
        self.link.send(mio.lockstep_answer(frame_ms))

    # ------------------------------------------------------------------ autopilot state
    def _on_heartbeat(self, m: Any) -> None:
        self.armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        self.mode = int(m.custom_mode)
        self._step(HeartbeatSeen(self.armed, self.mode, self.mode == GUIDED, self.seen_guided, self.resume_phase),
                   msg=m)

    def _on_statustext(self, m: Any) -> None:
        text = mio.text_of(m)
        self.log.write(AutopilotRecord(self.last_frame_ms, int(m.severity), text))
        if text == LOCKSTEP_ON_TEXT:
            self.lockstep = True
            self.link.spin_s = LOCKSTEP_SPIN_S
        elif text == LOCKSTEP_OFF_TEXT:
            self.lockstep = False
            self.link.spin_s = 0.0
            if self.phase in FLYING_PHASES:
                self.event("autopilot left lockstep (answers too slow): flying in real time", "warning")

    def _setup(self, hb: Any) -> None:
        """Thrust normalisation, the take-off speed (for a handover), the flight's parameters and the streams."""
        self.event(f"autopilot {hb.get_srcSystem()}/{hb.get_srcComponent()} found (type {hb.type})")
        self._send_heartbeat(self.clock())
        self.thrust_max_n = self.session.prepare(self.plan.rate_hz, self.plan.handover_s > 0.0, self.fs,
                                                 self.thrust_max_n)
        self._step(SetupDone())
        self.sync_since_s = self.clock()

    # ------------------------------------------------------------------ frames
    def _on_frame(self, m: Any) -> None:
        ms = int(m.time_boot_ms)
        rebooted = self.watch.frame(ms)
        wall = self.clock()
        st = self.latest.get("EXTENDED_SYS_STATE")
        obs = FrameSeen(
            ms=ms, last_ms=self.last_frame_ms, rebooted=rebooted,
            missing_streams=tuple(t for t in mio.TELEMETRY_TYPES if t not in self.latest), lockstep=self.lockstep,
            sync_elapsed_s=None if self.sync_since_s is None else wall - self.sync_since_s,
            in_air=st is not None and st.landed_state in IN_AIR_STATES,
            since_takeoff_cmd_s=0.0 if self.takeoff_cmd_ms is None else (ms - self.takeoff_cmd_ms) / mio.MS_PER_S,
        )  # fmt: skip
        self._step(obs, ms, m)

    def _start_flight(self, ms: int) -> None:
        """GUIDED, arm, take off: all on this frame (a lockstep SITL waits for our answer meanwhile)."""
        if self.armed:
            self._take_over(ms)
            return
        plan, s = self.plan, self.session
        if plan.handover_s > 0.0:
            s.climb_speed(plan.climb_speed_m_s * CM_PER_M)
        refused, r = s.take_off(plan.takeoff_alt_m, self._taking_off)
        if refused is not None:
            self._step(TakeoffAnswered(refused, r), ms)
            return
        # the take-off deadline runs from the frame the take-off was accepted on: frames queued while lost
        # commands were retried are older than that
        queued = [int(m.time_boot_ms) for m in s.backlog if m.get_type() == "SYSTEM_TIME"]
        self.takeoff_cmd_ms = max([ms, *queued])
        self._step(TakeoffAnswered(None), ms)

    def _previous_clock(self, ms: int) -> int | None:
        """Mission time zero from an interrupted log of this mission, if this frame is later than its last."""
        return None if self.previous is None else self.previous.mission_clock(self.plan.mission.source, ms)

    def _taking_off(self) -> bool:
        """Whether the latest EXTENDED_SYS_STATE (handled or still queued) says the vehicle is taking off or up."""
        s = self.session
        states = [m for m in s.backlog if m.get_type() == "EXTENDED_SYS_STATE" and s.from_autopilot(m)]
        st = states[-1] if states else self.latest.get("EXTENDED_SYS_STATE")
        return st is not None and st.landed_state in IN_AIR_STATES

    def _in_air(self) -> bool:
        st = self.latest.get("EXTENDED_SYS_STATE")
        if st is not None:
            return st.landed_state in (*IN_AIR_STATES, mavlink.MAV_LANDED_STATE_LANDING)
        lp = self.latest.get("LOCAL_POSITION_NED")
        return lp is not None and -lp.z > ADOPT_ALTITUDE_M

    def _take_over(self, ms: int) -> None:
        """Started next to an armed vehicle (a restart): hold, land, wait or stay passive (``Takeover``)."""
        t0 = self._previous_clock(ms)
        t_m = None if t0 is None else (ms - t0) / mio.MS_PER_S
        d = takeover(self.armed, self._in_air(), self.mode == GUIDED, self.mode == mavlink.COPTER_MODE_LAND, t_m,
                     self.plan.land_time_s)
        self.adopted = d
        if t_m is not None:
            self.t_m = t_m
        self._step(TakeoverSeen(d), ms)

    def _adopt(self, ms: int) -> None:
        """Log the vehicle found flying, and its mission clock if the interrupted log gives one."""
        assert self.adopted is not None
        t0 = self._previous_clock(ms)
        clock = "unknown" if t0 is None else f"t = {self.t_m:.2f} s (mission time zero {t0} ms, from the log)"
        self.event(f"vehicle already flying (mode {self.mode}), mission clock {clock}: {self.adopted.value}", "warning")
        if t0 is not None:
            self._set_mission_t0(t0)
            self._flight_record(t0, None, ms, self.adopted.value)
        self.seen_guided = True

    def _mission_frame(self, ms: int, frame_msg: Any | None) -> None:
        assert self.t0_ms is not None
        plan = self.plan
        tel = mio.telemetry_from(ms, self.latest, self.thrust_max_n)
        frame_s = tel.t_s
        t_m = (ms - self.t0_ms) / mio.MS_PER_S
        self.t_m = t_m
        stale = position_stale(frame_s, tel.pos_t_s, self.fs.stale_s)
        if not stale:
            self.last_pos, self.last_pos_t_s, self.last_yaw = tel.pos_m, tel.pos_t_s, tel.att_rad[2]
        was = self.phase
        tr = transition(was, MissionFrame(stale, t_m >= plan.land_time_s, t_m < plan.handover_s,
                                          self.hold_pos is not None or self.last_pos is not None), self.limits)
        if Action.ENTER_HOLD in tr.actions:
            self._enter_hold(f"stale telemetry: no new LOCAL_POSITION_NED for {frame_s - tel.pos_t_s:.2f} s")
        target: Target | None = None
        if not stale:
            target = self.pipeline.on_telemetry(tel)
            reason = self.divergence.update(self.pipeline.estimate)
            if not target.is_finite():
                self.non_finite_targets += 1
                reason = reason or "non-finite target"
            if reason is not None and self.law_name != "off":
                self._switch_law_off()
                self.event(f"estimator diverged: {reason}: attenuation off", "warning", mavlink.MAV_SEVERITY_WARNING)
            if not target.is_finite():
                target = self.off_law.target(t_m, plan.reference.sample(max(0.0, t_m)), None)
        if self.hold_pos is None and was == Phase.HOLD and self.last_pos is not None:
            self.hold_pos = self.last_pos
        self.phase = tr.next
        send = tr.actions[-1]
        if send == Action.LAND:
            self._land(ms)
        elif send == Action.SEND_HOLD:
            assert self.hold_pos is not None
            self.link.send(mio.hold_target(ms, self.hold_pos, self.last_yaw, *self.session.target_ids()))
        elif send == Action.SEND_TARGET:
            assert target is not None
            if self.link.send(mio.position_target(ms, target, *self.session.target_ids())) and frame_msg is not None:
                self.latency.add(self.link.last_send_s - frame_msg.rx_s)
            self.targets_sent += 1
        else:
            self._answer(ms)
        self._log_frame(ms, t_m, tel.pos_m[2], target, SENT[send])

    def _log_frame(self, ms: int, t_m: float, z: float, target: Target | None, sent: str) -> None:
        d = self.pipeline.diagnostics()
        est = self.pipeline.estimate
        self.log.write(FrameRecord(
            ms=ms, t=t_m, phase=self.phase.value, stage=self._stage_name(t_m), law=self.law_name, z=z,
            zp_hat=d["zp_hat_m"], vzp_hat=est.vzp_m_s if est else math.nan, gust_hat=d["gust_force_hat_n"],
            nis=d["nis"], d_est=d["d_est_m"], corr=d["correction_m"], sent=sent,
            tgt=None if target is None else (*target.pos_m, *target.vel_m_s, *target.acc_m_s2),
        ))  # fmt: skip

    def _enter_hold(self, why: str) -> None:
        self._switch_law_off()
        self.phase = Phase.HOLD
        self.hold_pos = self.last_pos
        self.event(f"{why}: correction off, holding position {self.hold_pos}", "warning", mavlink.MAV_SEVERITY_WARNING)

    def _land(self, ms: int) -> None:
        r = self.session.land()
        self.phase = Phase.LANDING
        self.event(f"mission land time {self.plan.land_time_s:g} s: LAND ({r})")
        self._answer(ms)

    # ------------------------------------------------------------------ wall-clock duties
    def _send_heartbeat(self, wall: float) -> None:
        """One HEARTBEAT; the next is due a period after this one was (not after it went): no drift below 1 Hz."""
        if self.link.send(mio.heartbeat()):
            late = wall - self._hb_sent_s > 2.0 * HEARTBEAT_PERIOD_S
            self._hb_sent_s = wall if late else self._hb_sent_s + HEARTBEAT_PERIOD_S

    def _on_wall(self, wall: float) -> None:
        if self.link.peer is not None and wall - self._hb_sent_s >= HEARTBEAT_PERIOD_S:
            self._send_heartbeat(wall)
        obs = WallTick(
            heartbeat_lost=self.watch.lost(wall),
            link_lost_for_s=None if self.link_lost_wall is None else wall - self.link_lost_wall,
            lockstep=self.lockstep,
            position_age_s=None if self.last_pos_wall is None else wall - self.last_pos_wall,
        )
        tr = self._step(obs)
        if Action.WALL_HOLD in tr.actions:
            self._enter_hold(f"stale telemetry: no new LOCAL_POSITION_NED for {obs.position_age_s:.2f} s (wall)")
            if self.hold_pos is not None and self.last_frame_ms is not None:
                self.link.send(mio.hold_target(self.last_frame_ms, self.hold_pos, self.last_yaw,
                                               *self.session.target_ids()))
        if tr.status:
            self._status(wall)


SENT = {Action.LAND: "land", Action.SEND_HOLD: "hold", Action.SEND_TARGET: "target", Action.ANSWER: "answer"}
"""The ``sent`` of a frame record for the action that released the frame."""
