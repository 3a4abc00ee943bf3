"""Seeds whose updraft outweighs the vehicle: time at the thrust floor and where the payload's IAE_dyn goes.

An updraft whose force exceeds the vehicle's weight lifts it with the thrust at its floor whatever the companion
sends (case 2, seed 203: about 36 N against 24 N for 2.8 s, 10 m up). Per seed, for ``off`` and ``improved``: the
time at the floor, the main floor episode (the longest run, gaps under ``MERGE_GAP_S`` merged), the UAV's
highest excursion above the reference, and IAE_dyn split into before the episode, the lift (from ``LEAD_S``
before its first floor sample to its last), the ``RECOVERY_S`` after it and the rest; for ``improved`` also how
long the supervisor's weight was below one half and its weakest input then. The issue lets such seeds be listed
apart with these figures.

Run: ``python bench/bench_floor.py --scenario case2 --seed-list 203,205 [--workers 1]`` (a few seconds a flight);
``--first-seed 200 --seeds 20 --min-floor-s 0.5`` lists the seeds of a range that spend that long at the floor.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.supervisor import INPUTS  # noqa: E402
from mission.metrics import dyn_deviation_m  # noqa: E402
from mission.simulate import RunSpec, run_many  # noqa: E402
from sitl.autopilot import THRUST_FLOOR_N  # noqa: E402

FLOOR_TOL = 1.001
"""A thrust within this factor of the floor is at it."""
MERGE_GAP_S = 1.0
"""Floor runs this close together are one episode."""
LEAD_S = 0.3
"""The lift's window starts this long before the episode's first floor sample (the gust's onset)."""
RECOVERY_S = 8.0
"""The recovery's window after the episode (the autopilot brings a 10 m excursion back in about 6 s)."""
WEAK_WEIGHT = 0.5
PERCENT = 100.0


def floor_episode(t: np.ndarray, thrust_n: np.ndarray) -> tuple[float, float, float] | None:
    """(total time at the floor, start and end of the longest episode) or None if the thrust never reached it."""
    at = thrust_n <= THRUST_FLOOR_N * FLOOR_TOL
    if not at.any():
        return None
    dt = np.diff(t, append=t[-1])
    idx = np.nonzero(at)[0]
    runs: list[list[int]] = [[idx[0], idx[0]]]
    for i in idx[1:]:
        if t[i] - t[runs[-1][1]] <= MERGE_GAP_S:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    a, b = max(runs, key=lambda r: float(np.sum(dt[r[0]:r[1] + 1][at[r[0]:r[1] + 1]])))
    return float(np.sum(dt[at])), float(t[a]), float(t[b])


def iae_split(log: dict, episode: tuple[float, float, float] | None) -> tuple[float, ...]:
    """IAE_dyn (m s) in total and before / in the lift / in the recovery / after, around the episode."""
    t, zp = log["t"], log["state"][:, 6]
    dev = dyn_deviation_m(zp, log["ref"][:, 2], float(log["rest_length_m"]), float(log["sag_m"]))
    total = float(np.trapezoid(dev, t))
    if episode is None:
        return total, total, 0.0, 0.0, 0.0
    _, a, b = episode
    edges = (t[0], a - LEAD_S, b, b + RECOVERY_S, t[-1] + 1.0)
    parts = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        m = (t >= lo) & (t < hi)
        parts.append(float(np.trapezoid(dev[m], t[m])))
    return total, *parts


def supervisor_note(log: dict) -> str:
    """How long the supervisor's weight was below one half, and its weakest input then."""
    w = log.get("diag_weight")
    if w is None:
        return ""
    ft = log["frame_t"]
    weak = w < WEAK_WEIGHT
    span = float(np.sum(np.diff(ft, append=ft[-1])[weak]))
    if not weak.any():
        return "weight >= 0.5 throughout"
    means = [float(np.mean(log[f"diag_health_{k}"][weak])) for k in INPUTS]
    return f"weight < {WEAK_WEIGHT} for {span:.1f} s (weakest: {INPUTS[int(np.argmin(means))]})"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="case2")
    ap.add_argument("--sensors", choices=("ideal", "realistic"), default="ideal")
    ap.add_argument("--seed-list", default="")
    ap.add_argument("--first-seed", type=int, default=200)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--min-floor-s", type=float, default=0.0, help="list only seeds with as long at the floor")
    ap.add_argument("--workers", type=int, default=1)
    a = ap.parse_args()
    seeds = ([int(s) for s in a.seed_list.split(",")] if a.seed_list
             else list(range(a.first_seed, a.first_seed + a.seeds)))
    laws = ("off", "improved")
    for s in seeds:  # a seed at a time: the logs are large
        res = run_many([RunSpec(a.scenario, law, s, sensors=a.sensors, keep_log=True) for law in laws], a.workers)
        logs = {law: res[j]["log"] for j, law in enumerate(laws)}
        eps = {law: floor_episode(logs[law]["t"], logs[law]["u"][:, 0]) for law in laws}
        if max((e[0] if e else 0.0) for e in eps.values()) < a.min_floor_s:
            continue
        splits = {law: iae_split(logs[law], eps["off"] or eps["improved"]) for law in laws}
        red = PERCENT * (1.0 - splits["improved"][0] / splits["off"][0])
        acc = res[1]["payload_acc_rms_m_s2"] / res[0]["payload_acc_rms_m_s2"]
        print(f"{a.scenario} seed {s}: IAE_dyn reduction {red:.1f} %, payload acceleration / off {acc:.2f}")
        for law in laws:
            e, (tot, before, lift, rec, rest) = eps[law], splits[law]
            lg = logs[law]
            above = float(np.max(lg["state"][:, 2] - lg["ref"][:, 2]))
            floor = f"{e[0]:.2f} s at the floor, longest {e[1]:.2f}-{e[2]:.2f} s" if e else "never at the floor"
            print(f"  {law:8s} {floor}; {above:.2f} m above the reference at most; IAE_dyn {tot:.2f} = before "
                  f"{before:.2f} + lift {lift:.2f} + recovery {rec:.2f} + rest {rest:.2f} m s"
                  + (f"; {supervisor_note(lg)}" if law != "off" else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
