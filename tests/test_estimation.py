"""Estimators and laws: accuracy against truth, convergence, the paper's law as written, and the limits."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.kalman import PayloadKalman
from companion.laws import CorrectionLimiter, PaperLaw
from companion.model import LawParams, load_config
from companion.observer import ReducedOrderObserver, observer_gain
from companion.pipeline import CompanionPipeline
from flightcore.missionfile import load_mission
from flightcore.trajectory import RefSample
from mission.metrics import metrics_from_log
from mission.simulate import RunSpec, run_one
from sitl.params import load_scenario
from sitl.sim import run

GUST_MARGIN_S = 2.0


def _errors_in_and_out_of_gust(log) -> tuple[float, float]:
    sc = log.scenario
    t = log["frame_t"]
    e = log["diag_zp_hat_m"] - log["frame_zp"]
    inside = (t >= sc.gust.t_on_s) & (t <= sc.gust.t_off_s + GUST_MARGIN_S)
    ok = np.isfinite(e)
    rms = lambda x: float(np.sqrt(np.mean(x**2)))  # noqa: E731
    return rms(e[ok & ~inside]), rms(e[ok & inside])


@pytest.fixture(scope="module")
def case1_runs():
    """One case-1 flight (ideal sensors) per estimator with the improved law, shared by several tests."""
    sc = load_scenario("case1")
    ref = load_mission(sc.mission).to_trajectory()
    cfg = load_config("paper_case1", sensors="ideal")
    logs = {}
    for est in ("kalman", "observer"):
        logs[est] = run(sc, ref, seed=1, companion=CompanionPipeline(cfg, ref, "off", est))
    return logs


def test_kalman_accuracy_in_and_out_of_gust(case1_runs) -> None:
    out, inside = _errors_in_and_out_of_gust(case1_runs["kalman"])
    assert out <= 0.003
    assert inside <= 0.02


def test_two_filters_hand_over_in_and_out_of_the_gust(case1_runs) -> None:
    """The Kalman estimate is the fast (gust) filter's inside the gust and the calm filter's well outside it."""
    log = case1_runs["kalman"]
    g, t, w = log.scenario.gust, log["frame_t"], log["diag_gust_weight"]
    assert np.mean(w[(t > g.t_on_s + 1.0) & (t < g.t_off_s)]) > 0.6  # seed 1: a mild gust
    assert np.max(w[t < g.t_on_s]) < 0.05 and np.max(w[t > g.t_off_s + 15.0]) < 0.05


def test_one_filter_without_a_calm_intensity() -> None:
    cfg = load_config("paper_case1", sensors="ideal")
    assert PayloadKalman(cfg.model, cfg.kalman).bank.size == 2
    single = PayloadKalman(cfg.model, load_config("paper_case1", sensors="realistic").kalman)
    assert single.bank.size == 1 and single.gust_weight == 1.0


def test_paper_observer_is_exact_outside_the_gust_and_biased_inside(case1_runs) -> None:
    """The RDO has no model of the gust force on the UAV: it reads it as spring force (docs/estimation.md)."""
    out, inside = _errors_in_and_out_of_gust(case1_runs["observer"])
    assert out <= 0.003
    k_out, k_in = _errors_in_and_out_of_gust(case1_runs["kalman"])
    assert inside > k_in  # what the extended state buys


def test_observer_gain_places_well_damped_poles() -> None:
    cfg = load_config("paper_case1")
    obs = ReducedOrderObserver(cfg.model, cfg.observer)
    assert np.all(obs.poles.real < -5.0)
    zeta = -obs.poles.real / np.abs(obs.poles)
    assert np.all(zeta > 0.5)
    # only the vz column of L is non-zero: the 12-output observer reduces exactly to the vertical channel
    assert np.allclose(observer_gain(cfg.model, cfg.observer)[:, 1], 0.0)


@pytest.mark.parametrize(("kind", "settled_s"), [("kalman", 18.0), ("observer", 8.0)])
def test_converges_from_a_wrong_initial_estimate(kind: str, settled_s: float) -> None:
    """From 0.15 m off, in calm air. The two-filter Kalman estimator's fast filter reads the error as a gust
    force swinging at the payload's frequency; the swing meter (``companion.swing``) finds that tone and takes it
    out of the gust detector, so the calm filter, which reads the swing as the payload, takes over (measured:
    under 3 mm after 15.5 s, 1 mm after 20 s; without the meter 36.5 s and 46 s)."""
    sc = load_scenario("case1")
    sc = dataclasses.replace(sc, gust=dataclasses.replace(sc.gust, enabled=False))
    ref = load_mission(sc.mission).to_trajectory()
    cfg = load_config("paper_case1", sensors="ideal")
    pipe = CompanionPipeline(cfg, ref, "off", kind, initial_zp_offset_m=0.15)
    log = run(sc, ref, seed=1, companion=pipe, duration_s=settled_s + 4.0)
    e = np.abs(log["diag_zp_hat_m"] - log["frame_zp"])
    t = log["frame_t"]
    assert e[0] > 0.05  # it really started wrong (0.15 m, already partly corrected by the first update)
    assert np.max(e[t > settled_s]) < 0.003
    assert np.max(e[t > settled_s]) < 0.1 * e[0]


def test_kalman_beats_observer_with_realistic_sensors() -> None:
    recs = {
        est: run_one(RunSpec("case1", "off", 2, sensors="realistic", estimator=est))
        for est in ("kalman", "observer")
    }
    assert recs["kalman"]["observer_rms_m"] < recs["observer"]["observer_rms_m"]


def test_kalman_handles_out_of_order_and_missing_samples() -> None:
    cfg = load_config("paper_case1", sensors="ideal")
    kf = PayloadKalman(cfg.model, cfg.kalman)
    from flightcore.records import Telemetry

    m = cfg.model
    hang = -m.rest_length_m - m.sag_m
    g = m.g_m_s2
    base = dict(
        pos_m=(0.0, 0.0, 0.0), vel_m_s=(0.0, 0.0, 0.0), accel_m_s2=(0.0, 0.0, g), thrust_n=m.total_mass_kg * g
    )
    t_samples = [0.0, 0.01, 0.03, 0.02, 0.05]  # 0.04 missing, 0.02 arrives after 0.03
    for ts in t_samples:
        est = kf.update(
            Telemetry(t_s=ts + 0.01, pos_t_s=ts, vel_t_s=ts, accel_t_s=ts, thrust_t_s=ts, att_t_s=ts, **base)
        )
        assert est is not None and math.isfinite(est.zp_m)
    assert kf.late_samples >= 1
    assert est.zp_m == pytest.approx(hang, abs=1e-3)


def test_kalman_restarts_on_a_jump_in_time() -> None:
    """A sample far in the future (garbage, a reboot's clock) restarts the filter without overflow, and so does the
    next real one, far in the past of it: the estimate is finite throughout and back on the hanging position."""
    import warnings

    from flightcore.records import Telemetry

    cfg = load_config("paper_case1", sensors="ideal")
    kf = PayloadKalman(cfg.model, cfg.kalman)
    m, g = cfg.model, cfg.model.g_m_s2
    base = dict(
        pos_m=(0.0, 0.0, 0.0), vel_m_s=(0.0, 0.0, 0.0), accel_m_s2=(0.0, 0.0, g), thrust_n=m.total_mass_kg * g
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for ts in [0.0, 0.01, 4.0e6, 0.02, 0.03]:
            est = kf.update(
                Telemetry(t_s=ts, pos_t_s=ts, vel_t_s=ts, accel_t_s=ts, thrust_t_s=ts, att_t_s=ts, **base)
            )
            assert est is not None and math.isfinite(est.zp_m) and math.isfinite(est.gust_force_n)
    assert kf.restarts == 2
    assert est.zp_m == pytest.approx(-m.rest_length_m - m.sag_m, abs=1e-3)


def test_paper_law_as_written() -> None:
    cfg = load_config("paper_case1")
    law = PaperLaw(cfg.model, cfg.law)
    from companion.estimators import Estimate

    ref = RefSample((0.0, 0.0, 10.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0, 0)
    est = Estimate(0.0, zp_m=10.0 - 0.2 - 0.3, vzp_m_s=0.0, z_m=10.0, vz_m_s=0.0)
    tgt = law.target(0.0, ref, est)
    # d_est = z_p_hat - (z_d - l_b) = -0.3: the setpoint rises by gamma * 0.3
    assert law.d_est_m == pytest.approx(-0.3)
    assert tgt.pos_m[2] == pytest.approx(10.0 + 0.2 * 0.3)
    assert tgt.vel_m_s == (0.0, 0.0, 0.0) and tgt.acc_m_s2 == (0.0, 0.0, 0.0)


def test_correction_limiter_bounds_magnitude_and_rate() -> None:
    p = LawParams(max_dz_m=0.1, max_dz_rate_m_s=1.0, max_dvz_m_s=0.5, max_daz_m_s2=2.0)
    lim = CorrectionLimiter(p)
    assert lim(0.0, 5.0, -5.0, 50.0) == (0.1, -0.5, 2.0)  # first call: magnitude only
    dz, _, _ = lim(0.01, -5.0, 0.0, 0.0)
    assert dz == pytest.approx(0.1 - 0.01)  # at most 1 m/s of change


@pytest.mark.parametrize("name", ["case1", "case2"])
def test_improved_beats_off_on_iae_dyn(name: str) -> None:
    off = run_one(RunSpec(name, "off", 1))
    imp = run_one(RunSpec(name, "improved", 1))
    assert imp["iae_dyn_m_s"] < 0.35 * off["iae_dyn_m_s"]
    assert imp["peak_dyn_m"] < off["peak_dyn_m"]
    assert imp["uav_track_rms_m"] <= 2.0 * off["uav_track_rms_m"]
    assert imp["payload_acc_rms_m_s2"] < 0.9 * off["payload_acc_rms_m_s2"]


def test_case2_realistic_holds_the_uav_through_an_updraft_stronger_than_its_weight() -> None:
    """Case 2's seed 0 updraft outweighs the vehicle; with noisy telemetry only the companion's own light height
    loop keeps the UAV, and with it the payload, near the path. The loop is scheduled on the UAV's height error
    against its position noise (``track_snr``), not set per vehicle or gust: without it 0.86 of off."""
    off = run_one(RunSpec("case2", "off", 0, sensors="realistic"))
    imp = run_one(RunSpec("case2", "improved", 0, sensors="realistic"))
    assert imp["iae_dyn_m_s"] < 0.4 * off["iae_dyn_m_s"]  # 0.86 without the loop
    assert imp["uav_track_rms_m"] < 0.5 * off["uav_track_rms_m"]


@pytest.mark.parametrize(
    ("name", "corners", "iae_ratio"), [("case1", ((1.2, 0.8), (0.8, 1.2)), 1.0), ("case2", ((1.2, 0.8),), 0.6)]
)
def test_improved_is_stable_with_a_mismatched_model(
    name: str, corners: tuple[tuple[float, float], ...], iae_ratio: float
) -> None:
    """The companion's nominal k_p and m_p 20 % off the plant's: still stable and still better than off.

    Case 2 with m_p x 1.2, k_p x 0.8 is the hard corner: its payload rings faster than the companion believes,
    and a too-fast gust-force state reads that ringing as gust (the payload then shook at 13 m/s^2 RMS)."""
    off = run_one(RunSpec(name, "off", 1))
    for mass, stiff in corners:
        rec = run_one(RunSpec(name, "improved", 1, model_mass_scale=mass, model_stiffness_scale=stiff))
        assert math.isfinite(rec["iae_dyn_m_s"]) and rec["uav_track_rms_m"] < 0.1
        assert rec["iae_dyn_m_s"] < iae_ratio * off["iae_dyn_m_s"]
        assert rec["payload_acc_rms_m_s2"] < 2.0 * off["payload_acc_rms_m_s2"]


def test_metrics_from_truth_only(case1_runs) -> None:
    m = metrics_from_log(case1_runs["kalman"])
    sc = case1_runs["kalman"].scenario
    # the printed index carries the static sag for the whole flight; the dynamic one does not
    assert m.iae_lit_m_s > 0.8 * sc.sag_m * sc.duration_s
    assert m.iae_dyn_m_s < 0.1 * m.iae_lit_m_s


@pytest.mark.parametrize("kind", ["kalman", "observer"])
def test_non_finite_samples_are_skipped_not_ingested(kind: str) -> None:
    """A garbage frame (inf attitude, NaN acceleration) gives no estimate and leaves the filter as it was."""
    from flightcore.records import Telemetry

    cfg = load_config("paper_case1", sensors="ideal")
    est_obj = (
        PayloadKalman(cfg.model, cfg.kalman) if kind == "kalman" else ReducedOrderObserver(cfg.model, cfg.observer)
    )
    m = cfg.model
    g = m.g_m_s2
    base = dict(pos_m=(0.0, 0.0, 0.0), vel_m_s=(0.0, 0.0, 0.0), thrust_n=m.total_mass_kg * g)
    good = dict(att_rad=(0.0, 0.0, 0.0), accel_m_s2=(0.0, 0.0, g))
    bad = [dict(att_rad=(math.inf, 0.0, 0.0), accel_m_s2=(0.0, 0.0, g)),
           dict(att_rad=(0.0, 0.0, 0.0), accel_m_s2=(0.0, math.nan, g))]
    for k in range(12):
        ts = 0.01 * k
        fields = bad[k % 2] if k in (4, 5, 9) else good
        tel = Telemetry(t_s=ts, pos_t_s=ts, vel_t_s=ts, accel_t_s=ts, thrust_t_s=ts, att_t_s=ts, **base, **fields)
        est = est_obj.update(tel)
        if fields is good:
            assert est is not None and math.isfinite(est.zp_m)
        else:
            assert est is None
    assert est.zp_m == pytest.approx(-m.rest_length_m - m.sag_m, abs=1e-3)


def test_noise_gate_closes_in_calm_air_and_opens_in_a_gust() -> None:
    """The improved law's gate: ~0 for a calm-air force estimate of 0.1 N, ~1 within a frame of a 5 N gust, and it
    closes again over its release time; without a gate it is always 1."""
    from companion.laws import ImprovedLaw

    cfg = load_config("paper_case1", sensors="realistic")
    p = cfg.law
    law = ImprovedLaw(cfg.model, p, load_mission("five_stage.waypoints").to_trajectory())
    dt = 0.02
    calm = [law.gate(0.1 * (-1) ** k, dt) for k in range(100)]
    assert max(calm) < 0.01
    assert law.gate(5.0, dt) > 0.9
    after = [law.gate(0.0, dt) for _ in range(round(5 * p.gate_release_s / dt))]
    assert after[0] > 0.9 and after[-1] < 0.01
    ungated = ImprovedLaw(cfg.model, load_config("paper_case1", sensors="ideal").law, law.reference)
    assert ungated.gate(0.0, dt) == 1.0


def test_after_an_updraft_that_outweighs_the_vehicle_the_payload_calms_as_fast_as_off() -> None:
    """Case 2 seed 203: a 36 N updraft lifts the vehicle 10 m with the thrust at its floor (54.7-57.5 s). Once
    the gust has gone (60 s), the gust detector lets go within a few release times and the calm filter pins the
    payload: its acceleration is below off's from 66 s on. Before, the detector's washout had learnt part of the
    updraft as static mismatch and read its absence as a gust of the other sign for 10 s, during which the law,
    on the fast filter's estimate, kept the payload ringing (RMS 1.0 m/s^2 at 66-70 s against off's 0.5). The calm
    filter's gust-force intensity (500, for gusts below the detector) pins it less tightly than the 20 it had:
    66-74 s at 0.94x off's (0.61x with 20; the whole flight's acceleration 0.80x off's with either)."""
    off, imp = (run_one(RunSpec("case2", law, 203, sensors="ideal", keep_log=True)) for law in ("off", "improved"))
    log = imp["log"]
    ft, w = log["frame_t"], log["diag_gust_weight"]
    assert np.mean(w[(ft >= 66.0) & (ft < 68.0)]) < 0.4  # 0.8 before

    def rms_after(rec: dict) -> float:
        t, a = rec["log"]["t"], rec["log"]["azp"]
        return float(np.sqrt(np.mean(a[(t >= 66.0) & (t < 74.0)] ** 2)))

    assert rms_after(imp) < 0.95 * rms_after(off)


def test_realistic_filter_estimates_the_accelerometer_bias() -> None:
    """A vehicle hovering still, its payload at rest, seen through a biased, noisy 50 Hz IMU (the realistic
    profile's 0.02 m/s^2, 0.03 m/s^2 noise) and noisy position and velocity: the filter learns the bias, so the
    UAV's estimated velocity and the gust force are unbiased (without the bias state, ~8 mm/s and ~m b = 0.044 N)."""
    from flightcore.records import Telemetry

    cfg = load_config("paper_case1", sensors="realistic")
    assert cfg.kalman.accel_bias_std_m_s2 > 0.0
    kf = PayloadKalman(cfg.model, cfg.kalman)
    m, g = cfg.model, cfg.model.g_m_s2
    bias, rate_hz, latency_s = 0.02, 50.0, 0.01
    rng = np.random.default_rng(7)
    vz, force = [], []
    for k in range(int(60.0 * rate_hz)):
        ts = k / rate_hz
        noise = rng.standard_normal(3)
        tel = Telemetry(t_s=ts + latency_s, pos_m=(0.0, 0.0, 10.0 + 0.02 * noise[0]), pos_t_s=ts,
                        vel_m_s=(0.0, 0.0, 0.03 * noise[1]), vel_t_s=ts, att_t_s=ts,
                        accel_m_s2=(bias, bias, g + bias + 0.03 * noise[2]), accel_t_s=ts,
                        thrust_n=m.total_mass_kg * g, thrust_t_s=ts)
        est = kf.update(tel)
        if ts > 30.0:
            vz.append(est.vz_m_s)
            force.append(est.gust_force_n)
    assert kf.bank.x[0, -1] == pytest.approx(bias, abs=0.005)
    assert abs(np.mean(vz)) < 0.002
    assert abs(np.mean(force)) < 0.015


class _Climb:
    """A reference climbing at a constant rate (no acceleration, jerk or snap)."""

    vz_m_s = 1.5

    def sample(self, t_s: float) -> RefSample:
        return RefSample((0.0, 0.0, 5.0 + self.vz_m_s * t_s), (0.0, 0.0, self.vz_m_s), (0.0, 0.0, 0.0), 0.0, 0.0, 0)


def test_improved_law_feeds_the_climbs_drag_forward_outside_the_noise_gate() -> None:
    """In calm air (no gust force: the realistic noise gate shut) the acceleration target still carries both
    bodies' still-air drag at the reference's climb rate, (k_u + k_p) v|v| / m~: the autopilot has no drag model."""
    from companion.estimators import Estimate
    from companion.laws import ImprovedLaw, flat_uav_offset

    cfg = load_config("paper_case1", sensors="realistic")
    m, ref_fn = cfg.model, _Climb()
    law = ImprovedLaw(m, cfg.law, ref_fn, cfg.kalman.pos_std_m)
    ref = ref_fn.sample(1.0)
    vz = ref_fn.vz_m_s
    dz_ref = flat_uav_offset(m, vz, 0.0, 0.0, 0.0)[0]
    z = ref.pos[2] + dz_ref
    est = Estimate(1.0, zp_m=z - m.rest_length_m - m.sag_m, vzp_m_s=vz, z_m=z, vz_m_s=vz,
                   spring_force_n=m.payload_mass_kg * m.g_m_s2)
    tgt = law.target(1.0, ref, est)
    kd_u, kd_p = m.drag_k
    expected = (kd_u + kd_p) * vz * vz / m.total_mass_kg
    assert expected > 0.1  # m/s^2: what the autopilot would otherwise lag on
    assert tgt.acc_m_s2[2] == pytest.approx(expected, rel=1e-6)
    assert tgt.pos_m[2] == pytest.approx(z, abs=1e-9)


def test_washout_lengthens_once_the_mass_is_confirmed() -> None:
    """With realistic sensors the force estimate's washout is 5 s until the identification knows the mass, then
    ``confirmed_washout_s``; with ideal sensors it stays."""
    from companion.laws import ImprovedLaw

    for sensors, after in (("realistic", 30.0), ("ideal", 5.0)):
        cfg = load_config("paper_case1", sensors=sensors)
        law = ImprovedLaw(cfg.model, cfg.law, _Climb(), cfg.kalman.pos_std_m)
        assert law.f_washout.tau_s == law.comp_washout.tau_s == cfg.law.washout_s == 5.0
        law.model_confirmed()
        assert law.f_washout.tau_s == law.comp_washout.tau_s == after
