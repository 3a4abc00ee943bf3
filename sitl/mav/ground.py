"""What a vehicle on the ground publishes: the physics has no ground, so the SITL makes up its measurements.

On the ground (disarmed, armed waiting for a takeoff, or landed) the published measurements are those of a
level vehicle at rest where the physics left it, exact and taken now; in flight, a channel whose first sample
has not arrived yet keeps its on-ground value (sampled at t = 0). World frame, z up, as ``Telemetry``.
"""

from __future__ import annotations

import dataclasses
import math

from flightcore.records import ZERO3, Telemetry

Pose = tuple[float, float, float, float]
"""x, y, z (m) and yaw (rad) of a vehicle at rest."""

_CHANNELS = (
    ("pos_m", "pos_t_s"),
    ("vel_m_s", "vel_t_s"),
    ("att_rad", "att_t_s"),
    ("rates_rad_s", "rates_t_s"),
    ("accel_m_s2", "accel_t_s"),
    ("gyro_rad_s", "gyro_t_s"),
    ("thrust_n", "thrust_t_s"),
)
"""Each published quantity and its sample-time field."""


def at_rest(t_s: float, sample_t_s: float, pose: Pose, g_m_s2: float) -> Telemetry:
    """A level vehicle at rest at ``pose``: frame time ``t_s``, every sample taken at ``sample_t_s``."""
    x, y, z, yaw = pose
    ts = sample_t_s
    return Telemetry(
        t_s, (x, y, z), ts, ZERO3, ts, (0.0, 0.0, yaw), ts, ZERO3, ts, (0.0, 0.0, g_m_s2), ts, ZERO3, ts, 0.0, ts
    )


def complete(tel: Telemetry, ground_pose: Pose, g_m_s2: float) -> Telemetry:
    """``tel`` with the channels not sampled yet in flight (time -inf) set to their on-ground values at t = 0."""
    if (
        tel.pos_t_s != -math.inf
        and tel.att_t_s != -math.inf
        and tel.accel_t_s != -math.inf
        and tel.vel_t_s != -math.inf
        and tel.gyro_t_s != -math.inf
        and tel.rates_t_s != -math.inf
        and tel.thrust_t_s != -math.inf
    ):
        return tel
    ground = at_rest(tel.t_s, 0.0, ground_pose, g_m_s2)
    repl = {}
    for key, tkey in _CHANNELS:
        if getattr(tel, tkey) == -math.inf:
            repl[key] = getattr(ground, key)
            repl[tkey] = getattr(ground, tkey)
    return dataclasses.replace(tel, **repl)
