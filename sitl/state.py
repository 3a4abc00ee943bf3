"""The records the simulator publishes to its MAVLink side: the vehicle's state and the truth, both frozen.

As ArduPilot's ``Aircraft::update`` fills one state record that the MAVLink code reads, ``sitl.sim.Vehicle``
fills these and ``sitl/mav/`` reads nothing else of it: no plant state indices, no autopilot internals. World
frame (x north, y west, z up), SI units named in the fields; NED exists only in ``flightcore.frames``.
"""

from __future__ import annotations

from dataclasses import dataclass

from flightcore.records import Target, Vec3


@dataclass(frozen=True, slots=True)
class VehicleState:
    """The vehicle and the target its autopilot holds, at vehicle time ``t_s`` (s since the run started)."""

    t_s: float
    pos_m: Vec3
    vel_m_s: Vec3
    att_rad: Vec3
    """Roll, pitch, yaw (z-up world Euler angles)."""
    target: Target
    """The held GUIDED target as it was set, at ``target_set_t_s``."""
    target_set_t_s: float
    target_pos_m: Vec3
    """The held target propagated to ``t_s`` with its velocity and acceleration (as the autopilot tracks it)."""
    target_vel_m_s: Vec3
    target_acc_m_s2: Vec3
    att_cmd_rad: Vec3
    """The autopilot's latest (filtered) attitude command: roll, pitch, yaw."""

    @property
    def yaw_rad(self) -> float:
        return self.att_rad[2]

    @property
    def target_yaw_rad(self) -> float:
        """The held heading at ``t_s``: the target's yaw advanced by its yaw rate."""
        tgt = self.target
        return tgt.yaw_rad + tgt.yaw_rate_rad_s * max(0.0, self.t_s - self.target_set_t_s)


@dataclass(frozen=True, slots=True)
class Truth:
    """What no autopilot measures: the payload and its attachment, for scoring and logging only."""

    zp_m: float
    """Payload height (m, z up)."""
    vzp_m_s: float
    azp_m_s2: float
    tension_n: float
    """Attachment force (N)."""
