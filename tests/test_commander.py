"""One commander at a time: the SITL's GUIDED claim (``sitl.mav.commander``) and the companion's check of the
target the autopilot holds (``companion.commander``).

Pure parts first; then real processes on real UDP: ``python -m sitl`` and ``python -m companion`` flying a short
mission, a second pymavlink ground station (system 250) attacking it, and the permitted ground station
(``SYSID_MYGCS`` 255) taking over. Evidence: the attacker's COMMAND_ACKs, the companion's log (it records the
SITL's STATUSTEXTs) and exit status, the SITL's truth log.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import ROOT, free_udp_port

from companion.commander import CommanderParams, ForeignTargetWatch
from companion.flight_state import EXIT_TAKEN_OVER
from companion.mavlink_io import mavlink
from labtools.client import MavClient
from mission.fly import child_env, stop_process
from sitl.mav.commander import SET_MODE_MESSAGE, TARGET, CommanderLock

MISSION = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t-22.0\t-47.9\t0.0\t1
1\t0\t1\t22\t0\t0\t0\t0\t0\t0\t-3\t1
2\t0\t1\t16\t{hold}\t0\t0\t0\t0\t0\t-3\t1
3\t0\t1\t21\t0\t0\t0\t0\t0\t0\t0\t1
"""
"""Take off to 3 m over (0, 0), hold, land."""
TIMEOUT_S = 90.0
ATTACKER = 250
GCS = 255
COMPANION = 1
ROGUE_NORTH_M = 30.0
"""The attacker's target: 30 m north at 3 m (inside the fence and the jump limit: the SITL would take it)."""
ROGUE_STEP_M = 5.0
LOG_CHECK_S = 0.25
"""How often the rogue loop reads the companion's log for the warning."""
"""Where the attacker sends an autopilot that obeys it (a 30 m step makes this SITL's controller diverge)."""
ON_COURSE_M = 0.5
"""Largest horizontal distance from the hold point over (0, 0) accepted for a vehicle that was not diverted."""
POS_ONLY = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)


# ------------------------------------------------------------------ pure parts
def test_the_guided_claim_refuses_others_and_lets_the_gcs_take_over() -> None:
    lock = CommanderLock()
    on = {"enabled": True, "my_gcs": GCS}
    assert lock.allowed(ATTACKER, TARGET, guided=True, epoch=1, **on)  # nobody holds GUIDED yet
    lock.accepted(COMPANION, guided=True, epoch=1)
    assert lock.holder(True, 1) == COMPANION
    assert lock.allowed(COMPANION, TARGET, True, 1, **on)
    for cmd in (TARGET, SET_MODE_MESSAGE, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND):
        assert not lock.allowed(ATTACKER, cmd, True, 1, **on)
    assert not lock.allowed(ATTACKER, TARGET, True, 1, enabled=True, my_gcs=ATTACKER)  # never targets
    assert lock.allowed(ATTACKER, mavlink.MAV_CMD_DO_SET_MODE, True, 1, enabled=True, my_gcs=ATTACKER)
    assert lock.allowed(GCS, mavlink.MAV_CMD_NAV_LAND, True, 1, **on)
    assert not lock.allowed(GCS, TARGET, True, 1, **on)
    assert not lock.allowed(GCS, mavlink.MAV_CMD_NAV_TAKEOFF, True, 1, **on)
    assert lock.allowed(ATTACKER, TARGET, True, 1, enabled=False, my_gcs=GCS)  # PLD_CMD_LOCK 0
    assert lock.holder(True, 2) is None  # a mode change or disarm (new epoch) ends the claim
    assert lock.allowed(ATTACKER, TARGET, True, 2, **on)
    lock.accepted(ATTACKER, guided=False, epoch=2)  # outside GUIDED nobody claims
    assert lock.holder(True, 2) is None
    texts = [lock.refuse(ATTACKER, t_us) for t_us in (0, 500_000, 1_000_000)]
    assert texts[0] is not None and "sysid 250" in texts[0] and texts[1] is None and texts[2] is not None
    assert lock.refused == 3


def test_foreign_target_watch_tolerates_our_own_targets() -> None:
    w = ForeignTargetWatch(CommanderParams(tolerance_m=2.0, window_s=1.0, reports=3))
    assert w.reported(1000, (50.0, 0.0, 3.0)) is None  # nothing sent yet: the take-off
    for ms in range(1000, 3000, 10):  # 2 m/s north
        w.sent(ms, (2.0 * (ms - 1000) / 1000.0, 0.0, 3.0), 2.0)
    assert w.reported(2995, (3.99, 0.0, 3.0)) is None  # ours, propagated a little
    assert w.reported(2995, (3.0, 0.0, 3.0)) is None  # ours of half a second ago
    assert w.reported(990, (0.0, 0.0, 3.0)) is None  # before our first target
    assert w.reported(5000, (0.0, 0.0, 3.0)) is None  # we have sent nothing for 2 s: no comparison
    far, ours = (30.0, 0.0, 3.0), (4.0, 0.0, 3.0)
    # a foreign report now and then, racing ours, is not another commander: never 3 of the last 5
    assert all(w.reported(2995, p) is None for p in [far, ours, ours, ours, far, ours, ours, ours, far, ours])
    assert w.reported(2995, far) is None  # 2 of the last 5
    tripped = w.reported(2995, far)  # 3 of the last 5
    assert tripped is not None and "did not send" in tripped
    w2 = ForeignTargetWatch(CommanderParams(tolerance_m=2.0, window_s=1.0, reports=3))
    w2.sent(2990, ours, 0.0)
    # a commander whose targets interleave with ours (the autopilot reports whichever came last) is seen
    why = [w2.reported(2995, p) for p in (far, ours, far, far)]
    assert why[:3] == [None, None, None] and why[3] is not None and "did not send" in why[3]
    assert w2.reported(2995, far) is None  # reported once
    assert ForeignTargetWatch(CommanderParams(tolerance_m=0.0)).reported(0, (1e3, 0, 0)) is None  # off


# ------------------------------------------------------------------ real processes
class Procs:
    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.procs: list[subprocess.Popen] = []
        self.log = tmp / "companion.jsonl"

    def start(self, name: str, *args: str) -> subprocess.Popen:
        with open(self.tmp / f"{name}.out", "a") as out:
            p = subprocess.Popen([sys.executable, "-m", *args], cwd=ROOT, env=child_env(), stdout=out,
                                 stderr=subprocess.STDOUT)
        self.procs.append(p)
        return p

    def sitl(self, *outs: int, clock: tuple[str, ...] = ("--lockstep",)) -> subprocess.Popen:
        args = ["sitl", *clock, "--truth-log", str(self.tmp / "truth.csv")]
        for port in outs:
            args += ["--out", f"udpout:127.0.0.1:{port}"]
        return self.start("sitl", *args)

    def companion(self, port: int, hold_s: float, *extra: str) -> subprocess.Popen:
        mission = self.tmp / "short.waypoints"
        mission.write_text(MISSION.format(hold=hold_s))
        return self.start("companion", "companion", f"udpin:127.0.0.1:{port}", "--mission", str(mission),
                          "--vehicle", "paper_case1", "--log", str(self.log), "--quiet", *extra)

    def records(self) -> list[dict[str, Any]]:
        data = self.log.read_bytes() if self.log.exists() else b""
        return [json.loads(line) for line in data[: data.rfind(b"\n") + 1].splitlines()]

    def wait(self, pred, what: str, timeout_s: float = TIMEOUT_S) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for r in self.records():
                if pred(r):
                    return r
            time.sleep(0.05)
        raise AssertionError(f"the companion log never showed {what}; tail {self.records()[-3:]}")

    def truth(self) -> dict[str, np.ndarray]:
        lines = (self.tmp / "truth.csv").read_text().splitlines()
        header = lines[0].split(",")
        data = np.loadtxt(lines[1:], delimiter=",", ndmin=2)
        return {k: data[:, i] for i, k in enumerate(header)}


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Procs]:
    p = Procs(tmp_path)
    yield p
    for proc in p.procs:
        stop_process(proc)


def _attack(rogue: MavClient, n_targets: int) -> dict[str, int | None]:
    """Conflicting targets, then mode, disarm and arm commands: the answer to each command."""
    for _ in range(n_targets):
        rogue.position_target(0, POS_ONLY, pos=(ROGUE_NORTH_M, 0.0, -3.0))
        time.sleep(0.002)
    answers: dict[str, int | None] = {
        "mode LAND": rogue.set_mode(mavlink.COPTER_MODE_LAND),
        "mode BRAKE": rogue.set_mode(mavlink.COPTER_MODE_BRAKE),
        "disarm (force)": rogue.arm(False, force=True),
        "arm": rogue.arm(True),
        "land": rogue.command(mavlink.MAV_CMD_NAV_LAND),
    }
    rogue.send(mavlink.MAVLink_set_mode_message(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                mavlink.COPTER_MODE_STABILIZE))
    ack = rogue.recv_match("COMMAND_ACK", lambda m: m.command == SET_MODE_MESSAGE, 5.0)
    answers["SET_MODE"] = None if ack is None else ack.result
    return answers


def _horizontal_max_m(truth: dict[str, np.ndarray]) -> float:
    return float(np.max(np.hypot(truth["x"], truth["y"])))


def test_second_gcs_is_refused_and_the_permitted_gcs_takes_over(procs: Procs) -> None:
    """The companion flies (lockstep); system 250 sends targets 30 m away and mode/arm commands: all refused
    (DENIED, STATUSTEXT), the vehicle stays over its hold point and the companion keeps flying. Then the
    SYSID_MYGCS ground station switches to BRAKE: the companion sees a mode change it did not ask for, warns,
    goes passive, and exits 6 once the GCS has landed the vehicle."""
    port, gcs_port, rogue_port = free_udp_port(), free_udp_port(), free_udp_port()
    with MavClient(gcs_port, system=GCS) as gcs, MavClient(rogue_port, system=ATTACKER) as rogue:
        comp = procs.companion(port, 300.0)
        procs.sitl(port, gcs_port, rogue_port)
        procs.wait(lambda r: r["type"] == "frame" and r["sent"] == "target" and r["t"] > 5.0, "the hold")
        assert rogue.wait_heartbeat(10) is not None and gcs.wait_heartbeat(10) is not None
        answers = _attack(rogue, 200)
        assert answers == dict.fromkeys(answers, mavlink.MAV_RESULT_DENIED), answers
        t_attack = max(r["t"] for r in procs.records() if r["type"] == "frame")
        procs.wait(lambda r: r["type"] == "frame" and r["sent"] == "target" and r["t"] > t_attack + 2.0,
                   "targets after the attack")
        texts = [r["text"] for r in procs.records() if r["type"] == "autopilot"]
        assert any(t.startswith(f"Commander: sysid {ATTACKER} refused, GUIDED held by {COMPANION}") for t in texts)
        on_course = _horizontal_max_m(procs.truth())
        assert on_course < ON_COURSE_M, f"diverted {on_course:.2f} m"
        assert gcs.set_mode(mavlink.COPTER_MODE_BRAKE) == mavlink.MAV_RESULT_ACCEPTED  # the permitted GCS
        procs.wait(lambda r: r["type"] == "event" and "another system took over" in r["text"], "the take-over")
        assert gcs.set_mode(mavlink.COPTER_MODE_LAND) == mavlink.MAV_RESULT_ACCEPTED
        assert comp.wait(TIMEOUT_S) == EXIT_TAKEN_OVER
    recs = procs.records()
    assert recs[-1]["type"] == "end" and recs[-1]["exit_code"] == EXIT_TAKEN_OVER
    truth = procs.truth()
    print(f"attack refused: {answers}; horizontal max {_horizontal_max_m(truth):.3f} m, "
          f"lowest z {truth['z'].min():.3f} m")
    assert _horizontal_max_m(truth) < ON_COURSE_M and truth["z"].min() > -0.1 and truth["z"][-1] < 0.1  # landed
    assert "another system took over" in (procs.tmp / "companion.out").read_text()  # on stderr too


def test_companion_lands_when_the_autopilot_obeys_another_commander(procs: Procs) -> None:
    """An autopilot without the claim (PLD_CMD_LOCK 0, as ArduCopter by default) obeys system 250's targets;
    the companion sees a held target it did not send, warns, lands at once and exits 6 after the disarm."""
    port, rogue_port = free_udp_port(), free_udp_port()
    with MavClient(rogue_port, system=ATTACKER) as rogue:
        procs.sitl(port, rogue_port, clock=("--speedup", "1"))
        assert rogue.wait_heartbeat(10) is not None
        assert rogue.param_set("PLD_CMD_LOCK", 0.0) is not None
        comp = procs.companion(port, 300.0)
        procs.wait(lambda r: r["type"] == "frame" and r["sent"] == "target" and r["t"] > 5.0, "the hold")
        deadline = time.monotonic() + 20.0
        check = time.monotonic()
        while time.monotonic() < deadline and comp.poll() is None:
            rogue.position_target(0, POS_ONLY, pos=(ROGUE_STEP_M, 0.0, -3.0))
            if time.monotonic() >= check:  # the whole log is read: not every send (under load the rogue would
                check = time.monotonic() + LOG_CHECK_S  # slow below the companion's rate and never be held)
                if any(r["type"] == "event" and "did not send" in r["text"] for r in procs.records()):
                    break
            time.sleep(0.002)
        assert comp.wait(TIMEOUT_S) == EXIT_TAKEN_OVER
    recs = procs.records()
    events = [r["text"] for r in recs if r["type"] == "event"]
    assert any("did not send" in e and "landing now" in e for e in events)
    assert any(e.startswith("another commander: LAND") for e in events)
    assert recs[-1]["exit_code"] == EXIT_TAKEN_OVER
    truth = procs.truth()
    print(f"diverted up to {_horizontal_max_m(truth):.2f} m before the companion landed")
    assert truth["z"][-1] < 0.1  # landed
