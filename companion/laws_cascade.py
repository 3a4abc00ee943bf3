"""The improved law for an ArduCopter-like cascade autopilot (the vehicle file's ``[autopilot] kind = "arducopter"``).

``companion.laws.ImprovedLaw`` was made for the paper's sliding-mode autopilot, which puts the acceleration
target straight into the thrust. ArduCopter's GUIDED mode does not (``companion.cascade_model``): it moves its own
desired state towards the target within PSC_JERK_Z (5 m/s/s/s) and WPNAV_ACCEL_Z (1 m/s/s), then an acceleration
error becomes thrust through PSC_ACCZ_P (3 N per m/s/s here), and its position and velocity P terms pull the UAV
back to the target's position and velocity. ImprovedLaw's targets (accelerations of several m/s/s at 400 m/s/s/s,
a position and velocity that are not the integrals of that acceleration) are clipped, delayed and undone by those
P terms: on case1_arducopter the payload swung 35 times more than with ``off``.

``CascadeLaw`` sends only targets the autopilot passes unchanged, consistent by construction:

1. *Reference feed-forward* (no estimate): the UAV path that keeps the payload on its static hanging path
   (``companion.laws.flat_uav_offset``, ImprovedLaw's part 1), and the exact inverse of the cascade for the thrust
   that path needs (the UAV's and the payload's inertia and still-air drag): ``cascade_model.CascadeInverse``.
   This removes the take-off transient.
2. *Deviation feedback* (LQR): the target's jerk u = -K x from the deviations of the UAV, the payload, the
   cascade's integrator, the companion's own target offset and the estimated gust force; K from the linear model
   of the cascade and the payload (``cascade_model.lqr_gain``), recomputed when the identified payload changes.
   The companion integrates u into the offset's acceleration, velocity and position, with the jerk within
   ``jerk_fraction`` x PSC_JERK_Z and the total acceleration within ``accel_fraction`` x WPNAV_ACCEL_Z. The jerk
   is the LQR's clipped to them; with ``CascadeLawParams.planned()`` it is planned within them over a receding
   horizon on the same model and cost instead (``companion.cascade_mpc``), so that weights strong enough to matter
   do not wind up against the limits (not the default: ``CascadeLawParams.mpc``).
3. The cascade's integrator is read from what the autopilot streams: the thrust above the hover thrust minus
   Pa times the acceleration error its targets caused (``observe_telemetry``).
4. Washouts keep the static part of the integrator and of the gust force out of the feedback (a wrong mass shows
   as a constant force there); the payload's position is not washed out (that loop must hold at zero frequency).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.cascade_model import (
    IQA,
    IVZP,
    IZP,
    CascadeGains,
    CascadeInverse,
    linear_model,
    lqr_gain,
    state_cost,
)
from companion.cascade_mpc import CascadeMpc, MpcParams
from companion.estimators import Estimate, vertical_inputs
from companion.laws import ReferenceFn, _with_vertical, flat_uav_offset, reference_jerk_snap
from companion.model import AutopilotModel, LawParams, NominalModel
from flightcore.records import Target, Telemetry
from flightcore.trajectory import RefSample


@dataclass(frozen=True)
class CascadeLawParams:
    """Weights of the LQR as the deviation each may show for one m/s/s/s of jerk (Bryson's rule), and margins."""

    payload_dev_m: float = 0.014
    """Payload height deviation from its static hanging path."""
    payload_rate_m_s: float = 0.0
    """Payload velocity deviation (0: not weighted)."""
    payload_acc_m_s2: float = 0.18
    """Payload acceleration (what harms the cargo)."""
    target_acc_m_s2: float = 0.58
    """The target offset's acceleration (the autopilot's WPNAV_ACCEL_Z budget)."""
    jerk_m_s3: float = 0.5
    """The target's jerk (the input). The defaults are ``clipped()``'s; ``planned()`` has the planner's."""
    gust_tau_s: float = 0.7
    """Correlation time the design assumes for the gust force (its feed-forward gain follows)."""
    jerk_fraction: float = 0.9
    accel_fraction: float = 0.95
    """Shares of PSC_JERK_Z and WPNAV_ACCEL_Z the law uses (the rest is the autopilot's rounding and lag)."""
    washout_s: float = 20.0
    """Washout of the integrator's and the gust force's static parts, learnt in calm air only (the estimator's
    gust activity weighs it down): a mismatched model is a calm-air offset, a gust's mean is not."""
    saturation_fraction: float = 0.05
    """The thrust within this share of 0 or of the full thrust is saturated: the cascade is not linear then (its
    integrator frozen, the throttle clipped), so the feedback stands aside (the fade) ..."""
    saturation_hold_s: float = 1.0
    """... until this long after the last saturated frame, and until the estimator's gust activity has fallen
    below ``resume_gust_weight`` (its estimate after such a throw is poor: 45 mm RMS in case 2, seed 5) ..."""
    resume_gust_weight: float = 0.95
    resume_s: float = 6.0
    """... then it comes back in over this long."""
    fade_omega_rad_s: float = 2.0
    """Without a valid estimate, or beyond ``LawParams.max_dz_m``, the offset returns to zero along a
    critically damped third-order path of this bandwidth."""
    mpc: MpcParams | None = None
    """None: the LQR's jerk, clipped to the limits (the default). ``MpcParams``: the deviation feedback plans its
    jerk within them over a receding horizon (``companion.cascade_mpc``; ``planned()``). Not the default: on the
    held-out seeds 400-419 it raised the per-seed median IAE_dyn reduction (case 1 53.8 %, case 2 36.6 %) but
    made the payload's acceleration exceed ``off``'s on seed 403 of case 1 (1.11 x) and on 7 seeds of case 2
    (up to 1.07 x; the clipped LQR on the same seeds: 48.3 % and 30.2 %, above ``off`` on case 2's seed 404,
    1.06 x, and 409, 1.01 x)."""

    @classmethod
    def planned(cls) -> CascadeLawParams:
        """The planner with the weights tuned for it (case 1 and 2, seeds 0-4)."""
        return cls(payload_dev_m=0.012, payload_rate_m_s=0.05, payload_acc_m_s2=0.25, target_acc_m_s2=0.8,
                   jerk_m_s3=1.0, mpc=MpcParams())

    @classmethod
    def clipped(cls) -> CascadeLawParams:
        """The clipped LQR with the weights tuned for it (seeds 0-9): the default."""
        return cls(payload_dev_m=0.014, payload_rate_m_s=0.0, payload_acc_m_s2=0.18, target_acc_m_s2=0.58,
                   jerk_m_s3=0.5, mpc=None)


def _weights(c: CascadeLawParams) -> tuple[dict[int, float], float, float]:
    inv2 = lambda s: 1.0 / (s * s) if s > 0.0 else 0.0  # noqa: E731
    w = {IZP: inv2(c.payload_dev_m), IVZP: inv2(c.payload_rate_m_s), IQA: inv2(c.target_acc_m_s2)}
    return w, inv2(c.payload_acc_m_s2), inv2(c.jerk_m_s3)


PLAN_SLACK_S = 1e-6
"""Slack (s) when the frame clock reaches the time to plan again (frames every 10 ms)."""


class CascadeLaw:
    """Reference feed-forward through the cascade's inverse + LQR on the deviations (module docstring)."""

    name = "improved"

    def __init__(self, model: NominalModel, p: LawParams, autopilot: AutopilotModel, reference: ReferenceFn,
                 c: CascadeLawParams | None = None) -> None:
        self.p = p
        self.c = c or CascadeLawParams()
        self.reference = reference
        self.gains = CascadeGains.from_autopilot(autopilot, model.thrust_max_n)
        self.inverse = CascadeInverse(self.gains)
        self.set_model(model)
        self.q = (0.0, 0.0, 0.0)
        """The companion's target offset above the nominal target: position, velocity, acceleration."""
        self.jerk = 0.0
        """The offset's jerk decided at the last frame, applied to its acceleration at this one."""
        self.sent: tuple[float, float, float] | None = None
        """The vertical target (z, vz, az) sent last: the autopilot propagates it until the next one."""
        self.nominal_acc = 0.0
        """The nominal target's acceleration (m/s/s) at the last frame, reference included."""
        self.t_s = -math.inf
        self.thrust_z_n = math.nan
        self.accel_z_m_s2 = math.nan
        self.saturated_t_s = -math.inf
        self.tel_t_s = -math.inf
        self.engaged = 1.0
        self.waiting = False
        self.i_slow = 0.0
        self.f_slow = 0.0
        self.d_est_m = 0.0
        self.last_correction_m = 0.0

    def set_model(self, model: NominalModel) -> None:
        """Fly on from now with this model (an identified payload): the LQR gain follows."""
        self.m = model
        w, w_acc, w_u = _weights(self.c)
        self.k = lqr_gain(self.gains, model, w, w_acc, w_u, self.c.gust_tau_s)
        self.mpc: CascadeMpc | None = None
        if self.c.mpc is not None:
            a, b = linear_model(self.gains, model, self.c.gust_tau_s)
            self.mpc = CascadeMpc(a, b, state_cost(model, w, w_acc), w_u, self.c.mpc)
        self.plan_t_s = -math.inf
        """When the current plan was made (s); -inf: none."""
        self.plan = np.zeros(0)

    def observe_telemetry(self, tel: Telemetry) -> None:
        """The frame's vertical thrust (N) and world vertical acceleration (m/s/s): the integrator's reading."""
        if math.isfinite(tel.accel_t_s) and math.isfinite(tel.thrust_t_s):
            self.thrust_z_n, self.accel_z_m_s2 = vertical_inputs(tel, self.m.g_m_s2)
            margin = self.c.saturation_fraction * self.m.thrust_max_n
            if not margin < tel.thrust_n < self.m.thrust_max_n - margin:
                self.saturated_t_s = tel.t_s
            self.tel_t_s = tel.t_s

    def _nominal(self, t_s: float, ref: RefSample, dt: float) -> tuple[tuple[float, float, float], float, float,
                                                                      float]:
        """The reference feed-forward: the target's offset above the reference (m, m/s, m/s/s), the UAV path's
        offset and rate, and what the cascade's integrator holds on that path (N)."""
        m = self.m
        azd, vzd = ref.acc[2], ref.vel[2]
        jerk, snap = reference_jerk_snap(self.reference, t_s, azd, self.p.ref_diff_step_s)
        dz, dvz, daz = flat_uav_offset(m, vzd, azd, jerk, snap)
        kd_u, kd_p = m.drag_k
        # the thrust above hover on that path: the UAV's inertia, the spring's extra pull (the payload's inertia
        # and still-air drag on its path) and the UAV's own drag
        w = m.uav_mass_kg * (azd + daz) + m.payload_mass_kg * azd + (kd_u + kd_p) * vzd * abs(vzd)
        o = self.inverse.update(w, dt)
        return (dz + o[0], dvz + o[1], daz + o[2]), dz, dvz, self.inverse.integrator(o)

    def _integrator(self, est: Estimate, dt: float) -> float:
        """The cascade's integrator (N): the thrust above the hover thrust less Pa times the acceleration error of
        the target the autopilot held over the last interval (propagated to now, as it does)."""
        if self.sent is None or not math.isfinite(self.thrust_z_n) or dt <= 0.0:
            return math.nan
        z, vz, az = self.sent
        a_t = self.gains.accel_target(z + vz * dt + 0.5 * az * dt * dt, vz + az * dt, az, est.z_m, est.vz_m_s)
        d_thrust = self.thrust_z_n - self.m.total_mass_kg * self.m.g_m_s2
        return d_thrust - self.gains.accel_p_n_per_m_s2 * (a_t - self.accel_z_m_s2)

    def _washout(self, x: float, slow: float, dt: float, calm: float) -> tuple[float, float]:
        """(x minus its slow part, the new slow part): first order from zero, learning at the rate ``calm``."""
        slow += (x - slow) * (1.0 - math.exp(-dt * calm / self.c.washout_s))
        return x - slow, slow

    def _planned(self, t_s: float, x: np.ndarray, base_acc: float, base_jerk: float) -> float:
        """The planned jerk for now: a new plan every step of the horizon, its current step in between."""
        mpc = self.mpc
        assert mpc is not None
        if not t_s - self.plan_t_s < mpc.p.replan_s - PLAN_SLACK_S:
            j_max = self.c.jerk_fraction * self.gains.jerk_max_m_s3
            a_max = self.c.accel_fraction * self.gains.accel_max_m_s2
            self.plan = mpc.solve(x, -j_max - base_jerk, j_max - base_jerk, -a_max - base_acc, a_max - base_acc)
            self.plan_t_s = t_s
        return float(self.plan[0])

    def _feedback(self, t_s: float, ref: RefSample, est: Estimate, path: tuple[float, float], i_nom: float,
                  dt: float, base: tuple[float, float]) -> float:
        """The deviation feedback's jerk (planned, or the LQR's) for the deviations from the nominal path, or nan
        if the integrator is not known yet."""
        i_now = self._integrator(est, dt)
        if not math.isfinite(i_now):
            return math.nan
        m = self.m
        calm = max(0.0, 1.0 - est.gust_weight)
        i_dev, self.i_slow = self._washout(i_now - i_nom, self.i_slow, dt, calm)
        f_dev, self.f_slow = self._washout(est.gust_force_n, self.f_slow, dt, calm)
        zd, vd = ref.pos[2], ref.vel[2]
        x = np.array((est.z_m - (zd + path[0]), est.vz_m_s - (vd + path[1]),
                      est.zp_m - (zd - m.rest_length_m - m.sag_m), est.vzp_m_s - vd, i_dev, *self.q, f_dev))
        if self.mpc is not None:
            return self._planned(t_s, x, *base)
        return -float(self.k @ x)

    def _advance(self, dt: float, base_acc: float, base_jerk: float) -> None:
        """The offset over the last interval: position and velocity as the autopilot propagated them (its held
        acceleration), then the acceleration moved by the jerk decided then; the total (``base_*``: the nominal
        target's acceleration and jerk) within the jerk and acceleration budgets."""
        if dt <= 0.0:
            return
        q, qv, qa = self.q
        j_max = self.c.jerk_fraction * self.gains.jerk_max_m_s3
        jerk = max(-j_max - base_jerk, min(j_max - base_jerk, self.jerk))
        a_max = self.c.accel_fraction * self.gains.accel_max_m_s2
        qa_next = max(-a_max - base_acc, min(a_max - base_acc, qa + jerk * dt))
        self.q = (q + qv * dt + 0.5 * qa * dt * dt, qv + qa * dt, qa_next)

    def _engagement(self, est: Estimate | None, dt: float) -> float:
        """How much of the feedback acts (0..1): none while the thrust is saturated and until the estimator has
        calmed after it, then coming back linearly over ``resume_s``."""
        c = self.c
        if self.tel_t_s - self.saturated_t_s <= c.saturation_hold_s:
            self.engaged = 0.0
            self.waiting = True
        elif self.waiting and (est is None or est.gust_weight < c.resume_gust_weight):
            self.waiting = False
        if not self.waiting:
            self.engaged = min(1.0, self.engaged + dt / c.resume_s) if self.engaged < 1.0 else 1.0
        return self.engaged

    def target(self, t_s: float, ref: RefSample, est: Estimate | None) -> Target:
        c = self.c
        dt = max(0.0, t_s - self.t_s) if math.isfinite(self.t_s) else 0.0
        self.t_s = t_s
        (nz, nv, na), uz, uv, i_nom = self._nominal(t_s, ref, dt)
        base_jerk = (ref.acc[2] + na - self.nominal_acc) / dt if dt > 0.0 else 0.0
        self.nominal_acc = ref.acc[2] + na
        self._advance(dt, self.nominal_acc, base_jerk)
        q, qv, qa = self.q
        u = math.nan
        weight = self._engagement(est, dt)
        if est is not None and est.valid and abs(q) <= self.p.max_dz_m and weight > 0.0:
            u = self._feedback(t_s, ref, est, (uz, uv), i_nom, dt, (self.nominal_acc, base_jerk))
        if not math.isfinite(u) and self.mpc is not None:
            self.mpc.reset()
            self.plan_t_s = -math.inf
        w = c.fade_omega_rad_s
        fade = -(w * w * w * q + 3.0 * w * w * qv + 3.0 * w * qa)
        # no estimate, no integrator reading yet, too far, or a saturated cascade: back to the nominal
        u = fade if not math.isfinite(u) else weight * u + (1.0 - weight) * fade
        self.jerk = u
        out = (nz + q, nv + qv, na + qa)
        self.sent = (ref.pos[2] + out[0], ref.vel[2] + out[1], ref.acc[2] + out[2])
        if est is not None:
            self.d_est_m = est.zp_m - (ref.pos[2] - self.m.rest_length_m)
        self.last_correction_m = out[0]
        return _with_vertical(ref, *out)
