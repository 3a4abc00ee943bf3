"""Sensor models: what an autopilot publishes, each quantity at its own rate, with noise, bias and latency.

Channels: position (m), velocity (m/s), attitude (rad), body rates (rad/s), IMU specific force (m/s^2, body FLU),
gyro (rad/s) and commanded collective thrust (N). A sample is taken on the channel's own clock, corrupted by a
constant bias and white Gaussian noise, and becomes visible ``latency_s`` later. Seeded and pure: the same seed
and the same sequence of calls give the same measurements.
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass, field

from flightcore.records import ZERO3, Telemetry
from sitl.params import SensorChannel, SensorParams
from sitl.plant import IP, IPHI, IPSI, ITHETA, IVX, IX, State

CHANNELS = ("position", "velocity", "attitude", "rates", "accel", "gyro", "thrust")
TIME_EPS_S = 1e-9
_STATE_INDEX = {"position": IX, "velocity": IVX, "attitude": IPHI, "rates": IP, "gyro": IP}
"""Channels that read three consecutive state components, from this index."""
_FRAME_CHANNELS = ("position", "velocity", "attitude", "rates", "accel", "gyro")
"""The channels in ``Telemetry``'s field order (then the thrust)."""


def specific_force_body(
    s: State, acc_world: tuple[float, float, float], g: float
) -> tuple[float, float, float]:
    """Accelerometer reading (m/s^2, body FLU): R^T (a - g_vec), g_vec = (0, 0, -g), R = Rz Ry Rx."""
    fx, fy, fz = acc_world[0], acc_world[1], acc_world[2] + g
    cph, sph = math.cos(s[IPHI]), math.sin(s[IPHI])
    cth, sth = math.cos(s[ITHETA]), math.sin(s[ITHETA])
    cps, sps = math.cos(s[IPSI]), math.sin(s[IPSI])
    # rows of R^T = columns of R
    bx = cth * cps * fx + cth * sps * fy - sth * fz
    by = (sph * sth * cps - cph * sps) * fx + (sph * sth * sps + cph * cps) * fy + sph * cth * fz
    bz = (cph * sth * cps + sph * sps) * fx + (cph * sth * sps - sph * cps) * fy + cph * cth * fz
    return bx, by, bz


@dataclass(slots=True)
class _Channel:
    spec: SensorChannel
    period_s: float
    next_t_s: float = 0.0
    pending: deque[tuple[float, float, tuple[float, ...]]] = field(default_factory=deque)
    latest: tuple[float, ...] | None = None
    latest_t_s: float = -math.inf


class SensorSuite:
    """The published measurements of one vehicle. ``sample`` at control ticks, ``poll`` to deliver."""

    def __init__(self, params: SensorParams, g_m_s2: float, seed: int) -> None:
        self.params = params
        self.g = g_m_s2
        self._rng = random.Random(seed)
        self._ch = {
            name: _Channel(getattr(params, name), 1.0 / getattr(params, name).rate_hz) for name in CHANNELS
        }
        self._next_due_s = 0.0

    def due(self, t_s: float) -> bool:
        """Whether any channel takes a sample at time t_s."""
        return t_s + TIME_EPS_S >= self._next_due_s

    def accel_due(self, t_s: float) -> bool:
        return t_s + TIME_EPS_S >= self._ch["accel"].next_t_s

    def _corrupt(self, spec: SensorChannel, vals: tuple[float, ...]) -> tuple[float, ...]:
        if spec.noise_std == 0.0 and spec.bias == 0.0:
            return vals
        g = self._rng.gauss
        return tuple(v + spec.bias + spec.noise_std * g(0.0, 1.0) for v in vals)

    def sample(
        self, t_s: float, s: State, acc_world: tuple[float, float, float] | None, thrust_cmd_n: float
    ) -> None:
        """Take the samples that are due at t_s from the true state, acceleration and thrust command."""
        for name, ch in self._ch.items():
            if t_s + TIME_EPS_S < ch.next_t_s:
                continue
            ch.next_t_s += ch.period_s
            if ch.next_t_s <= t_s:  # caller skipped ticks: resynchronise instead of bursting
                ch.next_t_s = t_s + ch.period_s
            first = _STATE_INDEX.get(name)
            if first is not None:
                vals: tuple[float, ...] = (s[first], s[first + 1], s[first + 2])
            elif name == "accel":
                if acc_world is None:
                    raise ValueError("accel sample due but no acceleration given")
                vals = specific_force_body(s, acc_world, self.g)
            else:
                vals = (thrust_cmd_n,)
            spec = ch.spec
            if spec.noise_std != 0.0 or spec.bias != 0.0:
                vals = self._corrupt(spec, vals)
            ch.pending.append((t_s + spec.latency_s, t_s, vals))
        self._next_due_s = min(ch.next_t_s for ch in self._ch.values())

    def poll(self, t_s: float) -> None:
        """Deliver every sample whose latency has elapsed by t_s."""
        for ch in self._ch.values():
            pend = ch.pending
            while pend and pend[0][0] <= t_s + TIME_EPS_S:
                _, ts, vals = pend.popleft()
                ch.latest, ch.latest_t_s = vals, ts

    def telemetry(self, t_s: float) -> Telemetry:
        """The frame a companion sees at t_s: the latest delivered sample of each channel."""
        self.poll(t_s)
        vals: list[object] = [t_s]
        for name in _FRAME_CHANNELS:  # Telemetry's field order: (value, time) per channel
            c = self._ch[name]
            vals += (c.latest, c.latest_t_s) if c.latest is not None else (ZERO3, -math.inf)
        c = self._ch["thrust"]
        vals += (c.latest[0], c.latest_t_s) if c.latest is not None else (0.0, -math.inf)
        return Telemetry(*vals)  # type: ignore[arg-type]
