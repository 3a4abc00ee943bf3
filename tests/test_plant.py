"""The plant alone: equilibrium, the payload's free oscillation, energy, drag sign, cord slack, limits."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sitl.params import AeroParams, PlantParams, load_scenario
from sitl.plant import (
    IVZ,
    IZ,
    IZP,
    Plant,
    PlantConstants,
    derivative,
    hover_state,
    hover_thrust_n,
    make_rk4,
    mechanical_energy_j,
    rk4_step,
)

NO_DRAG = AeroParams(uav_area_xy_m2=0.0, uav_area_z_m2=0.0, payload_area_xy_m2=0.0, payload_area_z_m2=0.0)


@pytest.fixture(params=["case1", "case2"])
def plant_params(request) -> PlantParams:
    return load_scenario(request.param).plant


def test_hover_equilibrium(plant_params: PlantParams) -> None:
    p = plant_params
    s = hover_state(p, pos_m=(1.0, -2.0, 10.0), yaw_rad=0.3)
    sag = p.payload.mass_kg * p.body.g_m_s2 / p.payload.stiffness_n_m
    assert s[IZP] == pytest.approx(10.0 - p.payload.rest_length_m - sag, abs=1e-12)
    u1 = hover_thrust_n(p)
    assert u1 == pytest.approx((p.body.mass_kg + p.payload.mass_kg) * p.body.g_m_s2)
    d = derivative(PlantConstants.from_params(p), s, u1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert max(abs(v) for v in d) < 1e-12
    # and it stays there for 5 s
    plant = Plant(p, s)
    for _ in range(5000):
        plant.step((u1, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert abs(plant.state[IZ] - 10.0) < 1e-9 and abs(plant.state[IZP] - s[IZP]) < 1e-9


def test_free_payload_frequency_with_uav_held(plant_params: PlantParams) -> None:
    """UAV held (a huge UAV mass): the payload oscillates at sqrt(k_p / m_p) within 1 %."""
    p = dataclasses.replace(
        plant_params, body=dataclasses.replace(plant_params.body, mass_kg=1e12), aero=NO_DRAG
    )
    c = PlantConstants.from_params(p)
    s = hover_state(p, pos_m=(0.0, 0.0, 10.0))
    s[IZP] -= 0.05
    u = (hover_thrust_n(p), 0.0, 0.0, 0.0)
    dt, n = 0.001, 20000
    z = np.empty(n)
    for k in range(n):
        s = rk4_step(c, s, dt, u, (0.0, 0.0, 0.0))
        z[k] = s[IZP]
    dev = z - np.mean(z)
    t = np.arange(1, n + 1) * dt
    up = np.nonzero((dev[:-1] < 0) & (dev[1:] >= 0))[0]
    # sub-sample crossing times by linear interpolation
    tc = t[up] + dt * (-dev[up]) / (dev[up + 1] - dev[up])
    f_measured = (len(tc) - 1) / (tc[-1] - tc[0])
    f_expected = math.sqrt(p.payload.stiffness_n_m / p.payload.mass_kg) / (2 * math.pi)
    assert f_measured == pytest.approx(f_expected, rel=0.01)
    assert 0.5 < f_expected < 2.0  # a soft attachment, as chosen in docs/model.md


def test_energy_conserved_free_undamped() -> None:
    """No inputs, no drag, no damping: kinetic + potential + spring energy constant within 0.1 % over 10 s."""
    p = dataclasses.replace(load_scenario("case1").plant, aero=NO_DRAG)
    c = PlantConstants.from_params(p)
    s = hover_state(p, pos_m=(0.0, 0.0, 10.0))
    s[IZP] -= 0.1
    s[7:14] = [0.5, -0.3, 1.0, 0.8, -0.6, 0.4, -0.5]  # all rates, to exercise the gyroscopic terms
    e0 = mechanical_energy_j(c, s)
    # relative to the kinetic + spring energy, not to m g z, which would hide any drift
    scale = e0 - c.g * (c.m * s[IZ] + c.mp * s[IZP])
    worst = 0.0
    for _ in range(10000):
        s = rk4_step(c, s, 0.001, (0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        worst = max(worst, abs(mechanical_energy_j(c, s) - e0))
    assert worst / scale < 1e-3


def test_upward_gust_lifts_uav_and_drag_opposes_relative_air() -> None:
    p = load_scenario("case1").plant
    c = PlantConstants.from_params(p)
    s = hover_state(p, pos_m=(0.0, 0.0, 10.0))
    u1 = hover_thrust_n(p)
    d_up = derivative(c, s, u1, 0.0, 0.0, 0.0, 0.0, 0.0, 3.0)
    assert d_up[IVZ + 0] > 0.0 and d_up[13] > 0.0  # UAV and payload pushed up by an upward gust
    d_down = derivative(c, s, u1, 0.0, 0.0, 0.0, 0.0, 0.0, -3.0)
    assert d_down[IVZ] < 0.0
    s2 = list(s)
    s2[7] = 2.0  # flying north in still air: drag points south
    assert derivative(c, s2, u1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)[7] < 0.0
    plant = Plant(p, s)
    for _ in range(500):
        plant.step((u1, 0.0, 0.0, 0.0), (0.0, 0.0, 3.0))
    assert plant.state[IZ] > 10.0


def test_cord_cannot_push_and_counts_slack() -> None:
    base = load_scenario("case1").plant
    p = dataclasses.replace(base, payload=dataclasses.replace(base.payload, cord=True), aero=NO_DRAG)
    s = hover_state(p, pos_m=(0.0, 0.0, 10.0))
    s[IZP] += 0.45  # payload lifted above the rest length: the cord is slack, the payload falls freely
    c = PlantConstants.from_params(p)
    d = derivative(c, s, hover_thrust_n(p), 0, 0, 0, 0, 0, 0)
    assert d[13] == pytest.approx(-p.body.g_m_s2)
    plant = Plant(p, s)
    for _ in range(3000):
        plant.step((hover_thrust_n(p), 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert plant.slack_events >= 1


def test_actuator_limits_and_lag() -> None:
    base = load_scenario("case1").plant
    p = dataclasses.replace(base, actuator=dataclasses.replace(base.actuator, lag_s=0.05))
    plant = Plant(p, hover_state(p))
    assert plant.saturate((1e6, 1e6, -1e6, 1e6)) == (
        p.actuator.thrust_max_n,
        p.actuator.torque_max_rp_n_m,
        -p.actuator.torque_max_rp_n_m,
        p.actuator.torque_max_yaw_n_m,
    )
    u0 = plant.u_act[0]
    plant.step((u0 + 10.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    # one 1 ms step of a 50 ms lag moves 2 % of the way
    assert plant.u_act[0] - u0 == pytest.approx(10.0 * (1 - math.exp(-0.001 / 0.05)), rel=1e-9)


@pytest.mark.parametrize("cord", [False, True])
def test_fused_rk4_matches_the_generic_step(plant_params: PlantParams, cord: bool) -> None:
    """The plant's fast RK4 is the generic RK4 of ``derivative``: same state to rounding, over random states."""
    pp = dataclasses.replace(plant_params, payload=dataclasses.replace(plant_params.payload, cord=cord))
    c = PlantConstants.from_params(pp)
    fused = make_rk4(c)
    rng = np.random.default_rng(3)
    for _ in range(200):
        s = list(rng.normal(0.0, 0.4, 14))
        s[IZ] = 10.0 + s[IZ]
        s[IZP] = s[IZ] - c.lb - rng.uniform(-0.1, 0.3)  # slack and taut cords both occur
        u = (hover_thrust_n(pp) + rng.normal(0, 3), *rng.normal(0, 0.05, 3))
        w = tuple(rng.normal(0, 3, 3))
        ref = rk4_step(c, s, pp.dt_s, u, w)
        got = fused(s, pp.dt_s, *u, *w)
        assert np.allclose(got, ref, rtol=1e-12, atol=1e-12)
