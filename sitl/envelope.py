"""One flight envelope for every GUIDED target kind: fence, speed, acceleration and tilt (pure, world frame z up).

As ArduPilot's AC_Avoid limits a commanded velocity so that the vehicle can still stop before the fence (less
FENCE_MARGIN), and its position controller moves the tracked target towards a far destination with bounded speed
and acceleration, this module turns what GUIDED was told into what the autopilot may track:

- ``admissible``: a target (position, velocity, acceleration at one instant) whose stopping path stays inside
  the fence and whose speed and acceleration are within the limits. Such a target, if it also continues the
  target held now (``continuous``), is handed to the autopilot unchanged: nominal streams pass bit for bit.
- ``follow``: otherwise a follower state moves towards the command (a position, a velocity, or an acceleration
  to integrate) with its speed clamped by ``limit_velocity`` (stopping distance v^2 / 2a to each fence edge) and
  its acceleration bounded, one step of ``dt_s`` at a time, until the command is admissible and reached again;
  it closes on a position horizontally at most at the navigation speed (ArduCopter's WPNAV_SPEED).

Fence (ArduPilot's FENCE_TYPE bits): ALT_MAX ceiling, CIRCLE radius about home, POLYGON (here this SITL's box
north/east of home), ALT_MIN floor. The ground (z = 0 at home: the physics has no ground model) is always a
floor. World frame: x north, y west, z up, from home.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flightcore.records import ZERO3, Vec3

FENCE_ALT_MAX = 1
FENCE_CIRCLE = 2
FENCE_POLYGON = 4
FENCE_ALT_MIN = 8
FENCE_TYPE_ALL = FENCE_ALT_MAX | FENCE_CIRCLE | FENCE_POLYGON | FENCE_ALT_MIN
GROUND_Z_M = 0.0
"""Home's ground: no target may take the vehicle below it (the land detector lands a target at it)."""
STOP_DECEL_RATIO = 2.0 / math.pi
"""The stopping distance assumes this share of the acceleration limit: the SITL's own stops (GUID_TIMEOUT, mode
changes) are half-cosine ramps whose mean deceleration is 2/pi of their peak, so they stop inside the fence too."""
POS_GAIN_1_S = 1.0
"""Linear gain of the follower's position error near the command (ArduPilot's PSC_POSXY_P default)."""
JUMP_TOL_M = 0.5
"""A new target within this of the held target's position now continues it (a companion's move by centimetres)."""
VEL_STEP_TOL_M_S = 1.0
"""... and within this of its velocity (a step of about 2 m/s can flip the paper's autopilot)."""
REACHED_POS_M = 0.01
"""The follower hands the command back once within this of its position (a looser hand-back, 0.1 m and 0.2 m/s,
let alternating 49 m jumps at 5 Hz start the follower from rest each time and tumble the paper's autopilot) ..."""
REACHED_VEL_M_S = 0.01
"""... and of its velocity."""
EXACT_TOL = 1e-9
"""Relative slack of the admissibility comparisons (floating-point rounding)."""


class Kind:
    """What a command asks for (as ``sitl.mav.guided.TargetKind`` less NONE)."""

    POS = 1
    POS_VEL = 2
    VEL = 3
    ACC = 4


@dataclass(frozen=True, slots=True)
class Envelope:
    """Fence and limits. ``fence_type`` 0: no fence (the ground stays a floor)."""

    fence_type: int
    radius_m: float
    north_min_m: float
    north_max_m: float
    east_min_m: float
    east_max_m: float
    alt_min_m: float
    alt_max_m: float
    margin_m: float
    speed_max_m_s: float
    """Largest horizontal speed and largest vertical speed."""
    accel_xy_m_s2: float
    """Horizontal acceleration of the follower (and the braking of the stopping distance)."""
    accel_z_m_s2: float
    tilt_accel_m_s2: float
    """Largest horizontal acceleration a target may carry: g tan(tilt limit)."""
    nav_xy_m_s: float = math.inf
    """Largest horizontal speed at which the follower closes on a position command (WPNAV_SPEED; a command's own
    velocity is added on top). Vertically it closes at up to ``speed_max_m_s``: a companion's hold after a stall
    (a target at its last known height) must be reached within its 2 m / 1 s tolerance, which WPNAV_SPEED_DN's
    1.5 m/s could not do from a take-off to 3 m."""

    def floor_m(self) -> float:
        if self.fence_type & FENCE_ALT_MIN:
            return max(GROUND_Z_M, self.alt_min_m + self.margin_m)
        return GROUND_Z_M

    def ceiling_m(self) -> float:
        return self.alt_max_m - self.margin_m if self.fence_type & FENCE_ALT_MAX else math.inf


@dataclass(frozen=True, slots=True)
class Track:
    """The follower: the target the autopilot tracks while the envelope limits, at one instant."""

    pos_m: Vec3
    vel_m_s: Vec3
    acc_m_s2: Vec3 = ZERO3


def _hyp(x: float, y: float) -> float:
    return math.sqrt(x * x + y * y)


def _stop_speed(distance_m: float, accel_m_s2: float) -> float:
    """Largest speed towards an edge ``distance_m`` away that can still stop before it."""
    return math.sqrt(2.0 * accel_m_s2 * distance_m) if distance_m > 0.0 else 0.0


def clamp_position(env: Envelope, pos: Vec3) -> Vec3:
    """``pos`` moved to the nearest point inside the fence less its margin, and above the floor."""
    x, y, z = pos
    m = env.margin_m
    if env.fence_type & FENCE_POLYGON:
        x = min(max(x, env.north_min_m + m), max(env.north_max_m - m, env.north_min_m + m))
        y = min(max(y, -env.east_max_m + m), max(-env.east_min_m - m, -env.east_max_m + m))
    if env.fence_type & FENCE_CIRCLE:
        r, r_max = _hyp(x, y), max(0.0, env.radius_m - m)
        if r > r_max:
            x, y = x * r_max / r, y * r_max / r
    z = max(min(z, env.ceiling_m()), env.floor_m())
    return x, y, z


def limit_velocity(env: Envelope, pos: Vec3, vel: Vec3) -> Vec3:
    """``vel`` with its component towards each fence edge (and the floor) cut to what can stop before it."""
    a_xy, a_z = env.accel_xy_m_s2 * STOP_DECEL_RATIO, env.accel_z_m_s2 * STOP_DECEL_RATIO
    x, y, z = pos
    vx, vy, vz = vel
    m = env.margin_m
    if env.fence_type & FENCE_POLYGON:
        vx = min(vx, _stop_speed(env.north_max_m - m - x, a_xy))
        vx = max(vx, -_stop_speed(x - env.north_min_m - m, a_xy))
        vy = min(vy, _stop_speed(-env.east_min_m - m - y, a_xy))  # west (+y) is towards east_min
        vy = max(vy, -_stop_speed(y + env.east_max_m - m, a_xy))
    if env.fence_type & FENCE_CIRCLE:
        r = _hyp(x, y)
        if r > 0.0:
            nx, ny = x / r, y / r
            out = vx * nx + vy * ny
            allowed = _stop_speed(env.radius_m - m - r, a_xy)
            if out > allowed:
                vx, vy = vx - (out - allowed) * nx, vy - (out - allowed) * ny
    vz = min(vz, _stop_speed(env.ceiling_m() - z, a_z))
    vz = max(vz, -_stop_speed(z - env.floor_m(), a_z))
    return vx, vy, vz


def _limit_speed(env: Envelope, vel: Vec3) -> Vec3:
    vx, vy, vz = vel
    s, vmax = _hyp(vx, vy), env.speed_max_m_s
    if s > vmax:
        vx, vy = vx * vmax / s, vy * vmax / s
    return vx, vy, min(max(vz, -vmax), vmax)


def _close(a: Vec3, b: Vec3, tol: float) -> bool:
    return (a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2 <= tol * tol


def _same(a: Vec3, b: Vec3) -> bool:
    return all(abs(p - q) <= EXACT_TOL * (1.0 + abs(p)) for p, q in zip(a, b, strict=True))


def admissible(env: Envelope, pos: Vec3, vel: Vec3, acc: Vec3) -> bool:
    """Inside the fence less its margin, able to stop before it, within the speed and tilt limits."""
    if _hyp(acc[0], acc[1]) > env.tilt_accel_m_s2 * (1.0 + EXACT_TOL):
        return False
    if not _same(_limit_speed(env, vel), vel):
        return False
    return _same(clamp_position(env, pos), pos) and _same(limit_velocity(env, pos, vel), vel)


def continuous(held_pos: Vec3, held_vel: Vec3, pos: Vec3, vel: Vec3) -> bool:
    """A new target that continues the held one (position and velocity within ``JUMP_TOL_M`` / ``VEL_STEP_TOL``)."""
    return _close(held_pos, pos, JUMP_TOL_M) and _close(held_vel, vel, VEL_STEP_TOL_M_S)


def _toward(error: float, gain: float, accel: float) -> float:
    """ArduPilot's square-root controller: linear near zero, the braking curve sqrt(2 a |e|) further out."""
    if accel <= 0.0:
        return gain * error
    lin = accel / (gain * gain)
    mag = abs(error)
    v = gain * mag if mag <= lin else math.sqrt(2.0 * accel * (mag - lin / 2.0))
    return math.copysign(v, error)


def desired_velocity(env: Envelope, track: Track, kind: int, pos: Vec3, vel: Vec3, acc: Vec3, dt_s: float) -> Vec3:
    """The velocity the follower heads for, before the envelope: position kinds close the gap to the clamped
    command (plus its velocity), a velocity command is that velocity, an acceleration command integrates."""
    p, v = track.pos_m, track.vel_m_s
    if kind == Kind.ACC:
        return v[0] + acc[0] * dt_s, v[1] + acc[1] * dt_s, v[2] + acc[2] * dt_s
    if kind == Kind.VEL:
        return vel
    goal = clamp_position(env, pos)
    ex, ey, ez = goal[0] - p[0], goal[1] - p[1], goal[2] - p[2]
    a_xy, a_z = env.accel_xy_m_s2 * STOP_DECEL_RATIO, env.accel_z_m_s2 * STOP_DECEL_RATIO
    exy = _hyp(ex, ey)
    sxy = min(_toward(exy, POS_GAIN_1_S, a_xy), env.nav_xy_m_s) / exy if exy > 0.0 else 0.0
    return vel[0] + ex * sxy, vel[1] + ey * sxy, vel[2] + _toward(ez, POS_GAIN_1_S, a_z)


def follow(env: Envelope, track: Track, kind: int, pos: Vec3, vel: Vec3, acc: Vec3, dt_s: float) -> Track:
    """One step of the follower towards a command (its position, velocity, acceleration now)."""
    want = desired_velocity(env, track, kind, pos, vel, acc, dt_s)
    p, v = track.pos_m, track.vel_m_s
    want = limit_velocity(env, p, _limit_speed(env, want))
    dvx, dvy, dvz = want[0] - v[0], want[1] - v[1], want[2] - v[2]
    dxy, dxy_max = _hyp(dvx, dvy), env.accel_xy_m_s2 * dt_s
    if dxy > dxy_max:
        dvx, dvy = dvx * dxy_max / dxy, dvy * dxy_max / dxy
    dz_max = env.accel_z_m_s2 * dt_s
    dvz = min(max(dvz, -dz_max), dz_max)
    nv = (v[0] + dvx, v[1] + dvy, v[2] + dvz)
    npos = (p[0] + (v[0] + nv[0]) * dt_s / 2, p[1] + (v[1] + nv[1]) * dt_s / 2, p[2] + (v[2] + nv[2]) * dt_s / 2)
    return Track(npos, nv, (dvx / dt_s, dvy / dt_s, dvz / dt_s))


def reached(env: Envelope, track: Track, kind: int, pos: Vec3, vel: Vec3, acc: Vec3) -> bool:
    """The follower may hand the command back: it is admissible where it would start and the follower is on it
    (velocity commands start at the follower's position, acceleration ones also at its velocity)."""
    if kind == Kind.ACC:
        return admissible(env, track.pos_m, track.vel_m_s, acc)
    if not _close(track.vel_m_s, vel, REACHED_VEL_M_S):
        return False
    if kind == Kind.VEL:
        return admissible(env, track.pos_m, vel, acc)
    return _close(track.pos_m, pos, REACHED_POS_M) and admissible(env, pos, vel, acc)
