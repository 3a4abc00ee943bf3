"""The autopilot's sliding-mode position (outer) and attitude (inner) control (paper Section 2.1.1, Table 2).

For each axis the sliding surface is s = lam e + de/dt (e = desired - actual) and the reaching law
ds/dt = -eps sat(s / phi) - eta s, with phi the boundary layer. Position control gives the collective thrust
U1 = m~ (z''_d + g + lam_z e'_z + eta_z s_z + eps_z sat(s_z)) / (cos phi cos theta) and the virtual inputs
u_x, u_y that set the desired roll and pitch by the asin formulas. Table 2's attitude gains make the inner loop
slower than the outer one, so the attitude commands pass a second-order command filter whose first and second
derivatives are fed forward: with them the inner loop tracks exactly when the model is exact.

The target is what GUIDED holds: position, velocity and acceleration, propagated forward in time between
updates as ArduCopter does. Pure code: state is the command filters and the held target; time is passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flightcore.frames import wrap_pi
from flightcore.records import Target
from flightcore.shaping import CommandFilter
from sitl.params import AutopilotParams, PlantParams, SmcAxisGains
from sitl.plant import IP, IPHI, IPSI, IQ, IR, ITHETA, IVX, IVY, IVZ, IX, IY, IZ, State


def sat(x: float) -> float:
    """Unit saturation: x clipped to [-1, 1]."""
    return -1.0 if x < -1.0 else 1.0 if x > 1.0 else x


def smc_accel(g: SmcAxisGains, boundary: float, e: float, de: float, dd_ref: float) -> float:
    """Acceleration that makes the sliding surface of one axis obey the reaching law."""
    s = g.lam * e + de
    return dd_ref + g.lam * de + g.eta * s + g.eps * sat(s / boundary)


@dataclass(slots=True)
class HeldTarget:
    """A GUIDED target and the time it was set; position and velocity propagate with its velocity/acceleration."""

    target: Target
    t_set_s: float

    def at(
        self, t_s: float
    ) -> tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, ...]]:
        """Position, velocity and acceleration of the held target at time t_s."""
        tau = max(0.0, t_s - self.t_set_s)
        p, v, a = self.target.pos_m, self.target.vel_m_s, self.target.acc_m_s2
        h = 0.5 * tau * tau
        pos = (p[0] + v[0] * tau + a[0] * h, p[1] + v[1] * tau + a[1] * h, p[2] + v[2] * tau + a[2] * h)
        vel = (v[0] + a[0] * tau, v[1] + a[1] * tau, v[2] + a[2] * tau)
        return pos, vel, a


class Autopilot:
    """Sliding-mode cascade: target + state -> (U1, U2, U3, U4), run at ``params.rate_hz``."""

    def __init__(self, params: AutopilotParams, plant: PlantParams, initial_state: State) -> None:
        self.p = params
        self.dt_s = 1.0 / params.rate_hz
        self.g = plant.body.g_m_s2
        self.m_tilde = params.total_mass_kg or (plant.body.mass_kg + plant.payload.mass_kg)
        self.lean_floor_n = params.lean_thrust_floor_ratio * self.m_tilde * plant.body.g_m_s2
        self.ix, self.iy, self.iz = plant.body.ixx_kg_m2, plant.body.iyy_kg_m2, plant.body.izz_kg_m2
        w, z = params.cmd_filter_omega_rad_s, params.cmd_filter_zeta
        self.f_phi = CommandFilter(w, z, initial_state[IPHI])
        self.f_theta = CommandFilter(w, z, initial_state[ITHETA])
        self.f_psi = CommandFilter(w, z, initial_state[IPSI])
        pos = (initial_state[IX], initial_state[IY], initial_state[IZ])
        self.held = HeldTarget(Target(pos_m=pos, yaw_rad=initial_state[IPSI]), 0.0)
        self.last_thrust_n = self.m_tilde * self.g
        self.last_att_cmd: tuple[float, float, float] = (0.0, 0.0, initial_state[IPSI])

    def set_target(self, target: Target, t_s: float) -> None:
        """Hold a new target from time t_s (s). The caller validates it; here it must be finite."""
        self.held = HeldTarget(target, t_s)

    def reset_attitude_filters(self, s: State) -> None:
        """Re-seed the command filters at the current attitude (e.g. on arming)."""
        self.f_phi.reset(s[IPHI])
        self.f_theta.reset(s[ITHETA])
        self.f_psi.reset(s[IPSI])

    def update(self, t_s: float, s: State) -> tuple[float, float, float, float]:
        """One control step at time t_s for state s: returns thrust (N) and body torques (N m)."""
        p = self.p
        pos, vel, acc = self.held.at(t_s)
        bp = p.boundary_pos_m_s
        ax = smc_accel(p.x, bp, pos[0] - s[IX], vel[0] - s[IVX], acc[0])
        ay = smc_accel(p.y, bp, pos[1] - s[IY], vel[1] - s[IVY], acc[1])
        az = smc_accel(p.z, bp, pos[2] - s[IZ], vel[2] - s[IVZ], acc[2])
        ph, th, ps = s[IPHI], s[ITHETA], s[IPSI]
        tilt = max(math.cos(ph) * math.cos(th), math.cos(p.tilt_max_rad))
        u1 = self.m_tilde * (az + self.g) / tilt
        u1 = max(u1, 1e-3)
        u_lean = max(u1, self.lean_floor_n)
        ux = self.m_tilde * ax / u_lean
        uy = self.m_tilde * ay / u_lean
        cps, sps = math.cos(ps), math.sin(ps)
        tmax = p.tilt_max_rad
        phi_d = math.asin(sat(ux * sps - uy * cps))
        phi_d = max(-tmax, min(tmax, phi_d))
        theta_d = math.asin(sat((ux * cps + uy * sps) / math.cos(phi_d)))
        theta_d = max(-tmax, min(tmax, theta_d))
        tgt = self.held.target
        yaw_d = ps + wrap_pi(tgt.yaw_rad + tgt.yaw_rate_rad_s * max(0.0, t_s - self.held.t_set_s) - ps)
        dt = self.dt_s
        phc, dphc, ddphc = self.f_phi.update(phi_d, dt)
        thc, dthc, ddthc = self.f_theta.update(theta_d, dt)
        self.f_psi.x = ps + wrap_pi(self.f_psi.x - ps)
        psc, dpsc, ddpsc = self.f_psi.update(yaw_d, dt)
        self.last_att_cmd = (phc, thc, psc)
        ba = p.boundary_att_rad_s
        q, r, pr = s[IQ], s[IR], s[IP]
        u2 = self.ix * smc_accel(p.phi, ba, phc - ph, dphc - pr, ddphc) - (self.iy - self.iz) * q * r
        u3 = self.iy * smc_accel(p.theta, ba, thc - th, dthc - q, ddthc) - (self.iz - self.ix) * r * pr
        u4 = self.iz * smc_accel(p.psi, ba, wrap_pi(psc - ps), dpsc - r, ddpsc) - (self.ix - self.iy) * pr * q
        self.last_thrust_n = u1
        return u1, u2, u3, u4
