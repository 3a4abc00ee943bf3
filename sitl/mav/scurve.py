"""Straight legs flown as jerk-limited S-curves, rest to rest, as ArduCopter's WPNav flies a leg to a waypoint.

``SCurve``: the time-optimal one-axis profile from rest to rest over a distance with speed, acceleration and jerk
limits: seven phases (jerk +J, 0, -J; cruise; -J, 0, +J), the cruise and the constant-acceleration phases
dropped and the peak speed lowered when the distance is too short for them. ``LineLeg``: an ``SCurve`` along the
straight line between two world points, its limits the tightest of the horizontal and vertical ones projected
on the line (WPNAV_SPEED, WPNAV_SPEED_UP / _DN, WPNAV_ACCEL / _Z, WPNAV_JERK). Pure functions of time.

Unlike WPNav this SITL does not blend corners: every leg ends at rest on its waypoint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from flightcore.records import Vec3
from sitl.mav.nav import NavSpeeds

BISECT_STEPS = 60
"""Bisection steps of the peak speed of a short leg (relative precision 1e-18)."""
MIN_LEG_M = 1e-6
"""Shorter legs take no time."""

Phase = tuple[float, float, float, float, float]
"""(start time, jerk, acceleration, velocity, position at the start) of one phase."""


def _accel_distance_m(v: float, a: float, j: float) -> tuple[float, float, float]:
    """(distance, jerk time, constant-acceleration time) to reach speed ``v`` from rest with limits a, j."""
    if v * j >= a * a:
        tj = a / j
        ta = v / a - tj
        return 0.5 * v * (2.0 * tj + ta), tj, ta
    tj = math.sqrt(v / j)
    return v * tj, tj, 0.0


@dataclass(frozen=True, slots=True)
class SCurve:
    """Rest to rest over ``distance_m`` with at most ``speed``, ``accel`` and ``jerk`` (all > 0)."""

    distance_m: float
    speed_m_s: float
    accel_m_s2: float
    jerk_m_s3: float
    phases: tuple[Phase, ...] = field(init=False, repr=False)
    duration_s: float = field(init=False)

    def __post_init__(self) -> None:
        d, a, j = self.distance_m, self.accel_m_s2, self.jerk_m_s3
        v = self.speed_m_s
        if d <= MIN_LEG_M:
            object.__setattr__(self, "phases", ())
            object.__setattr__(self, "duration_s", 0.0)
            return
        if 2.0 * _accel_distance_m(v, a, j)[0] > d:  # too short to reach the speed: lower the peak speed
            lo, hi = 0.0, v
            for _ in range(BISECT_STEPS):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if 2.0 * _accel_distance_m(mid, a, j)[0] <= d else (lo, mid)
            v = lo
        d_acc, tj, ta = _accel_distance_m(v, a, j)
        tc = (d - 2.0 * d_acc) / v if v > 0.0 else 0.0
        plan = ((j, tj), (0.0, ta), (-j, tj), (0.0, max(0.0, tc)), (-j, tj), (0.0, ta), (j, tj))
        phases: list[Phase] = []
        t = acc = vel = pos = 0.0
        for jerk, dur in plan:
            phases.append((t, jerk, acc, vel, pos))
            pos += vel * dur + acc * dur * dur / 2.0 + jerk * dur**3 / 6.0
            vel += acc * dur + jerk * dur * dur / 2.0
            acc += jerk * dur
            t += dur
        object.__setattr__(self, "phases", tuple(phases))
        object.__setattr__(self, "duration_s", t)

    def state(self, t_s: float) -> tuple[float, float, float]:
        """(distance along, speed, acceleration) at ``t_s`` after the start (clamped to the ends)."""
        if not self.phases or t_s >= self.duration_s:
            return self.distance_m, 0.0, 0.0
        if t_s <= 0.0:
            return 0.0, 0.0, 0.0
        t0, jerk, acc, vel, pos = next(p for p in reversed(self.phases) if p[0] <= t_s)
        tau = t_s - t0
        return (pos + vel * tau + acc * tau * tau / 2.0 + jerk * tau**3 / 6.0,
                vel + acc * tau + jerk * tau * tau / 2.0, acc + jerk * tau)  # fmt: skip


def _on_line(limit_xy: float, limit_z: float, uxy: float, uz: float) -> float:
    """The largest value along a unit direction whose horizontal and vertical parts keep to their limits."""
    out = math.inf
    if uxy > 0.0:
        out = limit_xy / uxy
    if uz > 0.0:
        out = min(out, limit_z / uz)
    return out


@dataclass(frozen=True, slots=True)
class LineLeg:
    """From ``start_m`` at vehicle time ``t0_s`` to ``end_m`` (world)."""

    t0_s: float
    start_m: Vec3
    end_m: Vec3
    curve: SCurve

    @staticmethod
    def plan(t0_s: float, start_m: Vec3, end_m: Vec3, speeds: NavSpeeds, accel_xy_m_s2: float, accel_z_m_s2: float,
             jerk_m_s3: float) -> LineLeg:  # fmt: skip
        d = math.dist(start_m, end_m)
        if d <= MIN_LEG_M:
            return LineLeg(t0_s, start_m, end_m, SCurve(0.0, 1.0, 1.0, 1.0))
        uxy = math.hypot(end_m[0] - start_m[0], end_m[1] - start_m[1]) / d
        uz = abs(end_m[2] - start_m[2]) / d
        v_z = speeds.up_m_s if end_m[2] > start_m[2] else speeds.down_m_s
        curve = SCurve(d, _on_line(speeds.xy_m_s, v_z, uxy, uz), _on_line(accel_xy_m_s2, accel_z_m_s2, uxy, uz),
                       _on_line(jerk_m_s3, jerk_m_s3, uxy, uz))  # fmt: skip
        return LineLeg(t0_s, start_m, end_m, curve)

    def done(self, t_s: float) -> bool:
        return t_s - self.t0_s >= self.curve.duration_s

    def state(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        """Position, velocity and acceleration at vehicle time ``t_s``."""
        s, v, a = self.curve.state(t_s - self.t0_s)
        d = self.curve.distance_m
        p0, p1 = self.start_m, self.end_m
        if d <= MIN_LEG_M:
            return p1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        u = ((p1[0] - p0[0]) / d, (p1[1] - p0[1]) / d, (p1[2] - p0[2]) / d)
        return ((p0[0] + u[0] * s, p0[1] + u[1] * s, p0[2] + u[2] * s), (u[0] * v, u[1] * v, u[2] * v),
                (u[0] * a, u[1] * a, u[2] * a))  # fmt: skip
