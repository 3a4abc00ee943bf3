"""Online identification on held-out seeds: the improved law with and without it, against ``off``.

Seeds 100-119 (never used for tuning), ideal sensors, cases 1 and 2 by default. Each seed flies ``off``, ``improved``
with the exact declared model, and ``improved`` with a declared payload mass and stiffness each scaled by a random
draw in [0.7, 1.3] (one draw per seed, ``numpy.random.default_rng(2026)``), once with identification (the
default) and once without. Prints, per case and condition, the per-seed median and worst IAE_dyn reduction and
payload acceleration RMS over ``off`` of the same seed.

Run: ``python bench/bench_identify.py [--scenarios case1,case2] [--workers 2]`` (about 3 minutes on 2 cores).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from mission.simulate import RunSpec, run_one  # noqa: E402

SEEDS = range(100, 120)
DRAW_RNG_SEED = 2026
SCALE_RANGE = (0.7, 1.3)
PERCENT = 100.0


def _fly(job: tuple[str, int, str, float, float, bool]) -> tuple[tuple, float, float]:
    scenario, seed, law, mass_scale, stiffness_scale, identify = job
    r = run_one(RunSpec(scenario=scenario, law=law, seed=seed, model_mass_scale=mass_scale,
                        model_stiffness_scale=stiffness_scale, overrides={"identify": {"enabled": identify}}))
    return job, r["iae_dyn_m_s"], r["payload_acc_rms_m_s2"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="case1,case2")
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    rng = np.random.default_rng(DRAW_RNG_SEED)
    draws = {s: (float(rng.uniform(*SCALE_RANGE)), float(rng.uniform(*SCALE_RANGE))) for s in SEEDS}
    scenarios = a.scenarios.split(",")
    jobs = []
    for sc in scenarios:
        for s in SEEDS:
            ms, ks = draws[s]
            jobs += [(sc, s, "off", 1.0, 1.0, True), (sc, s, "improved", 1.0, 1.0, True),
                     (sc, s, "improved", ms, ks, True), (sc, s, "improved", ms, ks, False)]
    with ProcessPoolExecutor(a.workers) as ex:
        res = list(ex.map(_fly, jobs))
    off = {(j[0], j[1]): (iae, acc) for j, iae, acc in res if j[2] == "off"}
    conditions = (("exact model", lambda j: j[3] == 1.0 and j[4] == 1.0),
                  ("model error, identification on", lambda j: (j[3], j[4]) != (1.0, 1.0) and j[5]),
                  ("model error, identification off", lambda j: (j[3], j[4]) != (1.0, 1.0) and not j[5]))
    for sc in scenarios:
        for label, pick in conditions:
            reds, accs = [], []
            for j, iae, acc in res:
                if j[0] == sc and j[2] == "improved" and pick(j):
                    o_iae, o_acc = off[(sc, j[1])]
                    reds.append(PERCENT * (1.0 - iae / o_iae))
                    accs.append(acc / o_acc)
            print(f"{sc}, {label}: IAE_dyn reduction median {statistics.median(reds):.1f} %, worst {min(reds):.1f} %;"
                  f" payload acceleration / off median {statistics.median(accs):.2f}, worst {max(accs):.2f}"
                  f" ({len(reds)} seeds)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
