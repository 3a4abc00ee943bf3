"""The companion daemon: its pure parts, and real processes on real UDP for the failsafes.

Integration tests fly a short mission (take off to 3 m, hold, land) against ``python -m sitl --lockstep``; the
SITL's truth log and tlog and the companion's JSONL log are the evidence.
"""

from __future__ import annotations

import json
import math
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import ROOT, free_udp_port

from companion import mavlink_io as mio
from companion.estimators import Estimate
from companion.failsafe import DivergenceMonitor, FailsafeParams, LinkWatch, position_stale
from companion.flight_state import EXIT_LINK_LOST, EXIT_OK, EXIT_TAKEN_OVER, EXIT_USAGE
from companion.mavlink_io import mavlink
from companion.model import NominalModel
from companion.plan import DaemonOptions, build_plan
from companion.plan import handover_time as _handover_time
from flightcore.config import ScenarioError
from flightcore.frames import ned_to_world
from flightcore.missionfile import load_mission
from flightcore.records import Target
from flightcore.wire.endpoint import Endpoint, EndpointError
from labtools.client import MavClient
from mission.fly import child_env, stop_process

SHORT_MISSION = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t-22.0\t-47.9\t0.0\t1
1\t0\t1\t22\t0\t0\t0\t0\t0\t0\t-3\t1
2\t0\t1\t16\t{hold}\t0\t0\t0\t0\t0\t-3\t1
3\t0\t1\t21\t0\t0\t0\t0\t0\t0\t0\t1
"""
"""Take off to 3 m (3.75 s at 1.5 m/s), hold, land."""
BAD_MISSION = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t-22.0\t-47.9\t0.0\t1
1\t0\t1\t22\t0\t0\t0\t0\t0\t0\t-3
"""
FLIGHT_TIMEOUT_S = 60.0
JUNK_DATAGRAMS = 100
COPTER_BRAKE = mavlink.COPTER_MODE_BRAKE
COPTER_LAND = mavlink.COPTER_MODE_LAND


# ------------------------------------------------------------------ pure parts
def test_endpoint_notation() -> None:
    assert Endpoint.parse("udpin:0.0.0.0:14540") == Endpoint("udpin", "0.0.0.0", 14540)
    assert Endpoint.parse("udpout:127.0.0.1:14550").kind == "udpout"
    assert Endpoint.parse("udp:127.0.0.1:14550").kind == "udpin"
    for bad in ("tcp:1.2.3.4:5", "udpin:14540", "udpout:127.0.0.1:0", "udpin:host:x"):
        with pytest.raises(EndpointError):
            Endpoint.parse(bad)


def _packed(msg: Any) -> Any:
    """A message as the wire carries it (float32 fields), parsed back."""
    enc = mavlink.MAVLink(None, 1, 1)
    parser = mavlink.MAVLink(None, 0, 0)
    return parser.parse_buffer(msg.pack(enc))[0]


def test_telemetry_from_messages_is_world_flu_with_each_sample_time() -> None:
    latest = {
        "LOCAL_POSITION_NED": _packed(mavlink.MAVLink_local_position_ned_message(980, 1.0, 2.0, -3.0, 0.1, 0.2, -0.3)),
        "ATTITUDE": _packed(mavlink.MAVLink_attitude_message(990, 0.1, 0.2, 0.3, 0.01, 0.02, 0.03)),
        "HIGHRES_IMU": _packed(
            mavlink.MAVLink_highres_imu_message(995_000, 0.5, 0.6, -9.8, 0.04, 0.05, 0.06, 0, 0, 0, 0, 0, 0, 0, 0x3F, 0)
        ),
        "ATTITUDE_TARGET": _packed(mavlink.MAVLink_attitude_target_message(970, 7, [1, 0, 0, 0], 0, 0, 0, 0.45)),
    }
    tel = mio.telemetry_from(1000, latest, thrust_max_n=60.0)
    assert tel.t_s == 1.0
    assert tel.pos_m == pytest.approx((1.0, -2.0, 3.0)) and tel.pos_t_s == 0.98
    assert tel.vel_m_s == pytest.approx((0.1, -0.2, 0.3)) and tel.vel_t_s == 0.98
    assert tel.att_rad == pytest.approx((0.1, -0.2, -0.3)) and tel.att_t_s == 0.99
    assert tel.rates_rad_s == pytest.approx((0.01, -0.02, -0.03))
    assert tel.accel_m_s2 == pytest.approx((0.5, -0.6, 9.8)) and tel.accel_t_s == 0.995  # specific force, FLU: +g up
    assert tel.gyro_rad_s == pytest.approx((0.04, -0.05, -0.06)) and tel.gyro_t_s == 0.995
    assert tel.thrust_n == pytest.approx(27.0) and tel.thrust_t_s == 0.97


def test_missing_streams_have_no_sample_time() -> None:
    tel = mio.telemetry_from(500, {}, 60.0)
    assert tel.t_s == 0.5 and tel.pos_t_s == -math.inf and tel.thrust_t_s == -math.inf


def test_position_target_is_ned_with_the_frame_time() -> None:
    tgt = Target((1.0, 2.0, 10.0), (0.5, -0.25, 1.0), (0.1, 0.2, -0.3), yaw_rad=0.4, yaw_rate_rad_s=0.05)
    m = _packed(mio.position_target(12340, tgt, 1, 1))
    assert m.time_boot_ms == 12340 and m.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED and m.type_mask == 0
    assert ned_to_world(m.x, m.y, m.z) == pytest.approx(tgt.pos_m)
    assert ned_to_world(m.vx, m.vy, m.vz) == pytest.approx(tgt.vel_m_s)
    assert ned_to_world(m.afx, m.afy, m.afz) == pytest.approx(tgt.acc_m_s2)
    assert m.yaw == pytest.approx(-0.4) and m.yaw_rate == pytest.approx(-0.05)
    hold = _packed(mio.hold_target(5, (1.0, 2.0, 3.0), 0.0, 1, 1))
    assert hold.type_mask & mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
    assert not hold.type_mask & mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE


def test_link_drops_garbage_and_keeps_good_messages() -> None:
    link = mio.MavlinkLink(Endpoint("udpin", "127.0.0.1", 0), 1, 191)
    good = mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3).pack(mavlink.MAVLink(None, 1, 1))
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for data in (b"\x00\xff garbage", bytes(bad_crc), good[:7], good):
            s.sendto(data, ("127.0.0.1", link.local_port))
        got: list[Any] = []
        deadline = time.monotonic() + 2.0
        while len(got) < 1 and time.monotonic() < deadline:
            got += link.poll(0.1)
    link.close()
    assert [m.get_type() for m in got] == ["HEARTBEAT"]
    assert link.bad_datagrams == 3


def _estimate(zp: float, z: float = 10.0, nis: float = 1.0) -> Estimate:
    return Estimate(0.0, zp, 0.0, z, 0.0, nis=nis)


def test_divergence_monitor() -> None:
    model = NominalModel()
    hang = model.rest_length_m + model.sag_m
    p = FailsafeParams(nis_window_frames=20, zp_bound_frames=5)
    mon = DivergenceMonitor(p, model)
    for _ in range(100):
        assert mon.update(_estimate(10.0 - hang + 0.3, nis=500.0)) is None  # a gust: large NIS, plausible payload
    for _ in range(4):
        assert mon.update(_estimate(10.0 - hang - 2.5)) is None
    assert "hanging position" in (mon.update(_estimate(10.0 - hang - 2.5)) or "")
    assert mon.tripped and mon.update(_estimate(math.nan)) is None  # reported once
    mon = DivergenceMonitor(p, model)
    assert mon.update(_estimate(math.nan)) == "estimate not finite"
    mon = DivergenceMonitor(p, model)
    reasons = [mon.update(_estimate(10.0 - hang, nis=2e4)) for _ in range(20)]
    assert reasons[:-1] == [None] * 19 and "median NIS" in (reasons[-1] or "")


def test_stale_and_link_watch() -> None:
    assert not position_stale(10.0, 9.6, 0.5)
    assert position_stale(10.0, 9.4, 0.5)
    assert position_stale(10.0, -math.inf, 0.5)
    w = LinkWatch(FailsafeParams(heartbeat_timeout_s=3.0, reboot_backstep_ms=1000))
    assert not w.lost(100.0)
    w.heartbeat(100.0)
    assert not w.lost(102.9) and w.lost(103.1)
    assert not w.frame(50_000) and not w.frame(50_010) and not w.frame(49_500)  # small reorder: no reboot
    assert w.frame(1_000)


def test_link_watch_ages_heartbeats_in_wall_and_autopilot_time() -> None:
    w = LinkWatch(FailsafeParams())
    w.frame(19_990)
    w.heartbeat(100.0)  # its autopilot time is that of the first frame handled after it
    w.heartbeat_in_order()
    assert w.heartbeat_age_frame_s() is None and w.heartbeat_age_s(100.5) == pytest.approx(0.5)
    w.frame(20_000)
    w.frame(20_400)
    assert w.heartbeat_age_frame_s() == pytest.approx(0.4) and w.heartbeat_age_s(130.0) == pytest.approx(30.0)
    w.heartbeat(131.0)
    w.heartbeat_in_order()
    w.frame(20_410)
    assert w.heartbeat_age_frame_s() == 0.0 and w.heartbeat_age_s(131.5) == pytest.approx(0.5)


def test_handover_height_and_explicit_vehicle() -> None:
    ref = load_mission("five_stage.waypoints").to_trajectory()
    t = _handover_time(ref, 0.1)
    assert ref.sample(t).pos[2] == pytest.approx(0.1, abs=1e-6) and 1.0 < t < 2.0
    assert _handover_time(ref, 0.0) == 0.0
    assert build_plan(DaemonOptions(vehicle="paper_case2")).config.model.payload_mass_kg == pytest.approx(0.275)
    with pytest.raises(ScenarioError, match="no vehicle given"):
        build_plan(DaemonOptions())  # never a silent default vehicle


# ------------------------------------------------------------------ real processes
class Procs:
    """SITL and companion subprocesses of one test, stopped at teardown."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.procs: list[subprocess.Popen] = []

    def start(self, name: str, *args: str) -> subprocess.Popen:
        out = open(self.tmp / f"{name}.out", "w")  # noqa: SIM115 - the child owns it
        p = subprocess.Popen([sys.executable, "-m", *args], cwd=ROOT, env=child_env(), stdout=out,
                             stderr=subprocess.STDOUT)
        out.close()
        self.procs.append(p)
        return p

    def sitl(self, *outs: int, extra: tuple[str, ...] = ()) -> subprocess.Popen:
        args = ["sitl", "--lockstep", "--truth-log", str(self.tmp / "truth.csv"), "--tlog", str(self.tmp / "sitl.tlog")]
        for port in outs:
            args += ["--out", f"udpout:127.0.0.1:{port}"]
        return self.start("sitl", *args, *extra)

    def companion(self, port: int, mission: Path, *extra: str) -> subprocess.Popen:
        return self.start(
            "companion", "companion", f"udpin:127.0.0.1:{port}", "--mission", str(mission),
            "--vehicle", "paper_case1", "--log", str(self.tmp / "companion.jsonl"), "--quiet", "--exit-on-link-loss",
            *extra,
        )  # fmt: skip

    def close(self) -> None:
        for p in self.procs:
            stop_process(p)


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Procs]:
    p = Procs(tmp_path)
    yield p
    p.close()


def _mission(tmp: Path, hold_s: float = 4.0) -> Path:
    path = tmp / "short.waypoints"
    path.write_text(SHORT_MISSION.format(hold=hold_s))
    return path


def _log(tmp: Path) -> list[dict[str, Any]]:
    path = tmp / "companion.jsonl"
    if not path.exists():
        return []
    text = path.read_text()
    return [json.loads(line) for line in text.splitlines(keepends=True) if line.endswith("\n")]


def _wait_log(tmp: Path, pred, timeout_s: float = FLIGHT_TIMEOUT_S) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for rec in _log(tmp):
            if pred(rec):
                return rec
        time.sleep(0.05)
    raise AssertionError(f"companion log never showed the record; tail: {_log(tmp)[-3:]}")


def _truth(tmp: Path) -> dict[str, np.ndarray]:
    lines = (tmp / "truth.csv").read_text().splitlines()
    header = lines[0].split(",")
    if len(lines) < 2:
        return {k: np.zeros(0) for k in header}
    data = np.loadtxt(lines[1:], delimiter=",", ndmin=2)
    return {k: data[:, i] for i, k in enumerate(header)}


def _tlog(tmp: Path) -> list[Any]:
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(tmp / "sitl.tlog"), dialect="ardupilotmega")
    out = []
    while (m := conn.recv_match()) is not None:
        out.append(m)
    return out


def test_bad_mission_exits_with_file_line_and_nothing_flies(procs: Procs, tmp_path: Path) -> None:
    bad = tmp_path / "bad.waypoints"
    bad.write_text(BAD_MISSION)
    port = free_udp_port()
    procs.sitl(port)
    comp = procs.companion(port, bad)
    assert comp.wait(30) == EXIT_USAGE
    msg = (tmp_path / "companion.out").read_text()
    assert f"{bad}:3: expected 12 columns, got 11" in msg
    time.sleep(1.0)
    assert len(_truth(tmp_path)["t_s"]) == 0  # never armed, never flew
    assert not (tmp_path / "companion.jsonl").exists()


def test_sigterm_and_sigint_exit_cleanly_with_the_log_whole(procs: Procs, tmp_path: Path) -> None:
    for sig in (signal.SIGTERM, signal.SIGINT):
        (tmp_path / "companion.jsonl").unlink(missing_ok=True)
        comp = procs.companion(free_udp_port(), _mission(tmp_path))  # no autopilot: it waits
        _wait_log(tmp_path, lambda r: r["type"] == "event" and "waiting for an autopilot" in r["text"], 30)
        comp.send_signal(sig)
        assert comp.wait(10) == EXIT_OK
        recs = _log(tmp_path)
        assert recs[0]["type"] == "start" and recs[-1]["type"] == "end" and recs[-1]["exit_code"] == EXIT_OK


def test_pilot_mode_change_stops_commanding(procs: Procs, tmp_path: Path) -> None:
    port, gcs_port = free_udp_port(), free_udp_port()
    with MavClient(gcs_port) as gcs:
        comp = procs.companion(port, _mission(tmp_path, hold_s=30.0))
        procs.sitl(port, gcs_port)
        _wait_log(tmp_path, lambda r: r["type"] == "frame" and r["sent"] == "target" and r["t"] > 3.0)
        assert gcs.wait_heartbeat(10) is not None
        assert gcs.set_mode(COPTER_BRAKE) == mavlink.MAV_RESULT_ACCEPTED  # the pilot takes over
        _wait_log(tmp_path, lambda r: r["type"] == "event" and "left GUIDED" in r["text"], 20)
        time.sleep(1.5)  # the companion keeps heartbeating while passive
        assert gcs.set_mode(COPTER_LAND) == mavlink.MAV_RESULT_ACCEPTED
        assert comp.wait(FLIGHT_TIMEOUT_S) == EXIT_TAKEN_OVER  # a mode change the companion did not ask for
    msgs = _tlog(tmp_path)
    i_brake = next(
        i for i, m in enumerate(msgs)
        if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 and m.custom_mode == COPTER_BRAKE
    )  # fmt: skip
    ours = [(i, m) for i, m in enumerate(msgs) if m.get_srcComponent() == mavlink.MAV_COMP_ID_ONBOARD_COMPUTER]
    assert any(m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" for i, m in ours if i < i_brake)
    assert not any(m.get_type() in ("SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG") for i, m in ours if i > i_brake)
    assert any(m.get_type() == "HEARTBEAT" for i, m in ours if i > i_brake)
    assert _log(tmp_path)[-1]["exit_code"] == EXIT_TAKEN_OVER


class DropPositionProxy:
    """A UDP relay between the SITL and the companion that stops passing LOCAL_POSITION_NED once the vehicle
    is above ``above_m`` (everything else, both ways, goes through)."""

    def __init__(self, companion_port: int, above_m: float) -> None:
        self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.a.bind(("127.0.0.1", 0))
        self.b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.b.bind(("127.0.0.1", 0))
        self.port = self.a.getsockname()[1]
        self.dest = ("127.0.0.1", companion_port)
        self.above_m = above_m
        self.dropping = False
        self.dropped = 0
        self.sitl_addr: tuple[str, int] | None = None
        self.parser = mavlink.MAVLink(None, 0, 0)
        self.parser.robust_parsing = True
        self.stop = False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop:
            r, _, _ = select.select([self.a, self.b], [], [], 0.1)
            for s in r:
                data, addr = s.recvfrom(65535)
                if s is self.a:
                    self.sitl_addr = addr
                    self.b.sendto(self._filter(data), self.dest)
                elif self.sitl_addr is not None:
                    self.a.sendto(data, self.sitl_addr)

    def _filter(self, data: bytes) -> bytes:
        out = bytearray()
        for m in self.parser.parse_buffer(data) or []:
            if m.get_type() == "LOCAL_POSITION_NED":
                self.dropping = self.dropping or -m.z > self.above_m
                if self.dropping:
                    self.dropped += 1
                    continue
            out += m.get_msgbuf()
        return bytes(out)

    def close(self) -> None:
        self.stop = True
        self.thread.join(2)
        self.a.close()
        self.b.close()


def test_stale_telemetry_holds_position(procs: Procs, tmp_path: Path) -> None:
    port = free_udp_port()
    proxy = DropPositionProxy(port, above_m=2.0)
    try:
        comp = procs.companion(port, _mission(tmp_path, hold_s=3.0))
        procs.sitl(proxy.port)
        assert comp.wait(FLIGHT_TIMEOUT_S) == EXIT_OK  # held, then landed at the mission's land time
    finally:
        proxy.close()
    assert proxy.dropped > 0
    recs = _log(tmp_path)
    stale = next(r for r in recs if r["type"] == "event" and "stale telemetry" in r["text"])
    assert stale["t"] > 0.5
    holds = [r for r in recs if r["type"] == "frame" and r["sent"] == "hold"]
    assert holds and all(r["law"] == "off" for r in holds)
    truth = _truth(tmp_path)
    t0, t1 = holds[0]["t"] + 0.05, holds[-1]["t"]
    during = (truth["t_s"] > t0) & (truth["t_s"] < t1)
    # one fixed target, the hold at the last position the companion saw (the proxy drops those above 2 m): the
    # vehicle's target goes there through the envelope's follower (a jump down from the climbing target, taken at
    # bounded acceleration, docs/sitl.md "Flight envelope"): it brakes the climb, then only descends towards it
    tgt_z = truth["tgt_z"][during]
    top = int(np.argmax(tgt_z))
    assert tgt_z.size > 50 and tgt_z[top] - tgt_z[0] < 0.5 and np.all(np.diff(tgt_z[top:]) <= 1e-9)
    assert 1.9 < tgt_z[-1] <= 2.05
    assert recs[-1]["type"] == "end" and recs[-1]["exit_code"] == EXIT_OK


def test_garbage_datagrams_are_counted_and_dropped(procs: Procs, tmp_path: Path) -> None:
    port = free_udp_port()
    comp = procs.companion(port, _mission(tmp_path, hold_s=20.0))
    procs.sitl(port)
    _wait_log(tmp_path, lambda r: r["type"] == "frame" and r["sent"] == "target")
    good = mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3).pack(mavlink.MAVLink(None, 1, 1))
    junk = [b"\xfd\x09garbage", bytes(range(256)), good[:-1] + bytes([good[-1] ^ 0xFF]), b"\xfe" * 300, good[:5]]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for i in range(JUNK_DATAGRAMS):  # while the mission is flown (its land time is 23.75 s)
            s.sendto(junk[i % len(junk)], ("127.0.0.1", port))
            time.sleep(0.002)
    during = _log(tmp_path)[-1]
    assert during["type"] == "frame" and during["t"] < 20.0
    assert comp.wait(FLIGHT_TIMEOUT_S) == EXIT_OK
    end = _log(tmp_path)[-1]
    assert end["type"] == "end" and end["exit_code"] == EXIT_OK
    assert end["bad_datagrams"] == JUNK_DATAGRAMS  # each counted once, none fatal
    assert _truth(tmp_path)["z"][-1] < 0.1  # landed


def test_link_loss_exits_nonzero_with_the_log_whole(procs: Procs, tmp_path: Path) -> None:
    port = free_udp_port()
    # in lockstep a killed SITL is found by the wall-clock dead-man (its clock stopped with it)
    comp = procs.companion(port, _mission(tmp_path, hold_s=60.0), "--heartbeat-timeout-s", "1",
                           "--lockstep-dead-man-s", "2")
    sitl = procs.sitl(port)
    _wait_log(tmp_path, lambda r: r["type"] == "frame" and r["t"] > 2.0)
    sitl.kill()
    assert comp.wait(15) == EXIT_LINK_LOST
    lines = (tmp_path / "companion.jsonl").read_text().splitlines(keepends=True)
    assert all(line.endswith("\n") for line in lines)
    end = json.loads(lines[-1])
    assert end["type"] == "end" and end["exit_code"] == EXIT_LINK_LOST
