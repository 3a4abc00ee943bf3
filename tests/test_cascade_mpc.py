"""The cascade law's planner (companion/cascade_mpc.py) on the companion's own linear model of the cascade.

With the exact state and a gust force, the planner must keep the target within the shaping limits where the
LQR it extends, clipped to the same limits, winds up and swings the payload more than doing nothing; where no
limit binds its first jerk is the discrete LQR's (the terminal cost is the Riccati solution).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from companion.cascade_model import IF, IQA, IZP, CascadeGains, linear_model, lqr_gain, payload_accel_row, state_cost
from companion.cascade_mpc import CascadeMpc, MpcParams, zoh
from companion.laws_cascade import CascadeLawParams, _weights
from companion.model import load_config

FRAME_S = 0.01
GUST_S = 20.0
GUST_TAU_S = 2.0
"""The test gust: white noise through a first-order lag of this time constant (s) ..."""
GUST_RMS_N = 3.0
"""... scaled to this RMS force on the UAV (case 1's Dryden gust, seed 0: 15.6 N peak)."""
AGGRESSIVE = dict(payload_dev_m=0.005, payload_rate_m_s=0.05, payload_acc_m_s2=0.5, target_acc_m_s2=2.0,
                  jerk_m_s3=2.0, mpc=MpcParams())
"""LQR weights stronger than the shipped ones: unclipped they would cut the deviation by three quarters."""


def _setup(c: CascadeLawParams):
    cfg = load_config("paper_case1_arducopter")
    m = cfg.model
    g = CascadeGains.from_autopilot(cfg.autopilot, m.thrust_max_n)
    w, w_acc, w_u = _weights(c)
    a, b = linear_model(g, m, c.gust_tau_s)
    return g, m, a, b, state_cost(m, w, w_acc), w_u, lqr_gain(g, m, w, w_acc, w_u, c.gust_tau_s)


def _gust() -> np.ndarray:
    rng = np.random.default_rng(0)
    n = round(GUST_S / FRAME_S)
    f = np.zeros(n)
    decay = np.exp(-FRAME_S / GUST_TAU_S)
    for i in range(1, n):
        f[i] = decay * f[i - 1] + rng.standard_normal()
    return f * GUST_RMS_N / np.std(f)


def _fly(law: str, c: CascadeLawParams) -> tuple[float, float, float, float]:
    """IAE of the payload (m s), its acceleration RMS (m/s/s), the largest jerk (m/s/s/s) and target
    acceleration (m/s/s) on the linear model driven by the test gust, the law seeing the exact state."""
    g, m, a, b, q, r, k = _setup(c)
    plant = a.copy()
    plant[IF, IF] = 0.0  # the force is the recorded one, held over each frame
    ad, bd = zoh(plant, b, FRAME_S)
    mpc = CascadeMpc(a, b, q, r, c.mpc or MpcParams())
    every = round(mpc.p.replan_s / FRAME_S)
    j_max, a_max = c.jerk_fraction * g.jerk_max_m_s3, c.accel_fraction * g.accel_max_m_s2
    row = payload_accel_row(m)
    x = np.zeros(len(b))
    iae = acc2 = jerk_peak = acc_peak = 0.0
    u = 0.0
    for i, f in enumerate(_gust()):
        x[IF] = f
        if law == "lqr":
            u = -float(k @ x)
        elif law == "mpc" and i % every == 0:
            u = float(mpc.solve(x, -j_max, j_max, -a_max, a_max)[0])
        if law != "off":  # as CascadeLaw._advance: the jerk, then the target's acceleration, within the limits
            u = min(j_max, max(-j_max, u))
            u = min((a_max - x[IQA]) / FRAME_S, max((-a_max - x[IQA]) / FRAME_S, u))
        jerk_peak = max(jerk_peak, abs(u))
        x = ad @ x + bd * u
        iae += abs(x[IZP]) * FRAME_S
        acc_peak = max(acc_peak, abs(x[IQA]))
        acc2 += float(row @ x) ** 2
    return iae, float(np.sqrt(acc2 / len(_gust()))), jerk_peak, acc_peak


def test_planning_within_the_limits_beats_the_clipped_lqr() -> None:
    c = dataclasses.replace(CascadeLawParams(), **AGGRESSIVE)
    off = _fly("off", c)
    lqr = _fly("lqr", c)
    mpc = _fly("mpc", c)
    assert lqr[0] > off[0]  # the clipped LQR winds up: worse than doing nothing
    assert mpc[0] < 0.6 * off[0] and mpc[1] < off[1]
    g = _setup(c)[0]
    assert mpc[2] <= c.jerk_fraction * g.jerk_max_m_s3 + 1e-9 and mpc[3] <= c.accel_fraction * g.accel_max_m_s2 + 1e-9


def test_where_no_limit_binds_the_plan_starts_as_the_discrete_lqr() -> None:
    c = CascadeLawParams.planned()
    _, _, a, b, q, r, k = _setup(c)
    mpc = CascadeMpc(a, b, q, r, dataclasses.replace(MpcParams(), iterations=2000))
    x = np.zeros(len(b))
    x[IZP], x[IF] = 0.01, 1.0
    wide = 1e6
    first = mpc.solve(x, -wide, wide, -wide, wide)[0]
    assert first == pytest.approx(-float(mpc.discrete_lqr @ x), rel=1e-3)
    # and the discrete LQR of a 50 ms hold is close to the continuous one
    assert first == pytest.approx(-float(k @ x), rel=0.3)
