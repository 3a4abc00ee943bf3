"""The flight's state machine as a pure function: ``transition(phase, observation, limits) -> Transition``.

The daemon turns what it sees (a HEARTBEAT, a frame, the answers to its take-off commands, a wall-clock tick)
into a typed observation record, asks ``transition`` for the next phase and the actions to take, and carries
them out. Nothing here touches a socket, a clock or a log, so every transition is unit-tested on its own
(``tests/test_flight_state.py``). The I/O-heavy steps are actions carried out elsewhere (setup and the
commands in ``companion.session``, the take-off or take-over in ``companion.flight_start``, a mission frame's
pipeline in ``companion.mission_step``); their outcomes come back here as observations.

The daemon applies a ``Transition`` in this order: phase := ``next``, the ``actions`` in order, the ``event``,
``exit`` (the exit status is set once: the first one wins), then the status line if ``status``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

from companion.failsafe import LOCKSTEP_DEAD_MAN_S, Takeover

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_USAGE = 2
EXIT_LINK_LOST = 3
EXIT_REFUSED = 4
EXIT_ABORTED = 5
EXIT_TAKEN_OVER = 6
"""Another system commanded the vehicle (a mode change or a GUIDED target the companion did not send): the
companion stopped commanding (passive) or landed, and exits with this at the disarm."""

LOCKSTEP_WAIT_S = 2.0
"""Autopilot (frame) time of answered frames after which an autopilot that never said ``Lockstep: engaged`` is
flown as is. Frame time, not wall: a starved machine slows the frames, and with them the count."""
STREAM_TIMEOUT_S = 10.0
"""Autopilot (frame) time in sync after which missing telemetry streams are a refusal."""
TAKEOFF_DETECT_S = 2.0
"""Frame time after the take-off command within which EXTENDED_SYS_STATE must leave ON_GROUND."""


class Phase(StrEnum):
    CONNECT = "connect"
    SETUP = "setup"
    SYNC = "sync"
    TAKEOFF = "takeoff"
    MISSION = "mission"
    HOLD = "hold"
    PASSIVE = "passive"
    LANDING = "landing"
    LINK_LOST = "link-lost"
    IDLE = "idle"


FLYING_PHASES = frozenset({Phase.TAKEOFF, Phase.MISSION, Phase.HOLD})


class Action(StrEnum):
    """What the daemon does for a transition (in the order given)."""

    SETUP = "setup"
    """Announce the autopilot, send our HEARTBEAT, read parameters and request the streams (then ``SetupDone``)."""
    START_FLIGHT = "start-flight"
    """GUIDED, arm, take off (then ``TakeoffAnswered``), or take over an armed vehicle (then ``TakeoverSeen``)."""
    TAKEOFF_STARTED = "takeoff-started"
    """Log the accepted take-off."""
    ADOPT = "adopt"
    """Log the vehicle found flying and its mission clock; count it as seen in GUIDED."""
    BEGIN_MISSION = "begin-mission"
    """Mission time zero := the previous frame; the ``flight`` record."""
    FLY_FRAME = "fly-frame"
    """This frame goes through the mission step (then ``MissionFrame``)."""
    COUNT_FRAME = "count-frame"
    END_FRAME = "end-frame"
    ANSWER = "answer"
    """Release the frame without a target (the lockstep answer)."""
    SEND_TARGET = "send-target"
    SEND_HOLD = "send-hold"
    LAND = "land"
    LAW_OFF = "law-off"
    HOLD_HERE = "hold-here"
    """Hold where the vehicle's position is next seen."""
    ENTER_HOLD = "enter-hold"
    """Stale position: law off, hold at the last fresh position (with a warning)."""
    WALL_HOLD = "wall-hold"
    """Stale by the wall clock: enter the hold and send the hold target at once."""
    MARK_GUIDED = "mark-guided"
    MARK_TAKEN_OVER = "mark-taken-over"
    """Another system has commanded the vehicle: the flight ends in ``EXIT_TAKEN_OVER``."""
    ENTER_LINK_LOST = "enter-link-lost"
    """Remember the phase to resume from, start the link-wait clock, forget the heartbeat and frame history."""
    RECONNECTED = "reconnected"
    RESTORE_PARAMS = "restore-params"


@dataclass(frozen=True)
class Limits:
    """The options the transitions depend on."""

    exit_on_link_loss: bool = False
    link_wait_s: float = math.inf
    heartbeat_timeout_s: float = 5.0
    """Without a HEARTBEAT for this long the link is lost: wall time in real time, autopilot time in lockstep."""
    stale_s: float = 0.5
    lockstep_dead_man_s: float = LOCKSTEP_DEAD_MAN_S
    """In lockstep, wall time without a HEARTBEAT after which the link is lost anyway."""
    contested_land: bool = True
    """Another system's target seen: land now (False: hold, law off, LAND at the land time)."""


@dataclass(frozen=True)
class HeartbeatSeen:
    """A HEARTBEAT of the trusted autopilot (``armed`` and ``mode`` already from it)."""

    armed: bool
    mode: int | None
    guided: bool
    seen_guided: bool
    """Whether the vehicle has been in GUIDED and armed during this flight."""
    resume_phase: Phase | None = None
    """The phase the link was lost in."""
    taken_over: bool = False
    """Another system has commanded the vehicle during this flight."""


@dataclass(frozen=True)
class SetupDone:
    """Parameters read and streams requested."""


@dataclass(frozen=True)
class FrameSeen:
    """A frame (SYSTEM_TIME) of the trusted autopilot."""

    ms: int
    last_ms: int | None
    rebooted: bool
    """SYSTEM_TIME went back: the autopilot rebooted."""
    missing_streams: tuple[str, ...] = ()
    lockstep: bool = False
    sync_elapsed_s: float | None = None
    """Autopilot (frame) time since the first frame of the sync phase (None: not started)."""
    in_air: bool = False
    """The latest EXTENDED_SYS_STATE says taking off or in the air."""
    since_takeoff_cmd_s: float = 0.0
    """Frame time since the frame the take-off was accepted on."""


@dataclass(frozen=True)
class TakeoffAnswered:
    """The outcome of GUIDED, arm and take-off: the first step refused (None: all accepted) and its result."""

    refused_step: str | None
    result: int | None = None


@dataclass(frozen=True)
class TakeoverSeen:
    """What ``companion.failsafe.takeover`` decided for a vehicle found armed."""

    decision: Takeover


@dataclass(frozen=True)
class MissionFrame:
    """One mission or hold frame, before its target goes out."""

    stale: bool
    """No fresh LOCAL_POSITION_NED within ``stale_s`` of frame time."""
    past_land_time: bool
    before_handover: bool
    hold_position_known: bool
    """A hold position is set, or a fresh position is known to hold at."""
    contested: bool = False
    """The autopilot holds a target another system sent (``companion.commander``)."""


@dataclass(frozen=True)
class WallTick:
    """A pass of the main loop (wall clock), after any due HEARTBEAT went out."""

    heartbeat_age_s: float | None = None
    """Wall time since the autopilot's latest HEARTBEAT (None: none yet)."""
    heartbeat_age_frame_s: float | None = None
    """Autopilot (frame) time since its latest HEARTBEAT: the latest frame's time minus that of the frame the
    HEARTBEAT came after (None: no frame yet). In lockstep this is simulated time."""
    link_lost_for_s: float | None = None
    """Wall time since the link was lost (None: not lost)."""
    lockstep: bool = False
    position_age_s: float | None = None
    """Wall time since the last new LOCAL_POSITION_NED (None: none yet)."""


Observation = HeartbeatSeen | SetupDone | FrameSeen | TakeoffAnswered | TakeoverSeen | MissionFrame | WallTick


@dataclass(frozen=True)
class Exit:
    code: int
    text: str


@dataclass(frozen=True)
class Transition:
    next: Phase
    actions: tuple[Action, ...] = ()
    event: tuple[str, str] | None = None
    """A log event (text, level) after the actions."""
    exit: Exit | None = None
    status: bool = False
    """Write the status line, last (wall ticks)."""


def transition(phase: Phase, obs: Observation, limits: Limits = Limits()) -> Transition:  # noqa: B008 - frozen
    """The next phase and the actions for ``obs`` seen in ``phase``."""
    if isinstance(obs, HeartbeatSeen):
        return _on_heartbeat(phase, obs)
    if isinstance(obs, SetupDone):
        return Transition(Phase.SYNC)
    if isinstance(obs, FrameSeen):
        return _on_frame(phase, obs, limits)
    if isinstance(obs, TakeoffAnswered):
        if obs.refused_step is None:
            return Transition(Phase.TAKEOFF, (Action.TAKEOFF_STARTED, Action.ANSWER))
        why = f"autopilot refused {obs.refused_step} (result {obs.result}); see its STATUSTEXTs in the log"
        return Transition(phase, (Action.ANSWER,), exit=Exit(EXIT_REFUSED, why))
    if isinstance(obs, TakeoverSeen):
        return _on_takeover(phase, obs.decision)
    if isinstance(obs, MissionFrame):
        return _on_mission_frame(phase, obs, limits)
    return _on_wall(phase, obs, limits)


def _link_lost(phase: Phase, why: str, limits: Limits) -> Transition:
    if limits.exit_on_link_loss:
        return Transition(phase, exit=Exit(EXIT_LINK_LOST, f"link lost: {why}"))
    limit = "" if math.isinf(limits.link_wait_s) else f" (at most {limits.link_wait_s:g} s)"
    return Transition(Phase.LINK_LOST, (Action.ENTER_LINK_LOST,),
                      event=(f"link lost: {why}; waiting for the autopilot{limit}", "warning"))


def _on_heartbeat(phase: Phase, hb: HeartbeatSeen) -> Transition:
    if phase == Phase.CONNECT:
        return Transition(Phase.SETUP, (Action.SETUP,))
    if phase == Phase.LINK_LOST:
        if not hb.armed:
            return Transition(Phase.IDLE, (Action.RECONNECTED,), event=(
                "autopilot back, disarmed (rebooted?): the companion does not re-arm; idle", "warning"))
        if hb.guided and hb.resume_phase in FLYING_PHASES:
            return Transition(Phase.HOLD, (Action.RECONNECTED, Action.LAW_OFF, Action.HOLD_HERE), event=(
                "autopilot back in GUIDED: holding position (the mission is not resumed)", "warning"))
        return Transition(Phase.PASSIVE, (Action.RECONNECTED,),
                          event=(f"autopilot back in mode {hb.mode}: passive", "warning"))
    if phase in FLYING_PHASES:
        if hb.guided and hb.armed:
            return Transition(phase, (Action.MARK_GUIDED,))
        if not hb.guided and hb.seen_guided:
            return Transition(Phase.PASSIVE, (Action.MARK_TAKEN_OVER,), event=(
                f"vehicle left GUIDED (mode {hb.mode}) without the companion asking: another system took over; "
                f"no more commands, exit {EXIT_TAKEN_OVER} at the disarm", "warning"))
        if not hb.armed and hb.seen_guided:
            return Transition(phase, exit=Exit(EXIT_ABORTED, "vehicle disarmed in flight"))
        return Transition(phase)
    if phase in (Phase.LANDING, Phase.PASSIVE) and not hb.armed:
        if hb.taken_over:
            end = Exit(EXIT_TAKEN_OVER, "landed and disarmed after another system commanded the vehicle")
        elif phase == Phase.LANDING:
            end = Exit(EXIT_OK, "landed and disarmed")
        else:
            end = Exit(EXIT_ABORTED, "vehicle disarmed after the pilot took over")
        return Transition(phase, (Action.RESTORE_PARAMS,), exit=end)
    return Transition(phase)


def _on_frame(phase: Phase, f: FrameSeen, limits: Limits) -> Transition:
    if f.last_ms is not None and f.ms == f.last_ms:
        # the same frame again: a lockstep SITL repeats the frame it waits at once per wall second, for a client
        # that lost it or has just (re)started. Release it again; it is not a new frame for the pipeline.
        return Transition(phase, (Action.ANSWER,))
    if f.rebooted:
        return _link_lost(phase, f"autopilot rebooted (SYSTEM_TIME went back from {f.last_ms} to {f.ms} ms)", limits)
    count, end = Action.COUNT_FRAME, Action.END_FRAME
    if phase == Phase.SYNC:
        waited = f.sync_elapsed_s is not None and f.sync_elapsed_s > LOCKSTEP_WAIT_S
        if not f.missing_streams and (f.lockstep or waited):
            return Transition(phase, (count, Action.START_FLIGHT, end))
        if waited and f.sync_elapsed_s is not None and f.sync_elapsed_s > STREAM_TIMEOUT_S:
            why = f"streams missing after {STREAM_TIMEOUT_S:g} s: {', '.join(f.missing_streams)}"
            return Transition(phase, (count, end), exit=Exit(EXIT_REFUSED, why))
        return Transition(phase, (count, Action.ANSWER, end))
    if phase == Phase.TAKEOFF:
        if f.in_air:
            return Transition(Phase.MISSION, (count, Action.BEGIN_MISSION, Action.FLY_FRAME, end))
        if f.since_takeoff_cmd_s > TAKEOFF_DETECT_S:
            why = "the take-off did not start (EXTENDED_SYS_STATE still on the ground)"
            return Transition(phase, (count, Action.ANSWER, end), exit=Exit(EXIT_REFUSED, why))
        return Transition(phase, (count, Action.ANSWER, end))
    if phase in (Phase.MISSION, Phase.HOLD):
        return Transition(phase, (count, Action.FLY_FRAME, end))
    return Transition(phase, (count, Action.ANSWER, end))


def _on_takeover(phase: Phase, d: Takeover) -> Transition:
    if d == Takeover.REFUSE:
        why = "vehicle already armed on the ground: the companion only starts a mission from the ground"
        return Transition(phase, (Action.ANSWER,), exit=Exit(EXIT_REFUSED, why))
    if d == Takeover.GROUNDED:
        why = ("the previous run of this log was interrupted in flight and the vehicle is on the ground now (a "
               "failsafe landing?): the mission is not flown again without --resume")
        return Transition(phase, (Action.ANSWER,), exit=Exit(EXIT_REFUSED, why))
    if d == Takeover.HOLD:
        return Transition(Phase.HOLD, (Action.ADOPT, Action.LAW_OFF, Action.HOLD_HERE, Action.FLY_FRAME))
    if d == Takeover.LAND:
        return Transition(Phase.LANDING, (Action.ADOPT, Action.LAND))
    return Transition(Phase.LANDING if d == Takeover.LANDING else Phase.PASSIVE, (Action.ADOPT, Action.ANSWER))


def _on_mission_frame(phase: Phase, m: MissionFrame, limits: Limits) -> Transition:
    pre: tuple[Action, ...] = ()
    if m.contested and (limits.contested_land or phase == Phase.MISSION):
        if limits.contested_land:
            return Transition(Phase.LANDING, (Action.LAND,))
        phase, pre = Phase.HOLD, (Action.ENTER_HOLD,)
    if m.stale and phase == Phase.MISSION:
        phase, pre = Phase.HOLD, (Action.ENTER_HOLD,)
    if m.past_land_time:
        return Transition(Phase.LANDING, (*pre, Action.LAND))
    if phase == Phase.HOLD:
        return Transition(phase, (*pre, Action.SEND_HOLD if m.hold_position_known else Action.ANSWER))
    if m.before_handover or m.stale:
        return Transition(phase, (*pre, Action.ANSWER))
    return Transition(phase, (*pre, Action.SEND_TARGET))


def heartbeat_silence(w: WallTick, limits: Limits) -> str | None:
    """Why the autopilot counts as gone (None: it does not).

    Real time: ``heartbeat_timeout_s`` of wall time, as always. Lockstep: ``heartbeat_timeout_s`` of the
    autopilot's own (frame) time, because its clock, its heartbeats and our answers advance together, and a busy
    machine or a stopped process only stretches them in wall time; plus ``lockstep_dead_man_s`` of wall time for
    a vehicle that is gone (its clock stops then, and would never run out)."""
    if w.heartbeat_age_s is None:
        return None
    timeout = limits.heartbeat_timeout_s
    if not w.lockstep:
        return f"no HEARTBEAT for {timeout:g} s" if w.heartbeat_age_s > timeout else None
    if w.heartbeat_age_frame_s is not None and w.heartbeat_age_frame_s > timeout:
        return f"no HEARTBEAT for {timeout:g} s of autopilot time"
    if w.heartbeat_age_s > limits.lockstep_dead_man_s:
        return f"no HEARTBEAT for {limits.lockstep_dead_man_s:g} s (wall, in lockstep)"
    return None


def _on_wall(phase: Phase, w: WallTick, limits: Limits) -> Transition:
    silence = heartbeat_silence(w, limits) if phase not in (Phase.CONNECT, Phase.LINK_LOST) else None
    if silence is not None:
        t = _link_lost(phase, silence, limits)
        return Transition(t.next, t.actions, t.event, t.exit, status=True)
    if phase == Phase.LINK_LOST and w.link_lost_for_s is not None and w.link_lost_for_s > limits.link_wait_s:
        why = f"link lost: the autopilot did not come back within {limits.link_wait_s:g} s"
        return Transition(phase, exit=Exit(EXIT_LINK_LOST, why))
    if (
        phase == Phase.MISSION
        and not w.lockstep
        and w.position_age_s is not None
        and w.position_age_s > limits.stale_s
    ):
        return Transition(Phase.HOLD, (Action.WALL_HOLD,), status=True)
    return Transition(phase, status=True)
