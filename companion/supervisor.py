"""The supervisor: how much of the law's correction to trust, frame by frame, from what the companion can see.

"Never worse than off": a correction computed from late, bursty or missing frames, by a starved process, from
an estimate the measurements contradict or on a model the identification says is wrong, acts on a payload that
has moved on (or is not the one modelled), and a stiff correction loop with tens of milliseconds of unseen delay
rings the payload instead of calming it. Per frame the supervisor turns each figure it can see into a health in
[0, 1] (1 up to its ``*_ok`` value, 0 from its ``*_bad`` value, linear between):

- **delay**: the frames' delay variation, ``arrival - frame time`` against its running minimum over
  ``baseline_window_s`` (the link's fixed latency and the clock offset cancel; what remains is jitter, a burst
  after a stall, or the companion reading late because it was starved), held at its peak over ``peak_window_s``;
- **gap**: the time since the previous frame, in frame periods (lost frames), the period being the median gap;
- **rate**: that median period against the shortest one seen (a slowed stream);
- **order**: frames repeated or older than the newest one, counted over ``order_window_s``;
- **age**: how old the frame's oldest sample (position, velocity, attitude, acceleration, thrust) is;
- **lag**: the companion's own processing lag (arrival to send) of the previous frame;
- **nis**: innovation consistency, the Kalman filter's normalised innovation squared, median over
  ``nis_window_s``;
- **model**: the identification's evidence that the model in use is wrong (``model_mismatch``);
- **saturation**: the share of frames over ``saturation_window_s`` whose correction sits at the law's position
  or velocity bound (``SaturationMeter``): the law asks for more than it may do;
- **swing**: the payload error the Kalman filter hides in its gust-force estimate as a tone at the payload's
  frequency (``companion.swing``): the law would act on a payload that is not where the filter says.

The health figure is the lowest; the weight follows it, falling at most ``1 / fade_down_s`` per second and
rising at most ``1 / fade_up_s``. The pipeline sends ``off + weight x (law - off)``: at weight 0 exactly the
mission reference. The correction's feed-forward (its velocity and acceleration, which the autopilot keeps
integrating while it waits for the next target) is further scaled by ``feed_forward``: the frame's own,
unheld, timing health. A late frame's correction is already stale when it is sent and is held until a next
one comes, so its feed-forward is dropped at once, while its position part fades. Pure: time is the frames'
own; the caller supplies arrival times (none in-process or in lockstep, where the simulation waits for the
companion and a wall-clock delay means nothing).
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass, field

from companion.identify import Identified
from companion.model import LawParams, NominalModel, SupervisorParams
from flightcore.records import Telemetry

PERIOD_SAMPLES = 50
"""Frame gaps kept for the median frame period."""
SATURATION_TOLERANCE = 1e-6
"""A correction within this fraction of a limit is at it (the target's arithmetic rounds)."""
INPUTS = ("delay", "gap", "rate", "order", "age", "lag", "nis", "model", "saturation", "swing")
"""The health inputs, in the order of ``Health.inputs``."""


def ramp_health(x: float, ok: float, bad: float) -> float:
    """1 at or below ``ok``, 0 at or above ``bad`` (or not finite), linear between."""
    if x <= ok:
        return 1.0
    if not x < bad:
        return 0.0
    return (bad - x) / (bad - ok)


def sample_age_s(tel: Telemetry) -> float:
    """Age at frame time of the oldest sample the pipeline uses (inf if one never came)."""
    return tel.t_s - min(tel.pos_t_s, tel.vel_t_s, tel.att_t_s, tel.accel_t_s, tel.thrust_t_s)


def model_mismatch(idn: Identified | None, model: NominalModel) -> float:
    """How far (relative) the identified payload is from the model in use, beyond one sigma of the
    identification's uncertainty (0: consistent, or nothing identified yet)."""
    if idn is None:
        return 0.0
    dm = abs(idn.mass_kg / model.payload_mass_kg - 1.0) - idn.mass_rel_std
    dk = abs(idn.stiffness_n_m / model.stiffness_n_m - 1.0) - idn.stiffness_rel_std
    return max(0.0, dm, dk)


@dataclass(frozen=True, slots=True)
class FrameSignals:
    """What the companion saw of one frame besides its times (the supervisor's inputs; defaults: all well)."""

    sample_age_s: float = 0.0
    nis: float = math.nan
    """The estimator's normalised innovation squared (NaN: none, e.g. the observer)."""
    model_mismatch: float = 0.0
    correction: tuple[float, float, float] | None = None
    """The law's vertical correction (dz m, dvz m/s, daz m/s^2) over the reference, before the fade."""
    swing_m: float = 0.0
    """The payload error hidden in the gust-force estimate (``companion.swing.SwingMeter``)."""


@dataclass(frozen=True, slots=True)
class Health:
    """One frame's figures, healths and the resulting weight (for the log and the tests)."""

    delay_var_s: float
    gap_periods: float
    lag_s: float
    target: float
    """The health figure: the lowest input health."""
    weight: float
    inputs: tuple[float, ...] = ()
    """Each input's health, in the order of ``INPUTS``."""
    feed_forward: float = 1.0
    nis_median: float = 0.0
    model_mismatch: float = 0.0
    saturated_share: float = 0.0

    @property
    def cause(self) -> str:
        """The input with the lowest health ('' when all are whole)."""
        if not self.inputs or min(self.inputs) >= 1.0:
            return ""
        return INPUTS[self.inputs.index(min(self.inputs))]


class _WindowMin:
    """Running minimum (or, negated, maximum) of (t, v) samples over the last ``window_s`` seconds."""

    def __init__(self, window_s: float) -> None:
        self.window_s = window_s
        self._q: deque[tuple[float, float]] = deque()

    def push(self, t: float, v: float) -> float:
        q = self._q
        while q and q[-1][1] >= v:
            q.pop()
        q.append((t, v))
        while q[0][0] < t - self.window_s:
            q.popleft()
        return q[0][1]


@dataclass
class _Window:
    """(t, v) samples of the last ``window_s`` seconds: their sum, share and median (a sorted copy is kept, so a
    frame costs a bisection, not a sort)."""

    window_s: float
    q: deque[tuple[float, float]] = field(default_factory=deque)
    total: float = 0.0
    ordered: list[float] = field(default_factory=list)

    def push(self, t: float, v: float) -> None:
        self.q.append((t, v))
        self.total += v
        bisect.insort(self.ordered, v)
        self.expire(t)

    def expire(self, t: float) -> None:
        while self.q and self.q[0][0] < t - self.window_s:
            v = self.q.popleft()[1]
            self.total -= v
            del self.ordered[bisect.bisect_left(self.ordered, v)]

    def median(self) -> float:
        return self.ordered[len(self.ordered) // 2] if self.ordered else math.nan

    def share(self) -> float:
        return self.total / len(self.q) if self.q else 0.0


class SaturationMeter:
    """Whether a correction sits at one of the law's position or velocity bounds
    (``companion.laws.CorrectionLimiter``'s). The acceleration bound and the rate bounds are not counted: there
    the law works in a strong gust (case 2's sits at its acceleration bound on 3 % of the frames, for whole
    seconds, and is three times better than off); a position or velocity correction at its bound is one the law
    cannot make (never in a nominal case 1 or case 2 flight)."""

    def __init__(self, p: LawParams) -> None:
        self.amp = (p.max_dz_m, p.max_dvz_m_s)

    def saturated(self, corr: tuple[float, float, float]) -> bool:
        tol = 1.0 - SATURATION_TOLERANCE
        return abs(corr[0]) >= tol * self.amp[0] or abs(corr[1]) >= tol * self.amp[1]


class Supervisor:
    """Weight of the correction, updated on each frame (``update``)."""

    def __init__(self, p: SupervisorParams, law: LawParams | None = None) -> None:
        self.p = p
        self.weight = 1.0
        self.feed_forward = 1.0
        self.health: Health | None = None
        self._t = -math.inf
        self._gaps: deque[float] = deque(maxlen=PERIOD_SAMPLES)
        self._best_period = math.inf
        self._base = _WindowMin(p.baseline_window_s)
        self._peak = _WindowMin(p.peak_window_s)
        self._disorder = _Window(p.order_window_s)
        self._nis = _Window(p.nis_window_s)
        self._sat = _Window(p.saturation_window_s)
        self._meter = SaturationMeter(law) if law is not None else None

    def update(self, frame_t_s: float, arrival_s: float | None = None, lag_s: float = 0.0,
               sig: FrameSignals | None = None) -> float:
        """The weight for the frame of time ``frame_t_s`` that arrived at ``arrival_s`` (any clock; None: on
        time), the previous frame having taken ``lag_s`` from arrival to send, with what else was seen of it."""
        p = self.p
        sig = sig or FrameSignals()
        dt = frame_t_s - self._t
        if math.isfinite(self._t) and not dt > 0.0:  # repeated or out of order: counted, no new evidence
            self._disorder.push(self._t, 1.0)
            self.feed_forward = 0.0  # its correction is older than the one the autopilot holds
            return self.weight
        self.feed_forward = 1.0
        if not math.isfinite(dt):  # the first frame
            self._t = frame_t_s
            return self.weight
        self._t = frame_t_s
        self._gaps.append(dt)
        period = sorted(self._gaps)[len(self._gaps) // 2]
        if len(self._gaps) == self._gaps.maxlen:
            self._best_period = min(self._best_period, period)
        gap = dt / period if period > 0.0 else 1.0
        delay_var = 0.0
        if arrival_s is not None and math.isfinite(arrival_s):
            delay = arrival_s - frame_t_s
            delay_var = delay - self._base.push(frame_t_s, delay)
        own_delay_var = delay_var
        delay_var = -self._peak.push(frame_t_s, -delay_var)  # the peak over the last peak_window_s
        self._disorder.expire(frame_t_s)
        if math.isfinite(sig.nis):
            self._nis.push(frame_t_s, sig.nis)
        else:
            self._nis.expire(frame_t_s)
        if sig.correction is not None and self._meter is not None:
            self._sat.push(frame_t_s, float(self._meter.saturated(sig.correction)))
        nis = self._nis.median() if len(self._nis.q) >= p.nis_min_frames else 0.0
        inputs = (
            ramp_health(delay_var, p.delay_var_ok_s, p.delay_var_bad_s),
            ramp_health(gap, p.gap_ok_periods, p.gap_bad_periods),
            ramp_health(period / self._best_period if math.isfinite(self._best_period) else 1.0,
                        p.rate_ok_ratio, p.rate_bad_ratio),
            ramp_health(len(self._disorder.q), p.order_ok_frames, p.order_bad_frames),
            ramp_health(sig.sample_age_s, p.age_ok_s, p.age_bad_s),
            ramp_health(lag_s, p.lag_ok_s, p.lag_bad_s),
            ramp_health(nis, p.nis_ok, p.nis_bad),
            ramp_health(sig.model_mismatch, p.model_ok_rel, p.model_bad_rel),
            ramp_health(self._sat.share(), p.saturation_ok_share, p.saturation_bad_share),
            ramp_health(sig.swing_m, p.swing_ok_m, p.swing_bad_m),
        )
        target = min(inputs)
        # the frame's own timing (not held at its peak): whether its correction is still current when sent
        self.feed_forward = min(ramp_health(own_delay_var, p.delay_var_ok_s, p.delay_var_bad_s), inputs[1],
                                inputs[4], inputs[5])
        step = min(dt, p.max_step_s)
        if target < self.weight:
            self.weight = max(target, self.weight - step / p.fade_down_s)
        else:
            self.weight = min(target, self.weight + step / p.fade_up_s)
        self.health = Health(delay_var, gap, lag_s, target, self.weight, inputs, self.feed_forward, nis,
                             sig.model_mismatch, self._sat.share())
        return self.weight
