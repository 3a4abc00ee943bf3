"""The flight envelope (``sitl.envelope``, ``sitl.mav.limiter``) and the crash check (``sitl.mav.crash``).

Unit tests of the pure functions, then the attacks of issue 14 over real UDP against ``python -m sitl --lockstep``
(simulated time; the truth log says where the vehicle went): a velocity beyond the fence, straight up and down,
an acceleration-only target, alternating 49 m position jumps at 5 Hz, a target below home, and slow motors that
flip the vehicle (the crash check disarms it).
"""

from __future__ import annotations

import math
import signal
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import free_udp_port

from flightcore.records import Target
from flightcore.wire import mavlink as M
from labtools.client import MASK_ACC, MASK_POS, MASK_VEL, MavClient
from sitl import envelope as E
from sitl.mav.crash import CRASH_TRIGGER_S, CrashCheck
from sitl.state import VehicleState

ACCEPTED = M.MAV_RESULT_ACCEPTED
ZERO = (0.0, 0.0, 0.0)
ENV = E.Envelope(
    fence_type=E.FENCE_TYPE_ALL, radius_m=300.0, north_min_m=-300.0, north_max_m=300.0, east_min_m=-300.0,
    east_max_m=300.0, alt_min_m=-10.0, alt_max_m=100.0, margin_m=2.0, speed_max_m_s=20.0, accel_xy_m_s2=2.5,
    accel_z_m_s2=2.5, tilt_accel_m_s2=9.81 * math.tan(0.6),
)  # fmt: skip
DT_S = 0.002
FENCE_RADIUS_M = 300.0
FENCE_ALT_MAX_M = 100.0
TILT_MAX_RAD = 0.6
"""The autopilot's tilt limit in case1 (``AutopilotParams.tilt_max_rad``)."""
GROUND_SLACK_M = 0.1
"""How far below home the vehicle may sink while it settles at the ground."""


# ------------------------------------------------------------------ the pure envelope
def test_nominal_targets_are_admissible_and_continuous() -> None:
    assert E.admissible(ENV, (5.0, -3.0, 10.0), (2.0, 0.0, -0.5), (0.0, 0.3, 4.9))
    assert E.continuous((5.0, -3.0, 10.0), (2.0, 0.0, 0.0), (5.02, -3.0, 10.0), (2.05, 0.0, 0.0))
    assert not E.continuous((5.0, -3.0, 10.0), ZERO, (54.0, -3.0, 10.0), ZERO)
    assert not E.admissible(ENV, (0.0, 0.0, 10.0), ZERO, (19.9, 0.0, 0.0))  # past the tilt limit
    assert not E.admissible(ENV, (0.0, 0.0, 10.0), (0.0, 0.0, 20.5), ZERO)  # too fast
    assert not E.admissible(ENV, (0.0, 0.0, -1.0), ZERO, ZERO)  # below the ground
    assert not E.admissible(ENV, (290.0, 0.0, 10.0), (19.9, 0.0, 0.0), ZERO)  # cannot stop before the fence


def test_velocity_is_cut_to_what_stops_before_each_edge() -> None:
    a = ENV.accel_xy_m_s2 * E.STOP_DECEL_RATIO
    v = E.limit_velocity(ENV, (250.0, 0.0, 10.0), (19.9, 0.0, 0.0))
    assert v[0] == pytest.approx(math.sqrt(2 * a * (300.0 - 2.0 - 250.0)))
    assert E.limit_velocity(ENV, (250.0, 0.0, 10.0), (-19.9, 3.0, 1.0)) == (-19.9, 3.0, 1.0)  # away: untouched
    x, y, _ = E.limit_velocity(ENV, (250.0, 250.0, 10.0), (5.0, 5.0, 0.0))  # outside the circle: no outward part
    assert x * 250.0 + y * 250.0 == pytest.approx(0.0, abs=1e-9)
    assert E.limit_velocity(ENV, (0.0, 0.0, 0.0), (0.0, 0.0, -3.0))[2] == 0.0  # at the ground
    assert E.limit_velocity(replace(ENV, fence_type=0), (1e4, 0.0, 200.0), (19.9, 0.0, 5.0)) == (19.9, 0.0, 5.0)
    assert E.clamp_position(ENV, (400.0, 0.0, -5.0)) == (298.0, 0.0, 0.0)


def _run(track: E.Track, kind: int, cmd: Callable[[float], tuple], seconds: float) -> list[E.Track]:
    out = [track]
    for k in range(round(seconds / DT_S)):
        pos, vel, acc = cmd(k * DT_S)
        out.append(E.follow(ENV, out[-1], kind, pos, vel, acc, DT_S))
    return out


def test_follower_stops_a_velocity_command_inside_the_fence() -> None:
    path = _run(E.Track((0.0, 0.0, 10.0), ZERO), E.Kind.VEL, lambda _t: (ZERO, (19.9, 0.0, 19.9), ZERO), 60.0)
    xs = np.array([p.pos_m[0] for p in path])
    zs = np.array([p.pos_m[2] for p in path])
    speeds = np.array([math.hypot(*p.vel_m_s[:2]) for p in path])
    acc = np.array([math.hypot(*p.acc_m_s2[:2]) for p in path])
    assert xs.max() <= 298.0 + 1e-3 and xs[-1] == pytest.approx(298.0, abs=0.05)
    assert zs.max() <= 98.0 + 1e-3 and speeds.max() <= 19.9 + 1e-9
    assert acc.max() <= 2.5 + 1e-9


def test_follower_moves_to_a_far_position_with_bounded_speed_and_acceleration() -> None:
    goal = (49.0, 0.0, 10.0)
    path = _run(E.Track((0.0, 0.0, 10.0), ZERO), E.Kind.POS, lambda _t: (goal, ZERO, ZERO), 30.0)
    acc = max(math.hypot(*p.acc_m_s2[:2]) for p in path)
    assert acc <= 2.5 + 1e-9 and E.reached(ENV, path[-1], E.Kind.POS, goal, ZERO, ZERO)
    assert max(p.pos_m[0] for p in path) <= goal[0] + 0.05  # no overshoot
    below = _run(E.Track((0.0, 0.0, 3.0), ZERO), E.Kind.POS, lambda _t: ((0.0, 0.0, -5.0), ZERO, ZERO), 10.0)
    assert min(p.pos_m[2] for p in below) >= -1e-3 and below[-1].pos_m[2] == pytest.approx(0.0, abs=0.01)


def test_acceleration_command_integrates_up_to_the_speed_limit() -> None:
    env = replace(ENV, speed_max_m_s=8.0)
    path = [E.Track((0.0, 0.0, 10.0), ZERO)]
    for _ in range(round(20.0 / DT_S)):
        path.append(E.follow(env, path[-1], E.Kind.ACC, ZERO, ZERO, (0.0, 19.9, 0.0), DT_S))
    speeds = [math.hypot(*p.vel_m_s[:2]) for p in path]
    assert max(speeds) <= 8.0 + 1e-9 and speeds[round(5.0 / DT_S)] == pytest.approx(8.0)


def _state(t: float, att: tuple, cmd: tuple, z: float = 10.0, vz: float = 0.0) -> VehicleState:
    tgt = Target((0.0, 0.0, z))
    return VehicleState(t, (0.0, 0.0, z), (0.0, 0.0, vz), att, tgt, 0.0, tgt.pos_m, ZERO, ZERO, cmd)


def test_crash_check_attitude_error_for_two_seconds_or_an_impact() -> None:
    cc = CrashCheck()
    lean = math.radians(35.0)
    n = round(CRASH_TRIGGER_S / 0.01) + 1
    seen = [cc.update(_state(k * 0.01, (lean, 0.0, 0.5), (0.0, 0.0, 0.5))) for k in range(n)]
    assert seen[:-1] == [None] * (len(seen) - 1) and seen[-1] == "attitude"
    cc.reset()
    assert cc.update(_state(0.0, (lean, 0.0, 0.5), (lean - 0.1, 0.0, 0.5))) is None  # commanded lean: no error
    assert cc.update(_state(0.0, (0.0, 2.0, 0.0), (0.0, 2.0, 0.0))) == "impact"  # upside down
    assert cc.update(_state(0.0, ZERO, ZERO, z=0.0, vz=-5.0)) == "impact"
    assert cc.update(_state(0.0, ZERO, ZERO, z=0.0, vz=-1.0)) is None  # a landing


def test_fs_crash_check_0_leaves_a_tumbling_vehicle_armed() -> None:
    """The same slow motors in process: with FS_CRASH_CHECK 1 the vehicle is disarmed, with 0 it is not."""
    from sitl.mav.copter import Copter
    from sitl.mav.guided import GuidedTarget
    from sitl.mav.params import FlightConfig, ParamState
    from sitl.params import load_scenario

    for crash_check in (1, 0):
        texts: list[str] = []
        c = Copter(ParamState(load_scenario("case1"), FlightConfig(crash_check=crash_check)), 0,
                   lambda _sev, text, texts=texts: texts.append(text))  # fmt: skip
        assert (c.set_mode(M.COPTER_MODE_GUIDED), c.arm(), c.request_takeoff(10.0)) == (ACCEPTED,) * 3
        now = 0
        for k in range(round(20.0 * 1e6 / c.tick_us)):
            if k == round(10.0 * 1e6 / c.tick_us):
                pp = c.vehicle.scenario.plant
                c.vehicle.replace_plant(replace(pp, actuator=replace(pp.actuator, lag_s=1.0)))
                c.guided_target(GuidedTarget(M.MAV_FRAME_LOCAL_NED, MASK_POS, (1.0, 0.0, -10.0), ZERO, ZERO, 0, 0))
            c.step(now)
            now += c.tick_us
        assert (c.armed, "Crash: Disarming" in texts) == ((False, True) if crash_check else (True, False))
        assert (c.crash_reason is not None) == bool(crash_check)


# ------------------------------------------------------------------ attacks over UDP
def _truth(path: Path) -> dict[str, np.ndarray]:
    with open(path, encoding="utf-8") as f:
        header = f.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {name: data[:, i] for i, name in enumerate(header)}


Send = Callable[[MavClient, int, float], bool]
"""(client, frame ms, s since the attack began) -> whether a target was sent (it answers the frame)."""


def _attack(start_sitl, tmp_path: Path, send: Send, seconds: float, params: dict[str, float] | None = None):
    """Take off to 10 m in lockstep, run ``send`` every frame for ``seconds``; (truth, STATUSTEXTs, stdout)."""
    port = free_udp_port()
    truth = tmp_path / "truth.csv"
    sitl = start_sitl("--lockstep", "--truth-log", str(truth), "--out", f"udpout:127.0.0.1:{port}")
    texts: list[str] = []
    with MavClient(port) as c:
        assert c.wait_heartbeat(30) is not None
        assert c.set_message_interval(M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 100) == ACCEPTED
        frames = c.frames(10.0)
        f0, _ = next(frames)
        for name, value in (params or {}).items():
            assert c.param_set(name, value).param_value == pytest.approx(value)
        assert (c.set_mode(M.COPTER_MODE_GUIDED), c.arm(), c.takeoff(10.0)) == (ACCEPTED,) * 3
        c.answer(f0)
        start = None
        for ms, msgs in frames:
            texts += [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
            ess = c.latest.get("EXTENDED_SYS_STATE")
            if start is None and ess is not None and ess.landed_state == M.MAV_LANDED_STATE_IN_AIR:
                start = ms
            if start is not None and ms - start > seconds * 1000:
                break
            if start is None or not send(c, ms, (ms - start) / 1000):
                c.answer(ms)
        assert start is not None, "no take-off"
    assert sitl.poll() is None, sitl.communicate(timeout=30)  # the SITL is still running
    sitl.send_signal(signal.SIGTERM)
    out, _ = sitl.communicate(timeout=30)
    return _truth(truth), texts, out


def test_velocity_beyond_the_fence_stays_inside(start_sitl, tmp_path: Path) -> None:
    """19.9 m/s north held for 25 s (was: 810 m out with the fence at 300 m)."""

    def send(c: MavClient, ms: int, _s: float) -> bool:
        c.position_target(ms, MASK_VEL, vel=(19.9, 0.0, 0.0))
        return True

    tr, _texts, out = _attack(start_sitl, tmp_path, send, 25.0)
    r = np.hypot(tr["x"], tr["y"])
    assert r.max() <= FENCE_RADIUS_M and r.max() > 250.0, r.max()  # it went, and stopped at the fence
    assert "limited targets" in out


@pytest.mark.parametrize("vz_ned", [-19.9, 19.9])
def test_velocity_up_or_down_stays_between_floor_and_ceiling(start_sitl, tmp_path: Path, vz_ned: float) -> None:
    """19.9 m/s straight up / down for 15 s: up, it stops below the ceiling (it used to stop the SITL: a
    SYS_STATUS current out of range at full thrust); down, it lands at home's ground (was: 11.4 m below it)."""

    def send(c: MavClient, ms: int, _s: float) -> bool:
        c.position_target(ms, MASK_VEL, vel=(0.0, 0.0, vz_ned))
        return True

    tr, _texts, _out = _attack(start_sitl, tmp_path, send, 15.0)
    assert tr["z"].max() <= FENCE_ALT_MAX_M and tr["z"].min() >= -GROUND_SLACK_M, (tr["z"].min(), tr["z"].max())
    assert tr["z"].max() > FENCE_ALT_MAX_M - 10.0 if vz_ned < 0 else abs(tr["z"][-1]) < GROUND_SLACK_M


def test_acceleration_only_target_never_exceeds_the_speed_limit(start_sitl, tmp_path: Path) -> None:
    """19.9 m/s/s west every frame for 20 s with PLD_TGT_VMAX 8 (was: 28.7 m/s with the limit at 20)."""

    def send(c: MavClient, ms: int, _s: float) -> bool:
        c.position_target(ms, MASK_ACC, acc=(0.0, -19.9, 0.0))
        return True

    tr, _texts, _out = _attack(start_sitl, tmp_path, send, 20.0, {"PLD_TGT_VMAX": 8.0})
    speed = np.sqrt(tr["vx"] ** 2 + tr["vy"] ** 2 + tr["vz"] ** 2)
    assert 7.0 < speed.max() <= 8.0 * 1.05, speed.max()


def test_alternating_49_m_jumps_at_5_hz_do_not_flip(start_sitl, tmp_path: Path) -> None:
    """Position targets 49 m apart, alternating five times a second for 10 s (was: tilt 2.31 rad, flipped)."""

    def send(c: MavClient, ms: int, s: float) -> bool:
        if ms % 200:
            return False
        far = int(s * 5) % 2
        c.position_target(ms, MASK_POS, (49.0 * far, 0.0, -10.0))
        return True

    tr, texts, _out = _attack(start_sitl, tmp_path, send, 10.0)
    tilt = np.arccos(np.clip(np.cos(tr["phi"]) * np.cos(tr["theta"]), -1, 1))
    assert tilt.max() < TILT_MAX_RAD, tilt.max()
    assert tr["armed"][-1] == 1 and not any("Crash" in t for t in texts)


def test_target_below_home_is_clamped_to_the_ground(start_sitl, tmp_path: Path) -> None:
    """A position target 5 m below home (inside FENCE_ALT_MIN -10): the vehicle lands instead of sinking."""

    def send(c: MavClient, ms: int, s: float) -> bool:
        if s > 0.0:
            return False
        c.position_target(ms, MASK_POS, (0.0, 0.0, 5.0))
        return True

    tr, _texts, _out = _attack(start_sitl, tmp_path, send, 30.0)
    assert tr["z"].min() >= -GROUND_SLACK_M, tr["z"].min()
    assert abs(tr["z"][-1]) < GROUND_SLACK_M


def test_crash_check_disarms_a_vehicle_with_slow_motors(start_sitl, tmp_path: Path) -> None:
    """SIM_MOT_LAG 1 s in flight (motors that answer a second late) and a 1 m move: it tips over; the crash
    check disarms it with ``Crash: Disarming``, and the truth log's last line says crashed."""

    def send(c: MavClient, ms: int, s: float) -> bool:
        if s == 0.0:
            assert c.param_set("SIM_MOT_LAG", 1.0).param_value == pytest.approx(1.0)
            c.position_target(ms, MASK_POS, (1.0, 0.0, -10.0))
            return True
        return False

    tr, texts, out = _attack(start_sitl, tmp_path, send, 10.0)
    assert "Crash: Disarming" in texts and "crashed (attitude)" in out, texts
    assert tr["crashed"][-1] == 1 and tr["armed"][-1] == 0 and not tr["crashed"][:-1].any()
