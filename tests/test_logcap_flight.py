"""Log caps on real processes: a short lockstep ``python -m mission fly`` with tiny ``--log-max-mb`` on both the
SITL's truth log and the companion's log, beside the same flight uncapped.

Every file stays under the cap with whole lines that parse, the companion keeps at most ``--log-keep`` files
(the current one still starts with the run's start and flight records and ends with its end record), and the
truth log, rotated into many files and all kept, scores exactly as the uncapped one (the reader follows them).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from conftest import ROOT, SHORT_MISSION

from flightcore.rotlog import log_files
from sitl.mav.truthlog import TRUTH_COLUMNS

CAP_MB = 0.05
CAP_BYTES = int(CAP_MB * 1_000_000)
COMPANION_KEEP = 2
TRUTH_KEEP = 100
"""Enough for all of the short flight's truth: the scored metrics must equal the uncapped flight's."""
TRUTH_ONLY_KEYS = ("iae_lit_m_s", "iae_dyn_m_s", "peak_dyn_m", "payload_acc_rms_m_s2", "uav_track_rms_m",
                   "flight_s", "sim_s")
FLY_TIMEOUT_S = 300.0
SAME_FLIGHT_REL = 1e-3
"""Two lockstep runs of one flight score within this (a lost file of rows would move IAE_dyn by percents)."""


def _fly(tmp: Path, name: str, companion_args: str, sitl_args: str) -> tuple[dict[str, Any], Path]:
    mission = tmp / "short.waypoints"
    mission.write_text(SHORT_MISSION)
    cmd = [sys.executable, "-m", "mission", "fly", "--scenario", "case1", "--mission", str(mission),
           "--attenuation", "improved", "--seeds", "1", "--lockstep", "--quiet",
           "--json", str(tmp / f"{name}.json"), "--runs-dir", str(tmp / name)]
    if companion_args:
        cmd += ["--companion-args", companion_args]
    if sitl_args:
        cmd += ["--sitl-args", sitl_args]
    env = {**os.environ, "MAVLINK20": "1", "OPENBLAS_NUM_THREADS": "1"}
    res = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=FLY_TIMEOUT_S)
    assert res.returncode == 0, res.stderr + res.stdout
    run = json.loads((tmp / f"{name}.json").read_text())["runs"][0]
    return run, Path(run["run_dir"])


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[dict[str, Any], Path]]:
    tmp = tmp_path_factory.mktemp("logcap")
    return {
        "capped": _fly(tmp, "capped", f"--log-max-mb {CAP_MB} --log-keep {COMPANION_KEEP}",
                       f"--log-max-mb {CAP_MB} --log-keep {TRUTH_KEEP}"),
        "uncapped": _fly(tmp, "uncapped", "", ""),
    }


def _whole_lines(f: Path) -> list[bytes]:
    raw = f.read_bytes()
    assert raw.endswith(b"\n"), f"{f}: last line torn"
    assert len(raw) <= CAP_BYTES, f"{f}: {len(raw)} bytes over the cap"
    return raw.splitlines()


def test_the_companion_log_stays_bounded_and_whole(flights: dict[str, tuple[dict[str, Any], Path]]) -> None:
    _run, d = flights["capped"]
    files = log_files(d / "companion.jsonl")
    assert len(files) == COMPANION_KEEP  # it rotated, and the oldest files went
    for f in files:
        recs = [json.loads(x) for x in _whole_lines(f)]
        assert recs[0]["type"] == "rotated" and [r["type"] for r in recs[1:3]] == ["start", "flight"], f
    current = [json.loads(x) for x in _whole_lines(files[-1])]
    assert current[-1]["type"] == "end" and current[-1]["exit_code"] == 0
    uncapped = (flights["uncapped"][1] / "companion.jsonl").read_bytes().splitlines()
    # the same flight, only less of it kept: the frames it answered with a target, to the one frame by which the
    # landed vehicle's last frame before the companion's exit may differ between two runs on a loaded machine.
    # (Not ``frames``: that also counts the real-time frames before lockstep engages, which depend on wall time.)
    assert abs(json.loads(uncapped[-1])["targets_sent"] - current[-1]["targets_sent"]) <= 1


def test_the_truth_log_rotates_whole_and_scores_as_the_uncapped_one(
        flights: dict[str, tuple[dict[str, Any], Path]]) -> None:
    run, d = flights["capped"]
    ref_run, ref_dir = flights["uncapped"]
    files = log_files(d / "truth.csv")
    assert 2 < len(files) <= TRUTH_KEEP
    header = ",".join(TRUTH_COLUMNS).encode()
    rows: list[bytes] = []
    for f in files:
        lines = _whole_lines(f)
        assert lines[0] == header, f  # each file readable on its own
        for line in lines[1:]:
            assert len([float(v) for v in line.split(b",")]) == len(TRUTH_COLUMNS)
        rows += lines[1:]
    # nothing lost, nothing repeated: the rows' times run on frame by frame across the files, as many as uncapped
    t_col = TRUTH_COLUMNS.index("t_s")
    times = [float(r.split(b",")[t_col]) for r in rows]
    steps = {round(b - a, 6) for a, b in zip(times, times[1:], strict=False)}
    assert len(steps) == 1 and min(steps) > 0.0, steps
    ref_rows = (ref_dir / "truth.csv").read_bytes().splitlines()[1:]
    assert abs(len(rows) - len(ref_rows)) <= 1
    # and the reader follows the files: the capped flight scores as the uncapped one. Two lockstep flights are
    # not always bit-identical (seen once in CI, 2026-12-23: the truth differed from the take-off's third frame,
    # cause not found; IAE_dyn 2.05565 against 2.05568), hence a relative tolerance far below any real loss
    for k in TRUTH_ONLY_KEYS:
        assert run[k] == pytest.approx(ref_run[k], rel=SAME_FLIGHT_REL), k
