"""The identification's excitation burst (``companion.excitation``): where it goes and what it adds."""

from __future__ import annotations

import math

import pytest

from companion.excitation import ExcitationParams, burst, first_hold_s
from flightcore.trajectory import RefSample

OMEGA_RAD_S = 5.8
"""Case 1's spring frequency."""


class _ClimbThenHold:
    """Climbs at 1 m/s to 10 m (t = 10 s), holds 6 s, then moves on at 1 m/s."""

    def sample(self, t_s: float) -> RefSample:
        if t_s < 10.0:
            return RefSample((0.0, 0.0, t_s), (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), 0.0, 0.0, 0)
        if t_s < 16.0:
            return RefSample((0.0, 0.0, 10.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0, 1)
        return RefSample((t_s - 16.0, 0.0, 10.0), (1.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0, 2)


def test_the_burst_starts_settle_s_into_the_first_hold_long_enough() -> None:
    p = ExcitationParams(enabled=True, settle_s=1.0, duration_s=3.0)
    assert first_hold_s(_ClimbThenHold(), p) == pytest.approx(11.0, abs=p.search_step_s)
    # a hold shorter than the settling and the burst: none
    assert first_hold_s(_ClimbThenHold(), ExcitationParams(settle_s=1.0, duration_s=5.5)) is None


@pytest.mark.parametrize("shape", ["hann", "doublet"])
def test_the_burst_is_smooth_and_its_derivatives_consistent(shape: str) -> None:
    p = ExcitationParams(enabled=True, shape=shape, amplitude_m=0.01, duration_s=3.0)
    assert burst(0.0, OMEGA_RAD_S, p) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    assert burst(p.duration_s, OMEGA_RAD_S, p)[:2] == pytest.approx((0.0, 0.0), abs=1e-12)
    assert burst(-0.1, OMEGA_RAD_S, p) == burst(p.duration_s + 0.1, OMEGA_RAD_S, p) == (0.0, 0.0, 0.0)
    h = 1e-5
    peak = 0.0
    for k in range(1, 300):
        tau = k * 0.01
        z, vz, az = burst(tau, OMEGA_RAD_S, p)
        peak = max(peak, abs(z))
        assert vz == pytest.approx((burst(tau + h, OMEGA_RAD_S, p)[0] - burst(tau - h, OMEGA_RAD_S, p)[0]) / (2 * h),
                                   abs=1e-6)
        assert az == pytest.approx((burst(tau + h, OMEGA_RAD_S, p)[1] - burst(tau - h, OMEGA_RAD_S, p)[1]) / (2 * h),
                                   abs=1e-5)
    assert p.amplitude_m * (0.9 if shape == "hann" else 0.5) < peak <= p.amplitude_m
    assert math.isfinite(peak)


def _swing_after_burst(p: ExcitationParams, spring_omega_rad_s: float) -> tuple[float, float]:
    """Peak swing (m) during and after the burst of a lightly damped spring (damping ratio 0.02) hung from a
    point that moves as the burst, driven at ``OMEGA_RAD_S`` (semi-implicit Euler, 1 ms)."""
    dt, zeta = 1e-3, 0.02
    x = v = peak = after = 0.0
    for i in range(int((p.duration_s + 4.0) / dt)):
        tau = i * dt
        a = spring_omega_rad_s**2 * (burst(tau, OMEGA_RAD_S, p)[0] - x) - 2.0 * zeta * spring_omega_rad_s * v
        v += a * dt
        x += v * dt
        peak = max(peak, abs(x))
        if tau > p.duration_s:
            after = max(after, abs(x))
    return peak, after


def test_the_doublet_leaves_a_rightly_declared_spring_at_rest_and_a_wrong_one_ringing() -> None:
    """The doublet's second half takes out what its first put in, at the declared frequency only: the ringing it
    leaves is what tells the identification the spring is another."""
    hann = ExcitationParams(enabled=True, shape="hann", amplitude_m=0.01, duration_s=3.0)
    doublet = ExcitationParams(enabled=True, shape="doublet", amplitude_m=0.01, duration_s=3.0)
    peak_h, after_h = _swing_after_burst(hann, OMEGA_RAD_S)
    peak_d, after_d = _swing_after_burst(doublet, OMEGA_RAD_S)
    assert peak_d > 0.3 * peak_h  # it still swings the payload
    assert after_d < 0.15 * after_h and after_d < 0.2 * peak_d  # and brings it back
    _, after_soft = _swing_after_burst(doublet, OMEGA_RAD_S * math.sqrt(0.77))
    assert after_soft > 3.0 * after_d


def test_an_unknown_shape_is_refused() -> None:
    with pytest.raises(ValueError, match="shape"):
        ExcitationParams(shape="square")
