"""The swing meter (``companion.swing``): a tone at the payload's frequency in the gust-force estimate is a
payload error the Kalman filter hides; a broadband gust force is not. Then its two consumers: the supervisor's
``swing`` input fades the correction, and the two-filter Kalman estimate hands over to its calm filter once the
gust is over instead of keeping the fast filter's hidden error (case 1 at 2.5x its gust, an in-process flight)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.model import SupervisorParams
from companion.supervisor import FrameSignals, Supervisor
from companion.swing import SwingMeter, SwingParams
from mission.simulate import RunSpec, run_one

PERIOD_S = 0.01
OMEGA_RAD_S = math.sqrt(15.0 / 0.44)
"""Case 1's payload: 15 N/m, 0.44 kg."""
STIFFNESS_N_M = 15.0
SETTLE_S = 10.0


def _meter(force_n: np.ndarray) -> SwingMeter:
    m = SwingMeter(SwingParams())
    for k, f in enumerate(force_n):
        m.update(k * PERIOD_S, float(f), OMEGA_RAD_S, STIFFNESS_N_M)
    return m


def test_a_tone_at_the_payload_frequency_reads_as_the_error_it_hides() -> None:
    t = np.arange(0.0, SETTLE_S, PERIOD_S)
    amp_n = 0.9  # a 6 cm payload error on 15 N/m, taken for a gust force
    m = _meter(0.4 + 0.05 * t + amp_n * np.sin(OMEGA_RAD_S * t))  # a static or drifting force is not a swing
    assert m.r2 > 0.99
    assert m.error_m == pytest.approx(amp_n / math.sqrt(2.0) / STIFFNESS_N_M, rel=0.02)
    assert m.tone_n == pytest.approx(amp_n * math.sin(OMEGA_RAD_S * t[-1]), abs=0.02)


def test_a_broadband_gust_force_almost_never_reads_as_a_swing() -> None:
    """Ten minutes of white noise through a first-order low-pass at 2 rad/s (the corner where the synthetic
    force looked most like a tone): 3 N RMS, 0.2 m if it were all payload error."""
    rng = np.random.default_rng(7)
    n = round(600.0 / PERIOD_S)
    a = 2.0 * PERIOD_S
    white = rng.standard_normal(n) * 30.0
    force = np.zeros(n)
    for k in range(1, n):
        force[k] = force[k - 1] + a * (white[k] - force[k - 1])
    m = SwingMeter(SwingParams())
    errors = np.array([m.update(k * PERIOD_S, float(f), OMEGA_RAD_S, STIFFNESS_N_M) for k, f in enumerate(force)])
    assert np.std(force) / STIFFNESS_N_M > 0.15
    assert np.mean(errors > 0.0) < 0.005


def test_a_tone_off_the_payload_frequency_reads_as_nothing() -> None:
    t = np.arange(0.0, SETTLE_S, PERIOD_S)
    assert _meter(0.9 * np.sin(3.0 * OMEGA_RAD_S * t)).error_m == 0.0
    assert _meter(0.9 * np.sin(0.5 * OMEGA_RAD_S * t)).error_m == 0.0


def test_garbage_and_repeats_change_nothing() -> None:
    m = _meter(0.9 * np.sin(OMEGA_RAD_S * np.arange(0.0, SETTLE_S, PERIOD_S)))
    before = m.error_m
    assert before > 0.0
    assert m.update(SETTLE_S, math.nan, OMEGA_RAD_S, STIFFNESS_N_M) == before
    assert m.update(SETTLE_S - 1.0, 5.0, OMEGA_RAD_S, STIFFNESS_N_M) == before  # out of order


def test_a_window_longer_than_the_buffer_keeps_its_newest_samples() -> None:
    m = SwingMeter(SwingParams(window_periods=50.0))  # 54 s at 100 Hz: more samples than the buffer holds
    t = np.arange(0.0, 100.0, PERIOD_S)
    for tk in t:
        m.update(float(tk), 0.9 * math.sin(OMEGA_RAD_S * tk), OMEGA_RAD_S, STIFFNESS_N_M)
    assert len(t) >= 2 * 4096 and m.r2 > 0.99


def test_a_bad_or_far_frame_time_does_not_stop_the_meter() -> None:
    t = np.arange(0.0, SETTLE_S, PERIOD_S)
    m = _meter(0.9 * np.sin(OMEGA_RAD_S * t))
    m.update(math.nan, 1.0, OMEGA_RAD_S, STIFFNESS_N_M)
    m.update(1e6, 1.0, OMEGA_RAD_S, STIFFNESS_N_M)  # a garbage stamp far ahead: the window starts again there
    later = 1e6 + np.arange(PERIOD_S, SETTLE_S, PERIOD_S)
    for tk in later:
        m.update(float(tk), 0.9 * math.sin(OMEGA_RAD_S * tk), OMEGA_RAD_S, STIFFNESS_N_M)
    assert m.r2 > 0.99 and m.error_m > 0.03


def test_a_hidden_swing_fades_the_correction_within_a_second() -> None:
    p = SupervisorParams()
    sup = Supervisor(p)
    ws = [sup.update(k * PERIOD_S, sig=FrameSignals(swing_m=p.swing_bad_m)) for k in range(200)]
    assert ws[0] == 1.0 and min(ws) == 0.0 and ws.index(0.0) * PERIOD_S <= 1.0
    assert sup.health.cause == "swing"


def test_after_a_violent_gust_the_estimate_recovers_and_the_law_pumps_the_payload_less() -> None:
    """Case 1's gust x2.5 (seed 309): without the meter the fast filter's 5-8 cm error outlived the gust by 20 s
    and the law pumped the payload (acceleration 1.15x off); with it the calm filter takes over within seconds
    of the gust's end, and the correction fades while the estimate still carries the hidden error (the payload
    still ends 1.06x off on this seed, from the gust itself)."""
    over = {"gust": {"scale": 2.5 * 1.5}}
    no_meter = {"supervisor": {"swing_ok_m": 100.0, "swing_bad_m": 200.0},
                "kalman": {"swing_in_detector": False, "swing_resync_m": 100.0}}
    runs = {name: run_one(RunSpec("case1", law, 309, keep_log=True, scenario_overrides=over, overrides=ov))
            for name, law, ov in (("off", "off", {}), ("without", "improved", no_meter), ("with", "improved", {}))}

    def late_error_m(r: dict) -> float:
        log = r["log"]
        late = log["frame_t"] >= 55.0  # 10 s after the gust
        return float(np.sqrt(np.mean((log["diag_zp_hat_m"][late] - log["frame_zp"][late]) ** 2)))

    assert late_error_m(runs["without"]) > 0.02
    assert late_error_m(runs["with"]) < 0.3 * late_error_m(runs["without"])
    acc = {k: r["payload_acc_rms_m_s2"] for k, r in runs.items()}
    assert acc["with"] < acc["without"]
