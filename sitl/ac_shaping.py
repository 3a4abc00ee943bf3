"""Kinematic shaping and PID pieces of an ArduCopter-like controller (our code, after AP_Math/control and AC_PID).

- ``sqrt_controller``: a P controller whose output is limited so that the *rate of change* of the output stays
  below a second-order limit: linear near zero, sqrt(2 a |e|) far away; never overshoots the error in one step.
- ``shape_vel_accel`` / ``shape_pos_vel_accel`` (one axis) and their ``_xy`` forms (two axes, on the vector's
  length): move a desired (pos, vel, accel) state towards an input state with the velocity, acceleration and jerk
  limits, as AC_PosControl does with a GUIDED target before its controllers see it. The input's own velocity and
  acceleration pass as feed-forward; with ``limit_total`` false only the correction is limited, with it true (what
  AC_PosControl's ``input_pos_vel_accel_xy/_z`` default to, and so GUIDED) the total velocity and acceleration too.
- ``Pid``: AC_PID's structure (filtered target, error and derivative; integrator clamp and freeze when the output
  is limited).

Pure functions of their arguments; the only state is in ``Pid`` and in the caller's shaped target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Vec2 = tuple[float, float]


def lowpass_alpha(cutoff_hz: float, dt_s: float) -> float:
    """Gain of a first-order low-pass at ``cutoff_hz`` sampled every ``dt_s`` (1: no filtering)."""
    if cutoff_hz <= 0.0:
        return 1.0
    rc = 1.0 / (2.0 * math.pi * cutoff_hz)
    return dt_s / (dt_s + rc)


def sqrt_controller(error: float, p: float, second_ord_lim: float, dt_s: float) -> float:
    """Correction rate for ``error``: ``p * error`` near zero, limited so its change stays below ``second_ord_lim``."""
    if second_ord_lim <= 0.0:
        out = error * p
    elif p == 0.0:
        out = math.copysign(math.sqrt(2.0 * second_ord_lim * abs(error)), error)
    else:
        linear = second_ord_lim / (p * p)
        if abs(error) > linear:
            out = math.copysign(math.sqrt(2.0 * second_ord_lim * (abs(error) - 0.5 * linear)), error)
        else:
            out = error * p
    if dt_s > 0.0:
        bound = abs(error) / dt_s
        out = max(-bound, min(bound, out))
    return out


def sqrt_controller_xy(error: Vec2, p: float, second_ord_lim: float, dt_s: float) -> Vec2:
    """``sqrt_controller`` on the length of a 2-D error, keeping its direction."""
    n = math.hypot(error[0], error[1])
    if n <= 0.0:
        return (0.0, 0.0)
    k = sqrt_controller(n, p, second_ord_lim, dt_s) / n
    return (error[0] * k, error[1] * k)


def stopping_distance_m(speed_m_s: float, p: float, accel_m_s2: float) -> float:
    """Distance the sqrt controller needs to bring ``speed_m_s`` to zero (inverse of ``sqrt_controller``)."""
    v = abs(speed_m_s)
    if accel_m_s2 <= 0.0:
        return v / p if p > 0.0 else 0.0
    if p <= 0.0:
        return v * v / (2.0 * accel_m_s2)
    if v < accel_m_s2 / p:
        return v / p
    return 0.5 * accel_m_s2 / (p * p) + v * v / (2.0 * accel_m_s2)


def _limit_length(v: Vec2, limit: float) -> Vec2:
    n = math.hypot(v[0], v[1])
    if limit > 0.0 and n > limit:
        k = limit / n
        return (v[0] * k, v[1] * k)
    return v


def shape_accel(accel_in: float, accel: float, jerk_max: float, dt_s: float) -> float:
    """``accel`` moved towards ``accel_in`` by at most ``jerk_max * dt_s``."""
    step = jerk_max * dt_s
    return accel + max(-step, min(step, accel_in - accel))


def shape_vel_accel(
    vel_in: float, accel_in: float, vel: float, accel: float, accel_min: float, accel_max: float, jerk_max: float,
    dt_s: float,
) -> float:
    """New desired acceleration that brings ``vel`` to ``vel_in`` (plus the input's acceleration), jerk limited."""
    err = vel_in - vel
    k = jerk_max / (accel_max if err > 0.0 else -accel_min)
    a = sqrt_controller(err, k, jerk_max, dt_s)
    a = max(accel_min, min(accel_max, a)) + accel_in
    return shape_accel(a, accel, jerk_max, dt_s)


def sqrt_controller_accel(error: float, rate_cmd: float, rate_state: float, p: float, second_ord_lim: float) -> float:
    """Rate of change of ``sqrt_controller``'s output while the state closes at ``rate_state`` (chain rule); zero
    when moving away. Fed forward, it lets the next loop follow the sqrt curve without lagging behind it."""
    if rate_cmd * rate_state <= 0.0:
        return 0.0
    if second_ord_lim <= 0.0 or (p > 0.0 and abs(error) <= second_ord_lim / (p * p)):
        return -p * rate_state
    return -(second_ord_lim / abs(rate_cmd)) * rate_state if rate_cmd != 0.0 else 0.0


def shape_pos_vel_accel(
    pos_in: float, vel_in: float, accel_in: float, pos: float, vel: float, accel: float, vel_min: float,
    vel_max: float, accel_min: float, accel_max: float, jerk_max: float, dt_s: float, limit_total: bool = False,
) -> float:
    """New desired acceleration that brings (pos, vel) to the input's, the correction speed within [vel_min,
    vel_max], the correction acceleration within [accel_min, accel_max] and the jerk below ``jerk_max``;
    ``limit_total``: the speed and acceleration limits hold for the sum of the input's and the correction's.

    The velocity correction comes from a sqrt controller on the position error (gain jerk / accel, so the
    velocity loop below it is as fast as the jerk allows), biased by its own rate of change: the desired state
    then stops on the input instead of overshooting it by the velocity loop's lag."""
    err = pos_in - pos
    a_lim = -accel_min if err > 0.0 else accel_max
    k_v = jerk_max / a_lim
    v_corr = sqrt_controller(err, k_v, a_lim, dt_s)
    v_corr += sqrt_controller_accel(err, v_corr, vel - vel_in, k_v, a_lim) / k_v
    v_corr = max(vel_min, min(vel_max, v_corr))
    v_t = vel_in + v_corr
    if limit_total:
        v_t = max(vel_min, min(vel_max, v_t))
    a = max(accel_min, min(accel_max, (v_t - vel) * k_v)) + accel_in
    if limit_total:
        a = max(accel_min, min(accel_max, a))
    return shape_accel(a, accel, jerk_max, dt_s)


def limit_accel_xy(vel: Vec2, accel: Vec2, accel_max: float) -> tuple[Vec2, bool]:
    """``accel`` within ``accel_max``, cross-track (normal to ``vel``) first, and whether it was cut."""
    ax, ay = accel
    if accel_max <= 0.0 or ax * ax + ay * ay <= accel_max * accel_max:
        return accel, False
    n = math.hypot(vel[0], vel[1])
    if n <= 0.0:
        return _limit_length(accel, accel_max), True
    ux, uy = vel[0] / n, vel[1] / n
    along = ux * ax + uy * ay
    cross = _limit_length((ax - along * ux, ay - along * uy), accel_max)
    room = math.sqrt(max(0.0, accel_max * accel_max - cross[0] ** 2 - cross[1] ** 2))
    along = max(-room, min(room, along))
    return (cross[0] + along * ux, cross[1] + along * uy), True


def shape_pos_vel_accel_xy(
    pos_in: Vec2, vel_in: Vec2, accel_in: Vec2, pos: Vec2, vel: Vec2, accel: Vec2, vel_max: float,
    accel_max: float, jerk_max: float, dt_s: float, limit_total: bool = False,
) -> Vec2:
    """Two-axis ``shape_pos_vel_accel`` on the vector lengths: the correction velocity along the position error
    (at most ``vel_max``), one acceleration budget (cross-track first) and one jerk budget for both axes;
    ``limit_total``: the total velocity within ``vel_max`` and the total acceleration within ``accel_max``."""
    ex, ey = pos_in[0] - pos[0], pos_in[1] - pos[1]
    n = math.hypot(ex, ey)
    k_v = jerk_max / accel_max
    vc = (0.0, 0.0)
    if n > 0.0:
        closing = ((vel[0] - vel_in[0]) * ex + (vel[1] - vel_in[1]) * ey) / n
        v_len = sqrt_controller(n, k_v, accel_max, dt_s)
        v_len += sqrt_controller_accel(n, v_len, closing, k_v, accel_max) / k_v
        if vel_max > 0.0:
            v_len = max(-vel_max, min(vel_max, v_len))
        vc = (ex * v_len / n, ey * v_len / n)
    v_t = (vel_in[0] + vc[0], vel_in[1] + vc[1])
    if limit_total and vel_max > 0.0:
        v_t = _limit_length(v_t, vel_max)
    a = ((v_t[0] - vel[0]) * k_v, (v_t[1] - vel[1]) * k_v)
    a, _ = limit_accel_xy(vel, a, accel_max)
    want = (a[0] + accel_in[0], a[1] + accel_in[1])
    if limit_total:
        want = _limit_length(want, accel_max)
    d = _limit_length((want[0] - accel[0], want[1] - accel[1]), jerk_max * dt_s)
    return (accel[0] + d[0], accel[1] + d[1])


@dataclass(frozen=True, slots=True)
class PidGains:
    """AC_PID's gains: P, I, D, the integrator's clamp and the target, error and derivative filters (Hz, 0: off)."""

    kp: float
    ki: float
    kd: float
    imax: float
    flt_target_hz: float = 0.0
    flt_error_hz: float = 0.0
    flt_d_hz: float = 0.0


class Pid:
    """One axis of AC_PID: out = P e + I + D de/dt on the filtered error; the integrator stops when ``limit`` is
    set and integrating would push further the same way."""

    def __init__(self, gains: PidGains, dt_s: float) -> None:
        self.dt_s = dt_s
        self.gains = gains
        self.reset()

    def reset(self, integrator: float = 0.0) -> None:
        self.integrator = integrator
        self.target: float | None = None
        self.error = 0.0
        self.derivative = 0.0

    def update(self, target: float, measurement: float, limit: bool = False) -> float:
        g, dt = self.gains, self.dt_s
        if self.target is None:  # first call: filters start at the input, no derivative kick
            self.target = target
            self.error = target - measurement
            self.derivative = 0.0
        else:
            self.target += lowpass_alpha(g.flt_target_hz, dt) * (target - self.target)
            err = self.target - measurement
            prev = self.error
            self.error += lowpass_alpha(g.flt_error_hz, dt) * (err - self.error)
            d = (self.error - prev) / dt
            self.derivative += lowpass_alpha(g.flt_d_hz, dt) * (d - self.derivative)
        e = self.error
        if g.ki > 0.0:
            if not limit or (self.integrator * e < 0.0):
                self.integrator += g.ki * e * dt
            self.integrator = max(-g.imax, min(g.imax, self.integrator))
        else:
            self.integrator = 0.0
        return g.kp * e + self.integrator + g.kd * self.derivative
