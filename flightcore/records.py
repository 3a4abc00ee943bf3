"""What crosses the autopilot/companion boundary: telemetry frames in, targets out.

These types hold only what a real autopilot publishes or accepts. There is deliberately no payload field: the
companion cannot see the payload, and ``tests/test_no_truth.py`` pins that. All vectors are in the z-up world
frame (or the FLU body frame for IMU quantities); NED exists only in the MAVLink layer (``flightcore.frames``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Vec3 = tuple[float, float, float]
ZERO3: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class Telemetry:
    """One telemetry frame: the latest sample of each published quantity, each with its own sample time.

    Units: m, m/s, rad, rad/s, m/s^2 (IMU specific force, body FLU), N (commanded collective thrust).
    ``t_s`` is the frame's time (the autopilot's time since boot); ``*_t_s`` the time each sample was taken,
    which lags ``t_s`` by the sensor latency. A sample that never arrived has time ``-inf``.
    """

    t_s: float
    pos_m: Vec3 = ZERO3
    pos_t_s: float = -math.inf
    vel_m_s: Vec3 = ZERO3
    vel_t_s: float = -math.inf
    att_rad: Vec3 = ZERO3
    att_t_s: float = -math.inf
    rates_rad_s: Vec3 = ZERO3
    rates_t_s: float = -math.inf
    accel_m_s2: Vec3 = ZERO3
    accel_t_s: float = -math.inf
    gyro_rad_s: Vec3 = ZERO3
    gyro_t_s: float = -math.inf
    thrust_n: float = 0.0
    thrust_t_s: float = -math.inf


@dataclass(frozen=True, slots=True)
class Target:
    """A GUIDED target as SET_POSITION_TARGET_LOCAL_NED carries it, in the world frame.

    The autopilot propagates the position with the velocity and acceleration until the next target arrives
    (ArduCopter's GUIDED behaviour), so a target sent at 50 Hz still describes a moving reference.
    """

    pos_m: Vec3
    vel_m_s: Vec3 = ZERO3
    acc_m_s2: Vec3 = ZERO3
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0

    def is_finite(self) -> bool:
        vals = (*self.pos_m, *self.vel_m_s, *self.acc_m_s2, self.yaw_rad, self.yaw_rate_rad_s)
        return all(map(math.isfinite, vals))
