"""Signing that survives restarts and relays (issue 14), over real UDP between real processes: a packet captured
before a restart stays refused after it, a peer without the key never becomes a link or the companion's
autopilot, a key file others can read is refused, and a host that does not resolve is named at once.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from conftest import ROOT, SHORT_MISSION, free_udp_port
from test_security import KEY, RecordingClient, _key_file, _start, _summary_counts, _wait_output

from flightcore.wire import mavlink as M
from flightcore.wire.signing import SIGNATURE_BLOCK_BYTES, Signer, Verdict, Verifier, signature_link_id, ticks_now
from flightcore.wire.signing_state import SigningStateError, TimestampStore, default_state_path
from labtools.client import MavClient
from mission.fly import child_env, stop_process

ACCEPTED = M.MAV_RESULT_ACCEPTED
START_S = 30.0
"""Generous wall-clock bound for a process to start (two shared cores)."""
QUIET_S = 1.0
"""How long we listen for something that must not come (wall)."""
RUN_TIMEOUT_S = 30.0
UNRESOLVABLE = "nohost.invalid"
"""RFC 6761: names under .invalid never resolve."""


def _timestamp(packet: bytes) -> int:
    """The signing timestamp of a signed MAVLink 2 packet."""
    at = len(packet) - SIGNATURE_BLOCK_BYTES + 1
    return int.from_bytes(packet[at : at + 6], "little")


def _saved(path: Path) -> int:
    try:
        return int(json.loads(path.read_text())["timestamp"])
    except (OSError, ValueError, KeyError):
        return -1


def _heartbeat_after(watch: MavClient, timeout_s: float = 5.0) -> Any:
    """The next HEARTBEAT, after dropping what had already arrived."""
    watch.poll(0.0)
    hb = watch.wait_heartbeat(timeout_s)
    assert hb is not None
    return hb


def _armed(hb: Any) -> bool:
    return bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


# ------------------------------------------------------------------ 1. replay after a restart
@pytest.mark.parametrize("stop", ["SIGTERM", "SIGKILL"])
def test_replay_after_sitl_restart_is_refused(stop: str, tmp_path: Path) -> None:
    key = _key_file(tmp_path)
    listen, watch_port = free_udp_port(), free_udp_port()
    args = ("sitl", "--speedup", "5", "--listen", f"udpin:127.0.0.1:{listen}", "--out",
            f"udpout:127.0.0.1:{watch_port}", "--signing-key", str(key))  # fmt: skip
    addr = ("127.0.0.1", listen)
    state = default_state_path(key, "sitl")  # the default: a restart with the same key file finds it
    procs: list[subprocess.Popen] = []
    with MavClient(watch_port) as watch, RecordingClient(KEY, link_id=1, peer=addr) as good:
        try:
            procs.append(_start(tmp_path, "sitl1", *args))
            assert watch.wait_heartbeat(START_S) is not None
            assert (good.set_mode(M.COPTER_MODE_GUIDED), good.arm()) == (ACCEPTED, ACCEPTED)
            hb = _heartbeat_after(watch)
            assert hb.custom_mode == M.COPTER_MODE_GUIDED and _armed(hb)
            captured = list(good.sent)
            if stop == "SIGKILL":  # no exit save: the periodic one (at most a second late) must have happened
                deadline = time.monotonic() + RUN_TIMEOUT_S
                while _saved(state) < max(map(_timestamp, captured)):
                    assert time.monotonic() < deadline, state.read_text()
                    time.sleep(0.1)
                procs[0].kill()
                procs[0].wait()
            else:
                assert stop_process(procs[0]) == 0

            procs.append(_start(tmp_path, "sitl2", *args))
            assert watch.recv_match("HEARTBEAT", lambda m: not _armed(m), START_S) is not None  # the new one
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as replay:
                replay.bind(("127.0.0.1", 0))
                for buf in captured:  # the legitimate client's GUIDED and arm, seconds old
                    replay.sendto(buf, addr)
                replay.settimeout(QUIET_S)
                with pytest.raises(TimeoutError):
                    replay.recvfrom(65535)  # no COMMAND_ACK, no telemetry: it never became a link
            hb = _heartbeat_after(watch)
            assert hb.custom_mode != M.COPTER_MODE_GUIDED and not _armed(hb), "a replayed command was obeyed"
            assert good.set_mode(M.COPTER_MODE_GUIDED) == ACCEPTED  # the key holder, with new timestamps, is
            assert _heartbeat_after(watch).custom_mode == M.COPTER_MODE_GUIDED
            n_good = len(good.sent) - len(captured)
            assert stop_process(procs[1]) == 0
        finally:
            for p in procs:
                stop_process(p)
    counts = _summary_counts((tmp_path / "sitl2.out").read_text())
    assert counts["before restart"] == len(captured) and counts["signed"] == n_good, counts
    assert _saved(state) >= max(map(_timestamp, good.sent))
    print(f"{stop}: {len(captured)} captured packets replayed after the restart, {counts['before restart']} refused "
          f"as before restart; {n_good} new signed packets obeyed")


# ------------------------------------------------------------------ 2. a keyless relay
class Relay:
    """A peer without the key: what it gets from the SITL it keeps (and may forward to the companion)."""

    def __init__(self, port: int = 0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.setblocking(False)
        self.got: list[tuple[bytes, tuple[str, int]]] = []

    def drain(self) -> list[tuple[bytes, tuple[str, int]]]:
        new = []
        while True:
            try:
                new.append(self.sock.recvfrom(65535))
            except BlockingIOError:
                break
        self.got.extend(new)
        return new

    def close(self) -> None:
        self.sock.close()


def _unsigned_heartbeat() -> bytes:
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(
        M.MAVLink(None, 255, 190))


def _companion(tmp: Path, port: int, key: Path, *extra: str) -> subprocess.Popen:
    mission = tmp / "short.waypoints"
    mission.write_text(SHORT_MISSION)
    return _start(tmp, "companion", "companion", f"udpin:127.0.0.1:{port}", "--mission", str(mission),
                  "--vehicle", "paper_case1", "--signing-key", str(key), "--signing-state",
                  str(tmp / "companion.state"), "--log", str(tmp / "companion.jsonl"), *extra)  # fmt: skip


def test_keyless_relay_is_never_the_companions_autopilot_at_start(tmp_path: Path) -> None:
    """The relay sends unsigned HEARTBEATs to the SITL's --listen port and forwards what it gets to the companion,
    which hears the SITL only through it: the SITL must give it nothing, so the companion adopts nobody."""
    key = _key_file(tmp_path)
    listen, comp_port = free_udp_port(), free_udp_port()
    relay = Relay()
    comp = _companion(tmp_path, comp_port, key)
    sitl = _start(tmp_path, "sitl", "sitl", "--speedup", "5", "--listen", f"udpin:127.0.0.1:{listen}", "--out",
                  f"udpout:127.0.0.1:{free_udp_port()}", "--signing-key", str(key))  # fmt: skip
    from_sitl = from_comp = 0
    try:
        _wait_output(tmp_path / "companion.out", "waiting for an autopilot", comp, START_S)
        _wait_output(tmp_path / "sitl.out", "links", sitl, START_S)
        hb = _unsigned_heartbeat()
        for _ in range(round(2 * QUIET_S / 0.1)):  # 2 s: ten SITL heartbeats at speedup 5
            relay.sock.sendto(hb, ("127.0.0.1", listen))
            time.sleep(0.1)
            for data, src in relay.drain():
                if src == ("127.0.0.1", listen):
                    from_sitl += 1
                    relay.sock.sendto(data, ("127.0.0.1", comp_port))
                else:
                    from_comp += 1
        assert comp.poll() is None and sitl.poll() is None
    finally:
        stop_process(comp)
        stop_process(sitl)
        relay.close()
    assert from_sitl == 0, "the SITL made an unsigned peer a link and streamed to it"
    assert from_comp == 0 and "autopilot 1/1 found" not in (tmp_path / "companion.out").read_text()
    n_hb = _summary_counts((tmp_path / "sitl.out").read_text())["unsigned allowed"]
    assert n_hb >= 1
    print(f"relay at start: {n_hb} unsigned HEARTBEATs to the SITL; got {from_sitl} datagrams from it, "
          f"{from_comp} from the companion")


def test_keyless_relay_never_takes_over_after_link_loss(tmp_path: Path) -> None:
    """The relay owns the SITL's second --out port (a ground-station port nobody else bound) and keeps the
    signed packets it gets there; when the companion has lost its SITL, it sends them to the companion from its
    own address. They are signed and fresh, but for the SITL's other link: never the companion's autopilot."""
    key = _key_file(tmp_path)
    comp_port = free_udp_port()
    relay = Relay()
    relay_port = relay.sock.getsockname()[1]
    comp = _companion(tmp_path, comp_port, key, "--heartbeat-timeout-s", "2", "--rate-hz", "20")
    sitl = _start(tmp_path, "sitl", "sitl", "--speedup", "4", "--out", f"udpout:127.0.0.1:{comp_port}", "--out",
                  f"udpout:127.0.0.1:{relay_port}", "--signing-key", str(key))  # fmt: skip
    parser = M.MAVLink(None, 0, 0)  # no key: the relay reads what it gets, it cannot check or sign it
    heartbeats: list[bytes] = []
    try:
        deadline = time.monotonic() + START_S
        flying = False
        while not flying or len(heartbeats) < 2:  # a few heartbeats of the SITL in GUIDED, armed, in flight
            assert time.monotonic() < deadline and comp.poll() is None, (tmp_path / "companion.out").read_text()
            time.sleep(0.05)
            for data, _src in relay.drain():
                for m in parser.parse_buffer(data) or []:
                    if m.get_type() == "HEARTBEAT" and m.custom_mode == M.COPTER_MODE_GUIDED and _armed(m):
                        flying = True
                        heartbeats.append(m.get_msgbuf())
        assert all(signature_link_id(b) == 1 for b in heartbeats)  # the SITL's second link
        sitl.kill()
        sitl.wait()
        _wait_output(tmp_path / "companion.out", "link lost", comp, START_S)
        relay.drain()
        relay.got.clear()
        for buf in heartbeats:
            relay.sock.sendto(buf, ("127.0.0.1", comp_port))
            time.sleep(0.05)
        time.sleep(QUIET_S)
        relay.drain()
        assert comp.poll() is None
    finally:
        stop_process(comp)
        stop_process(sitl)
        relay.close()
    out = (tmp_path / "companion.out").read_text()
    assert relay.got == [] and "following it" not in out, out
    assert "signing:" in out and "autopilot 1/1 found" in out
    print(f"relay after link loss: {len(heartbeats)} signed HEARTBEATs of the SITL's link 1 sent; the companion "
          f"sent it {len(relay.got)} datagrams")


# ------------------------------------------------------------------ 3. key file permissions
def _run(*args: str) -> subprocess.CompletedProcess:
    try:
        return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True,
                              timeout=RUN_TIMEOUT_S, env=child_env())  # fmt: skip
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"{args[0]} did not exit: {exc.stderr!r}")


@pytest.mark.parametrize("module", ["sitl", "companion"])
def test_key_file_readable_by_others_is_refused(module: str, tmp_path: Path) -> None:
    key = _key_file(tmp_path)
    key.chmod(0o640)
    port = free_udp_port()
    args = (("sitl", "--speedup", "50", "--duration-s", "1", "--out", f"udpout:127.0.0.1:{port}")
            if module == "sitl" else ("companion", f"udpin:127.0.0.1:{port}"))  # fmt: skip
    r = _run(*args, "--signing-key", str(key))
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert str(key) in lines[0] and "0640" in lines[0] and "chmod 600" in lines[0], lines


# ------------------------------------------------------------------ 4. a host that does not resolve
@pytest.mark.parametrize(
    ("args", "option"),
    [
        (("companion", f"udpout:{UNRESOLVABLE}:14540"), "ENDPOINT"),
        (("sitl", "--out", f"udpout:{UNRESOLVABLE}:14540"), "--out"),
        (("sitl", "--out", "udpout:127.0.0.1:9", "--listen", f"udpin:{UNRESOLVABLE}:0"), "--listen"),
        (("sitl", "--out", "udpout:127.0.0.1:9", "--truth-stream", "--truth-out", f"udpout:{UNRESOLVABLE}:1"),
         "--truth-out"),
    ],
)
def test_unresolvable_host_is_named_and_exits(args: tuple[str, ...], option: str) -> None:
    r = _run(*args)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert UNRESOLVABLE in lines[0] and option in lines[0], lines


# ------------------------------------------------------------------ the pieces, without processes
def test_timestamp_store_round_trip_and_bad_files(tmp_path: Path) -> None:
    path = tmp_path / "state"
    now = [0.0]
    store = TimestampStore(path, KEY, "--signing-state", save_period_s=1.0, clock=lambda: now[0])
    assert store.load() == 0 and path.exists()
    store.update(500)
    assert _saved(path) == 0  # the first write (at load) was less than a period ago
    now[0] = 1.0
    store.update(500)
    assert _saved(path) == 500
    store.update(400)
    store.save(700)
    assert _saved(path) == 700 and list(tmp_path.iterdir()) == [path]  # no temporary file left behind
    assert TimestampStore(path, KEY, "--signing-state").load() == 700
    with pytest.raises(SigningStateError, match="another key"):
        TimestampStore(path, bytes(32), "--signing-state").load()
    path.write_text("{not json")
    with pytest.raises(SigningStateError, match=f"{path}.*--signing-state"):
        TimestampStore(path, KEY, "--signing-state").load()
    with pytest.raises(SigningStateError, match="cannot write"):
        TimestampStore(tmp_path / "missing-dir" / "state", KEY, "--signing-state").load()


def test_verifier_floor_refuses_what_an_earlier_run_accepted() -> None:
    mav = M.MAVLink(None, 255, 190)
    s = mav.signing
    s.secret_key, s.sign_outgoing, s.link_id, s.timestamp = KEY, True, 0, ticks_now()
    msg = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
    old = msg.pack(mav)
    floor = _timestamp(old)
    signer = Signer(KEY)
    v = Verifier(signer, floor=floor)
    assert v.check(old, msg.id) == Verdict.BEFORE_RESTART and signer.current() >= floor
    assert v.check(msg.pack(mav), msg.id) == Verdict.SIGNED and v.highest > floor
