"""Dryden gust benchmark: wind_at cost, generation throughput, and multi-seed statistics.

Run: ``python bench/bench_dryden.py [--seeds N]``. Prints per-axis std/sigma and the worst band error (dB)
of the Welch PSD against ``analytic_psd`` over 0.05-5 Hz, the same estimator as ``tests/test_dryden.py``.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import scipy.signal

from sitl.dryden import AXES, analytic_psd, generate_gust
from sitl.params import GustParams

WIND_AT_CALLS = 200_000
PHYSICS_DT_S = 0.001
BAND_HZ = (0.05, 5.0)
BANDS_PER_DECADE = 10
NPERSEG = 2**15


def bench_wind_at() -> float:
    """Best-of-5 cost of one wind_at call (us) over a 100 s flight sampled at 1 kHz."""
    g = generate_gust(GustParams(), 100.0, seed=0)
    times = [k * PHYSICS_DT_S for k in range(WIND_AT_CALLS // 2)]
    times += times
    f = g.wind_at
    f(0.0)
    best = math.inf
    for _ in range(5):
        t0 = time.perf_counter()
        for t in times:
            f(t)
        best = min(best, time.perf_counter() - t0)
    t0 = time.perf_counter()
    for _t in times:
        pass
    loop = time.perf_counter() - t0
    return (best - loop) / len(times) * 1e6


def bench_generate(duration_s: float) -> float:
    """Seconds to generate ``duration_s`` of three-axis gust at the default 0.01 s grid."""
    t0 = time.perf_counter()
    generate_gust(GustParams(), duration_s, seed=1)
    return time.perf_counter() - t0


def band_errors_db(x: np.ndarray, fs: float, ref: np.ndarray) -> np.ndarray:
    """Welch PSD of x over the analytic ``ref`` (on Welch's bins), in dB per log-spaced band."""
    f, pxx = scipy.signal.welch(x, fs=fs, nperseg=NPERSEG, scaling="density")
    lo, hi = BAND_HZ
    n = round(BANDS_PER_DECADE * math.log10(hi / lo))
    edges = np.logspace(math.log10(lo), math.log10(hi), n + 1)
    idx = np.digitize(f, edges)
    return np.array([10 * np.log10(pxx[idx == b].mean() / ref[idx == b].mean()) for b in range(1, n + 1)])


def statistics(p: GustParams, duration_s: float, seeds: int) -> None:
    """Per-axis std/sigma spread and worst PSD band error over ``seeds`` records."""
    ratios = {a: [] for a in AXES}
    worst = dict.fromkeys(AXES, 0.0)
    f_ref = np.fft.rfftfreq(NPERSEG, p.grid_dt_s)
    for seed in range(seeds):
        g = generate_gust(p, duration_s, seed)
        for k, a in enumerate(AXES):
            ratios[a].append(g.raw_m_s[:, k].std() / g.scales.sigma_m_s(a))
            ref = analytic_psd(a, f_ref, g.scales, p.airspeed_m_s)
            err = band_errors_db(g.raw_m_s[:, k], 1.0 / p.grid_dt_s, ref)
            worst[a] = max(worst[a], float(np.max(np.abs(err))))
    print(f"  h={p.altitude_m} m V={p.airspeed_m_s} m/s, {duration_s:.0f} s x {seeds} seeds")
    for a in AXES:
        r = np.array(ratios[a])
        print(
            f"    {a}: std/sigma mean {r.mean():.4f} sd {r.std(ddof=1):.4f} "
            f"worst |r-1| {np.max(np.abs(r - 1)):.4f}; worst PSD band error {worst[a]:.2f} dB"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=10)
    args = ap.parse_args()
    print(f"wind_at: {bench_wind_at():.3f} us/call")
    print(f"generate_gust 1e6 samples x 3 axes: {bench_generate(1e4):.2f} s")
    on = {"t_on_s": -1.0, "t_off_s": 1e12, "ramp_s": 0.0}
    print("statistics:")
    statistics(GustParams(altitude_m=10.0, airspeed_m_s=10.0, **on), 40_000.0, args.seeds)
    statistics(GustParams(altitude_m=10.0, airspeed_m_s=5.0, **on), 40_000.0, args.seeds)


if __name__ == "__main__":
    main()
