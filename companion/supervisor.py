"""The supervisor: how much of the law's correction to trust, frame by frame, from what the companion can see.

"Never worse than off": a correction computed from late, bursty or missing frames, or by a starved process, acts
on a payload that has moved on, and a stiff correction loop with tens of milliseconds of unseen delay rings the
payload instead of calming it. The supervisor measures, per frame:

- the **delay variation** of the frames: ``arrival - frame time`` against its running minimum over
  ``baseline_window_s`` (the link's fixed latency and the clock offset cancel; what remains is jitter, a burst
  after a stall, or the companion reading late because it was starved), held at its peak over ``peak_window_s``;
- the **gap** since the previous frame, in frame periods (lost frames), the period being the median gap seen;
- the companion's own **processing lag** (arrival to send) of the previous frame.

Each gives a health in [0, 1] (1 up to its ``*_ok`` value, 0 from its ``*_bad`` value, linear between); the
weight follows the lowest, falling at most ``1 / fade_down_s`` per second and rising at most ``1 / fade_up_s``.
The pipeline sends ``off + weight x (law - off)``: at weight 0 exactly the mission reference. Pure: time is the
frames' own; the caller supplies arrival times (none in-process or in lockstep, where the simulation waits for
the companion and a wall-clock delay means nothing).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from companion.model import SupervisorParams

PERIOD_SAMPLES = 50
"""Frame gaps kept for the median frame period."""


def ramp_health(x: float, ok: float, bad: float) -> float:
    """1 at or below ``ok``, 0 at or above ``bad``, linear between."""
    if x <= ok:
        return 1.0
    if x >= bad:
        return 0.0
    return (bad - x) / (bad - ok)


@dataclass(frozen=True, slots=True)
class Health:
    """One frame's figures and the resulting weight (for the log and the tests)."""

    delay_var_s: float
    gap_periods: float
    lag_s: float
    target: float
    weight: float


class _WindowMin:
    """Running minimum (or, negated, maximum) of (t, v) samples over the last ``window_s`` seconds."""

    def __init__(self, window_s: float) -> None:
        self.window_s = window_s
        self._q: deque[tuple[float, float]] = deque()

    def push(self, t: float, v: float) -> float:
        q = self._q
        while q and q[-1][1] >= v:
            q.pop()
        q.append((t, v))
        while q[0][0] < t - self.window_s:
            q.popleft()
        return q[0][1]


class Supervisor:
    """Weight of the correction, updated on each frame (``update``)."""

    def __init__(self, p: SupervisorParams) -> None:
        self.p = p
        self.weight = 1.0
        self.health: Health | None = None
        self._t = -math.inf
        self._gaps: deque[float] = deque(maxlen=PERIOD_SAMPLES)
        self._base = _WindowMin(p.baseline_window_s)
        self._peak = _WindowMin(p.peak_window_s)

    def update(self, frame_t_s: float, arrival_s: float | None = None, lag_s: float = 0.0) -> float:
        """The weight for the frame of time ``frame_t_s`` that arrived at ``arrival_s`` (any clock; None: on
        time), the previous frame having taken ``lag_s`` from arrival to send."""
        p = self.p
        dt = frame_t_s - self._t
        if not math.isfinite(dt) or dt <= 0.0:  # first frame, or a repeated/out-of-order one: no new evidence
            self._t = max(self._t, frame_t_s)
            return self.weight
        self._t = frame_t_s
        self._gaps.append(dt)
        period = sorted(self._gaps)[len(self._gaps) // 2]
        gap = dt / period if period > 0.0 else 1.0
        delay_var = 0.0
        if arrival_s is not None and math.isfinite(arrival_s):
            delay = arrival_s - frame_t_s
            delay_var = delay - self._base.push(frame_t_s, delay)
        delay_var = -self._peak.push(frame_t_s, -delay_var)  # the peak over the last peak_window_s
        target = min(
            ramp_health(delay_var, p.delay_var_ok_s, p.delay_var_bad_s),
            ramp_health(gap, p.gap_ok_periods, p.gap_bad_periods),
            ramp_health(lag_s, p.lag_ok_s, p.lag_bad_s),
        )
        step = min(dt, p.max_step_s)
        if target < self.weight:
            self.weight = max(target, self.weight - step / p.fade_down_s)
        else:
            self.weight = min(target, self.weight + step / p.fade_up_s)
        self.health = Health(delay_var, gap, lag_s, target, self.weight)
        return self.weight
