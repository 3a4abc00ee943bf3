"""Command shaping shared by the autopilot and the companion's laws: a smooth command and its derivatives."""

from __future__ import annotations

import math
from dataclasses import dataclass


def filter_step(
    x: float, dx: float, u: float, omega_rad_s: float, zeta: float, dt: float, ddx_max: float = math.inf
) -> tuple[float, float, float]:
    """One step of x'' = w^2 (u - x) - 2 zeta w x' (semi-implicit Euler, exact enough for omega dt << 1):
    the new (x, x', x''), x'' kept within +-``ddx_max`` (a saturated PD on a double integrator: it still settles,
    and inside the limit it is the linear filter to the bit). Plain arithmetic, so the SITL's autopilot runs this
    same function compiled."""
    ddx = omega_rad_s * omega_rad_s * (u - x) - 2.0 * zeta * omega_rad_s * dx
    if ddx > ddx_max:  # comparisons, not min/max: a NaN stays NaN (the callers' finiteness checks see it)
        ddx = ddx_max
    elif ddx < -ddx_max:
        ddx = -ddx_max
    dx = dx + ddx * dt
    return x + dx * dt, dx, ddx


@dataclass(slots=True)
class CommandFilter:
    """Second-order filter x'' = w^2 (u - x) - 2 zeta w x' giving a smooth command and its two derivatives."""

    omega_rad_s: float
    zeta: float
    x: float = 0.0
    dx: float = 0.0
    ddx: float = 0.0

    def update(self, u: float, dt: float) -> tuple[float, float, float]:
        """Advance by dt (s) toward u (``filter_step``)."""
        self.x, self.dx, self.ddx = filter_step(self.x, self.dx, u, self.omega_rad_s, self.zeta, dt)
        return self.x, self.dx, self.ddx

    def reset(self, x: float) -> None:
        self.x, self.dx, self.ddx = x, 0.0, 0.0
