"""Payload metrics, computed from truth only, shared by every runner (in-process and over MAVLink).

All integrals are trapezoidal over the logged samples. ``z_d`` is the uncorrected mission reference of the UAV's
height; the payload's nominal height is z_d - l_b (the paper's index) or z_d - l_b - delta, the static hanging
position with sag delta = m_p g / k_p (the index that measures vibration rather than sag).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from sitl.mav.crash import IMPACT_SPEED_M_S, INVERTED_TILT_RAD
from sitl.mav.landing import LAND_DETECT_Z_M

METRIC_KEYS = (
    "iae_lit_m_s",
    "iae_dyn_m_s",
    "peak_dyn_m",
    "payload_acc_rms_m_s2",
    "uav_track_rms_m",
    "observer_rms_m",
)


@dataclass(frozen=True)
class Metrics:
    iae_lit_m_s: float
    iae_dyn_m_s: float
    peak_dyn_m: float
    payload_acc_rms_m_s2: float
    uav_track_rms_m: float
    observer_rms_m: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def _trapz(y: np.ndarray, t: np.ndarray) -> float:
    return float(np.trapezoid(y, t)) if len(t) > 1 else 0.0


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else math.nan


def dyn_deviation_m(zp_m: np.ndarray, z_d_m: np.ndarray, rest_length_m: float, sag_m: float) -> np.ndarray:
    """|z_p - (z_d - l_b - delta)| (m): the payload's distance from its static hanging position under the
    reference, the integrand of IAE_dyn."""
    return np.abs(zp_m - (z_d_m - rest_length_m - sag_m))


def compute_metrics(
    t_s: np.ndarray,
    zp_m: np.ndarray,
    azp_m_s2: np.ndarray,
    uav_pos_m: np.ndarray,
    ref_pos_m: np.ndarray,
    rest_length_m: float,
    sag_m: float,
    acc_from_s: float,
    zp_hat_m: np.ndarray | None = None,
    zp_at_hat_m: np.ndarray | None = None,
) -> Metrics:
    """Metrics of one flight.

    t_s (n,), zp_m (n,) true payload height, azp_m_s2 (n,) its vertical acceleration, uav_pos_m (n, 3) true UAV
    position, ref_pos_m (n, 3) uncorrected mission reference; payload acceleration RMS counts samples from
    ``acc_from_s`` (after the take-off transient); zp_hat_m the companion's estimates, if any, and zp_at_hat_m the
    true payload height at the same instants.
    """
    z_d = ref_pos_m[:, 2]
    dev_lit = np.abs(zp_m - (z_d - rest_length_m))
    dev_dyn = dyn_deviation_m(zp_m, z_d, rest_length_m, sag_m)
    after = t_s >= acc_from_s
    track = np.linalg.norm(uav_pos_m - ref_pos_m, axis=1)
    obs = math.nan
    if zp_hat_m is not None and zp_at_hat_m is not None:
        ok = np.isfinite(zp_hat_m)
        obs = _rms(zp_hat_m[ok] - zp_at_hat_m[ok])
    return Metrics(
        iae_lit_m_s=_trapz(dev_lit, t_s),
        iae_dyn_m_s=_trapz(dev_dyn, t_s),
        peak_dyn_m=float(np.max(dev_dyn)) if len(dev_dyn) else math.nan,
        payload_acc_rms_m_s2=_rms(azp_m_s2[after]),
        uav_track_rms_m=_rms(track),
        observer_rms_m=obs,
    )


def first_stage_end_s(t_s: np.ndarray, stage: np.ndarray) -> float:
    """Time the reference leaves its first stage (the take-off), or the end of the log."""
    later = np.nonzero(stage != stage[0])[0]
    return float(t_s[later[0]]) if len(later) else float(t_s[-1])


def metrics_from_log(log) -> Metrics:  # log: sitl.sim.SimLog
    """Metrics of an in-process ``SimLog``."""
    sc = log.scenario
    st = log["state"]
    return compute_metrics(
        t_s=log["t"],
        zp_m=st[:, 6],
        azp_m_s2=log["azp"],
        uav_pos_m=st[:, 0:3],
        ref_pos_m=log["ref"][:, 0:3],
        rest_length_m=sc.plant.payload.rest_length_m,
        sag_m=sc.sag_m,
        acc_from_s=first_stage_end_s(log["t"], log["stage"]),
        zp_hat_m=log.arrays.get("diag_zp_hat_m"),
        zp_at_hat_m=log.arrays.get("frame_zp"),
    )


def crashed_from_states(z_m: np.ndarray, vz_m_s: np.ndarray, phi_rad: np.ndarray, theta_rad: np.ndarray) -> bool:
    """Whether a logged flight crashed by the SITL crash check's impact criteria (upside down, or at the ground
    descending too fast); for logs without the SITL's own ``crashed`` flag (in-process runs)."""
    upside_down = np.cos(phi_rad) * np.cos(theta_rad) < math.cos(INVERTED_TILT_RAD)
    hit = (z_m <= LAND_DETECT_Z_M) & (vz_m_s < -IMPACT_SPEED_M_S)
    return bool(np.any(upside_down | hit))


def crashed_from_log(log) -> bool:  # log: sitl.sim.SimLog
    """``crashed_from_states`` of an in-process ``SimLog`` (state columns z, vz, phi, theta)."""
    st = log["state"]
    return crashed_from_states(st[:, 2], st[:, 9], st[:, 3], st[:, 4])


PERCENT = 100.0


def against_off(runs: list[dict], offs: list[dict]) -> tuple[list[float], list[float]]:
    """Per seed, a law's flights against ``off`` of the same seed (JSON run records, paired in order): the
    IAE_dyn reduction (%) and the payload acceleration RMS over ``off``'s."""
    red = [PERCENT * (1.0 - r["iae_dyn_m_s"] / o["iae_dyn_m_s"]) for r, o in zip(runs, offs, strict=True)]
    acc = [r["payload_acc_rms_m_s2"] / o["payload_acc_rms_m_s2"] for r, o in zip(runs, offs, strict=True)]
    return red, acc
