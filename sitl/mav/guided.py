"""GUIDED target validation: a SET_POSITION_TARGET_LOCAL_NED (NED, as sent) to a world ``Target``, or a refusal.

As ArduCopter's ``handle_message_set_position_target_local_ned``: frames LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED
and BODY_OFFSET_NED; any of the x/y/z (vx/vy/vz, afx/afy/afz) ignore bits ignores the whole vector; accepted
combinations are position, velocity(+acceleration), acceleration, and position+velocity(+acceleration). An
unknown frame, a force target or an empty combination is ``MALFORMED`` (ArduCopter stops the vehicle). The
values are checked too: a non-finite used field, a velocity or acceleration above PLD_TGT_VMAX/AMAX, a position
outside the fence (FENCE_*, PLD_FENCE_* box) or further than PLD_TGT_JUMP from the held target is refused and the
vehicle keeps its last valid target. Pure functions of the message, the ``VehicleState`` and the settings;
NED <-> world conversions go through ``flightcore.frames`` only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flightcore.frames import euler_ned_to_world, euler_world_to_ned, ned_to_world, world_to_ned
from flightcore.records import ZERO3, Target, Vec3
from flightcore.wire import mavlink
from flightcore.wire.protocol import (
    ACC_IGNORE,
    FORCE_SET,
    POS_IGNORE,
    VEL_IGNORE,
    YAW_IGNORE,
    YAW_RATE_IGNORE,
)
from sitl.envelope import FENCE_ALT_MAX, FENCE_ALT_MIN, FENCE_CIRCLE, FENCE_POLYGON
from sitl.mav.geo import GLOBAL_FRAMES, latlon_valid, world_xy, world_z
from sitl.mav.params import FlightConfig
from sitl.state import VehicleState

REJECT_REASONS = ("mask/frame", "non-finite", "vel/acc", "fence", "jump")
"""Why a GUIDED target was refused: an unsupported combination/frame (ArduCopter: stop), a NaN/inf in a used
field, a velocity/acceleration above PLD_TGT_VMAX/AMAX, a position outside the fence box, a position further
than PLD_TGT_JUMP from the held target (these four keep the last valid target)."""
MALFORMED, NON_FINITE, LIMIT, FENCE, JUMP = REJECT_REASONS

LOCAL_FRAMES = frozenset(
    {
        mavlink.MAV_FRAME_LOCAL_NED,
        mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
        mavlink.MAV_FRAME_BODY_NED,
        mavlink.MAV_FRAME_BODY_OFFSET_NED,
    }
)
BODY_FRAMES = frozenset({mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED})
OFFSET_FRAMES = frozenset(
    {mavlink.MAV_FRAME_LOCAL_OFFSET_NED, mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED}
)


class TargetKind:
    """What the latest GUIDED target was (for GUID_TIMEOUT)."""

    NONE = 0
    POS = 1
    POS_VEL = 2
    VEL = 3
    ACC = 4


class TargetResult:
    """What ``Copter.guided_target`` did with a message."""

    IGNORED = 0
    APPLIED = 1
    REJECTED = 2


@dataclass(frozen=True, slots=True)
class GuidedTarget:
    """The fields of a SET_POSITION_TARGET_LOCAL_NED (NED, as sent)."""

    frame: int
    type_mask: int
    pos: Vec3
    vel: Vec3
    acc: Vec3
    yaw: float
    yaw_rate: float


@dataclass(frozen=True, slots=True)
class Accepted:
    """A valid GUIDED target in the world frame, and its kind."""

    target: Target
    kind: int


BAD_FRAME = -1
"""The frame given to a global target whose frame or latitude/longitude is unusable (``MALFORMED``: stop)."""


def from_global(frame: int, type_mask: int, lat_e7: int, lon_e7: int, alt_m: float, vel: Vec3, acc: Vec3,
                yaw: float, yaw_rate: float, cfg: FlightConfig) -> GuidedTarget:  # fmt: skip
    """A SET_POSITION_TARGET_GLOBAL_INT as the LOCAL_NED target it means (position from home, NED), so that it
    takes the same checks and path. As ArduCopter, a used position needs a global frame (GLOBAL, RELATIVE_ALT,
    TERRAIN_ALT, _INT or not) and a valid latitude/longitude, else the vehicle stops; velocity and acceleration
    are NED already."""
    pos: Vec3 = ZERO3
    out_frame = mavlink.MAV_FRAME_LOCAL_NED
    if not type_mask & POS_IGNORE:
        if frame not in GLOBAL_FRAMES or not latlon_valid(lat_e7, lon_e7):
            out_frame = BAD_FRAME
        else:
            x, y = world_xy(lat_e7, lon_e7, cfg)
            pos = world_to_ned(x, y, world_z(frame, alt_m, cfg))
    return GuidedTarget(out_frame, type_mask, pos, vel, acc, yaw, yaw_rate)


def _rotate_ne(v: Vec3, yaw_ned: float) -> Vec3:
    """A body-frame (forward, right, down) vector with its horizontal part turned to north/east by yaw."""
    c, s = math.cos(yaw_ned), math.sin(yaw_ned)
    return v[0] * c - v[1] * s, v[0] * s + v[1] * c, v[2]


def _finite(v: tuple[float, ...]) -> bool:
    return all(math.isfinite(c) for c in v)


def _norm(v: Vec3) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def _dist(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    return math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2)


def fence_violation(cfg: FlightConfig, pos_world: Vec3) -> str | None:
    """Which fence (FENCE_TYPE: box, circle, floor, ceiling) a world position (x north, y west, z up, from home)
    is beyond, or None."""
    if not cfg.fence_enable:
        return None
    north, east, down = world_to_ned(*pos_world)
    ft = cfg.fence_type
    edges = [("altitude", -down, cfg.fence_alt_min_m if ft & FENCE_ALT_MIN else -math.inf,
              cfg.fence_alt_max_m if ft & FENCE_ALT_MAX else math.inf)]  # fmt: skip
    if ft & FENCE_POLYGON:
        edges[:0] = [("north", north, cfg.fence_north_min_m, cfg.fence_north_max_m),
                     ("east", east, cfg.fence_east_min_m, cfg.fence_east_max_m)]  # fmt: skip
    for name, v, lo, hi in edges:
        if not lo <= v <= hi:
            return f"{name} {v:.1f} m outside [{lo:g}, {hi:g}]"
    if ft & FENCE_CIRCLE and math.hypot(north, east) > cfg.fence_radius_m:
        return f"radius {math.hypot(north, east):.1f} m beyond {cfg.fence_radius_m:g}"
    return None


def message_problem(g: GuidedTarget) -> str | None:
    """``MALFORMED`` or ``NON_FINITE`` if the message itself is unusable (checked even on the ground), else None."""
    m = g.type_mask
    pos_ig, vel_ig, acc_ig = bool(m & POS_IGNORE), bool(m & VEL_IGNORE), bool(m & ACC_IGNORE)
    if g.frame not in LOCAL_FRAMES or (m & FORCE_SET and not acc_ig) or (pos_ig and vel_ig and acc_ig):
        return MALFORMED
    finite = (pos_ig or _finite(g.pos)) and (vel_ig or _finite(g.vel)) and (acc_ig or _finite(g.acc))
    finite = finite and (m & YAW_IGNORE or math.isfinite(g.yaw))
    if not (finite and (m & YAW_RATE_IGNORE or math.isfinite(g.yaw_rate))):
        return NON_FINITE
    return None


def value_problem(cfg: FlightConfig, pos: Vec3 | None, vel: Vec3, acc: Vec3, held_pos: Vec3) -> str | None:
    """Why a world-frame target is refused by the value checks (``pos`` None: not a position target), or None."""
    if _norm(vel) > cfg.target_speed_max_m_s or _norm(acc) > cfg.target_accel_max_m_s2:
        return LIMIT
    if pos is None:
        return None  # velocity/acceleration targets start from where the vehicle is: the envelope limits them
    if fence_violation(cfg, pos) is not None:
        return FENCE
    if cfg.target_jump_max_m > 0.0 and _dist(pos, held_pos) > cfg.target_jump_max_m:
        return JUMP
    return None


def resolve(g: GuidedTarget, state: VehicleState, cfg: FlightConfig) -> Accepted | str:
    """The world target a well-formed message (``message_problem`` None) asks for in flight, or why it is refused.

    Body frames turn x forward / y right by the current heading; offset frames add the current position;
    velocity and acceleration are rotated, not offset. A yaw-ignored target keeps the held heading.
    """
    m = g.type_mask
    pos_ig, vel_ig, acc_ig = bool(m & POS_IGNORE), bool(m & VEL_IGNORE), bool(m & ACC_IGNORE)
    cur = state.pos_m
    cur_ned = world_to_ned(*cur)
    yaw_ned = euler_world_to_ned(0.0, 0.0, state.yaw_rad)[2]
    body = g.frame in BODY_FRAMES
    pos = cur
    if not pos_ig:
        p = _rotate_ne(g.pos, yaw_ned) if body else g.pos
        if g.frame in OFFSET_FRAMES:
            p = (p[0] + cur_ned[0], p[1] + cur_ned[1], p[2] + cur_ned[2])
        pos = ned_to_world(*p)
    vel = ZERO3 if vel_ig else ned_to_world(*(_rotate_ne(g.vel, yaw_ned) if body else g.vel))
    acc = ZERO3 if acc_ig else ned_to_world(*(_rotate_ne(g.acc, yaw_ned) if body else g.acc))
    yaw = state.target_yaw_rad
    if not m & YAW_IGNORE:
        yaw = euler_ned_to_world(0.0, 0.0, g.yaw + (yaw_ned if body else 0.0))[2]
    yaw_rate = 0.0 if m & YAW_RATE_IGNORE else ned_to_world(0.0, 0.0, g.yaw_rate)[2]
    if not pos_ig:
        kind = TargetKind.POS if vel_ig and acc_ig else TargetKind.POS_VEL
        if vel_ig:
            acc = ZERO3  # ArduCopter: position-only when velocity is ignored
    elif not vel_ig:
        kind = TargetKind.VEL
    else:
        kind = TargetKind.ACC
        vel = state.vel_m_s
    problem = value_problem(cfg, None if pos_ig else pos, vel, acc, state.target_pos_m)
    if problem is not None:
        return problem
    return Accepted(Target(pos, vel, acc, yaw, yaw_rate), kind)
