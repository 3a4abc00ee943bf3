"""Process faults around the companion: the SITL killed mid-flight, the companion killed and restarted.

Real processes on real UDP (``python -m sitl --lockstep`` and ``python -m companion``), a short mission (take off
to 3 m, hold, land). The evidence is the companion's JSONL log (every line must parse, whatever was killed when),
its stderr, its exit status, and the SITL's truth log. The pure parts (the take-over decision, the log's
continuation, the latency histogram) are tested first.
"""

from __future__ import annotations

import json
import math
import random
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import ROOT, free_udp_port

from companion.failsafe import Takeover, takeover
from companion.flight_state import EXIT_LINK_LOST, EXIT_OK
from companion.flightlog import JsonlLog, PreviousRun
from companion.flightlog import scan_log as _scan_log
from companion.stats import LatencyStats
from mission.fly import child_env

MISSION = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t-22.0\t-47.9\t0.0\t1
1\t0\t1\t22\t0\t0\t0\t0\t0\t0\t-3\t1
2\t0\t1\t16\t{hold}\t0\t0\t0\t0\t0\t-3\t1
3\t0\t1\t21\t0\t0\t0\t0\t0\t0\t0\t1
"""
"""Take off to 3 m (3.75 s at 1.5 m/s), hold, land: the land time is 3.75 s + hold."""
CLIMB_S = 3.75
FLIGHT_TIMEOUT_S = 90.0
HOLD_TOL_M = 0.75
"""How far a killed companion's vehicle may move while it holds: its stop from the correction's speed (up to about
0.8 m/s in the gust, 0.3 m at 1 m/s/s) and the gust's push on a held vehicle (0.015-0.38 m in eight runs of the
five-stage case under load 4.4); a vehicle that flew on with the last target's velocity would be metres away."""
LINK_WAIT_S = 2.0
HEARTBEAT_TIMEOUT_S = 1.0
DEAD_MAN_S = 2.0
"""``--lockstep-dead-man-s`` where a test kills the lockstep SITL (the default is 60 s)."""

RUNNER = """
import math, sys
from dataclasses import replace
from companion import __main__ as cm
build, options = cm.build_parser, cm.options_from_args
def build_parser():
    ap = build()
    if not any("--link-wait-s" in a.option_strings for a in ap._actions):
        ap.add_argument("--link-wait-s", type=float, default=math.inf)
    return ap
def options_from_args(a):
    o = options(a)
    return replace(o, failsafe=replace(o.failsafe, link_wait_s=a.link_wait_s))
cm.build_parser, cm.options_from_args = build_parser, options_from_args
sys.exit(cm.main())
"""
"""``python -m companion`` with ``--link-wait-s`` (``FailsafeParams.link_wait_s``), whether or not the command
line has that option yet: the rest is the real ``main``."""


# ------------------------------------------------------------------ pure parts
@pytest.mark.parametrize(
    ("armed", "in_air", "guided", "land", "t_m", "want"),
    [
        (False, False, False, False, None, Takeover.FLY),
        (False, True, True, False, 5.0, Takeover.FLY),  # disarmed: never "adopted"
        (True, False, True, False, 5.0, Takeover.REFUSE),
        (True, True, True, False, 5.0, Takeover.HOLD),
        (True, True, True, False, None, Takeover.LAND),
        (True, True, True, False, 30.0, Takeover.LAND),  # past the land time
        (True, True, False, True, 30.0, Takeover.LANDING),
        (True, True, False, True, 5.0, Takeover.PASSIVE),  # LAND before the land time: the pilot's
        (True, True, False, False, 5.0, Takeover.PASSIVE),
    ],
)
def test_takeover_decision(armed: bool, in_air: bool, guided: bool, land: bool, t_m: float | None,
                           want: Takeover) -> None:
    assert takeover(armed, in_air, guided, land, t_m, land_time_s=23.75) == want


def test_log_is_continued_only_after_an_interrupted_run(tmp_path: Path) -> None:
    path = tmp_path / "c.jsonl"
    log = JsonlLog(str(path))
    assert log.previous is None
    log.write({"type": "start", "source": "m.waypoints"})
    log.write({"type": "flight", "mission_t0_ms": 1230})
    log.write({"type": "frame", "ms": 5000, "t": 3.77})
    log.close()
    with open(path, "ab") as f:
        f.write(b'{"type": "frame", "ms": 50')  # a torn line (not JsonlLog's doing)
    log = JsonlLog(str(path))
    assert log.previous == PreviousRun(records=3, source="m.waypoints", mission_t0_ms=1230, last_frame_ms=5000)
    log.write({"type": "start", "source": "m.waypoints"})
    log.write({"type": "end", "exit_code": 0})
    log.close()
    lines = path.read_bytes().split(b"\n")
    assert lines[-1] == b"" and [json.loads(x)["type"] for x in lines[:-1]] == ["start", "flight", "frame", "start",
                                                                                  "end"]
    log = JsonlLog(str(path))  # the last run ended: a new log
    assert log.previous is None
    log.close()
    assert path.read_bytes() == b""
    assert _scan_log(b"garbage\n[1]\n")[1] is None  # nothing of ours in it: replaced


def test_latency_histogram_is_bounded_and_accurate() -> None:
    rng = np.random.default_rng(3)
    samples = rng.lognormal(math.log(250e-6), 0.6, 100_000)
    stats = LatencyStats()
    for s in samples:
        stats.add(float(s))
    got = stats.summary_us()
    assert got["n"] == len(samples) and got["max"] == pytest.approx(samples.max() * 1e6)
    for key, q in (("median", 50), ("p99", 99)):
        assert got[key] == pytest.approx(np.percentile(samples, q) * 1e6, rel=0.01)
    assert len(stats.bins) < 1000  # constant memory, however long the flight


# ------------------------------------------------------------------ real processes
class Procs:
    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.procs: list[subprocess.Popen] = []
        self.log = tmp / "companion.jsonl"
        self.mission = tmp / "short.waypoints"

    def _start(self, name: str, argv: list[str]) -> subprocess.Popen:
        with open(self.tmp / f"{name}.out", "a") as out:
            p = subprocess.Popen(argv, cwd=ROOT, env=child_env(), stdout=out, stderr=subprocess.STDOUT)
        self.procs.append(p)
        return p

    def sitl(self, port: int, truth: str = "truth.csv") -> subprocess.Popen:
        return self._start("sitl", [sys.executable, "-m", "sitl", "--lockstep", "--out", f"udpout:127.0.0.1:{port}",
                                    "--truth-log", str(self.tmp / truth)])

    def companion(self, port: int, *extra: str) -> subprocess.Popen:
        return self._start("companion", [
            sys.executable, "-c", RUNNER, f"udpin:127.0.0.1:{port}", "--mission", str(self.mission),
            "--vehicle", "paper_case1", "--log", str(self.log), "--quiet",
            "--heartbeat-timeout-s", repr(HEARTBEAT_TIMEOUT_S), *extra,
        ])  # fmt: skip

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
                p.wait()


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Procs]:
    p = Procs(tmp_path)
    yield p
    p.close()


def _records(path: Path) -> list[dict[str, Any]]:
    """Every line of the log, each of which must be a whole JSON record."""
    data = path.read_bytes() if path.exists() else b""
    assert data == b"" or data.endswith(b"\n"), data[-200:]
    return [json.loads(line) for line in data.splitlines()]


def _wait(procs: Procs, pred: Callable[[dict[str, Any]], bool], timeout_s: float = FLIGHT_TIMEOUT_S) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        data = procs.log.read_bytes() if procs.log.exists() else b""
        for line in data[: data.rfind(b"\n") + 1].splitlines():
            rec = json.loads(line)
            if pred(rec):
                return rec
        time.sleep(0.05)
    raise AssertionError(f"the companion log never showed it; tail {_records(procs.log)[-3:]}")


def _events(recs: list[dict[str, Any]]) -> list[str]:
    return [r["text"] for r in recs if r["type"] == "event"]


def _truth(path: Path) -> dict[str, np.ndarray]:
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    data = np.loadtxt(lines[1:], delimiter=",", ndmin=2) if len(lines) > 1 else np.zeros((0, len(header)))
    return {k: data[:, i] for i, k in enumerate(header)}


def _in_flight(t_min: float) -> Callable[[dict[str, Any]], bool]:
    return lambda r: r["type"] == "frame" and r["t"] > t_min


def test_sitl_killed_the_companion_waits_as_configured_then_exits(procs: Procs) -> None:
    """In lockstep a killed SITL's clock stops with it: the wall-clock dead-man finds it."""
    procs.mission.write_text(MISSION.format(hold=60.0))
    port = free_udp_port()
    comp = procs.companion(port, "--link-wait-s", repr(LINK_WAIT_S), "--lockstep-dead-man-s", repr(DEAD_MAN_S))
    sitl = procs.sitl(port)
    _wait(procs, _in_flight(2.0))
    sitl.kill()
    killed = time.monotonic()
    assert comp.wait(30) == EXIT_LINK_LOST
    waited = time.monotonic() - killed
    assert DEAD_MAN_S + LINK_WAIT_S <= waited < DEAD_MAN_S + LINK_WAIT_S + 5.0
    recs = _records(procs.log)  # whole, to the last line
    assert recs[-1]["type"] == "end" and recs[-1]["exit_code"] == EXIT_LINK_LOST
    text = (procs.tmp / "companion.out").read_text()  # it says so on stderr, --quiet or not
    assert f"warning: link lost: no HEARTBEAT for {DEAD_MAN_S:g} s (wall, in lockstep); waiting for the" in text
    assert f"error: link lost: the autopilot did not come back within {LINK_WAIT_S:g} s" in text


def test_sitl_killed_and_restarted_the_companion_reconnects_and_never_rearms(procs: Procs) -> None:
    procs.mission.write_text(MISSION.format(hold=60.0))
    port = free_udp_port()
    comp = procs.companion(port, "--lockstep-dead-man-s", repr(DEAD_MAN_S))  # link_wait_s = inf: waits for ever
    sitl = procs.sitl(port)
    _wait(procs, _in_flight(2.0))
    sitl.kill()
    _wait(procs, lambda r: r["type"] == "event" and r["text"].startswith("link lost"), 15)
    time.sleep(2.0)
    assert comp.poll() is None  # still waiting
    procs.sitl(port, truth="truth2.csv")  # a new autopilot boot, from another port
    _wait(procs, lambda r: r["type"] == "event" and "idle" in r["text"], 20)
    time.sleep(1.5)
    assert comp.poll() is None
    comp.send_signal(signal.SIGTERM)
    assert comp.wait(10) == EXIT_OK
    recs = _records(procs.log)
    ev = _events(recs)
    assert any("following it" in e for e in ev)  # the autopilot's new address, taken only while the link was lost
    assert any(e.startswith("autopilot back, disarmed") for e in ev)
    assert len(_truth(procs.tmp / "truth2.csv")["t_s"]) == 0  # the rebooted vehicle never flew
    assert recs[-1]["type"] == "end" and recs[-1]["exit_code"] == EXIT_OK


def test_companion_killed_and_restarted_holds_then_lands_at_the_mission_time(procs: Procs) -> None:
    hold_s = 16.0
    land_s = CLIMB_S + hold_s
    procs.mission.write_text(MISSION.format(hold=hold_s))
    port = free_udp_port()
    rng = random.Random(6)
    comp = procs.companion(port)
    procs.sitl(port)
    kills_at = (4.0 + rng.random(), 9.0 + rng.random())
    for t_kill in kills_at:  # kill it twice in the air, at moments it is writing a record every frame
        _wait(procs, _in_flight(t_kill))
        comp.kill()
        comp.wait()
        recs = _records(procs.log)  # every line whole, the last included
        assert recs[-1]["type"] != "end"
        comp = procs.companion(port)
    assert comp.wait(FLIGHT_TIMEOUT_S) == EXIT_OK
    recs = _records(procs.log)
    starts = [i for i, r in enumerate(recs) if r["type"] == "start"]
    assert len(starts) == 3 and recs[starts[1]]["continues"]["mission_t0_ms"] == recs[starts[2]]["continues"][
        "mission_t0_ms"]
    t0 = next(r for r in recs if r["type"] == "flight")["mission_t0_ms"]
    for i in starts[1:]:
        run = recs[i:]
        adopt = next(r for r in run if r["type"] == "flight")
        assert adopt["adopted"] == "hold" and adopt["mission_t0_ms"] == t0  # the same mission clock
    last_run = recs[starts[2]:]
    holds = [r for r in last_run if r["type"] == "frame" and r["sent"] == "hold"]
    assert holds and all(r["law"] == "off" and r["phase"] == "hold" for r in holds)
    assert not any(r["type"] == "frame" and r["sent"] == "target" for r in last_run)  # never resumed
    land = next(r for r in last_run if r["type"] == "event" and r["text"].startswith("mission land time"))
    assert land["t"] == pytest.approx(land_s, abs=0.02)
    assert recs[-1]["type"] == "end" and recs[-1]["exit_code"] == EXIT_OK
    truth = _truth(procs.tmp / "truth.csv")
    assert truth["z"][-1] < 0.1 and (truth["flight"] == 1).all()  # one flight, landed
    h0 = (holds[0]["ms"] - t0) / 1000.0 + 0.05
    during = (truth["t_s"] > h0) & (truth["t_s"] < land_s - 0.05)
    assert np.ptp(truth["tgt_z"][during]) < 1e-6 and abs(truth["tgt_z"][during][0] - 3.0) < 0.3  # held at 3 m


@pytest.mark.parametrize("mission, t_kill_s", [("short", CLIMB_S + 2.0), ("five_stage", 36.0)])
def test_companion_killed_the_autopilot_holds_then_lands_by_itself(procs: Procs, mission: str, t_kill_s: float) -> None:
    """No companion restart: the SITL's GUID_TIMEOUT (set by the companion to 0.2 s) stops the vehicle where it
    is, and PLD_FS_GUID_TIME (set to ``land_after_s``) lands it; the height stays within ``HOLD_TOL_M`` until
    LAND. The five-stage mission is killed in its gust window (case 1: 30-45 s), mid-correction."""
    land_after_s = 3.0
    if mission == "short":
        procs.mission.write_text(MISSION.format(hold=60.0))
    else:
        procs.mission = ROOT / "flightcore" / "missions" / "five_stage.waypoints"
    port = free_udp_port()
    comp = procs.companion(port, "--autopilot-land-s", repr(land_after_s))
    sitl = procs._start("sitl", [sys.executable, "-m", "sitl", "--speedup", "4", "--out", f"udpout:127.0.0.1:{port}",
                                 "--truth-log", str(procs.tmp / "truth.csv")])
    _wait(procs, _in_flight(t_kill_s))
    comp.kill()
    comp.wait()
    recs = _records(procs.log)
    assert any("GUID_TIMEOUT" in e and "-> 0.2" in e for e in _events(recs))
    t0 = next(r for r in recs if r["type"] == "flight")["mission_t0_ms"]
    last_ms = max(r["ms"] for r in recs if r["type"] == "frame" and r["sent"] == "target")
    t_last = (last_ms - t0) / 1000.0
    deadline = time.monotonic() + FLIGHT_TIMEOUT_S
    truth = _truth(procs.tmp / "truth.csv")
    while time.monotonic() < deadline and not (len(truth["t_s"]) and truth["armed"][-1] == 0 or
                                               len(truth["t_s"]) and (truth["mode"] == 9).any() and
                                               truth["z"][-1] < 0.05):
        time.sleep(0.2)
        truth = _truth(procs.tmp / "truth.csv")
    assert sitl.poll() is None
    land = truth["mode"] == 9
    assert land.any(), "the autopilot never landed"
    t_land = truth["t_s"][land][0]
    assert t_land - t_last == pytest.approx(land_after_s, abs=0.3)
    before = (truth["t_s"] >= t_last) & (truth["t_s"] < t_land)
    z_kill = np.interp(t_last, truth["t_s"], truth["z"])
    dz_max = float(np.max(np.abs(truth["z"][before] - z_kill)))
    print(f"held within {dz_max:.3f} m of {z_kill:.2f} m; LAND {t_land - t_last:.2f} s after the last target")
    assert dz_max < HOLD_TOL_M
    assert truth["z"][-1] < 0.1


def test_companion_stopped_in_lockstep_costs_wall_time_only(procs: Procs) -> None:
    """The companion is SIGSTOPped in the air for 7 s of wall time (a starved machine, or a debugger), longer than
    any heartbeat timeout: in lockstep simulated time waits for it, so on SIGCONT it flies on without a link loss,
    the SITL's failsafes never fire, and the flight ends as planned (exit 0)."""
    procs.mission.write_text(MISSION.format(hold=10.0))  # land time later than a failsafe LAND after the stop
    port = free_udp_port()
    comp = procs.companion(port, "--exit-on-link-loss")
    procs.sitl(port)
    _wait(procs, _in_flight(1.0))
    comp.send_signal(signal.SIGSTOP)
    try:
        time.sleep(7.0)
    finally:
        comp.send_signal(signal.SIGCONT)
    assert comp.wait(FLIGHT_TIMEOUT_S) == EXIT_OK, (procs.tmp / "companion.out").read_text()[-2000:]
    recs = _records(procs.log)
    assert not any("link lost" in e for e in _events(recs))
    autopilot = [r["text"] for r in recs if r["type"] == "autopilot"]
    assert not any(t.startswith(("Failsafe", "Guided: no target", "Lockstep: no answer")) for t in autopilot)
    sent = [r["sent"] for r in recs if r["type"] == "frame"]
    assert "hold" not in sent and sent.count("target") > 300
    assert any(r["type"] == "event" and r["text"].startswith("mission land time") for r in recs)
