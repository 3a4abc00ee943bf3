"""The ArduCopter-like autopilot (``sitl.arducopter``): GUIDED targets shaped by its limits, hover learning, its
parameters in scenario files and over the PARAM protocol, and the five-stage mission. In process and simulated
time only, except one test with ``python -m sitl`` on loopback UDP and one with ``python -m mission simulate``."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT, free_udp_port

from flightcore.records import Target
from flightcore.wire import mavlink as M
from labtools.client import MASK_POS, MavClient
from sitl.ac_shaping import stopping_distance_m
from sitl.arducopter import ArduCopterAutopilot
from sitl.autopilot import Autopilot
from sitl.params import ScenarioError, load_scenario
from sitl.plant import hover_thrust_n
from sitl.sim import Vehicle

SCENARIO = "case1_arducopter"
NO_GUST = {"gust": {"enabled": False}}
FRAME_S = 0.01
"""A companion's target period (100 Hz telemetry)."""
SPEED_TOL_M_S = 0.1
"""How far over WPNAV_SPEED a vehicle may fly while it tracks its shaped target."""
SETTLE_M = 0.5
OVERSHOOT_M = 0.5


def _vehicle(**ac: float) -> Vehicle:
    return Vehicle(load_scenario(SCENARIO, overrides={**NO_GUST, "autopilot": {"arducopter": ac}}), seed=0)


def _fly(veh: Vehicle, seconds: float, every_frame=None) -> list:
    """Tick for ``seconds``; ``every_frame(state)`` may set a target each FRAME_S. Returns the states."""
    out = []
    per_frame = round(FRAME_S * veh.tick_rate_hz)
    for k in range(round(seconds * veh.tick_rate_hz)):
        if every_frame is not None and k % per_frame == 0:
            every_frame(veh.state())
        veh.tick()
        out.append(veh.state())
    return out


def _speed_xy(st) -> float:
    return math.hypot(st.vel_m_s[0], st.vel_m_s[1])


def test_scenario_kind_selects_the_autopilot_and_smc_stays_the_default() -> None:
    assert load_scenario("case1").autopilot.kind == "smc"
    assert type(Vehicle(load_scenario("case1")).autopilot) is Autopilot
    assert type(_vehicle().autopilot) is ArduCopterAutopilot


def test_bad_autopilot_tables_name_the_file_and_key() -> None:
    with pytest.raises(ScenarioError, match=r"case1_arducopter.toml.*autopilot.arducopter.*PSC_FOO"):
        load_scenario(SCENARIO, overrides={"autopilot": {"arducopter": {"PSC_FOO": 1.0}}})
    with pytest.raises(ScenarioError, match=r"autopilot.arducopter.*PSC_POSXY_P"):
        load_scenario(SCENARIO, overrides={"autopilot": {"arducopter": {"PSC_POSXY_P": -1.0}}})
    with pytest.raises(ScenarioError, match=r"autopilot.*kind"):
        load_scenario("case1", overrides={"autopilot": {"kind": "px4"}})
    with pytest.raises(ScenarioError, match=r"ANGLE_MAX.*integer"):
        load_scenario(SCENARIO, overrides={"autopilot": {"arducopter": {"ANGLE_MAX": 25.5}}})


def test_hover_holds_position_with_an_unlearned_hover_throttle() -> None:
    veh = _vehicle(MOT_THST_HOVER=0.35)  # ArduCopter's default; the plant needs 0.43
    states = _fly(veh, 20.0)
    worst = max(math.dist(st.pos_m, (0.0, 0.0, 0.0)) for st in states)
    assert worst < 0.1, worst
    assert math.dist(states[-1].pos_m, (0.0, 0.0, 0.0)) < 0.01


@pytest.mark.parametrize("speed_cm_s", [150.0, 1000.0])
def test_five_metre_step_settles_without_overshoot_or_overspeed(speed_cm_s: float) -> None:
    veh = _vehicle(WPNAV_SPEED=speed_cm_s)
    veh.set_target(Target((5.0, 0.0, 0.0), yaw_rad=veh.state().yaw_rad))
    states = _fly(veh, 15.0)
    assert max(st.pos_m[0] for st in states) <= 5.0 + OVERSHOOT_M
    assert max(_speed_xy(st) for st in states) <= speed_cm_s / 100.0 + SPEED_TOL_M_S
    assert all(abs(st.pos_m[0] - 5.0) < SETTLE_M for st in states[-round(5.0 * veh.tick_rate_hz):])
    assert abs(states[-1].pos_m[0] - 5.0) < 0.05


def test_a_far_target_is_approached_at_wpnav_speed() -> None:
    veh = _vehicle(WPNAV_SPEED=200.0)
    veh.set_target(Target((40.0, 0.0, 0.0), yaw_rad=veh.state().yaw_rad))
    states = _fly(veh, 30.0)
    cruise = [_speed_xy(st) for st in states if 5.0 < st.pos_m[0] < 35.0]
    assert cruise and max(cruise) <= 2.0 + SPEED_TOL_M_S and min(cruise) > 1.8
    assert max(st.pos_m[0] for st in states) <= 40.0 + OVERSHOOT_M


def _cruise(veh: Vehicle, speed_m_s: float, seconds: float) -> None:
    """Fly north at ``speed_m_s`` with velocity targets (as GUIDED resolves them: from the vehicle's position)."""
    yaw = veh.state().yaw_rad
    _fly(veh, seconds, lambda st: veh.set_target(Target(st.pos_m, (speed_m_s, 0.0, 0.0), yaw_rad=yaw)))


def test_a_position_target_behind_a_moving_vehicle_stops_it_then_brings_it_back() -> None:
    veh = _vehicle()
    p = veh.autopilot.p
    _cruise(veh, 0.8, 5.0)
    st0 = veh.state()
    assert st0.vel_m_s[0] == pytest.approx(0.8, abs=0.05)
    goal = (st0.pos_m[0] - 1.75, st0.pos_m[1], st0.pos_m[2])
    veh.set_target(Target(goal, yaw_rad=st0.yaw_rad))
    states = _fly(veh, 12.0)
    stop = stopping_distance_m(st0.vel_m_s[0], p.PSC_JERK_XY / p.accel_xy_m_s2, p.accel_xy_m_s2)
    farthest = max(math.dist(st.pos_m, goal) for st in states)
    assert farthest <= 1.75 + stop + 0.5, (farthest, stop)
    assert min(st.pos_m[0] for st in states) >= goal[0] - OVERSHOOT_M
    assert math.dist(states[-1].pos_m, goal) < SETTLE_M
    assert max(_speed_xy(st) for st in states) <= p.speed_xy_m_s + SPEED_TOL_M_S


def test_acceleration_only_targets_accelerate_then_a_stop_holds() -> None:
    veh = _vehicle()
    yaw = veh.state().yaw_rad
    states = _fly(veh, 2.0, lambda st: veh.set_target(Target(st.pos_m, st.vel_m_s, (0.5, 0.0, 0.0), yaw_rad=yaw)))
    assert states[-1].vel_m_s[0] == pytest.approx(0.8, abs=0.25)  # 0.5 m/s/s for 2 s, less the jerk-limited start
    assert max(_speed_xy(st) for st in states) < 1.2
    st0 = veh.state()
    veh.set_target(Target(st0.pos_m, yaw_rad=yaw))  # stop here (GUID_TIMEOUT's answer)
    after = _fly(veh, 8.0)
    p = veh.autopilot.p
    stop = stopping_distance_m(_speed_xy(st0), p.PSC_JERK_XY / p.accel_xy_m_s2, p.accel_xy_m_s2)
    assert max(math.dist(st.pos_m, st0.pos_m) for st in after) <= stop + OVERSHOOT_M
    assert math.dist(after[-1].pos_m, st0.pos_m) < SETTLE_M


def test_a_target_acceleration_is_limited_in_total_as_guided_does() -> None:
    """GUIDED's input_pos_vel_accel_xy/_z limit the total (limit_output true): a target acceleration above
    WPNAV_ACCEL / WPNAV_ACCEL_Z reaches the loops clipped to it, not passed through as feed-forward."""
    veh = _vehicle()
    yaw = veh.state().yaw_rad
    shaped: list[tuple[float, ...]] = []

    def push(st) -> None:
        veh.set_target(Target(st.pos_m, st.vel_m_s, (4.0, 0.0, 3.0), yaw_rad=yaw))
        shaped.append(tuple(veh.autopilot.acc_d))

    states = _fly(veh, 2.0, push)
    p = veh.autopilot.p
    assert max(math.hypot(a[0], a[1]) for a in shaped) <= p.accel_xy_m_s2 + 1e-9
    assert max(a[2] for a in shaped) <= p.accel_z_m_s2 + 1e-9
    assert max(a[2] for a in shaped) == pytest.approx(p.accel_z_m_s2)  # the limit is reached, not undershot
    # 2 s at 1 m/s/s (after the jerk-limited start) climbs at under 2 m/s; unlimited, 3 m/s/s would give 5
    assert states[-1].vel_m_s[2] < 2.0 * p.accel_z_m_s2


def test_a_moving_position_velocity_target_is_caught_up_at_limited_speed() -> None:
    veh = _vehicle(WPNAV_SPEED=150.0)
    yaw = veh.state().yaw_rad
    target = Target((3.0, 0.0, 0.0), (1.0, 0.0, 0.0), yaw_rad=yaw)  # ahead and moving away at 1 m/s
    veh.set_target(target)
    states = _fly(veh, 15.0)
    assert max(_speed_xy(st) for st in states) <= 1.0 + 1.5 + SPEED_TOL_M_S
    end = states[-1]
    assert math.dist(end.pos_m, end.target_pos_m) < 0.1 and end.vel_m_s[0] == pytest.approx(1.0, abs=0.05)


def test_climb_and_descent_respect_wpnav_speed_up_and_down() -> None:
    veh = _vehicle(WPNAV_SPEED_UP=100.0, WPNAV_SPEED_DN=50.0)
    yaw = veh.state().yaw_rad
    veh.set_target(Target((0.0, 0.0, 5.0), yaw_rad=yaw))
    up = _fly(veh, 12.0)
    veh.set_target(Target((0.0, 0.0, 0.0), yaw_rad=yaw))
    down = _fly(veh, 16.0)
    assert max(st.vel_m_s[2] for st in up) <= 1.0 + SPEED_TOL_M_S
    assert min(st.vel_m_s[2] for st in down) >= -0.5 - SPEED_TOL_M_S
    assert up[-1].pos_m[2] == pytest.approx(5.0, abs=0.1) and down[-1].pos_m[2] == pytest.approx(0.0, abs=0.1)


def test_hover_throttle_learning_converges_to_the_true_hover_throttle() -> None:
    sc = load_scenario(SCENARIO, overrides=NO_GUST)
    true_hover = hover_thrust_n(sc.plant) / sc.plant.actuator.thrust_max_n
    learning, fixed = _vehicle(MOT_THST_HOVER=0.35), _vehicle(MOT_THST_HOVER=0.35, MOT_HOVER_LEARN=0)
    _fly(learning, 60.0)
    _fly(fixed, 5.0)
    assert learning.autopilot.hover_throttle == pytest.approx(true_hover, abs=0.01)
    assert fixed.autopilot.hover_throttle == 0.35


def test_parameters_change_the_running_controller(tmp_path: Path) -> None:
    """PARAM_SET over MAVLink to ``python -m sitl`` of kind arducopter: WPNAV_SPEED set in flight limits the next
    move; PSC and ATC parameters read back; an out-of-range value is refused."""
    port = free_udp_port()
    args = [sys.executable, "-m", "sitl", "--scenario", SCENARIO, "--lockstep", "--out", f"udpout:127.0.0.1:{port}"]
    proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        with MavClient(port) as c:
            assert c.wait_heartbeat(30) is not None
            assert c.set_message_interval(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100) == M.MAV_RESULT_ACCEPTED
            frames = c.frames(10.0)
            f0, _ = next(frames)
            assert c.param_set("PSC_VELXY_P", 2.5).param_value == pytest.approx(2.5)
            assert c.param_set("ATC_RAT_RLL_P", 5.0).param_value == pytest.approx(0.135)  # out of range: refused
            assert c.set_mode(M.COPTER_MODE_GUIDED) == M.MAV_RESULT_ACCEPTED
            assert c.arm() == M.MAV_RESULT_ACCEPTED
            assert c.takeoff(5.0) == M.MAV_RESULT_ACCEPTED
            t = _answer_until(c, frames, f0, lambda ms: ms - f0 > 6000)
            assert c.param_set("WPNAV_SPEED", 100.0).param_value == pytest.approx(100.0)  # in flight: 1 m/s
            c.position_target(t, MASK_POS, (20.0, 0.0, -5.0))
            t_move = t
            speeds = []

            def moved(ms: int) -> bool:
                lpn = c.latest["LOCAL_POSITION_NED"]
                speeds.append(math.hypot(lpn.vx, lpn.vy))
                return ms - t_move > 12000

            _answer_until(c, frames, t, moved)
            lpn = c.latest["LOCAL_POSITION_NED"]
            assert 8.0 < lpn.x < 14.0  # about 1 m/s for 12 s (a default 10 m/s would be at 20 m)
            assert max(speeds) <= 1.0 + SPEED_TOL_M_S
    finally:
        proc.terminate()
        proc.wait(10)


def _answer_until(c: MavClient, frames, t_ms: int, cond, max_frames: int = 3000) -> int:
    c.answer(t_ms)
    for _ in range(max_frames):
        ms, _msgs = next(frames)
        if cond(ms):
            return ms
        c.answer(ms)
    raise AssertionError("timed out")


def test_five_stage_mission_flies_with_mission_simulate(tmp_path: Path) -> None:
    out = tmp_path / "ac.json"
    cmd = [sys.executable, "-m", "mission", "simulate", "--scenario", SCENARIO, "--attenuation", "off", "--seeds",
           "1", "--workers", "1", "--quiet", "--json", str(out)]  # fmt: skip
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, timeout=600)
    data = json.loads(out.read_text())
    runs = data["runs"]
    assert len(runs) == 1 and runs[0]["attenuation"] == "off"
    assert runs[0]["sim_s"] == pytest.approx(load_scenario(SCENARIO).duration_s)  # flown to the end
    assert math.isfinite(runs[0]["uav_track_rms_m"]) and runs[0]["uav_track_rms_m"] < 0.1
