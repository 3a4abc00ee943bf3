"""MIL-F-8785C Dryden gust: scaling laws, exact discretisation, long-run statistics, determinism, envelope."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.integrate
import scipy.signal
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl import dryden
from sitl.dryden import (
    AXES,
    FT_PER_M,
    KT_TO_M_S,
    analytic_psd,
    dryden_scales,
    generate_gust,
    gust_envelope,
    sigma_w_from_params,
)
from sitl.params import GustParams

ALWAYS_ON = {"t_on_s": -1.0, "t_off_s": 1e12, "ramp_s": 0.0}

# Long record for the statistical tests. V = 10 m/s keeps the slow u axis (tau_u = L_u/V = 6.7 s at 10 m)
# well sampled. The relative standard error of a sample std over T_rec is ~ sqrt(tau/(2 T_rec)) for a
# first-order process: 0.9 % for u at 40,000 s (less for v, w): the 5 % bound is > 5 standard errors away.
STAT_PARAMS = GustParams(altitude_m=10.0, airspeed_m_s=10.0, grid_dt_s=0.01, **ALWAYS_ON)
STAT_DURATION_S = 40_000.0
STAT_SEEDS = (1, 2)
STD_TOL = 0.05
PSD_TOL_DB = 1.5
PSD_BAND_HZ = (0.05, 5.0)
# Welch: 2^15 samples = 328 s per segment, bin width 0.003 Hz (0.05 Hz is bin 16), ~243 half-overlapping Hann
# segments -> ~7 % standard error per bin. Bins are averaged into 10 log-spaced bands per decade (>= 4 bins
# per band) to bring that to <= ~0.15 dB; the analytic PSD is averaged over the same bins. Aliasing at
# fs = 100 Hz adds < 0.03 dB at 5 Hz.
WELCH_NPERSEG = 2**15
BANDS_PER_DECADE = 10


def _scales(p: GustParams) -> dryden.DrydenScales:
    return dryden_scales(p.altitude_m, sigma_w_from_params(p))


def _freq_response(axis: str, scales: dryden.DrydenScales, v: float, omega: np.ndarray) -> np.ndarray:
    """|H(j omega)|^2 evaluated from the state-space model the generator discretises."""
    a, b, c = dryden._continuous_model(axis, scales, v)
    eye = np.eye(a.shape[0])
    h = np.array([(c @ np.linalg.solve(1j * w * eye - a, b))[0, 0] for w in np.atleast_1d(omega)])
    return np.abs(h) ** 2


@pytest.fixture(scope="module", params=STAT_SEEDS)
def long_record(request: pytest.FixtureRequest) -> dryden.GustSeries:
    return generate_gust(STAT_PARAMS, STAT_DURATION_S, seed=request.param)


# ---------------------------------------------------------------------------------------------- scaling laws


def test_scales_follow_8785c_low_altitude_formulas() -> None:
    h_ft = 100.0
    s = dryden_scales(h_ft / FT_PER_M, 2.0)
    d = 0.177 + 0.000823 * h_ft
    assert s.L_w_m == pytest.approx(h_ft / FT_PER_M, rel=1e-12)
    assert s.L_u_m == s.L_v_m == pytest.approx(h_ft / d**1.2 / FT_PER_M, rel=1e-12)
    assert s.sigma_w_m_s == 2.0
    assert s.sigma_u_m_s == s.sigma_v_m_s == pytest.approx(2.0 / d**0.4, rel=1e-12)
    assert s.L_u_m > s.L_w_m and s.sigma_u_m_s > s.sigma_w_m_s


def test_altitude_clamped_to_10_ft_and_capped_at_1000_ft() -> None:
    assert dryden_scales(0.0, 1.0) == dryden_scales(10.0 / FT_PER_M, 1.0) == dryden_scales(-5.0, 1.0)
    assert dryden_scales(1.0, 1.0) == dryden_scales(10.0 / FT_PER_M, 1.0)  # 3.3 ft
    dryden_scales(1000.0 / FT_PER_M, 1.0)
    with pytest.raises(ValueError, match="1000 ft"):
        dryden_scales(1001.0 / FT_PER_M, 1.0)


@pytest.mark.parametrize(("intensity", "w20_kt"), [("light", 15.0), ("moderate", 30.0), ("severe", 45.0)])
def test_intensity_levels(intensity: str, w20_kt: float) -> None:
    assert sigma_w_from_params(GustParams(intensity=intensity)) == pytest.approx(0.1 * w20_kt * KT_TO_M_S)


def test_intensity_precedence_and_errors() -> None:
    assert sigma_w_from_params(GustParams(intensity="severe", w20_kt=20.0)) == pytest.approx(2.0 * KT_TO_M_S)
    assert sigma_w_from_params(GustParams(intensity="severe", w20_kt=20.0, sigma_w_m_s=0.3)) == 0.3
    with pytest.raises(ValueError, match="intensity"):
        sigma_w_from_params(GustParams(intensity="extreme"))
    with pytest.raises(ValueError):
        sigma_w_from_params(GustParams(scale=-1.0))


def test_scale_doubles_every_sigma_and_the_series() -> None:
    p1 = GustParams(intensity="moderate", **ALWAYS_ON)
    p2 = dataclasses.replace(p1, scale=2.0)
    s1, s2 = _scales(p1), _scales(p2)
    for axis in AXES:
        assert s2.sigma_m_s(axis) == pytest.approx(2.0 * s1.sigma_m_s(axis), rel=1e-12)
        assert s2.length_m(axis) == s1.length_m(axis)
    g1, g2 = generate_gust(p1, 20.0, seed=4), generate_gust(p2, 20.0, seed=4)
    np.testing.assert_allclose(g2.raw_m_s, 2.0 * g1.raw_m_s, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("v", [0.0, -3.0, math.nan, math.inf])
def test_nonpositive_airspeed_raises(v: float) -> None:
    with pytest.raises(ValueError, match="airspeed"):
        generate_gust(GustParams(airspeed_m_s=v), 10.0, seed=0)
    with pytest.raises(ValueError, match="airspeed"):
        analytic_psd("w", np.array([1.0]), _scales(GustParams()), v)


def test_bad_axis_and_window_raise() -> None:
    with pytest.raises(ValueError, match="axis"):
        generate_gust(GustParams(axes=("u", "q")), 1.0, seed=0)
    with pytest.raises(ValueError, match="t_off_s"):
        generate_gust(GustParams(t_on_s=5.0, t_off_s=4.0), 10.0, seed=0)
    with pytest.raises(ValueError, match="seed"):
        generate_gust(GustParams(seed_offset=-5), 1.0, seed=2)


# ----------------------------------------------------------------------------- transfer functions, exactness


@pytest.mark.parametrize("axis", AXES)
def test_variance_identity_integral_of_h_squared_is_sigma_squared(axis: str) -> None:
    p = GustParams(altitude_m=10.0, airspeed_m_s=5.0)
    s = _scales(p)
    sigma2 = s.sigma_m_s(axis) ** 2
    var_omega, _ = scipy.integrate.quad(
        lambda w: _freq_response(axis, s, p.airspeed_m_s, np.array([w]))[0], 0.0, np.inf, limit=400
    )
    var_hz, _ = scipy.integrate.quad(
        lambda f: analytic_psd(axis, np.array([f]), s, p.airspeed_m_s)[0], 0.0, np.inf, limit=400
    )
    assert var_omega == pytest.approx(sigma2, rel=1e-6)
    assert var_hz == pytest.approx(sigma2, rel=1e-6)


@pytest.mark.parametrize("axis", AXES)
def test_state_space_matches_analytic_psd(axis: str) -> None:
    p = GustParams(altitude_m=30.0, airspeed_m_s=7.0)
    s = _scales(p)
    f = np.logspace(-4, 2, 61)
    ss = 2.0 * math.pi * _freq_response(axis, s, p.airspeed_m_s, 2.0 * math.pi * f)
    np.testing.assert_allclose(ss, analytic_psd(axis, f, s, p.airspeed_m_s), rtol=1e-10)


@pytest.mark.parametrize("axis", AXES)
@pytest.mark.parametrize("dt_s", [0.001, 0.01, 0.1])
@pytest.mark.parametrize(("altitude_m", "v"), [(2.0, 1.0), (10.0, 5.0), (100.0, 15.0)])
def test_stationary_covariance_is_sigma_squared(axis: str, dt_s: float, altitude_m: float, v: float) -> None:
    """C P C^T == sigma^2 for the exact sampled model: checks Van Loan's Qd and the noise intensity q = pi."""
    s = dryden_scales(altitude_m, 0.8)
    m = dryden._discretise(*dryden._continuous_model(axis, s, v), dt_s)
    var = (m.c @ m.p @ m.c.T)[0, 0]
    assert var == pytest.approx(s.sigma_m_s(axis) ** 2, rel=1e-9)
    np.testing.assert_allclose(m.ad @ m.p @ m.ad.T + m.qd, m.p, rtol=1e-9, atol=1e-12 * np.abs(m.p).max())


@pytest.mark.parametrize("axis", AXES)
def test_filtered_generation_equals_state_recursion(axis: str) -> None:
    """lfilter on the exact model gives the sample path of x[k+1] = Ad x[k] + w[k] from x[0] ~ N(0, P)."""
    s = _scales(GustParams())
    m = dryden._discretise(*dryden._continuous_model(axis, s, 5.0), 0.01)
    n_steps = 3000
    e = np.random.default_rng(7).standard_normal((n_steps, m.ad.shape[0]))
    y = dryden._simulate(m, e)
    s_p, s_q = np.linalg.cholesky(m.p), np.linalg.cholesky(m.qd)
    x = s_p @ e[0]
    expected = np.empty(n_steps)
    for k in range(n_steps):
        expected[k] = (m.c @ x)[0]
        if k + 1 < n_steps:
            x = m.ad @ x + s_q @ e[k + 1]
    np.testing.assert_allclose(y, expected, rtol=0, atol=1e-10 * s.sigma_m_s(axis))


# --------------------------------------------------------------------------------------- long-run statistics


@pytest.mark.parametrize("axis", AXES)
def test_long_run_std_matches_sigma(long_record: dryden.GustSeries, axis: str) -> None:
    k = AXES.index(axis)
    ratio = long_record.raw_m_s[:, k].std() / long_record.scales.sigma_m_s(axis)
    assert abs(ratio - 1.0) < STD_TOL, f"{axis}: std/sigma = {ratio:.4f}"


def test_axes_are_uncorrelated(long_record: dryden.GustSeries) -> None:
    """Independent streams per axis: sample correlations ~ sqrt(tau / T_rec) ~ 0.01, bound at 0.08."""
    corr = np.corrcoef(long_record.raw_m_s.T)
    assert np.max(np.abs(corr[np.triu_indices(3, 1)])) < 0.08, np.round(corr, 3)


def test_no_start_up_transient() -> None:
    """Across seeds the first sample already has variance sigma^2 (400 records: 7 % std error, 25 % bound)."""
    p = GustParams(**ALWAYS_ON)
    s = _scales(p)
    first = np.array([generate_gust(p, 0.0, seed=k).raw_m_s[0] for k in range(400)])
    ratio = first.var(axis=0) / np.array([s.sigma_m_s(a) ** 2 for a in AXES])
    assert np.all(np.abs(ratio - 1.0) < 0.25), ratio


def _band_average(f: np.ndarray, values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    idx = np.digitize(f, edges)
    return np.array([values[idx == b].mean() for b in range(1, len(edges))])


@pytest.mark.parametrize("axis", AXES)
def test_welch_psd_matches_analytic(long_record: dryden.GustSeries, axis: str) -> None:
    k = AXES.index(axis)
    f, pxx = scipy.signal.welch(
        long_record.raw_m_s[:, k], fs=1.0 / long_record.dt_s, nperseg=WELCH_NPERSEG, scaling="density"
    )
    lo, hi = PSD_BAND_HZ
    n_bands = round(BANDS_PER_DECADE * math.log10(hi / lo))
    edges = np.logspace(math.log10(lo), math.log10(hi), n_bands + 1)
    assert np.all(np.diff(np.digitize(f, edges)[(f >= lo) & (f < hi)]) >= 0)
    assert min(np.sum(np.digitize(f, edges) == b) for b in range(1, n_bands + 1)) >= 4
    ref = analytic_psd(axis, f, long_record.scales, STAT_PARAMS.airspeed_m_s)
    err_db = 10.0 * np.log10(_band_average(f, pxx, edges) / _band_average(f, ref, edges))
    assert np.max(np.abs(err_db)) < PSD_TOL_DB, f"{axis}: band errors (dB) {np.round(err_db, 2)}"


# ----------------------------------------------------------------------------------- determinism and seeding


def test_same_seed_same_gust_and_different_seed_differs() -> None:
    p = GustParams(**ALWAYS_ON)
    a, b = generate_gust(p, 30.0, seed=11), generate_gust(p, 30.0, seed=11)
    c = generate_gust(p, 30.0, seed=12)
    np.testing.assert_array_equal(a.wind_m_s, b.wind_m_s)
    for k in range(3):
        assert not np.allclose(a.raw_m_s[:, k], c.raw_m_s[:, k])
        for j in range(k):
            assert not np.allclose(a.raw_m_s[:, k] / a.scales.sigma_m_s(AXES[k]), a.raw_m_s[:, j])


def test_seed_offset_is_added_to_the_seed() -> None:
    a = generate_gust(GustParams(seed_offset=3), 10.0, seed=2)
    b = generate_gust(GustParams(seed_offset=0), 10.0, seed=5)
    np.testing.assert_array_equal(a.raw_m_s, b.raw_m_s)


def test_longer_record_extends_shorter_one() -> None:
    p = GustParams()
    short, long = generate_gust(p, 10.0, seed=3), generate_gust(p, 100.0, seed=3)
    n = short.t_s.size
    np.testing.assert_allclose(long.raw_m_s[:n], short.raw_m_s, rtol=0, atol=1e-12)


def test_disabled_axes_are_zero_and_do_not_change_the_others() -> None:
    full = generate_gust(GustParams(**ALWAYS_ON), 20.0, seed=9)
    only_w = generate_gust(GustParams(axes=("w",), **ALWAYS_ON), 20.0, seed=9)
    assert np.all(only_w.raw_m_s[:, :2] == 0.0) and np.all(only_w.wind_m_s[:, :2] == 0.0)
    np.testing.assert_array_equal(only_w.raw_m_s[:, 2], full.raw_m_s[:, 2])
    assert np.std(only_w.raw_m_s[:, 2]) > 0.0


def test_disabled_gust_is_mean_wind_only() -> None:
    p = GustParams(enabled=False, airspeed_m_s=0.0, mean_wind_m_s=(1.0, -2.0, 0.5))
    g = generate_gust(p, 5.0, seed=0)
    assert np.all(g.raw_m_s == 0.0) and np.all(g.envelope == 0.0)
    assert g.wind_at(2.345) == (1.0, -2.0, 0.5)


def test_wind_is_envelope_times_raw_plus_mean_and_w_is_up() -> None:
    p = GustParams(mean_wind_m_s=(2.0, 0.0, -0.25), t_on_s=2.0, t_off_s=8.0, ramp_s=1.0)
    g = generate_gust(p, 10.0, seed=1)
    np.testing.assert_array_equal(g.wind_m_s, g.envelope[:, None] * g.raw_m_s + np.array(p.mean_wind_m_s))
    k = int(round(5.0 / p.grid_dt_s))
    assert g.wind_at(g.t_s[k])[2] == pytest.approx(g.raw_m_s[k, 2] - 0.25, abs=1e-12)


# ---------------------------------------------------------------------------------- grid, sampling, envelope


def test_grid_covers_duration_plus_one_step() -> None:
    g = generate_gust(GustParams(grid_dt_s=0.01), 100.0, seed=0)
    assert g.t_s[0] == 0.0 and g.t_s.size == 10_002
    assert g.t_s[-1] == pytest.approx(100.01)
    assert g.raw_m_s.shape == g.wind_m_s.shape == (g.t_s.size, 3) and g.envelope.shape == g.t_s.shape


def test_sampling_is_independent_of_the_physics_step() -> None:
    g = generate_gust(GustParams(t_on_s=0.5, t_off_s=4.0, ramp_s=0.5), 5.0, seed=21)
    n = 5000
    at_1khz = np.array([g.wind_at(k * 0.001) for k in range(n)])
    at_2khz = np.array([g.wind_at(j * 0.0005) for j in range(0, 2 * n, 2)])
    np.testing.assert_allclose(at_1khz, at_2khz, rtol=0, atol=1e-12)
    # At the grid points the interpolant is the record itself.
    np.testing.assert_allclose(at_1khz[::10], g.wind_m_s[: n // 10], rtol=0, atol=1e-12)


def test_wind_at_constant_beyond_the_ends() -> None:
    g = generate_gust(GustParams(t_on_s=0.0, t_off_s=10.0, ramp_s=0.0), 3.0, seed=2)
    assert g.wind_at(-1.0) == tuple(g.wind_m_s[0])
    assert g.wind_at(1e6) == tuple(g.wind_m_s[-1]) == g.wind_at(g.t_s[-1])
    assert all(isinstance(c, float) for c in g.wind_at(1.2345))


_INTERP_GUST = generate_gust(GustParams(t_on_s=0.0, t_off_s=10.0, ramp_s=0.0), 3.0, seed=5)


@settings(max_examples=200, deadline=None)
@given(st.floats(min_value=-1.0, max_value=4.0, allow_nan=False))
def test_wind_at_is_linear_interpolation(t: float) -> None:
    g = _INTERP_GUST
    expected = [np.interp(t, g.t_s, g.wind_m_s[:, k]) for k in range(3)]
    np.testing.assert_allclose(g.wind_at(t), expected, rtol=0, atol=1e-12)


def test_envelope_window_and_ramps() -> None:
    t_on, t_off, ramp, dt = 30.0, 45.0, 1.0, 1e-3
    t = np.arange(0.0, 50.0, dt)
    env = gust_envelope(t, t_on, t_off, ramp)
    assert np.all(env[t < t_on] == 0.0) and np.all(env[t > t_off] == 0.0)
    assert np.all(env[(t >= t_on + ramp) & (t <= t_off - ramp)] == 1.0)
    assert np.all((env >= 0.0) & (env <= 1.0))
    mid_ramps = np.array([t_on + ramp / 2, t_off - ramp / 2])
    assert gust_envelope(mid_ramps, t_on, t_off, ramp) == pytest.approx(0.5)
    # Continuous (no jumps) with the raised cosine's maximum slope pi / (2 ramp).
    assert np.max(np.abs(np.diff(env))) <= math.pi / (2.0 * ramp) * dt * (1.0 + 1e-9)
    # Zero slope where the ramps meet the plateau and the zero level.
    edge = gust_envelope(np.array([t_on + dt, t_on + ramp - dt]), t_on, t_off, ramp)
    assert edge[0] < 1e-5 and edge[1] > 1.0 - 1e-5


def test_envelope_step_and_overlapping_ramps() -> None:
    t = np.linspace(0.0, 10.0, 10_001)
    step = gust_envelope(t, 2.0, 4.0, 0.0)
    assert set(np.unique(step)) == {0.0, 1.0} and step[t == 3.0][0] == 1.0
    tri = gust_envelope(t, 2.0, 3.0, 2.0)  # ramps longer than the window: peak below 1, still continuous
    assert 0.0 < tri.max() < 1.0 and np.max(np.abs(np.diff(tri))) < 1e-3


def test_generated_envelope_applies_to_the_gust() -> None:
    p = GustParams(t_on_s=2.0, t_off_s=6.0, ramp_s=1.0, mean_wind_m_s=(0.0, 0.0, 0.0))
    g = generate_gust(p, 10.0, seed=8)
    before, after = g.t_s < p.t_on_s, g.t_s > p.t_off_s
    assert np.all(g.wind_m_s[before] == 0.0) and np.all(g.wind_m_s[after] == 0.0)
    np.testing.assert_allclose(g.envelope, gust_envelope(g.t_s, p.t_on_s, p.t_off_s, p.ramp_s))
