"""SYS_STATUS and BATTERY_STATUS: the vehicle's sensors, controllers, pre-arm state and battery (``power``).

SYS_STATUS bits, as ArduCopter sets them for what this SITL has (no compass, no barometer, no RC):

- present, enabled and healthy: 3D gyro, 3D accelerometer, GPS (the position sensor), AHRS (the attitude
  estimate), motor outputs, battery (unhealthy once the charge state is CRITICAL), and the angular-rate and
  attitude controllers;
- the position controllers (yaw position, altitude, horizontal position) present and healthy, enabled in the
  modes that use them (AUTO, GUIDED, LOITER, RTL, LAND, BRAKE; not STABILIZE);
- MAV_SYS_STATUS_PREARM_CHECK present and enabled, healthy when the pre-arm checks pass (``Copter.prearm_problems``,
  or ARMING_CHECK = 0): what MAVSDK reports as ``is_armable`` and QGroundControl as "Ready To Fly". As in
  ArduCopter the mode is not a pre-arm check (arming in LAND is refused with ``Arm: Mode not armable``).
"""

from __future__ import annotations

from typing import Any

from flightcore.wire import mavlink
from sitl.mav.copter import Copter
from sitl.mav.modes import POSITION_MODES
from sitl.mav.power import LOW_REMAINING, Battery

SENSORS_ALWAYS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)
POSITION_CONTROL = (
    mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
)
BATTERY = mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
PRESENT = SENSORS_ALWAYS | POSITION_CONTROL | BATTERY | PREARM
UINT16_UNKNOWN = 0xFFFF
INT16_UNKNOWN = 0x7FFF
BATTERY_CELLS_MAX = 10
"""BATTERY_STATUS.voltages: one per cell (mV), UINT16_MAX for cells that do not exist."""
MV_PER_V = 1000.0
CA_PER_A = 100.0
HJ_PER_J = 0.01
PERCENT = 100.0
BATTERY_HEALTHY = frozenset({mavlink.MAV_BATTERY_CHARGE_STATE_OK, mavlink.MAV_BATTERY_CHARGE_STATE_LOW})


def charge_state(remaining: float) -> int:
    if remaining <= 0.0:
        return mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY
    if remaining < LOW_REMAINING / 2:
        return mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL
    if remaining < LOW_REMAINING:
        return mavlink.MAV_BATTERY_CHARGE_STATE_LOW
    return mavlink.MAV_BATTERY_CHARGE_STATE_OK


class StatusBuilder:
    """SYS_STATUS and BATTERY_STATUS of a ``Copter`` and its ``Battery``."""

    def __init__(self, copter: Copter, battery: Battery) -> None:
        self.copter = copter
        self.battery = battery

    def sensor_bits(self) -> tuple[int, int, int]:
        """(present, enabled, health)."""
        c = self.copter
        enabled = SENSORS_ALWAYS | BATTERY | PREARM
        if c.mode in POSITION_MODES:
            enabled |= POSITION_CONTROL
        health = SENSORS_ALWAYS | POSITION_CONTROL
        if charge_state(self.battery.remaining(c.params.battery)) in BATTERY_HEALTHY:
            health |= BATTERY
        if not c.params.config.arming_check or not c.prearm_problems():
            health |= PREARM
        return PRESENT, enabled, health

    def sys_status(self) -> Any:
        b, cfg = self.battery, self.copter.params.battery
        present, enabled, health = self.sensor_bits()
        return mavlink.MAVLink_sys_status_message(
            present,
            enabled,
            health,
            0,
            min(UINT16_UNKNOWN - 1, round(b.voltage_v * MV_PER_V)),
            round(b.current_a * CA_PER_A),
            round(b.remaining(cfg) * PERCENT),
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def battery_status(self) -> Any:
        b, cfg = self.battery, self.copter.params.battery
        cells = min(BATTERY_CELLS_MAX, b.cells(cfg))
        cell_mv = min(UINT16_UNKNOWN - 1, round(b.voltage_v / cells * MV_PER_V))
        voltages = [cell_mv] * cells + [UINT16_UNKNOWN] * (BATTERY_CELLS_MAX - cells)
        remaining = b.remaining(cfg)
        return mavlink.MAVLink_battery_status_message(
            0,
            mavlink.MAV_BATTERY_FUNCTION_ALL,
            mavlink.MAV_BATTERY_TYPE_LIPO,
            INT16_UNKNOWN,
            voltages,
            round(b.current_a * CA_PER_A),
            round(b.used_mah),
            round(b.used_j * HJ_PER_J),
            round(remaining * PERCENT),
            0,
            charge_state(remaining),
        )
