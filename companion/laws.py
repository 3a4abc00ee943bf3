"""Attenuation laws: estimate + mission reference -> the GUIDED target (position, velocity, acceleration).

- ``OffLaw``: the mission reference unchanged.
- ``PaperLaw``: the paper's disturbance estimate d_est = z_p_hat - (z_d - l_b) fed into the z setpoint with gain
  gamma (Table 2: 0.2): z_sp = z_d - gamma d_est.
- ``ImprovedLaw``: the project's law (docs/estimation.md). The payload is a flat output of the vertical
  dynamics: the UAV height that puts the payload on its static hanging path z_d - l_b - delta, with the estimated
  gust share beta F on the payload, is z_d + (m_p z_d'' - beta F) / k_p. The law commands that height with its
  velocity and acceleration, adds active damping of the payload's estimated deviation through the same channel,
  and feeds the estimated spring and gust forces forward in the acceleration target, which reaches the thrust
  directly (U1 = m~ (a_target + g + ...)), so the UAV's slow height loop never has to react to them.

Every correction goes through ``CorrectionLimiter`` (magnitude and rate limits in m, m/s, m/s^2).

``ImprovedLaw`` assumes the paper's sliding-mode autopilot. For an ArduCopter-like cascade (``[autopilot] kind =
"arducopter"`` in the vehicle file) the improved law takes another form, ``companion.laws_cascade``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from companion.estimators import Estimate
from companion.filters import GustGate, LowPass
from companion.model import LawParams, NominalModel
from flightcore.records import Target
from flightcore.shaping import CommandFilter
from flightcore.trajectory import RefSample


class ReferenceFn(Protocol):
    def sample(self, t_s: float) -> RefSample: ...


class Law(Protocol):
    name: str

    def target(self, t_s: float, ref: RefSample, est: Estimate | None) -> Target: ...

    def set_model(self, model: NominalModel) -> None: ...


def _clip(v: float, lim: float) -> float:
    return -lim if v < -lim else lim if v > lim else v


def reference_jerk_snap(reference: ReferenceFn, t_s: float, acc_z: float, step_s: float) -> tuple[float, float]:
    """Jerk (m/s^3) and snap (m/s^4) of the reference height at t_s by central differences of its acceleration
    (``acc_z`` its value at t_s) with step ``step_s``; one-sided near the start."""
    h = step_s
    a_plus = reference.sample(t_s + h).acc[2]
    a_minus = reference.sample(max(0.0, t_s - h)).acc[2] if t_s >= h else acc_z
    return (a_plus - a_minus) / (2.0 * h), (a_plus - 2.0 * acc_z + a_minus) / (h * h)


def flat_uav_offset(m: NominalModel, vzd: float, azd: float, jerk: float, snap: float) -> tuple[float, float, float]:
    """The UAV height offset (m) above the reference, with its rate and acceleration, that keeps the payload on its
    static hanging path z_d - l_b - delta while the reference climbs at vzd with acceleration azd (jerk, snap): the
    spring carries the payload's inertia and its still-air drag (flatness, docs/estimation.md)."""
    k, mp = m.stiffness_n_m, m.payload_mass_kg
    kd_p = m.drag_k[1]
    return ((mp * azd + kd_p * vzd * abs(vzd)) / k, (mp * jerk + 2.0 * kd_p * abs(vzd) * azd) / k, mp * snap / k)


@dataclass(slots=True)
class CorrectionLimiter:
    """Bounds a vertical correction (dz m, dvz m/s, daz m/s^2) and how fast each may change."""

    p: LawParams
    dz: float = 0.0
    dvz: float = 0.0
    daz: float = 0.0
    t_s: float = -math.inf

    def __call__(self, t_s: float, dz: float, dvz: float, daz: float) -> tuple[float, float, float]:
        p = self.p
        dz, dvz, daz = _clip(dz, p.max_dz_m), _clip(dvz, p.max_dvz_m_s), _clip(daz, p.max_daz_m_s2)
        dt = t_s - self.t_s
        if math.isfinite(dt) and dt > 0.0:
            dz = self.dz + _clip(dz - self.dz, p.max_dz_rate_m_s * dt)
            dvz = self.dvz + _clip(dvz - self.dvz, p.max_dvz_rate_m_s2 * dt)
            daz = self.daz + _clip(daz - self.daz, p.max_daz_rate_m_s3 * dt)
        elif math.isfinite(dt):  # repeated time: no change allowed
            dz, dvz, daz = self.dz, self.dvz, self.daz
        self.dz, self.dvz, self.daz, self.t_s = dz, dvz, daz, t_s
        return dz, dvz, daz


def _with_vertical(ref: RefSample, dz: float, dvz: float, daz: float) -> Target:
    (x, y, z), (vx, vy, vz), (ax, ay, az) = ref.pos, ref.vel, ref.acc
    return Target((x, y, z + dz), (vx, vy, vz + dvz), (ax, ay, az + daz), ref.yaw_rad, ref.yaw_rate_rad_s)


class OffLaw:
    """No attenuation: the mission reference as the target."""

    name = "off"

    def __init__(self) -> None:
        self.last_correction_m = 0.0

    def set_model(self, model: NominalModel) -> None:
        """No model to update."""

    def target(self, t_s: float, ref: RefSample, est: Estimate | None) -> Target:
        return _with_vertical(ref, 0.0, 0.0, 0.0)


class PaperLaw:
    """The paper's DE: z_sp = z_d - gamma (z_p_hat - (z_d - l_b)); velocity and acceleration untouched."""

    name = "paper"

    def set_model(self, model: NominalModel) -> None:
        """Fly on from now with this model (an identified payload)."""
        self.model = model

    def __init__(self, model: NominalModel, p: LawParams) -> None:
        self.model = model
        self.gamma = p.gamma
        self.limit = CorrectionLimiter(p)
        self.d_est_m = 0.0
        self.last_correction_m = 0.0

    def target(self, t_s: float, ref: RefSample, est: Estimate | None) -> Target:
        dz = 0.0
        if est is not None and est.valid:
            self.d_est_m = est.zp_m - (ref.pos[2] - self.model.rest_length_m)
            dz = -self.gamma * self.d_est_m
        dz, _, _ = self.limit(t_s, dz, 0.0, 0.0)
        self.last_correction_m = dz
        return _with_vertical(ref, dz, 0.0, 0.0)


class ImprovedLaw:
    """Flatness feed-forward of the payload path + active damping + force feed-forward (module docstring)."""

    name = "improved"

    def __init__(self, model: NominalModel, p: LawParams, reference: ReferenceFn, pos_noise_m: float = 0.0) -> None:
        self.m = model
        self.p = p
        self.reference = reference
        self.limit = CorrectionLimiter(p)
        self.force = CommandFilter(p.force_filter_omega_rad_s, 1.0)
        self.f_washout = LowPass(p.washout_s)
        self.comp_washout = LowPass(p.washout_s)
        self.c_active = 2.0 * p.damping_ratio * math.sqrt(model.stiffness_n_m * model.payload_mass_kg)
        self.t_s = -math.inf
        self.d_est_m = 0.0
        self.last_correction_m = 0.0
        self.gate = GustGate(p.gate_force_n, p.gate_release_s)
        """Noise gate (``gate_force_n`` 0: none): near 0 in calm air, where the estimate is noise that the
        correction would only pass on to the payload, near 1 in a gust."""
        self.track_gate = GustGate(p.track_snr * pos_noise_m, p.track_release_s)
        """The height loop's weight from the UAV's height error in units of its position noise (``track_snr``)."""

    def set_model(self, model: NominalModel) -> None:
        """Fly on from now with this model (an identified payload): its gains follow."""
        self.m = model
        self.c_active = 2.0 * self.p.damping_ratio * math.sqrt(model.stiffness_n_m * model.payload_mass_kg)
        # the washouts restart at their next input: the static parts the new model changes (the estimator's
        # force, the feed-forward's weight term) must not pass as a step
        self.f_washout.y = math.nan
        self.comp_washout.y = math.nan

    def model_confirmed(self) -> None:
        """The identification knows the payload's mass (the pipeline applies it if it moved): a static force is no
        longer a mass error, and from now the washouts take off only what is static over ``confirmed_washout_s``
        (if set). A wrong declared stiffness is not ruled out by this (docs/estimation.md, "The laws", part 3)."""
        if self.p.confirmed_washout_s > 0.0:
            self.f_washout.tau_s = self.comp_washout.tau_s = self.p.confirmed_washout_s

    def _ref_derivatives(self, t_s: float, acc_z: float) -> tuple[float, float]:
        return reference_jerk_snap(self.reference, t_s, acc_z, self.p.ref_diff_step_s)

    def target(self, t_s: float, ref: RefSample, est: Estimate | None) -> Target:
        if est is None or not est.valid:
            return _with_vertical(ref, *self.limit(t_s, 0.0, 0.0, 0.0))
        m = self.m
        k, mp, g, beta = m.stiffness_n_m, m.payload_mass_kg, m.g_m_s2, m.drag_ratio
        dt = t_s - self.t_s if math.isfinite(self.t_s) else 0.0
        if dt <= 0.0 and not math.isfinite(self.t_s):
            self.force.reset(est.gust_force_n)
        self.t_s = t_s
        f, df, ddf = (
            self.force.update(est.gust_force_n, dt) if dt > 0.0 else (self.force.x, self.force.dx, 0.0)
        )
        # washout: the static part of the estimated force is the model's mismatch (a wrong k_p or m_p shows up
        # as a constant "gust"), not something to act on; the slow part of a gust is the autopilot's job
        f_raw, df_raw = f, df
        f_slow = self.f_washout(f, dt)
        df -= (f - f_slow) / self.p.washout_s
        f -= f_slow
        azd, vzd = ref.acc[2], ref.vel[2]
        jerk, snap = self._ref_derivatives(t_s, azd)
        kd_u, kd_p = m.drag_k
        # forces other than thrust, spring and weight: the estimated gust and the still-air drag
        drag_ref = self.p.reference_drag_feed_forward
        f_uav = f if drag_ref else f - kd_u * est.vz_m_s * abs(est.vz_m_s)
        # flatness: the UAV height that holds the payload on z_d - l_b - delta against the forces on it; the
        # reference's own part (its acceleration and the payload's drag) and the estimated gust's part
        dz_ref, dvz_ref, daz_ref = flat_uav_offset(m, vzd, azd, jerk, snap)
        # the thrust that carries both bodies' still-air drag along the reference (the autopilot has no drag model)
        drag_acc = (kd_u + kd_p) * vzd * abs(vzd) / m.total_mass_kg if drag_ref else 0.0
        dz = -beta * f / k
        dvz = -beta * df / k
        daz = -beta * ddf / k
        # active damping of the estimated deviation, through the UAV's height
        # (the estimated payload acceleration uses the whole force estimate, static part included)
        xi_d = est.vzp_m_s - vzd
        xi_dd = (est.spring_force_n + beta * f_raw - kd_p * vzd * abs(vzd)) / mp - g - azd
        xi_ddd = (k * (est.vz_m_s - est.vzp_m_s) + beta * df_raw - 2.0 * kd_p * abs(vzd) * azd) / mp - jerk
        gain = self.c_active / k
        dz -= gain * xi_d
        dvz -= gain * xi_dd
        daz -= gain * xi_ddd
        # force feed-forward: the thrust carries the spring force and cancels the other forces on the UAV
        a_uav = azd + daz_ref + daz
        comp = (est.spring_force_n - f_uav - mp * (g + a_uav)) / m.total_mass_kg
        daz += comp - self.comp_washout(comp, dt)
        # noise gate: the estimate-driven part acts in proportion to the gust activity the estimate shows
        gate = self.gate(f, dt)
        dz, dvz, daz = dz_ref + gate * dz, dvz_ref + gate * dvz, daz_ref + drag_acc + gate * daz
        # the companion's own stiff height loop on the UAV's deviation from the target it commands, at the
        # frame rate, through the acceleration (the autopilot's loop with Table 2 gains is slow)
        w = self.p.track_omega_rad_s
        if w > 0.0:
            e_z = est.z_m - (ref.pos[2] + dz)
            e_v = est.vz_m_s - (vzd + dvz)
            daz -= self.track_gate(e_z, dt) * (w * w * e_z + 2.0 * self.p.track_zeta * w * e_v)
        dz, dvz, daz = self.limit(t_s, dz, dvz, daz)
        self.d_est_m = est.zp_m - (ref.pos[2] - m.rest_length_m)
        self.last_correction_m = dz
        return _with_vertical(ref, dz, dvz, daz)
