"""MIL-F-8785C low-altitude continuous Dryden turbulence on three axes, exactly discretised on a fixed grid.

Each component is white noise through the 8785C shaping filter H(s). The driving noise has unit one-sided PSD
per rad/s, i.e. two-sided intensity q = pi, so that var = integral_0^inf |H(j omega)|^2 d omega = sigma^2.
Each filter is sampled exactly on the generator grid (Ad = expm(A dt), Qd by Van Loan's method) and started in
its stationary distribution, so a record has no start-up transient and its statistics do not depend on dt.

Frames: u, v, w map to world x (north), y (west), z (up); a positive w is an upward gust. Everything here is a
pure function of its arguments: the same ``GustParams`` and seed give the same gust.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.linalg
from numba import njit

from sitl.params import GustParams

FT_PER_M = 1.0 / 0.3048
"""Feet per metre (international foot)."""
KT_TO_M_S = 1852.0 / 3600.0
"""Metres per second per knot."""
W20_KT = {"light": 15.0, "moderate": 30.0, "severe": 45.0}
"""Wind speed at 20 ft (kt) for each 8785C intensity level."""
SIGMA_W_PER_W20 = 0.1
"""8785C low altitude: sigma_w = 0.1 W20."""
LOW_ALT_A = 0.177
LOW_ALT_B = 0.000823
"""8785C low-altitude denominator (0.177 + 0.000823 h), h in ft."""
LENGTH_EXPONENT = 1.2
"""L_u = L_v = h / (0.177 + 0.000823 h)^1.2."""
SIGMA_EXPONENT = 0.4
"""sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4."""
MIN_ALTITUDE_FT = 10.0
"""8785C evaluates the low-altitude model no lower than 10 ft."""
MAX_ALTITUDE_FT = 1000.0
"""Upper limit of the low-altitude model (above it 8785C blends into the medium/high-altitude model)."""
NOISE_INTENSITY = math.pi
"""Two-sided intensity q of the continuous driving white noise (unit one-sided PSD per rad/s)."""
AXES = ("u", "v", "w")
"""Components, in world-axis order x, y, z."""
_GRID_SLACK = 1e-9
"""Steps of float slack so that a duration that is a multiple of dt does not gain a grid point."""
_STREAM_TAG = int.from_bytes(b"dryden", "big")
"""Mixed into the seed so the gust streams never coincide with another module's default_rng(seed)."""


@dataclass(frozen=True)
class DrydenScales:
    """Turbulence scale lengths (m) and intensities (m/s) of the three components."""

    L_u_m: float
    L_v_m: float
    L_w_m: float
    sigma_u_m_s: float
    sigma_v_m_s: float
    sigma_w_m_s: float

    def length_m(self, axis: str) -> float:
        """Scale length (m) of ``axis``."""
        return {"u": self.L_u_m, "v": self.L_v_m, "w": self.L_w_m}[_check_axis(axis)]

    def sigma_m_s(self, axis: str) -> float:
        """Standard deviation (m/s) of ``axis``."""
        return {"u": self.sigma_u_m_s, "v": self.sigma_v_m_s, "w": self.sigma_w_m_s}[_check_axis(axis)]


def _check_axis(axis: str) -> str:
    if axis not in AXES:
        raise ValueError(f"unknown gust axis {axis!r}; expected one of {', '.join(AXES)}")
    return axis


def _check_airspeed(airspeed_m_s: float) -> float:
    if not (math.isfinite(airspeed_m_s) and airspeed_m_s > 0.0):
        raise ValueError(
            f"Dryden gust needs an airspeed V > 0 m/s to map its spatial spectra to time, "
            f"got {airspeed_m_s!r}; in hover use the mean-wind speed"
        )
    return float(airspeed_m_s)


def dryden_scales(altitude_m: float, sigma_w_m_s: float) -> DrydenScales:
    """8785C low-altitude scale lengths and intensities at ``altitude_m`` (m) for a given sigma_w (m/s).

    h is evaluated in feet and clamped to >= 10 ft as the spec does; above 1000 ft the low-altitude model does
    not apply and a ValueError is raised.
    """
    if not (math.isfinite(sigma_w_m_s) and sigma_w_m_s >= 0.0):
        raise ValueError(f"sigma_w must be a finite value >= 0 m/s, got {sigma_w_m_s!r}")
    h_ft = max(altitude_m * FT_PER_M, MIN_ALTITUDE_FT)
    if not h_ft <= MAX_ALTITUDE_FT:
        raise ValueError(
            f"altitude {altitude_m!r} m is above the {MAX_ALTITUDE_FT:g} ft limit "
            "of the low-altitude Dryden model"
        )
    d = LOW_ALT_A + LOW_ALT_B * h_ft
    l_uv_ft = h_ft / d**LENGTH_EXPONENT
    sigma_uv = sigma_w_m_s / d**SIGMA_EXPONENT
    return DrydenScales(
        L_u_m=l_uv_ft / FT_PER_M,
        L_v_m=l_uv_ft / FT_PER_M,
        L_w_m=h_ft / FT_PER_M,
        sigma_u_m_s=sigma_uv,
        sigma_v_m_s=sigma_uv,
        sigma_w_m_s=float(sigma_w_m_s),
    )


def sigma_w_from_params(p: GustParams) -> float:
    """sigma_w (m/s) of ``p``, including ``p.scale``: explicit sigma_w, else 0.1 W20 (w20_kt or intensity)."""
    if p.sigma_w_m_s is not None:
        base = float(p.sigma_w_m_s)
    else:
        if p.w20_kt is not None:
            w20_kt = float(p.w20_kt)
        elif p.intensity in W20_KT:
            w20_kt = W20_KT[p.intensity]
        else:
            raise ValueError(f"unknown gust intensity {p.intensity!r}; expected one of {', '.join(W20_KT)}")
        base = SIGMA_W_PER_W20 * w20_kt * KT_TO_M_S
    sigma = base * float(p.scale)
    if not (math.isfinite(sigma) and sigma >= 0.0):
        raise ValueError(f"gust sigma_w must be finite and >= 0 (see sigma_w_m_s, w20_kt, scale): {sigma!r}")
    return sigma


def _continuous_model(axis: str, scales: DrydenScales, airspeed_m_s: float) -> tuple[np.ndarray, ...]:
    """State space (A, B, C) of the 8785C shaping filter H(s) of ``axis`` (output m/s, time in s)."""
    v = _check_airspeed(airspeed_m_s)
    length, sigma = scales.length_m(axis), scales.sigma_m_s(axis)
    tau = length / v
    if axis == "u":
        gain = sigma * math.sqrt(2.0 * length / (math.pi * v))
        # H = gain / (1 + tau s)
        return np.array([[-1.0 / tau]]), np.array([[1.0]]), np.array([[gain / tau]])
    gain = sigma * math.sqrt(length / (math.pi * v))
    # H = gain (1 + sqrt3 tau s) / (1 + tau s)^2, controllable canonical form
    a = np.array([[0.0, 1.0], [-1.0 / tau**2, -2.0 / tau]])
    b = np.array([[0.0], [1.0]])
    c = np.array([[gain / tau**2, gain * math.sqrt(3.0) / tau]])
    return a, b, c


def analytic_psd(axis: str, f_hz: np.ndarray, scales: DrydenScales, airspeed_m_s: float) -> np.ndarray:
    """One-sided PSD ((m/s)^2/Hz) of ``axis`` at ``f_hz``: 2 pi |H(j 2 pi f)|^2; int_0^inf PSD df = sigma^2.

    This is what ``scipy.signal.welch(..., scaling="density")`` estimates from a sampled record.
    """
    v = _check_airspeed(airspeed_m_s)
    length, sigma = scales.length_m(axis), scales.sigma_m_s(axis)
    wt2 = (2.0 * math.pi * np.asarray(f_hz, dtype=float) * length / v) ** 2
    if axis == "u":
        h2 = sigma**2 * 2.0 * length / (math.pi * v) / (1.0 + wt2)
    else:
        h2 = sigma**2 * length / (math.pi * v) * (1.0 + 3.0 * wt2) / (1.0 + wt2) ** 2
    return 2.0 * math.pi * h2


@dataclass(frozen=True)
class _DiscreteModel:
    """Exact sampled model x[k+1] = Ad x[k] + w[k], w ~ N(0, Qd), y = C x; P its stationary covariance."""

    ad: np.ndarray
    qd: np.ndarray
    c: np.ndarray
    p: np.ndarray


def _discretise(a: np.ndarray, b: np.ndarray, c: np.ndarray, dt_s: float) -> _DiscreteModel:
    """Van Loan: expm([[-A, B q B^T], [0, A^T]] dt) gives Ad and Qd = int_0^dt e^{At} BqB^T e^{A^T t} dt."""
    n = a.shape[0]
    m = np.zeros((2 * n, 2 * n))
    m[:n, :n] = -a
    m[:n, n:] = NOISE_INTENSITY * (b @ b.T)
    m[n:, n:] = a.T
    e = scipy.linalg.expm(m * dt_s)
    ad = e[n:, n:].T
    qd = ad @ e[:n, n:]
    qd = 0.5 * (qd + qd.T)
    p = scipy.linalg.solve_discrete_lyapunov(ad, qd)
    return _DiscreteModel(ad=ad, qd=qd, c=c, p=0.5 * (p + p.T))


def _sqrt_cov(cov: np.ndarray) -> np.ndarray:
    """A square root S with S S^T = cov (Cholesky, or eigen-decomposition if cov is numerically singular)."""
    try:
        return np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        vals, vecs = np.linalg.eigh(cov)
        return vecs * np.sqrt(np.clip(vals, 0.0, None))


def _impulse_numerators(ad: np.ndarray, c: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """Denominator and, per column of g, numerator (in z^-1) of y = C (I - Ad z^-1)^-1 g_j e_j.

    Coefficients come from the Markov parameters C Ad^k g (no cancellation of poly(A - BC) - poly(A)).
    """
    n = ad.shape[0]
    den = np.poly(ad)  # [1, a1, ..., an]
    markov = [c @ np.linalg.matrix_power(ad, k) @ g for k in range(n)]  # each (1, ncols)
    nums = []
    for j in range(g.shape[1]):
        h = [float(mk[0, j]) for mk in markov]
        nums.append(np.array([sum(den[i] * h[k - i] for i in range(k + 1)) for k in range(n)]))
    return den, nums


def _simulate(model: _DiscreteModel, e: np.ndarray) -> np.ndarray:
    """Output y[0..N-1] of the exact state recursion driven by standard normals ``e`` (N x n).

    Row 0 draws x[0] ~ N(0, P); row k >= 1 draws w[k-1] ~ N(0, Qd). Run as IIR filters (``_iir``), one per
    state dimension: the same sample path as the Python loop, at compiled speed.
    """
    s_p, s_q = _sqrt_cov(model.p), _sqrt_cov(model.qd)
    n = model.ad.shape[0]
    y = np.zeros(e.shape[0])
    if e.shape[0] == 0:
        return y
    drive = e @ s_q.T  # rows: w[k-1]
    drive[0] = s_p @ e[0]  # x[0] enters as the first input
    # State-to-input maps are the identity; y[k] = sum_j sum_m C Ad^m e_j drive[k-m, j].
    den, nums = _impulse_numerators(model.ad, model.c, np.eye(n))
    for j in range(n):
        y += _iir(np.concatenate((nums[j], np.zeros(den.size - nums[j].size))), den, drive[:, j])
    return y


def gust_envelope(t_s: np.ndarray, t_on_s: float, t_off_s: float, ramp_s: float) -> np.ndarray:
    """On/off gain: 0 outside [t_on, t_off], raised-cosine ramps of ``ramp_s`` inside each end, 1 between."""
    if not t_off_s >= t_on_s:
        raise ValueError(f"gust window needs t_off_s >= t_on_s, got [{t_on_s!r}, {t_off_s!r}]")
    if not ramp_s >= 0.0:
        raise ValueError(f"gust ramp_s must be >= 0, got {ramp_s!r}")
    t = np.asarray(t_s, dtype=float)
    inside = (t >= t_on_s) & (t <= t_off_s)
    if ramp_s == 0.0:
        return inside.astype(float)
    # Fraction of a ramp completed at each end; min() keeps overlapping ramps continuous.
    frac = np.clip(np.minimum(t - t_on_s, t_off_s - t) / ramp_s, 0.0, 1.0)
    return np.where(inside, 0.5 * (1.0 - np.cos(math.pi * frac)), 0.0)


@njit(cache=True)
def _iir(b, a, x):  # noqa: ANN001, ANN202
    """y = (b / a)(z^-1) x for 1-D float arrays, ``b`` and ``a`` of one length and ``a[0] = 1`` (transposed direct
    form II, as ``scipy.signal.lfilter`` computes it, whose results it reproduces bit for bit). Compiled here rather
    than imported: ``scipy.signal`` costs every SITL process 0.8 s of start-up for this one function."""
    n = a.shape[0]
    z = np.zeros(n - 1)
    y = np.empty_like(x)
    for k in range(x.shape[0]):
        xk = x[k]
        yk = z[0] + b[0] * xk
        for i in range(n - 2):
            z[i] = z[i + 1] + xk * b[i + 1] - yk * a[i + 1]
        z[n - 2] = xk * b[n - 1] - yk * a[n - 1]
        y[k] = yk
    return y


@njit(cache=True)
def wind_interp(t_s, x, y, z, inv_dt):  # noqa: ANN001, ANN201
    """Linear interpolation at ``t_s`` (s) of the air velocity sampled every ``1 / inv_dt`` s in the 1-D
    arrays x, y, z (m/s), constant beyond their ends. Compiled: the physics reads it every step."""
    pos = t_s * inv_dt
    if pos <= 0.0:
        return (x[0], y[0], z[0])
    i = int(pos)
    last = x.shape[0] - 1
    if i >= last:
        return (x[last], y[last], z[last])
    f = pos - i
    x0, y0, z0 = x[i], y[i], z[i]
    return (x0 + f * (x[i + 1] - x0), y0 + f * (y[i + 1] - y0), z0 + f * (z[i + 1] - z0))


@dataclass(frozen=True, eq=False)
class GustSeries:
    """A gust record on the generator grid: t_s[k] = k dt_s (s), k = 0 .. n-1, the duration plus one step.

    ``raw_m_s`` (n x 3, m/s): stationary Dryden u, v, w (zeros for disabled axes); ``envelope`` (n): gain;
    ``wind_m_s`` (n x 3, m/s): envelope * raw + mean wind, world frame (x north, y west, z up).
    """

    t_s: np.ndarray
    dt_s: float
    raw_m_s: np.ndarray
    envelope: np.ndarray
    wind_m_s: np.ndarray
    scales: DrydenScales | None
    """None when the gust is disabled."""

    @cached_property
    def table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """(x, y, z, 1 / dt_s): the wind's components as contiguous arrays, the arguments of ``wind_interp``."""
        w = self.wind_m_s
        return (np.ascontiguousarray(w[:, 0]), np.ascontiguousarray(w[:, 1]), np.ascontiguousarray(w[:, 2]),
                1.0 / self.dt_s)

    def wind_at(self, t_s: float) -> tuple[float, float, float]:
        """World-frame air velocity (m/s; x north, y west, z up) at ``t_s`` (s), linear between grid points,
        constant beyond the ends of the record (``wind_interp``)."""
        return wind_interp(t_s, *self.table)


def _axis_rng(seed: int, axis_index: int) -> np.random.Generator:
    """Independent generator of one axis: a child of SeedSequence((seed, tag)) keyed by the axis index."""
    if seed < 0:
        raise ValueError(f"gust seed + seed_offset must be >= 0, got {seed}")
    return np.random.default_rng(np.random.SeedSequence((seed, _STREAM_TAG), spawn_key=(axis_index,)))


def _grid(duration_s: float, dt_s: float) -> np.ndarray:
    """t = k dt from 0 to the first grid point >= duration, plus one extra step."""
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"gust grid_dt_s must be > 0, got {dt_s!r}")
    if not (math.isfinite(duration_s) and duration_s >= 0.0):
        raise ValueError(f"gust duration must be finite and >= 0 s, got {duration_s!r}")
    steps = math.ceil(duration_s / dt_s - _GRID_SLACK) + 1
    return np.arange(steps + 1) * dt_s


def _series(
    t: np.ndarray,
    dt_s: float,
    raw: np.ndarray,
    env: np.ndarray,
    mean: np.ndarray,
    scales: DrydenScales | None,
) -> GustSeries:
    """Assemble a GustSeries with read-only arrays (its interpolation tables are built from them once)."""
    wind = env[:, None] * raw + mean
    for a in (t, raw, env, wind):
        a.setflags(write=False)
    return GustSeries(t, float(dt_s), raw, env, wind, scales)


def generate_gust(p: GustParams, duration_s: float, seed: int) -> GustSeries:
    """The gust of ``p`` over [0, duration_s] (s) for ``seed`` (+ ``p.seed_offset``); deterministic.

    Each axis draws from its own stream, so enabling or disabling one axis does not change the others, and a
    longer record extends a shorter one with the same seed. A disabled gust is the mean wind alone (and needs
    no airspeed).
    """
    t = _grid(duration_s, p.grid_dt_s)
    n = t.size
    raw = np.zeros((n, len(AXES)))
    mean = np.asarray(p.mean_wind_m_s, dtype=float)
    if mean.shape != (len(AXES),):
        raise ValueError(f"mean_wind_m_s must have 3 components (x, y, z), got {p.mean_wind_m_s!r}")
    unknown = sorted(set(p.axes) - set(AXES))
    if unknown:
        raise ValueError(f"unknown gust axis/axes {', '.join(unknown)}; expected a subset of u, v, w")
    if not p.enabled:
        return _series(t, p.grid_dt_s, raw, np.zeros(n), mean, None)
    v = _check_airspeed(p.airspeed_m_s)
    scales = dryden_scales(p.altitude_m, sigma_w_from_params(p))
    env = gust_envelope(t, p.t_on_s, p.t_off_s, p.ramp_s)
    for k, axis in enumerate(AXES):
        if axis not in p.axes:
            continue
        model = _discretise(*_continuous_model(axis, scales, v), p.grid_dt_s)
        e = _axis_rng(seed + p.seed_offset, k).standard_normal((n, model.ad.shape[0]))
        raw[:, k] = _simulate(model, e)
    return _series(t, p.grid_dt_s, raw, env, mean, scales)
