"""The helix segment: a circle with a smoothly varying height and min-jerk angular-rate ramps (world frame)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from flightcore.trajectory import HALF_RAMP_AREA, TIME_TOL_S, ZERO3, State, Vec3, check_finite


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
        check_finite("Helix", self.t0_s, self.duration_s, cx, cy, self.radius_m, self.start_angle_rad,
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
