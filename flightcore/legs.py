"""Mission legs and the trajectory they make: ``Waypoint`` moves and ``HelixLeg`` circles.

``from_waypoints`` builds a ``Trajectory`` from ``Waypoint`` moves (rest-to-rest minimum jerk, then a hold) and
``HelixLeg`` circles (smooth angular-rate ramp up, constant rate, ramp down; height min-jerk over the leg).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from flightcore.helix import Helix
from flightcore.trajectory import (
    DEFAULT_HELIX_RAMP_S,
    FULL_TURN_RAD,
    MIN_MOVE_M,
    Hold,
    MinJerkLine,
    Segment,
    Trajectory,
    Vec3,
    check_finite,
    min_jerk_duration_s,
    vec3,
)


@dataclass(frozen=True)
class Waypoint:
    """Move to ``pos_m`` (world, m) rest to rest with minimum jerk at peak speed ``speed_m_s``, then hold."""

    pos_m: Vec3
    hold_s: float = 0.0
    speed_m_s: float = 1.0
    stage: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "pos_m", vec3(self.pos_m, "Waypoint.pos_m"))
        check_finite("Waypoint", self.hold_s, self.speed_m_s)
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
        check_finite("HelixLeg", cx, cy, self.radius_m, self.turns, self.end_alt_m, self.speed_m_s,
                      self.ramp_s)
        if self.radius_m <= 0.0 or self.turns <= 0.0 or self.speed_m_s <= 0.0 or self.ramp_s <= 0.0:
            raise ValueError("HelixLeg: radius_m, turns, speed_m_s and ramp_s must be > 0")
        if self.approach_speed_m_s is not None and not self.approach_speed_m_s > 0.0:
            raise ValueError("HelixLeg: approach_speed_m_s must be > 0")


def from_waypoints(start_m: Sequence[float], waypoints: Iterable[Waypoint | HelixLeg],
                   yaw_rad: float = 0.0) -> Trajectory:
    """A trajectory from t = 0 s starting at rest at ``start_m`` (world, m) through the given legs.

    A ``Waypoint`` is a min-jerk move of duration 1.875 distance / speed (skipped if shorter than
    ``MIN_MOVE_M``) followed by a ``Hold`` of ``hold_s``; a ``HelixLeg`` is an optional approach move and a
    ``Helix``. With no motion at all the trajectory is a zero-length hold at the start.
    """
    pos = vec3(start_m, "from_waypoints.start_m")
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
