"""AUTO, RTL, LOITER and the GUIDED additions (global targets, DO_REPOSITION, CONDITION_YAW, DO_CHANGE_SPEED) with
ArduCopter's semantics: the pure pieces (mission checks, locations, S-curve legs, heading slews, the mission
runner, RTL) fed records, the flight layer in process, and the MAVLink messages over UDP. No mocks: the in-process
flights are the real ``Copter`` and physics, the UDP test a real SITL process and pymavlink."""

from __future__ import annotations

import math
import signal
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import free_udp_port

from flightcore.frames import ne_to_latlon, world_to_ned
from flightcore.records import ZERO3, Target
from flightcore.wire import mavlink as M
from flightcore.wire.protocol import MASK_POS, POS_IGNORE
from labtools.client import MavClient
from sitl.mav import nav as N
from sitl.mav.auto import MissionRunner
from sitl.mav.geo import Location, to_world
from sitl.mav.guided import MALFORMED, from_global, message_problem
from sitl.mav.missioncheck import item_problem
from sitl.mav.params import FlightConfig, ParamState
from sitl.mav.rtl import RtlPlan
from sitl.mav.scurve import LineLeg, SCurve
from sitl.mav.yaw import SLEW_YAW_MAX_RAD_S, condition_yaw
from sitl.params import load_scenario
from sitl.state import VehicleState

ACCEPTED = M.MAV_RESULT_ACCEPTED
HOME = (-22.0, -47.9)
CFG = FlightConfig()
E7 = 1e7


def _e7(north_m: float, east_m: float) -> tuple[int, int]:
    lat, lon = ne_to_latlon(north_m, east_m, *HOME)
    return round(lat * E7), round(lon * E7)


def _item(cmd: int, p1: float = 0.0, north: float = 0.0, east: float = 0.0, alt: float = 0.0,
          frame: int = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, p2: float = 0.0, p3: float = 0.0,
          p4: float = 0.0, located: bool = True) -> tuple:  # fmt: skip
    x, y = _e7(north, east) if located else (0, 0)
    return (frame, cmd, 0, 1, p1, p2, p3, p4, x, y, alt)


HOME_ITEM = _item(M.MAV_CMD_NAV_WAYPOINT, frame=M.MAV_FRAME_GLOBAL)


def _state(t_s: float, pos=(0.0, 0.0, 0.0), target=None, yaw: float = 0.0) -> VehicleState:
    tgt = Target(target if target is not None else pos, yaw_rad=yaw)
    return VehicleState(t_s, pos, ZERO3, (0.0, 0.0, yaw), tgt, t_s, tgt.pos_m, ZERO3, ZERO3, (0.0, 0.0, yaw))


def _view(t_s: float, pos=(0.0, 0.0, 0.0), flying: bool = True, climbing: bool = False, auto_armed: bool = True,
          cfg: FlightConfig = CFG, target=None, yaw: float = 0.0) -> N.NavView:  # fmt: skip
    return N.NavView(_state(t_s, pos, target, yaw), cfg, flying, climbing, auto_armed, N.NavSpeeds.defaults(cfg))


def _kinds(actions) -> list[str]:
    return [type(a).__name__ for a in actions]


# ------------------------------------------------------------------ mission checks (upload)
@pytest.mark.parametrize(
    ("frame", "ok"),
    [(M.MAV_FRAME_GLOBAL, True), (M.MAV_FRAME_GLOBAL_INT, True), (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, True),
     (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, True), (M.MAV_FRAME_GLOBAL_TERRAIN_ALT, True),
     (M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, True), (M.MAV_FRAME_MISSION, True), (M.MAV_FRAME_LOCAL_NED, False),
     (M.MAV_FRAME_LOCAL_ENU, False), (M.MAV_FRAME_BODY_FRD, False)],
)  # fmt: skip
def test_mission_items_with_a_location_need_a_global_frame(frame: int, ok: bool) -> None:
    x, y = _e7(10.0, 0.0)
    got = item_problem(M.MAV_MISSION_TYPE_MISSION, frame, M.MAV_CMD_NAV_WAYPOINT, (0.0, 0.0, 0.0, 0.0), x, y, 10.0)
    assert got == (None if ok else M.MAV_MISSION_UNSUPPORTED_FRAME)


def test_mission_item_checks_in_arducopters_order() -> None:
    mt, nan = M.MAV_MISSION_TYPE_MISSION, math.nan
    wp, speed = M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_DO_CHANGE_SPEED
    x, y = _e7(0.0, 0.0)
    local = M.MAV_FRAME_LOCAL_NED
    assert item_problem(mt, local, speed, (1.0, 3.0, -1.0, 0.0), 0, 0, nan) is None  # no location: any frame
    assert item_problem(mt, 3, wp, (0.0, 0.0, 0.0, nan), x, y, 5.0) is None  # a yaw may be NaN
    assert item_problem(mt, 3, wp, (nan, 0.0, 0.0, 0.0), x, y, 5.0) == M.MAV_MISSION_INVALID_PARAM1
    assert item_problem(mt, 3, speed, (1.0, 3.0, 0.0, nan), 0, 0, 0.0) == M.MAV_MISSION_INVALID_PARAM4
    assert item_problem(mt, local, wp, (0.0, math.inf, 0.0, 0.0), x, y, 5.0) == M.MAV_MISSION_INVALID_PARAM2
    assert item_problem(mt, 3, M.MAV_CMD_DO_JUMP, (1.0, 2.0, 0.0, 0.0), 0, 0, 0.0) == M.MAV_MISSION_UNSUPPORTED
    assert item_problem(mt, 3, wp, (0.0,) * 4, 91 * 10**7, y, 5.0) == M.MAV_MISSION_INVALID_PARAM5_X
    assert item_problem(mt, 3, wp, (0.0,) * 4, x, 181 * 10**7, 5.0) == M.MAV_MISSION_INVALID_PARAM6_Y
    assert item_problem(mt, 3, wp, (0.0,) * 4, x, y, nan) == M.MAV_MISSION_INVALID_PARAM7
    assert item_problem(mt, local, wp, (0.0,) * 4, 10, 10, 5.0) == M.MAV_MISSION_UNSUPPORTED_FRAME
    assert item_problem(M.MAV_MISSION_TYPE_FENCE, local, 5001, (nan,) * 4, 0, 0, 0.0) is None  # fence: stored


# ------------------------------------------------------------------ locations
def test_locations_in_each_altitude_frame_about_home() -> None:
    cfg = replace(CFG, home_alt_m=100.0)
    x, y = _e7(30.0, -20.0)  # 30 m north, 20 m west
    here = (1.0, 2.0, 3.0)
    frames = ((M.MAV_FRAME_GLOBAL_INT, 12.0), (M.MAV_FRAME_GLOBAL, 12.0),
              (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 112.0), (M.MAV_FRAME_GLOBAL_TERRAIN_ALT, 112.0))
    for frame, z in frames:
        assert to_world(Location(frame, x, y, 112.0), cfg, here) == pytest.approx((30.0, 20.0, z), abs=2e-2)
    assert to_world(Location(M.MAV_FRAME_GLOBAL_RELATIVE_ALT, 0, 0, 0.0), cfg, here) == here  # "current"


def test_global_int_targets_become_the_local_ned_targets_they_mean() -> None:
    x, y = _e7(30.0, 5.0)
    g = from_global(M.MAV_FRAME_GLOBAL_INT, MASK_POS, x, y, 12.0, ZERO3, ZERO3, 0.0, 0.0, CFG)
    assert g.frame == M.MAV_FRAME_LOCAL_NED and g.pos == pytest.approx((30.0, 5.0, -12.0), abs=2e-2)
    assert message_problem(g) is None
    for bad in (from_global(M.MAV_FRAME_LOCAL_NED, MASK_POS, x, y, 12.0, ZERO3, ZERO3, 0.0, 0.0, CFG),
                from_global(M.MAV_FRAME_GLOBAL_INT, MASK_POS, 95 * 10**7, y, 12.0, ZERO3, ZERO3, 0.0, 0.0, CFG)):
        assert message_problem(bad) == MALFORMED  # ArduCopter stops the vehicle  # fmt: skip
    vel_only = POS_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    g = from_global(M.MAV_FRAME_LOCAL_NED, vel_only, 0, 0, 0.0, (1.0, 0.0, 0.0), ZERO3, 0.0, 0.0, CFG)
    assert message_problem(g) is None and g.vel == (1.0, 0.0, 0.0)  # no position: the frame is not checked


# ------------------------------------------------------------------ legs and headings
@pytest.mark.parametrize(("d", "v", "a", "j"), [(10.0, 1.5, 2.5, 1.0), (30.0, 10.0, 2.5, 1.0), (0.3, 10.0, 2.5, 1.0),
                                                (100.0, 10.0, 2.5, 5.0)])  # fmt: skip
def test_scurve_is_rest_to_rest_within_its_limits(d: float, v: float, a: float, j: float) -> None:
    c = SCurve(d, v, a, j)
    ts = np.linspace(0.0, c.duration_s, 4001)
    s, sv, sa = np.array([c.state(t) for t in ts]).T
    assert (s[-1], sv[-1], sa[-1]) == pytest.approx((d, 0.0, 0.0)) and (s[0], sv[0]) == (0.0, 0.0)
    assert sv.max() <= v * (1 + 1e-9) and np.abs(sa).max() <= a * (1 + 1e-9) and np.all(np.diff(s) >= -1e-12)
    assert np.abs(np.diff(sa) / np.diff(ts)).max() <= j * (1 + 1e-6)
    assert np.trapezoid(sv, ts) == pytest.approx(d, rel=1e-4)


def test_line_leg_keeps_horizontal_and_vertical_limits() -> None:
    speeds = N.NavSpeeds(10.0, 2.5, 1.5)
    leg = LineLeg.plan(0.0, (0.0, 0.0, 20.0), (10.0, 0.0, 10.0), speeds, 2.5, 2.5, 1.0)  # 10 m along, 10 m down
    vel = np.array([leg.state(t)[1] for t in np.linspace(0.0, leg.curve.duration_s, 2001)])
    assert -vel[:, 2].min() <= 1.5 + 1e-9 and leg.state(leg.curve.duration_s)[0] == pytest.approx((10.0, 0.0, 10.0))


def test_condition_yaw_slews_as_arducopter() -> None:
    north = 0.0  # world yaw of heading north
    east = condition_yaw(0.0, north, 90.0, 0.0, 0, False)  # NED 90 = east = world -pi/2, the short way
    assert east.delta_rad == pytest.approx(-math.pi / 2) and east.rate_rad_s == SLEW_YAW_MAX_RAD_S
    long_way = condition_yaw(0.0, north, 90.0, 10.0, -1, False)  # counter-clockwise to the east: 270 degrees
    assert long_way.delta_rad == pytest.approx(1.5 * math.pi) and long_way.rate_rad_s == pytest.approx(
        math.radians(10.0))
    rel = condition_yaw(0.0, north, 30.0, 100.0, -1, True)  # 30 degrees counter-clockwise, rate capped
    assert rel.final_rad == pytest.approx(math.radians(30.0)) and rel.rate_rad_s == SLEW_YAW_MAX_RAD_S
    assert rel.yaw(0.25) == pytest.approx(0.25 * SLEW_YAW_MAX_RAD_S) and rel.done(rel.duration_s)


# ------------------------------------------------------------------ the mission runner (pure)
def _mission() -> list[tuple]:
    return [HOME_ITEM,
            _item(M.MAV_CMD_DO_CHANGE_SPEED, 2.0, p2=1.5, frame=M.MAV_FRAME_MISSION, located=False),  # 1 climb
            _item(M.MAV_CMD_NAV_TAKEOFF, alt=10.0, located=False),                                      # 2
            _item(M.MAV_CMD_NAV_WAYPOINT, 2.7, north=20.0, alt=10.0),                                   # 3 hold 2 s
            _item(M.MAV_CMD_CONDITION_YAW, 90.0, frame=M.MAV_FRAME_MISSION, located=False),              # 4
            _item(M.MAV_CMD_NAV_WAYPOINT, 0.0, alt=0.0, located=False),                                 # 5 "here"
            _item(M.MAV_CMD_NAV_LAND, located=False)]  # fmt: skip                                      # 6


def test_mission_runner_sequences_items_as_ap_mission() -> None:
    r = MissionRunner()
    r.load(_mission())
    assert (r.state, r.total, r.starts_with_takeoff()) == (M.MISSION_STATE_NOT_STARTED, 6, True)
    acts = r.start_or_resume(_view(0.0, flying=False, auto_armed=False))
    assert acts == [N.Speed(2, 1.5), N.Reached(1), N.Current(2)] and r.state == M.MISSION_STATE_ACTIVE
    assert r.update(_view(0.5, flying=False, auto_armed=False)) == []  # waits for auto_armed (MISSION_START)
    assert r.update(_view(1.0, flying=False)) == [N.TakeOff(10.0)]
    assert r.update(_view(2.0, (0.0, 0.0, 5.0), climbing=True)) == []
    acts = r.update(_view(9.0, (0.0, 0.0, 10.0)))
    assert acts[:2] == [N.Reached(2), N.Current(3)] and isinstance(acts[2], N.Goto)
    dest = acts[2].pos_m
    assert dest == pytest.approx((20.0, 0.0, 10.0), abs=1e-2) and acts[2].heading_rad == pytest.approx(0.0, abs=1e-6)
    assert r.update(_view(20.0, (19.0, 0.0, 10.0), target=(19.9, 0.0, 10.0))) == []  # the leg is not over
    assert r.update(_view(21.0, dest)) == []  # reached: the 2 s hold (param1 2.7 kept as whole seconds) starts
    assert r.update(_view(22.9, dest)) == []
    acts = r.update(_view(23.0, dest))
    assert _kinds(acts) == ["Say", "Reached", "Current", "Goto", "Yaw"] and acts[1] == N.Reached(3)
    assert acts[3].pos_m == dest and acts[4] == N.Yaw(90.0, 0.0, 0, False)  # "here": the last destination
    off = (dest[0] - 1.0, dest[1], dest[2])
    assert r.update(_view(23.1, off, target=off, yaw=0.0)) == []  # not turned yet (nor at the waypoint)
    assert r.update(_view(24.0, off, target=off, yaw=-math.pi / 2)) == []  # the slew takes 1.5 s at 60 deg/s
    acts = r.update(_view(25.0, dest, yaw=-math.pi / 2))
    assert acts[:2] == [N.Reached(4), N.Say(M.MAV_SEVERITY_INFO, "Reached command #5")] and acts[2] == N.Reached(5)
    assert acts[3:] == [N.Current(6), N.Land()]
    assert r.update(_view(25.0, (20.0, 0.0, 3.0))) == []  # LAND completes at touchdown only
    assert r.landed(_view(40.0, (20.0, 0.0, 0.0), flying=False)) == [N.Reached(6), N.Finished()]
    assert r.state == M.MISSION_STATE_COMPLETE and not r.running


def test_mission_runner_resumes_restarts_and_sets_current() -> None:
    r = MissionRunner()
    r.load(_mission())
    r.start_or_resume(_view(0.0))
    r.update(_view(1.0, (0.0, 0.0, 10.0)))  # in the air: the take-off is done at once
    assert r.current == 3
    r.stop()
    assert r.state == M.MISSION_STATE_PAUSED
    acts = r.start_or_resume(_view(5.0, (3.0, 0.0, 10.0)))  # resume: the current waypoint again
    assert acts[0] == N.Current(3) and isinstance(acts[1], N.Goto)
    assert r.set_current(9, None) is None
    acts = r.set_current(6, _view(6.0, (3.0, 0.0, 10.0)))
    assert acts == [N.Current(6), N.Land()]
    r.landed(_view(30.0, flying=False))
    acts = r.start_or_resume(_view(31.0, flying=False))  # after a complete mission: from the start
    assert acts[:3] == [N.Speed(2, 1.5), N.Reached(1), N.Current(2)]
    r.load([HOME_ITEM, _item(M.MAV_CMD_NAV_WAYPOINT, north=5.0, alt=5.0)])
    assert not r.starts_with_takeoff() and r.state == M.MISSION_STATE_NOT_STARTED


def test_mission_runner_flies_loiter_turns_as_a_helix() -> None:
    r = MissionRunner()
    r.load([HOME_ITEM, _item(M.MAV_CMD_NAV_LOITER_TURNS, 2.0, p3=5.0, alt=14.0)])
    acts = r.start_or_resume(_view(0.0, (5.0, 0.0, 10.0)))  # on the circle already: it starts at once
    assert _kinds(acts) == ["Current", "Follow"]
    pos = [a.target.pos_m for t in np.arange(0.1, 90.0, 0.5) for a in r.update(_view(t, (5.0, 0.0, 10.0)))
           if isinstance(a, N.Follow)]  # fmt: skip
    radii = [math.hypot(p[0], p[1]) for p in pos]
    assert min(radii) == pytest.approx(5.0, abs=0.02) and max(radii) == pytest.approx(5.0, abs=0.02)
    assert pos[-1][2] == pytest.approx(14.0, abs=0.01) and r.state == M.MISSION_STATE_COMPLETE
    angles = np.unwrap([math.atan2(p[1], p[0]) for p in pos])
    assert angles[-1] - angles[0] == pytest.approx(-4 * math.pi, abs=0.1)  # clockwise (param3 > 0)


def test_rtl_climbs_returns_loiters_and_lands() -> None:
    cfg = replace(CFG, rtl_alt_cm=1500.0, rtl_loit_time_ms=2000.0)
    plan = RtlPlan()
    acts = plan.start(_view(0.0, (20.0, 0.0, 5.0), cfg=cfg))
    assert acts == [N.Goto((20.0, 0.0, 15.0))]  # straight up to RTL_ALT first
    acts = plan.update(_view(5.0, (20.0, 0.0, 15.0), cfg=cfg))
    assert acts == [N.Goto((0.0, 0.0, 15.0), None)]  # WP_YAW_BEHAVIOR 2 keeps the heading in RTL
    assert plan.update(_view(9.0, (0.0, 0.0, 15.0), cfg=cfg)) == []  # loiter 2 s
    assert plan.update(_view(11.0, (0.0, 0.0, 15.0), cfg=cfg)) == [N.Land()]
    high = RtlPlan().start(_view(0.0, (20.0, 0.0, 40.0), cfg=cfg))
    assert high == [N.Goto((20.0, 0.0, 40.0))]  # above RTL_ALT: returns at its altitude
    capped = RtlPlan().start(_view(0.0, (20.0, 0.0, 5.0), cfg=replace(cfg, rtl_alt_cm=20000.0)))
    assert capped == [N.Goto((20.0, 0.0, 98.0))]  # the fence ceiling (100 m) less FENCE_MARGIN (2 m)


# ------------------------------------------------------------------ the flight layer in process
def _copter(config: FlightConfig | None = None, scenario: str = "case1"):
    from sitl.mav.copter import Copter

    texts: list[str] = []
    sent: list = []
    c = Copter(ParamState(load_scenario(scenario), config or FlightConfig()), 0,
               lambda _sev, text: texts.append(text), sent.append)  # fmt: skip
    now = 0

    def run(seconds: float, until=None) -> None:
        nonlocal now
        for _ in range(round(seconds * 1e6 / c.tick_us)):
            c.step(now)
            now += c.tick_us
            if until is not None and now % c.frame_us == 0 and until():
                return

    return c, texts, sent, run


def _airborne(config: FlightConfig | None = None, alt_m: float = 10.0):
    c, texts, sent, run = _copter(config)
    assert (c.set_mode(M.COPTER_MODE_GUIDED), c.arm(), c.request_takeoff(alt_m)) == (ACCEPTED,) * 3
    run(30.0, lambda: c.landed_state == M.MAV_LANDED_STATE_IN_AIR)
    return c, texts, sent, run


def test_auto_from_the_ground_needs_a_takeoff_item_and_mission_start() -> None:
    c, texts, sent, run = _copter()
    c.nav.mission_changed([HOME_ITEM, _item(M.MAV_CMD_NAV_WAYPOINT, north=5.0, alt=5.0)])
    assert c.set_mode(M.COPTER_MODE_AUTO) == ACCEPTED  # disarmed: any mission
    assert c.arm() == M.MAV_RESULT_FAILED and texts[-1] == "Arm: Mode not armable"  # AUTO_OPTIONS 0
    assert (c.set_mode(M.COPTER_MODE_GUIDED), c.arm()) == (ACCEPTED, ACCEPTED)
    assert c.set_mode(M.COPTER_MODE_AUTO) == M.MAV_RESULT_FAILED and "Auto: Missing Takeoff Cmd" in texts
    c.nav.mission_changed([HOME_ITEM, _item(M.MAV_CMD_NAV_TAKEOFF, alt=6.0, located=False),
                           _item(M.MAV_CMD_NAV_WAYPOINT, north=5.0, alt=6.0)])  # fmt: skip
    assert c.set_mode(M.COPTER_MODE_AUTO) == ACCEPTED
    run(2.0)
    assert not c.flying  # no RC to raise the throttle: the take-off waits for MISSION_START
    assert c.mission_start() == ACCEPTED
    run(40.0, lambda: c.nav.mission.state == M.MISSION_STATE_COMPLETE)
    reached = [m.seq for m in sent if m.get_type() == "MISSION_ITEM_REACHED"]
    st = c.vehicle.state()
    assert reached == [1, 2] and st.pos_m == pytest.approx((5.0, 0.0, 6.0), abs=0.3)
    assert c.mode == M.COPTER_MODE_AUTO and c.flying and c.armed  # complete in the air: holds in AUTO
    run(3.0)
    assert c.vehicle.state().pos_m == pytest.approx((5.0, 0.0, 6.0), abs=0.3)
    assert c.nav.mission_current().mission_state == M.MISSION_STATE_COMPLETE
    assert [m.seq for m in sent if m.get_type() == "MISSION_CURRENT"][-2:] == [1, 2]


def test_rtl_mode_climbs_to_rtl_alt_returns_and_disarms() -> None:
    c, texts, _sent, run = _airborne(FlightConfig(rtl_loit_time_ms=1000.0, land_speed_cm_s=150.0), alt_m=5.0)
    assert c.guided_target(_local_pos((15.0, 0.0, 5.0))) == 1
    run(30.0, lambda: math.dist(c.vehicle.state().pos_m, (15.0, 0.0, 5.0)) < 0.1)
    assert c.set_mode(M.COPTER_MODE_RTL) == ACCEPTED
    path = []
    run(120.0, lambda: (path.append(c.vehicle.state().pos_m), not c.armed)[1])
    path_a = np.array(path)
    assert path_a[:, 2].max() == pytest.approx(15.0, abs=0.3)  # RTL_ALT 1500 cm
    top = int(np.argmax(path_a[:, 2] > 14.7))
    assert path_a[top, 0] > 14.0  # climbed before it came back
    assert not c.armed and "Land complete" in texts and path_a[-1] == pytest.approx((0.0, 0.0, 0.0), abs=0.15)


def test_loiter_holds_where_it_was_entered_and_allows_takeoff() -> None:
    c, _texts, _sent, run = _copter()
    assert (c.set_mode(M.COPTER_MODE_LOITER), c.arm(), c.request_takeoff(4.0)) == (ACCEPTED,) * 3
    run(20.0, lambda: c.landed_state == M.MAV_LANDED_STATE_IN_AIR)
    assert c.set_mode(M.COPTER_MODE_GUIDED) == ACCEPTED
    c.guided_target(_local_pos((20.0, 0.0, 4.0)))
    run(1.5)
    st = c.vehicle.state()
    v0 = math.hypot(*st.vel_m_s[:2])
    assert v0 > 0.5
    assert c.set_mode(M.COPTER_MODE_LOITER) == ACCEPTED
    entered = st.pos_m
    run(6.0)
    stopped = c.vehicle.state().pos_m
    assert math.dist(stopped, entered) < v0 * v0 * math.pi / 10.0 + 0.3  # the shaped stop from v0 (docs/sitl.md)
    run(3.0)
    assert math.dist(c.vehicle.state().pos_m, stopped) < 0.05  # and holds there


def _local_pos(world):
    from sitl.mav.guided import GuidedTarget

    return GuidedTarget(M.MAV_FRAME_LOCAL_NED, MASK_POS, world_to_ned(*world), ZERO3, ZERO3, 0.0, 0.0)


def test_do_reposition_as_arducopter() -> None:
    c, _texts, _sent, run = _airborne()
    x, y = _e7(12.0, 0.0)
    rel = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert c.set_mode(M.COPTER_MODE_LOITER) == ACCEPTED
    assert c.reposition(Location(rel, x, y, 8.0), change_mode=False) == M.MAV_RESULT_DENIED
    assert c.reposition(Location(rel, 0, 0, 8.0), change_mode=True) == M.MAV_RESULT_DENIED  # lat/lon 0
    assert c.reposition(Location(rel, x, y, 0.0), change_mode=True) == M.MAV_RESULT_DENIED  # relative alt 0
    far_x, far_y = _e7(400.0, 0.0)
    assert c.reposition(Location(rel, far_x, far_y, 8.0), change_mode=True) == M.MAV_RESULT_FAILED  # the fence
    assert c.mode == M.COPTER_MODE_LOITER  # checked before the mode changed
    assert c.reposition(Location(M.MAV_FRAME_GLOBAL, x, y, 8.0), change_mode=True) == ACCEPTED  # AMSL, home 0 m
    assert c.mode == M.COPTER_MODE_GUIDED
    run(30.0, lambda: math.dist(c.vehicle.state().pos_m, (12.0, 0.0, 8.0)) < 0.05)
    assert c.vehicle.state().pos_m == pytest.approx((12.0, 0.0, 8.0), abs=0.05)


def test_change_speed_and_condition_yaw_in_guided() -> None:
    c, _texts, _sent, run = _copter()
    assert c.change_speed(1, 2.0) == M.MAV_RESULT_FAILED  # STABILIZE has no set_speed
    c, _texts, _sent, run = _airborne()
    assert c.change_speed(1, 0.0) == M.MAV_RESULT_DENIED and c.change_speed(7, 2.0) == M.MAV_RESULT_DENIED
    assert c.change_speed(1, 2.0) == ACCEPTED
    c.guided_target(_local_pos((40.0, 0.0, 10.0)))
    speeds = []
    run(40.0, lambda: (speeds.append(math.hypot(*c.vehicle.state().target_vel_m_s[:2])),
                       math.dist(c.vehicle.state().pos_m, (40.0, 0.0, 10.0)) < 0.05)[1])  # fmt: skip
    assert 1.9 < max(speeds) <= 2.0 * 1.01  # the follower closes at the new speed (+ one tick's acceleration)
    assert c.condition_yaw(400.0, 0.0, 0.0, 0.0) == M.MAV_RESULT_FAILED
    assert c.condition_yaw(90.0, 30.0, 0.0, 0.0) == ACCEPTED  # east, 30 deg/s
    t0 = c.vehicle.t_s
    run(20.0, lambda: abs(math.remainder(c.vehicle.state().yaw_rad + math.pi / 2, 2 * math.pi)) < math.radians(2)
        and c.vehicle.state().target.yaw_rate_rad_s == 0.0)  # fmt: skip
    turn = abs(math.remainder(-math.pi / 2 - 0.5, 2 * math.pi))  # from the initial world yaw 0.5 rad
    assert c.vehicle.t_s - t0 == pytest.approx(turn / math.radians(30.0), abs=1.0)
    run(5.0)  # the turn disturbs the height by a few decimetres (the payload); it settles where it was
    st = c.vehicle.state()
    assert st.pos_m == pytest.approx((40.0, 0.0, 10.0), abs=0.1) and st.yaw_rad == pytest.approx(-math.pi / 2, abs=0.04)


# ------------------------------------------------------------------ over MAVLink
def test_mavlink_global_targets_reposition_missions_and_mission_current(start_sitl) -> None:
    """GPS_GLOBAL_ORIGIN is home, EKF_STATUS_REPORT healthy; SET_POSITION_TARGET_GLOBAL_INT and COMMAND_LONG
    DO_REPOSITION fly there; a LOCAL_NED mission item is
    refused with MAV_MISSION_UNSUPPORTED_FRAME (the stored mission stays); MISSION_SET_CURRENT answers with
    MISSION_CURRENT; MISSION_START flies the mission from that item; MISSION_CURRENT streams (EXTENDED_STATUS)."""
    port = free_udp_port()
    sitl = start_sitl("--speedup", "10", "--out", f"udpout:127.0.0.1:{port}")
    with MavClient(port) as c:
        assert c.wait_heartbeat(10) is not None
        assert c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN) == ACCEPTED
        origin = c.recv_match("GPS_GLOBAL_ORIGIN", timeout_s=10)
        assert (origin.latitude, origin.longitude, origin.altitude) == (-220000000, -479000000, 0)
        assert c.recv_match("EKF_STATUS_REPORT", timeout_s=10).flags & M.EKF_POS_HORIZ_ABS  # EXTRA3's default rate
        assert (c.set_mode(M.COPTER_MODE_GUIDED), c.arm(), c.takeoff(10.0)) == (ACCEPTED,) * 3
        assert c.recv_match("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 9500, 60) is not None
        x, y = _e7(10.0, 10.0)
        c.send(M.MAVLink_set_position_target_global_int_message(
            0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, MASK_POS, x, y, 12.0, 0, 0, 0, 0, 0, 0, 0, 0))  # fmt: skip
        at = c.recv_match("GLOBAL_POSITION_INT", lambda m: abs(m.lat - x) < 30 and abs(m.lon - y) < 30
                          and abs(m.relative_alt - 12000) < 100, 60)  # fmt: skip
        assert at is not None
        lat, lon = ne_to_latlon(-5.0, 0.0, *HOME)
        assert c.command(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, lat, lon, 9.0) == ACCEPTED  # AMSL
        assert c.recv_match("GLOBAL_POSITION_INT", lambda m: abs(m.lat - lat * E7) < 30
                            and abs(m.relative_alt - 9000) < 100, 60) is not None  # fmt: skip
        mission = [HOME_ITEM, _item(M.MAV_CMD_NAV_WAYPOINT, north=0.0, alt=9.0),
                   _item(M.MAV_CMD_NAV_WAYPOINT, north=3.0, alt=9.0)]  # fmt: skip
        for items, result in ((mission, M.MAV_MISSION_ACCEPTED),
                              (mission[:2] + [(M.MAV_FRAME_LOCAL_NED, *mission[2][1:])],
                               M.MAV_MISSION_UNSUPPORTED_FRAME)):  # fmt: skip
            c.send(M.MAVLink_mission_count_message(1, 1, len(items), 0))
            for i, it in enumerate(items):
                req = c.recv_match("MISSION_REQUEST_INT", timeout_s=10)
                assert req is not None and req.seq == i
                frame, cmd, cur, auto, p1, p2, p3, p4, ix, iy, z = it
                c.send(M.MAVLink_mission_item_int_message(1, 1, i, frame, cmd, cur, auto, p1, p2, p3, p4, ix, iy, z, 0))
            assert c.recv_match("MISSION_ACK", timeout_s=10).type == result
        c.send(M.MAVLink_mission_request_list_message(1, 1, 0))
        assert c.recv_match("MISSION_COUNT", timeout_s=10).count == 3  # the refused upload left the mission
        c.send(M.MAVLink_mission_set_current_message(1, 1, 2))
        cur = c.recv_match("MISSION_CURRENT", lambda m: m.seq == 2, 10)
        assert cur is not None and cur.total == 2 and cur.mission_state == M.MISSION_STATE_NOT_STARTED
        assert c.command(M.MAV_CMD_MISSION_START) == ACCEPTED
        assert c.recv_match("MISSION_ITEM_REACHED", lambda m: m.seq == 2, 60) is not None
        done = c.recv_match("MISSION_CURRENT", lambda m: m.mission_state == M.MISSION_STATE_COMPLETE, 10)
        assert done is not None and done.mission_mode == 1
        assert c.recv_match("HEARTBEAT", timeout_s=5).custom_mode == M.COPTER_MODE_AUTO
    sitl.send_signal(signal.SIGTERM)
    out, _ = sitl.communicate(timeout=10)
    assert sitl.returncode == 0 and "bad messages 0" in out, out


MISSIONS = sorted((Path(__file__).resolve().parents[1] / "flightcore" / "missions").glob("*.waypoints"))


def _wpl(path: Path) -> list[tuple]:
    """A QGC WPL 110 file as the stored MISSION_ITEM_INT fields (every item passing the upload checks)."""
    items = []
    for line in path.read_text().splitlines()[1:]:
        f = line.split("\t")
        frame, cmd = int(f[2]), int(f[3])
        p = tuple(float(v) for v in f[4:8])
        lat, lon, alt = (float(v) for v in f[8:11])
        x, y = round(lat * E7), round(lon * E7)
        assert item_problem(M.MAV_MISSION_TYPE_MISSION, frame, cmd, p, x, y, alt) is None, line
        items.append((frame, cmd, int(f[1]), int(f[11]), *p, x, y, alt))
    return items


@pytest.mark.parametrize("path", MISSIONS, ids=lambda p: p.name)
def test_shipped_missions_fly_in_auto_in_process(path: Path) -> None:
    """Each shipped mission in AUTO after a GUIDED take-off to 10 m (as a MAVProxy user flies it): every item
    reached in order, landed where the mission last placed the vehicle, disarmed; the legs never tilt the paper's
    autopilot beyond 0.3 rad (the jerk-limited S-curves; a step in acceleration tilted it to 0.5 rad)."""
    c, _texts, sent, run = _airborne()
    items = _wpl(path)
    c.nav.mission_changed(items)
    assert c.set_mode(M.COPTER_MODE_AUTO) == ACCEPTED
    t0 = c.vehicle.t_s
    tilt = [0.0]
    run(300.0, lambda: (tilt.append(math.hypot(*c.vehicle.state().att_rad[:2])), not c.armed)[1])
    reached = [m.seq for m in sent if m.get_type() == "MISSION_ITEM_REACHED"]
    assert reached == list(range(1, len(items))) and not c.armed
    last = next(it for it in reversed(items) if (it[8], it[9]) != (0, 0))
    land = to_world(Location(last[0], last[8], last[9], 0.0), CFG, ZERO3)
    st = c.vehicle.state()
    assert math.hypot(st.pos_m[0] - land[0], st.pos_m[1] - land[1]) < 0.2 and st.pos_m[2] < 0.06
    assert max(tilt) < 0.3
    print(f"{path.name}: AUTO {c.vehicle.t_s - t0:.1f} s to the disarm, largest tilt {max(tilt):.3f} rad")
