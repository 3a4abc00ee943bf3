"""``python -m mission fly``: the full chain (SITL process, companion process, UDP, lockstep) against ``simulate``.

One run of ``fly`` (off and improved, seed 1, the five-stage mission, case 1) feeds every test here: improved
beats off, lockstep ``fly`` agrees with the in-process ``simulate`` within 2 % on every metric, the five stages
are visited in order, and the JSON and figures have ``simulate``'s shape.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from typing import Any

import pytest
from conftest import ROOT

from flightcore.missionfile import load_mission
from mission.metrics import METRIC_KEYS
from mission.simulate import RunSpec, run_one

SCENARIO = "case1"
SEED = 1
LAWS = ("off", "improved")
AGREEMENT = 0.02
FLY_TIMEOUT_S = 400.0


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("fly")
    cmd = [
        sys.executable, "-m", "mission", "fly", "--scenario", SCENARIO, "--mission", "five_stage.waypoints",
        "--attenuation", ",".join(LAWS), "--first-seed", str(SEED), "--seeds", "1", "--lockstep",
        "--json", str(out / "summary.json"), "--plots", str(out / "plots"), "--runs-dir", str(out / "runs"),
        "--quiet",
    ]  # fmt: skip
    env = {**os.environ, "MAVLINK20": "1", "OPENBLAS_NUM_THREADS": "1"}
    res = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=FLY_TIMEOUT_S)
    assert res.returncode == 0, res.stderr + res.stdout
    doc = json.loads((out / "summary.json").read_text())
    return {"doc": doc, "out": out, "stdout": res.stdout}


@pytest.fixture(scope="module")
def simulated() -> dict[str, dict[str, Any]]:
    return {law: run_one(RunSpec(SCENARIO, law, SEED, keep_log=True)) for law in LAWS}


def _runs(flown: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {r["attenuation"]: r for r in flown["doc"]["runs"]}


def test_fly_json_has_the_simulate_shape(flown: dict[str, Any]) -> None:
    doc = flown["doc"]
    assert {"scenario", "mission", "transport", "sensors", "runs", "summary"} <= set(doc)
    assert doc["transport"] == "mavlink-lockstep" and doc["scenario"] == SCENARIO and doc["sensors"] == "ideal"
    for r in doc["runs"]:
        assert {"attenuation", "seed", "sim_s", "wall_s", "estimator", "vehicle", *METRIC_KEYS} <= set(r)
        assert r["seed"] == SEED and r["bad_datagrams"] == 0 and r["diverged"] is None and r["crashed"] is False
    assert set(doc["summary"]) == set(LAWS) and "reduction" in doc["summary"]["improved"]
    assert "IAE_dyn" in flown["stdout"] and "mavlink-lockstep" in flown["stdout"]
    assert len(list((flown["out"] / "plots").glob("*.png"))) >= 5
    for law in LAWS:
        d = flown["out"] / "runs" / f"{law}-seed{SEED}"
        assert {"truth.csv", "companion.jsonl", "sitl.tlog"} <= {p.name for p in d.iterdir()}


def test_improved_beats_off_over_mavlink(flown: dict[str, Any]) -> None:
    runs = _runs(flown)
    assert runs["improved"]["iae_dyn_m_s"] < 0.8 * runs["off"]["iae_dyn_m_s"]
    assert runs["improved"]["payload_acc_rms_m_s2"] < runs["off"]["payload_acc_rms_m_s2"]


def test_lockstep_fly_agrees_with_simulate(flown: dict[str, Any], simulated: dict[str, dict[str, Any]]) -> None:
    runs = _runs(flown)
    bad: dict[str, list[str]] = {law: [] for law in LAWS}
    for law in LAWS:
        for k in METRIC_KEYS:
            a, b = runs[law][k], simulated[law][k]
            if abs(a - b) > AGREEMENT * abs(b):
                bad[law].append(f"{law} {k}: fly {a:.5g} vs simulate {b:.5g} ({100 * (a / b - 1):+.2f} %)")
    assert not any(simulated[law]["crashed"] for law in LAWS)
    assert not bad["off"], "; ".join(bad["off"])
    assert not bad["improved"], "; ".join(bad["improved"])


def test_five_stages_visited_in_order(flown: dict[str, Any]) -> None:
    names = [n for n, _, _ in load_mission("five_stage.waypoints").to_trajectory().stage_intervals()]
    assert names == ["takeoff", "cruise +x", "cruise +y", "cruise -x", "cruise -y", "land"]
    for law, r in _runs(flown).items():
        visits = r["stages"]
        assert [v["stage"] for v in visits] == names
        times = [v["reached_s"] for v in visits]
        assert None not in times, f"{law}: {visits}"
        assert times == sorted(times)
        for v in visits[:-1]:  # each waypoint reached by the end of its stage (with the autopilot's lag)
            assert v["reached_s"] <= v["planned_end_s"] + 1.0, f"{law}: {v}"
    # the companion streamed the stages in the same order
    log = flown["out"] / "runs" / f"improved-seed{SEED}" / "companion.jsonl"
    seen: list[str] = []
    for line in log.read_text().splitlines():
        rec = json.loads(line)
        if rec["type"] == "frame" and (not seen or seen[-1] != rec["stage"]):
            seen.append(rec["stage"])
    assert seen == names
