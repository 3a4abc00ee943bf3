"""Online identification of the payload (``companion.identify``) and its use by the companion (scheduling)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.identify import PayloadIdentifier, net_force
from companion.model import IdentifyParams, NominalModel
from flightcore.records import Telemetry
from mission.simulate import RunSpec, run_one

TRUE_MASS_KG, TRUE_STIFFNESS_N_M = 0.44, 15.0
"""Case 1's payload (sitl/scenarios/case1.toml)."""
MODEL_ERROR_ACC_BOUND = 1.1
"""Issue 11: with a wrong declaration, the payload's acceleration never above 1.1x off's."""
NOISY_ACCEL_STD_M_S2 = 0.03
"""The realistic profile's IMU noise (sitl/scenarios/sensor_profiles.toml)."""


def _frame(t: float, thrust_n: float, accel_z: float) -> Telemetry:
    return Telemetry(t_s=t, pos_m=(0.0, 0.0, 10.0), pos_t_s=t, vel_m_s=(0.0, 0.0, 0.0), vel_t_s=t,
                     att_rad=(0.0, 0.0, 0.0), att_t_s=t, accel_m_s2=(0.0, 0.0, accel_z), accel_t_s=t,
                     thrust_n=thrust_n, thrust_t_s=t)


def test_net_force_is_the_pull_of_a_payload_at_rest() -> None:
    m = NominalModel()
    g = m.g_m_s2
    n, a_g = net_force(_frame(1.0, (m.uav_mass_kg + 0.5) * g, g), m)
    assert n == pytest.approx(0.5 * g) and a_g == pytest.approx(g)


def test_a_payload_ringing_on_its_spring_is_identified_from_a_wrong_declaration() -> None:
    """Frames of a UAV held still (a = 0) while its payload rings: the pull is m g + k A cos(w t)."""
    w = math.sqrt(TRUE_STIFFNESS_N_M / TRUE_MASS_KG)
    declared = NominalModel(payload_mass_kg=TRUE_MASS_KG * 1.3, stiffness_n_m=TRUE_STIFFNESS_N_M * 0.7)
    idf = PayloadIdentifier(declared, IdentifyParams(enabled=True))
    g = declared.g_m_s2
    for k in range(3000):  # 30 s at 100 Hz
        t = k * 0.01
        # payload z_p = -l - sag + A cos(w t): the pull k (z - z_p - l) with the UAV fixed, its a_z = 0
        pull = TRUE_MASS_KG * g + TRUE_STIFFNESS_N_M * 0.02 * math.cos(w * t) * -1.0
        # the UAV is held still by a thrust that carries the pull (the IMU reads g: a_z = 0)
        idf.update(_frame(t, declared.uav_mass_kg * g + pull, g))
    res = idf.result()
    assert res is not None
    assert res.mass_kg == pytest.approx(TRUE_MASS_KG, rel=0.01)
    # the UAV does not move: the spring shows only through the pull's own ringing, which fixes w^2 = k / m_p
    assert res.stiffness_n_m == pytest.approx(TRUE_STIFFNESS_N_M, rel=0.03)
    assert res.stiffness_rel_std < 0.05


def _flight(mass_scale: float, stiffness_scale: float, identify: bool, law: str = "improved") -> dict:
    return run_one(RunSpec(scenario="case1", law=law, seed=7, model_mass_scale=mass_scale,
                           model_stiffness_scale=stiffness_scale, overrides={"identify": {"enabled": identify}},
                           scenario_overrides={"duration_s": 50.0}, keep_log=True))


def test_identification_converges_in_flight_on_a_wrong_declared_payload() -> None:
    """Case 1 declared 30 % heavy and 30 % soft: by the gust (t = 30 s) the companion flies the true payload."""
    r = _flight(1.3, 0.7, identify=True)
    log = r["log"]
    t = log["frame_t"]
    at_gust = int(np.searchsorted(t, 30.0))
    assert log["diag_id_mass_kg"][at_gust] == pytest.approx(TRUE_MASS_KG, rel=0.03)
    assert log["diag_id_stiffness_n_m"][at_gust] == pytest.approx(TRUE_STIFFNESS_N_M, rel=0.05)
    # and it pays: without identification the same declaration makes the payload swing far more than with it
    blind = _flight(1.3, 0.7, identify=False)
    assert r["iae_dyn_m_s"] < 0.5 * blind["iae_dyn_m_s"]
    assert r["payload_acc_rms_m_s2"] < blind["payload_acc_rms_m_s2"]


def test_identification_leaves_an_exact_declaration_alone() -> None:
    """Declared exactly: the identified payload stays within the scheduling threshold, so nothing changes."""
    with_id, without = _flight(1.0, 1.0, identify=True), _flight(1.0, 1.0, identify=False)
    assert with_id["iae_dyn_m_s"] == pytest.approx(without["iae_dyn_m_s"], rel=0.05)


def test_noise_alone_does_not_move_the_spring() -> None:
    """A UAV hovering still, its IMU's vertical acceleration with white noise of 0.03 m/s^2 at 50 Hz (the realistic
    profile), nothing ringing: the noise enters both sides of the spring's regression. Uncompensated it pulled the
    fit to 28 N/m for 15 with a 7 % confidence; compensated (the profile declares the noise) it stays at the
    declared value and says it has learnt nothing."""
    declared = NominalModel(payload_mass_kg=0.275, stiffness_n_m=TRUE_STIFFNESS_N_M)
    idf = PayloadIdentifier(declared, IdentifyParams(accel_noise_std_m_s2=NOISY_ACCEL_STD_M_S2))
    rng = np.random.default_rng(1)
    g = declared.g_m_s2
    for k in range(2500):  # 50 s at 50 Hz
        accel = g + NOISY_ACCEL_STD_M_S2 * rng.standard_normal()
        idf.update(_frame(k * 0.02, (declared.uav_mass_kg + declared.payload_mass_kg) * g, accel))
    res = idf.result()
    assert res is not None
    assert res.mass_kg == pytest.approx(0.275, rel=0.02)  # the pull's mean is the weight
    assert res.stiffness_n_m == pytest.approx(TRUE_STIFFNESS_N_M, rel=0.05)
    assert res.stiffness_rel_std > IdentifyParams().stiffness_rel_std  # no better than the declaration


def test_identification_with_noisy_telemetry_and_the_excitation() -> None:
    """Realistic sensors, case 2 declared 10 % heavy and 29 % soft (the draw that was worst on held-out seed 111),
    the excitation burst on (``identify_excitation``): the pull's mean gives the mass in calm air and the burst's
    ringing the spring, so by the gust the companion flies a payload within a few per cent of the true one. Without
    the burst calm air shows no spring above the noise (the payload ended ten times as shaken as off)."""
    spec = {"scenario": "case2", "seed": 111, "sensors": "realistic"}
    off = run_one(RunSpec(law="off", **spec))
    r = run_one(RunSpec(law="improved", model_mass_scale=1.098, model_stiffness_scale=0.708, keep_log=True,
                        tuning="identify_excitation", **spec))
    log = r["log"]
    at_gust = int(np.searchsorted(log["frame_t"], 30.0))
    assert log["diag_id_mass_kg"][at_gust] == pytest.approx(0.275, rel=0.05)
    assert log["diag_id_stiffness_n_m"][at_gust] == pytest.approx(TRUE_STIFFNESS_N_M, rel=0.10)
    assert r["iae_dyn_m_s"] < 0.5 * off["iae_dyn_m_s"]
    assert r["payload_acc_rms_m_s2"] < MODEL_ERROR_ACC_BOUND * off["payload_acc_rms_m_s2"]
