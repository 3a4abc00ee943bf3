"""The supervisor fades the correction when frames come late, in bursts or not at all, or when the companion
itself is starved; the pure function, then the pipeline (a real companion SIGSTOPped in flight:
``tests/test_starvation.py``)."""

from __future__ import annotations

import math

import pytest

from companion.identify import Identified
from companion.model import LawParams, NominalModel, SupervisorParams, load_config
from companion.pipeline import CompanionPipeline, faded
from companion.supervisor import FrameSignals, Supervisor, model_mismatch, ramp_health
from flightcore.missionfile import load_mission
from flightcore.records import Telemetry
from flightcore.trajectory import RefSample

PERIOD_S = 0.01
P = SupervisorParams()
STOP_S = 0.2
"""The issue's starvation: a SIGSTOP of 200 ms every second."""


def _feed(sup: Supervisor, t0: float, n: int, delay_of=lambda k: 0.0, lag_s: float = 0.0) -> list[float]:  # noqa: ANN001
    return [sup.update(t0 + k * PERIOD_S, t0 + k * PERIOD_S + delay_of(k), lag_s) for k in range(n)]


def test_ramp() -> None:
    assert ramp_health(0.001, 0.005, 0.02) == 1.0 and ramp_health(0.03, 0.005, 0.02) == 0.0
    assert ramp_health(0.0125, 0.005, 0.02) == pytest.approx(0.5)


def test_frames_on_time_keep_the_whole_correction() -> None:
    sup = Supervisor(P)
    assert set(_feed(sup, 0.0, 2000, delay_of=lambda k: 0.0123)) == {1.0}  # a fixed latency is not a fault


def test_a_stall_fades_the_correction_within_a_second_and_it_comes_back() -> None:
    sup = Supervisor(P)
    _feed(sup, 0.0, 500)
    # a 200 ms stall: 20 frames read at once, the first 200 ms late
    stalled = _feed(sup, 5.0, 20, delay_of=lambda k: STOP_S - k * PERIOD_S)
    after = _feed(sup, 5.2, 100)  # 1 s on time again (the peak is held that long)
    assert stalled[0] < 1.0 and min(after) == 0.0
    n_down = next(k for k, w in enumerate(stalled + after) if w == 0.0)
    assert n_down * PERIOD_S <= 1.0  # within a second
    back = _feed(sup, 6.2, round((P.fade_up_s + P.peak_window_s) / PERIOD_S) + 1)
    assert back[-1] == 1.0 and all(b >= a for a, b in zip(back, back[1:], strict=False))  # a monotone return


def test_jitter_beyond_the_bound_keeps_it_off_and_lost_frames_fade_it() -> None:
    jit = Supervisor(P)
    ws = _feed(jit, 0.0, 1000, delay_of=lambda k: (k * 7919 % 100) / 100 * 0.025)  # 0-25 ms of jitter
    assert max(ws[200:]) == 0.0
    gaps = Supervisor(P)
    _feed(gaps, 0.0, 100)
    t, ws = 1.0, []
    for _ in range(50):  # bursts of 8 lost frames
        ws.append(gaps.update(t, None))
        t += 8 * PERIOD_S
    assert min(ws) == 0.0
    lag = Supervisor(P)
    assert _feed(lag, 0.0, 200, lag_s=0.05)[-1] == 0.0  # a starved companion: 50 ms from arrival to send


def test_repeated_or_out_of_order_frames_change_nothing() -> None:
    sup = Supervisor(P)
    _feed(sup, 0.0, 100)
    w = sup.weight
    assert sup.update(0.5, 100.0) == w and sup.update(0.99, 0.99) == w


def _feed_sig(sup: Supervisor, t0: float, n: int, sig_of) -> list[float]:  # noqa: ANN001
    return [sup.update(t0 + k * PERIOD_S, None, 0.0, sig_of(k)) for k in range(n)]


def _fades_within_a_second(ws: list[float]) -> bool:
    return 0.0 in ws and ws.index(0.0) * PERIOD_S <= 1.0 and all(b <= a for a, b in zip(ws, ws[1:], strict=False))


def test_frames_out_of_order_fade_it_and_their_feed_forward_is_dropped() -> None:
    sup = Supervisor(P)
    _feed(sup, 0.0, 300)
    ws = []
    for k in range(200):  # every tenth frame arrives again after a newer one (a reordering link)
        t = 3.0 + k * PERIOD_S
        ws.append(sup.update(t, None))
        if k % 10 == 0:
            sup.update(t - 2 * PERIOD_S, None)
            assert sup.feed_forward == 0.0
    assert sup.health is not None and sup.health.cause == "order" and min(ws) < 0.5


def test_old_samples_fade_it_and_drop_the_feed_forward_at_once() -> None:
    sup = Supervisor(P)
    _feed(sup, 0.0, 300)
    ws = _feed_sig(sup, 3.0, 100, lambda k: FrameSignals(sample_age_s=0.3))  # positions 300 ms old
    assert _fades_within_a_second(ws) and sup.feed_forward == 0.0 and sup.health.cause == "age"
    # the weight is rate-limited, the feed-forward is the frame's own: the first stale frame has none
    sup2 = Supervisor(P)
    _feed(sup2, 0.0, 300)
    assert sup2.update(3.0, None, 0.0, FrameSignals(sample_age_s=0.3)) > 0.9 and sup2.feed_forward == 0.0


def test_inconsistent_innovations_fade_it_and_it_comes_back() -> None:
    sup = Supervisor(P)
    _feed_sig(sup, 0.0, 300, lambda k: FrameSignals(nis=5.0))
    ws = _feed_sig(sup, 3.0, 200, lambda k: FrameSignals(nis=3.0 * P.nis_bad))
    assert _fades_within_a_second(ws) and sup.health.cause == "nis"
    back = _feed_sig(sup, 5.0, round((P.fade_up_s + P.nis_window_s) / PERIOD_S) + 1, lambda k: FrameSignals(nis=5.0))
    assert back[-1] == 1.0
    single = Supervisor(P)  # one wild frame in a consistent filter is not inconsistency
    ws = _feed_sig(single, 0.0, 300, lambda k: FrameSignals(nis=1e6 if k == 150 else 5.0))
    assert min(ws) == 1.0


def test_a_correction_pinned_at_its_limit_fades_it() -> None:
    law = LawParams()
    sup = Supervisor(P, law)
    ws = _feed_sig(sup, 0.0, 100, lambda k: FrameSignals(correction=(0.01 * math.sin(k / 10), 0.0, 0.0)))
    assert min(ws) == 1.0
    at_acc = _feed_sig(sup, 1.0, 300, lambda k: FrameSignals(correction=(0.0, 0.0, law.max_daz_m_s2)))
    assert min(at_acc) == 1.0  # the acceleration bound is where the law works in a strong gust
    ws = _feed_sig(sup, 4.0, 300, lambda k: FrameSignals(correction=(-law.max_dz_m, 0.0, 0.0)))
    assert min(ws) == 0.0 and sup.health.cause == "saturation"
    assert ws.index(0.0) * PERIOD_S <= P.saturation_window_s + 1.0  # pinned for the window, then within 1 s


def test_a_gross_model_contradiction_fades_it() -> None:
    model = NominalModel()
    sure = Identified(model.payload_mass_kg, 2.0 * model.stiffness_n_m, 0.02, 0.02, 500, 0)
    assert model_mismatch(sure, model) == pytest.approx(0.98)
    assert model_mismatch(None, model) == 0.0
    unsure = Identified(model.payload_mass_kg, 1.1 * model.stiffness_n_m, 0.02, 0.2, 10, 0)
    assert model_mismatch(unsure, model) == 0.0
    sup = Supervisor(P)
    ws = _feed_sig(sup, 0.0, 200, lambda k: FrameSignals(model_mismatch=model_mismatch(sure, model)))
    assert _fades_within_a_second(ws) and sup.health.cause == "model"


def test_a_late_frame_keeps_the_position_fade_smooth_but_sends_no_correction_feed_forward() -> None:
    cfg = load_config("paper_case1", sensors="ideal", overrides={"supervisor": {"saturation_ok_share": 2.0,
                                                                              "saturation_bad_share": 3.0}})
    ref = load_mission("five_stage.waypoints").to_trajectory()  # (made-up telemetry pins the law at its limits)
    pipe = CompanionPipeline(cfg, ref, "improved")
    ws, ffs = [], []
    for k in range(1200):
        t = 35.0 + k * PERIOD_S  # in the gust
        late = 0.15 if 1000 <= k < 1020 else 0.0  # a 150 ms stall read at once
        tel = Telemetry(t_s=t, pos_m=(0.0, 0.0, 10.0 + 0.01 * math.sin(3 * t)), pos_t_s=t,
                        vel_m_s=(0.0, 0.0, 0.03 * math.cos(3 * t)), vel_t_s=t, att_rad=(0.0, 0.0, 0.5), att_t_s=t,
                        thrust_n=26.0 + math.sin(7 * t), thrust_t_s=t, accel_m_s2=(0.0, 0.0, 9.9), accel_t_s=t)
        target = pipe.on_frame(tel, t + 0.003 + late * (1 - (k - 1000) / 20) if late else t + 0.003)
        ws.append(pipe.supervisor.weight)
        ffs.append(pipe.supervisor.feed_forward)
        if k == 1000:
            r = ref.sample(t)
            assert ffs[-1] == 0.0 and ws[-1] > 0.9  # the late frame: position still mostly corrected...
            assert target.acc_m_s2 == r.acc and target.vel_m_s == r.vel  # ... but no feed-forward held
    assert ws[999] == 1.0 and min(ws) < ws[999]
    assert max(abs(a - b) for a, b in zip(ws, ws[1:], strict=False)) <= PERIOD_S / P.fade_down_s + 1e-12


def test_faded_target_is_the_reference_at_zero_and_the_law_at_one() -> None:
    # (no hover look: its first frames would send the reference, not the law's target)
    cfg = load_config("paper_case1", sensors="ideal", overrides={"identify": {"hover_window_s": 0.0}})
    ref = load_mission("five_stage.waypoints").to_trajectory()
    pipe = CompanionPipeline(cfg, ref, "improved")
    tel = Telemetry(t_s=40.0, pos_m=(0.0, 0.0, 10.0), pos_t_s=40.0, vel_m_s=(0.0, 0.0, 0.3), vel_t_s=40.0,
                    att_rad=(0.0, 0.0, 0.5), att_t_s=40.0, thrust_n=26.0, thrust_t_s=40.0,
                    accel_m_s2=(0.0, 0.0, 9.9), accel_t_s=40.0)
    target = pipe.on_telemetry(tel)
    r = ref.sample(40.0)
    assert faded(target, r, 1.0) == target
    zero = faded(target, r, 0.0)
    assert (zero.pos_m, zero.vel_m_s, zero.acc_m_s2) == (r.pos, r.vel, r.acc)
    half = faded(target, RefSample(r.pos, r.vel, r.acc, r.yaw_rad, r.yaw_rate_rad_s, r.stage), 0.5)
    assert half.pos_m[2] == pytest.approx(0.5 * (target.pos_m[2] + r.pos[2]))
