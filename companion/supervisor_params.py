"""The supervisor's parameters (``companion.supervisor``): the health ramps of its inputs and its fades.

Apart from ``companion.model`` (which re-exports them) only to keep that module readable in one sitting; loaded
from the ``[supervisor]`` table of the tuning files like the other parameter sets.
"""

from __future__ import annotations

from dataclasses import dataclass

from flightcore.config import check_ranges


@dataclass(frozen=True)
class SupervisorParams:
    """How much of the correction the supervisor trusts (``companion.supervisor``): health ramps and fades."""

    delay_var_ok_s: float = 0.005
    """Frame-delay variation (jitter, stalls, a busy machine's scheduling) still fully trusted: half a 100 Hz
    frame."""
    delay_var_bad_s: float = 0.020
    """Delay variation at which the correction is off. The reverse direction (our targets) is not seen and is
    about as late, so the loop's delay is about twice this; at 20 ms of jitter each way the correction made the
    payload tens of times worse than off in the robustness campaign (docs/estimation.md, "The supervisor")."""
    gap_ok_periods: float = 2.5
    """Frame gaps (in frame periods) still trusted: one lost frame in a row."""
    gap_bad_periods: float = 6.0
    lag_ok_s: float = 0.005
    """The companion's own arrival-to-send time still trusted (median 0.2 ms on an idle machine)."""
    lag_bad_s: float = 0.025
    rate_ok_ratio: float = 1.5
    """Median frame period over the shortest seen still trusted (a stream slowed to two thirds)."""
    rate_bad_ratio: float = 3.0
    order_ok_frames: float = 1.0
    """Frames repeated or out of order within ``order_window_s`` still trusted (a link that reorders is bad)."""
    order_bad_frames: float = 5.0
    order_window_s: float = 2.0
    age_ok_s: float = 0.035
    """Age of the frame's oldest sample still trusted: a lost message at 50 Hz plus the realistic profile's
    10 ms latency."""
    age_bad_s: float = 0.15
    nis_ok: float = 2000.0
    """Median NIS over ``nis_window_s`` still trusted: with the ideal profile's tiny noise single frames reach
    10^3..10^4 inside a gust; a 2 s median stays below 470 in every nominal case 1 flight (``failsafe``)."""
    nis_bad: float = 8000.0
    """Median NIS at which the correction is off (the failsafe switches the law off for good at 10^4)."""
    nis_window_s: float = 1.0
    nis_min_frames: int = 20
    """Fewer NIS samples than this in the window say nothing yet."""
    model_ok_rel: float = 0.6
    """Identified payload mass or stiffness this far (relative, beyond one sigma) from the model in use still
    trusted. Wide: the identification drifts (realistic case 1 seed 1: the stiffness to 1.6x the true one at
    1-sigma 8 %) while the law on the declared, true, model works; only a gross contradiction counts."""
    model_bad_rel: float = 0.9
    """(The identification is kept within 0.5-2x of the declared values: 1 is the most it can say.)"""
    saturation_ok_share: float = 0.2
    """Share of the frames over ``saturation_window_s`` whose correction is at its position or velocity bound
    still trusted (``companion.supervisor.SaturationMeter``; never reached in a nominal case 1 or 2 flight)."""
    saturation_bad_share: float = 0.6
    saturation_window_s: float = 1.0
    swing_ok_m: float = 0.005
    """Payload error hidden in the gust-force estimate as a tone at the payload's frequency
    (``companion.swing``, the Kalman filter's ``swing_m``) still trusted: a gust's force does not fit a tone
    (in nominal flights the meter reads 0), and a few millimetres are the calm filter's own residue."""
    swing_bad_m: float = 0.02
    """Hidden error at which the correction is off (case 1 at 2.5x its gust, seed 309: 60-120 mm after the gust,
    where the law pumped the payload)."""
    fade_down_s: float = 0.5
    """From full correction to none in at most this long once health drops (the issue asks within 1 s)."""
    fade_up_s: float = 3.0
    """From none back to full once healthy again: slower, so that a recurring fault keeps it down."""
    baseline_window_s: float = 10.0
    """Window of the running minimum of the frames' delay (the link's fixed latency and the clock offset)."""
    peak_window_s: float = 1.0
    """The delay variation counts at its peak over this window, so that jitter does not flicker the weight."""
    max_step_s: float = 0.1
    """Longest frame interval credited to a fade (a long gap is not a long healthy stretch)."""

    def __post_init__(self) -> None:
        for ok, bad in (("delay_var_ok_s", "delay_var_bad_s"), ("gap_ok_periods", "gap_bad_periods"),
                        ("lag_ok_s", "lag_bad_s"), ("rate_ok_ratio", "rate_bad_ratio"),
                        ("order_ok_frames", "order_bad_frames"), ("age_ok_s", "age_bad_s"), ("nis_ok", "nis_bad"),
                        ("model_ok_rel", "model_bad_rel"), ("saturation_ok_share", "saturation_bad_share"),
                        ("swing_ok_m", "swing_bad_m")):
            if not getattr(self, bad) > getattr(self, ok) >= 0.0:
                raise ValueError(f"need 0 <= {ok} < {bad}, got {getattr(self, ok)}, {getattr(self, bad)}")
        check_ranges(self, positive=("fade_down_s", "fade_up_s", "baseline_window_s", "peak_window_s", "max_step_s",
                                     "order_window_s", "nis_window_s", "saturation_window_s"),
                     non_negative=("nis_min_frames",))
