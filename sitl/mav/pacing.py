"""How simulation time maps to wall time: real time (times ``speedup``) or lockstep on a client's answers.

- real time / ``speedup``: tick k runs when the wall clock reaches start + k * tick / speedup; a run that falls
  more than ``MAX_LAG_S`` behind resynchronises instead of bursting. Before a telemetry frame the last
  ``FRAME_SPIN_S`` are spent polling the clock rather than sleeping, so the frame goes out on time.
- lockstep: after each frame the loop waits until a client answers it (any message whose ``time_boot_ms`` is
  the frame's). Simulated time stops meanwhile, and with it every timer of the vehicle (GUID_TIMEOUT, the
  failsafe LAND, the heartbeat): a client that is slow, starved or stopped for a while costs wall time only.
  While it waits the loop repeats the frame (HEARTBEAT and SYSTEM_TIME, ``repeat``) every ``REPEAT_S`` of wall
  time, so a client that lost it, or one (re)started meanwhile, finds the vehicle and can answer. Only with no
  answer for ``timeout_s`` of wall time (``LOCKSTEP_DEAD_MAN_S`` by default: the client is gone) does it fall
  back to real-time pacing, where the vehicle's own failsafes act, until an answer for the latest frame arrives.

The pacer owns the clocks and the lockstep state only; the sockets and the messages are the server's, reached
through the ``wait`` and ``poll`` callbacks (and the clock is injectable, so the logic is testable).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from flightcore.wire import mavlink
from flightcore.wire.protocol import LOCKSTEP_OFF_TEXT, LOCKSTEP_ON_TEXT

LOCKSTEP_SPIN_S = 0.001
"""A lockstep wait polls this long before it sleeps (the answer usually comes sooner; waking up is slow)."""
FRAME_SPIN_S = 0.0005
"""Real-time pacing polls the clock for the last this-many seconds before a telemetry frame."""
WAIT_SLICE_S = 0.1
"""Longest single sleep of a lockstep wait, so a signal stops the process promptly."""
MAX_LAG_S = 0.1
"""Real-time pacing that falls further behind than this resynchronises instead of bursting."""
LOCKSTEP_DEAD_MAN_S = 60.0
"""Default ``--lockstep-timeout-s``: wall time without an answer after which the client counts as gone and the
vehicle flies on in real time (its failsafes then hold and land it). Long, because in lockstep a missing answer
usually means a busy machine or a stopped process, which must not change the flight."""
REPEAT_S = 1.0
"""While a lockstep frame waits for its answer, it is sent again this often (wall)."""

Wait = Callable[[float], list[Any]]
"""Wait up to this many seconds (wall) for input; the sockets that are ready."""
Poll = Callable[[list[Any], "int | None"], bool]
"""Handle the input of these sockets; with a frame time (ms), True once a message answered that frame."""


class Pacer:
    """The SITL's clock discipline: when the next tick may run, and the lockstep handshake."""

    def __init__(
        self,
        lockstep: bool,
        speedup: float,
        timeout_s: float,
        wait: Wait,
        poll: Poll,
        notify: Callable[[int, str], None],
        stopped: Callable[[], bool],
        clock: Callable[[], float] = time.perf_counter,
        repeat: Callable[[], None] = lambda: None,
    ) -> None:
        self.lockstep = lockstep
        self.speed = 1.0 if lockstep else speedup
        """Simulated seconds per wall second when pacing in real time (lockstep falls back to 1)."""
        self.timeout_s = timeout_s
        self._wait, self._poll, self._notify, self._stopped, self._clock = wait, poll, notify, stopped, clock
        self._repeat = repeat
        self.locked = False
        """Lockstep engaged: the loop waits for an answer at every frame instead of pacing in real time."""
        self.answers = 0
        self.fallbacks = 0
        self.repeats = 0
        """Frames sent again while waiting for their answer."""
        self.latest_frame_ms = -1
        """time_boot_ms of the latest lockstep frame (-1: none yet)."""
        self._wall_ref = clock()
        self._sim_ref_us = 0

    @property
    def waiting_for_answers(self) -> bool:
        return self.lockstep and self.locked

    def sync(self, sim_us: int) -> None:
        """Simulation time ``sim_us`` is now (wall)."""
        self._wall_ref, self._sim_ref_us = self._clock(), sim_us

    def deadline_s(self, sim_us: int) -> float:
        """Wall time (clock seconds) at which simulation time ``sim_us`` is due in real-time pacing."""
        return self._wall_ref + (sim_us - self._sim_ref_us) * 1e-6 / self.speed

    def mark_frame(self, now_us: int) -> None:
        """A telemetry frame at ``now_us`` goes out: in lockstep its time is what a client must answer."""
        if self.lockstep:
            self.latest_frame_ms = now_us // 1000

    def is_answer(self, msg: Any) -> bool:
        """Whether ``msg`` answers the latest frame; the first answer engages lockstep."""
        if not (self.lockstep and getattr(msg, "time_boot_ms", None) == self.latest_frame_ms >= 0):
            return False
        self.answers += 1
        if not self.locked:
            self.locked = True
            self._notify(mavlink.MAV_SEVERITY_INFO, LOCKSTEP_ON_TEXT)
        return True

    def pace(self, next_us: int, frame: bool, next_is_frame: bool) -> None:
        """Sleep until the wall clock reaches simulation time ``next_us``, handling input as it arrives.

        Input is also read on every frame, so a run that cannot keep up still hears its clients.
        """
        target = self.deadline_s(next_us)
        if frame:
            ready = self._wait(0.0)
            if ready:
                self._poll(ready, None)
        while not self._stopped() and not self.waiting_for_answers:
            now = self._clock()
            if now >= target:
                if now - target > MAX_LAG_S:
                    self._wall_ref, self._sim_ref_us = now, next_us
                return
            sleep = target - now - (FRAME_SPIN_S if next_is_frame else 0.0)
            if sleep <= 0.0:
                continue
            ready = self._wait(sleep)
            if ready:
                self._poll(ready, None)

    def wait_answer(self, frame_ms: int, now_us: int) -> None:
        """Lockstep: hold the frame at ``now_us`` until it is answered (sending it again every ``REPEAT_S``), or
        fall back to real time after ``timeout_s`` (wall) without an answer. An answer to a repeated frame says
        ``Lockstep: engaged`` again, for a client that started while the vehicle waited."""
        clock = self._clock
        start = clock()
        deadline = start + self.timeout_s
        spin_until = start + LOCKSTEP_SPIN_S
        next_repeat = start + REPEAT_S
        repeated = False
        remaining = self.timeout_s
        while not self._stopped():
            ready = self._wait(0.0 if clock() < spin_until else min(remaining, WAIT_SLICE_S))
            if ready and self._poll(ready, frame_ms):
                if repeated:
                    self._notify(mavlink.MAV_SEVERITY_INFO, LOCKSTEP_ON_TEXT)
                return
            now = clock()
            if now >= next_repeat:
                self._repeat()
                self.repeats += 1
                repeated = True
                next_repeat = max(next_repeat + REPEAT_S, now)
            remaining = deadline - now
            if remaining <= 0.0:
                self.locked = False
                self.fallbacks += 1
                self.sync(now_us)
                self._notify(mavlink.MAV_SEVERITY_WARNING, LOCKSTEP_OFF_TEXT)
                return
