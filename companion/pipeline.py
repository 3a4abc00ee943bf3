"""The companion's per-frame work, transport-agnostic: telemetry frame -> estimate -> law -> target.

The same object runs in-process (``sitl.sim.run``) and behind the MAVLink daemon, so the two differ only by the
transport. Time is the frame's timestamp, never a wall clock.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace

from companion import swing
from companion.estimators import Estimate, Estimator
from companion.excitation import burst, first_hold_s
from companion.identify import Identified, PayloadIdentifier
from companion.kalman import PayloadKalman
from companion.laws import ImprovedLaw, Law, OffLaw, PaperLaw, ReferenceFn
from companion.laws_cascade import CascadeLaw
from companion.model import AutopilotModel, CompanionConfig
from companion.observer import ReducedOrderObserver
from companion.supervisor import INPUTS, FrameSignals, Supervisor, model_mismatch, sample_age_s
from flightcore.records import Target, Telemetry
from flightcore.trajectory import RefSample

LAWS = ("off", "paper", "improved")
SCHEDULE_EVERY_FRAMES = 10
"""The identified payload is looked at every this many frames (10 Hz at 100 Hz telemetry): it moves slowly."""
ESTIMATORS = ("observer", "kalman")
WARM_UP_FRAMES = 3
"""Made-up frames ``warm_up`` runs: the first starts the estimator, the next ones run every kernel once."""
WARM_UP_PERIOD_S = 0.01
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
    if kind == "improved" and cfg.autopilot.kind == "arducopter":  # the cascade's own form of the law
        return CascadeLaw(cfg.model, cfg.law, cfg.autopilot, reference)
    if kind == "improved":
        return ImprovedLaw(cfg.model, cfg.law, reference, cfg.kalman.pos_std_m)
    raise ValueError(f"unknown attenuation law {kind!r}; choose from {', '.join(LAWS)}")


def faded(target: Target, ref: RefSample, weight: float, feed_forward: float = 1.0) -> Target:
    """``ref + weight x (target - ref)`` in position, and ``weight x feed_forward`` of it in velocity and
    acceleration (the heading is the target's)."""

    def mix(a: tuple[float, ...], b: tuple[float, ...], w: float) -> tuple[float, float, float]:
        return (b[0] + w * (a[0] - b[0]), b[1] + w * (a[1] - b[1]), b[2] + w * (a[2] - b[2]))

    w_ff = weight * feed_forward
    return Target(mix(target.pos_m, ref.pos, weight), mix(target.vel_m_s, ref.vel, w_ff),
                  mix(target.acc_m_s2, ref.acc, w_ff), target.yaw_rad, target.yaw_rate_rad_s)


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
        self.supervisor = Supervisor(cfg.supervisor, cfg.law)
        self.identifier = (PayloadIdentifier(cfg.model, cfg.identify)
                           if cfg.identify.enabled and isinstance(self.estimator, PayloadKalman) else None)
        """Online identification of the payload (the Kalman filter's and the law's model follow it)."""
        self.identified: Identified | None = None
        self.model_updates = 0
        ex = cfg.excitation
        excite = ex.enabled and self.identifier is not None and isinstance(self.law, ImprovedLaw)
        self.excite_at_s = first_hold_s(reference, ex) if excite else None
        """Mission time of the identification's excitation burst (None: none; the cascade form's targets are
        kept within the autopilot's jerk limit, which a burst added to them would break)."""
        self._excite_omega: float | None = None
        self._observe = getattr(self.law, "observe_telemetry", None)
        """A law that reads the frame itself (``CascadeLaw``: the thrust and the IMU)."""
        self._hold_law = OffLaw()
        """The target while the identification's hover look is open (``IdentifyParams.hover_window_s``)."""

    def set_autopilot(self, autopilot: AutopilotModel) -> None:
        """Fly with this model of the autopilot (its published parameters, read at connect): the law is made
        again for it if it differs from the configuration's."""
        if autopilot == self.cfg.autopilot:
            return
        self.cfg = replace(self.cfg, autopilot=autopilot)
        model = getattr(self.estimator, "model", self.cfg.model)  # an identified payload's, if one was applied
        self.law = make_law(self.law.name, replace(self.cfg, model=model), self.reference)
        self._observe = getattr(self.law, "observe_telemetry", None)

    def _schedule(self, idn: Identified | None, restart: bool = False) -> None:
        """Give the estimator and the law the identified payload once it is sure of it and it has moved, in calm
        air (``restart``: the estimator starts again on it, as if it had been declared: the hover look's, before
        the law has acted)."""
        self.identified = idn
        if idn is None:
            return
        p = self.cfg.identify
        est = self.estimate
        # in a gust, wait: the static gust force that set_model moves into the spring is the gust's (where the
        # Kalman filter tells a gust from calm air: its calm filter on; otherwise its gust weight is always 1)
        tells = self.cfg.kalman.calm_gust_force_psd > 0.0
        if not restart and tells and est is not None and est.gust_weight > p.apply_max_gust_weight:
            return
        cur = self.estimator.model  # type: ignore[attr-defined]

        def moved(new: float, old: float, rel_std: float, max_rel_std: float, sigmas: float) -> bool:
            """A move the identification is sure of: large enough, and large against its own uncertainty."""
            change = abs(new / old - 1.0)
            return rel_std <= max_rel_std and change >= max(p.apply_rel_change, sigmas * rel_std)

        m_moved = moved(idn.mass_kg, cur.payload_mass_kg, idn.mass_rel_std, p.apply_max_rel_std, p.apply_sigmas)
        # k = m_p w^2: the stiffness moves only once the mass it is made of is known; upwards on less evidence
        stiffer = idn.stiffness_n_m > cur.stiffness_n_m and p.apply_sigmas_stiffer > 0.0
        k_moved = idn.mass_rel_std <= p.apply_max_rel_std and moved(
            idn.stiffness_n_m, cur.stiffness_n_m, idn.stiffness_rel_std, p.apply_max_stiffness_rel_std,
            p.apply_sigmas_stiffer if stiffer else p.apply_sigmas)
        confirm = getattr(self.law, "model_confirmed", None)
        if idn.mass_rel_std <= p.apply_max_rel_std and confirm is not None:
            confirm()  # the mass is known (and applied below if it moved): a static force is no longer its error
        if m_moved or k_moved:
            m = idn.mass_kg if m_moved or idn.mass_rel_std <= p.apply_rel_change else cur.payload_mass_kg
            k = idn.stiffness_n_m if k_moved or idn.stiffness_rel_std <= p.apply_rel_change else cur.stiffness_n_m
            new = replace(cur, payload_mass_kg=m, stiffness_n_m=k)
            if restart:
                self.estimator = make_estimator(self.estimator_kind, replace(self.cfg, model=new))
            else:
                self.estimator.set_model(new)  # type: ignore[attr-defined]
            self.law.set_model(new)
            self.model_updates += 1

    def on_telemetry(self, tel: Telemetry) -> Target:
        """The target for a frame that arrived on time (in-process, lockstep)."""
        return self.on_frame(tel)

    def on_frame(self, tel: Telemetry, arrival_s: float | None = None, lag_s: float = 0.0) -> Target:
        """The target for frame ``tel``, which arrived at ``arrival_s`` (any clock; None: on time), the previous
        frame having taken ``lag_s`` from arrival to send: the law's, faded towards the mission reference by the
        supervisor's weight."""
        self.frames += 1
        hold = False
        idf = self.identifier
        if idf is not None:
            looking = idf.hover_pending
            idf.update(tel)
            # (the cascade form is not held: its first target after the reference would break the jerk limit)
            hold = idf.hover_pending and isinstance(self.law, ImprovedLaw)
            if looking and not idf.hover_pending:  # the hover look has just ended: start on what it found
                self._schedule(idf.result(), restart=True)
            elif self.frames % SCHEDULE_EVERY_FRAMES == 0:
                self._schedule(idf.result())
        self.estimate = self.estimator.update(tel)
        t_m = tel.t_s - self.mission_t0_s
        ref = self.reference.sample(max(0.0, t_m))
        if self._observe is not None:
            self._observe(tel)
        # no correction before the hover look has ended: the law starts on the mass it finds
        target = self._hold_law.target(t_m, ref, None) if hold else self.law.target(t_m, ref, self.estimate)
        if self.excite_at_s is not None and t_m >= self.excite_at_s:
            target = self._excite(target, t_m - self.excite_at_s)
        corr = (target.pos_m[2] - ref.pos[2], target.vel_m_s[2] - ref.vel[2], target.acc_m_s2[2] - ref.acc[2])
        model = getattr(self.estimator, "model", self.cfg.model)
        nis = self.estimate.nis if self.estimate is not None else math.nan
        swing_m = self.estimate.swing_m if self.estimate is not None else 0.0
        sig = FrameSignals(sample_age_s(tel), nis, model_mismatch(self.identified, model), corr, swing_m=swing_m)
        w = self.supervisor.update(tel.t_s, arrival_s, lag_s, sig)
        ff = self.supervisor.feed_forward
        if (w >= 1.0 and ff >= 1.0) or self.law.name == "off":
            return target
        return faded(target, ref, w, ff)

    def _excite(self, target: Target, tau_s: float) -> Target:
        """The target with the excitation burst added to its height, at the spring frequency the companion
        believes in when the burst starts."""
        if tau_s > self.cfg.excitation.duration_s:
            self.excite_at_s = None
            return target
        if self._excite_omega is None:  # fixed for the burst: a model update during it must not jump its phase
            m = getattr(self.estimator, "model", self.cfg.model)
            self._excite_omega = math.sqrt(m.stiffness_n_m / m.payload_mass_kg)
        dz, dvz, daz = burst(tau_s, self._excite_omega, self.cfg.excitation)
        p, v, a = target.pos_m, target.vel_m_s, target.acc_m_s2
        return Target((p[0], p[1], p[2] + dz), (v[0], v[1], v[2] + dvz), (a[0], a[1], a[2] + daz),
                      target.yaw_rad, target.yaw_rate_rad_s)

    def health_cause(self) -> str:
        """The supervisor's weakest input of the latest frame ('' when all are whole)."""
        h = self.supervisor.health
        return h.cause if h is not None else ""

    def diagnostics(self) -> Mapping[str, float]:
        e = self.estimate
        h = self.supervisor.health
        return {
            "zp_hat_m": e.zp_m if e else math.nan,
            "gust_force_hat_n": e.gust_force_n if e else math.nan,
            "nis": e.nis if e else math.nan,
            "gust_weight": e.gust_weight if e else math.nan,
            "swing_m": e.swing_m if e else math.nan,
            "d_est_m": getattr(self.law, "d_est_m", math.nan),
            "correction_m": getattr(self.law, "last_correction_m", math.nan),
            "weight": self.supervisor.weight,
            "health": h.target if h else 1.0,
            "feed_forward": self.supervisor.feed_forward,
            **{f"health_{k}": v for k, v in zip(INPUTS, h.inputs if h else (1.0,) * len(INPUTS), strict=True)},
            "id_mass_kg": self.identified.mass_kg if self.identified else math.nan,
            "id_stiffness_n_m": self.identified.stiffness_n_m if self.identified else math.nan,
        }


def warm_up(cfg: CompanionConfig, reference: ReferenceFn, law: str = "improved", estimator: str | None = None) -> None:
    """Run a throwaway pipeline on a few made-up frames of a vehicle at rest, so that the estimator's and the
    identifier's compiled kernels are loaded (from numba's cache: 0.6 s at load 6 on 2 cores, over 1 s at load 9)
    before the flight, not on its first mission frame, where that stall held a real-time take-off on the ground
    as stale telemetry and counts as the companion's own lag."""
    pipe = CompanionPipeline(cfg, reference, law, estimator)
    swing.warm_up()
    weight_n = cfg.model.total_mass_kg * cfg.model.g_m_s2
    for k in range(WARM_UP_FRAMES):
        t = k * WARM_UP_PERIOD_S
        pipe.on_frame(Telemetry(t_s=t, pos_t_s=t, vel_t_s=t, att_t_s=t, accel_m_s2=(0.0, 0.0, cfg.model.g_m_s2),
                                accel_t_s=t, thrust_n=weight_n, thrust_t_s=t))
