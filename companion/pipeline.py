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
from companion.supervisor import Supervisor
from flightcore.records import Target, Telemetry
from flightcore.trajectory import RefSample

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


def faded(target: Target, ref: RefSample, weight: float) -> Target:
    """``ref + weight x (target - ref)`` in position, velocity and acceleration (the heading is the target's)."""

    def mix(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float]:
        return (b[0] + weight * (a[0] - b[0]), b[1] + weight * (a[1] - b[1]), b[2] + weight * (a[2] - b[2]))

    return Target(mix(target.pos_m, ref.pos), mix(target.vel_m_s, ref.vel), mix(target.acc_m_s2, ref.acc),
                  target.yaw_rad, target.yaw_rate_rad_s)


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
        self.supervisor = Supervisor(cfg.supervisor)

    def on_telemetry(self, tel: Telemetry) -> Target:
        """The target for a frame that arrived on time (in-process, lockstep)."""
        return self.on_frame(tel)

    def on_frame(self, tel: Telemetry, arrival_s: float | None = None, lag_s: float = 0.0) -> Target:
        """The target for frame ``tel``, which arrived at ``arrival_s`` (any clock; None: on time), the previous
        frame having taken ``lag_s`` from arrival to send: the law's, faded towards the mission reference by the
        supervisor's weight."""
        self.frames += 1
        self.estimate = self.estimator.update(tel)
        t_m = tel.t_s - self.mission_t0_s
        ref = self.reference.sample(max(0.0, t_m))
        target = self.law.target(t_m, ref, self.estimate)
        w = self.supervisor.update(tel.t_s, arrival_s, lag_s)
        if w >= 1.0 or self.law.name == "off":
            return target
        return faded(target, ref, w)

    def diagnostics(self) -> Mapping[str, float]:
        e = self.estimate
        return {
            "zp_hat_m": e.zp_m if e else math.nan,
            "gust_force_hat_n": e.gust_force_n if e else math.nan,
            "nis": e.nis if e else math.nan,
            "gust_weight": e.gust_weight if e else math.nan,
            "d_est_m": getattr(self.law, "d_est_m", math.nan),
            "correction_m": getattr(self.law, "last_correction_m", math.nan),
            "weight": self.supervisor.weight,
        }
