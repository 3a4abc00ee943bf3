"""RTL as ArduCopter's ModeRTL flies it, a pure state machine over ``NavView`` (used by the RTL mode and by AUTO's
NAV_RETURN_TO_LAUNCH).

1. initial climb: from where the vehicle stops, straight up to the return altitude if it is below it: the
   higher of RTL_ALT and the current altitude, capped by the fence ceiling less FENCE_MARGIN;
2. return: to home at the return altitude, at RTL_SPEED (0: WPNAV_SPEED); with WP_YAW_BEHAVIOR 1 or 3 facing
   home (2, the default, keeps the heading in RTL);
3. loiter: RTL_LOIT_TIME over home;
4. land: LAND's descent; the flight layer disarms at touchdown (``Finished`` once landed).

Not modelled: RTL_CONE_SLOPE (the return altitude is not lowered near home), RTL_ALT_FINAL (always lands),
RTL_CLIMB_MIN, rally points, terrain.
"""

from __future__ import annotations

from flightcore.records import Vec3
from sitl.envelope import FENCE_ALT_MAX
from sitl.mav.nav import CM_PER_M, Action, Goto, Land, NavView, Speed, arrived, heading_to, stopping_point

HOME_XY = (0.0, 0.0)
MS_PER_S = 1000.0
SPEED_TYPE_GROUND = 1
YAW_FACE_HOME = frozenset({1, 3})
"""WP_YAW_BEHAVIOR values that face home on the return (2 keeps the heading in RTL)."""


def return_alt_m(view: NavView) -> float:
    """The return altitude (m above home) for the vehicle where it is now."""
    cfg = view.cfg
    alt = max(cfg.rtl_alt_cm / CM_PER_M, view.state.pos_m[2])
    if cfg.fence_enable and cfg.fence_type & FENCE_ALT_MAX:
        alt = min(alt, cfg.fence_alt_max_m - cfg.fence_margin_m)
    return alt


class RtlPlan:
    """One RTL: ``start`` once, then ``update`` every frame; ``landed`` when the vehicle touches down."""

    CLIMB, RETURN, LOITER, LAND, DONE = range(5)

    def __init__(self) -> None:
        self.stage = RtlPlan.CLIMB
        self.dest: Vec3 = (0.0, 0.0, 0.0)
        self.alt_m = 0.0
        self.loiter_until_s = 0.0

    def start(self, view: NavView) -> list[Action]:
        cfg = view.cfg
        out: list[Action] = []
        if cfg.rtl_speed_cm_s > 0.0:
            out.append(Speed(SPEED_TYPE_GROUND, cfg.rtl_speed_cm_s / CM_PER_M))
        self.alt_m = return_alt_m(view)
        stop = stopping_point(view)
        self.dest = (stop[0], stop[1], self.alt_m)
        self.stage = RtlPlan.CLIMB
        return [*out, Goto(self.dest)]

    def update(self, view: NavView) -> list[Action]:
        if self.stage == RtlPlan.CLIMB and arrived(view, self.dest):
            self.stage = RtlPlan.RETURN
            start, self.dest = self.dest, (HOME_XY[0], HOME_XY[1], self.alt_m)
            face = view.cfg.wp_yaw_behavior in YAW_FACE_HOME
            return [Goto(self.dest, heading_to(start, self.dest) if face else None)]
        if self.stage == RtlPlan.RETURN and arrived(view, self.dest):
            self.stage = RtlPlan.LOITER
            self.loiter_until_s = view.state.t_s + view.cfg.rtl_loit_time_ms / MS_PER_S
        if self.stage == RtlPlan.LOITER and view.state.t_s >= self.loiter_until_s:
            self.stage = RtlPlan.LAND
            return [Land()]
        return []

    def landed(self) -> None:
        self.stage = RtlPlan.DONE

    @property
    def done(self) -> bool:
        return self.stage == RtlPlan.DONE
