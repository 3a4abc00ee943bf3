"""The paper's 7-DOF quadrotor with a payload on a flexible vertical attachment (hover-simplified equations).

State (14 floats, z-up world, SI): [x, y, z, phi, theta, psi, z_p, vx, vy, vz, dphi, dtheta, dpsi, vz_p].
Inputs: U1 collective thrust (N) along body z, U2..U4 body torques (N m). The air velocity (gust plus mean
wind, m/s) is held over a physics step. The payload follows the UAV laterally (the paper's assumption), so the
lateral equations carry the total mass and the drag of both bodies.

Pure code: ``derivative`` and ``rk4_step`` are functions of their arguments; ``Plant`` only adds the actuator
limits and lag, and counts slack events of an elastic cord. The dynamics (``_accel``) and the RK4 step that runs
100,000 times a flight are compiled with numba (``cache=True``: once per checkout, then loaded): 1.1 us per step
against 5.1 us for the plain-Python step they replace, with the same state to the last bit (measured
2026-12-16 on this machine).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from numba import njit

from sitl.params import PlantParams

N_STATE = 14
IX, IY, IZ, IPHI, ITHETA, IPSI, IZP = range(7)
IVX, IVY, IVZ, IP, IQ, IR, IVZP = range(7, 14)

State = tuple[float, ...] | list[float]
"""The plant keeps a tuple; functions accept any sequence of 14 floats."""


@dataclass(frozen=True, slots=True)
class PlantConstants:
    """Flattened constants used in the inner loop (precomputed once per plant)."""

    m: float
    mp: float
    mt: float
    g: float
    ix: float
    iy: float
    iz: float
    kp: float
    cp: float
    lb: float
    cord: bool
    kd_xy: float
    kd_z: float
    kd_zp: float

    def as_tuple(self) -> tuple[float | bool, ...]:
        """The constants in the order the compiled kernels unpack them."""
        return (self.m, self.mp, self.mt, self.g, self.ix, self.iy, self.iz, self.kp, self.cp, self.lb, self.cord,
                self.kd_xy, self.kd_z, self.kd_zp)

    @classmethod
    def from_params(cls, p: PlantParams) -> PlantConstants:
        a = p.aero
        half_rho = 0.5 * a.air_density_kg_m3
        return cls(
            m=p.body.mass_kg,
            mp=p.payload.mass_kg,
            mt=p.body.mass_kg + p.payload.mass_kg,
            g=p.body.g_m_s2,
            ix=p.body.ixx_kg_m2,
            iy=p.body.iyy_kg_m2,
            iz=p.body.izz_kg_m2,
            kp=p.payload.stiffness_n_m,
            cp=p.payload.damping_n_s_m,
            lb=p.payload.rest_length_m,
            cord=p.payload.cord,
            kd_xy=half_rho * (a.uav_cd * a.uav_area_xy_m2 + a.payload_cd * a.payload_area_xy_m2),
            kd_z=half_rho * a.uav_cd * a.uav_area_z_m2,
            kd_zp=half_rho * a.payload_cd * a.payload_area_z_m2,
        )


def spring_tension(c: PlantConstants, z: float, zp: float, vz: float, vzp: float) -> float:
    """Attachment tension f_s (N, positive pulls the bodies together): k_p stretch + c_p stretch rate.

    With an elastic cord the tension is zero while the cord is slack and never negative.
    """
    stretch = z - zp - c.lb
    f = c.kp * stretch + c.cp * (vz - vzp)
    if c.cord and (stretch <= 0.0 or f < 0.0):
        return 0.0
    return f


def derivative(
    c: PlantConstants, s: State, u1: float, u2: float, u3: float, u4: float, wx: float, wy: float, wz: float
) -> list[float]:
    """Time derivative of the state for held inputs and air velocity (the paper's Appendix A.1 equations).

    Drag opposes the velocity relative to the air: F = -k v_rel |v_rel| (the paper prints the opposite sign).
    """
    return make_derivative(c)(s, u1, u2, u3, u4, wx, wy, wz)


def make_derivative(c: PlantConstants):
    """``derivative`` specialised to one plant (its constants packed once for the compiled kernel)."""
    ct = c.as_tuple()

    def deriv(s: State, u1: float, u2: float, u3: float, u4: float, wx: float, wy: float, wz: float) -> list[float]:
        acc = _accel_of(tuple(s), u1, u2, u3, u4, wx, wy, wz, ct)
        return [s[IVX], s[IVY], s[IVZ], s[IP], s[IQ], s[IR], s[IVZP], *acc]

    return deriv


@njit(cache=True, inline="always")
def _accel(z, ph, th, ps, zp, vx, vy, vz, p, q, r, vzp, u1, u2, u3, u4, wx, wy, wz, c):  # noqa: ANN001, ANN202
    """The 7 accelerations [ax, ay, az, dp, dq, dr, azp]: the plant's dynamics, written once (compiled)."""
    m, mp, mt, g, ix, iy, iz, kp, cp, lb, cord, kxy, kz, kzp = c
    cph, sph, cth, sth = math.cos(ph), math.sin(ph), math.cos(th), math.sin(th)
    cps, sps = math.cos(ps), math.sin(ps)
    stretch = z - zp - lb
    fs = kp * stretch + cp * (vz - vzp)
    if cord and (stretch <= 0.0 or fs < 0.0):
        fs = 0.0
    rx, ry, rz, rzp = vx - wx, vy - wy, vz - wz, vzp - wz
    return (
        (u1 * (cph * sth * cps + sps * sph) - kxy * rx * abs(rx)) / mt,
        (u1 * (cph * sth * sps - sph * cps) - kxy * ry * abs(ry)) / mt,
        (cph * cth * u1 - fs - kz * rz * abs(rz)) / m - g,
        ((iy - iz) * q * r + u2) / ix,
        ((iz - ix) * r * p + u3) / iy,
        ((ix - iy) * p * q + u4) / iz,
        (fs - kzp * rzp * abs(rzp)) / mp - g,
    )


@njit(cache=True)
def _accel_of(s, u1, u2, u3, u4, wx, wy, wz, c):  # noqa: ANN001, ANN202
    _, _, z, ph, th, ps, zp, vx, vy, vz, p, q, r, vzp = s
    return _accel(z, ph, th, ps, zp, vx, vy, vz, p, q, r, vzp, u1, u2, u3, u4, wx, wy, wz, c)


@njit(cache=True)
def _rk4(s, dt, u1, u2, u3, u4, wx, wy, wz, c):  # noqa: ANN001, ANN202
    """One RK4 step of the 14 states (positions integrate the velocities; 7 accelerations per stage)."""
    x, y, z, ph, th, ps, zp, vx, vy, vz, p, q, r, vzp = s
    h = 0.5 * dt
    k1 = _accel(z, ph, th, ps, zp, vx, vy, vz, p, q, r, vzp, u1, u2, u3, u4, wx, wy, wz, c)
    vx2, vy2, vz2 = vx + h * k1[0], vy + h * k1[1], vz + h * k1[2]
    p2, q2, r2, vzp2 = p + h * k1[3], q + h * k1[4], r + h * k1[5], vzp + h * k1[6]
    k2 = _accel(z + h * vz, ph + h * p, th + h * q, ps + h * r, zp + h * vzp,
                vx2, vy2, vz2, p2, q2, r2, vzp2, u1, u2, u3, u4, wx, wy, wz, c)  # fmt: skip
    vx3, vy3, vz3 = vx + h * k2[0], vy + h * k2[1], vz + h * k2[2]
    p3, q3, r3, vzp3 = p + h * k2[3], q + h * k2[4], r + h * k2[5], vzp + h * k2[6]
    k3 = _accel(z + h * vz2, ph + h * p2, th + h * q2, ps + h * r2, zp + h * vzp2,
                vx3, vy3, vz3, p3, q3, r3, vzp3, u1, u2, u3, u4, wx, wy, wz, c)  # fmt: skip
    vx4, vy4, vz4 = vx + dt * k3[0], vy + dt * k3[1], vz + dt * k3[2]
    p4, q4, r4, vzp4 = p + dt * k3[3], q + dt * k3[4], r + dt * k3[5], vzp + dt * k3[6]
    k4 = _accel(z + dt * vz3, ph + dt * p3, th + dt * q3, ps + dt * r3, zp + dt * vzp3,
                vx4, vy4, vz4, p4, q4, r4, vzp4, u1, u2, u3, u4, wx, wy, wz, c)  # fmt: skip
    d6 = dt / 6.0
    return (
        x + d6 * (vx + 2.0 * (vx2 + vx3) + vx4),
        y + d6 * (vy + 2.0 * (vy2 + vy3) + vy4),
        z + d6 * (vz + 2.0 * (vz2 + vz3) + vz4),
        ph + d6 * (p + 2.0 * (p2 + p3) + p4),
        th + d6 * (q + 2.0 * (q2 + q3) + q4),
        ps + d6 * (r + 2.0 * (r2 + r3) + r4),
        zp + d6 * (vzp + 2.0 * (vzp2 + vzp3) + vzp4),
        vx + d6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),
        vy + d6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
        vz + d6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]),
        p + d6 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]),
        q + d6 * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4]),
        r + d6 * (k1[5] + 2.0 * (k2[5] + k3[5]) + k4[5]),
        vzp + d6 * (k1[6] + 2.0 * (k2[6] + k3[6]) + k4[6]),
    )


def make_rk4(c: PlantConstants):
    """The compiled RK4 step for one plant: ``step(s, dt, u1, u2, u3, u4, wx, wy, wz) -> new state`` (a tuple)."""
    ct = c.as_tuple()

    def step(s: State, dt: float, u1: float, u2: float, u3: float, u4: float, wx: float, wy: float,
             wz: float) -> State:
        return _rk4(tuple(s), dt, u1, u2, u3, u4, wx, wy, wz, ct)

    return step


def rk4_step(
    c: PlantConstants | None,
    s: State,
    dt: float,
    u: tuple[float, float, float, float],
    wind: tuple[float, float, float],
    deriv=None,
) -> State:
    """One classical Runge-Kutta step of length dt (s) with inputs and air velocity held, through the generic
    14-state ``derivative`` (the reference the compiled step is tested against).

    ``deriv`` (from ``make_derivative``) avoids rebuilding the specialised derivative on every call.
    """
    f = deriv if deriv is not None else make_derivative(c)  # type: ignore[arg-type]
    u1, u2, u3, u4 = u
    wx, wy, wz = wind
    h = 0.5 * dt
    k1 = f(s, u1, u2, u3, u4, wx, wy, wz)
    k2 = f([a + h * b for a, b in zip(s, k1, strict=True)], u1, u2, u3, u4, wx, wy, wz)
    k3 = f([a + h * b for a, b in zip(s, k2, strict=True)], u1, u2, u3, u4, wx, wy, wz)
    k4 = f([a + dt * b for a, b in zip(s, k3, strict=True)], u1, u2, u3, u4, wx, wy, wz)
    d6 = dt / 6.0
    return [
        a + d6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4, strict=True)
    ]


def hover_state(
    p: PlantParams, pos_m: tuple[float, float, float] = (0.0, 0.0, 0.0), yaw_rad: float = 0.0
) -> State:
    """The static hover equilibrium: payload at z - l_b - m_p g / k_p, all rates zero."""
    x, y, z = pos_m
    zp = z - p.payload.rest_length_m - p.payload.sag_m(p.body.g_m_s2)
    return [x, y, z, 0.0, 0.0, yaw_rad, zp] + [0.0] * 7


def hover_thrust_n(p: PlantParams) -> float:
    """Collective thrust (N) that holds the hover equilibrium: (m + m_p) g."""
    return (p.body.mass_kg + p.payload.mass_kg) * p.body.g_m_s2


def mechanical_energy_j(c: PlantConstants, s: State) -> float:
    """Kinetic + gravitational + spring energy (J); conserved by the free, undamped, drag-free plant."""
    kin = 0.5 * c.mt * (s[IVX] ** 2 + s[IVY] ** 2) + 0.5 * c.m * s[IVZ] ** 2 + 0.5 * c.mp * s[IVZP] ** 2
    rot = 0.5 * (c.ix * s[IP] ** 2 + c.iy * s[IQ] ** 2 + c.iz * s[IR] ** 2)
    stretch = s[IZ] - s[IZP] - c.lb
    spring = 0.5 * c.kp * stretch**2 if (not c.cord or stretch > 0.0) else 0.0
    return kin + rot + c.g * (c.m * s[IZ] + c.mp * s[IZP]) + spring


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


class Plant:
    """The plant with actuator limits and lag; advances in fixed steps of ``params.dt_s``."""

    def __init__(self, params: PlantParams, state: State | None = None) -> None:
        self.params = params
        self.c = PlantConstants.from_params(params)
        self.deriv = make_derivative(self.c)
        self._ct = self.c.as_tuple()
        self.dt_s = params.dt_s
        self.state: State = tuple(state) if state is not None else tuple(hover_state(params))
        hover = hover_thrust_n(params)
        self.u_act: tuple[float, float, float, float] = (hover, 0.0, 0.0, 0.0)
        act = params.actuator
        self._lag_alpha = 1.0 - math.exp(-self.dt_s / act.lag_s) if act.lag_s > 0.0 else 1.0
        self.slack_events = 0
        self._slack = False

    def saturate(self, u: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
        """Commanded thrust and torques clipped to the actuator limits."""
        a = self.params.actuator
        return (
            _clip(u[0], a.thrust_min_n, a.thrust_max_n),
            _clip(u[1], -a.torque_max_rp_n_m, a.torque_max_rp_n_m),
            _clip(u[2], -a.torque_max_rp_n_m, a.torque_max_rp_n_m),
            _clip(u[3], -a.torque_max_yaw_n_m, a.torque_max_yaw_n_m),
        )

    def step(self, u_cmd: tuple[float, float, float, float], wind: tuple[float, float, float]) -> State:
        """Advance one physics step with the command (after limits and lag) and the air velocity held."""
        return self.step_saturated(self.saturate(u_cmd), wind)

    def step_saturated(
        self, target: tuple[float, float, float, float], wind: tuple[float, float, float]
    ) -> State:
        """``step`` for a command already within the actuator limits (``saturate``), e.g. one held over
        several physics steps."""
        al = self._lag_alpha
        if al < 1.0:
            ua = self.u_act
            target = (
                ua[0] + al * (target[0] - ua[0]),
                ua[1] + al * (target[1] - ua[1]),
                ua[2] + al * (target[2] - ua[2]),
                ua[3] + al * (target[3] - ua[3]),
            )
        self.u_act = target
        self.state = _rk4(self.state, self.dt_s, *target, *wind, self._ct)
        if self.c.cord:
            slack = self.state[IZ] - self.state[IZP] - self.c.lb <= 0.0
            if slack and not self._slack:
                self.slack_events += 1
            self._slack = slack
        return self.state
