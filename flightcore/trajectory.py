"""Time-parameterised position references (world frame x north, y west, z up; SI units).

A ``Trajectory`` is an ordered, contiguous list of segments (``MinJerkLine``, ``Hold``, ``Helix``), each
with a start time, a duration and a stage label. ``Trajectory.sample(t_s)`` returns the reference
position, velocity and acceleration (exact analytic derivatives) with a constant yaw. Everything here is
a pure function of its inputs: segments and trajectories are immutable values.

``flightcore.legs.from_waypoints`` builds one from mission legs (``Waypoint`` moves, ``HelixLeg`` circles).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

Vec3 = tuple[float, float, float]
State = tuple[Vec3, Vec3, Vec3]
"""(position m, velocity m/s, acceleration m/s^2), world frame."""

MIN_JERK_PEAK_OVER_MEAN = 15.0 / 8.0
"""Peak over mean speed of s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5: max ds/dtau = 15/8 at tau = 1/2."""
HALF_RAMP_AREA = 0.5
"""Integral over [0, 1] of the min-jerk rate ramp s(u): a ramp of length T_r covers omega T_r / 2."""
DEFAULT_HELIX_RAMP_S = 5.0
"""Default time (s) of the helix angular-rate ramps (up and down), shortened for short helices."""
MIN_MOVE_M = 1e-6
"""Moves shorter than this (m) are not flown: the reference just holds."""
JOIN_TOL = 1e-6
"""Largest allowed jump of position (m), velocity (m/s) or acceleration (m/s^2) at a segment join."""
TIME_TOL_S = 1e-9
"""Largest allowed gap or overlap (s) between consecutive segments."""
FULL_TURN_RAD = 2.0 * math.pi
ZERO3: Vec3 = (0.0, 0.0, 0.0)


class RefSample(NamedTuple):
    """The reference at one instant: world position (m), velocity (m/s), acceleration (m/s^2), yaw, stage."""

    pos: Vec3
    vel: Vec3
    acc: Vec3
    yaw_rad: float
    yaw_rate_rad_s: float
    stage: int
    """Index into ``Trajectory.stage_names``."""


_new_sample = tuple.__new__  # RefSample(...) through its Python-level __new__ costs ~0.3 us more per call


def min_jerk(tau: float) -> tuple[float, float, float]:
    """s, ds/dtau, d2s/dtau2 of the rest-to-rest profile s = 10 tau^3 - 15 tau^4 + 6 tau^5, tau in [0, 1]."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    one_m = 1.0 - tau
    return (t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau)),
            30.0 * t2 * one_m * one_m,
            60.0 * tau * one_m * (1.0 - 2.0 * tau))


def check_finite(where: str, *values: float) -> None:
    for v in values:
        if not math.isfinite(v):
            raise ValueError(f"{where}: non-finite value {v!r}")


def vec3(v: Iterable[float], where: str) -> Vec3:
    x, y, z = (float(c) for c in v)
    check_finite(where, x, y, z)
    return x, y, z


class Segment(Protocol):
    """A piece of reference on [t0_s, t0_s + duration_s]; ``state`` clamps t_s to that interval."""

    @property
    def t0_s(self) -> float: ...

    @property
    def duration_s(self) -> float: ...

    @property
    def stage(self) -> str: ...

    def state(self, t_s: float) -> State: ...


@dataclass(frozen=True, slots=True)
class MinJerkLine:
    """Rest-to-rest minimum-jerk straight move from ``a_m`` to ``b_m`` (world, m), duration > 0 s."""

    t0_s: float
    duration_s: float
    a_m: Vec3
    b_m: Vec3
    stage: str = ""
    _inv_t: float = field(init=False, repr=False, compare=False)
    _d: Vec3 = field(init=False, repr=False, compare=False)
    _start: State = field(init=False, repr=False, compare=False)
    _end: State = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        a, b = vec3(self.a_m, "MinJerkLine.a_m"), vec3(self.b_m, "MinJerkLine.b_m")
        check_finite("MinJerkLine", self.t0_s, self.duration_s)
        if self.duration_s <= 0.0:
            raise ValueError(f"MinJerkLine: duration must be > 0 s, got {self.duration_s}")
        s = object.__setattr__
        s(self, "a_m", a)
        s(self, "b_m", b)
        s(self, "_inv_t", 1.0 / self.duration_s)
        s(self, "_d", (b[0] - a[0], b[1] - a[1], b[2] - a[2]))
        s(self, "_start", (a, ZERO3, ZERO3))
        s(self, "_end", (b, ZERO3, ZERO3))

    @property
    def start_pos_m(self) -> Vec3:
        return self.a_m

    @property
    def end_pos_m(self) -> Vec3:
        return self.b_m

    @property
    def peak_speed_m_s(self) -> float:
        """Largest speed (m/s), reached half-way: 15/8 of the mean speed."""
        return MIN_JERK_PEAK_OVER_MEAN * math.dist(self.a_m, self.b_m) * self._inv_t

    def state(self, t_s: float) -> State:
        inv_t = self._inv_t
        tau = (t_s - self.t0_s) * inv_t
        if tau <= 0.0:
            return self._start
        if tau >= 1.0:
            return self._end
        t2 = tau * tau
        one_m = 1.0 - tau
        s = t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
        ds = 30.0 * t2 * one_m * one_m * inv_t
        dds = 60.0 * tau * one_m * (1.0 - 2.0 * tau) * inv_t * inv_t
        a = self.a_m
        dx, dy, dz = self._d
        return ((a[0] + dx * s, a[1] + dy * s, a[2] + dz * s),
                (dx * ds, dy * ds, dz * ds),
                (dx * dds, dy * dds, dz * dds))


@dataclass(frozen=True, slots=True)
class Hold:
    """Stay at ``pos_m`` (world, m) for ``duration_s`` >= 0 s."""

    t0_s: float
    duration_s: float
    pos_m: Vec3
    stage: str = ""
    _state: State = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        p = vec3(self.pos_m, "Hold.pos_m")
        check_finite("Hold", self.t0_s, self.duration_s)
        if self.duration_s < 0.0:
            raise ValueError(f"Hold: duration must be >= 0 s, got {self.duration_s}")
        object.__setattr__(self, "pos_m", p)
        object.__setattr__(self, "_state", (p, ZERO3, ZERO3))

    @property
    def start_pos_m(self) -> Vec3:
        return self.pos_m

    @property
    def end_pos_m(self) -> Vec3:
        return self.pos_m

    def state(self, t_s: float) -> State:
        return self._state


class Trajectory:
    """An ordered, contiguous sequence of segments with a constant yaw reference.

    Before the first segment the reference is the first segment's start; after the last it holds the end.
    Stages are the runs of consecutive segments that share a stage label.
    """

    __slots__ = ("_segments", "_starts", "_seg_stage", "_stage_names", "_intervals", "_yaw", "_t_end",
                 "_before", "_after")

    def __init__(self, segments: Sequence[Segment], yaw_rad: float = 0.0) -> None:
        segs = tuple(segments)
        if not segs:
            raise ValueError("Trajectory: needs at least one segment")
        check_finite("Trajectory.yaw_rad", yaw_rad)
        for prev, nxt in zip(segs, segs[1:], strict=False):
            prev_end = prev.t0_s + prev.duration_s
            if abs(nxt.t0_s - prev_end) > TIME_TOL_S * max(1.0, abs(prev_end)):
                raise ValueError(f"Trajectory: segment starting at {nxt.t0_s} s does not follow the one "
                                 f"ending at {prev_end} s")
            for a, b in zip(prev.state(prev_end), nxt.state(nxt.t0_s), strict=True):
                if math.dist(a, b) > JOIN_TOL:
                    raise ValueError(f"Trajectory: discontinuity at t = {nxt.t0_s} s: {a} -> {b}")
        names: list[str] = []
        seg_stage: list[int] = []
        intervals: list[tuple[str, float, float]] = []
        for seg in segs:
            end = seg.t0_s + seg.duration_s
            if not names or seg.stage != names[-1]:
                names.append(seg.stage)
                intervals.append((seg.stage, seg.t0_s, end))
            else:
                intervals[-1] = (seg.stage, intervals[-1][1], end)
            seg_stage.append(len(names) - 1)
        self._segments = segs
        self._starts = [seg.t0_s for seg in segs]
        self._seg_stage = seg_stage
        self._stage_names = names
        self._intervals = intervals
        self._yaw = float(yaw_rad)
        last = segs[-1]
        self._t_end = last.t0_s + last.duration_s
        p0, _, _ = segs[0].state(segs[0].t0_s)
        p1, _, _ = last.state(self._t_end)
        self._before = RefSample(p0, ZERO3, ZERO3, self._yaw, 0.0, 0)
        self._after = RefSample(p1, ZERO3, ZERO3, self._yaw, 0.0, len(names) - 1)

    def sample(self, t_s: float) -> RefSample:
        """The reference at time t_s (s)."""
        if t_s < self._t_end:
            i = bisect_right(self._starts, t_s) - 1
            if i < 0:
                return self._before
            p, v, a = self._segments[i].state(t_s)
            return _new_sample(RefSample, (p, v, a, self._yaw, 0.0, self._seg_stage[i]))
        if t_s != t_s:
            raise ValueError("Trajectory.sample: t_s is NaN")
        return self._after

    @property
    def segments(self) -> tuple[Segment, ...]:
        return self._segments

    @property
    def yaw_rad(self) -> float:
        return self._yaw

    @property
    def t_start_s(self) -> float:
        return self._starts[0]

    @property
    def t_end_s(self) -> float:
        return self._t_end

    @property
    def duration_s(self) -> float:
        """Time (s) from the start of the first segment to the end of the last."""
        return self._t_end - self._starts[0]

    @property
    def start_pos_m(self) -> Vec3:
        return self._before.pos

    @property
    def end_pos_m(self) -> Vec3:
        return self._after.pos

    @property
    def stage_names(self) -> list[str]:
        """Stage label per stage index (a label recurs if its runs are not consecutive)."""
        return list(self._stage_names)

    def stage_at(self, t_s: float) -> int:
        """Stage index at time t_s (s): 0 before the start, the last one after the end."""
        if t_s != t_s:
            raise ValueError("Trajectory.stage_at: t_s is NaN")
        if t_s >= self._t_end:
            return len(self._stage_names) - 1
        i = bisect_right(self._starts, t_s) - 1
        return self._seg_stage[i] if i >= 0 else 0

    def stage_intervals(self) -> list[tuple[str, float, float]]:
        """(name, t_start_s, t_end_s) per stage, in order."""
        return list(self._intervals)

    def stage_start_s(self, name: str) -> float | None:
        """Start time (s) of the first stage called ``name``, None if there is none."""
        return next((t0 for n, t0, _ in self._intervals if n == name), None)


def min_jerk_duration_s(distance_m: float, peak_speed_m_s: float) -> float:
    """Duration (s) of a rest-to-rest min-jerk move over distance_m whose peak speed is peak_speed_m_s."""
    return MIN_JERK_PEAK_OVER_MEAN * distance_m / peak_speed_m_s
