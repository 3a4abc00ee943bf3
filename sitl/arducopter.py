"""An ArduCopter-like GUIDED autopilot: AC_PosControl, AC_AttitudeControl and hover-throttle learning (our code).

Same interface as ``sitl.autopilot.Autopilot`` (the paper's sliding-mode controller), so ``sitl.sim.Vehicle``
runs either. Each tick (``update``):

1. *Target shaping* (AC_PosControl ``input_pos_vel_accel``): the held GUIDED target (position, velocity,
   acceleration, propagated by ``HeldTarget``) pulls a desired state along a path whose correction speed is at
   most WPNAV_SPEED (horizontal) / WPNAV_SPEED_UP, _DN, acceleration WPNAV_ACCEL / WPNAV_ACCEL_Z and jerk
   PSC_JERK_XY / PSC_JERK_Z; the target's own velocity and acceleration are fed forward. A far target is
   approached at the speed limit; a target behind a moving vehicle is reached after the stopping distance.
2. *Horizontal*: position P (sqrt controller, WPNAV_ACCEL) -> velocity PID (PSC_VELXY_*) + desired
   acceleration -> limited to g tan(lean max) (cross-track first) -> lean angles (ArduPilot's
   ``accel_to_lean_angles``: forward/right acceleration over g, in the heading frame).
3. *Vertical*: position P (sqrt controller, WPNAV_ACCEL_Z) -> velocity P (PSC_VELZ_P) + desired acceleration ->
   acceleration PID (PSC_ACCZ_*, in cm/s/s with ArduPilot's 0.001 output scale) + hover throttle -> angle boost
   1 / cos(tilt) -> throttle 0..1; thrust U1 = throttle x the plant's maximum thrust (a linear thrust curve).
   The measured vertical acceleration is the velocity's change over the last tick (an ideal EKF).
4. *Attitude* (``input_euler_angle_roll_pitch_yaw``): the attitude target moves towards the lean and heading
   commands with ArduPilot's input shaping (time constant ATC_INPUT_TC, angular accelerations ATC_ACCEL_*_MAX);
   angle P (sqrt controller, half the angular acceleration limit) + the target's rate (ATC_RATE_FF_ENAB) gives
   the rate targets; rate PIDs (ATC_RAT_*) give ArduPilot's normalised axis outputs.
5. *Torques*: an axis output u (-1..1) is an angular-acceleration demand u x alpha_full with alpha_full =
   the plant's torque limit / its inertia, so torque = u x I x alpha_full = u x the torque limit: +-1 is full
   authority, as ArduCopter's mixer makes +-1 full differential thrust.
6. *Hover learning* (MOT_HOVER_LEARN): in level hover (desired climb rate zero, |vz| < 0.6 m/s, roll and pitch
   under 5 deg) the hover throttle follows the throttle with a 10 s time constant (AP_Motors).

The plant's Euler-rate state (p, q, r = d(phi, theta, psi)/dt) is taken as the body rates (the paper's
hover-simplified model). Pure code: the state is the shaped target, the filters and integrators.
"""

from __future__ import annotations

import math

from flightcore.frames import wrap_pi
from flightcore.records import Target
from sitl.ac_shaping import (
    Pid,
    PidGains,
    limit_accel_xy,
    shape_accel,
    shape_pos_vel_accel,
    shape_pos_vel_accel_xy,
    sqrt_controller,
    sqrt_controller_xy,
)
from sitl.arducopter_params import CDEG_PER_DEG, CM_PER_M, ArduCopterParams
from sitl.autopilot import HeldTarget
from sitl.params import AutopilotParams, PlantParams
from sitl.plant import IP, IPHI, IPSI, IQ, IR, ITHETA, IVX, IVY, IVZ, IX, IY, IZ, State

ACCZ_OUTPUT_SCALE = 0.001
"""ArduPilot's PSC_ACCZ PID works in cm/s/s and its output times 0.001 is throttle."""
ACCEL_Z_MIN_LIMIT_M_S2 = 7.5
"""AC_PosControl caps the downward shaping acceleration at 750 cm/s/s."""
HOVER_LEARN_TC_S = 10.0
HOVER_LEARN_MAX_CLIMB_M_S = 0.6
HOVER_LEARN_MAX_LEAN_RAD = math.radians(5.0)
HOVER_LEARN_DESIRED_CLIMB_EPS_M_S = 1e-3
"""ArduCopter learns only while the desired climb rate is zero; our shaped target reaches zero only to rounding."""
THROTTLE_HOVER_MIN = 0.125
THROTTLE_HOVER_MAX = 0.6875
BOOST_COS_MIN = 0.1
"""Angle boost is 1 / max(cos(tilt), 0.1), as AC_AttitudeControl_Multi."""
ANGLE_P_ACCEL_FRACTION = 0.5
"""The angle P's sqrt controller is limited to half the axis' angular acceleration (AC_AttitudeControl)."""


def _att_gains(p: ArduCopterParams, axis: str, dt_s: float) -> PidGains:
    g = lambda n: getattr(p, f"ATC_RAT_{axis}_{n}")  # noqa: E731
    if axis == "YAW":
        return PidGains(g("P"), g("I"), g("D"), g("IMAX"), flt_error_hz=g("FLTE"))
    return PidGains(g("P"), g("I"), g("D"), g("IMAX"), flt_d_hz=g("FLTD"))


class ArduCopterAutopilot:
    """Target + state -> (U1, U2, U3, U4) the way ArduCopter's GUIDED mode computes them."""

    def __init__(self, params: AutopilotParams, plant: PlantParams, initial_state: State) -> None:
        self.dt_s = 1.0 / params.rate_hz
        self.g = plant.body.g_m_s2
        self.thrust_max_n = plant.actuator.thrust_max_n
        act, body = plant.actuator, plant.body
        self.torque_full_n_m = (act.torque_max_rp_n_m, act.torque_max_rp_n_m, act.torque_max_yaw_n_m)
        self.inertia_kg_m2 = (body.ixx_kg_m2, body.iyy_kg_m2, body.izz_kg_m2)
        s = initial_state
        self.held = HeldTarget(Target(pos_m=(s[IX], s[IY], s[IZ]), yaw_rad=s[IPSI]), 0.0)
        self.p = params.arducopter
        self.hover_throttle = self.p.MOT_THST_HOVER
        self.throttle = self.hover_throttle
        self.last_thrust_n = self.throttle * self.thrust_max_n
        self.last_att_cmd: tuple[float, float, float] = (s[IPHI], s[ITHETA], s[IPSI])
        self._build_pids()
        self.reset_attitude_filters(s)

    # ----------------------------------------------------------------- parameters and resets
    def _build_pids(self) -> None:
        p, dt = self.p, self.dt_s
        vxy = PidGains(p.PSC_VELXY_P, p.PSC_VELXY_I, p.PSC_VELXY_D, p.PSC_VELXY_IMAX / CM_PER_M,
                       flt_error_hz=p.PSC_VELXY_FLTE, flt_d_hz=p.PSC_VELXY_FLTD)  # fmt: skip
        accz = PidGains(p.PSC_ACCZ_P, p.PSC_ACCZ_I, p.PSC_ACCZ_D, p.PSC_ACCZ_IMAX, flt_error_hz=p.PSC_ACCZ_FLTE)
        gains = (vxy, vxy, accz, _att_gains(p, "RLL", dt), _att_gains(p, "PIT", dt), _att_gains(p, "YAW", dt))
        old = getattr(self, "pids", None)
        if old is None:
            self.pids = [Pid(g, dt) for g in gains]
        else:  # new gains, same integrators and filters (a PARAM_SET in flight)
            for pid, g in zip(old, gains, strict=True):
                pid.gains = g
                pid.integrator = max(-g.imax, min(g.imax, pid.integrator))

    def set_params(self, params: ArduCopterParams) -> None:
        """New parameters in flight: gains and limits from the next tick; a changed MOT_THST_HOVER is taken as
        the hover throttle (the learner goes on from it)."""
        if params.MOT_THST_HOVER != self.p.MOT_THST_HOVER:
            self.hover_throttle = params.MOT_THST_HOVER
        self.p = params
        self._build_pids()

    def set_target(self, target: Target, t_s: float) -> None:
        """Hold a new GUIDED target from time t_s (s); the shaping moves the desired state towards it."""
        self.held = HeldTarget(target, t_s)

    def reset_attitude_filters(self, s: State) -> None:
        """Re-initialise at the vehicle's state (arming, takeoff): the shaped target at its position and velocity,
        the attitude target at its attitude, integrators empty; the learned hover throttle is kept."""
        self.pos_d = [s[IX], s[IY], s[IZ]]
        self.vel_d = [s[IVX], s[IVY], s[IVZ]]
        self.acc_d = [0.0, 0.0, 0.0]
        self.att_t = [s[IPHI], s[ITHETA], s[IPSI]]
        self.rate_t = [0.0, 0.0, 0.0]
        self.vz_prev = s[IVZ]
        self.accel_limited = False
        self.thr_limit = 0
        for pid in self.pids:
            pid.reset()
        self.last_att_cmd = (s[IPHI], s[ITHETA], s[IPSI])

    # ----------------------------------------------------------------- the loops
    def _shape_target(self, t_s: float) -> None:
        """Move the desired (pos, vel, acc) one tick towards the held target, within WPNAV/PSC limits.

        As AC_PosControl's ``input_pos_vel_accel_xy/_z``: the desired state first moves on with last tick's
        acceleration, then the new acceleration is shaped from there, with the limits on the total (GUIDED's
        ``limit_output`` true): the target's acceleration feed-forward is within WPNAV_ACCEL(_Z) too."""
        p, dt = self.p, self.dt_s
        pos, vel, acc = self.held.at(t_s)
        pd, vd, ad = self.pos_d, self.vel_d, self.acc_d
        for i in range(3):
            pd[i] += vd[i] * dt + 0.5 * ad[i] * dt * dt
            vd[i] += ad[i] * dt
        axy = shape_pos_vel_accel_xy(
            (pos[0], pos[1]), (vel[0], vel[1]), (acc[0], acc[1]), (pd[0], pd[1]), (vd[0], vd[1]), (ad[0], ad[1]),
            p.speed_xy_m_s, p.accel_xy_m_s2, p.PSC_JERK_XY, dt, limit_total=True,
        )
        a_z = p.accel_z_m_s2
        az = shape_pos_vel_accel(
            pos[2], vel[2], acc[2], pd[2], vd[2], ad[2], -p.speed_down_m_s, p.speed_up_m_s,
            -min(a_z, ACCEL_Z_MIN_LIMIT_M_S2), a_z, p.PSC_JERK_Z, dt, limit_total=True,
        )
        ad[0], ad[1], ad[2] = axy[0], axy[1], az

    def _horizontal(self, s: State) -> tuple[float, float]:
        """Lean angles (roll, pitch) from the position and velocity loops and the desired acceleration."""
        p, dt = self.p, self.dt_s
        pd, vd, ad = self.pos_d, self.vel_d, self.acc_d
        v_corr = sqrt_controller_xy((pd[0] - s[IX], pd[1] - s[IY]), p.PSC_POSXY_P, p.accel_xy_m_s2, dt)
        vt = (vd[0] + v_corr[0], vd[1] + v_corr[1])
        lim = self.accel_limited
        a = (
            self.pids[0].update(vt[0], s[IVX], lim) + ad[0],
            self.pids[1].update(vt[1], s[IVY], lim) + ad[1],
        )
        lean = p.lean_max_rad
        (ax, ay), self.accel_limited = limit_accel_xy((vd[0], vd[1]), a, self.g * math.tan(lean))
        psi = s[IPSI]
        c, sn = math.cos(psi), math.sin(psi)
        fwd = ax * c + ay * sn
        left = -ax * sn + ay * c
        pitch = math.atan(fwd / self.g)
        roll = math.atan(-left * math.cos(pitch) / self.g)
        return max(-lean, min(lean, roll)), max(-lean, min(lean, pitch))

    def _vertical(self, s: State) -> float:
        """Throttle (0..1) from the vertical position, velocity and acceleration loops and the hover throttle."""
        p, dt = self.p, self.dt_s
        vz = s[IVZ]
        v_t = sqrt_controller(self.pos_d[2] - s[IZ], p.PSC_POSZ_P, p.accel_z_m_s2, dt) + self.vel_d[2]
        a_t = p.PSC_VELZ_P * (v_t - vz) + self.acc_d[2]
        a_meas = (vz - self.vz_prev) / dt
        self.vz_prev = vz
        pid = self.pids[2]
        err_sign = a_t - a_meas
        limited = (self.thr_limit > 0 and err_sign > 0.0) or (self.thr_limit < 0 and err_sign < 0.0)
        out = pid.update(a_t * CM_PER_M, a_meas * CM_PER_M, limited) * ACCZ_OUTPUT_SCALE
        thr = self.hover_throttle + out
        tilt_cos = math.cos(s[IPHI]) * math.cos(s[ITHETA])
        thr /= max(tilt_cos, BOOST_COS_MIN)
        self.thr_limit = 1 if thr >= 1.0 else -1 if thr <= 0.0 else 0
        return max(0.0, min(1.0, thr))

    def _learn_hover(self, s: State) -> None:
        """MOT_HOVER_LEARN: the hover throttle follows the throttle in level, steady hover (10 s time constant)."""
        if not self.p.MOT_HOVER_LEARN or abs(self.vel_d[2]) > HOVER_LEARN_DESIRED_CLIMB_EPS_M_S:
            return
        if abs(s[IVZ]) >= HOVER_LEARN_MAX_CLIMB_M_S or self.throttle <= 0.0:
            return
        if abs(s[IPHI]) >= HOVER_LEARN_MAX_LEAN_RAD or abs(s[ITHETA]) >= HOVER_LEARN_MAX_LEAN_RAD:
            return
        dt = self.dt_s
        h = self.hover_throttle + dt / (dt + HOVER_LEARN_TC_S) * (self.throttle - self.hover_throttle)
        self.hover_throttle = max(THROTTLE_HOVER_MIN, min(THROTTLE_HOVER_MAX, h))

    def _attitude(self, t_s: float, s: State, roll_cmd: float, pitch_cmd: float) -> tuple[float, float, float]:
        """Input shaping of the attitude target, angle P + rate feed-forward, rate PIDs -> torques (N m)."""
        p, dt = self.p, self.dt_s
        tgt = self.held.target
        yaw_rate_in = tgt.yaw_rate_rad_s
        yaw_cmd = tgt.yaw_rad + yaw_rate_in * max(0.0, t_s - self.held.t_set_s)
        accel_max = tuple(math.radians(a / CDEG_PER_DEG) for a in (p.ATC_ACCEL_R_MAX, p.ATC_ACCEL_P_MAX,
                                                                    p.ATC_ACCEL_Y_MAX))  # fmt: skip
        cmds = (roll_cmd, pitch_cmd, yaw_cmd)
        ff_rates = (0.0, 0.0, yaw_rate_in)
        att, rate_t = self.att_t, self.rate_t
        for i in range(3):
            err = wrap_pi(cmds[i] - att[i])
            if p.ATC_RATE_FF_ENAB:
                tc = max(p.ATC_INPUT_TC, 0.01)
                want = ff_rates[i] + sqrt_controller(err, 1.0 / tc, accel_max[i], dt)
                rate_t[i] = shape_accel(want, rate_t[i], accel_max[i], dt) if accel_max[i] > 0.0 else want
                att[i] += rate_t[i] * dt
            else:
                att[i], rate_t[i] = att[i] + err, 0.0
        att[2] = s[IPSI] + wrap_pi(att[2] - s[IPSI])
        self.last_att_cmd = (att[0], att[1], att[2])
        meas = (s[IPHI], s[ITHETA], s[IPSI])
        rates = (s[IP], s[IQ], s[IR])
        angle_p = (p.ATC_ANG_RLL_P, p.ATC_ANG_PIT_P, p.ATC_ANG_YAW_P)
        out = []
        for i in range(3):
            lim = ANGLE_P_ACCEL_FRACTION * accel_max[i]
            rate_cmd = sqrt_controller(wrap_pi(att[i] - meas[i]), angle_p[i], lim, dt)
            if p.ATC_RATE_FF_ENAB:
                rate_cmd += rate_t[i]
            u = self.pids[3 + i].update(rate_cmd, rates[i], False)
            alpha_full = self.torque_full_n_m[i] / self.inertia_kg_m2[i]
            out.append(u * self.inertia_kg_m2[i] * alpha_full)
        return out[0], out[1], out[2]

    def update(self, t_s: float, s: State) -> tuple[float, float, float, float]:
        """One control step at time t_s for state s: thrust (N) and body torques (N m)."""
        self._shape_target(t_s)
        roll_cmd, pitch_cmd = self._horizontal(s)
        self.throttle = self._vertical(s)
        self._learn_hover(s)
        u2, u3, u4 = self._attitude(t_s, s, roll_cmd, pitch_cmd)
        u1 = self.throttle * self.thrust_max_n
        self.last_thrust_n = u1
        return u1, u2, u3, u4
