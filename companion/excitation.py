"""A short excitation of the payload's spring at the first hold after take-off, for the identification.

Calm air barely moves a payload the law keeps still, and with noisy telemetry what little it moves is below the
noise: the spring cannot be learnt before the first gust. As ArduPilot's System ID mode does, the companion adds a
small, smooth burst to its height target where the mission holds still: a sine at the declared spring frequency
under a window (a few millimetres of the UAV, a few cycles), so that the payload rings by millimetres above the
noise. Two windows (``shape``): ``hann``, sin^2, which leaves the payload ringing at its peak when the burst ends
(it decays only at the spring's own damping: the law's noise gate is shut in calm air), and ``doublet``, sin^3 of
twice the frequency, positive in the first half and negative in the second, whose second half takes out at the
declared frequency what the first put in: the payload swings and comes back to rest, and only the part a wrong
declaration leaves rings on (10 mm for 3 s on a linear spring, damping ratio 0.02, driven at its frequency: peak
swing 17 mm and 3 mm left after the burst, against 38 and 36 mm with the Hann window; ``tests/test_excitation.py``
flies that spring). Pure functions of the reference and time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from flightcore.config import check_ranges
from flightcore.trajectory import RefSample

STILL_SPEED_M_S = 1e-3
"""The reference holds still below this speed ..."""
STILL_ACCEL_M_S2 = 1e-3
"""... and this acceleration."""
SHAPES = ("hann", "doublet")


class ReferenceFn(Protocol):
    def sample(self, t_s: float) -> RefSample: ...


@dataclass(frozen=True)
class ExcitationParams:
    """The identification's excitation burst (``companion.excitation``)."""

    enabled: bool = False
    shape: str = "doublet"
    """The window: ``doublet`` (sin^3 of twice the frequency) or ``hann`` (sin^2; module docstring)."""
    amplitude_m: float = 0.02
    """Peak height offset of the UAV target (m)."""
    duration_s: float = 3.0
    """Length of the windowed burst (s); about three periods of the paper's springs."""
    settle_s: float = 1.0
    """Hold time before the burst starts (the take-off's transient rings down meanwhile)."""
    search_s: float = 60.0
    """Mission time searched for a hold long enough (s); none found: no burst."""
    search_step_s: float = 0.1

    def __post_init__(self) -> None:
        check_ranges(self, positive=("amplitude_m", "duration_s", "search_s", "search_step_s"),
                     non_negative=("settle_s",))
        if self.shape not in SHAPES:
            raise ValueError(f"shape must be one of {', '.join(SHAPES)}, got {self.shape!r}")


def _still(reference: ReferenceFn, t_s: float) -> bool:
    s = reference.sample(t_s)
    return (math.sqrt(sum(v * v for v in s.vel)) < STILL_SPEED_M_S
            and math.sqrt(sum(a * a for a in s.acc)) < STILL_ACCEL_M_S2 and s.pos[2] > 0.0)


def first_hold_s(reference: ReferenceFn, p: ExcitationParams) -> float | None:
    """Mission time at which the burst starts: ``settle_s`` into the first airborne hold that lasts for the
    settling and the whole burst (None: no such hold within ``search_s``)."""
    need = p.settle_s + p.duration_s
    steps = int(round(p.search_s / p.search_step_s))
    run_start: float | None = None
    for i in range(steps + 1):
        t = i * p.search_step_s
        if not _still(reference, t):
            run_start = None
            continue
        if run_start is None:
            run_start = t
        if t - run_start >= need:
            return run_start + p.settle_s
    return None


def window(tau_s: float, p: ExcitationParams) -> tuple[float, float, float]:
    """The burst's window ``tau_s`` into it, with its first and second derivatives (1/s, 1/s^2)."""
    k = math.pi / p.duration_s
    if p.shape == "hann":  # sin^2(k tau)
        return math.sin(k * tau_s) ** 2, k * math.sin(2.0 * k * tau_s), 2.0 * k * k * math.cos(2.0 * k * tau_s)
    s, c, k2 = math.sin(2.0 * k * tau_s), math.cos(2.0 * k * tau_s), 2.0 * k  # sin^3(2 k tau)
    return s**3, 3.0 * k2 * s * s * c, 3.0 * k2 * k2 * s * (2.0 * c * c - s * s)


def burst(tau_s: float, omega_rad_s: float, p: ExcitationParams) -> tuple[float, float, float]:
    """Height offset (m), its rate (m/s) and acceleration (m/s^2) ``tau_s`` into the burst: A w(tau) sin(omega tau)
    with the window w (``window``); zero outside [0, T]."""
    if not 0.0 <= tau_s <= p.duration_s:
        return 0.0, 0.0, 0.0
    h, dh, ddh = window(tau_s, p)
    s, ds, dds = (math.sin(omega_rad_s * tau_s), omega_rad_s * math.cos(omega_rad_s * tau_s),
                  -omega_rad_s * omega_rad_s * math.sin(omega_rad_s * tau_s))
    a = p.amplitude_m
    return a * h * s, a * (dh * s + h * ds), a * (ddh * s + 2.0 * dh * ds + h * dds)
