"""The identification's hover look (``IdentifyParams.hover_window_s``): the payload's mass from the first frames,
and the companion starting on it (issue 11: a payload far from the declared one, the take-off flown on it)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.estimators import Estimate
from companion.identify import Identified, PayloadIdentifier
from companion.model import IdentifyParams, NominalModel, load_config
from companion.pipeline import CompanionPipeline
from flightcore.missionfile import load_mission
from flightcore.records import Telemetry
from mission.simulate import RunSpec, run_one
from sitl.params import load_scenario

TRUE_MASS_KG = 0.22
"""Half of case 1's payload (sitl/scenarios/case1.toml: 0.44 kg, as paper_case1 declares it)."""
FRAME_S = 0.01
ACC_BOUND = 1.1
"""Issue 11: the payload's acceleration never above 1.1x off's."""


def _frame(t: float, thrust_n: float, accel_z: float = 9.81) -> Telemetry:
    return Telemetry(t_s=t, pos_m=(0.0, 0.0, 10.0), pos_t_s=t, vel_m_s=(0.0, 0.0, 0.0), vel_t_s=t,
                     att_rad=(0.0, 0.0, 0.0), att_t_s=t, accel_m_s2=(0.0, 0.0, accel_z), accel_t_s=t,
                     thrust_n=thrust_n, thrust_t_s=t)


def _look(declared: NominalModel, pull_n, seconds: float = 0.5) -> PayloadIdentifier:
    """An identifier fed a UAV held still (the IMU reads g) whose thrust carries ``pull_n(t)``."""
    idf = PayloadIdentifier(declared, IdentifyParams())
    g = declared.g_m_s2
    for k in range(round(seconds / FRAME_S)):
        t = k * FRAME_S
        idf.update(_frame(t, declared.uav_mass_kg * g + pull_n(t), g))
    return idf


def test_a_still_hover_gives_the_mass_at_once() -> None:
    declared = NominalModel(payload_mass_kg=0.44)
    idf = _look(declared, lambda t: TRUE_MASS_KG * declared.g_m_s2)
    assert not idf.hover_pending
    res = idf.result()
    assert res is not None
    assert res.mass_kg == pytest.approx(TRUE_MASS_KG, rel=1e-6)
    assert res.mass_rel_std == pytest.approx(IdentifyParams().hover_rel_std)
    # the spring is not seen in a still hover: the declared stiffness stays
    assert res.stiffness_n_m == pytest.approx(declared.stiffness_n_m)


def test_a_ringing_payload_makes_the_hover_look_unsure() -> None:
    """A payload ringing 3 cm on its spring in the window: the look counts it against itself (not applied)."""
    declared = NominalModel(payload_mass_kg=0.44)
    w = math.sqrt(declared.stiffness_n_m / TRUE_MASS_KG)
    idf = _look(declared, lambda t: TRUE_MASS_KG * declared.g_m_s2 + declared.stiffness_n_m * 0.03 * math.cos(w * t))
    res = idf.result()
    assert res is not None and res.mass_rel_std > IdentifyParams().apply_max_rel_std


def test_on_the_ground_there_is_no_hover_look() -> None:
    """Thrust at idle on the ground: the 'pull' is the ground's reaction, negative; nothing is identified."""
    declared = NominalModel(payload_mass_kg=0.44)
    idf = _look(declared, lambda t: -declared.uav_mass_kg * declared.g_m_s2)
    assert not idf.hover_pending and idf.hover is None and idf.result() is None


def test_the_companion_waits_for_the_hover_look_and_starts_on_its_mass() -> None:
    """Declared 0.44 kg, 0.22 kg hanging: the reference unchanged until the look ends, then the estimator and the
    law fly the mass found."""
    sc = load_scenario("case1")
    ref = load_mission(sc.mission).to_trajectory()
    cfg = load_config(sc.vehicle, sc.sensors.profile)
    pipe = CompanionPipeline(cfg, ref, "improved")
    m = cfg.model
    window_s = cfg.identify.hover_window_s
    t = 0.0
    while t < window_s - FRAME_S / 2:
        target = pipe.on_frame(_frame(t, (m.uav_mass_kg + TRUE_MASS_KG) * m.g_m_s2, m.g_m_s2))
        r = ref.sample(t)
        assert target.pos_m == pytest.approx(r.pos) and target.acc_m_s2 == pytest.approx(r.acc)
        assert pipe.estimator.model.payload_mass_kg == m.payload_mass_kg
        t += FRAME_S
    pipe.on_frame(_frame(t + FRAME_S, (m.uav_mass_kg + TRUE_MASS_KG) * m.g_m_s2, m.g_m_s2))
    assert pipe.estimator.model.payload_mass_kg == pytest.approx(TRUE_MASS_KG, rel=1e-3)
    assert pipe.law.m.payload_mass_kg == pytest.approx(TRUE_MASS_KG, rel=1e-3)
    assert pipe.model_updates == 1


def _half_payload(law: str) -> dict:
    return run_one(RunSpec("case1", law, 3, sensors="ideal", keep_log=True,
                           scenario_overrides={"plant": {"payload": {"mass_kg": TRUE_MASS_KG}},
                                               "duration_s": 25.0}))


def _rms_over(log: dict, t0: float, t1: float) -> float:
    t = log["t"]
    sel = (t >= t0) & (t < t1)
    return float(np.sqrt(np.mean(log["azp"][sel] ** 2)))


def test_a_payload_half_the_declared_one_is_not_rung_by_the_take_off() -> None:
    """Case 1 with half its payload, the vehicle file as shipped: the take-off on the declared mass rang the
    payload (10x off's acceleration before the hover); started on the hover look's mass, it is no worse than off
    over the take-off and the hover after it."""
    off, imp = _half_payload("off"), _half_payload("improved")
    for t0, t1 in ((0.0, 17.5), (17.5, 25.0)):
        assert _rms_over(imp["log"], t0, t1) <= ACC_BOUND * _rms_over(off["log"], t0, t1)


def test_an_identified_model_waits_for_calm_air() -> None:
    """A sure identification is not applied while the Kalman filter reads a gust (its static force would be the
    gust's), and is once the air is calm."""
    sc = load_scenario("case1")
    ref = load_mission(sc.mission).to_trajectory()
    cfg = load_config(sc.vehicle, sc.sensors.profile)
    pipe = CompanionPipeline(cfg, ref, "improved")
    m = cfg.model
    sure = Identified(0.8 * m.payload_mass_kg, m.stiffness_n_m, 0.01, 0.01, 100, 0)
    for gust_weight, applied in ((1.0, 0), (0.0, 1)):
        pipe.estimate = Estimate(1.0, 0.0, 0.0, 0.0, 0.0, gust_weight=gust_weight)
        pipe._schedule(sure)
        assert pipe.model_updates == applied
    assert pipe.estimator.model.payload_mass_kg == pytest.approx(0.8 * m.payload_mass_kg)


def test_a_stiffer_spring_is_applied_on_less_evidence_than_a_softer_one() -> None:
    """Realistic profile: a stiffness 12 % off at a 5 % sigma (2.4 sigmas) is applied upwards, not downwards (a
    spring modelled soft is what the law cannot stand)."""
    sc = load_scenario("case1", sensors="realistic")
    ref = load_mission(sc.mission).to_trajectory()
    cfg = load_config(sc.vehicle, "realistic")
    assert cfg.identify.apply_sigmas_stiffer < 2.4 < cfg.identify.apply_sigmas
    m = cfg.model
    for scale, applied in ((1.12, 1), (0.88, 0)):
        pipe = CompanionPipeline(cfg, ref, "improved")
        pipe.estimate = Estimate(1.0, 0.0, 0.0, 0.0, 0.0, gust_weight=0.0)
        pipe._schedule(Identified(m.payload_mass_kg, scale * m.stiffness_n_m, 0.01, 0.05, 500, 0))
        assert pipe.model_updates == applied
        assert pipe.estimator.model.stiffness_n_m == pytest.approx((scale if applied else 1.0) * m.stiffness_n_m)
