"""Time-parameterised position references (world frame x north, y west, z up; SI units).

A ``Trajectory`` is an ordered, contiguous list of segments (``MinJerkLine``, ``Hold``, ``Helix``), each
with a start time, a duration and a stage label. ``Trajectory.sample(t_s)`` returns the reference
position, velocity and acceleration (exact analytic derivatives) with a constant yaw. Everything here is
a pure function of its inputs: segments and trajectories are immutable values.

``from_waypoints`` builds a trajectory from ``Waypoint`` moves (rest-to-rest minimum jerk, then a hold)
and ``HelixLeg`` circles (smooth angular-rate ramp up, constant rate, ramp down; height min-jerk over
the leg).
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


def _check_finite(where: str, *values: float) -> None:
    for v in values:
        if not math.isfinite(v):
            raise ValueError(f"{where}: non-finite value {v!r}")


def _vec3(v: Iterable[float], where: str) -> Vec3:
    x, y, z = (float(c) for c in v)
    _check_finite(where, x, y, z)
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
        a, b = _vec3(self.a_m, "MinJerkLine.a_m"), _vec3(self.b_m, "MinJerkLine.b_m")
        _check_finite("MinJerkLine", self.t0_s, self.duration_s)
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
        p = _vec3(self.pos_m, "Hold.pos_m")
        _check_finite("Hold", self.t0_s, self.duration_s)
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


@dataclass(frozen=True, slots=True)
class Helix:
    """Circle of ``radius_m`` about ``centre_m`` (world x, y) with a smoothly varying height.

    The angle (from world +x towards +y, i.e. counter-clockwise seen from above) goes from
    ``start_angle_rad`` through ``sweep_rad`` (signed) with a rate that ramps up over ``ramp_s`` as the
    min-jerk polynomial, stays constant, and ramps down over ``ramp_s``; the height follows a min-jerk
    profile from ``z0_m`` to ``z1_m`` over the whole ``duration_s``. Starts and ends at rest.
    """

    t0_s: float
    duration_s: float
    centre_m: tuple[float, float]
    radius_m: float
    start_angle_rad: float
    sweep_rad: float
    z0_m: float
    z1_m: float
    ramp_s: float
    stage: str = ""
    _inv_t: float = field(init=False, repr=False, compare=False)
    _inv_ramp: float = field(init=False, repr=False, compare=False)
    _rate: float = field(init=False, repr=False, compare=False)
    """Peak rate of the normalised angle sigma in [0, 1] (1/s)."""
    _start: State = field(init=False, repr=False, compare=False)
    _end: State = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        cx, cy = (float(c) for c in self.centre_m)
        _check_finite("Helix", self.t0_s, self.duration_s, cx, cy, self.radius_m, self.start_angle_rad,
                      self.sweep_rad, self.z0_m, self.z1_m, self.ramp_s)
        if self.duration_s <= 0.0 or self.radius_m <= 0.0:
            raise ValueError("Helix: duration and radius must be > 0")
        if not 0.0 < self.ramp_s <= 0.5 * self.duration_s + TIME_TOL_S:
            raise ValueError(f"Helix: ramp_s must be in (0, duration/2], got {self.ramp_s}")
        s = object.__setattr__
        s(self, "centre_m", (cx, cy))
        s(self, "_inv_t", 1.0 / self.duration_s)
        s(self, "_inv_ramp", 1.0 / self.ramp_s)
        s(self, "_rate", 1.0 / (self.duration_s - self.ramp_s))
        s(self, "_start", (self._point(self.start_angle_rad, self.z0_m), ZERO3, ZERO3))
        s(self, "_end", (self._point(self.start_angle_rad + self.sweep_rad, self.z1_m), ZERO3, ZERO3))

    def _point(self, angle_rad: float, z_m: float) -> Vec3:
        cx, cy = self.centre_m
        return cx + self.radius_m * math.cos(angle_rad), cy + self.radius_m * math.sin(angle_rad), z_m

    @property
    def start_pos_m(self) -> Vec3:
        return self._start[0]

    @property
    def end_pos_m(self) -> Vec3:
        return self._end[0]

    @property
    def peak_tangential_speed_m_s(self) -> float:
        """Horizontal speed along the circle during the constant-rate part (m/s)."""
        return self.radius_m * abs(self.sweep_rad) * self._rate

    def state(self, t_s: float) -> State:
        t = t_s - self.t0_s
        T = self.duration_s
        if t <= 0.0:
            return self._start
        if t >= T:
            return self._end
        # Normalised angle sigma(t) in [0, 1] and its derivatives: min-jerk rate ramps around a constant rate.
        rate, ramp, inv_ramp = self._rate, self.ramp_s, self._inv_ramp
        if t < ramp or t > T - ramp:
            up = t < ramp
            u = (t if up else T - t) * inv_ramp
            u2 = u * u
            one_m = 1.0 - u
            area = u2 * u2 * (2.5 + u * (-3.0 + u))  # integral of s over [0, u]
            ramp_v = u2 * u * (10.0 + u * (-15.0 + 6.0 * u))
            ramp_dv = 30.0 * u2 * one_m * one_m
            sig_d = rate * ramp_v
            if up:
                sig = rate * ramp * area
                sig_dd = rate * ramp_dv * inv_ramp
            else:
                sig = 1.0 - rate * ramp * area
                sig_dd = -rate * ramp_dv * inv_ramp
        else:
            sig = rate * (HALF_RAMP_AREA * ramp + t - ramp)
            sig_d = rate
            sig_dd = 0.0
        sweep = self.sweep_rad
        th = self.start_angle_rad + sweep * sig
        th_d = sweep * sig_d
        th_dd = sweep * sig_dd
        r = self.radius_m
        c = math.cos(th)
        sn = math.sin(th)
        cx, cy = self.centre_m
        # Height: min-jerk over the whole helix.
        inv_t = self._inv_t
        tau = t * inv_t
        t2 = tau * tau
        one_m = 1.0 - tau
        dz = self.z1_m - self.z0_m
        zs = t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
        zds = 30.0 * t2 * one_m * one_m * inv_t
        zdds = 60.0 * tau * one_m * (1.0 - 2.0 * tau) * inv_t * inv_t
        cen = r * th_d * th_d
        tan = r * th_dd
        return ((cx + r * c, cy + r * sn, self.z0_m + dz * zs),
                (-r * sn * th_d, r * c * th_d, dz * zds),
                (-cen * c - tan * sn, -cen * sn + tan * c, dz * zdds))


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
        _check_finite("Trajectory.yaw_rad", yaw_rad)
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


@dataclass(frozen=True)
class Waypoint:
    """Move to ``pos_m`` (world, m) rest to rest with minimum jerk at peak speed ``speed_m_s``, then hold."""

    pos_m: Vec3
    hold_s: float = 0.0
    speed_m_s: float = 1.0
    stage: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "pos_m", _vec3(self.pos_m, "Waypoint.pos_m"))
        _check_finite("Waypoint", self.hold_s, self.speed_m_s)
        if self.hold_s < 0.0 or self.speed_m_s <= 0.0:
            raise ValueError(f"Waypoint: need hold_s >= 0 and speed_m_s > 0, got {self.hold_s}, "
                             f"{self.speed_m_s}")


@dataclass(frozen=True)
class HelixLeg:
    """Circle ``turns`` times about ``centre_m`` (world x, y, m) at ``radius_m``, ending at ``end_alt_m``.

    ``speed_m_s`` is the peak horizontal speed along the circle (reached after the rate ramp). The circle
    starts at the point of the circle nearest to the current position; if the current position is not on the
    circle, a horizontal min-jerk move to it is flown first at ``approach_speed_m_s`` (default ``speed_m_s``).
    """

    centre_m: tuple[float, float]
    radius_m: float
    turns: float
    end_alt_m: float
    speed_m_s: float
    stage: str = "circle"
    clockwise: bool = True
    """Seen from above (ArduPilot's direction for a positive loiter radius)."""
    ramp_s: float = DEFAULT_HELIX_RAMP_S
    approach_speed_m_s: float | None = None

    def __post_init__(self) -> None:
        cx, cy = (float(c) for c in self.centre_m)
        object.__setattr__(self, "centre_m", (cx, cy))
        _check_finite("HelixLeg", cx, cy, self.radius_m, self.turns, self.end_alt_m, self.speed_m_s,
                      self.ramp_s)
        if self.radius_m <= 0.0 or self.turns <= 0.0 or self.speed_m_s <= 0.0 or self.ramp_s <= 0.0:
            raise ValueError("HelixLeg: radius_m, turns, speed_m_s and ramp_s must be > 0")
        if self.approach_speed_m_s is not None and not self.approach_speed_m_s > 0.0:
            raise ValueError("HelixLeg: approach_speed_m_s must be > 0")


def min_jerk_duration_s(distance_m: float, peak_speed_m_s: float) -> float:
    """Duration (s) of a rest-to-rest min-jerk move over distance_m whose peak speed is peak_speed_m_s."""
    return MIN_JERK_PEAK_OVER_MEAN * distance_m / peak_speed_m_s


def from_waypoints(start_m: Sequence[float], waypoints: Iterable[Waypoint | HelixLeg],
                   yaw_rad: float = 0.0) -> Trajectory:
    """A trajectory from t = 0 s starting at rest at ``start_m`` (world, m) through the given legs.

    A ``Waypoint`` is a min-jerk move of duration 1.875 distance / speed (skipped if shorter than
    ``MIN_MOVE_M``) followed by a ``Hold`` of ``hold_s``; a ``HelixLeg`` is an optional approach move and a
    ``Helix``. With no motion at all the trajectory is a zero-length hold at the start.
    """
    pos = _vec3(start_m, "from_waypoints.start_m")
    segs: list[Segment] = []
    t = 0.0
    first_stage: str | None = None

    def add(seg: Segment) -> None:
        nonlocal t
        segs.append(seg)
        t += seg.duration_s

    for leg in waypoints:
        first_stage = leg.stage if first_stage is None else first_stage
        if isinstance(leg, Waypoint):
            dist = math.dist(pos, leg.pos_m)
            if dist > MIN_MOVE_M:
                add(MinJerkLine(t, min_jerk_duration_s(dist, leg.speed_m_s), pos, leg.pos_m, leg.stage))
                pos = leg.pos_m
            if leg.hold_s > 0.0:
                add(Hold(t, leg.hold_s, pos, leg.stage))
        elif isinstance(leg, HelixLeg):
            cx, cy = leg.centre_m
            rx, ry = pos[0] - cx, pos[1] - cy
            r = math.hypot(rx, ry)
            ux, uy = (rx / r, ry / r) if r > MIN_MOVE_M else (1.0, 0.0)
            if abs(r - leg.radius_m) > MIN_MOVE_M:
                on_circle = (cx + leg.radius_m * ux, cy + leg.radius_m * uy, pos[2])
                speed = leg.approach_speed_m_s or leg.speed_m_s
                dist = math.dist(pos, on_circle)
                add(MinJerkLine(t, min_jerk_duration_s(dist, speed), pos, on_circle, leg.stage))
            sweep = (-1.0 if leg.clockwise else 1.0) * FULL_TURN_RAD * leg.turns
            cruise_s = leg.radius_m * abs(sweep) / leg.speed_m_s
            ramp = min(leg.ramp_s, cruise_s)
            helix = Helix(t, cruise_s + ramp, (cx, cy), leg.radius_m, math.atan2(uy, ux), sweep, pos[2],
                          leg.end_alt_m, ramp, leg.stage)
            add(helix)
            pos = helix.end_pos_m
        else:
            raise TypeError(f"from_waypoints: expected Waypoint or HelixLeg, got {type(leg).__name__}")
    if not segs:
        segs.append(Hold(0.0, 0.0, pos, first_stage or ""))
    return Trajectory(segs, yaw_rad)
