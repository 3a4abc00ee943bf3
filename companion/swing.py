"""The swing meter: a payload error the Kalman filter has taken for a gust.

After a violent gust (or a wrong initial estimate) the filter's payload estimate can stay centimetres off for
tens of seconds while its gust-force state explains the difference: the force estimate then swings at the
payload's own frequency, and the estimate's error hides in the "gust". The law, acting on that estimate, holds
the wrong payload still and pumps the true one (case 1 at 2.5x its gust, seed 309: 3.3 m/s^2 RMS of payload
acceleration after the gust, where ``off``'s had calmed to 0.7). A real gust's force is broadband (Dryden's
low-pass spectrum); this error is a tone. Over the last ``window_periods`` periods of the payload the meter fits
the force with a sinusoid at the payload's frequency plus a line (least squares; a numba kernel, as the filters'
are, so that a frame's fit costs microseconds) and asks how much of what
the line leaves the sinusoid explains (R^2): a tone explains nearly all of it within two periods of a gust's end
(0.97 in that flight), a gust's force rarely much (at most 0.6 inside case 1's gust at 2.5x; 0.7-0.88 at worst
for synthetic low-passed noise, over 10 minutes). Where it does, the sinusoid's RMS over the spring's stiffness
is the payload error the filter hides (m), which the supervisor's ``swing`` input turns into a health, and the
sinusoid's present value is the tone the filter's gust detector leaves out (``PayloadKalman``).
Pure: time is the frames'; the state is the window of samples and the latest fit's figures.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from flightcore.config import check_ranges

CAPACITY = 4096
"""Samples the window's buffers hold before they are compacted (a window is a few hundred)."""


@dataclass(frozen=True)
class SwingParams:
    """The swing meter's window and the fit quality at which a tone counts (``[kalman.swing]`` table)."""

    window_periods: float = 2.0
    """Length of the fitted window in payload periods: two, so that a gust's end is seen within two periods,
    and a gust's force rarely looks like a tone for that long."""
    r2_lo: float = 0.85
    """Share of the force's variance (about its line) the sinusoid explains, below which nothing counts."""
    r2_hi: float = 0.97
    """... from which the whole sinusoid counts (a tone; between the two, in proportion)."""
    min_samples: int = 20
    """Fewer samples in the window say nothing yet (at 20 Hz a payload faster than about 12 rad/s is never
    metered)."""

    def __post_init__(self) -> None:
        check_ranges(self, positive=("window_periods", "min_samples"))
        if self.window_periods < 1.0:  # shorter, the sinusoid is nearly the line and the fit says nothing
            raise ValueError(f"need window_periods >= 1, got {self.window_periods}")
        if not 0.0 <= self.r2_lo < self.r2_hi <= 1.0:
            raise ValueError(f"need 0 <= r2_lo < r2_hi <= 1, got {self.r2_lo}, {self.r2_hi}")


@njit(cache=True)
def fit_tone(t, y, omega):  # noqa: ANN001, ANN201
    """Least-squares fit of y(t) (s, N) by a sin(w dt) + b cos(w dt) + c + d dt, dt = t - t[-1]: returns
    (R^2 of the sinusoid about the line alone, a, b)."""
    g = np.zeros((4, 4))
    h = np.zeros(4)
    yy = 0.0
    t_end = t[-1]
    row = np.zeros(4)
    for i in range(t.shape[0]):
        dt = t[i] - t_end
        row[0] = math.sin(omega * dt)
        row[1] = math.cos(omega * dt)
        row[2] = 1.0
        row[3] = dt
        for j in range(4):
            h[j] += row[j] * y[i]
            for k in range(4):
                g[j, k] += row[j] * row[k]
        yy += y[i] * y[i]
    # the normal equations (4 x 4 and the line's 2 x 2) by LAPACK's least squares (numba's np.linalg), which
    # also takes a singular window (a constant force) without failing
    full = np.linalg.lstsq(g, h)[0]
    line = np.linalg.lstsq(np.ascontiguousarray(g[2:, 2:]), np.ascontiguousarray(h[2:]))[0]
    res_full = yy - (full[0] * h[0] + full[1] * h[1] + full[2] * h[2] + full[3] * h[3])
    res_line = yy - (line[0] * h[2] + line[1] * h[3])
    r2 = 1.0 - res_full / res_line if res_line > 1e-12 * max(yy, 1e-300) else 0.0
    return r2, full[0], full[1]


def warm_up() -> None:
    """Load (or compile) the fit's kernel now, not on the first frame whose window is full (a real-time flight
    would count that stall as the companion's own lag)."""
    t = np.arange(8.0)
    fit_tone(t, np.sin(t), 1.0)


class SwingMeter:
    """Running estimate (m) of the payload error hidden in the gust-force estimate as a tone at the payload's
    frequency (``update``, one call per frame)."""

    def __init__(self, p: SwingParams) -> None:
        self.p = p
        self._t = np.zeros(CAPACITY)
        self._y = np.zeros(CAPACITY)
        self._start = 0
        self._end = 0
        self.r2 = 0.0
        """The latest fit's share of the force's variance about its line that the sinusoid explains."""
        self.error_m = 0.0
        """The latest hidden payload error (m): the sinusoid's RMS over the stiffness, scaled by the fit's share."""
        self.tone_n = 0.0
        """The sinusoid's value at the latest sample (N), scaled the same way: the tone itself, in phase."""

    def update(self, t_s: float, force_n: float, omega_rad_s: float, stiffness_n_m: float) -> float:
        """The hidden payload error (m) after the frame of time ``t_s`` whose gust-force estimate is ``force_n``,
        on a payload of natural frequency ``omega_rad_s`` and stiffness ``stiffness_n_m``."""
        p = self.p
        if not (math.isfinite(force_n) and math.isfinite(t_s)) or (
                self._end > self._start and not t_s > self._t[self._end - 1]):
            return self.error_m
        window_s = p.window_periods * 2.0 * math.pi / omega_rad_s
        if self._end > self._start and t_s - self._t[self._end - 1] > window_s:  # a gap: the window is stale
            self._start = self._end = 0
        if self._end == CAPACITY:  # compact: the window moves to the front (its oldest dropped if it is full)
            self._start = max(self._start, self._end - CAPACITY + 1)
            n = self._end - self._start
            self._t[:n] = self._t[self._start:self._end]
            self._y[:n] = self._y[self._start:self._end]
            self._start, self._end = 0, n
        self._t[self._end] = t_s
        self._y[self._end] = force_n
        self._end += 1
        while self._t[self._start] < t_s - window_s:
            self._start += 1
        t = self._t[self._start:self._end]
        if len(t) < p.min_samples or (t_s - t[0] < 0.9 * window_s and len(t) < CAPACITY - 1):  # not yet full
            self.r2 = self.error_m = self.tone_n = 0.0
            return 0.0
        self.r2, a, b = fit_tone(t, self._y[self._start:self._end], omega_rad_s)
        share = min(1.0, max(0.0, (self.r2 - p.r2_lo) / (p.r2_hi - p.r2_lo)))
        self.error_m = share * math.hypot(a, b) / math.sqrt(2.0) / stiffness_n_m
        self.tone_n = share * b  # the sinusoid at dt = 0: sin(0) = 0, cos(0) = 1
        return self.error_m
