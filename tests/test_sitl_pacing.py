"""The SITL's pacing (sitl.mav.pacing.Pacer) on a fake wall clock: simulated time against wall time in real
time and at a speedup, the resynchronisation of a run that fell behind, and the lockstep handshake."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import pytest

from flightcore.wire.protocol import LOCKSTEP_OFF_TEXT, LOCKSTEP_ON_TEXT
from sitl.mav.pacing import FRAME_SPIN_S, LOCKSTEP_DEAD_MAN_S, MAX_LAG_S, REPEAT_S, Pacer
from sitl.mav.server import ServerOptions

TICK_US = 2000
FRAME_US = 10_000


class FakeWall:
    """A wall clock that advances only when waited on (and by ``read_s`` per read, so spins end)."""

    def __init__(self, read_s: float = 0.0, ready_after_s: float | None = None) -> None:
        self.t_s = 1000.0
        self.read_s = read_s
        self.waits: list[float] = []
        self.ready_at_s = None if ready_after_s is None else self.t_s + ready_after_s

    def clock(self) -> float:
        self.t_s += self.read_s
        return self.t_s

    def wait(self, timeout_s: float) -> list[Any]:
        self.waits.append(timeout_s)
        self.t_s += timeout_s
        return ["sock"] if self.ready_at_s is not None and self.t_s >= self.ready_at_s else []


def _pacer(wall: FakeWall, lockstep: bool = False, speedup: float = 1.0, answers: bool = False,
           timeout_s: float = 0.5, repeat: Any = lambda: None) -> tuple[Pacer, list]:
    texts: list[str] = []
    pacer = Pacer(
        lockstep, speedup, timeout_s, wall.wait, lambda _socks, ms: answers and ms is not None,
        lambda _sev, text: texts.append(text), lambda: False, wall.clock, repeat,
    )  # fmt: skip
    return pacer, texts


@pytest.mark.parametrize("speedup", [1.0, 4.0, 50.0])
def test_real_time_pacing_counts_simulated_time(speedup: float) -> None:
    wall = FakeWall(read_s=1e-6)
    pacer, _ = _pacer(wall, speedup=speedup)
    pacer.sync(0)
    start = wall.t_s
    n = 1000  # 2 s of simulated time
    for k in range(1, n + 1):
        pacer.pace(k * TICK_US, frame=False, next_is_frame=k * TICK_US % FRAME_US == 0)
        assert wall.t_s >= pacer.deadline_s(k * TICK_US)  # never early
    assert wall.t_s - start == pytest.approx(n * TICK_US * 1e-6 / speedup, abs=1e-4)
    assert pacer.deadline_s(n * TICK_US) - start == pytest.approx(2.0 / speedup)


def test_frames_are_approached_by_polling_not_sleeping() -> None:
    wall = FakeWall(read_s=1e-6)
    pacer, _ = _pacer(wall)
    pacer.sync(0)
    pacer.pace(FRAME_US, frame=False, next_is_frame=True)
    assert wall.waits[0] == pytest.approx(FRAME_US * 1e-6 - FRAME_SPIN_S, abs=1e-5)  # then the clock is polled
    assert wall.t_s >= pacer.deadline_s(FRAME_US)


def test_a_run_that_falls_behind_resynchronises_instead_of_bursting() -> None:
    wall = FakeWall()
    pacer, _ = _pacer(wall)
    pacer.sync(0)
    wall.t_s += MAX_LAG_S + 0.2  # a slow tick
    behind = wall.t_s
    pacer.pace(TICK_US, frame=False, next_is_frame=False)
    assert wall.t_s == behind and not wall.waits  # no sleep: late already
    assert pacer.deadline_s(TICK_US) == behind  # ... and the clock now counts from here
    assert pacer.deadline_s(2 * TICK_US) == pytest.approx(behind + TICK_US * 1e-6)
    # a small lag is caught up instead
    pacer.sync(0)
    wall.t_s += MAX_LAG_S / 2
    pacer.pace(TICK_US, frame=False, next_is_frame=False)
    assert pacer.deadline_s(TICK_US) < wall.t_s


def test_lockstep_paces_at_real_time_whatever_the_speedup() -> None:
    wall = FakeWall()
    pacer, _ = _pacer(wall, lockstep=True, speedup=20.0)
    pacer.sync(0)
    assert pacer.deadline_s(1_000_000) - wall.t_s == pytest.approx(1.0)


def test_lockstep_answers_engage_and_timeouts_fall_back() -> None:
    wall = FakeWall(read_s=1e-5)
    pacer, texts = _pacer(wall, lockstep=True)
    pacer.mark_frame(20_000)
    assert not pacer.is_answer(SimpleNamespace(time_boot_ms=10)) and not pacer.locked
    assert not pacer.is_answer(SimpleNamespace())
    assert pacer.is_answer(SimpleNamespace(time_boot_ms=20)) and pacer.locked and pacer.waiting_for_answers
    assert pacer.is_answer(SimpleNamespace(time_boot_ms=20)) and pacer.answers == 2
    assert texts == [LOCKSTEP_ON_TEXT]
    start = wall.t_s
    pacer.wait_answer(20, 20_000)  # nobody answers
    assert wall.t_s - start == pytest.approx(0.5, abs=1e-3) and max(wall.waits) <= 0.1 + 1e-12
    assert not pacer.locked and pacer.fallbacks == 1 and texts[-1] == LOCKSTEP_OFF_TEXT
    assert pacer.deadline_s(20_000) == pytest.approx(wall.t_s, abs=1e-4)  # real time from where it stopped


def test_lockstep_wait_ends_at_the_answer() -> None:
    wall = FakeWall(read_s=1e-4, ready_after_s=0.05)
    pacer, texts = _pacer(wall, lockstep=True, answers=True)
    pacer.locked = True
    start = wall.t_s
    pacer.wait_answer(20, 20_000)
    assert pacer.locked and pacer.fallbacks == 0 and not texts
    assert 0.05 <= wall.t_s - start < 0.2


def test_real_time_pacer_never_takes_answers() -> None:
    pacer, _ = _pacer(FakeWall(), lockstep=False)
    pacer.mark_frame(20_000)
    assert pacer.latest_frame_ms == -1 and not pacer.is_answer(SimpleNamespace(time_boot_ms=20))


def test_a_stopped_client_stops_simulated_time_and_gets_the_frame_again() -> None:
    """The client is stopped (or starved) for 7 s of wall time: with the default timeout lockstep holds the frame
    (simulated time does not run on in real time, so no failsafe of the vehicle fires), sends it again every
    second, and the late answer goes on in lockstep, announced again for a client that (re)started meanwhile."""
    assert ServerOptions.__dataclass_fields__["lockstep_timeout_s"].default == LOCKSTEP_DEAD_MAN_S >= 60.0
    wall = FakeWall(read_s=1e-4, ready_after_s=7.0)
    repeats: list[float] = []
    pacer, texts = _pacer(wall, lockstep=True, answers=True, timeout_s=LOCKSTEP_DEAD_MAN_S,
                          repeat=lambda: repeats.append(wall.t_s))
    pacer.locked = True
    start = wall.t_s
    pacer.wait_answer(20, 20_000)
    assert pacer.locked and pacer.fallbacks == 0 and 7.0 <= wall.t_s - start < 7.2
    assert len(repeats) == pacer.repeats == 6  # at 1, 2, ... 6 s; the answer came at 7 s
    assert [round(t - start, 1) for t in repeats] == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    assert texts == [LOCKSTEP_ON_TEXT]


def test_a_client_gone_for_the_dead_man_time_falls_back_to_real_time() -> None:
    wall = FakeWall(read_s=1e-3)
    pacer, texts = _pacer(wall, lockstep=True, timeout_s=LOCKSTEP_DEAD_MAN_S)
    pacer.locked = True
    start = wall.t_s
    pacer.wait_answer(20, 20_000)
    assert wall.t_s - start == pytest.approx(LOCKSTEP_DEAD_MAN_S, abs=0.2)
    assert not pacer.locked and pacer.fallbacks == 1 and texts == [LOCKSTEP_OFF_TEXT]
    assert pacer.repeats == pytest.approx(LOCKSTEP_DEAD_MAN_S / REPEAT_S, abs=1)
