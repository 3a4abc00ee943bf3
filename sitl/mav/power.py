"""A simple battery for BATTERY_STATUS and SYS_STATUS: a LiPo pack drained by the rotors' power for the thrust.

- Power: ideal induced power of a hovering rotor disk (momentum theory), P = T^1.5 / sqrt(2 rho A), over a
  propulsion efficiency (figure of merit x motor and ESC efficiency), plus a constant avionics current. The
  thrust T is the autopilot's collective thrust command (``Telemetry.thrust_n``) while the vehicle flies; on the
  ground the motors are off (no MOT_SPIN_ARM here).
- Pack: open-circuit voltage linear in the charge used, from ``SIM_BATT_VOLTAGE`` (full) down to
  ``EMPTY_CELL_V / FULL_CELL_V`` of it (empty); voltage under load = open circuit - current x internal
  resistance. Cells: ``SIM_BATT_VOLTAGE`` / 4.2 V, rounded. Remaining = 1 - used / ``BATT_CAPACITY``.
- The charge is integrated over simulation time at each telemetry snapshot (every frame while a client streams at
  the frame rate, else at the stream rates), never reset (every arming restarts the physics, not the battery),
  and stops at empty. Case 1 (2.64 kg) hovers at about 26 N: 390 W, 24 A, 15.6 V; a 5000 mAh pack lasts ~12 min.

It never acts on the vehicle: no battery failsafe, the physics does not see the voltage.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

AIR_DENSITY_KG_M3 = 1.225
ROTOR_DISK_AREA_M2 = 0.2
"""Four 10-inch propellers."""
PROPULSION_EFFICIENCY = 0.48
"""Figure of merit 0.6 x motor and ESC efficiency 0.8."""
AVIONICS_CURRENT_A = 0.5
INTERNAL_RESISTANCE_OHM = 0.05
FULL_CELL_V = 4.2
EMPTY_CELL_V = 3.3
LOW_REMAINING = 0.2
"""BATTERY_STATUS.charge_state LOW below this fraction, CRITICAL below half of it."""
S_PER_US = 1e-6
MAH_PER_AS = 1000.0 / 3600.0


@dataclass(frozen=True)
class BatteryConfig:
    """The battery parameters (ArduPilot's BATT_CAPACITY, its SITL's SIM_BATT_VOLTAGE)."""

    capacity_mah: int = 5000
    full_voltage_v: float = 16.8


def rotor_power_w(thrust_n: float) -> float:
    """Electrical power for a collective thrust (W)."""
    t = max(0.0, thrust_n)
    return t**1.5 / math.sqrt(2.0 * AIR_DENSITY_KG_M3 * ROTOR_DISK_AREA_M2) / PROPULSION_EFFICIENCY


class Battery:
    """The pack's state: charge and energy used so far, and the latest current and voltage."""

    def __init__(self) -> None:
        self.used_mah = 0.0
        self.used_j = 0.0
        self.current_a = AVIONICS_CURRENT_A
        self.voltage_v = BatteryConfig().full_voltage_v
        self._last_us: int | None = None

    def cells(self, cfg: BatteryConfig) -> int:
        return max(1, round(cfg.full_voltage_v / FULL_CELL_V))

    def remaining(self, cfg: BatteryConfig) -> float:
        """Fraction of the capacity left, 0 .. 1."""
        return min(1.0, max(0.0, 1.0 - self.used_mah / cfg.capacity_mah))

    def open_circuit_v(self, cfg: BatteryConfig) -> float:
        empty_v = cfg.full_voltage_v * EMPTY_CELL_V / FULL_CELL_V
        return empty_v + (cfg.full_voltage_v - empty_v) * self.remaining(cfg)

    def update(self, now_us: int, thrust_n: float, flying: bool, cfg: BatteryConfig) -> None:
        """Drain the pack from the last update to ``now_us`` at the current of this thrust."""
        v_oc = self.open_circuit_v(cfg)
        power_w = rotor_power_w(thrust_n) if flying and math.isfinite(thrust_n) else 0.0
        current = AVIONICS_CURRENT_A + power_w / v_oc
        if self._last_us is not None and now_us > self._last_us and self.remaining(cfg) > 0.0:
            dt_s = (now_us - self._last_us) * S_PER_US
            self.used_mah += current * dt_s * MAH_PER_AS
            self.used_j += current * v_oc * dt_s
        self._last_us = now_us if self._last_us is None else max(self._last_us, now_us)
        self.current_a = current
        self.voltage_v = max(0.0, self.open_circuit_v(cfg) - current * INTERNAL_RESISTANCE_OHM)
