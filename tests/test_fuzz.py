"""Fuzzing both processes' MAVLink inputs (bounded; ``bench/bench_fuzz.py`` is the long run).

The generator (``labtools.fuzz``) is checked first: its frames are real MAVLink 2, it is seeded, and the frames
it corrupts can never parse. Then hypothesis feeds arbitrary bytes and fuzz streams to the parsing and dispatch
code of both sides (the SITL's ``Link.parse`` + ``SitlServer._handle`` on a vehicle in flight, the companion's
``MavlinkLink`` + ``CompanionDaemon._dispatch`` in its mission phase, over real loopback UDP): nothing raises, and
no invalid or foreign message changes either side's state. Last, a real SITL process is fuzzed with a few
thousand datagrams while a pymavlink client holds it in GUIDED.
"""

from __future__ import annotations

import io
import math
import re
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import Any

import pytest
from conftest import ROOT, free_udp_port
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.daemon import CompanionDaemon
from companion.flight_state import Phase
from companion.flightlog import JsonlLog
from companion.mavlink_io import MavlinkLink
from companion.plan import DaemonOptions, build_plan
from flightcore.units import MS_PER_S
from flightcore.wire.endpoint import Endpoint
from labtools import fuzz
from labtools.client import MASK_POS, MavClient
from labtools.fuzz import Category, FuzzConfig, FuzzStream, Receiver, mavlink
from sitl.mav import params as P
from sitl.mav.links import Link
from sitl.mav.server import ServerOptions, SitlServer
from sitl.params import load_scenario

FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
DATAGRAMS_PER_EXAMPLE = 40
SEEDS = st.integers(min_value=0, max_value=2**32 - 1)
FLOATS = st.floats(width=32, allow_nan=True, allow_infinity=True)
AP_IDS = (1, 1)
FRAME_MS = 1000
HOVER_ALT_M = 3.0
PROCESS_DATAGRAMS = 3000
PROCESS_FUZZ_S = 3.0
STARTUP_TIMEOUT_S = 20.0


def _fresh_parser() -> Any:
    p = mavlink.MAVLink(None, 0, 0)
    p.robust_parsing = True
    return p


def _valid(msgs: list[Any]) -> list[Any]:
    return [m for m in msgs if not isinstance(m, mavlink.MAVLink_bad_data | mavlink.MAVLink_unknown)]


# ------------------------------------------------------------------ the generator
def test_frames_match_pymavlink_packing() -> None:
    enc = mavlink.MAVLink(None, 255, 190)
    for msg, vals in (
        (mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1.0, 0, 0, 0, 0, 0, 0),
         {"target_system": 1, "target_component": 1, "command": 400, "param1": 1.0}),
        (mavlink.MAVLink_statustext_message(4, b"hello", 0, 0), {"severity": 4, "text": b"hello"}),
        (mavlink.MAVLink_attitude_target_message(5, 0, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.5),
         {"time_boot_ms": 5, "q": [1.0, 0, 0, 0], "thrust": 0.5}),
    ):  # fmt: skip
        seq = enc.seq
        ours = fuzz.encode(type(msg), vals, seq, 255, 190)
        assert msg.pack(enc) == ours
        enc.seq = (seq + 1) & 0xFF
        assert _valid(_fresh_parser().parse_buffer(ours))[0].get_type() == msg.get_type()
    nan_cmd = fuzz.encode(mavlink.MAVLink_command_long_message, {"target_system": 1, "param1": math.nan}, 0, 1, 1)
    m = _valid(_fresh_parser().parse_buffer(nan_cmd))[0]
    assert math.isnan(m.param1)  # a valid CRC around a NaN field


@pytest.mark.parametrize("receiver", list(Receiver))
def test_stream_is_seeded_labelled_and_covers_every_category(receiver: Receiver) -> None:
    a = FuzzStream(FuzzConfig(receiver, seed=7)).take(3000)
    b = FuzzStream(FuzzConfig(receiver, seed=7)).take(3000)
    c = FuzzStream(FuzzConfig(receiver, seed=8)).take(3000)
    assert a == b and a != c
    cats = {d.category for d in a}
    want = set(Category) - ({Category.SPOOFED} if receiver == Receiver.VEHICLE else set())
    assert cats == want
    assert all(len(d.data) <= fuzz.MAX_UDP_BYTES for d in a)
    with pytest.raises(ValueError):
        FuzzStream(FuzzConfig(Receiver.VEHICLE, weights={Category.SPOOFED: 1.0}))


@pytest.mark.parametrize("receiver", list(Receiver))
def test_corrupted_frames_never_parse(receiver: Receiver) -> None:
    stream = FuzzStream(FuzzConfig(receiver, seed=11))
    corrupt = {Category.TRUNCATED, Category.BAD_CRC, Category.UNKNOWN_ID, Category.RANDOM}
    checked = 0
    for d in stream.take(6000):
        msgs = _valid(_fresh_parser().parse_buffer(d.data) or [])
        if d.category in corrupt:
            assert msgs == [], (d.category, msgs)
            checked += 1
        elif d.category != Category.OVERLONG:
            assert msgs, d.category  # the well-formed categories really are valid MAVLink 2
    assert checked > 2000


# ------------------------------------------------------------------ the SITL's input, in process
@dataclass
class Sitl:
    server: SitlServer
    link: Link
    sink: socket.socket


def _flying_sitl() -> Sitl:
    """A server with one udpout link (to a socket of ours), its copter armed in GUIDED and taking off."""
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    srv = SitlServer(ServerOptions(load_scenario("case1"), outs=(Endpoint("udpout", *sink.getsockname()),)))
    c = srv.copter
    assert c.set_mode(mavlink.COPTER_MODE_GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    assert c.arm() == mavlink.MAV_RESULT_ACCEPTED and c.request_takeoff(10.0) == mavlink.MAV_RESULT_ACCEPTED
    now = 0
    for _ in range(400):
        c.step(now)
        now += c.tick_us
    srv.now_us = now
    assert c.flying and c.armed
    return Sitl(srv, srv.links.links[0], sink)


@pytest.fixture(scope="module")
def sitl() -> Iterator[Sitl]:
    s = _flying_sitl()
    yield s
    s.server.close()
    s.sink.close()


def _vehicle_state(s: Sitl) -> tuple:
    c = s.server.copter
    held = c.vehicle.autopilot.held
    return (
        c.mode, c.armed, c.flying, c.params, c.takeoff, c.takeoff_alt_m,
        dict(s.link.state.streams.interval_us), {k: list(v) for k, v in s.server.missions.items()},
        s.link.state.upload, held.target, held.t_set_s,
    )  # fmt: skip


def _vehicle_modes(s: Sitl) -> tuple:
    """What no fuzz may change, even the malformed targets that make the vehicle hold."""
    c = s.server.copter
    return (c.mode, c.armed, c.flying, c.params, dict(s.link.state.streams.interval_us),
            {k: list(v) for k, v in s.server.missions.items()}, s.link.state.upload)


def _feed(s: Sitl, data: bytes) -> list[Any]:
    msgs = s.link.parse(data)
    for m in msgs:
        s.server._handle(s.link, m)
    s.link.out.clear()  # replies are not the point (and the sink is never read)
    return msgs


@FUZZ
@given(st.binary(max_size=4096))
def test_arbitrary_bytes_never_raise_in_either_parser(sitl: Sitl, data: bytes) -> None:
    before = _vehicle_state(sitl)
    _feed(sitl, data)
    assert _vehicle_state(sitl) == before
    link = MavlinkLink(Endpoint("udpin", "127.0.0.1", 0), 1, 191)
    try:
        out: list[Any] = []
        link._parse(data, ("127.0.0.1", 9), 0.0, out)
        assert link.rx_datagrams == 1 and link.bad_datagrams in (0, 1)
        assert link.rx_messages == len(out)
    finally:
        link.close()


@FUZZ
@given(SEEDS)
def test_vehicle_fuzz_changes_nothing(sitl: Sitl, seed: int) -> None:
    stream = FuzzStream(FuzzConfig(Receiver.VEHICLE, seed=seed, malformed_setpoints=False))
    errors0 = sitl.link.rx_errors
    before = _vehicle_state(sitl)
    parsed = 0
    for d in stream.take(DATAGRAMS_PER_EXAMPLE):
        parsed += len(_feed(sitl, d.data))
        assert _vehicle_state(sitl) == before, d
    assert sitl.link.rx_errors > errors0 or parsed > 0


@FUZZ
@given(SEEDS)
def test_malformed_setpoints_only_hold(sitl: Sitl, seed: int) -> None:
    """Malformed GUIDED targets make the vehicle hold (ArduCopter's answer): mode, arming, parameters, streams and
    missions still never change."""
    stream = FuzzStream(FuzzConfig(Receiver.VEHICLE, seed=seed))
    before = _vehicle_modes(sitl)
    for d in stream.take(DATAGRAMS_PER_EXAMPLE):
        _feed(sitl, d.data)
        assert _vehicle_modes(sitl) == before, d


COMMANDS = (
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
    mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0, 65535,
)  # fmt: skip


@FUZZ
@given(
    st.sampled_from(COMMANDS),
    st.lists(FLOATS, min_size=7, max_size=7),
    st.integers(0, 255),
    st.lists(FLOATS, min_size=11, max_size=11),
    st.integers(0, 0xFFFF),
    st.integers(0, 255),
    FLOATS,
)
def test_arbitrary_fields_never_raise_in_the_vehicle(
    command: int, params: list[float], frame: int, sp: list[float], mask: int, param_idx: int, value: float
) -> None:
    """Any value in the fields the SITL reads (valid ones included, so the state may change): no exception."""
    s = _flying_sitl()
    try:
        cl = {"target_system": 1, "command": command, **{f"param{i + 1}": v for i, v in enumerate(params)}}
        ci = {"target_system": 1, "command": command, "frame": frame, "z": params[6],
              **{f"param{i + 1}": v for i, v in enumerate(params[:4])}}
        tgt = {"target_system": 1, "coordinate_frame": frame, "type_mask": mask,
               **dict(zip(fuzz.SPEED_FIELDS, sp, strict=True))}
        name = P.PARAMS[param_idx % len(P.PARAMS)].name.encode()
        frames = [
            fuzz.encode(mavlink.MAVLink_command_long_message, cl, 0, 255, 190),
            fuzz.encode(mavlink.MAVLink_command_int_message, ci, 1, 255, 190),
            fuzz.encode(mavlink.MAVLink_set_position_target_local_ned_message, tgt, 2, 255, 190),
            fuzz.encode(mavlink.MAVLink_param_set_message, {"target_system": 1, "param_id": name,
                                                             "param_value": value, "param_type": 9}, 3, 255, 190),
            fuzz.encode(mavlink.MAVLink_mission_count_message, {"target_system": 1, "count": mask}, 4, 255, 190),
            fuzz.encode(mavlink.MAVLink_mission_item_message, {"target_system": 1, "x": value, "y": sp[1]}, 5, 255,
                        190),
        ]  # fmt: skip
        for f in frames:
            assert len(_feed(s, f)) == 1
        c = s.server.copter
        now = s.server.now_us
        for _ in range(50):  # and the physics goes on after whatever was accepted
            c.step(now)
            now += c.tick_us
        assert all(math.isfinite(v) for v in c.vehicle.plant.state)
    finally:
        s.server.close()
        s.sink.close()


# ------------------------------------------------------------------ the companion's input, in process
@dataclass
class Companion:
    daemon: CompanionDaemon
    link: MavlinkLink
    ap: socket.socket
    """The autopilot's socket (the address the daemon trusts)."""
    stranger: socket.socket

    def send(self, sock: socket.socket, data: bytes) -> None:
        sock.sendto(data, ("127.0.0.1", self.link.local_port))

    def pump(self) -> int:
        n = 0
        for _ in range(3):
            msgs = self.daemon._receive(0.0)
            for m in msgs:
                self.daemon._dispatch(m)
            n += len(msgs)
        return n


_OPTS = DaemonOptions(vehicle="paper_case1", quiet=True)
_PLAN = replace(build_plan(_OPTS), land_time_s=math.inf)  # the mission never ends while we fuzz it


def _good_frame(enc: Any, ms: int) -> list[bytes]:
    armed = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    msgs = [
        mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, armed,
                                          mavlink.COPTER_MODE_GUIDED, mavlink.MAV_STATE_ACTIVE, 3),
        mavlink.MAVLink_attitude_message(ms, 0, 0, 0, 0, 0, 0),
        mavlink.MAVLink_local_position_ned_message(ms, 0, 0, -10, 0, 0, 0),
        mavlink.MAVLink_highres_imu_message(ms * 1000, 0, 0, -9.81, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 63),
        mavlink.MAVLink_attitude_target_message(ms, 0, [1, 0, 0, 0], 0, 0, 0, 0.5),
        mavlink.MAVLink_extended_sys_state_message(0, mavlink.MAV_LANDED_STATE_IN_AIR),
        mavlink.MAVLink_system_time_message(0, ms),
    ]  # fmt: skip
    return [m.pack(enc) for m in msgs]


def _companion_in_flight() -> Companion:
    """A daemon in its mission phase, trusting ``ap`` (1/1), one frame flown."""
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ap.bind(("127.0.0.1", 0))
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind(("127.0.0.1", 0))
    link = MavlinkLink(Endpoint("udpin", "127.0.0.1", 0), 1, 191)
    d = CompanionDaemon(_OPTS, _PLAN, link, JsonlLog(None), console=io.StringIO())
    d.ap, d.ap_addr, d.phase, d.t0_ms = AP_IDS, ap.getsockname(), Phase.MISSION, 0
    d.pipeline.mission_t0_s = 0.0
    d.armed, d.mode, d.lockstep, d.seen_guided = True, mavlink.COPTER_MODE_GUIDED, True, True
    link.peer = ap.getsockname()
    comp = Companion(d, link, ap, stranger)
    for data in _good_frame(mavlink.MAVLink(None, *AP_IDS), FRAME_MS):
        comp.send(ap, data)
    comp.pump()
    assert d.frames == 1 and d.targets_sent == 1 and d.exit_code is None
    return comp


def _close(c: Companion) -> None:
    for s in (c.ap, c.stranger):
        s.close()
    c.link.close()


@pytest.fixture(scope="module")
def companion() -> Iterator[Companion]:
    c = _companion_in_flight()
    yield c
    _close(c)


def _companion_state(c: Companion) -> tuple:
    d = c.daemon
    return (
        d.phase, d.law_name, d.armed, d.mode, d.lockstep, d.hold_pos, d.exit_code, c.link.peer, d.ap, d.ap_addr,
        {k: id(v) for k, v in d.latest.items()}, d.watch.last_heartbeat_s, d.last_frame_ms, d.frames,
        d.thrust_max_n, d.divergence.tripped,
    )  # fmt: skip


@FUZZ
@given(SEEDS)
def test_companion_ignores_everything_from_another_address(companion: Companion, seed: int) -> None:
    stream = FuzzStream(FuzzConfig(Receiver.COMPANION, seed=seed))
    before = _companion_state(companion)
    ignored0 = companion.daemon.spoofed_messages + companion.daemon.foreign_messages
    got = 0
    for d in stream.take(DATAGRAMS_PER_EXAMPLE):
        companion.send(companion.stranger, d.data)
        got += companion.pump()
        assert _companion_state(companion) == before, d
    assert companion.daemon.spoofed_messages + companion.daemon.foreign_messages == ignored0 + got


@FUZZ
@given(SEEDS)
def test_companion_never_raises_on_its_autopilots_garbage(seed: int) -> None:
    """The same streams from the trusted address: the daemon may react (a spoofed disarm is then real), but no
    message makes it raise."""
    stream = FuzzStream(FuzzConfig(Receiver.COMPANION, seed=seed))
    c = _companion_in_flight()
    try:
        for d in stream.take(DATAGRAMS_PER_EXAMPLE):
            c.send(c.ap, d.data)
            c.pump()
            if c.daemon.exit_code is not None or c.daemon.phase not in (Phase.MISSION, Phase.HOLD):
                break
        assert c.daemon.exit_code in (None, 5, 6)  # never EXIT_ERROR (5, 6: a fuzzed disarm or mode is real here)
    finally:
        _close(c)


@FUZZ
@given(st.lists(FLOATS, min_size=13, max_size=13))
def test_companion_drops_non_finite_telemetry(values: list[float]) -> None:
    c = _companion_in_flight()
    try:
        enc = mavlink.MAVLink(None, *AP_IDS)
        ms = FRAME_MS + 10
        att = mavlink.MAVLink_attitude_message(ms, *values[0:6])
        lp = mavlink.MAVLink_local_position_ned_message(ms, *values[6:12])
        at = mavlink.MAVLink_attitude_target_message(ms, 0, [1, 0, 0, 0], 0, 0, 0, values[12])
        for m in (att, lp, at, mavlink.MAVLink_system_time_message(0, ms)):
            c.send(c.ap, m.pack(enc))
        c.pump()
        d = c.daemon
        assert d.exit_code is None and d.frames == 2
        finite = [all(math.isfinite(v) for v in vs) for vs in (values[0:6], values[6:12], values[12:13])]
        assert d.non_finite_samples == finite.count(False)
        for name, ok in zip(("ATTITUDE", "LOCAL_POSITION_NED", "ATTITUDE_TARGET"), finite, strict=True):
            assert (d.latest[name].time_boot_ms == ms) == ok
    finally:
        _close(c)


# ------------------------------------------------------------------ a real SITL process
def _summary_counts(text: str) -> dict[str, int]:
    out = {}
    for key in ("bad datagrams", "bad messages", "rejected targets"):
        m = re.search(rf"{key} (\d+)", text)
        assert m is not None, text
        out[key] = int(m.group(1))
    return out


def test_real_sitl_survives_fuzz_while_a_client_holds_guided(tmp_path: Any) -> None:
    listen = free_udp_port()
    with MavClient() as client:
        sitl = subprocess.Popen(
            [sys.executable, "-m", "sitl", "--out", f"udpout:127.0.0.1:{client.sock.getsockname()[1]}",
             "--listen", f"udpin:127.0.0.1:{listen}"],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        try:
            assert client.wait_heartbeat(STARTUP_TIMEOUT_S) is not None
            for mid in (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE):
                assert client.set_message_interval(mid, 10.0) == mavlink.MAV_RESULT_ACCEPTED
            assert client.set_mode(mavlink.COPTER_MODE_GUIDED) == mavlink.MAV_RESULT_ACCEPTED
            assert client.arm() == mavlink.MAV_RESULT_ACCEPTED
            assert client.takeoff(HOVER_ALT_M) == mavlink.MAV_RESULT_ACCEPTED
            st_ok = client.recv_match(
                "EXTENDED_SYS_STATE", lambda m: m.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR, 15.0
            )
            assert st_ok is not None
            hold = (0.0, 0.0, -HOVER_ALT_M)
            # mostly the --listen port; every fifth to the client's link (a connected socket: the kernel drops them)
            targets = [("127.0.0.1", listen)] * 4 + [client.peer]
            stream = FuzzStream(FuzzConfig(Receiver.VEHICLE, seed=2024))
            heartbeats: list[float] = []
            """The SITL's boot time (s) at each HEARTBEAT: its 1 Hz is on its own clock, not the wall's."""
            boot_s: float | None = None
            last: dict[str, Any] = {}
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as fz:
                t0 = time.monotonic()
                sent = 0
                next_target = t0
                while sent < PROCESS_DATAGRAMS or time.monotonic() - t0 < PROCESS_FUZZ_S:
                    now = time.monotonic()
                    due = min(PROCESS_DATAGRAMS, int((now - t0) / PROCESS_FUZZ_S * PROCESS_DATAGRAMS) + 1)
                    while sent < due:
                        fz.sendto(stream.next().data, targets[sent % len(targets)])
                        sent += 1
                    if now >= next_target:  # the client's own hold, at 10 Hz
                        client.position_target(0, MASK_POS, hold)
                        next_target += 0.1
                    for m in client.poll(0.002):
                        if getattr(m, "time_boot_ms", None) is not None:
                            boot_s = m.time_boot_ms / MS_PER_S
                        if m.get_type() == "HEARTBEAT" and boot_s is not None:
                            heartbeats.append(boot_s)
                        last[m.get_type()] = m
            assert sitl.poll() is None  # alive
            # every second of the SITL's time a HEARTBEAT, through the fuzz (boot time: a loaded machine slows the
            # SITL's clock against the wall, not its heartbeat against its clock)
            gaps = [b - a for a, b in zip(heartbeats, heartbeats[1:], strict=False)]
            span = heartbeats[-1] - heartbeats[0] if heartbeats else 0.0
            assert len(heartbeats) >= max(3, math.floor(span)) and max(gaps) < 1.6, gaps
            hb = last["HEARTBEAT"]
            assert hb.custom_mode == mavlink.COPTER_MODE_GUIDED and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            lp = client.recv_match("LOCAL_POSITION_NED", timeout_s=2.0)
            assert lp is not None and abs(lp.z - hold[2]) < 0.5 and math.hypot(lp.x, lp.y) < 0.5
            for name, want in (("WPNAV_SPEED_UP", 250.0), ("SIM_PLD_MASS", None)):
                client.send(mavlink.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
                pv = client.recv_match("PARAM_VALUE", lambda m, n=name: m.param_id == n, 2.0)
                assert pv is not None
                if want is not None:
                    assert pv.param_value == want
                else:
                    assert pv.param_value == pytest.approx(load_scenario("case1").plant.payload.mass_kg)
        finally:
            sitl.terminate()
            out, _ = sitl.communicate(timeout=10)
    assert sitl.returncode == 0, out
    counts = _summary_counts(out)
    assert counts["bad datagrams"] > PROCESS_DATAGRAMS // 3
    assert counts["bad messages"] > 0 and counts["rejected targets"] > 0
