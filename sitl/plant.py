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

import numpy as np
from numba import njit

from sitl.dryden import wind_interp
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


@njit(cache=True, inline="always")
def _tension(z, zp, vz, vzp, kp, cp, lb, cord):  # noqa: ANN001, ANN202
    stretch = z - zp - lb
    f = kp * stretch + cp * (vz - vzp)
    if cord and (stretch <= 0.0 or f < 0.0):
        return 0.0
    return f


@njit(cache=True)
def _tension_of(z, zp, vz, vzp, kp, cp, lb, cord):  # noqa: ANN001, ANN202
    return _tension(z, zp, vz, vzp, kp, cp, lb, cord)


def spring_tension(c: PlantConstants, z: float, zp: float, vz: float, vzp: float) -> float:
    """Attachment tension f_s (N, positive pulls the bodies together): k_p stretch + c_p stretch rate.

    With an elastic cord the tension is zero while the cord is slack and never negative.
    """
    return _tension_of(z, zp, vz, vzp, c.kp, c.cp, c.lb, c.cord)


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
    fs = _tension(z, zp, vz, vzp, kp, cp, lb, cord)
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
def truth_series(states, u, wind, c):  # noqa: ANN001, ANN201
    """Payload acceleration (m/s^2) and attachment tension (N) at each row of logged states (N, 14), actuators
    (N, 4) and air (N, 3): what ``_accel`` and ``spring_tension`` give row by row, in one call."""
    n = states.shape[0]
    azp = np.empty(n)
    tension = np.empty(n)
    for i in range(n):
        s = states[i]
        a = _accel(s[2], s[3], s[4], s[5], s[6], s[7], s[8], s[9], s[10], s[11], s[12], s[13],
                   u[i, 0], u[i, 1], u[i, 2], u[i, 3], wind[i, 0], wind[i, 1], wind[i, 2], c)  # fmt: skip
        azp[i] = a[6]
        tension[i] = _tension(s[2], s[6], s[9], s[13], c[7], c[8], c[9], c[10])
    return azp, tension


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


@njit(cache=True, inline="always")
def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


@njit(cache=True)
def _saturate(u, lim):  # noqa: ANN001, ANN202
    """Thrust and torques clipped to ``lim`` = (thrust min, thrust max, roll/pitch torque max, yaw torque max)."""
    return (_clip(u[0], lim[0], lim[1]), _clip(u[1], -lim[2], lim[2]), _clip(u[2], -lim[2], lim[2]),
            _clip(u[3], -lim[3], lim[3]))


@njit(cache=True, inline="always")
def _step_lagged(s, u_act, u, lag_alpha, dt, w, c, slack):  # noqa: ANN001, ANN202
    """One physics step: the actuators move ``lag_alpha`` of the way from ``u_act`` to ``u``, then RK4 with the
    air ``w`` held; returns the state, the actuators, whether the cord is slack and whether it just went slack."""
    if lag_alpha < 1.0:
        u_act = (u_act[0] + lag_alpha * (u[0] - u_act[0]), u_act[1] + lag_alpha * (u[1] - u_act[1]),
                 u_act[2] + lag_alpha * (u[2] - u_act[2]), u_act[3] + lag_alpha * (u[3] - u_act[3]))
    else:
        u_act = u
    s = _rk4(s, dt, u_act[0], u_act[1], u_act[2], u_act[3], w[0], w[1], w[2], c)
    went_slack = False
    if c[10]:
        now = s[IZ] - s[IZP] - c[9] <= 0.0
        went_slack = now and not slack
        slack = now
    return s, u_act, slack, went_slack


@njit(cache=True)
def _step_one(s, u_act, u, lag_alpha, dt, w, c, slack):  # noqa: ANN001, ANN202
    return _step_lagged(s, u_act, u, lag_alpha, dt, w, c, slack)


@njit(cache=True)
def _advance(s, u_act, u_cmd, lim, lag_alpha, dt, k0, n_steps, wx, wy, wz, inv_dt, c, slack):  # noqa: ANN001, ANN202
    """``n_steps`` physics steps from step number ``k0`` with the command ``u_cmd`` (limited to ``lim``) held
    and the air read from the sampled wind (``wind_interp``) at each step's start: (state, actuators, last air,
    slack, slack events)."""
    u = _saturate(u_cmd, lim)
    events = 0
    w = wind_interp(k0 * dt, wx, wy, wz, inv_dt)
    for j in range(n_steps):
        w = wind_interp((k0 + j) * dt, wx, wy, wz, inv_dt)
        s, u_act, slack, went = _step_lagged(s, u_act, u, lag_alpha, dt, w, c, slack)
        events += went
    return s, u_act, w, slack, events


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
        self._limits = (act.thrust_min_n, act.thrust_max_n, act.torque_max_rp_n_m, act.torque_max_yaw_n_m)
        self.slack_events = 0
        self._slack = False

    def saturate(self, u: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
        """Commanded thrust and torques clipped to the actuator limits."""
        return _saturate((float(u[0]), float(u[1]), float(u[2]), float(u[3])), self._limits)

    def step(self, u_cmd: tuple[float, float, float, float], wind: tuple[float, float, float]) -> State:
        """Advance one physics step with the command (after limits and lag) and the air velocity held."""
        return self.step_saturated(self.saturate(u_cmd), wind)

    def step_saturated(
        self, target: tuple[float, float, float, float], wind: tuple[float, float, float]
    ) -> State:
        """``step`` for a command already within the actuator limits (``saturate``), e.g. one held over
        several physics steps."""
        self.state, self.u_act, self._slack, went = _step_one(
            self.state, self.u_act, tuple(map(float, target)), self._lag_alpha, self.dt_s, tuple(map(float, wind)),
            self._ct, self._slack)
        self.slack_events += went
        return self.state

    def advance(
        self, u_cmd: tuple[float, float, float, float], wind_table: tuple, k0: int, n_steps: int
    ) -> tuple[float, float, float]:
        """``n_steps`` physics steps of the command (limited here) from step ``k0``, the air read at each step
        from ``wind_table`` (``sitl.dryden.GustSeries.table``); returns the air of the last step."""
        self.state, self.u_act, wind, self._slack, events = _advance(
            self.state, self.u_act, u_cmd, self._limits, self._lag_alpha, self.dt_s, k0, n_steps, *wind_table,
            self._ct, self._slack)
        self.slack_events += events
        return wind

    @property
    def limits(self) -> tuple[float, float, float, float]:
        """The actuator limits as ``_advance`` reads them."""
        return self._limits

    @property
    def lag_alpha(self) -> float:
        return self._lag_alpha

    @property
    def constants(self) -> tuple:
        return self._ct

    @property
    def slack(self) -> bool:
        return self._slack

    def stepped(self, state: State, u_act: tuple[float, float, float, float], slack: bool, events: int) -> None:
        """Take the result of ``_advance`` run by a caller's compiled step (``sitl.autopilot.Autopilot.tick_plant``)."""
        self.state, self.u_act, self._slack = state, u_act, slack
        self.slack_events += events

    def accelerations(self, wind: tuple[float, float, float]) -> tuple[float, ...]:
        """The 7 accelerations [ax, ay, az, dp, dq, dr, azp] now, with the actuators as they are and the air
        ``wind`` (m/s)."""
        u = self.u_act
        return _accel_of(self.state, u[0], u[1], u[2], u[3], wind[0], wind[1], wind[2], self._ct)
