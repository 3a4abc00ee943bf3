"""A companion restarted after the autopilot's failsafe landed its flight does not fly the mission again unless
told (``--resume``): real processes on real UDP (``python -m sitl --speedup 4``, ``python -m companion``).

The companion is killed in the air; the SITL's GUID_TIMEOUT stops the vehicle and PLD_FS_GUID_TIME lands and
disarms it. A companion started again on the same log finds it disarmed: before, it armed and flew the whole
mission again; now it exits 4 with a ``grounded`` record, and so does the next start, until one with
``--resume`` flies. The SITL's truth log counts the flights.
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

from companion.flight_state import EXIT_OK, EXIT_REFUSED
from companion.mavlink_io import mavlink
from labtools.client import MavClient
from mission.fly import child_env, stop_process

MISSION = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t-22.0\t-47.9\t0.0\t1
1\t0\t1\t22\t0\t0\t0\t0\t0\t0\t-3\t1
2\t0\t1\t16\t{hold}\t0\t0\t0\t0\t0\t-3\t1
3\t0\t1\t21\t0\t0\t0\t0\t0\t0\t0\t1
"""
TIMEOUT_S = 120.0
LAND_AFTER_S = 2.0
"""``--autopilot-land-s``: the SITL lands this long after the last target."""


class Procs:
    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.procs: list[subprocess.Popen] = []
        self.log = tmp / "companion.jsonl"
        self.mission = tmp / "short.waypoints"

    def start(self, name: str, *args: str) -> subprocess.Popen:
        with open(self.tmp / f"{name}.out", "a") as out:
            p = subprocess.Popen([sys.executable, "-m", *args], cwd=ROOT, env=child_env(), stdout=out,
                                 stderr=subprocess.STDOUT)
        self.procs.append(p)
        return p

    def companion(self, port: int, *extra: str) -> subprocess.Popen:
        return self.start("companion", "companion", f"udpin:127.0.0.1:{port}", "--mission", str(self.mission),
                          "--vehicle", "paper_case1", "--log", str(self.log), "--quiet", "--autopilot-land-s",
                          repr(LAND_AFTER_S), *extra)

    def records(self, live: bool = False) -> list[dict[str, Any]]:
        """The log's records; ``live`` while the companion writes (a line being written is not read yet)."""
        data = self.log.read_bytes() if self.log.exists() else b""
        if live:
            data = data[: data.rfind(b"\n") + 1]
        assert data == b"" or data.endswith(b"\n")  # whole lines only, after any kill
        return [json.loads(line) for line in data.splitlines()]

    def flights(self) -> set[int]:
        lines = (self.tmp / "truth.csv").read_text().splitlines()
        if len(lines) < 2:
            return set()
        return {int(f) for f in np.loadtxt(lines[1:], delimiter=",", ndmin=2)[:, 0]}


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Procs]:
    p = Procs(tmp_path)
    yield p
    for proc in p.procs:
        stop_process(proc)


def _wait_disarmed(gcs: MavClient, timeout_s: float) -> None:
    """Until a HEARTBEAT says disarmed after one said armed."""
    armed_seen = False
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        hb = gcs.wait_heartbeat(1.0)
        if hb is None:
            continue
        armed = bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        armed_seen = armed_seen or armed
        if armed_seen and not armed:
            return
    raise AssertionError("the vehicle never landed and disarmed")


def test_restart_after_a_failsafe_landing_does_not_fly_again_unless_resumed(procs: Procs) -> None:
    procs.mission.write_text(MISSION.format(hold=30.0))
    port, gcs_port = free_udp_port(), free_udp_port()
    with MavClient(gcs_port) as gcs:
        comp = procs.companion(port)
        procs.start("sitl", "sitl", "--speedup", "4", "--out", f"udpout:127.0.0.1:{port}",
                    "--out", f"udpout:127.0.0.1:{gcs_port}", "--truth-log", str(procs.tmp / "truth.csv"))
        deadline = time.monotonic() + TIMEOUT_S
        while not any(r["type"] == "frame" and r["t"] > 5.0 for r in procs.records(live=True)):
            assert time.monotonic() < deadline, "never flew"
            time.sleep(0.05)
        comp.kill()  # in the air
        comp.wait()
        _wait_disarmed(gcs, TIMEOUT_S)  # the SITL's own failsafe: hold, LAND, disarm
        assert procs.flights() == {1}
        for _ in range(2):  # restarted twice: the fact is kept in the log
            assert procs.companion(port).wait(TIMEOUT_S) == EXIT_REFUSED
            recs = procs.records()
            assert recs[-1]["type"] == "end" and any(r["type"] == "grounded" for r in recs)
            assert procs.flights() == {1}  # never armed again
        assert sum(r["type"] == "start" for r in procs.records()) == 3  # one log, continued
        assert procs.companion(port, "--resume").wait(TIMEOUT_S) == EXIT_OK  # told to: flies the mission again
    assert procs.flights() == {1, 2}
    text = (procs.tmp / "companion.out").read_text()
    assert "not flown again without --resume" in text
