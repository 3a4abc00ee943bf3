"""Telemetry messages built from ``flightcore.records.Telemetry``, and the per-link stream schedules.

Every time field carries simulation time. A measurement's time field is its SAMPLE time (``Telemetry.*_t_s``
mapped to boot time), which lags the frame by the sensor latency: ATTITUDE uses the attitude sample time,
LOCAL_POSITION_NED and GLOBAL_POSITION_INT the position sample time, HIGHRES_IMU the accelerometer sample
time, ATTITUDE_TARGET the thrust sample time. SYSTEM_TIME and the other state messages carry the current time.

Frames and units: NED / body FRD, m, m/s, rad, rad/s; HIGHRES_IMU x/y/zacc is the specific force (m/s^2,
body FRD, about (0, 0, -g) at rest) and x/y/zgyro the gyro (rad/s, FRD). ATTITUDE_TARGET.thrust is the
commanded collective thrust normalised by the maximum thrust: thrust_n / MOT_THST_MAX_N, clipped to [0, 1];
its attitude is the autopilot's (filtered) attitude command. Global positions are flat-earth about home.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from flightcore.frames import body_flu_to_frd, euler_world_to_ned, ne_to_latlon, world_to_ned
from flightcore.records import Target, Telemetry
from flightcore.wire import mavlink
from flightcore.wire.framing import PayloadPacker
from sitl.mav.copter import Copter
from sitl.mav.modes import GUIDED_FLAG_MODES
from sitl.mav.power import Battery
from sitl.mav.status import StatusBuilder
from sitl.mav.streamrates import DATA_STREAMS

SIM_EPOCH_UNIX_US = 1_704_067_200_000_000
"""SYSTEM_TIME.time_unix_usec and tlog stamps are this (2024-01-01T00:00:00Z) plus the simulation time."""
HEARTBEAT_US = 1_000_000
"""HEARTBEAT goes to every link at 1 Hz, whatever the stream rates."""
UINT32 = 0xFFFFFFFF
DEG_E7 = 1e7
GPS_SATELLITES = 12
GPS_EPH_CM = 30
HIGHRES_FIELDS_ACCEL_GYRO = 0x3F
"""HIGHRES_IMU.fields_updated: x/y/z acc and x/y/z gyro."""
ATT_TARGET_RATES_IGNORED = (
    mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
)
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
)
"""What this SITL really implements (no SET_ATTITUDE_TARGET, no terrain, no FTP)."""
FLIGHT_SW_VERSION = (4 << 24) | (5 << 16) | (0 << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
"""Reported as ArduCopter 4.5.0: the behaviour modelled is that of ArduCopter 4.5's GUIDED mode."""

ID_HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
ID_SYS_STATUS = mavlink.MAVLINK_MSG_ID_SYS_STATUS
ID_SYSTEM_TIME = mavlink.MAVLINK_MSG_ID_SYSTEM_TIME
ID_GPS_RAW_INT = mavlink.MAVLINK_MSG_ID_GPS_RAW_INT
ID_ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
ID_LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
ID_GLOBAL_POSITION_INT = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
ID_VFR_HUD = mavlink.MAVLINK_MSG_ID_VFR_HUD
ID_ATTITUDE_TARGET = mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET
ID_POSITION_TARGET_LOCAL_NED = mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED
ID_HIGHRES_IMU = mavlink.MAVLINK_MSG_ID_HIGHRES_IMU
ID_TIMESYNC = mavlink.MAVLINK_MSG_ID_TIMESYNC
ID_HOME_POSITION = mavlink.MAVLINK_MSG_ID_HOME_POSITION
ID_EXTENDED_SYS_STATE = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
ID_AUTOPILOT_VERSION = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
ID_BATTERY_STATUS = mavlink.MAVLINK_MSG_ID_BATTERY_STATUS
ID_MISSION_CURRENT = mavlink.MAVLINK_MSG_ID_MISSION_CURRENT
ID_EKF_STATUS_REPORT = mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT
ID_GPS_GLOBAL_ORIGIN = mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN
EKF_HEALTHY = (
    mavlink.EKF_ATTITUDE
    | mavlink.EKF_VELOCITY_HORIZ
    | mavlink.EKF_VELOCITY_VERT
    | mavlink.EKF_POS_HORIZ_REL
    | mavlink.EKF_POS_HORIZ_ABS
    | mavlink.EKF_POS_VERT_ABS
    | mavlink.EKF_PRED_POS_HORIZ_REL
    | mavlink.EKF_PRED_POS_HORIZ_ABS
)
"""EKF_STATUS_REPORT.flags of ArduPilot's EKF3 with a good GPS: no EKF is simulated (the autopilot reads the state
directly), so the estimate is always healthy and its variances (innovation test ratios) are 0."""

STREAMABLE = frozenset({*DATA_STREAMS[mavlink.MAV_DATA_STREAM_ALL], ID_TIMESYNC, ID_HOME_POSITION})
"""Messages that MAV_CMD_SET_MESSAGE_INTERVAL accepts (HEARTBEAT is always 1 Hz); the REQUEST_DATA_STREAM groups
and the SRn_ default rates are ``sitl.mav.streamrates``'s."""
REQUESTABLE = frozenset({*STREAMABLE, ID_HEARTBEAT, ID_AUTOPILOT_VERSION, ID_GPS_GLOBAL_ORIGIN})
"""Messages that MAV_CMD_REQUEST_MESSAGE sends once."""


_ATTITUDE = PayloadPacker(mavlink.MAVLink_attitude_message)
_LOCAL_POSITION_NED = PayloadPacker(mavlink.MAVLink_local_position_ned_message)
_GLOBAL_POSITION_INT = PayloadPacker(mavlink.MAVLink_global_position_int_message)
_HIGHRES_IMU = PayloadPacker(mavlink.MAVLink_highres_imu_message)
_ATTITUDE_TARGET = PayloadPacker(mavlink.MAVLink_attitude_target_message)
_SYSTEM_TIME = PayloadPacker(mavlink.MAVLink_system_time_message)


def _q_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of ZYX Euler angles."""
    cr, sr = math.cos(roll * 0.5), math.sin(roll * 0.5)
    cp, sp = math.cos(pitch * 0.5), math.sin(pitch * 0.5)
    cy, sy = math.cos(yaw * 0.5), math.sin(yaw * 0.5)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def _i16(v: float) -> int:
    return max(-32768, min(32767, round(v)))


@dataclass(slots=True)
class Snapshot:
    """What the messages of one tick are built from."""

    now_us: int
    tel: Telemetry
    offset_us: int

    def ms(self, t_s: float) -> int:
        """A vehicle-time sample time as MAVLink time_boot_ms."""
        return ((round(t_s * 1e6) + self.offset_us) // 1000) & UINT32

    def us(self, t_s: float) -> int:
        return round(t_s * 1e6) + self.offset_us


class MessageBuilder:
    """Builds the vehicle's messages for a ``Copter`` (pure translation, no state but the copter's)."""

    def __init__(self, copter: Copter) -> None:
        self.copter = copter
        self.battery = Battery()
        self.status = StatusBuilder(copter, self.battery)
        self._build = {
            ID_HEARTBEAT: self.heartbeat,
            ID_SYS_STATUS: self.sys_status,
            ID_BATTERY_STATUS: self.battery_status,
            ID_SYSTEM_TIME: self.system_time,
            ID_GPS_RAW_INT: self.gps_raw_int,
            ID_ATTITUDE: self.attitude,
            ID_LOCAL_POSITION_NED: self.local_position_ned,
            ID_GLOBAL_POSITION_INT: self.global_position_int,
            ID_VFR_HUD: self.vfr_hud,
            ID_ATTITUDE_TARGET: self.attitude_target,
            ID_POSITION_TARGET_LOCAL_NED: self.position_target_local_ned,
            ID_HIGHRES_IMU: self.highres_imu,
            ID_TIMESYNC: self.timesync_request,
            ID_HOME_POSITION: self.home_position,
            ID_EXTENDED_SYS_STATE: self.extended_sys_state,
            ID_AUTOPILOT_VERSION: self.autopilot_version,
            ID_MISSION_CURRENT: self.mission_current,
            ID_EKF_STATUS_REPORT: self.ekf_status_report,
            ID_GPS_GLOBAL_ORIGIN: self.gps_global_origin,
        }

    def snapshot(self, now_us: int) -> Snapshot:
        c = self.copter
        tel = c.telemetry(now_us)
        self.battery.update(now_us, tel.thrust_n, c.flying, c.params.battery)
        return Snapshot(now_us, tel, c.offset_us)

    def build(self, msg_id: int, snap: Snapshot) -> Any:
        return self._build[msg_id](snap)

    # --- geometry helpers
    def _global(self, pos_world: tuple[float, float, float]) -> tuple[int, int, int, int]:
        """lat, lon (degE7), alt AMSL and above home (mm) of a world position."""
        cfg = self.copter.params.config
        n, e, d = world_to_ned(*pos_world)
        lat, lon = ne_to_latlon(n, e, cfg.home_lat_deg, cfg.home_lon_deg)
        return round(lat * DEG_E7), round(lon * DEG_E7), round((cfg.home_alt_m - d) * 1000), round(-d * 1000)

    # --- messages
    def heartbeat(self, snap: Snapshot) -> Any:
        c = self.copter
        base = (
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        )
        if c.mode in GUIDED_FLAG_MODES:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if c.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink.MAV_STATE_ACTIVE if c.armed else mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base, c.mode, status, 3
        )

    def sys_status(self, snap: Snapshot) -> Any:
        return self.status.sys_status()

    def battery_status(self, snap: Snapshot) -> Any:
        return self.status.battery_status()

    def system_time(self, snap: Snapshot) -> Any:
        return _SYSTEM_TIME(SIM_EPOCH_UNIX_US + snap.now_us, (snap.now_us // 1000) & UINT32)

    def timesync_request(self, snap: Snapshot) -> Any:
        return mavlink.MAVLink_timesync_message(0, snap.now_us * 1000)

    def attitude(self, snap: Snapshot) -> Any:
        t = snap.tel
        roll, pitch, yaw = euler_world_to_ned(*t.att_rad)
        p, q, r = body_flu_to_frd(*t.rates_rad_s)
        return _ATTITUDE(snap.ms(t.att_t_s), roll, pitch, yaw, p, q, r)

    def local_position_ned(self, snap: Snapshot) -> Any:
        t = snap.tel
        x, y, z = world_to_ned(*t.pos_m)
        vx, vy, vz = world_to_ned(*t.vel_m_s)
        return _LOCAL_POSITION_NED(snap.ms(t.pos_t_s), x, y, z, vx, vy, vz)

    def global_position_int(self, snap: Snapshot) -> Any:
        t = snap.tel
        lat, lon, alt, rel = self._global(t.pos_m)
        vx, vy, vz = world_to_ned(*t.vel_m_s)
        yaw = euler_world_to_ned(*t.att_rad)[2]
        hdg = round(math.degrees(yaw) * 100) % 36000
        return _GLOBAL_POSITION_INT(
            snap.ms(t.pos_t_s), lat, lon, alt, rel, _i16(vx * 100), _i16(vy * 100), _i16(vz * 100), hdg
        )

    def gps_raw_int(self, snap: Snapshot) -> Any:
        t = snap.tel
        lat, lon, alt, _ = self._global(t.pos_m)
        vn, ve, _ = world_to_ned(*t.vel_m_s)
        cog = round(math.degrees(math.atan2(ve, vn)) * 100) % 36000
        return mavlink.MAVLink_gps_raw_int_message(
            snap.us(t.pos_t_s),
            mavlink.GPS_FIX_TYPE_3D_FIX,
            lat,
            lon,
            alt,
            GPS_EPH_CM,
            GPS_EPH_CM,
            round(math.hypot(vn, ve) * 100),
            cog,
            GPS_SATELLITES,
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def vfr_hud(self, snap: Snapshot) -> Any:
        t = snap.tel
        vn, ve, vd = world_to_ned(*t.vel_m_s)
        yaw = euler_world_to_ned(*t.att_rad)[2]
        gs = math.hypot(vn, ve)
        throttle = round(100 * self._thrust_norm(t.thrust_n))
        alt = self.copter.params.config.home_alt_m + t.pos_m[2]
        return mavlink.MAVLink_vfr_hud_message(gs, gs, round(math.degrees(yaw)) % 360, throttle, alt, -vd)

    def _thrust_norm(self, thrust_n: float) -> float:
        tmax = self.copter.params.scenario.plant.actuator.thrust_max_n
        return min(1.0, max(0.0, thrust_n / tmax))

    def attitude_target(self, snap: Snapshot) -> Any:
        t = snap.tel
        q = _q_from_euler(*euler_world_to_ned(*self.copter.vehicle.state().att_cmd_rad))
        return _ATTITUDE_TARGET(
            snap.ms(t.thrust_t_s), ATT_TARGET_RATES_IGNORED, q, 0.0, 0.0, 0.0, self._thrust_norm(t.thrust_n)
        )

    def position_target_local_ned(self, snap: Snapshot) -> Any:
        st = self.copter.vehicle.state()
        # the command as sent while one is held (what ArduCopter reports), else the SITL's own target
        cmd = self.copter.limiter.commanded(st.t_s)
        if cmd is None:
            cmd = Target(st.target_pos_m, st.target_vel_m_s, st.target_acc_m_s2, st.target.yaw_rad,
                         st.target.yaw_rate_rad_s)  # fmt: skip
        x, y, z = world_to_ned(*cmd.pos_m)
        vx, vy, vz = world_to_ned(*cmd.vel_m_s)
        ax, ay, az = world_to_ned(*cmd.acc_m_s2)
        yaw = euler_world_to_ned(0.0, 0.0, cmd.yaw_rad)[2]
        yaw_rate = world_to_ned(0.0, 0.0, cmd.yaw_rate_rad_s)[2]
        return mavlink.MAVLink_position_target_local_ned_message(
            (snap.now_us // 1000) & UINT32,
            mavlink.MAV_FRAME_LOCAL_NED,
            0,
            x,
            y,
            z,
            vx,
            vy,
            vz,
            ax,
            ay,
            az,
            yaw,
            yaw_rate,
        )

    def highres_imu(self, snap: Snapshot) -> Any:
        t = snap.tel
        ax, ay, az = body_flu_to_frd(*t.accel_m_s2)
        gx, gy, gz = body_flu_to_frd(*t.gyro_rad_s)
        return _HIGHRES_IMU(
            snap.us(t.accel_t_s),
            ax,
            ay,
            az,
            gx,
            gy,
            gz,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            HIGHRES_FIELDS_ACCEL_GYRO,
            0,
        )

    def home_position(self, snap: Snapshot) -> Any:
        lat, lon, alt, _ = self._global((0.0, 0.0, 0.0))
        return mavlink.MAVLink_home_position_message(
            lat, lon, alt, 0.0, 0.0, 0.0, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, snap.now_us
        )

    def extended_sys_state(self, snap: Snapshot) -> Any:
        return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, self.copter.landed_state)

    def ekf_status_report(self, snap: Snapshot) -> Any:
        return mavlink.MAVLink_ekf_status_report_message(EKF_HEALTHY, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def gps_global_origin(self, snap: Snapshot) -> Any:
        """The EKF origin: home (the local frame's origin, where every arming puts the vehicle)."""
        lat, lon, alt, _ = self._global((0.0, 0.0, 0.0))
        return mavlink.MAVLink_gps_global_origin_message(lat, lon, alt, SIM_EPOCH_UNIX_US + snap.now_us)

    def mission_current(self, snap: Snapshot) -> Any:
        return self.copter.nav.mission_current()

    def autopilot_version(self, snap: Snapshot) -> Any:
        return mavlink.MAVLink_autopilot_version_message(
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0, [0] * 18
        )
