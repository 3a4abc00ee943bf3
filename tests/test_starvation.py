"""A starved companion is never worse than ``off``: real time, real processes, the companion SIGSTOPped for 200 ms
every second (the issue's starvation) through a climb, a 14 s gust in a hold, and the landing.

Both laws fly the same short mission over MAVLink (``mission.fly``), side by side (each on its own ports and
clock), each starved from 2 s into the mission. The improved law's log must show the supervisor's health at 0 (a
delay) and its weight faded within a second of the first stall, its targets must carry no correction feed-forward
on a late frame, and the payload (IAE_dyn and RMS acceleration, from the SITL's truth) must be within 5 % of
``off``'s. Nothing asserts a duration: the stalls are wall-clock, but what is checked is the flights' own frame
times and truth.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flightcore.missionfile import load_mission
from labtools.starve import Stopper
from mission.fly import GROUND_HANDOVER_M, POLL_S, Flight, FlySpec, LogTail, stop_process
from mission.flyscore import COMPANION_LOG

STOP_S = 0.2
ARM_T_S = 2.0
"""The stalls start at this mission time: in the climb, once the vehicle is clear of the ground (a stall on the
ground itself can look like stale telemetry, and the companion holds on the ground)."""
STOP_PERIOD_S = 1.0
NOT_WORSE = 1.05
"""The issue's bound: never more than 5 % worse than off."""
FADE_S = 1.0
"""The issue's fade: within a second."""
GUID_TIMEOUT_S = 0.5
"""Longer than a stall: with the companion's 0.2 s default the autopilot brakes the vehicle to a stop at most
stalls (its GUID_TIMEOUT drops the reference's velocity as well), for either law, and the two flights differ by
where the brakes fell (docs/estimation.md, "The supervisor"), not by the correction."""
STALE_S = 1.0
"""The companion's stale-telemetry limit (default 0.5 s of wall time): on a loaded machine the first frames of a
flight can take that long (a companion process loading its compiled kernels, the SITL building the vehicle at
arming), and the companion would hold on the ground before the test starts; the stalls here are 0.2 s."""
ACC_TOL_M_S2 = 1e-3
"""The log rounds the targets (``flightlog.LOG_DIGITS``)."""
SCENARIO = """extends = "case1"
name = "starve"
duration_s = 30.0

[gust]
t_on_s = 10.0
t_off_s = 24.0
"""
MISSION = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t-22.0\t-47.9\t0.0\t1
1\t0\t3\t178\t2.0\t1.5\t-1.0\t0.0\t0.0\t0.0\t0.0\t1
2\t0\t3\t178\t1.0\t1.5\t-1.0\t0.0\t0.0\t0.0\t0.0\t1
3\t0\t3\t22\t0.0\t0.0\t0.0\t0.0\t-22.0\t-47.9\t10.0\t1
4\t0\t3\t16\t18.0\t0.0\t0.0\t0.0\t-22.0\t-47.9\t10.0\t1
5\t0\t3\t178\t3.0\t1.0\t-1.0\t0.0\t0.0\t0.0\t0.0\t1
6\t0\t3\t21\t0.0\t0.0\t0.0\t0.0\t0.0\t0.0\t0.0\t1
"""
"""Climb to 10 m (about 12 s), hold 18 s there (the gust), land. No horizontal leg: the vertical law is what is
tested, and a short leg in the gust tilts the vehicle far enough for the crash check when it stalls too."""
GUST_S = (10.0, 24.0)
"""The scenario's gust; the payload's acceleration is scored over it (and 2 s after)."""
ACC_TAIL_S = 2.0


def _mission_frames(log: Path) -> list[dict[str, Any]]:
    if not log.exists():
        return []
    data = log.read_bytes()
    recs = [json.loads(x) for x in data[: data.rfind(b"\n") + 1].splitlines()]
    return [r for r in recs if r.get("type") == "frame" and r["phase"] == "mission"]


def _in_mission(log: Path) -> Callable[[], bool]:
    """Whether the companion's log has reached mission time ``ARM_T_S`` (read as it grows)."""
    tail = LogTail(log)

    def armed() -> bool:
        r = tail.last_frame()
        return r is not None and r["phase"] == "mission" and r["t"] >= ARM_T_S

    return armed


def _fly_starved(specs: dict[str, FlySpec]) -> dict[str, tuple[dict[str, Any], int]]:
    """The flights at once (real time: each mostly waits on its clock), every companion stopped STOP_S every
    STOP_PERIOD_S from its mission time ARM_T_S; per flight, its record and the SIGSTOPs sent."""
    fls = {k: Flight(s) for k, s in specs.items()}
    stoppers: dict[str, Stopper] = {}
    try:
        for k, fl in fls.items():
            fl.start()
            assert fl.comp is not None
            stoppers[k] = Stopper(fl.comp.pid, STOP_S, STOP_PERIOD_S, _in_mission(specs[k].run_dir / COMPANION_LOG))
        while not all(fl.done() for fl in fls.values()):  # each Flight's own dead-man ends a hung flight
            time.sleep(POLL_S)
        for st in stoppers.values():
            st.stop()
        return {k: (fl.finish(), stoppers[k].stops) for k, fl in fls.items()}
    finally:
        for st in stoppers.values():
            st.stop()
        for fl in fls.values():
            for p in fl.processes():
                stop_process(p)


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[dict[str, Any], int]]:
    d = tmp_path_factory.mktemp("starve")
    (d / "starve.toml").write_text(SCENARIO)
    (d / "starve.waypoints").write_text(MISSION)
    specs = {law: FlySpec(str(d / "starve.toml"), law, 0, d / law, mission=str(d / "starve.waypoints"),
                          lockstep=False, vehicle="paper_case1", takeoff_handover_m=GROUND_HANDOVER_M, keep_log=True,
                          companion_args=("--guid-timeout-s", str(GUID_TIMEOUT_S), "--stale-s", str(STALE_S)))
             for law in ("off", "improved")}
    return _fly_starved(specs)


def test_the_supervisor_fades_a_starved_correction_within_a_second(flights) -> None:  # noqa: ANN001
    rec, stops = flights["improved"]
    assert stops >= 20 and not rec["diverged"], rec
    frames = _mission_frames(Path(rec["run_dir"]) / COMPANION_LOG)
    health = [r.get("health", 1.0) for r in frames]
    t = [r["t"] for r in frames]

    def held_at_zero(i: int) -> bool:  # health 0 from frame i for FADE_S (a stall's delay peak holds it)
        return all(h == 0.0 for h, tj in zip(health[i:], t[i:], strict=True) if tj <= t[i] + FADE_S)

    first = next(i for i in range(len(frames)) if health[i] == 0.0 and held_at_zero(i))
    t_first = t[first]
    faded = next(r["t"] for r in frames[first:] if r["weight"] == 0.0)
    assert faded - t_first <= FADE_S  # frame time: the fade is the frames' own, not the wall's
    assert "delay" in {r.get("cause") for r in frames if r.get("health", 1.0) == 0.0}  # a stall reads as delay
    later = [r for r in frames if r["t"] > t_first + FADE_S]
    assert sum(r["weight"] < 0.5 for r in later) > 0.8 * len(later)  # it recurs: kept off


def test_a_late_frame_carries_no_correction_feed_forward(flights) -> None:  # noqa: ANN001
    rec, _ = flights["improved"]
    ref = load_mission(str(Path(rec["run_dir"]).parent / "starve.waypoints")).to_trajectory()
    frames = _mission_frames(Path(rec["run_dir"]) / COMPANION_LOG)
    late = [r for r in frames if r.get("ff", 1.0) == 0.0 and r["tgt"] is not None and r["sent"] == "target"]
    assert len(late) >= 20
    for r in late:
        want = ref.sample(max(0.0, r["t"])).acc[2]
        assert abs(r["tgt"][8] - want) <= ACC_TOL_M_S2, r


def test_a_starved_companion_is_not_worse_than_off(flights) -> None:  # noqa: ANN001
    off, imp = flights["off"][0], flights["improved"][0]
    assert imp["iae_dyn_m_s"] <= NOT_WORSE * off["iae_dyn_m_s"], (imp["iae_dyn_m_s"], off["iae_dyn_m_s"])
    acc = [_gust_acc_rms(r) for r in (off, imp)]
    assert acc[1] <= NOT_WORSE * acc[0], acc


def _gust_acc_rms(rec: dict[str, Any]) -> float:
    """RMS of the payload's true vertical acceleration over the gust (the mission has one stage before the
    landing, so the record's own acceleration figure, from the first stage's end, would be the landing's)."""
    t, azp = rec["log"]["t"], rec["log"]["azp"]
    win = (t >= GUST_S[0]) & (t <= GUST_S[1] + ACC_TAIL_S)
    return float(np.sqrt(np.mean(azp[win] ** 2)))
