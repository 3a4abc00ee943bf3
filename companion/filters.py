"""Small scalar filters shared by the estimators and the laws (state in the object, time steps given)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(slots=True)
class LowPass:
    """First-order low-pass of time constant tau_s, started at its first input (no start-up transient)."""

    tau_s: float
    y: float = math.nan

    def __call__(self, x: float, dt: float) -> float:
        if not math.isfinite(self.y):
            self.y = x
        elif dt > 0.0:
            self.y += (x - self.y) * (1.0 - math.exp(-dt / self.tau_s))
        return self.y


@dataclass(slots=True)
class GustGate:
    """Gust activity in [0, 1]: e^2 / (e^2 + g^2) of the peak envelope e (N) of a gust-force signal, with an
    instant attack and a ``release_s`` release; g = ``threshold_n`` (<= 0: always 1). Any signal in the
    threshold's unit will do (the height loop's gate feeds it metres).

    With ``peak_ratio`` > 0 the threshold follows the gust level measured: g = max(threshold_n, peak_ratio x
    the envelope's peak over the last ``peak_memory_s`` or so), so that a weak gust counts as one and a strong
    gust's tail does not."""

    threshold_n: float
    release_s: float
    peak_ratio: float = 0.0
    peak_memory_s: float = 1.0
    envelope_n: float = 0.0
    peak_n: float = 0.0

    def __call__(self, f_n: float, dt: float) -> float:
        g = self.threshold_n
        if g <= 0.0:
            return 1.0
        decay = math.exp(-dt / self.release_s) if dt > 0.0 else 1.0
        self.envelope_n = max(abs(f_n), self.envelope_n * decay)
        if self.peak_ratio > 0.0:
            forget = math.exp(-dt / self.peak_memory_s) if dt > 0.0 else 1.0
            self.peak_n = max(self.envelope_n, self.peak_n * forget)
            g = max(g, self.peak_ratio * self.peak_n)
        e2 = self.envelope_n * self.envelope_n
        return e2 / (e2 + g * g)
