"""Scoring of a MAVLink flight: the SITL's truth log and the companion's log in, the run record out (pure).

The truth log is scored with ``mission.metrics.compute_metrics`` exactly as ``simulate`` scores its in-process
log; the companion log gives mission time zero and the estimates. No process or socket here (``mission.fly``).
Both logs may be rotated (``flightcore.rotlog``): their files are read oldest first, as one log.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from companion.flightlog import log_lines
from flightcore.missionfile import load_mission
from flightcore.rotlog import log_files
from flightcore.trajectory import Trajectory
from flightcore.units import MS_PER_S
from mission.metrics import compute_metrics, crashed_from_states, first_stage_end_s
from sitl.params import Scenario

TRUTH_LOG = "truth.csv"
COMPANION_LOG = "companion.jsonl"
TIME_TOL_S = 1e-6
STAGE_TOL_M = 0.5
"""A stage counts as visited when the true UAV comes within this of the stage's end point (after the last)."""
LANDED_Z_M = 0.1
STATE_COLUMNS = 14
MAX_WARNINGS_KEPT = 20
"""Companion warnings (failsafes, lockstep fallbacks) copied into a run record, the first ones; all are counted."""


class FlyError(RuntimeError):
    """A flight that did not complete (the message names the run folder)."""


def truth_rows(files: list[Path]) -> tuple[list[str], list[str]]:
    """The column names and the data lines of a truth log's files (oldest first; each starts with the columns)."""
    header: list[str] | None = None
    rows: list[str] = []
    for f in files:
        with open(f, encoding="utf-8") as fh:
            cols = fh.readline().strip().split(",")
            if header is not None and cols != header:
                raise FlyError(f"{f}: truth log columns differ from those of {files[0]}")
            header = cols
            rows.extend(line for line in fh if line.endswith("\n"))
    if header is None:
        raise FlyError(f"{files}: no truth log")
    return header, rows


def read_truth(path: Path) -> dict[str, np.ndarray]:
    """The SITL truth CSV (and its rotated files) as columns (first flight only)."""
    files = log_files(path)
    if not files:
        raise FlyError(f"{path}: no truth log")
    header, rows = truth_rows(files)
    data = np.loadtxt(rows, delimiter=",", ndmin=2) if rows else np.empty((0, len(header)))
    if data.shape[0] == 0:
        raise FlyError(f"{path}: no flight in the truth log")
    cols = {name: data[:, i] for i, name in enumerate(header)}
    first = cols["flight"] == cols["flight"][0]
    return {k: v[first] for k, v in cols.items()}


def read_companion_log(path: Path) -> dict[str, Any]:
    """start / flight / end records, and the frames as arrays (ms, zp_hat, d_est, corr); rotated files too."""
    out: dict[str, Any] = {"events": []}
    ms: list[int] = []
    cols: dict[str, list[float]] = {"zp_hat": [], "d_est": [], "corr": [], "nis": []}
    stages: list[str] = []
    sent: list[str] = []
    if not log_files(path):
        raise FlyError(f"{path}: no companion log")
    for line in log_lines(path):  # whole lines only (a line cut by a kill is left out)
        rec = json.loads(line)
        kind = rec["type"]
        if kind == "frame":
            ms.append(rec["ms"])
            for k in cols:
                v = rec[k]
                cols[k].append(math.nan if v is None else float(v))
            stages.append(rec["stage"])
            sent.append(rec["sent"])
        elif kind in ("start", "flight", "end"):
            out[kind] = rec
        elif kind == "event":
            out["events"].append(rec)
    out["ms"] = np.asarray(ms, dtype=np.int64)
    out.update({k: np.asarray(v, dtype=float) for k, v in cols.items()})
    out["stage"] = stages
    out["sent"] = sent
    if "flight" not in out:
        raise FlyError(f"{path}: the companion never flew (no flight record)")
    return out


def stage_visits(t_s: np.ndarray, pos_m: np.ndarray, ref: Trajectory) -> list[dict[str, Any]]:
    """When the true UAV reached each stage's end point, in stage order (``reached_s`` None if it did not).

    The land stage counts as reached when the vehicle is on the ground (z < LANDED_Z_M) after the previous
    stage: the autopilot's LAND flies it, not the mission's descent.
    """
    out: list[dict[str, Any]] = []
    i0 = 0
    for name, _t0, t1 in ref.stage_intervals():
        end = np.array(ref.sample(t1 - TIME_TOL_S).pos if name != "land" else ref.end_pos_m)
        if name == "land":
            hit = np.nonzero(pos_m[i0:, 2] < LANDED_Z_M)[0]
        else:
            hit = np.nonzero(np.linalg.norm(pos_m[i0:] - end, axis=1) < STAGE_TOL_M)[0]
        if len(hit) == 0:
            out.append({"stage": name, "planned_end_s": t1, "reached_s": None})
            i0 = len(t_s)
            continue
        i0 += int(hit[0])
        out.append({"stage": name, "planned_end_s": t1, "reached_s": float(t_s[i0])})
    return out


def score_run(run_dir: Path, sc: Scenario, mission: str, law: str, seed: int, keep_log: bool = False) -> dict:
    """The JSON run record of one MAVLink flight, from its truth log and companion log."""
    truth = read_truth(run_dir / TRUTH_LOG)
    clog = read_companion_log(run_dir / COMPANION_LOG)
    ref = load_mission(mission).to_trajectory()
    fl = clog["flight"]
    # truth t_s is the SITL's physics time, zero at its take-off frame; mission time zero is a frame too
    shift_s = (fl["takeoff_ms"] - fl["mission_t0_ms"]) / MS_PER_S
    t_all = truth["t_s"] + shift_s
    pos_all = np.column_stack([truth["x"], truth["y"], truth["z"]])
    win = (t_all >= -TIME_TOL_S) & (t_all <= sc.duration_s + TIME_TOL_S)
    t = t_all[win]
    samples = [ref.sample(max(0.0, ti)) for ti in t]
    ref_arr = np.array([(*r.pos, *r.vel, *r.acc) for r in samples])
    stage = np.array([r.stage for r in samples], dtype=int)
    # the companion's estimates beside the truth of the same frame
    c_t = (clog["ms"] - fl["mission_t0_ms"]) / MS_PER_S
    key_truth = np.round(t * MS_PER_S).astype(np.int64)
    key_comp = np.round(c_t * MS_PER_S).astype(np.int64)
    idx = np.searchsorted(key_truth, key_comp)
    ok = (idx < len(key_truth)) & (key_comp >= 0)
    ok[ok] &= key_truth[idx[ok]] == key_comp[ok]
    zp_hat = clog["zp_hat"][ok]
    zp_at_hat = truth["zp"][win][idx[ok]]
    m = compute_metrics(
        t_s=t,
        zp_m=truth["zp"][win],
        azp_m_s2=truth["azp"][win],
        uav_pos_m=pos_all[win],
        ref_pos_m=ref_arr[:, 0:3],
        rest_length_m=sc.plant.payload.rest_length_m,
        sag_m=sc.sag_m,
        acc_from_s=first_stage_end_s(t, stage),
        zp_hat_m=zp_hat,
        zp_at_hat_m=zp_at_hat,
    )
    start, end = clog.get("start", {}), clog.get("end", {})
    warnings = [{"t": e.get("t"), "text": e.get("text")} for e in clog["events"]
                if e.get("level") in ("warning", "error")]  # fmt: skip
    rec: dict[str, Any] = {
        "attenuation": law,
        "seed": seed,
        **m.as_dict(),
        "sim_s": float(t[-1]) if len(t) else 0.0,
        "flight_s": float(truth["t_s"][-1]),
        "estimator": start.get("estimator"),
        "vehicle": start.get("vehicle"),
        "slack_events": None,
        "run_dir": str(run_dir),
        "stages": stage_visits(t_all, pos_all, ref),
        "latency_us": end.get("latency_us"),
        "bad_datagrams": end.get("bad_datagrams"),
        "diverged": end.get("diverged"),
        "mission_t0_ms": fl["mission_t0_ms"],
        "companion_warnings": len(warnings),
        "companion_warning_texts": warnings[:MAX_WARNINGS_KEPT],
        "crashed": bool(truth["crashed"].any()) if "crashed" in truth
        else crashed_from_states(truth["z"], truth["vz"], truth["phi"], truth["theta"]),
    }
    if keep_log:
        rec["log"] = plot_log(truth, win, t, ref_arr, stage, clog, c_t, ok, idx, sc)
    return rec


def plot_log(truth: dict[str, np.ndarray], win: np.ndarray, t: np.ndarray, ref_arr: np.ndarray,
             stage: np.ndarray, clog: dict[str, Any], c_t: np.ndarray, ok: np.ndarray, idx: np.ndarray,
             sc: Scenario) -> dict[str, np.ndarray]:
    """A ``mission.plots.plot_runs`` log (keys as ``simulate``'s keep_log) from the truth and companion logs.

    The truth log has no wind or body rates: those columns are NaN (the gust figure stays empty).
    """
    n = len(t)
    state = np.full((n, STATE_COLUMNS), math.nan)
    for i, k in enumerate(("x", "y", "z", "phi", "theta", "psi", "zp", "vx", "vy", "vz")):
        state[:, i] = truth[k][win]
    state[:, 13] = truth["vzp"][win]
    target = np.full((n, 9), math.nan)
    target[:, 0:3] = np.column_stack([truth["tgt_x"][win], truth["tgt_y"][win], truth["tgt_z"][win]])
    return {
        "t": t,
        "state": state,
        "ref": ref_arr,
        "azp": truth["azp"][win],
        "tension": truth["tension"][win],
        "target": target,
        "wind": np.full((n, 3), math.nan),
        "stage": stage,
        "frame_t": c_t[ok],
        "frame_zp": truth["zp"][win][idx[ok]],
        "diag_zp_hat_m": clog["zp_hat"][ok],
        "diag_d_est_m": clog["d_est"][ok],
        "diag_correction_m": clog["corr"][ok],
        "sag_m": np.array(sc.sag_m),
        "rest_length_m": np.array(sc.plant.payload.rest_length_m),
    }


# ------------------------------------------------------------------ many flights
