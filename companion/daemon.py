"""The companion daemon: MAVLink in, ``CompanionPipeline`` in the middle, GUIDED targets out.

This module wires the parts of one flight (``docs/companion.md``):

- ``companion.plan``: the options and the flight plan (mission, reference, config), checked before connecting;
- ``companion.session``: the trusted autopilot, its command and parameter protocol, parameters to restore;
- ``companion.autopilot_state``: what the autopilot last reported (samples, armed and mode, lockstep);
- ``companion.flight_state``: the phases (connect, setup, sync, takeoff, mission, hold, landing, passive,
  link-lost, idle) as a pure transition function; the daemon turns messages and wall ticks into its
  observations and carries out the actions it returns;
- ``companion.flight_start``: the take-off, or the take-over of a vehicle found armed;
- ``companion.mission_step``: a mission or hold frame (pipeline, target or hold sent, frame record, the law
  switched off on divergence or stale telemetry);
- ``companion.flightlog``: the JSONL log's typed records; ``companion.console``: the status line;
  ``companion.stats``: the latency histogram.

Time: every decision is taken on a frame (SYSTEM_TIME) with the messages' timestamps; the wall clock only paces
heartbeats and the status line, and times the link/stale timeouts in real time. In lockstep the heartbeat timeout
counts the autopilot's (simulated) time, and the wall clock only backs it with a long dead-man. Failsafes are in
``companion.failsafe``.
"""

from __future__ import annotations

import math
import sys
import time
import traceback
from collections.abc import Callable
from typing import IO, Any

from companion import mavlink_io as mio
from companion.autopilot_state import AutopilotState
from companion.console import Console, StatusLine
from companion.flight_start import FlightStart
from companion.flight_state import (
    EXIT_ABORTED,
    EXIT_ERROR,
    EXIT_LINK_LOST,
    EXIT_OK,
    EXIT_REFUSED,
    EXIT_TAKEN_OVER,
    EXIT_USAGE,
    FLYING_PHASES,
    Action,
    FrameSeen,
    HeartbeatSeen,
    Limits,
    Observation,
    Phase,
    SetupDone,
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
    JsonlLog,
    PreviousRun,
)
from companion.mavlink_io import MavlinkLink
from companion.mission_step import MissionStep
from companion.pipeline import CompanionPipeline, warm_up
from companion.plan import (
    DEFAULT_ENDPOINT,
    DEFAULT_HANDOVER_M,
    DaemonOptions,
    FlightPlan,
    build_plan,
    start_record,
)
from companion.session import AutopilotSession
from flightcore.heap import freeze_heap

__all__ = [
    "DEFAULT_ENDPOINT", "DEFAULT_HANDOVER_M", "EXIT_ABORTED", "EXIT_ERROR", "EXIT_LINK_LOST", "EXIT_OK",
    "EXIT_REFUSED", "EXIT_TAKEN_OVER", "EXIT_USAGE", "CompanionDaemon", "DaemonOptions", "FlightPlan", "JsonlLog",
    "Phase", "PreviousRun", "build_plan",
]  # fmt: skip

POLL_S = 0.05
LOCKSTEP_SPIN_S = 0.001
"""In lockstep the link polls this long before sleeping: the next frame comes within a few hundred µs."""


def _part_attr(part: str, name: str) -> Any:
    """A daemon attribute that is the ``name`` of its ``part`` (read and set through the daemon)."""
    return property(lambda d: getattr(getattr(d, part), name), lambda d, v: setattr(getattr(d, part), name, v))


class CompanionDaemon:
    """One flight of ``plan`` over ``link``; ``run`` returns the exit status."""

    def __init__(self, opts: DaemonOptions, plan: FlightPlan, link: MavlinkLink, log: JsonlLog,
                 clock: Callable[[], float] = time.monotonic, console: IO[str] | None = None) -> None:
        self.opts, self.plan, self.link, self.log, self.clock = opts, plan, link, log, clock
        self.console = Console(console if console is not None else sys.stderr, opts.quiet)
        self.fs = opts.failsafe
        self.limits = Limits(opts.exit_on_link_loss, self.fs.link_wait_s, self.fs.heartbeat_timeout_s, self.fs.stale_s,
                             self.fs.lockstep_dead_man_s, self.fs.foreign_action == "land")
        self.session = AutopilotSession(
            link, self.fs, (opts.system_id, opts.component_id), clock,
            following=lambda: self.phase == Phase.LINK_LOST, stopping=lambda: self.stop_requested, note=self.event,
        )  # fmt: skip
        pipeline = CompanionPipeline(plan.config, plan.reference, opts.attenuation, opts.estimator)
        self.autopilot = AutopilotState()
        self.mission = MissionStep(plan, self.fs, self.limits, pipeline, opts.attenuation, link, self.session, log,
                                   self.event, self._land, lambda: self.autopilot.lockstep)
        self.start = FlightStart(plan, self.session, log, opts.resume)
        self.phase = Phase.CONNECT
        self.exit_code: int | None = None
        self.stop_requested = self.seen_guided = self.taken_over = self.sync_started = False
        self.previous = log.previous
        self.thrust_max_n = plan.config.model.thrust_max_n
        self.sync_since_ms: int | None = None
        """Autopilot time of the first frame in sync (the sync deadlines count frame time)."""
        self.link_lost_wall: float | None = None
        self.resume_phase: Phase | None = None
        self.prev_frame_ms: int | None = None
        self.last_frame_ms: int | None = None
        self.frames = self.frames_skipped = 0

    # the parts' state, under the names tests and benches read (and set)
    ap = _part_attr("session", "ap")
    ap_addr = _part_attr("session", "ap_addr")
    watch = _part_attr("session", "watch")
    spoofed_messages = _part_attr("session", "spoofed_messages")
    foreign_messages = _part_attr("session", "foreign_messages")
    pipeline = _part_attr("mission", "pipeline")
    law_name = _part_attr("mission", "law_name")
    divergence = _part_attr("mission", "divergence")
    t0_ms = _part_attr("mission", "t0_ms")
    t_m = _part_attr("mission", "t_m")
    hold_pos = _part_attr("mission", "hold_pos")
    targets_sent = _part_attr("mission", "targets_sent")
    latest = _part_attr("autopilot", "latest")
    armed = _part_attr("autopilot", "armed")
    mode = _part_attr("autopilot", "mode")
    lockstep = _part_attr("autopilot", "lockstep")
    non_finite_samples = _part_attr("autopilot", "non_finite_samples")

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
            t_m=self.t_m, stage=self.mission.stage_name(self.t_m) if math.isfinite(self.t_m) else "-",
            law=self.law_name,
            zp_m=est.zp_m if est else None, dev_m=est.zp_m - (est.z_m - self.divergence.hang_m) if est else None,
        ))  # fmt: skip

    def _end_record(self) -> EndRecord:
        s, m = self.session, self.mission
        return EndRecord(
            exit_code=self.exit_code, phase=self.phase.value, frames=self.frames, frames_skipped=self.frames_skipped,
            targets_sent=m.targets_sent, non_finite_targets=m.non_finite_targets, bad_datagrams=self.link.bad_datagrams,
            rx_datagrams=self.link.rx_datagrams, rx_messages=self.link.rx_messages,
            foreign_messages=s.foreign_messages, spoofed_messages=s.spoofed_messages,
            non_finite_samples=self.non_finite_samples, latency_us=m.latency.summary_us(),
            diverged=m.divergence.reason or None, last_frame_ms=self.last_frame_ms, wall_s=self.clock(),
            cpu_s=time.process_time(),
        )  # fmt: skip

    def _flight_record(self, t0: int, takeoff_cmd_ms: int | None, first_ms: int, adopted: str | None) -> None:
        self.log.write(FlightRecord(t0, t0, takeoff_cmd_ms, first_ms, self.thrust_max_n, self.lockstep, self.clock(),
                                    adopted))

    # ------------------------------------------------------------------ main loop
    def run(self) -> int:
        self.log.write(start_record(self.opts, self.plan, self.pipeline.estimator_kind, self.previous))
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
                if not self.lockstep:  # behind in real time: the newest frame only
                    msgs, skipped = mio.newest_frame_only(msgs, s.from_autopilot)
                    self.frames_skipped += skipped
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
            self.autopilot.sample(m, self.clock)
        elif t == "SYSTEM_TIME":
            self._on_frame(m)
        elif t == "HEARTBEAT":
            self._on_heartbeat(m)
        elif t == "STATUSTEXT":
            self._on_statustext(m)
        elif t == "POSITION_TARGET_LOCAL_NED" and self.mission.check_commander(m, self.phase, self.autopilot.guided):
            self.taken_over = True  # another system commands the vehicle: the exit status will say so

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
            assert ms is not None
            t0 = self.start.mission_t0(self.prev_frame_ms)
            self.mission.set_t0(t0)
            self._flight_record(t0, self.start.takeoff_cmd_ms, ms, None)
            self.event(f"in the air: mission time zero = frame {t0} ms")
        elif a == Action.FLY_FRAME:
            assert ms is not None
            self._fly_frame(ms, msg)
        elif a == Action.LAND:
            assert ms is not None
            self._land(ms)
        elif a == Action.LAW_OFF:
            self.mission.law_off()
        elif a == Action.HOLD_HERE:
            self.mission.hold_here()
        elif a == Action.MARK_GUIDED:
            self.seen_guided = True
        elif a == Action.MARK_TAKEN_OVER:
            self.taken_over = True
        elif a == Action.ENTER_LINK_LOST:
            self.resume_phase = before
            self.link_lost_wall = self.clock()
            self.watch.reset()
        elif a == Action.RECONNECTED:
            self.link_lost_wall = None
        elif a == Action.RESTORE_PARAMS:
            self.session.restore_params()
        # SEND_TARGET, SEND_HOLD, ENTER_HOLD (a mission frame's) and WALL_HOLD (a wall tick's): by the caller

    def _answer(self, frame_ms: int) -> None:
        self.link.send(mio.lockstep_answer(frame_ms))

    # ------------------------------------------------------------------ autopilot state
    def _on_heartbeat(self, m: Any) -> None:
        ap = self.autopilot
        ap.heartbeat(m)
        self.watch.heartbeat_in_order()
        hb = HeartbeatSeen(ap.armed, ap.mode, ap.guided, self.seen_guided, self.resume_phase, self.taken_over)
        self._step(hb, msg=m)

    def _on_statustext(self, m: Any) -> None:
        text = mio.text_of(m)
        self.log.write(AutopilotRecord(self.last_frame_ms, int(m.severity), text))
        lockstep = self.autopilot.statustext(text)
        if lockstep is not None:
            self.link.spin_s = LOCKSTEP_SPIN_S if lockstep else 0.0
            if not lockstep and self.phase in FLYING_PHASES:
                self.event("autopilot left lockstep (answers too slow): flying in real time", "warning")

    def _setup(self, hb: Any) -> None:
        """Thrust normalisation, take-off speed (handover), flight parameters, streams, the autopilot's loop gains."""
        self.event(f"autopilot {hb.get_srcSystem()}/{hb.get_srcComponent()} found (type {hb.type})")
        self.session.send_heartbeat(self.clock())
        self.thrust_max_n = self.session.prepare(self.plan.rate_hz, self.plan.handover_s > 0.0, self.fs,
                                                 self.thrust_max_n)
        self.pipeline.set_autopilot(self.session.autopilot_model(self.plan.config.autopilot))
        self._step(SetupDone())
        self.sync_started = True

    # ------------------------------------------------------------------ frames
    def _on_frame(self, m: Any) -> None:
        ms = int(m.time_boot_ms)
        rebooted = self.watch.frame(ms)
        if self.sync_started and self.sync_since_ms is None:
            self.sync_since_ms = ms
        ap = self.autopilot
        obs = FrameSeen(
            ms=ms, last_ms=self.last_frame_ms, rebooted=rebooted, missing_streams=ap.missing_streams(),
            lockstep=ap.lockstep,
            sync_elapsed_s=None if self.sync_since_ms is None else (ms - self.sync_since_ms) / mio.MS_PER_S,
            in_air=ap.in_air(), since_takeoff_cmd_s=self.start.since_takeoff_s(ms),
        )  # fmt: skip
        self._step(obs, ms, m)

    def _start_flight(self, ms: int) -> None:
        """Take off, or take over a vehicle found armed, on this frame (``companion.flight_start``). In real time
        the compiled kernels are loaded first, on the ground (``pipeline.warm_up``: on the first mission frame
        their second held the take-off as stale telemetry); in lockstep the autopilot waits for us."""
        if not self.lockstep:
            warm_up(self.plan.config, self.plan.reference, self.opts.attenuation, self.opts.estimator)
        freeze_heap()  # no 300 ms garbage collection of the start-up's objects in the air
        if not self.armed:
            self._step(self.start.take_off(ms, self.autopilot), ms)
            return
        seen, t_m = self.start.take_over(ms, self.autopilot)
        if t_m is not None:
            self.t_m = t_m
        self._step(seen, ms)

    def _adopt(self, ms: int) -> None:
        """Log the vehicle found flying, and its mission clock if the interrupted log gives one."""
        assert self.start.adopted is not None
        text, t0 = self.start.adoption(ms, self.t_m, self.autopilot)
        self.event(text, "warning")
        if t0 is not None:
            self.mission.set_t0(t0)
            self._flight_record(t0, None, ms, self.start.adopted.value)
        self.seen_guided = True

    def _fly_frame(self, ms: int, frame_msg: Any | None) -> None:
        tel = self.autopilot.telemetry(ms, self.thrust_max_n)
        self.phase = self.mission.fly(self.phase, ms, tel, frame_msg)

    def _land(self, ms: int) -> None:
        r = self.session.land()
        self.phase = Phase.LANDING
        why = "another commander" if self.mission.contested else f"mission land time {self.plan.land_time_s:g} s"
        self.event(f"{why}: LAND ({r})", "warning" if self.mission.contested else "info")
        self._answer(ms)

    # ------------------------------------------------------------------ wall-clock duties
    def _on_wall(self, wall: float) -> None:
        if self.session.heartbeat_due(wall):
            self.session.send_heartbeat(wall)
        obs = WallTick(
            heartbeat_age_s=self.watch.heartbeat_age_s(wall),
            heartbeat_age_frame_s=self.watch.heartbeat_age_frame_s(),
            link_lost_for_s=None if self.link_lost_wall is None else wall - self.link_lost_wall,
            lockstep=self.lockstep,
            position_age_s=self.autopilot.position_age_s(wall),
        )
        tr = self._step(obs)
        if Action.WALL_HOLD in tr.actions:
            why = f"stale telemetry: no new LOCAL_POSITION_NED for {obs.position_age_s:.2f} s (wall)"
            self.mission.wall_hold(why, self.last_frame_ms)
        if tr.status:
            self._status(wall)
