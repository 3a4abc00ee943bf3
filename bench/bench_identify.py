"""Online identification on held-out seeds: the improved law with and without it, against ``off``.

Seeds 100-119 by default (never used for tuning; ``--first-seed 200`` for another held-out set), ideal sensors
(``--sensors realistic``: the noisy profile), cases 1 and 2 by default. Each seed flies ``off``, ``improved`` with
the exact declared model, and ``improved`` with a declared payload mass and stiffness each scaled by a random
draw in [0.7, 1.3] (one draw per seed, ``numpy.random.default_rng(2026 + first seed)``), once with identification (the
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

FIRST_SEED, N_SEEDS = 100, 20
DRAW_RNG_SEED = 2026
SCALE_RANGE = (0.7, 1.3)
PERCENT = 100.0


def _fly(job: tuple[str, int, str, float, float, bool, str, str | None]) -> tuple[tuple, float, float]:
    scenario, seed, law, mass_scale, stiffness_scale, identify, sensors, tuning = job
    r = run_one(RunSpec(scenario=scenario, law=law, seed=seed, sensors=sensors, model_mass_scale=mass_scale,
                        model_stiffness_scale=stiffness_scale, tuning=tuning,
                        overrides={"identify": {"enabled": identify}}))
    return job, r["iae_dyn_m_s"], r["payload_acc_rms_m_s2"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="case1,case2")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sensors", choices=("ideal", "realistic"), default="ideal")
    ap.add_argument("--first-seed", type=int, default=FIRST_SEED, help="held-out seeds from here (default 100)")
    ap.add_argument("--seeds", type=int, default=N_SEEDS, help="how many (default 20)")
    ap.add_argument("--tuning", default=None, help="companion tuning file (e.g. identify_excitation)")
    a = ap.parse_args()
    seeds = range(a.first_seed, a.first_seed + a.seeds)
    rng = np.random.default_rng(DRAW_RNG_SEED + a.first_seed)  # other seeds, other draws
    draws = {s: (float(rng.uniform(*SCALE_RANGE)), float(rng.uniform(*SCALE_RANGE))) for s in seeds}
    scenarios = a.scenarios.split(",")
    jobs = []
    for sc in scenarios:
        for s in seeds:
            ms, ks = draws[s]
            jobs += [(sc, s, law, m, k, idn, a.sensors, a.tuning) for law, m, k, idn in (
                ("off", 1.0, 1.0, True), ("improved", 1.0, 1.0, True), ("improved", ms, ks, True),
                ("improved", ms, ks, False))]
    with ProcessPoolExecutor(a.workers) as ex:
        res = list(ex.map(_fly, jobs))
    off = {(j[0], j[1]): (iae, acc) for j, iae, acc in res if j[2] == "off"}
    conditions = (("exact model", lambda j: j[3] == 1.0 and j[4] == 1.0),
                  ("model error, identification on", lambda j: (j[3], j[4]) != (1.0, 1.0) and j[5]),
                  ("model error, identification off", lambda j: (j[3], j[4]) != (1.0, 1.0) and not j[5]))
    for sc in scenarios:
        for label, pick in conditions:
            reds, accs, seeds = [], [], []
            for j, iae, acc in res:
                if j[0] == sc and j[2] == "improved" and pick(j):
                    o_iae, o_acc = off[(sc, j[1])]
                    reds.append(PERCENT * (1.0 - iae / o_iae))
                    accs.append(acc / o_acc)
                    seeds.append(j[1])
            print(f"{sc}, {a.sensors} sensors, {label}: IAE_dyn reduction median {statistics.median(reds):.1f} %, "
                  f"worst {min(reds):.1f} % (seed {seeds[reds.index(min(reds))]}); payload acceleration / off median "
                  f"{statistics.median(accs):.2f}, worst {max(accs):.2f} (seed {seeds[accs.index(max(accs))]}) "
                  f"({len(reds)} seeds)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
