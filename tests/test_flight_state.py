"""The flight state machine on its own: ``companion.flight_state.transition`` with typed observations, no
sockets (the daemon's end-to-end behaviour is in ``tests/test_companion_daemon.py``)."""

from __future__ import annotations

import math

import pytest

from companion.failsafe import Takeover
from companion.flight_state import (
    EXIT_ABORTED,
    EXIT_LINK_LOST,
    EXIT_OK,
    EXIT_REFUSED,
    LOCKSTEP_WAIT_S,
    STREAM_TIMEOUT_S,
    TAKEOFF_DETECT_S,
    Action,
    FrameSeen,
    HeartbeatSeen,
    Limits,
    MissionFrame,
    Phase,
    SetupDone,
    TakeoffAnswered,
    TakeoverSeen,
    WallTick,
    transition,
)

P = Phase
A = Action
GUIDED_MODE, LAND_MODE = 4, 9


def hb(armed: bool = True, guided: bool = True, seen: bool = True, resume: Phase | None = None) -> HeartbeatSeen:
    return HeartbeatSeen(armed, GUIDED_MODE if guided else LAND_MODE, guided, seen, resume)


def frame(**kw: object) -> FrameSeen:
    return FrameSeen(**{"ms": 5000, "last_ms": 4990, "rebooted": False, **kw})  # type: ignore[arg-type]


def test_connect_setup_sync() -> None:
    t = transition(P.CONNECT, hb(armed=False, seen=False))
    assert (t.next, t.actions, t.exit) == (P.SETUP, (A.SETUP,), None)
    assert transition(P.SETUP, SetupDone()).next == P.SYNC


def test_sync_waits_for_lockstep_and_streams_then_starts_the_flight() -> None:
    assert transition(P.SYNC, frame(lockstep=False, sync_elapsed_s=0.5)).actions == (
        A.COUNT_FRAME, A.ANSWER, A.END_FRAME)
    start = (A.COUNT_FRAME, A.START_FLIGHT, A.END_FRAME)
    assert transition(P.SYNC, frame(lockstep=True, sync_elapsed_s=0.1)).actions == start
    assert transition(P.SYNC, frame(lockstep=False, sync_elapsed_s=LOCKSTEP_WAIT_S + 0.1)).actions == start
    missing = frame(lockstep=True, missing_streams=("HIGHRES_IMU",), sync_elapsed_s=LOCKSTEP_WAIT_S + 1.0)
    assert A.ANSWER in transition(P.SYNC, missing).actions  # not yet a refusal
    late = frame(missing_streams=("HIGHRES_IMU", "ATTITUDE"), sync_elapsed_s=STREAM_TIMEOUT_S + 0.1)
    t = transition(P.SYNC, late)
    assert t.exit is not None and t.exit.code == EXIT_REFUSED and "HIGHRES_IMU, ATTITUDE" in t.exit.text
    assert A.ANSWER not in t.actions


def test_takeoff_answers_and_detection() -> None:
    t = transition(P.SYNC, TakeoffAnswered(None))
    assert (t.next, t.actions) == (P.TAKEOFF, (A.TAKEOFF_STARTED, A.ANSWER))
    t = transition(P.SYNC, TakeoffAnswered("arm", 4))
    assert t.next == P.SYNC and t.exit is not None and t.exit.code == EXIT_REFUSED
    assert "refused arm (result 4)" in t.exit.text
    t = transition(P.TAKEOFF, frame(in_air=True))
    assert (t.next, t.actions) == (P.MISSION, (A.COUNT_FRAME, A.BEGIN_MISSION, A.FLY_FRAME, A.END_FRAME))
    assert transition(P.TAKEOFF, frame(since_takeoff_cmd_s=TAKEOFF_DETECT_S)).exit is None
    t = transition(P.TAKEOFF, frame(since_takeoff_cmd_s=TAKEOFF_DETECT_S + 0.01))
    assert t.exit is not None and t.exit.code == EXIT_REFUSED


@pytest.mark.parametrize("phase", [P.MISSION, P.HOLD])
def test_mission_and_hold_frames_fly(phase: Phase) -> None:
    assert transition(phase, frame()).actions == (A.COUNT_FRAME, A.FLY_FRAME, A.END_FRAME)


def test_mission_frame_sends_target_answer_hold_or_land() -> None:
    def mf(stale: bool = False, land: bool = False, handover: bool = False, known: bool = True) -> MissionFrame:
        return MissionFrame(stale, land, handover, known)

    assert transition(P.MISSION, mf()).actions == (A.SEND_TARGET,)
    assert transition(P.MISSION, mf(handover=True)).actions == (A.ANSWER,)
    t = transition(P.MISSION, mf(stale=True))
    assert (t.next, t.actions) == (P.HOLD, (A.ENTER_HOLD, A.SEND_HOLD))
    assert transition(P.MISSION, mf(stale=True, known=False)).actions == (A.ENTER_HOLD, A.ANSWER)
    t = transition(P.HOLD, mf(stale=True))
    assert (t.next, t.actions) == (P.HOLD, (A.SEND_HOLD,))  # already holding: no second hold entry
    t = transition(P.MISSION, mf(stale=True, land=True))
    assert (t.next, t.actions) == (P.LANDING, (A.ENTER_HOLD, A.LAND))
    assert transition(P.HOLD, mf(land=True)).next == P.LANDING


def test_pilot_takes_over_and_disarms() -> None:
    assert transition(P.MISSION, hb(seen=False)).actions == (A.MARK_GUIDED,)
    t = transition(P.MISSION, hb(guided=False))
    assert t.next == P.PASSIVE and t.event is not None and t.event[1] == "warning" and t.exit is None
    assert transition(P.TAKEOFF, hb(guided=False, seen=False)).next == P.TAKEOFF  # never in GUIDED yet
    t = transition(P.HOLD, hb(armed=False))
    assert t.exit is not None and t.exit.code == EXIT_ABORTED
    t = transition(P.PASSIVE, hb(armed=False, guided=False))
    assert t.actions == (A.RESTORE_PARAMS,) and t.exit is not None and t.exit.code == EXIT_ABORTED
    t = transition(P.LANDING, hb(armed=False, guided=False))
    assert t.actions == (A.RESTORE_PARAMS,) and t.exit is not None and t.exit.code == EXIT_OK
    assert transition(P.LANDING, hb(armed=True, guided=False)).exit is None


def test_link_loss_waits_or_exits() -> None:
    t = transition(P.MISSION, WallTick(heartbeat_age_s=5.1))
    assert (t.next, t.actions, t.exit, t.status) == (P.LINK_LOST, (A.ENTER_LINK_LOST,), None, True)
    assert t.event is not None and "no HEARTBEAT for 5 s" in t.event[0]
    t = transition(P.MISSION, WallTick(heartbeat_age_s=5.1), Limits(exit_on_link_loss=True))
    assert t.next == P.MISSION and t.exit is not None and t.exit.code == EXIT_LINK_LOST
    assert transition(P.CONNECT, WallTick(heartbeat_age_s=5.1)).next == P.CONNECT
    limits = Limits(link_wait_s=3.0)
    assert transition(P.LINK_LOST, WallTick(link_lost_for_s=2.9), limits).exit is None
    t = transition(P.LINK_LOST, WallTick(link_lost_for_s=3.1), limits)
    assert t.exit is not None and t.exit.code == EXIT_LINK_LOST and not t.status
    t = transition(P.MISSION, frame(rebooted=True, last_ms=90_000, ms=1_000))
    assert t.next == P.LINK_LOST and A.COUNT_FRAME not in t.actions
    assert t.event is not None and "from 90000 to 1000 ms" in t.event[0]


def test_busy_machine_in_lockstep_is_not_a_link_loss() -> None:
    """Wall time runs ahead (the machine is busy, or our process was stopped) while the autopilot's time does
    not: in lockstep that is no link loss, however long, up to the wall-clock dead-man."""
    busy = WallTick(heartbeat_age_s=30.0, heartbeat_age_frame_s=0.4, lockstep=True)
    assert transition(P.MISSION, busy).next == P.MISSION
    assert transition(P.MISSION, busy, Limits(exit_on_link_loss=True)).exit is None
    gone = WallTick(heartbeat_age_s=60.5, heartbeat_age_frame_s=0.4, lockstep=True)
    t = transition(P.MISSION, gone, Limits(exit_on_link_loss=True, lockstep_dead_man_s=60.0))
    assert t.exit is not None and t.exit.code == EXIT_LINK_LOST and "60 s (wall, in lockstep)" in t.exit.text


def test_real_time_link_loss_is_wall_time_as_before() -> None:
    busy = WallTick(heartbeat_age_s=30.0, heartbeat_age_frame_s=0.4, lockstep=False)
    t = transition(P.MISSION, busy, Limits(exit_on_link_loss=True))
    assert t.exit is not None and t.exit.code == EXIT_LINK_LOST and t.exit.text == "link lost: no HEARTBEAT for 5 s"
    assert transition(P.MISSION, WallTick(heartbeat_age_s=4.9, heartbeat_age_frame_s=9.0)).next == P.MISSION


def test_lockstep_link_loss_counts_autopilot_time() -> None:
    """Frames keep coming but no HEARTBEAT among them for 5 s of the autopilot's time: lost, even if little wall
    time passed (a lockstep run faster than real time)."""
    t = transition(P.MISSION, WallTick(heartbeat_age_s=0.3, heartbeat_age_frame_s=5.1, lockstep=True))
    assert t.next == P.LINK_LOST and t.event is not None and "5 s of autopilot time" in t.event[0]
    assert transition(P.MISSION, WallTick(heartbeat_age_s=0.3, heartbeat_age_frame_s=4.9, lockstep=True)).next \
        == P.MISSION
    assert transition(P.MISSION, WallTick(heartbeat_age_s=None, lockstep=True)).next == P.MISSION


def test_a_repeated_frame_is_answered_again_and_nothing_else() -> None:
    """A lockstep SITL repeats the frame it waits at: the repeat is released again, not flown a second time."""
    for phase in (P.SYNC, P.TAKEOFF, P.MISSION, P.HOLD, P.LANDING, P.PASSIVE):
        t = transition(phase, frame(ms=20_000, last_ms=20_000, lockstep=True, in_air=True))
        assert (t.next, t.actions, t.exit) == (phase, (A.ANSWER,), None)


def test_reconnect_holds_only_a_flying_guided_vehicle() -> None:
    t = transition(P.LINK_LOST, hb(resume=P.MISSION))
    assert (t.next, t.actions) == (P.HOLD, (A.RECONNECTED, A.LAW_OFF, A.HOLD_HERE))
    assert transition(P.LINK_LOST, hb(resume=P.LANDING)).next == P.PASSIVE
    assert transition(P.LINK_LOST, hb(guided=False, resume=P.MISSION)).next == P.PASSIVE
    assert transition(P.LINK_LOST, hb(armed=False, resume=P.MISSION)).next == P.IDLE


def test_wall_stale_position_holds_only_in_real_time() -> None:
    limits = Limits(stale_s=0.5)
    t = transition(P.MISSION, WallTick(position_age_s=0.6), limits)
    assert (t.next, t.actions) == (P.HOLD, (A.WALL_HOLD,))
    assert transition(P.MISSION, WallTick(lockstep=True, position_age_s=0.6), limits).next == P.MISSION
    assert transition(P.MISSION, WallTick(position_age_s=0.4), limits).next == P.MISSION
    assert transition(P.HOLD, WallTick(position_age_s=math.inf), limits).actions == ()


@pytest.mark.parametrize(
    ("decision", "phase", "last"),
    [
        (Takeover.HOLD, P.HOLD, A.FLY_FRAME),
        (Takeover.LAND, P.LANDING, A.LAND),
        (Takeover.LANDING, P.LANDING, A.ANSWER),
        (Takeover.PASSIVE, P.PASSIVE, A.ANSWER),
    ],
)
def test_takeover_of_a_flying_vehicle(decision: Takeover, phase: Phase, last: Action) -> None:
    t = transition(P.SYNC, TakeoverSeen(decision))
    assert t.next == phase and t.actions[0] == A.ADOPT and t.actions[-1] == last and t.exit is None


def test_takeover_refused_on_the_ground() -> None:
    t = transition(P.SYNC, TakeoverSeen(Takeover.REFUSE))
    assert t.next == P.SYNC and t.actions == (A.ANSWER,) and t.exit is not None and t.exit.code == EXIT_REFUSED
