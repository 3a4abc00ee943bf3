"""The SITL as a real process on loopback UDP, driven by pymavlink clients (no mocks)."""

from __future__ import annotations

import math
import signal
import socket
import struct
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
from conftest import ROOT, free_udp_port

from flightcore.wire import mavlink
from labtools.client import (
    MASK_ACC,
    MASK_POS,
    MASK_POS_VEL,
    MASK_POS_VEL_ACC,
    MASK_VEL,
    MavClient,
    fly_lockstep,
)

M = mavlink
ACCEPTED = M.MAV_RESULT_ACCEPTED
TRUTH_FIELDS = 21
ZERO = (0.0, 0.0, 0.0)


def _out(port: int) -> list[str]:
    return ["--out", f"udpout:127.0.0.1:{port}"]


def test_heartbeat_identity_version_and_home(start_sitl) -> None:
    port = free_udp_port()
    start_sitl("--speedup", "10", *_out(port))
    with MavClient(port) as c:
        hb = c.wait_heartbeat(10)
        assert hb is not None, "no HEARTBEAT"
        assert hb.get_msgbuf()[0] == M.PROTOCOL_MARKER_V2
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
        assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.custom_mode == M.COPTER_MODE_STABILIZE and hb.system_status == M.MAV_STATE_STANDBY
        # 1 Hz of simulation time: 10 per wall second at --speedup 10
        t0 = time.monotonic()
        n = sum(1 for _ in range(20) if c.wait_heartbeat(2) is not None)
        assert n == 20 and 1.4 < time.monotonic() - t0 < 3.5
        assert c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == ACCEPTED
        av = c.recv_match("AUTOPILOT_VERSION")
        for cap in (
            M.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
            M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
            M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
            M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT,
            M.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
        ):
            assert av.capabilities & cap
        assert not av.capabilities & M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
        assert c.command(M.MAV_CMD_GET_HOME_POSITION) == ACCEPTED
        home = c.recv_match("HOME_POSITION")
        assert (home.latitude, home.longitude) == (-220000000, -479000000)
        for mode in (M.COPTER_MODE_GUIDED, M.COPTER_MODE_BRAKE, M.COPTER_MODE_LAND, M.COPTER_MODE_STABILIZE):
            assert c.set_mode(mode) == ACCEPTED
            assert c.recv_match("HEARTBEAT", lambda m, mode=mode: m.custom_mode == mode, 2) is not None


def _rate(c: MavClient, seconds: float) -> dict[str, float]:
    """Messages per second of each type arriving over the next ``seconds`` (what was queued is dropped)."""
    while c.poll(0.0):
        pass
    counts: dict[str, int] = {}
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        for m in c.poll(0.05):
            counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    return {k: v / seconds for k, v in counts.items()}


def test_stream_rates_real_time(start_sitl) -> None:
    port, listen = free_udp_port(), free_udp_port()
    start_sitl("--speedup", "1", *_out(port), "--listen", f"udpin:127.0.0.1:{listen}")
    wanted = {
        "ATTITUDE": 200.0,
        "LOCAL_POSITION_NED": 100.0,
        "HIGHRES_IMU": 50.0,
        "ATTITUDE_TARGET": 25.0,
        "GLOBAL_POSITION_INT": 10.0,
        "SYSTEM_TIME": 4.0,
    }
    with MavClient(port) as c, MavClient(0, peer=("127.0.0.1", listen)) as gcs:
        assert c.wait_heartbeat(10) is not None
        for name, hz in wanted.items():
            assert c.set_message_interval(getattr(M, f"MAVLINK_MSG_ID_{name}"), hz) == ACCEPTED
        # a second link (a --listen peer) asks for MAVProxy's REQUEST_DATA_STREAM: its rates are its own
        gcs.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        gcs.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_EXTRA1, 20, 1))
        assert gcs.wait_heartbeat(3) is not None
        gcs.send(M.MAVLink_timesync_message(0, 123456))
        ts = gcs.recv_match("TIMESYNC", lambda m: m.ts1 == 123456, 3)
        assert ts is not None and ts.tc1 > 0
        c.poll(0.5)
        rates = _rate(c, 3.0)
        gcs.poll(0.0)
        gcs_rates = _rate(gcs, 1.0)
        for name, hz in wanted.items():
            assert rates.get(name, 0.0) == pytest.approx(hz, rel=0.10), (name, rates)
        assert gcs_rates.get("ATTITUDE", 0.0) == pytest.approx(20.0, rel=0.10), gcs_rates
        # what it did not ask for comes at its link's SRn_ defaults (SR1_RAW_SENS 2 Hz, SR1_POSITION 4 Hz)
        assert gcs_rates.get("HIGHRES_IMU", 0.0) <= 3 and gcs_rates.get("LOCAL_POSITION_NED", 0.0) <= 5, gcs_rates
        assert "SYSTEM_TIME" not in gcs_rates  # the lockstep marker is never a default
        # interval 0: back to the default (SR0_EXTRA1, 4 Hz)
        assert c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 0) == ACCEPTED
        assert c.set_message_interval(M.MAVLINK_MSG_ID_HIGHRES_IMU, -1) == ACCEPTED
        c.poll(0.2)
        after = _rate(c, 1.0)
        assert 2 <= after.get("ATTITUDE", 0) <= 6 and "HIGHRES_IMU" not in after and after["LOCAL_POSITION_NED"] > 50
        assert c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE) == ACCEPTED
        assert c.recv_match("EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_ON_GROUND


def _await(c: MavClient, frames, cond, what: str, max_frames: int, answer: bool = True):
    """Answer lockstep frames until ``cond(frame_ms)`` is true; returns that frame's time_boot_ms."""
    for _ in range(max_frames):
        frame_ms, _msgs = next(frames)
        if cond(frame_ms):
            return frame_ms
        if answer:
            c.answer(frame_ms)
    raise AssertionError(f"timed out waiting for {what}")


def _lpn(c: MavClient):
    return c.latest["LOCAL_POSITION_NED"]


def test_guided_flight_takeoff_pos_vel_acc_land(start_sitl) -> None:
    """Arm, take off to 10 m, position, velocity (with GUID_TIMEOUT), acceleration targets, land, disarm."""
    port = free_udp_port()
    start_sitl("--lockstep", *_out(port))
    with MavClient(port) as c:
        assert c.wait_heartbeat(10) is not None
        for mid in (
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
            M.MAVLINK_MSG_ID_ATTITUDE,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        ):
            assert c.set_message_interval(mid, 100) == ACCEPTED
        frames = c.frames(5.0)
        f0, _ = next(frames)
        assert c.param_set("LAND_SPEED", 150).param_value == 150
        assert c.set_mode(M.COPTER_MODE_GUIDED) == ACCEPTED
        assert c.arm() == ACCEPTED
        assert c.takeoff(10.0) == ACCEPTED
        c.answer(f0)
        in_air = _await(
            c,
            frames,
            lambda _ms: c.latest["EXTENDED_SYS_STATE"].landed_state == M.MAV_LANDED_STATE_IN_AIR,
            "takeoff",
            2000,
        )
        assert _lpn(c).z == pytest.approx(-10.0, abs=0.3)
        assert (in_air - f0) / 1000 == pytest.approx(1.875 * 10 / 2.5, abs=0.5)  # min-jerk at WPNAV_SPEED_UP
        # position target 5 m north (sent once: GUIDED holds it)
        c.position_target(in_air, MASK_POS, (5.0, 0.0, -10.0))
        t = _await(c, frames, lambda ms: ms - in_air >= 8000, "position", 2000)
        assert c.param_set("SIM_PLD_K", 20.0).param_value == 20.0  # the running plant changes in flight
        p = _lpn(c)
        assert (p.x, p.y, p.z) == pytest.approx((5.0, 0.0, -10.0), abs=0.2)
        # velocity target 1 m/s east, sent once: flown for GUID_TIMEOUT (3 s), then the vehicle stops
        # (the paper's autopilot overshoots the velocity step, then tracks it: 3 m in the 3 s)
        c.position_target(t, MASK_VEL, vel=(0.0, 1.0, 0.0))
        t_vel = t
        t = _await(c, frames, lambda ms: ms - t_vel >= 3000, "velocity", 1000)
        assert _lpn(c).y == pytest.approx(3.0, abs=0.3)
        t = _await(c, frames, lambda ms: ms - t_vel >= 9000, "GUID_TIMEOUT", 1000)
        p = _lpn(c)
        assert abs(p.vy) < 0.05 and 2.8 < p.y < 4.5, p
        # acceleration-only target 0.5 m/s^2 south, every frame for 2 s: v = -1 m/s
        y0 = p.y
        t_acc = t
        while t - t_acc < 2000:
            c.position_target(t, MASK_ACC, acc=(-0.5, 0.0, 0.0))
            t, _ = next(frames)
        assert _lpn(c).vx == pytest.approx(-1.0, abs=0.15)
        # position + velocity + acceleration feed-forward: a 0.25 Hz sinusoid in z, tracked closely
        t_ff = t
        worst = 0.0
        while t - t_ff < 6000:
            s = (t - t_ff) / 1000
            w = 2 * math.pi * 0.25
            pos = (3.0, y0, -10.0 - math.sin(w * s))
            vel = (0.0, 0.0, -w * math.cos(w * s))
            acc = (0.0, 0.0, w * w * math.sin(w * s))
            c.position_target(t, MASK_POS_VEL_ACC, pos, vel, acc)
            t, _ = next(frames)
            if s > 4.0:
                worst = max(worst, abs(_lpn(c).z - pos[2]))
        assert worst < 0.15
        assert c.arm(False) == M.MAV_RESULT_FAILED  # no disarm in flight
        assert c.command(M.MAV_CMD_NAV_LAND) == ACCEPTED
        c.answer(t)

        def disarmed(_ms: int) -> bool:
            hb = c.latest.get("HEARTBEAT")
            return hb is not None and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED

        _await(c, frames, disarmed, "landing and disarm", 5000)
        p = _lpn(c)
        assert abs(p.z) < 0.06 and c.latest["HEARTBEAT"].custom_mode == M.COPTER_MODE_LAND


def test_rejected_commands_params_missions_and_garbage(start_sitl) -> None:
    port = free_udp_port()
    start_sitl("--speedup", "10", *_out(port))
    with MavClient(port) as c:
        assert c.wait_heartbeat(10) is not None
        assert c.takeoff(10) == M.MAV_RESULT_FAILED  # disarmed (ArduCopter: do_user_takeoff fails)
        assert c.command(M.MAV_CMD_USER_1) == M.MAV_RESULT_UNSUPPORTED
        assert c.set_message_interval(M.MAVLINK_MSG_ID_VIBRATION, 10) == M.MAV_RESULT_FAILED
        assert c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_VIBRATION) == M.MAV_RESULT_FAILED
        assert c.set_mode(42) == M.MAV_RESULT_FAILED
        c.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, M.COPTER_MODE_BRAKE))
        ack = c.recv_match("COMMAND_ACK", lambda m: m.command == M.MAVLINK_MSG_ID_SET_MODE)
        assert ack.result == ACCEPTED  # ArduPilot acks SET_MODE with the message id as command
        c.send(
            M.MAVLink_command_int_message(
                1, 1, M.MAV_FRAME_LOCAL_NED, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 0, 10.0
            )
        )
        assert c.recv_match("COMMAND_ACK", lambda m: m.command == M.MAV_CMD_NAV_TAKEOFF).result == M.MAV_RESULT_DENIED
        assert c.set_mode(M.COPTER_MODE_LAND) == ACCEPTED
        assert c.arm() == M.MAV_RESULT_FAILED
        assert "not armable" in c.latest["STATUSTEXT"].text
        assert c.set_mode(M.COPTER_MODE_STABILIZE) == ACCEPTED
        assert c.arm() == ACCEPTED
        assert c.takeoff(10) == M.MAV_RESULT_FAILED  # STABILIZE has no takeoff command
        assert c.arm(False) == ACCEPTED
        # parameters
        c.send(M.MAVLink_param_request_list_message(1, 1))
        names = set()
        first = c.recv_match("PARAM_VALUE")
        names.add(first.param_id)
        while len(names) < first.param_count:
            m = c.recv_match("PARAM_VALUE", timeout_s=2)
            assert m is not None
            names.add(m.param_id)
        assert {"SIM_PLD_MASS", "SIM_PLD_K", "SIM_GUST_ON", "GUID_TIMEOUT", "MOT_THST_MAX_N"} <= names
        assert all(len(n) <= 16 for n in names)
        assert c.param_set("SIM_PLD_MASS", 0.5).param_value == pytest.approx(0.5)
        bad = c.param_set("SIM_PLD_MASS", 99.0)
        assert bad.param_value == pytest.approx(0.5) and "out of range" in c.latest["STATUSTEXT"].text
        c.send(M.MAVLink_param_request_read_message(1, 1, b"SIM_PLD_MASS", -1))
        assert c.recv_match("PARAM_VALUE", lambda m: m.param_id == "SIM_PLD_MASS").param_value == pytest.approx(0.5)
        # pre-arm check on parameters
        assert c.param_set("MOT_THST_MAX_N", 20.0).param_value == 20.0
        assert c.arm() == M.MAV_RESULT_FAILED and "PreArm" in c.latest["STATUSTEXT"].text
        assert c.param_set("MOT_THST_MAX_N", 60.0).param_value == 60.0
        # missions: an empty list, then an upload of two items and its download
        c.send(M.MAVLink_mission_request_list_message(1, 1, 0))
        assert c.recv_match("MISSION_COUNT").count == 0
        c.send(M.MAVLink_mission_count_message(1, 1, 2, 0))
        for seq in range(2):
            req = c.recv_match("MISSION_REQUEST_INT")
            assert req.seq == seq
            c.send(
                M.MAVLink_mission_item_int_message(
                    1,
                    1,
                    seq,
                    M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    M.MAV_CMD_NAV_WAYPOINT,
                    0,
                    1,
                    0,
                    0,
                    0,
                    0,
                    -220000000 + seq,
                    -479000000,
                    10.0,
                    0,
                )
            )
        assert c.recv_match("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
        c.send(M.MAVLink_mission_request_int_message(1, 1, 1, 0))
        assert c.recv_match("MISSION_ITEM_INT").x == -219999999
        # garbage and a bad guided target never stop the vehicle
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for junk in (b"\xfd\x09garbage", b"\xfe" * 300, bytes(range(256)), b""):
            sock.sendto(junk, c.peer)
        sock.close()
        nan = math.nan
        for cmd in (M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_DO_SET_MODE):
            c.send(M.MAVLink_command_long_message(1, 1, cmd, 0, nan, nan, nan, nan, nan, nan, nan))
        c.send(M.MAVLink_command_long_message(7, 1, M.MAV_CMD_USER_1, 0, 0, 0, 0, 0, 0, 0, 0))  # other system
        assert c.set_mode(M.COPTER_MODE_GUIDED) == ACCEPTED
        c.position_target(0, MASK_VEL, vel=(math.nan, 0.0, 0.0))
        assert c.recv_match("STATUSTEXT", lambda m: "bad SET_POSITION_TARGET" in m.text, 3) is not None
        assert c.wait_heartbeat(3) is not None
        assert c.recv_match("COMMAND_ACK", timeout_s=0.5) is None


def test_realistic_sensor_timestamps_are_sample_times(start_sitl) -> None:
    """Time fields carry sample times: 50 Hz samples visible 10 ms late are 20 ms old at a frame."""
    port = free_udp_port()
    start_sitl("--lockstep", "--sensors", "realistic", *_out(port))
    with MavClient(port) as c:
        assert c.wait_heartbeat(10) is not None
        for mid in (
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
            M.MAVLINK_MSG_ID_HIGHRES_IMU,
            M.MAVLINK_MSG_ID_ATTITUDE,
            M.MAVLINK_MSG_ID_ATTITUDE_TARGET,
        ):
            assert c.set_message_interval(mid, 50) == ACCEPTED
        frames = c.frames(5.0)
        f0, _ = next(frames)
        assert (c.set_mode(M.COPTER_MODE_GUIDED), c.arm(), c.takeoff(5)) == (ACCEPTED,) * 3
        c.answer(f0)
        checked = 0
        for _ in range(100):
            ms, msgs = next(frames)
            if ms - f0 >= 200:
                by = {m.get_type(): m for m in msgs}
                assert by["LOCAL_POSITION_NED"].time_boot_ms == ms - 20
                assert by["ATTITUDE"].time_boot_ms == ms - 20
                assert by["ATTITUDE_TARGET"].time_boot_ms == ms - 20
                assert by["HIGHRES_IMU"].time_usec == (ms - 20) * 1000
                assert 0.2 < by["ATTITUDE_TARGET"].thrust < 0.8
                checked += 1
            c.answer(ms)
        assert checked > 50


def test_port_in_use_exits_2_with_one_line() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        r = subprocess.run(
            [sys.executable, "-m", "sitl", "--listen", f"udpin:127.0.0.1:{port}"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=30,
        )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "in use" in lines[0] and str(port) in lines[0], r.stderr


def test_sigterm_closes_truth_log_tlog_and_truth_stream(start_sitl, tmp_path: Path) -> None:
    port, truth_port = free_udp_port(), free_udp_port()
    truth, tlog = tmp_path / "truth.csv", tmp_path / "run.tlog"
    p = start_sitl(
        "--speedup",
        "20",
        *_out(port),
        "--truth-log",
        str(truth),
        "--tlog",
        str(tlog),
        "--truth-stream",
        "--truth-out",
        f"udpout:127.0.0.1:{truth_port}",
    )
    with MavClient(port) as c, MavClient(truth_port) as tc:
        assert c.wait_heartbeat(10) is not None
        assert (c.set_mode(M.COPTER_MODE_GUIDED), c.arm(), c.takeoff(10)) == (ACCEPTED,) * 3
        vect = tc.recv_match("DEBUG_VECT", timeout_s=5)
        assert vect is not None and vect.name == "PLDTRU" and vect.x < 0.0  # the payload hangs below
        assert "DEBUG_VECT" not in c.latest and "NAMED_VALUE_FLOAT" not in c.latest
        time.sleep(1.0)
    p.send_signal(signal.SIGTERM)
    assert p.wait(10) == 0
    text = truth.read_text()
    assert text.endswith("\n")
    rows = text.splitlines()
    assert rows[0].split(",")[:5] == ["flight", "t_s", "x", "y", "z"]
    assert len(rows) > 100 and all(len(r.split(",")) == TRUTH_FIELDS for r in rows)
    dump = subprocess.run(
        [
            sys.executable,
            "-m",
            "pymavlink.tools.mavlogdump",
            "--types",
            "HEARTBEAT,COMMAND_LONG,COMMAND_ACK",
            str(tlog),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        env={"MAVLINK20": "1", "PATH": ""},
    )
    if dump.returncode != 0 and "No module named" in dump.stderr:
        mavlogdump = Path(sys.executable).with_name("mavlogdump.py")
        dump = subprocess.run(
            [sys.executable, str(mavlogdump), "--types", "HEARTBEAT,COMMAND_LONG,COMMAND_ACK", str(tlog)],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert dump.returncode == 0, dump.stderr
    assert "HEARTBEAT" in dump.stdout and "COMMAND_LONG" in dump.stdout and "COMMAND_ACK" in dump.stdout


def test_lockstep_runs_are_identical(start_sitl, tmp_path: Path) -> None:
    def follow(t: float):
        w = 0.8
        return (
            (2.0 * math.sin(w * t), 1.0 - math.cos(w * t), -10.0),
            (2 * w * math.cos(w * t), w * math.sin(w * t), 0.0),
            (-2 * w * w * math.sin(w * t), w * w * math.cos(w * t), 0.0),
        )

    logs = []
    for run in range(2):
        port = free_udp_port()
        log = tmp_path / f"truth{run}.csv"
        p = start_sitl("--lockstep", "--sensors", "realistic", "--seed", "3", *_out(port), "--truth-log", str(log))
        with MavClient(port) as c:
            stats = fly_lockstep(c, 50.0, follow, 4.0)
        p.terminate()
        assert p.wait(10) == 0
        assert stats["frames"] > 500
        logs.append(log.read_bytes())
    assert logs[0] == logs[1] and logs[0].count(b"\n") > 500


def _guided_command(c):
    """The target GUIDED holds: the client's latest accepted one (the envelope may still be moving the tracked
    target towards it), else (after a stop) the autopilot's."""
    return c.limiter.cmd if c.limiter.cmd is not None else c.vehicle.autopilot.held.target


def test_guided_frames_and_masks_as_arducopter() -> None:
    """In-process: the SET_POSITION_TARGET_LOCAL_NED frames and type masks become the right world targets."""
    from sitl.mav.copter import Copter
    from sitl.mav.guided import GuidedTarget, TargetResult
    from sitl.mav.params import FlightConfig, ParamState
    from sitl.params import load_scenario

    texts: list[str] = []
    c = Copter(ParamState(load_scenario("case1"), FlightConfig()), 0, lambda _sev, text: texts.append(text))
    assert c.set_mode(M.COPTER_MODE_GUIDED) == ACCEPTED and c.arm() == ACCEPTED and c.request_takeoff(10) == ACCEPTED
    now = 0
    while c.landed_state != M.MAV_LANDED_STATE_IN_AIR:
        c.step(now)
        now += c.tick_us
    s = c.vehicle.plant.state
    here, yaw_world = (s[0], s[1], s[2]), s[5]
    yaw_ned = -yaw_world
    held = lambda: _guided_command(c)  # noqa: E731

    def send(frame: int, mask: int, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0), yaw=0.0) -> int:
        return c.guided_target(GuidedTarget(frame, mask, pos, vel, acc, yaw, 0.0))

    assert send(M.MAV_FRAME_LOCAL_NED, MASK_POS, (1.0, 2.0, -3.0)) == TargetResult.APPLIED
    assert held().pos_m == pytest.approx((1.0, -2.0, 3.0))
    assert send(M.MAV_FRAME_LOCAL_OFFSET_NED, MASK_POS, (1.0, 2.0, -3.0)) == TargetResult.APPLIED
    assert held().pos_m == pytest.approx((here[0] + 1.0, here[1] - 2.0, here[2] + 3.0))
    # body frames: forward/right turned by the heading (NED yaw = -world yaw), offset from here
    fwd = (math.cos(yaw_ned), math.sin(yaw_ned))
    assert send(M.MAV_FRAME_BODY_OFFSET_NED, MASK_POS, (2.0, 0.0, 0.0)) == TargetResult.APPLIED
    assert held().pos_m == pytest.approx((here[0] + 2 * fwd[0], here[1] - 2 * fwd[1], here[2]))
    assert send(M.MAV_FRAME_BODY_NED, MASK_VEL, vel=(1.0, 0.0, 0.0)) == TargetResult.APPLIED
    assert held().vel_m_s == pytest.approx((fwd[0], -fwd[1], 0.0)) and held().pos_m == pytest.approx(here)
    yaw_mask = MASK_POS & ~M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    assert send(M.MAV_FRAME_LOCAL_NED, yaw_mask, here, yaw=0.25) == TargetResult.APPLIED
    assert held().yaw_rad == pytest.approx(-0.25)
    assert send(M.MAV_FRAME_LOCAL_NED, MASK_ACC, acc=(0.0, 0.0, -1.0)) == TargetResult.APPLIED
    assert held().acc_m_s2 == pytest.approx((0.0, 0.0, 1.0))
    assert send(M.MAV_FRAME_LOCAL_NED, MASK_POS_VEL_ACC, (0, 0, -10), (1, 0, 0), (0, 1, 0)) == TargetResult.APPLIED
    assert (held().pos_m, held().vel_m_s, held().acc_m_s2) == ((0, 0, 10), (1, 0, 0), (0, -1, 0))
    # refused as ArduCopter refuses (it then holds position): a force target, an unknown frame, NaN, no fields
    n = c.rejected_targets
    for frame, mask in (
        (M.MAV_FRAME_LOCAL_NED, MASK_ACC | M.POSITION_TARGET_TYPEMASK_FORCE_SET),
        (M.MAV_FRAME_GLOBAL, MASK_POS),
        (M.MAV_FRAME_LOCAL_NED, MASK_POS | MASK_VEL | MASK_ACC),
    ):
        assert send(frame, mask, here) == TargetResult.REJECTED
    assert send(M.MAV_FRAME_LOCAL_NED, MASK_POS, (math.nan, 0.0, 0.0)) == TargetResult.REJECTED
    assert c.rejected_targets == n + 4 and held().vel_m_s == (0.0, 0.0, 0.0)
    assert sum("bad SET_POSITION_TARGET" in t for t in texts) == 1  # throttled
    assert c.set_mode(M.COPTER_MODE_BRAKE) == ACCEPTED
    assert send(M.MAV_FRAME_LOCAL_NED, MASK_POS, here) == TargetResult.IGNORED  # not in GUIDED


def test_fast_packed_messages_equal_pymavlink_ones() -> None:
    """The hot telemetry messages skip pymavlink's pack: the bytes must parse to the same fields."""
    from flightcore.wire.framing import PayloadPacker
    from sitl.mav.links import Link

    cases = [
        (M.MAVLink_attitude_message, (123, 0.1, -0.2, 3.0, 0.0, 0.5, -0.25)),
        (M.MAVLink_local_position_ned_message, (4_000_000_000, 1.0, -2.0, -10.0, 0.0, 0.0, 0.0)),
        (M.MAVLink_global_position_int_message, (5, -220000000, -479000000, 10000, 10000, -5, 7, 0, 35999)),
        (M.MAVLink_highres_imu_message, (2**40 + 3, 0.1, 0.2, -9.81, 0.0, 0.0, 0.01, 0, 0, 0, 0, 0, 0, 0, 63, 0)),
        (M.MAVLink_attitude_target_message, (9, 7, (0.9, 0.1, 0.0, 0.4), 0.0, 0.0, 0.0, 0.37)),
        (M.MAVLink_system_time_message, (1_704_067_200_000_000, 0)),
    ]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    link = Link(sock, ("127.0.0.1", 9), "test", None)
    parser = M.MAVLink(None, 0, 0)
    try:
        for seq, (cls, args) in enumerate(cases):
            link.enc.seq = seq
            link.queue(PayloadPacker(cls)(*args))
            (got,) = parser.parse_buffer(bytes(link.out))
            link.out.clear()
            want = cls(*args)
            assert got.get_type() == want.get_type() and got.get_seq() == seq
            assert (got.get_srcSystem(), got.get_srcComponent()) == (1, 1)
            for name in cls.fieldnames:
                assert getattr(got, name) == pytest.approx(getattr(want, name), rel=1e-6), name
    finally:
        sock.close()


def _copter_taking_off(config=None, alt_m: float = 10.0):
    """An in-process Copter, GUIDED, armed, its take-off to ``alt_m`` accepted; (copter, texts, run(seconds))."""
    from sitl.mav.copter import Copter
    from sitl.mav.params import FlightConfig, ParamState
    from sitl.params import load_scenario

    texts: list[str] = []
    c = Copter(ParamState(load_scenario("case1"), config or FlightConfig()), 0, lambda _sev, text: texts.append(text))
    assert (c.set_mode(M.COPTER_MODE_GUIDED), c.arm(), c.request_takeoff(alt_m)) == (ACCEPTED,) * 3
    now = 0

    def run(seconds: float) -> None:
        nonlocal now
        for _ in range(round(seconds * 1e6 / c.tick_us)):
            c.step(now)
            now += c.tick_us

    return c, texts, run


def test_land_detector_needs_a_second_at_the_ground_not_climbing() -> None:
    """A GUIDED climb that takes over the take-off at ground level keeps flying; a target at the ground lands."""
    from sitl.mav.guided import GuidedTarget

    c, _, run = _copter_taking_off()
    run(0.2)
    climb = GuidedTarget(M.MAV_FRAME_LOCAL_NED, MASK_POS_VEL_ACC, (0.0, 0.0, -0.01), (0.0, 0.0, -0.2), (0, 0, 0), 0, 0)
    c.guided_target(climb)
    run(2.0)
    assert c.flying and c.vehicle.plant.state[2] > 0.3
    c.guided_target(GuidedTarget(M.MAV_FRAME_LOCAL_NED, MASK_POS, (0.0, 0.0, 0.0), (0, 0, 0), (0, 0, 0), 0, 0))
    run(3.0)
    assert not c.flying and c.armed  # landed in GUIDED: disarmed after DISARM_DELAY
    run(10.5)
    assert not c.armed


# ------------------------------------------------------------------ setpoint validation and failsafes
def _copter_in_air(config=None, alt_m: float = 10.0):
    """An in-process Copter hovering at ``alt_m`` after its take-off; (copter, texts, run(seconds))."""
    c, texts, run = _copter_taking_off(config, alt_m)
    while c.landed_state != M.MAV_LANDED_STATE_IN_AIR:
        run(0.1)
    return c, texts, run


def test_setpoint_validation_keeps_the_last_valid_target() -> None:
    """Non-finite, too fast, outside the fence box, too far a jump: refused, counted, the last target stays."""
    from sitl.mav.guided import GuidedTarget, TargetResult, fence_violation
    from sitl.mav.params import FlightConfig

    c, texts, run = _copter_in_air()
    held = lambda: _guided_command(c)  # noqa: E731

    def send(mask: int, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0)) -> int:
        return c.guided_target(GuidedTarget(M.MAV_FRAME_LOCAL_NED, mask, pos, vel, acc, 0.0, 0.0))

    assert send(MASK_POS_VEL_ACC, (1.0, 0.0, -10.0), (0.5, 0.0, 0.0)) == TargetResult.APPLIED
    good = held()
    refused = (
        (MASK_POS_VEL_ACC, (1.0, 0.0, -10.0), (math.inf, 0.0, 0.0), (0.0, 0.0, 0.0), "non-finite"),
        (MASK_POS, (math.nan, 0.0, -10.0), ZERO, ZERO, "non-finite"),
        (MASK_VEL, ZERO, (0.0, 25.0, 0.0), ZERO, "vel/acc"),
        (MASK_ACC, ZERO, ZERO, (0.0, 0.0, 3e38), "vel/acc"),
        (MASK_POS, (301.0, 0.0, -10.0), ZERO, ZERO, "fence"),
        (MASK_POS, (0.0, -300.5, -10.0), ZERO, ZERO, "fence"),
        (MASK_POS, (0.0, 0.0, -101.0), ZERO, ZERO, "fence"),
        (MASK_POS, (0.0, 0.0, 10.5), ZERO, ZERO, "fence"),  # below the fence floor, 10 m under the ground
        (MASK_POS, (45.0, 30.0, -10.0), ZERO, ZERO, "jump"),
    )
    for mask, pos, vel, acc, _why in refused:
        assert send(mask, pos, vel, acc) == TargetResult.REJECTED
        assert held() == good  # the last valid target, velocity included, is kept
    want = {"mask/frame": 0, "non-finite": 2, "vel/acc": 2, "fence": 4, "jump": 1}
    assert c.rejections == want and c.rejected_targets == 9
    assert [t for t in texts if "bad SET_POSITION_TARGET" in t] == ["Guided: bad SET_POSITION_TARGET non-finite (1)"]
    run(1.0)
    assert send(MASK_POS, (30.0, 30.0, -10.0)) == TargetResult.APPLIED  # 43 m away: within PLD_TGT_JUMP
    assert send(MASK_POS, (1.0, 0.0, -10.0)) == TargetResult.APPLIED
    assert send(M.POSITION_TARGET_TYPEMASK_FORCE_SET | MASK_ACC) == TargetResult.REJECTED  # malformed: stop
    assert c.rejections["mask/frame"] == 1 and c.shaping is not None  # braking from the vehicle's velocity
    assert texts[-1] == "Guided: bad SET_POSITION_TARGET mask/frame (10)"  # a second later: reported again
    run(1.0)
    assert c.shaping is None and held().vel_m_s == (0.0, 0.0, 0.0)
    # the box and the jump limit are parameters (FENCE_ENABLE 0: no fence; PLD_TGT_JUMP 0: no limit)
    cfg = FlightConfig()
    assert fence_violation(cfg, (0.0, 0.0, 100.0)) is None
    assert fence_violation(cfg, (0.0, 0.0, 100.5)) == "altitude 100.5 m outside [-10, 100]"
    assert fence_violation(replace(cfg, fence_enable=0), (1e4, 0.0, 0.0)) is None
    c.params = replace(c.params, config=replace(cfg, fence_enable=0, target_jump_max_m=0.0))
    assert send(MASK_POS, (400.0, 0.0, -10.0)) == TargetResult.APPLIED
    c.params = replace(c.params, config=cfg)


def test_takeoff_above_the_fence_is_refused() -> None:
    from sitl.mav.copter import Copter
    from sitl.mav.params import FlightConfig, ParamState
    from sitl.params import load_scenario

    texts: list[str] = []
    c = Copter(ParamState(load_scenario("case1"), FlightConfig()), 0, lambda _sev, text: texts.append(text))
    assert (c.set_mode(M.COPTER_MODE_GUIDED), c.arm()) == (ACCEPTED,) * 2
    assert c.request_takeoff(150.0) == M.MAV_RESULT_FAILED
    assert texts[-1] == "Takeoff: 150 m above fence 100 m" and c.rejections["fence"] == 1
    assert c.request_takeoff(100.0) == ACCEPTED


def test_setpoint_loss_failsafe_lands_only_after_targets() -> None:
    """PLD_FS_GUID_TIME: LAND once no valid target came for that long, in a GUIDED flight that had targets."""
    from sitl.mav.guided import GuidedTarget
    from sitl.mav.params import FlightConfig

    c, texts, run = _copter_in_air(FlightConfig(guided_fs_time_s=2.0), alt_m=3.0)
    run(5.0)  # hovering after the take-off without a target ever: not a companion failure
    assert c.mode == M.COPTER_MODE_GUIDED and c.failsafe_lands == 0
    tgt = GuidedTarget(M.MAV_FRAME_LOCAL_NED, MASK_POS, (0.0, 0.0, -3.0), ZERO, ZERO, 0.0, 0.0)
    c.guided_target(tgt)
    run(1.9)
    c.guided_target(replace(tgt, pos=(math.nan, 0.0, -3.0)))  # a refused target does not count
    run(0.2)
    assert c.mode == M.COPTER_MODE_LAND and c.failsafe_lands == 1
    assert "Failsafe: no GUIDED target for 2 s, LAND" in texts
    run(8.0)
    assert not c.armed and texts[-1] == "Disarming motors"
    c2, _, run2 = _copter_in_air(FlightConfig(), alt_m=3.0)  # PLD_FS_GUID_TIME 0 (default): hold for ever
    c2.guided_target(tgt)
    run2(20.0)
    assert c2.mode == M.COPTER_MODE_GUIDED and c2.flying


def test_fence_parameters_and_refusals_over_mavlink(start_sitl) -> None:
    port = free_udp_port()
    sitl = start_sitl("--speedup", "10", *_out(port))
    with MavClient(port) as c:
        assert c.wait_heartbeat(10) is not None
        assert c.param_set("PLD_FENCE_NMIN", 400.0).param_value == -300.0  # past PLD_FENCE_NMAX: refused
        assert c.latest["STATUSTEXT"].text == "PLD_FENCE_NMIN must be below PLD_FENCE_NMAX"
        assert c.param_set("PLD_FENCE_NMAX", 20.0).param_value == 20.0
        assert c.param_set("PLD_TGT_VMAX", 0.0).param_value == 20.0  # out of range
        assert c.set_message_interval(M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, 20) == ACCEPTED
        assert c.set_message_interval(M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 20) == ACCEPTED
        assert (c.set_mode(M.COPTER_MODE_GUIDED), c.arm(), c.takeoff(5.0)) == (ACCEPTED,) * 3
        assert c.recv_match("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_IN_AIR, 20)
        c.position_target(0, MASK_POS, (10.0, 2.0, -5.0))
        c.position_target(0, MASK_POS, (25.0, 2.0, -5.0))  # beyond PLD_FENCE_NMAX 20 m
        text = c.recv_match("STATUSTEXT", lambda m: "bad SET_POSITION_TARGET" in m.text, 3)
        assert text is not None and text.text == "Guided: bad SET_POSITION_TARGET fence (1)"
        # the envelope moves the tracked target there (a 10 m jump) and holds it; the refused one changed nothing
        tgt = c.recv_match("POSITION_TARGET_LOCAL_NED", lambda m: abs(m.x - 10.0) + abs(m.y - 2.0) < 0.02, 10)
        assert tgt is not None and tgt.z == pytest.approx(-5.0)
    sitl.send_signal(signal.SIGTERM)
    out, _ = sitl.communicate(timeout=10)
    assert "rejected targets 1 (fence 1); failsafe LAND 0" in out, out


def test_stops_and_land_entry_are_shaped() -> None:
    """A stop brakes along a velocity ramp (no step for the paper's autopilot), LAND ramps its descent rate."""
    from sitl.mav.guided import GuidedTarget
    from sitl.mav.params import FlightConfig
    from sitl.mav.ramp import LAND_ACCEL_Z_M_S2, SHAPE_ACCEL_XY_M_S2, VelocityRamp

    ramp = VelocityRamp.start(2.0, (1.0, 2.0, 3.0), (1.5, 0.0, 0.4), (0.0, 0.0, -1.0), 0.3, LAND_ACCEL_Z_M_S2)
    start, end = ramp.target(2.0), ramp.target(2.0 + max(ramp.durations_s))
    assert start.pos_m == (1.0, 2.0, 3.0) and start.vel_m_s == pytest.approx((1.5, 0.0, 0.4))
    assert end.vel_m_s == pytest.approx((0.0, 0.0, -1.0)) and end.acc_m_s2 == (0.0, 0.0, 0.0)
    peak = [ramp.target(2.0 + ramp.durations_s[i] / 2).acc_m_s2[i] for i in (0, 2)]
    assert peak == pytest.approx([-SHAPE_ACCEL_XY_M_S2, -LAND_ACCEL_Z_M_S2])
    assert end.pos_m[0] == pytest.approx(1.0 + 1.5 * ramp.durations_s[0] / 2)  # stops in v * T / 2
    assert VelocityRamp.start(0.0, ZERO, (0.01, 0.0, 0.5), ZERO, 0.0, None).durations_s == (0.0, 0.0, 0.0)

    cfg = FlightConfig(guid_timeout_s=0.2, land_speed_cm_s=200.0)
    c, _texts, run = _copter_in_air(cfg, alt_m=5.0)
    speed = 1.5

    def cruise() -> None:  # north at 1.5 m/s (after a 1 s half-cosine speed-up) for 3 s, one target per frame
        x0 = c.vehicle.plant.state[0]
        for k in range(300):
            tau = k * 0.01
            r = min(tau, 1.0)
            x = x0 + speed / 2 * (r - math.sin(math.pi * r) / math.pi) + speed * (tau - r)
            v = speed / 2 * (1 - math.cos(math.pi * r))
            c.guided_target(GuidedTarget(M.MAV_FRAME_LOCAL_NED, MASK_POS_VEL, (x, 0, -5.0), (v, 0, 0), ZERO, 0, 0))
            run(0.01)
        assert c.vehicle.plant.state[7] == pytest.approx(speed, abs=0.1)

    def max_tilt_over(seconds: float) -> float:
        tilt = 0.0
        for _ in range(round(seconds / 0.01)):
            run(0.01)
            tilt = max(tilt, abs(c.vehicle.plant.state[3]), abs(c.vehicle.plant.state[4]))
            if not c.flying:
                break
        return tilt

    cruise()
    tilt = max_tilt_over(3.0)  # no target any more: GUID_TIMEOUT, then a braking ramp
    held = c.vehicle.autopilot.held.target
    s = c.vehicle.plant.state
    assert held.vel_m_s == (0.0, 0.0, 0.0) and abs(s[7]) < 0.02 and tilt < 0.3
    assert s[0] - held.pos_m[0] == pytest.approx(0.0, abs=0.05)  # no overshoot
    cruise()
    assert c.set_mode(M.COPTER_MODE_LAND) == ACCEPTED  # at 1.5 m/s, LAND_SPEED 2 m/s
    tilt = max_tilt_over(8.0)
    assert not c.flying and not c.armed and tilt < 0.35  # unshaped: 0.49 rad here, 4.9 m overshoot above


def test_out_of_range_ids_and_strangers_on_an_out_port(start_sitl) -> None:
    """Fuzz findings F1/F3: message ids and intervals that do not fit their fields are refused, not raised; a
    ``udpout`` link hears only its peer."""
    port = free_udp_port()
    sitl = start_sitl("--speedup", "10", *_out(port))
    with MavClient(port) as c:
        assert c.wait_heartbeat(10) is not None
        for mid in (65536.0, -1.0, 1e9):
            assert c.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, mid) == M.MAV_RESULT_FAILED
        assert c.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE) == ACCEPTED
        assert c.recv_match("MESSAGE_INTERVAL").interval_us == 250_000  # SR0_EXTRA1 4 Hz
        assert c.set_message_interval(M.MAVLINK_MSG_ID_ATTITUDE, 1e-7) == M.MAV_RESULT_FAILED  # 1e13 µs
        c.send(M.MAVLink_mission_count_message(1, 1, 1, 0))
        assert c.recv_match("MISSION_REQUEST_INT").seq == 0
        c.send(M.MAVLink_mission_item_message(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_WAYPOINT,
                                              0, 1, 0, 0, 0, 0, 1e30, -47.9, 10.0, 0))  # fmt: skip
        assert c.recv_match("MISSION_ACK").type == M.MAV_MISSION_INVALID_PARAM5_X
        with MavClient(0, peer=c.peer) as stranger:  # to the SITL's --out socket, from another port
            assert stranger.set_mode(M.COPTER_MODE_BRAKE, timeout_s=0.5) is None
        assert c.recv_match("HEARTBEAT", timeout_s=3).custom_mode == M.COPTER_MODE_STABILIZE
        assert c.set_mode(M.COPTER_MODE_GUIDED) == ACCEPTED
    sitl.send_signal(signal.SIGTERM)
    out, _ = sitl.communicate(timeout=10)
    assert sitl.returncode == 0 and "bad messages 0" in out, out


def test_listen_peers_become_links_with_a_good_message_and_are_bounded() -> None:
    from flightcore.wire.endpoint import Endpoint
    from sitl.mav.links import MAX_LISTEN_PEERS, LinkSet

    port = free_udp_port()
    links = LinkSet([], [Endpoint("udpin", "127.0.0.1", port)])
    enc = M.MAVLink(None, 255, 190)
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(enc)
    peers = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(MAX_LISTEN_PEERS + 2)]
    try:
        peers[0].sendto(b"\xfd\x09garbage", ("127.0.0.1", port))
        time.sleep(0.05)
        assert list(links.receive()) == [] and links.links == [] and links.rx_errors == 1  # no link for garbage
        for p in peers:
            p.sendto(hb, ("127.0.0.1", port))
            time.sleep(0.005)
        time.sleep(0.05)
        got = [link for link, _msgs in links.receive()]
        assert len(got) == len(peers) and len(links.links) == MAX_LISTEN_PEERS and links.evicted == 2
        assert {lk.addr[1] for lk in links.links} == {p.getsockname()[1] for p in peers[2:]}  # the newest stay
        assert len({lk.link_id for lk in links.links}) == MAX_LISTEN_PEERS
    finally:
        for p in peers:
            p.close()
        links.close()


def _ftp_open(seq: int, path: bytes) -> M.MAVLink_file_transfer_protocol_message:
    """MAVProxy's first FTP request for the parameters: OpenFileRO of ``path``, session 0."""
    payload = struct.pack("<HBBBBBBI", seq, 0, 4, len(path), 0, 0, 0, 0) + path
    return M.MAVLink_file_transfer_protocol_message(0, 1, 1, list(payload.ljust(251, b"\x00")))


def test_ftp_nak_then_param_list_and_early_param_set(start_sitl) -> None:
    """A GCS that tries FTP first gets its NAK at once; the whole list follows PARAM_REQUEST_LIST, and a PARAM_SET
    sent right after connecting, before and while the list goes out, is applied and answered."""
    port = free_udp_port()
    sitl = start_sitl("--speedup", "1", *_out(port))
    with MavClient(port) as c:
        assert c.wait_heartbeat(10) is not None
        c.send(M.MAVLink_param_set_message(1, 1, b"SIM_PLD_MASS", 0.6, M.MAV_PARAM_TYPE_REAL32))
        c.send(_ftp_open(41, b"@PARAM/param.pck?withdefaults=1"))
        before = 0  # ATTITUDE (SR0_EXTRA1, 4 Hz) messages that come before the NAK: at most one slot late
        nak = None
        for _ in range(200):
            m = c.recv_match(("FILE_TRANSFER_PROTOCOL", "ATTITUDE"), timeout_s=10)
            assert m is not None
            if m.get_type() == "ATTITUDE":
                before += 1
                continue
            nak = bytes(m.payload)
            break
        assert nak is not None and before <= 1
        seq, session, opcode, size, req_opcode = struct.unpack_from("<HBBBB", nak)
        assert (seq, session, opcode, size, req_opcode, nak[12]) == (42, 0, 129, 1, 4, 10)  # NAK FileNotFound
        c.send(M.MAVLink_param_request_list_message(1, 1))
        c.send(M.MAVLink_param_set_message(1, 1, b"SR0_EXTRA2", 10, M.MAV_PARAM_TYPE_INT16))
        values: dict[str, float] = {}
        count = None
        while count is None or len(values) < count:
            m = c.recv_match("PARAM_VALUE", timeout_s=10)
            assert m is not None, f"{len(values)} of {count} parameters"
            count = m.param_count
            values[m.param_id] = m.param_value
        assert count == len(values) >= 70
        assert {"SR0_EXTRA1", "SR3_PARAMS", "BATT_CAPACITY", "SIM_BATT_VOLTAGE"} <= set(values)
        assert values["SIM_PLD_MASS"] == pytest.approx(0.6)  # the set sent before anything else
        c.send(M.MAVLink_param_request_read_message(1, 1, b"SR0_EXTRA2", -1))
        assert c.recv_match("PARAM_VALUE", lambda m: m.param_id == "SR0_EXTRA2").param_value == 10.0
        c.poll(0.2)
        assert 8 <= _rate(c, 1.0).get("VFR_HUD", 0.0) <= 12  # the link follows its SR0_EXTRA2
    sitl.terminate()
    out, _ = sitl.communicate(timeout=10)
    assert "FTP requests refused 1" in out
