"""Gust level, window and axes, and another mission, on seeds nothing was tuned on: the improved law against off.

Case 1's gust scaled 0.25x-2.5x, moved to 55-75 s, on three axes, the circle mission, and case 2's vehicle
in case 1's gust x0.25 and x2.5 (case 2's own is about x1.4); per condition the
per-seed median and worst IAE_dyn reduction and the worst payload acceleration over ``off`` of the same seed.

Run: ``python bench/bench_gusts.py [--sensors ideal] [--first-seed 300] [--seeds 10] [--workers 2]``
(about 6 minutes on 2 cores for 10 seeds).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mission.metrics import against_off  # noqa: E402
from mission.simulate import RunSpec, run_many  # noqa: E402

CASE1_GUST_SCALE = 1.5
"""sitl/scenarios/case1.toml's [gust] scale."""
CONDITIONS: dict[str, tuple[str, dict]] = {
    "gust x0.25": ("case1", {"gust": {"scale": 0.25 * CASE1_GUST_SCALE}}),
    "gust x0.5": ("case1", {"gust": {"scale": 0.5 * CASE1_GUST_SCALE}}),
    "gust x1": ("case1", {}),
    "gust x2.5": ("case1", {"gust": {"scale": 2.5 * CASE1_GUST_SCALE}}),
    "gust x1 at 55-75 s": ("case1", {"gust": {"t_on_s": 55.0, "t_off_s": 75.0}}),
    "gust x1, 3 axes": ("case1", {"gust": {"axes": ["u", "v", "w"]}}),
    "circle mission": ("circle", {}),
    "case 2 vehicle, x0.25": ("case2", {"gust": {"scale": 0.25 * CASE1_GUST_SCALE}}),
    "case 2 vehicle, x2.5": ("case2", {"gust": {"scale": 2.5 * CASE1_GUST_SCALE}}),
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sensors", choices=("ideal", "realistic"), default="ideal")
    ap.add_argument("--first-seed", type=int, default=300)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    seeds = range(a.first_seed, a.first_seed + a.seeds)
    specs, tags = [], []
    for name, (scenario, overrides) in CONDITIONS.items():
        for s in seeds:
            for law in ("off", "improved"):
                specs.append(RunSpec(scenario, law, s, sensors=a.sensors, scenario_overrides=overrides))
                tags.append((name, s, law))
    res = dict(zip(tags, run_many(specs, a.workers), strict=True))
    for name in CONDITIONS:
        red, acc = against_off([res[(name, s, "improved")] for s in seeds], [res[(name, s, "off")] for s in seeds])
        print(f"{a.sensors} {name:20s} IAE_dyn reduction median {statistics.median(red):5.1f} %, worst "
              f"{min(red):6.1f} % | payload acceleration / off median {statistics.median(acc):.2f}, worst "
              f"{max(acc):.2f} ({len(red)} seeds)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
