"""The flight envelope applied to GUIDED: what ``Copter`` hands the autopilot for a client's target, and per tick.

A client's target that is admissible and continues the held one is handed over unchanged (the companion's
100 Hz stream and the shipped missions never engage the limiter, so their flights are bit for bit those of a
SITL without it). Otherwise, or once the held target's own propagation (a velocity or acceleration target held
for seconds) would leave the envelope (checked every telemetry frame), a ``sitl.envelope`` follower takes over
from the held target: it is stepped every autopilot tick and handed over as a fresh target, until the command
is admissible and reached again. Independent of the autopilot: it reads only ``VehicleState`` records and sets
``Target``s. The SITL's own targets (take-off, stops, LAND) do not pass here.
"""

from __future__ import annotations

import math
from dataclasses import replace

from flightcore.records import ZERO3, Target, Vec3
from sitl import envelope as E
from sitl.mav.nav import SpeedOverrides
from sitl.mav.params import ParamState
from sitl.state import VehicleState

CM_PER_M = 100.0
NO_OVERRIDES = SpeedOverrides()
ACC_SMOOTH_S = 0.02
"""Time constant of the follower's acceleration feed-forward (s)."""


def envelope_of(params: ParamState, overrides: SpeedOverrides = NO_OVERRIDES) -> E.Envelope:
    """The envelope the parameters describe (FENCE_*, PLD_FENCE_* box, PLD_TGT_VMAX, WPNAV_ACCEL*, the tilt) with
    the horizontal navigation speed (WPNAV_SPEED, or DO_CHANGE_SPEED's ``overrides``) for the follower's moves to a
    position."""
    nav = overrides.speeds(params.config)
    c, sc = params.config, params.scenario
    ap_params = sc.autopilot  # the scenario's settings (the tilt limit), not the running autopilot
    speed_m_s = c.target_speed_max_m_s
    if ap_params.kind == "arducopter":  # its own WPNAV_SPEED also bounds the follower of a jump
        speed_m_s = min(speed_m_s, ap_params.arducopter.WPNAV_SPEED / CM_PER_M)
    return E.Envelope(
        fence_type=c.fence_type & E.FENCE_TYPE_ALL if c.fence_enable else 0,
        radius_m=c.fence_radius_m,
        north_min_m=c.fence_north_min_m,
        north_max_m=c.fence_north_max_m,
        east_min_m=c.fence_east_min_m,
        east_max_m=c.fence_east_max_m,
        alt_min_m=c.fence_alt_min_m,
        alt_max_m=c.fence_alt_max_m,
        margin_m=c.fence_margin_m,
        speed_max_m_s=speed_m_s,
        accel_xy_m_s2=c.wpnav_accel_cm_s2 / CM_PER_M,
        accel_z_m_s2=c.wpnav_accel_z_cm_s2 / CM_PER_M,
        tilt_accel_m_s2=sc.plant.body.g_m_s2 * math.tan(ap_params.tilt_max_rad),
        nav_xy_m_s=nav.xy_m_s,
    )


def _at(tgt: Target, tau_s: float) -> tuple[Vec3, Vec3]:
    """A target's position and velocity ``tau_s`` after it was set (as the autopilot propagates it)."""
    p, v, a = tgt.pos_m, tgt.vel_m_s, tgt.acc_m_s2
    h = 0.5 * tau_s * tau_s
    pos = (p[0] + v[0] * tau_s + a[0] * h, p[1] + v[1] * tau_s + a[1] * h, p[2] + v[2] * tau_s + a[2] * h)
    return pos, (v[0] + a[0] * tau_s, v[1] + a[1] * tau_s, v[2] + a[2] * tau_s)


class GuidedLimiter:
    """The latest client command and, while the envelope limits it, the follower."""

    def __init__(self, dt_s: float) -> None:
        self.dt_s = dt_s
        self.engagements = 0
        """How often the follower took over (0 in a nominal flight)."""
        self._env_for: ParamState | None = None
        self._env: E.Envelope | None = None
        self.overrides = NO_OVERRIDES
        """DO_CHANGE_SPEED's navigation speeds in the current mode."""
        self.reset()

    def reset(self) -> None:
        """Forget the command (the SITL replaced the target itself: take-off, stop, LAND, disarm)."""
        self.cmd: Target | None = None
        self.kind = 0
        self.cmd_t_s = 0.0
        self.track: E.Track | None = None
        self._acc: Vec3 = ZERO3

    def set_overrides(self, overrides: SpeedOverrides) -> None:
        self.overrides, self._env = overrides, None

    def envelope(self, params: ParamState) -> E.Envelope:
        if self._env_for is not params or self._env is None:
            self._env_for, self._env = params, envelope_of(params, self.overrides)
        return self._env

    def set_heading(self, yaw_rad: float, yaw_rate_rad_s: float, t_s: float) -> None:
        """Turn the command being followed to this heading and yaw rate now (a heading slew)."""
        cmd = self.cmd
        if cmd is not None:
            yaw0 = yaw_rad - yaw_rate_rad_s * (t_s - self.cmd_t_s)
            self.cmd = Target(cmd.pos_m, cmd.vel_m_s, cmd.acc_m_s2, yaw0, yaw_rate_rad_s)

    def accept(self, target: Target, kind: int, st: VehicleState, params: ParamState) -> Target:
        """What the autopilot tracks for a client's new ``target`` at ``st.t_s``: the target itself if allowed."""
        env = self.envelope(params)
        self.cmd, self.kind, self.cmd_t_s = target, kind, st.t_s
        if self.track is None:
            p, v = target.pos_m, target.vel_m_s
            if E.admissible(env, p, v, target.acc_m_s2) and E.continuous(st.target_pos_m, st.target_vel_m_s, p, v):
                return target
            self._engage(st)
        return self._emit(st.t_s)

    def tick(self, st: VehicleState, params: ParamState, frame: bool) -> Target | None:
        """A new target for this autopilot tick, or None (the held one stays)."""
        cmd = self.cmd
        if cmd is None:
            return None
        env = self.envelope(params)
        if self.track is None:
            if not frame or E.admissible(env, st.target_pos_m, st.target_vel_m_s, st.target_acc_m_s2):
                return None
            self._engage(st)
            return self._emit(st.t_s)
        now = self.commanded(st.t_s)
        assert now is not None
        pos, vel, acc = now.pos_m, now.vel_m_s, now.acc_m_s2
        track = E.follow(env, self.track, self.kind, pos, vel, acc, self.dt_s)
        if not E.reached(env, track, self.kind, pos, vel, acc):
            self.track = track
            return self._emit(st.t_s)
        self.track = None
        if self.kind == E.Kind.ACC:
            return replace(now, pos_m=track.pos_m, vel_m_s=track.vel_m_s)
        if self.kind == E.Kind.VEL:
            return replace(now, pos_m=track.pos_m)
        return now

    def commanded(self, t_s: float) -> Target | None:
        """The latest command as its sender gave it, propagated to vehicle time ``t_s`` (None: no command held).

        What POSITION_TARGET_LOCAL_NED reports in GUIDED, as ArduCopter reports its guided target and as the
        message's definition asks ("should match the commands sent"): the request, not the follower's way there.
        """
        cmd = self.cmd
        if cmd is None:
            return None
        tau = t_s - self.cmd_t_s
        pos, vel = _at(cmd, tau)
        return Target(pos, vel, cmd.acc_m_s2, cmd.yaw_rad + cmd.yaw_rate_rad_s * tau, cmd.yaw_rate_rad_s)

    def _engage(self, st: VehicleState) -> None:
        self.track = E.Track(st.target_pos_m, st.target_vel_m_s, st.target_acc_m_s2)
        self._acc = st.target_acc_m_s2
        self.engagements += 1

    def _emit(self, t_s: float) -> Target:
        cmd, track = self.cmd, self.track
        assert cmd is not None and track is not None
        yaw = cmd.yaw_rad + cmd.yaw_rate_rad_s * (t_s - self.cmd_t_s)
        # the feed-forward is the follower's acceleration smoothed over ACC_SMOOTH_S: it flips sign whenever its
        # goal does (two commanders alternating at hundreds of hertz), and that chatter tipped the paper's
        # autopilot over
        a, b = self._acc, track.acc_m_s2
        k = min(1.0, self.dt_s / ACC_SMOOTH_S)
        self._acc = (a[0] + k * (b[0] - a[0]), a[1] + k * (b[1] - a[1]), a[2] + k * (b[2] - a[2]))
        return Target(track.pos_m, track.vel_m_s, self._acc, yaw, cmd.yaw_rate_rad_s)
