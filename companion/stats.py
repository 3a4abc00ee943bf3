"""Flight statistics that outlive the frames: the frame -> setpoint latency histogram.

Constant memory whatever the flight's length, so a 30-minute soak costs no more than a 30-second test.
"""

from __future__ import annotations

import math

from flightcore.units import US_PER_S

LATENCY_MIN_US = 1.0
LATENCY_BIN_RATIO = 1.01
_LOG_BIN = math.log(LATENCY_BIN_RATIO)


class LatencyStats:
    """Frame arrival -> setpoint send, in seconds (perf_counter differences), in constant memory: a histogram
    with bins ``LATENCY_BIN_RATIO`` wide (quantiles are bin centres, within 0.5 %), the maximum exact."""

    def __init__(self) -> None:
        self.bins: dict[int, int] = {}
        self.n = 0
        self.max_s = -math.inf

    def add(self, dt_s: float) -> None:
        us = max(dt_s * US_PER_S, LATENCY_MIN_US)
        if not math.isfinite(us):
            return
        k = math.floor(math.log(us / LATENCY_MIN_US) / _LOG_BIN)
        self.bins[k] = self.bins.get(k, 0) + 1
        self.n += 1
        self.max_s = max(self.max_s, dt_s)

    def summary_us(self) -> dict[str, float]:
        """Count, median, p99 and maximum in µs (NaN without samples)."""
        if not self.n:
            return {"n": 0, "median": math.nan, "p99": math.nan, "max": math.nan}
        keys = sorted(self.bins)

        def q(p: float) -> float:
            rank = min(self.n - 1, round(p * (self.n - 1)))
            seen = 0
            for k in keys:
                seen += self.bins[k]
                if seen > rank:
                    return min(LATENCY_MIN_US * math.exp((k + 0.5) * _LOG_BIN), self.max_s * US_PER_S)
            return self.max_s * US_PER_S

        return {"n": self.n, "median": q(0.5), "p99": q(0.99), "max": self.max_s * US_PER_S}
