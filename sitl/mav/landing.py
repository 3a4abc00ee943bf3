"""The land detector: the physics has no ground, so this decides when the vehicle rests on it.

Landed once, for ``LAND_DETECT_S``, the vehicle and its held target are within ``LAND_DETECT_Z_M`` of the
ground, the target is not going up and the vehicle is not climbing faster than ``LAND_DETECT_CLIMB_M_S``
(ArduCopter's land detector also waits 1 s). A pure state machine over ``sitl.state.VehicleState``.
"""

from __future__ import annotations

from sitl.state import VehicleState

LAND_DETECT_Z_M = 0.05
"""Near the ground: z (m above home) and the held target z at most this."""
LAND_DETECT_CLIMB_M_S = 0.1
"""Not climbing: the vehicle's vertical speed at most this (m/s, up)."""
LAND_DETECT_S = 1.0
"""How long (s of vehicle time) the conditions must hold."""
HARD_LANDING_VZ_M_S = 1.5
"""A touchdown faster than this (m/s, down) is a hard landing."""


class Landing:
    """What ``LandDetector.update`` saw."""

    AIRBORNE = 0
    TOUCHDOWN = 1
    """The first sample on the ground."""
    HARD_TOUCHDOWN = 2
    """The first sample on the ground, descending faster than ``HARD_LANDING_VZ_M_S``."""
    SETTLING = 3
    """On the ground, not yet for ``LAND_DETECT_S``."""
    LANDED = 4
    """On the ground for ``LAND_DETECT_S``: the detector has reset itself."""


def on_ground(state: VehicleState) -> bool:
    """The vehicle and its target at the ground, the target not going up and the vehicle not climbing."""
    return not (
        state.pos_m[2] > LAND_DETECT_Z_M
        or state.target_pos_m[2] > LAND_DETECT_Z_M
        or state.target_vel_m_s[2] > 0.0
        or state.vel_m_s[2] > LAND_DETECT_CLIMB_M_S
    )


class LandDetector:
    """Feed it the state after every physics tick in flight; it says when the vehicle has landed."""

    __slots__ = ("touchdown_t_s",)

    def __init__(self) -> None:
        self.touchdown_t_s: float | None = None
        """Vehicle time the current stretch on the ground began (None: airborne)."""

    def reset(self) -> None:
        self.touchdown_t_s = None

    def update(self, state: VehicleState) -> int:
        """A ``Landing`` value for this sample."""
        if not on_ground(state):
            self.touchdown_t_s = None
            return Landing.AIRBORNE
        if self.touchdown_t_s is None:
            self.touchdown_t_s = state.t_s
            return Landing.HARD_TOUCHDOWN if state.vel_m_s[2] < -HARD_LANDING_VZ_M_S else Landing.TOUCHDOWN
        if state.t_s - self.touchdown_t_s < LAND_DETECT_S:
            return Landing.SETTLING
        self.touchdown_t_s = None
        return Landing.LANDED
