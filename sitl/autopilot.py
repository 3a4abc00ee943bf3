"""The autopilot's sliding-mode position (outer) and attitude (inner) control (paper Section 2.1.1, Table 2).

For each axis the sliding surface is s = lam e + de/dt (e = desired - actual) and the reaching law
ds/dt = -eps sat(s / phi) - eta s, with phi the boundary layer. Position control gives the collective thrust
U1 = m~ (z''_d + g + lam_z e'_z + eta_z s_z + eps_z sat(s_z)) / (cos phi cos theta) and the virtual inputs
u_x, u_y that set the desired roll and pitch by the asin formulas. Table 2's attitude gains make the inner loop
slower than the outer one, so the attitude commands pass a second-order command filter whose first and second
derivatives are fed forward: with them the inner loop tracks exactly when the model is exact.

The target is what GUIDED holds: position, velocity and acceleration, propagated forward in time between
updates as ArduCopter does. Pure code: state is the command filters and the held target; time is passed in.

The control step runs 50,000 times a flight, so it is one kernel compiled with numba (``cache=True``), calling
the command filter (``flightcore.shaping.filter_step``) and ``flightcore.frames.wrap_pi`` compiled from their
only source; there is no plain-Python copy of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from flightcore.frames import wrap_pi
from flightcore.records import Target
from flightcore.shaping import filter_step
from sitl.params import AutopilotParams, PlantParams, SmcAxisGains
from sitl.plant import IPHI, IPSI, ITHETA, IX, IY, IZ, Plant, State, _advance

_wrap_pi = njit(inline="always")(wrap_pi)
_filter_step = njit(inline="always")(filter_step)
THRUST_FLOOR_N = 1e-3
"""The collective thrust command never goes below this (the tilt division stays finite)."""
ATT_ACCEL_SHARE = 0.5
"""The attitude commands' angular acceleration is kept within this share of what the torque limit gives (like
ArduCopter's ATC_ACCEL_R/P/Y_MAX shaping its attitude targets). Without it a swing of the lean command (the SITL's
own GUID_TIMEOUT stop, then a companion's target again, under 30 % loss in bursts) asked the 25 rad/s command
filter for up to 300 rad/s/s against the 120 the torque gives; its fed-forward second derivative, saturating the
torque the wrong way once the command turned, flipped the vehicle (``Crash: Disarming``). Nominal flights stay
far inside it."""


@njit(cache=True, inline="always")
def sat(x: float) -> float:
    """Unit saturation: x clipped to [-1, 1]."""
    return -1.0 if x < -1.0 else 1.0 if x > 1.0 else x


@njit(cache=True, inline="always")
def smc_accel(lam: float, eta: float, eps: float, boundary: float, e: float, de: float, dd_ref: float) -> float:
    """Acceleration that makes the sliding surface s = lam e + de of one axis obey the reaching law."""
    s = lam * e + de
    return dd_ref + lam * de + eta * s + eps * sat(s / boundary)


@njit(cache=True)
def propagate(tgt, t_set_s: float, t_s: float):  # noqa: ANN001, ANN201
    """Position, velocity and acceleration at t_s (s) of a target (px, py, pz, vx, vy, vz, ax, ay, az, yaw,
    yaw_rate) set at t_set_s: constant acceleration from then on (never backwards)."""
    tau = max(0.0, t_s - t_set_s)
    h = 0.5 * tau * tau
    return (
        (tgt[0] + tgt[3] * tau + tgt[6] * h, tgt[1] + tgt[4] * tau + tgt[7] * h, tgt[2] + tgt[5] * tau + tgt[8] * h),
        (tgt[3] + tgt[6] * tau, tgt[4] + tgt[7] * tau, tgt[5] + tgt[8] * tau),
        (tgt[6], tgt[7], tgt[8]),
    )


@njit(cache=True)
def propagate_series(tgt, t_set_s, t_s):  # noqa: ANN001, ANN201
    """``propagate`` at each row: targets (N, 11) set at t_set_s (N,), evaluated at t_s (N,) -> (N, 9) of
    position, velocity and acceleration."""
    out = np.empty((t_s.shape[0], 9))
    for i in range(t_s.shape[0]):
        pos, vel, acc = propagate(tgt[i], t_set_s[i], t_s[i])
        out[i, 0], out[i, 1], out[i, 2] = pos
        out[i, 3], out[i, 4], out[i, 5] = vel
        out[i, 6], out[i, 7], out[i, 8] = acc
    return out


def target_tuple(t: Target) -> tuple[float, ...]:
    """A target as the flat tuple the compiled kernels read."""
    return (*t.pos_m, *t.vel_m_s, *t.acc_m_s2, t.yaw_rad, t.yaw_rate_rad_s)


@dataclass(slots=True)
class HeldTarget:
    """A GUIDED target and the time it was set; position and velocity propagate with its velocity/acceleration."""

    target: Target
    t_set_s: float
    flat: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        self.flat = target_tuple(self.target)

    def at(
        self, t_s: float
    ) -> tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, ...]]:
        """Position, velocity and acceleration of the held target at time t_s."""
        return propagate(self.flat, self.t_set_s, t_s)


@njit(cache=True)
def _smc_step(t_s, s, tgt, t_set_s, filt, k):  # noqa: ANN001, ANN202, PLR0914
    """One control step: (U1, U2, U3, U4), the command filters' new state and the attitude command.

    ``filt`` holds (x, x', x'') of the roll, pitch and yaw command filters; ``k`` the constants of
    ``Autopilot._constants``."""
    (xl, xe, xs, yl, ye, ys, zl, ze, zs, pl, pe, pe2, tl, te, ts, sl, se, ss, bp, ba, tmax, cos_tmax, m_tilde, g,
     lean_floor, ix, iy, iz, w, zeta, dt, alpha_r, alpha_p, alpha_y) = k  # fmt: skip
    _, _, _, ph, th, ps, _, svx, svy, svz, pr, q, r, _ = s
    pos, vel, acc = propagate(tgt, t_set_s, t_s)
    ax = smc_accel(xl, xe, xs, bp, pos[0] - s[0], vel[0] - svx, acc[0])
    ay = smc_accel(yl, ye, ys, bp, pos[1] - s[1], vel[1] - svy, acc[1])
    az = smc_accel(zl, ze, zs, bp, pos[2] - s[2], vel[2] - svz, acc[2])
    tilt = max(math.cos(ph) * math.cos(th), cos_tmax)
    u1 = m_tilde * (az + g) / tilt
    u1 = max(u1, THRUST_FLOOR_N)
    u_lean = max(u1, lean_floor)
    ux = m_tilde * ax / u_lean
    uy = m_tilde * ay / u_lean
    cps, sps = math.cos(ps), math.sin(ps)
    phi_d = math.asin(sat(ux * sps - uy * cps))
    phi_d = max(-tmax, min(tmax, phi_d))
    theta_d = math.asin(sat((ux * cps + uy * sps) / math.cos(phi_d)))
    theta_d = max(-tmax, min(tmax, theta_d))
    yaw_d = ps + _wrap_pi(tgt[9] + tgt[10] * max(0.0, t_s - t_set_s) - ps)
    phc, dphc, ddphc = _filter_step(filt[0], filt[1], phi_d, w, zeta, dt, alpha_r)
    thc, dthc, ddthc = _filter_step(filt[3], filt[4], theta_d, w, zeta, dt, alpha_p)
    psc, dpsc, ddpsc = _filter_step(ps + _wrap_pi(filt[6] - ps), filt[7], yaw_d, w, zeta, dt, alpha_y)
    u2 = ix * smc_accel(pl, pe, pe2, ba, phc - ph, dphc - pr, ddphc) - (iy - iz) * q * r
    u3 = iy * smc_accel(tl, te, ts, ba, thc - th, dthc - q, ddthc) - (iz - ix) * r * pr
    u4 = iz * smc_accel(sl, se, ss, ba, _wrap_pi(psc - ps), dpsc - r, ddpsc) - (ix - iy) * pr * q
    return (u1, u2, u3, u4), (phc, dphc, ddphc, thc, dthc, ddthc, psc, dpsc, ddpsc), (phc, thc, psc)


@njit(cache=True)
def _smc_tick(  # noqa: ANN201
    t_s, s, tgt, t_set_s, filt, k, u_act, lim, lag_alpha, dt, k0, n_steps, wx, wy, wz, inv_dt, c, slack  # noqa: ANN001
):
    """``_smc_step`` and the plant's ``_advance`` with its command, in one compiled call (the tick's two kernels
    cost more to call from Python than to run)."""
    u, filt, att = _smc_step(t_s, s, tgt, t_set_s, filt, k)
    s, u_act, w, slack, events = _advance(s, u_act, u, lim, lag_alpha, dt, k0, n_steps, wx, wy, wz, inv_dt, c, slack)
    return u, filt, att, s, u_act, w, slack, events


def _gains(g: SmcAxisGains) -> tuple[float, float, float]:
    return g.lam, g.eta, g.eps


class Autopilot:
    """Sliding-mode cascade: target + state -> (U1, U2, U3, U4), run at ``params.rate_hz``."""

    def __init__(self, params: AutopilotParams, plant: PlantParams, initial_state: State) -> None:
        self.p = params
        self.dt_s = 1.0 / params.rate_hz
        self.g = plant.body.g_m_s2
        self.m_tilde = params.total_mass_kg or (plant.body.mass_kg + plant.payload.mass_kg)
        self.lean_floor_n = params.lean_thrust_floor_ratio * self.m_tilde * plant.body.g_m_s2
        self.ix, self.iy, self.iz = plant.body.ixx_kg_m2, plant.body.iyy_kg_m2, plant.body.izz_kg_m2
        act = plant.actuator
        rp_n_m, y_n_m = ATT_ACCEL_SHARE * act.torque_max_rp_n_m, ATT_ACCEL_SHARE * act.torque_max_yaw_n_m
        self.att_accel_max_rad_s2 = (rp_n_m / self.ix, rp_n_m / self.iy, y_n_m / self.iz)
        """Roll, pitch and yaw command filters' acceleration limits (computed once, not per control step)."""
        self._k = self._constants()
        self._filt: tuple[float, ...] = ()
        self.reset_attitude_filters(initial_state)
        pos = (initial_state[IX], initial_state[IY], initial_state[IZ])
        self.held = HeldTarget(Target(pos_m=pos, yaw_rad=initial_state[IPSI]), 0.0)
        self.last_thrust_n = self.m_tilde * self.g
        self.last_u: tuple[float, float, float, float] = (self.last_thrust_n, 0.0, 0.0, 0.0)
        self.last_att_cmd: tuple[float, float, float] = (0.0, 0.0, initial_state[IPSI])

    def _constants(self) -> tuple[float, ...]:
        p = self.p
        return (*_gains(p.x), *_gains(p.y), *_gains(p.z), *_gains(p.phi), *_gains(p.theta), *_gains(p.psi),
                p.boundary_pos_m_s, p.boundary_att_rad_s, p.tilt_max_rad, math.cos(p.tilt_max_rad), self.m_tilde,
                self.g, self.lean_floor_n, self.ix, self.iy, self.iz, p.cmd_filter_omega_rad_s, p.cmd_filter_zeta,
                self.dt_s, *self.att_accel_max_rad_s2)

    def set_target(self, target: Target, t_s: float) -> None:
        """Hold a new target from time t_s (s). The caller validates it; here it must be finite."""
        self.held = HeldTarget(target, t_s)

    def reset_attitude_filters(self, s: State) -> None:
        """Re-seed the command filters at the current attitude (e.g. on arming)."""
        self._filt = (s[IPHI], 0.0, 0.0, s[ITHETA], 0.0, 0.0, s[IPSI], 0.0, 0.0)

    def tick_plant(self, plant: Plant, wind_table: tuple, k0: int, n_steps: int) -> tuple[float, float, float]:
        """``update`` at the plant's step ``k0`` and ``plant.advance`` of its command over ``n_steps``, as one
        compiled call (the same kernels); returns the air of the last step."""
        held = self.held
        u, self._filt, self.last_att_cmd, state, u_act, wind, slack, events = _smc_tick(
            k0 * plant.dt_s, plant.state, held.flat, held.t_set_s, self._filt, self._k, plant.u_act, plant.limits,
            plant.lag_alpha, plant.dt_s, k0, n_steps, *wind_table, plant.constants, plant.slack)
        plant.stepped(state, u_act, slack, events)
        self.last_thrust_n = u[0]
        self.last_u = u
        return wind

    def update(self, t_s: float, s: State) -> tuple[float, float, float, float]:
        """One control step at time t_s for state s: returns thrust (N) and body torques (N m)."""
        held = self.held
        u, self._filt, self.last_att_cmd = _smc_step(t_s, tuple(s), held.flat, held.t_set_s, self._filt, self._k)
        self.last_thrust_n = u[0]
        return u
