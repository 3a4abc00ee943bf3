"""Real payloads 0.5x-1.5x case 1's mass, the companion's vehicle file as shipped: does identification find them?

Case 1 with the TRUE payload mass (sitl/scenarios/case1.toml [plant.payload] mass_kg, 0.44 kg) scaled by each of
``--scales``; the companion keeps its vehicle file (paper_case1, declared 0.44 kg). Per scale and seed it flies
``off``, ``improved`` with the declaration as shipped (identification on, the default) and ``improved`` with the
exact declaration (``model_mass_scale`` = the true scale; identification on as well) as the reference. At scale 1
the two improved flights are the same flight, flown once. Prints, per scale and condition, the per-seed median and
worst IAE_dyn reduction and the worst payload acceleration RMS over ``off`` of the same seed, the gap in points
between the shipped and the exact declaration's medians; the identified payload mass and stiffness at the end of
the flight against the truth (median and worst relative error) and the first time after which the mass stays within
``CONVERGED_REL`` of the truth (median and worst; "never" if it does not); thrust saturation and crashes.

Run: ``python bench/bench_payloads.py [--scales 0.5,0.75,1,1.25,1.5] [--sensors ideal] [--first-seed 200]
[--seeds 10] [--workers 1] [--save FILE.json]`` (about 2 s a flight on one core once numba's cache is warm: the
default's 140 flights in about 5 minutes).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from mission.simulate import RunSpec, run_one  # noqa: E402

CASE1_PAYLOAD_KG = 0.44
"""sitl/scenarios/case1.toml's [plant.payload] mass_kg (and paper_case1's declared payload_mass_kg)."""
CASE1_STIFFNESS_N_M = 15.0
"""sitl/scenarios/case1.toml's [plant.payload] stiffness_n_m (not scaled here)."""
CASE1_THRUST_MAX_N = 60.0
"""sitl/scenarios/case1.toml's [plant.actuator] thrust_max_n."""
SATURATION_MARGIN_N = 1e-6
CONVERGED_REL = 0.10
"""The identified mass counts as converged once it stays within this relative error of the truth."""
PERCENT = 100.0
SHIPPED, EXACT = "shipped declaration, identification on", "exact declaration"


def _end_err(v: np.ndarray, truth: float) -> float:
    """Relative error of a diagnostic's last finite value (nan: it never had one)."""
    fin = np.isfinite(v)
    return float(v[fin][-1] / truth - 1.0) if fin.any() else math.nan


def _id_stats(log: dict, true_kg: float) -> tuple[float, float]:
    """Identified payload mass's relative error at the end of the flight, and the first frame time after which
    it stays within CONVERGED_REL of ``true_kg`` (inf: never)."""
    t, m = log["frame_t"], log["diag_id_mass_kg"]
    fin = np.isfinite(m)
    end_err = _end_err(m, true_kg)
    bad = ~(fin & (np.abs(m / np.where(fin, true_kg, 1.0) - 1.0) <= CONVERGED_REL))
    if bad[-1]:
        return end_err, math.inf
    last_bad = np.flatnonzero(bad)
    return end_err, float(t[last_bad[-1] + 1] if last_bad.size else t[0])


def _fly(job: tuple[float, int, str, str]) -> dict:
    scale, seed, cond, sensors = job
    law = "off" if cond == "off" else "improved"
    true_kg = scale * CASE1_PAYLOAD_KG
    r = run_one(RunSpec("case1", law, seed, sensors=sensors, model_mass_scale=scale if cond == EXACT else 1.0,
                        keep_log=True, scenario_overrides={"plant": {"payload": {"mass_kg": true_kg}}}))
    log = r.pop("log")
    thrust = log["u"][:, 0]
    out = {"job": job, "iae": r["iae_dyn_m_s"], "acc": r["payload_acc_rms_m_s2"], "crashed": r["crashed"],
           "thrust_peak_n": float(thrust.max()),
           "saturated_s": float(np.mean(thrust >= CASE1_THRUST_MAX_N - SATURATION_MARGIN_N)) * float(r["sim_s"])}
    if law == "improved":
        out["id_err"], out["id_conv_s"] = _id_stats(log, true_kg)
        out["id_k_err"] = _end_err(log["diag_id_stiffness_n_m"], CASE1_STIFFNESS_N_M)
    return out


def _fmt_s(v: float) -> str:
    return "never" if math.isinf(v) else f"{v:.1f} s"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scales", default="0.5,0.75,1,1.25,1.5", help="true payload mass / case 1's 0.44 kg")
    ap.add_argument("--sensors", choices=("ideal", "realistic"), default="ideal")
    ap.add_argument("--first-seed", type=int, default=200)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--save", type=Path, default=None, help="also write the per-flight results here (JSON)")
    ap.add_argument("--load", type=Path, default=None, help="print the tables of a --save file, fly nothing")
    a = ap.parse_args()
    scales = [float(s) for s in a.scales.split(",")]
    seeds = range(a.first_seed, a.first_seed + a.seeds)
    jobs = [(sc, s, cond, a.sensors) for sc in scales for s in seeds
            for cond in (("off", SHIPPED) if sc == 1.0 else ("off", SHIPPED, EXACT))]
    if a.load:
        flights = json.loads(a.load.read_text())
    else:
        with ProcessPoolExecutor(a.workers) as ex:
            flights = list(ex.map(_fly, jobs))
        if a.save:
            a.save.write_text(json.dumps(flights))
    res = {tuple(r["job"][:3]): r for r in flights}
    for sc in scales:
        print(f"payload x{sc:g} ({sc * CASE1_PAYLOAD_KG:.3f} kg true, 0.44 kg declared), {a.sensors} sensors, "
              f"seeds {seeds.start}-{seeds.stop - 1}:")
        meds = {}
        for cond in (EXACT, SHIPPED):
            fl = [res.get((sc, s, cond)) or res[(sc, s, SHIPPED)] for s in seeds]
            off = [res[(sc, s, "off")] for s in seeds]
            red = [PERCENT * (1.0 - f["iae"] / o["iae"]) for f, o in zip(fl, off, strict=True)]
            acc = [f["acc"] / o["acc"] for f, o in zip(fl, off, strict=True)]
            errs = [abs(f["id_err"]) for f in fl]
            k_errs = [abs(f["id_k_err"]) for f in fl]
            conv = [f["id_conv_s"] for f in fl]
            meds[cond] = statistics.median(red)
            print(f"  {cond:40s} IAE_dyn reduction median {meds[cond]:5.1f} %, worst {min(red):6.1f} % (seed "
                  f"{seeds[red.index(min(red))]}) | acc / off median {statistics.median(acc):.2f}, worst "
                  f"{max(acc):.2f} (seed {seeds[acc.index(max(acc))]}) | identified mass at the end: |error| median "
                  f"{PERCENT * statistics.median(errs):.1f} %, worst {PERCENT * max(errs):.1f} %; within "
                  f"{PERCENT * CONVERGED_REL:.0f} % from median {_fmt_s(statistics.median(conv))}, worst "
                  f"{_fmt_s(max(conv))}; stiffness at the end: |error| median "
                  f"{PERCENT * statistics.median(k_errs):.1f} %, worst {PERCENT * max(k_errs):.1f} %")
        every = [r for (s_, _, _), r in res.items() if s_ == sc]
        print(f"  gap (exact - shipped medians) {meds[EXACT] - meds[SHIPPED]:.1f} points | thrust peak "
              f"{max(r['thrust_peak_n'] for r in every):.1f} N of {CASE1_THRUST_MAX_N:.0f}, at the limit "
              f"{max(r['saturated_s'] for r in every):.3f} s at most | crashed "
              f"{sum(r['crashed'] for r in every)} of {len(every)} flights")
    return 0


if __name__ == "__main__":
    sys.exit(main())
