"""Command shaping shared by the autopilot and the companion's laws: a smooth command and its derivatives."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(slots=True)
class CommandFilter:
    """Second-order filter x'' = w^2 (u - x) - 2 zeta w x' giving a smooth command and its two derivatives."""

    omega_rad_s: float
    zeta: float
    x: float = 0.0
    dx: float = 0.0
    ddx: float = 0.0

    def update(self, u: float, dt: float) -> tuple[float, float, float]:
        """Advance by dt (s) toward u (semi-implicit Euler, exact enough for omega dt << 1)."""
        w = self.omega_rad_s
        self.ddx = w * w * (u - self.x) - 2.0 * self.zeta * w * self.dx
        self.dx += self.ddx * dt
        self.x += self.dx * dt
        return self.x, self.dx, self.ddx

    def reset(self, x: float) -> None:
        self.x, self.dx, self.ddx = x, 0.0, 0.0
