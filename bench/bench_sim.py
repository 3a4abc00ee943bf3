"""Wall time of in-process flights: the bare closed loop, one flight with estimator and law, and a batch.

    .venv/bin/python bench/bench_sim.py            # all three parts
    .venv/bin/python bench/bench_sim.py --quick    # skip the batch

Prints steps/s and the real-time factor of a 100 s five-stage flight at 1 kHz physics (target <= 3 s), one
flight with the Kalman filter and the improved law (target <= 4 s), and 5 seeds x 3 laws x 2 cases over the
machine's cores (target <= 90 s). Figures depend on the machine's load: compare ratios from one run.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from flightcore.missionfile import load_mission  # noqa: E402
from mission.simulate import RunSpec, default_workers, run_many, run_one  # noqa: E402
from sitl.params import load_scenario  # noqa: E402
from sitl.sim import run  # noqa: E402


def bench_bare(repeats: int) -> None:
    sc = load_scenario("case1")
    ref = load_mission(sc.mission).to_trajectory()
    best = min(run(sc, ref, seed=1).meta["wall_s"] for _ in range(repeats))
    steps = sc.duration_s / sc.plant.dt_s
    print(
        f"bare closed loop (plant+gust+autopilot+sensors), {sc.duration_s:.0f} s at {1 / sc.plant.dt_s:.0f} Hz: "
        f"{best:.2f} s wall (best of {repeats}), {steps / best:,.0f} steps/s, RTF {sc.duration_s / best:.1f}x "
        f"[target <= 3 s]"
    )


def bench_companion(repeats: int) -> None:
    best = min(run_one(RunSpec("case1", "improved", 1))["wall_s"] for _ in range(repeats))
    print(f"one flight with Kalman filter + improved law: {best:.2f} s wall (best of {repeats}) [target <= 4 s]")


def bench_batch() -> None:
    specs = [RunSpec(c, law, s) for c in ("case1", "case2") for law in ("off", "paper", "improved") for s in range(5)]
    t0 = time.perf_counter()
    run_many(specs)
    wall = time.perf_counter() - t0
    print(
        f"batch 5 seeds x 3 laws x 2 cases = {len(specs)} flights on {default_workers()} workers: {wall:.1f} s "
        f"[target <= 90 s]"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip the batch")
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    bench_bare(a.repeats)
    bench_companion(a.repeats)
    if not a.quick:
        bench_batch()


if __name__ == "__main__":
    main()
