"""The closed loop without a companion: autopilot tracking, step-size convergence, determinism, sensors."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from flightcore.missionfile import load_mission
from flightcore.records import Target
from mission.metrics import metrics_from_log
from sitl.params import SensorChannel, load_scenario
from sitl.sensors import SensorSuite, specific_force_body
from sitl.sim import Vehicle, run


def _no_gust(name: str):
    sc = load_scenario(name)
    return dataclasses.replace(sc, gust=dataclasses.replace(sc.gust, enabled=False))


@pytest.fixture(scope="module")
def five_stage():
    return load_mission("five_stage.waypoints").to_trajectory()


@pytest.mark.parametrize("name", ["case1", "case2"])
def test_autopilot_flies_five_stage_from_yaw_half_rad(name: str, five_stage) -> None:
    """The paper's SMC with Table 2 gains tracks the five-stage flight from psi = 0.5 rad, no gust."""
    sc = _no_gust(name)
    assert sc.initial_yaw_rad == pytest.approx(0.5)
    log = run(sc, five_stage, seed=0)
    st, ref = log["state"], log["ref"]
    err = np.linalg.norm(st[:, :3] - ref[:, :3], axis=1)
    assert math.sqrt(np.mean(err**2)) < 0.05
    assert err.max() < 0.2  # no divergence anywhere
    assert abs(st[-1, 5]) < 1e-3  # yaw converged to the reference (0)
    assert np.all(np.isfinite(st))
    # the payload hangs at its static position at the end of the holds
    sag = sc.sag_m
    assert st[-1, 6] == pytest.approx(st[-1, 2] - sc.plant.payload.rest_length_m - sag, abs=5e-3)


def test_halving_the_physics_step_changes_payload_metrics_by_less_than_1pct(five_stage) -> None:
    sc = load_scenario("case1")
    fine = dataclasses.replace(sc, plant=dataclasses.replace(sc.plant, dt_s=sc.plant.dt_s / 2))
    m1 = metrics_from_log(run(sc, five_stage, seed=1))
    m2 = metrics_from_log(run(fine, five_stage, seed=1))
    for key in ("iae_lit_m_s", "iae_dyn_m_s", "peak_dyn_m", "payload_acc_rms_m_s2"):
        a, b = getattr(m1, key), getattr(m2, key)
        assert abs(a - b) / abs(b) < 0.01, (key, a, b)


def test_same_seed_same_flight_other_seed_other_gust(five_stage) -> None:
    sc = load_scenario("case1")
    a = run(sc, five_stage, seed=3, duration_s=40.0)
    b = run(sc, five_stage, seed=3, duration_s=40.0)
    c = run(sc, five_stage, seed=4, duration_s=40.0)
    np.testing.assert_array_equal(a["state"], b["state"])
    assert not np.array_equal(a["wind"], c["wind"])


def test_upward_gust_window_lifts_the_uav() -> None:
    """A steady upward air flow pushes the hovering UAV up before the autopilot reacts."""
    sc = _no_gust("case1")
    sc = dataclasses.replace(sc, gust=dataclasses.replace(sc.gust, mean_wind_m_s=(0.0, 0.0, 4.0)))
    veh = Vehicle(sc, seed=0)
    veh.set_target(Target((0.0, 0.0, 0.0)))
    for _ in range(100):
        veh.tick()
    assert veh.plant.state[2] > 1e-3


def test_sensor_rates_latency_noise_and_bias() -> None:
    sc = load_scenario("case1", sensors="realistic")
    p = sc.sensors
    assert p.telemetry_rate_hz == 50.0 and p.position.latency_s == pytest.approx(0.010)
    suite = SensorSuite(
        dataclasses.replace(p, position=SensorChannel(rate_hz=50.0, noise_std=0.1, bias=0.5, latency_s=0.02)),
        9.81,
        seed=7,
    )
    state = [1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 2.0] + [0.0] * 7
    zs, times = [], []
    t = 0.0
    for k in range(5001):
        t = k * 0.002
        suite.sample(t, state, (0.0, 0.0, 0.0), 25.0)
        tel = suite.telemetry(t)
        if math.isfinite(tel.pos_t_s) and (not times or tel.pos_t_s != times[-1]):
            times.append(tel.pos_t_s)
            zs.append(tel.pos_m[2])
            assert t - tel.pos_t_s == pytest.approx(0.02, abs=1e-9)  # delivered exactly one latency later
    rate = (len(times) - 1) / (times[-1] - times[0])
    assert rate == pytest.approx(50.0, rel=0.01)
    assert np.mean(zs) == pytest.approx(3.5, abs=0.02)
    assert np.std(zs) == pytest.approx(0.1, rel=0.1)


def test_specific_force_at_rest_and_tilted() -> None:
    level = [0.0] * 14
    assert specific_force_body(level, (0.0, 0.0, 0.0), 9.81) == pytest.approx((0.0, 0.0, 9.81))
    tilted = [0.0] * 14
    tilted[4] = 0.3  # pitch: body z tilts, gravity reaction has a body-x component
    f = specific_force_body(tilted, (0.0, 0.0, 0.0), 9.81)
    assert f[0] == pytest.approx(-9.81 * math.sin(0.3)) and f[2] == pytest.approx(9.81 * math.cos(0.3))


def test_guided_target_propagates_with_its_velocity() -> None:
    """A velocity target sent once keeps moving the vehicle (ArduCopter GUIDED semantics)."""
    sc = _no_gust("case1")
    veh = Vehicle(sc, seed=0)
    veh.set_target(Target((0.0, 0.0, 0.0), vel_m_s=(1.0, 0.0, 0.0)))
    for _ in range(5 * 500):
        veh.tick()
    assert veh.plant.state[0] == pytest.approx(5.0, abs=0.3)
    assert veh.plant.state[7] == pytest.approx(1.0, abs=0.05)


@pytest.mark.parametrize("floor", [0.5, 0.0])
def test_lean_angle_does_not_follow_a_collapsing_thrust(floor: float) -> None:
    """A target far below asks for (nearly) zero thrust; a 5 cm lateral error must not then command full tilt
    (the paper's asin(m~ a_x / U1) does, with the floor at 0). With the floor at half the hover thrust the lean is
    asin(2 a_x / g): 0.36 rad here, twice the hover lean for that error, below the 0.6 rad limit."""
    from sitl.autopilot import Autopilot
    from sitl.plant import hover_state

    sc = load_scenario("case1")
    ap_params = dataclasses.replace(sc.autopilot, lean_thrust_floor_ratio=floor)
    s = hover_state(sc.plant)
    ap = Autopilot(ap_params, sc.plant, s)
    ap.set_target(Target((s[0] + 0.05, s[1], s[2] - 20.0)), 0.0)
    for k in range(500):  # the command filter settles on the desired angle (1 s: its acceleration is limited)
        u1, *_ = ap.update(k * ap.dt_s, s)
    assert u1 < 1.0
    tilt = max(abs(a) for a in ap.last_att_cmd[:2])
    if floor > 0.0:
        assert tilt < 0.75 * sc.autopilot.tilt_max_rad
    else:
        assert tilt == pytest.approx(sc.autopilot.tilt_max_rad, rel=1e-3)
