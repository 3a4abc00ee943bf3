"""The companion's per-frame work, transport-agnostic: telemetry frame -> estimate -> law -> target.

The same object runs in-process (``sitl.sim.run``) and behind the MAVLink daemon, so the two differ only by the
transport. Time is the frame's timestamp, never a wall clock.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from companion.estimators import Estimate, Estimator
from companion.kalman import PayloadKalman
from companion.laws import ImprovedLaw, Law, OffLaw, PaperLaw, ReferenceFn
from companion.model import CompanionConfig
from companion.observer import ReducedOrderObserver
from flightcore.records import Target, Telemetry

LAWS = ("off", "paper", "improved")
ESTIMATORS = ("observer", "kalman")
DEFAULT_ESTIMATOR = {"off": "kalman", "paper": "observer", "improved": "kalman"}
"""The paper's law runs on the paper's observer; ours on the Kalman filter; ``off`` still estimates (scored)."""


def make_estimator(kind: str, cfg: CompanionConfig, initial_zp_offset_m: float = 0.0) -> Estimator:
    if kind == "observer":
        return ReducedOrderObserver(cfg.model, cfg.observer, initial_zp_offset_m)
    if kind == "kalman":
        return PayloadKalman(cfg.model, cfg.kalman, initial_zp_offset_m)
    raise ValueError(f"unknown estimator {kind!r}; choose from {', '.join(ESTIMATORS)}")


def make_law(kind: str, cfg: CompanionConfig, reference: ReferenceFn) -> Law:
    if kind == "off":
        return OffLaw()
    if kind == "paper":
        return PaperLaw(cfg.model, cfg.law)
    if kind == "improved":
        return ImprovedLaw(cfg.model, cfg.law, reference)
    raise ValueError(f"unknown attenuation law {kind!r}; choose from {', '.join(LAWS)}")


class CompanionPipeline:
    """Estimator + law over a mission reference whose time zero is ``mission_t0_s`` of the vehicle's clock."""

    def __init__(
        self,
        cfg: CompanionConfig,
        reference: ReferenceFn,
        law: str = "improved",
        estimator: str | None = None,
        mission_t0_s: float = 0.0,
        initial_zp_offset_m: float = 0.0,
    ) -> None:
        self.cfg = cfg
        self.reference = reference
        self.estimator_kind = estimator or DEFAULT_ESTIMATOR[law]
        self.estimator = make_estimator(self.estimator_kind, cfg, initial_zp_offset_m)
        self.law = make_law(law, cfg, reference)
        self.mission_t0_s = mission_t0_s
        self.estimate: Estimate | None = None
        self.frames = 0

    def on_telemetry(self, tel: Telemetry) -> Target:
        self.frames += 1
        self.estimate = self.estimator.update(tel)
        t_m = tel.t_s - self.mission_t0_s
        ref = self.reference.sample(max(0.0, t_m))
        return self.law.target(t_m, ref, self.estimate)

    def diagnostics(self) -> Mapping[str, float]:
        e = self.estimate
        return {
            "zp_hat_m": e.zp_m if e else math.nan,
            "gust_force_hat_n": e.gust_force_n if e else math.nan,
            "nis": e.nis if e else math.nan,
            "gust_weight": e.gust_weight if e else math.nan,
            "d_est_m": getattr(self.law, "d_est_m", math.nan),
            "correction_m": getattr(self.law, "last_correction_m", math.nan),
        }
