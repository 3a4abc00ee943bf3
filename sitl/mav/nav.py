"""What the flight modes that navigate by themselves (AUTO, RTL) ask the vehicle to do, and what they read.

``sitl.mav.auto`` (the mission) and ``sitl.mav.rtl`` are pure state machines: each frame they read a ``NavView``
(the ``VehicleState`` record and a few flags of the flight layer) and return a list of actions, which
``sitl.mav.navigator`` carries out on the ``Copter``: a ``Goto`` becomes a jerk-limited leg at the ``NavSpeeds``
whose targets take the path of a GUIDED target (the flight envelope). World frame, x north, y west, z up, SI.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flightcore.records import Target, Vec3
from sitl.mav.params import FlightConfig
from sitl.state import VehicleState

CM_PER_M = 100.0
TARGET_AT_DEST_M = 0.05
"""A leg's target is on its destination within this (the S-curve ends on it exactly; the envelope's follower, if
the fence limited the move, approaches it exponentially)."""
YAW_MIN_LEG_M = 2.0
"""ArduCopter turns to face the next waypoint only if it is further than this horizontally (WPNAV_YAW_DIST_MIN)."""


@dataclass(frozen=True, slots=True)
class NavSpeeds:
    """Speed limits of the flight layer's position moves (m/s): WPNAV_SPEED, _UP, _DN, or DO_CHANGE_SPEED's."""

    xy_m_s: float
    up_m_s: float
    down_m_s: float

    @staticmethod
    def defaults(cfg: FlightConfig) -> NavSpeeds:
        return NavSpeeds(cfg.wpnav_speed_cm_s / CM_PER_M, cfg.wpnav_speed_up_cm_s / CM_PER_M,
                         cfg.wpnav_speed_dn_cm_s / CM_PER_M)  # fmt: skip


@dataclass(frozen=True, slots=True)
class SpeedOverrides:
    """DO_CHANGE_SPEED's speeds (m/s) in force in the current mode (None: the parameter's)."""

    xy_m_s: float | None = None
    up_m_s: float | None = None
    down_m_s: float | None = None

    def speeds(self, cfg: FlightConfig) -> NavSpeeds:
        base = NavSpeeds.defaults(cfg)
        return NavSpeeds(base.xy_m_s if self.xy_m_s is None else self.xy_m_s,
                         base.up_m_s if self.up_m_s is None else self.up_m_s,
                         base.down_m_s if self.down_m_s is None else self.down_m_s)  # fmt: skip


@dataclass(frozen=True, slots=True)
class NavView:
    """What the mission and RTL see each frame."""

    state: VehicleState
    cfg: FlightConfig
    flying: bool
    climbing: bool
    """A take-off climb is under way."""
    auto_armed: bool
    """ArduCopter's ``ap.auto_armed``: an AUTO take-off from the ground may start."""
    speeds: NavSpeeds

    @property
    def radius_m(self) -> float:
        return self.cfg.wpnav_radius_cm / CM_PER_M


# ------------------------------------------------------------------ actions
@dataclass(frozen=True, slots=True)
class Goto:
    """Fly to ``pos_m`` and hold there (a position target, shaped by the follower); ``heading_rad`` (world yaw):
    turn to it on the way (None: keep the heading)."""

    pos_m: Vec3
    heading_rad: float | None = None


@dataclass(frozen=True, slots=True)
class Follow:
    """Track this moving target now (a circle); sent every frame while it moves."""

    target: Target


@dataclass(frozen=True, slots=True)
class TakeOff:
    """Take off from the ground to ``alt_m`` above home (at the next telemetry frame)."""

    alt_m: float


@dataclass(frozen=True, slots=True)
class Land:
    """Stop and land here (LAND's descent)."""


@dataclass(frozen=True, slots=True)
class Hold:
    """Stop and hold where the vehicle is."""


@dataclass(frozen=True, slots=True)
class Yaw:
    """Turn (MAV_CMD_CONDITION_YAW's fields, NED degrees): to ``angle_deg`` (or by it if ``relative``), at
    ``rate_deg_s`` (0: the default slew rate), ``direction`` -1 counter-clockwise, 1 clockwise, 0 shortest."""

    angle_deg: float
    rate_deg_s: float = 0.0
    direction: int = 0
    relative: bool = False


@dataclass(frozen=True, slots=True)
class Speed:
    """DO_CHANGE_SPEED: ``kind`` a SPEED_TYPE (0, 1 horizontal, 2 climb, 3 descent), ``m_s`` > 0."""

    kind: int
    m_s: float


@dataclass(frozen=True, slots=True)
class Say:
    """A STATUSTEXT."""

    severity: int
    text: str


@dataclass(frozen=True, slots=True)
class Reached:
    """MISSION_ITEM_REACHED ``seq``."""

    seq: int


@dataclass(frozen=True, slots=True)
class Current:
    """The current mission item changed (MISSION_CURRENT goes out)."""

    seq: int


@dataclass(frozen=True, slots=True)
class Finished:
    """The mission (or RTL) is over: hold where the vehicle is if it flies, disarm if it has landed."""


Action = Goto | Follow | TakeOff | Land | Hold | Yaw | Speed | Say | Reached | Current | Finished


# ------------------------------------------------------------------ geometry
def arrived(view: NavView, dest: Vec3) -> bool:
    """ArduCopter's ``reached_wp_destination``: the target has come to ``dest`` (the leg is over) and the vehicle
    is within WPNAV_RADIUS of it."""
    st = view.state
    return math.dist(st.target_pos_m, dest) <= TARGET_AT_DEST_M and math.dist(st.pos_m, dest) <= view.radius_m


def heading_to(frm: Vec3, to: Vec3) -> float | None:
    """World yaw from ``frm`` towards ``to``, None if they are closer than ``YAW_MIN_LEG_M`` horizontally."""
    dx, dy = to[0] - frm[0], to[1] - frm[1]
    if math.hypot(dx, dy) < YAW_MIN_LEG_M:
        return None
    return math.atan2(dy, dx)


def stopping_point(view: NavView) -> Vec3:
    """Where the vehicle holds if told to stop now (the held target: the follower's or the client's)."""
    return view.state.target_pos_m
