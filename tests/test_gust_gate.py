"""The gust detector (``companion.filters.GustGate``) with a threshold that follows the gust level it measured."""

from __future__ import annotations

import math

from companion.filters import GustGate

DT_S = 0.01


def _weights(gate: GustGate, amplitudes_n: list[tuple[float, float]]) -> list[float]:
    """Feed a 1 Hz sine of each (amplitude, seconds) in turn; the weight at the end of each."""
    out, t = [], 0.0
    for amp, dur in amplitudes_n:
        for _ in range(int(round(dur / DT_S))):
            w = gate(amp * math.sin(2.0 * math.pi * t), DT_S)
            t += DT_S
        out.append(w)
    return out


def test_a_weak_gust_counts_as_one_and_a_strong_gusts_tail_does_not() -> None:
    fixed = GustGate(1.0, 2.0)
    adaptive = GustGate(0.05, 2.0, peak_ratio=0.15, peak_memory_s=20.0)
    weak = [(0.3, 10.0)]  # a quarter of case 1's gust level
    assert _weights(fixed, weak)[0] < 0.1  # the fixed 1 N left it to the calm filter
    assert _weights(adaptive, weak)[0] > 0.7
    strong_then_tail = [(8.0, 10.0), (0.3, 8.0)]
    w_gust, w_tail = _weights(GustGate(0.05, 2.0, peak_ratio=0.15, peak_memory_s=20.0), strong_then_tail)
    assert w_gust > 0.95 and w_tail < 0.5  # after a strong gust, 0.3 N is its tail, not a gust


def test_without_a_peak_ratio_the_gate_is_the_fixed_one() -> None:
    a, b = GustGate(1.0, 2.0), GustGate(1.0, 2.0, peak_ratio=0.0)
    assert _weights(a, [(0.5, 3.0), (2.0, 3.0)]) == _weights(b, [(0.5, 3.0), (2.0, 3.0)])
