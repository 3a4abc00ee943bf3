"""MAVLink 2 signing (``--signing-key``): key files, the signer/verifier against pymavlink's own signing, the SITL
with a key against a legitimate signed client and rogue senders on the same ports, the companion with a key.
"""

from __future__ import annotations

import hashlib
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from conftest import ROOT, SHORT_MISSION, free_udp_port

from flightcore.wire import mavlink as M
from flightcore.wire.framing import PayloadPacker
from flightcore.wire.signing import (
    NEW_STREAM_MAX_AGE_TICKS,
    Signer,
    SigningKeyError,
    Verdict,
    Verifier,
    load_key,
    parse_key,
    ticks_now,
)
from labtools.client import MASK_POS, MavClient
from mission.fly import child_env, stop_process
from sitl.mav.links import Link, Security

KEY_HEX = "00112233445566778899aabbccddeeff" * 2
KEY = bytes.fromhex(KEY_HEX)
WRONG_KEY = hashlib.sha256(b"not the key").digest()
ACCEPTED = M.MAV_RESULT_ACCEPTED
ALT_M = 5.0
NO_ACK_S = 0.3
"""How long a rogue waits for a COMMAND_ACK that must not come (wall)."""
"""Take off to 3 m, hold 2 s, land."""
FLIGHT_TIMEOUT_S = 60.0


def _key_file(tmp: Path, key: bytes = KEY, name: str = "key") -> Path:
    """A key file only its owner may read (as ``load_key`` requires)."""
    path = tmp / name
    path.write_text(key.hex() + "\n")
    path.chmod(0o600)
    return path


def _pymavlink_signer(key: bytes, link_id: int, system: int = 255, component: int = 190) -> Any:
    mav = M.MAVLink(None, system, component)
    s = mav.signing
    s.secret_key, s.sign_outgoing, s.link_id, s.timestamp = key, True, link_id, ticks_now()
    return mav


def _pack(mav: Any, msg: Any) -> bytes:
    buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) & 0xFF
    return buf


# ------------------------------------------------------------------ key files, signer, verifier
def test_key_file_forms_and_errors(tmp_path: Path) -> None:
    assert parse_key(f"  {KEY_HEX}\n".encode()) == KEY
    assert parse_key(KEY) == KEY
    assert parse_key(b"correct horse\n") == hashlib.sha256(b"correct horse").digest()  # MAVProxy's passphrase
    for data, why in ((b"", "empty"), (b"\n\n", "empty"), (b"\xff\x00\x01", "not 32 raw bytes")):
        with pytest.raises(SigningKeyError, match=why):
            parse_key(data)
    with pytest.raises(SigningKeyError, match=str(tmp_path / "missing")):
        load_key(tmp_path / "missing")


@pytest.mark.parametrize("module", ["sitl", "companion"])
def test_bad_key_file_is_a_usage_error_with_one_line(module: str, tmp_path: Path) -> None:
    empty = tmp_path / "empty.key"
    empty.write_text("")
    empty.chmod(0o600)
    for path in (tmp_path / "missing.key", empty):
        r = subprocess.run(
            [sys.executable, "-m", module, "--signing-key", str(path)],
            cwd=ROOT, capture_output=True, text=True, timeout=60, env=child_env(),
        )  # fmt: skip
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1 and str(path) in lines[0], r.stderr


def test_verifier_accepts_pymavlink_signatures_and_refuses_the_rest() -> None:
    signer = Signer(KEY)
    v = Verifier(signer, frozenset({M.MAVLINK_MSG_ID_HEARTBEAT}))
    mav = _pymavlink_signer(KEY, link_id=2)
    cmd = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    first = _pack(mav, cmd)
    assert v.check(first, cmd.id) == Verdict.SIGNED
    assert v.check(_pack(mav, cmd), cmd.id) == Verdict.SIGNED
    assert v.check(first, cmd.id) == Verdict.REPLAY  # the same bytes again, from anywhere
    tampered = bytearray(_pack(mav, cmd))
    tampered[14] ^= 0x01  # a payload byte
    assert v.check(tampered, cmd.id) == Verdict.BAD_SIGNATURE
    assert v.check(_pack(_pymavlink_signer(WRONG_KEY, 2), cmd), cmd.id) == Verdict.BAD_SIGNATURE
    assert v.check(_pack(M.MAVLink(None, 255, 190), cmd), cmd.id) == Verdict.UNSIGNED
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    assert v.check(_pack(M.MAVLink(None, 255, 190), hb), hb.id) == Verdict.UNSIGNED_ALLOWED
    stale = _pymavlink_signer(KEY, link_id=3)
    stale.signing.timestamp = signer.current() - 2 * NEW_STREAM_MAX_AGE_TICKS  # a new stream two minutes old
    assert v.check(_pack(stale, cmd), cmd.id) == Verdict.OLD_STREAM
    assert v.counts[Verdict.SIGNED] == 2 and v.rejected == 5
    assert "replayed 1" in v.summary() and "bad signature 2" in v.summary()


def test_sitl_links_sign_both_packing_paths_as_pymavlink_checks() -> None:
    """Fast-packed telemetry and pymavlink-packed messages both carry a signature pymavlink accepts."""
    signer = Signer(KEY)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    link = Link(sock, ("127.0.0.1", 9), "test", None, Security(signer, Verifier(signer)), link_id=7)
    parser = M.MAVLink(None, 0, 0)
    parser.signing.secret_key = KEY
    try:
        link.queue(PayloadPacker(M.MAVLink_attitude_message)(123, 0.1, -0.2, 3.0, 0.0, 0.5, -0.25))
        link.queue(M.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, b"hello", 0, 0))
        link.queue(PayloadPacker(M.MAVLink_system_time_message)(1_704_067_200_000_000, 0))
        msgs = parser.parse_buffer(bytes(link.out))
    finally:
        sock.close()
    assert [m.get_type() for m in msgs] == ["ATTITUDE", "STATUSTEXT", "SYSTEM_TIME"]
    assert all(m.get_signed() and m._link_id == 7 for m in msgs)
    assert parser.signing.goodsig_count == 3 and parser.signing.badsig_count == 0


# ------------------------------------------------------------------ the SITL with a key, rogues on its ports
class RecordingClient(MavClient):
    """A signed pymavlink client that keeps every packet it sends (what an eavesdropper could capture)."""

    def __init__(self, key: bytes, link_id: int, **kw: Any) -> None:
        super().__init__(**kw)
        s = self.mav.signing
        s.secret_key, s.sign_outgoing, s.link_id, s.timestamp = key, True, link_id, ticks_now()
        self.parser.signing.secret_key = key  # everything the SITL sends must pass pymavlink's check
        self.sent: list[bytes] = []

    def send(self, msg: Any) -> None:
        if self.peer is None:
            raise RuntimeError("no peer")
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        self.sent.append(buf)
        self.sock.sendto(buf, self.peer)


def _rogue_attempts(rogue: MavClient) -> int:
    """Everything a rogue would like to do; returns the packets sent. None of it may be acknowledged."""
    before = rogue.mav.seq
    assert rogue.set_mode(M.COPTER_MODE_LAND, timeout_s=NO_ACK_S) is None
    assert rogue.arm(False, force=True, timeout_s=NO_ACK_S) is None
    assert rogue.command(M.MAV_CMD_NAV_LAND, timeout_s=NO_ACK_S) is None
    rogue.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, M.COPTER_MODE_BRAKE))
    rogue.position_target(0, MASK_POS, (0.0, 0.0, -20.0))
    rogue.send(M.MAVLink_param_set_message(1, 1, b"SIM_PLD_MASS", 2.0, M.MAV_PARAM_TYPE_REAL32))
    assert rogue.recv_match(("COMMAND_ACK", "PARAM_VALUE"), timeout_s=NO_ACK_S) is None
    return (rogue.mav.seq - before) & 0xFF


def _state(c: MavClient) -> tuple[int, bool, tuple[float, float, float]]:
    """Mode, armed and held target (NED) from the messages that arrive next."""
    c.poll(0.0)
    c.latest.clear()
    hb = c.recv_match("HEARTBEAT", timeout_s=3)
    tgt = c.recv_match("POSITION_TARGET_LOCAL_NED", timeout_s=3)
    assert hb is not None and tgt is not None
    return hb.custom_mode, bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED), (tgt.x, tgt.y, tgt.z)


def _state_once_on(c: MavClient, pos_ned: tuple[float, float, float], reads: int = 30):
    """``_state`` once the held target has reached ``pos_ned``: a jump of more than the envelope's step is
    followed at bounded speed (docs/sitl.md "Flight envelope"), not taken at once."""
    s = _state(c)
    for _ in range(reads):
        if s[2] == pytest.approx(pos_ned, abs=1e-6):
            break
        s = _state(c)
    return s


def _summary_counts(out: str) -> dict[str, int]:
    m = re.search(r"signing: (\d+) signed, (\d+) unsigned allowed; rejected (\d+) \(([^)]*)\)", out)
    assert m is not None, out
    counts = {"signed": int(m[1]), "unsigned allowed": int(m[2]), "rejected": int(m[3])}
    for part in m[4].split(", "):
        if part != "none":
            name, _, n = part.rpartition(" ")
            counts[name] = int(n)
    return counts


def test_sitl_obeys_only_the_key(start_sitl, tmp_path: Path) -> None:
    listen, watch_port = free_udp_port(), free_udp_port()
    sitl = start_sitl(
        "--speedup", "5", "--listen", f"udpin:127.0.0.1:{listen}", "--out", f"udpout:127.0.0.1:{watch_port}",
        "--signing-key", str(_key_file(tmp_path)),
    )  # fmt: skip
    addr = ("127.0.0.1", listen)
    with (
        RecordingClient(KEY, link_id=1, peer=addr) as good,
        MavClient(watch_port) as watch,
        MavClient(0, peer=addr) as unsigned,
        RecordingClient(WRONG_KEY, link_id=1, peer=addr) as forger,
        MavClient(0, peer=addr) as monitor,
    ):
        forger.parser.signing.secret_key = None  # it cannot check what it hears
        assert watch.wait_heartbeat(10) is not None
        good.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        hb = good.wait_heartbeat(5)
        assert hb is not None and hb.get_signed()
        for mid in (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED):
            assert good.set_message_interval(mid, 20) == ACCEPTED
        assert good.set_mode(M.COPTER_MODE_BRAKE) == ACCEPTED  # to be replayed later
        assert (good.set_mode(M.COPTER_MODE_GUIDED), good.arm(), good.takeoff(ALT_M)) == (ACCEPTED,) * 3
        in_air = good.recv_match("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_IN_AIR, 20)
        assert in_air is not None
        good.position_target(0, MASK_POS, (3.0, 0.0, -ALT_M))  # to be replayed later
        good.position_target(0, MASK_POS, (1.0, 1.0, -ALT_M))
        before = _state_once_on(good, (1.0, 1.0, -ALT_M))
        assert before == (M.COPTER_MODE_GUIDED, True, pytest.approx((1.0, 1.0, -ALT_M)))

        # rogues on the port the legitimate client uses (and on the --out link's own port)
        n_unsigned = _rogue_attempts(unsigned)
        assert unsigned.poll(0.5) == []  # refused packets never make a --listen peer a link
        n_forged = _rogue_attempts(forger)
        to_out_link = MavClient(0, peer=watch.peer)  # the --out socket is connected: the kernel drops these
        _rogue_attempts(to_out_link)
        to_out_link.close()
        replay = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        captured = list(good.sent)
        for buf in captured:  # BRAKE, arming, take-off, the first target... all captured signed packets
            replay.sendto(buf, addr)
        replay.close()
        time.sleep(0.3)
        assert _state(good) == before
        monitor.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        assert monitor.poll(1.0) == []  # an unsigned HEARTBEAT is allowed, but makes no link: nothing to relay
        n_unsigned += _rogue_attempts(monitor)
        assert _state(good) == before
        warn = good.recv_match("STATUSTEXT", lambda m: m.text.startswith("Signing: "), 5)
        assert warn is not None and "rejected" in warn.text
        good.send(M.MAVLink_param_request_read_message(1, 1, b"SIM_PLD_MASS", -1))
        mass = good.recv_match("PARAM_VALUE", lambda m: m.param_id == "SIM_PLD_MASS", 3)
        assert mass is not None and mass.param_value == pytest.approx(0.44)
        assert good.command(M.MAV_CMD_NAV_LAND) == ACCEPTED  # the key holder is still obeyed
        assert good.recv_match("HEARTBEAT", lambda m: m.custom_mode == M.COPTER_MODE_LAND, 3) is not None
        n_good = len(good.sent)
    sitl.send_signal(signal.SIGTERM)
    out, _ = sitl.communicate(timeout=10)
    assert sitl.returncode == 0
    counts = _summary_counts(out)
    assert counts["unsigned"] == n_unsigned and counts["bad signature"] == n_forged, (counts, out)
    assert counts["replayed"] == len(captured) and counts["signed"] == n_good, (counts, out)
    assert counts["unsigned allowed"] == 1 and counts["rejected"] == n_unsigned + n_forged + len(captured)
    print(f"refused: {n_unsigned} unsigned, {n_forged} forged, {len(captured)} replayed; {n_good} signed obeyed")


# ------------------------------------------------------------------ the companion with a key
def _start(tmp: Path, name: str, *args: str) -> subprocess.Popen:
    out = open(tmp / f"{name}.out", "w")  # noqa: SIM115 - the child owns it
    p = subprocess.Popen([sys.executable, "-m", *args], cwd=ROOT, env=child_env(), stdout=out, stderr=subprocess.STDOUT)
    out.close()
    return p


def _wait_output(path: Path, text: str, p: subprocess.Popen, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while text not in path.read_text():
        assert time.monotonic() < deadline and p.poll() is None, path.read_text()
        time.sleep(0.05)



def test_companion_with_the_key_flies_the_sitl_with_the_key(tmp_path: Path) -> None:
    port, listen = free_udp_port(), free_udp_port()
    key = _key_file(tmp_path)
    mission = tmp_path / "short.waypoints"
    mission.write_text(SHORT_MISSION)
    truth = tmp_path / "truth.csv"
    procs = [
        _start(tmp_path, "companion", "companion", f"udpin:127.0.0.1:{port}", "--mission", str(mission), "--quiet",
               "--vehicle", "paper_case1", "--exit-on-link-loss", "--signing-key", str(key)),
        _start(tmp_path, "sitl", "sitl", "--lockstep", "--out", f"udpout:127.0.0.1:{port}", "--listen",
               f"udpin:127.0.0.1:{listen}", "--truth-log", str(truth), "--signing-key", str(key)),
    ]  # fmt: skip
    try:
        deadline = time.monotonic() + FLIGHT_TIMEOUT_S
        _wait_output(tmp_path / "sitl.out", "links", procs[1])  # bound: what the rogue sends arrives
        rogue = MavClient(0, peer=("127.0.0.1", listen))
        sent = 0
        while procs[0].poll() is None and time.monotonic() < deadline:  # a pilot takeover would end it with 5
            rogue.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, M.COPTER_MODE_BRAKE))
            rogue.send(M.MAVLink_named_value_float_message(0, b"LOCKSTEP", 0.0))
            sent += 2
            time.sleep(0.2)
        rogue.close()
        assert procs[0].wait(1) == 0, (tmp_path / "companion.out").read_text()
        time.sleep(0.3)  # the SITL reads what is still queued
    finally:
        for p in procs:
            stop_process(p)
    comp_out = (tmp_path / "companion.out").read_text()
    sitl_out = (tmp_path / "sitl.out").read_text()
    m = re.search(r"signing: (\d+) signed, \d+ unsigned allowed; rejected (\d+)", comp_out)
    assert m is not None and int(m[1]) > 500 and int(m[2]) == 0, comp_out  # every frame signed, none refused
    counts = _summary_counts(sitl_out)
    assert counts["signed"] > 500 and counts["unsigned"] == sent, sitl_out
    z = [float(line.split(",")[4]) for line in truth.read_text().splitlines()[1:]]
    assert max(z) == pytest.approx(3.0, abs=0.1) and z[-1] < 0.06


def test_companion_with_a_key_ignores_unsigned_telemetry(tmp_path: Path) -> None:
    port = free_udp_port()
    sitl = _start(tmp_path, "sitl", "sitl", "--speedup", "5", "--out", f"udpout:127.0.0.1:{port}")
    comp = _start(tmp_path, "companion", "companion", f"udpin:127.0.0.1:{port}", "--signing-key",
                  str(_key_file(tmp_path)), "--vehicle", "paper_case1")  # fmt: skip
    try:
        _wait_output(tmp_path / "companion.out", "waiting for an autopilot", comp)
        time.sleep(1.5)  # 7.5 s of an unsigned autopilot's heartbeats: never taken for the autopilot
        assert comp.poll() is None
        comp.send_signal(signal.SIGTERM)
        assert comp.wait(10) == 0
    finally:
        stop_process(comp)
        stop_process(sitl)
    out = (tmp_path / "companion.out").read_text()
    m = re.search(r"signing: 0 signed, 0 unsigned allowed; rejected (\d+) \(unsigned (\d+)\)", out)
    assert m is not None and int(m[1]) == int(m[2]) >= 3, out
    assert "GUIDED" not in (tmp_path / "sitl.out").read_text()
