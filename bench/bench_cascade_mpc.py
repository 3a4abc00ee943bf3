"""What the cascade law costs per telemetry frame, with its planner (``companion.cascade_mpc``) and without.

Flies one in-process flight of ``--scenario`` (ideal sensors) with the improved law and times every call of the
law's ``target`` (the per-frame work the law adds to the companion: the feed-forward, the integrator's reading,
and the plan when one is due), first with the planner (``CascadeLawParams.planned()``), then with the default
clipped LQR (``CascadeLawParams.clipped()``). Prints the mean and the 99th percentile per frame in ms, and both
divided by the figure of ``--calib`` (a machine's speed: ``python /work/shared/tools/calib.py`` prints it), so
runs on loaded or different machines compare.

Run: ``python bench/bench_cascade_mpc.py [--scenario case1_arducopter] [--seed 0] [--calib 2.0]``
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

import companion.laws_cascade as laws_cascade  # noqa: E402
from mission.simulate import RunSpec, run_one  # noqa: E402

MS_PER_S = 1e3
PERCENTILE = 99.0


def timed_flight(scenario: str, seed: int, planner: bool) -> np.ndarray:
    """Seconds per ``CascadeLaw.target`` call over one flight."""
    calls: list[float] = []
    original_target = laws_cascade.CascadeLaw.target
    original_params = laws_cascade.CascadeLawParams

    def target(self, t_s, ref, est):  # noqa: ANN001, ANN202 - the law's own signature
        t0 = time.process_time()
        out = original_target(self, t_s, ref, est)
        calls.append(time.process_time() - t0)
        return out

    laws_cascade.CascadeLaw.target = target
    laws_cascade.CascadeLawParams = original_params.planned if planner else original_params.clipped
    try:
        run_one(RunSpec(scenario, "improved", seed))
    finally:
        laws_cascade.CascadeLaw.target = original_target
        laws_cascade.CascadeLawParams = original_params
    return np.array(calls)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="case1_arducopter")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--calib", type=float, default=1.0, help="the machine's figure from shared/tools/calib.py")
    a = ap.parse_args()
    for planner in (True, False):
        s = timed_flight(a.scenario, a.seed, planner)
        mean, tail = MS_PER_S * float(np.mean(s)), MS_PER_S * float(np.percentile(s, PERCENTILE))
        name = "planned (MPC)" if planner else "clipped LQR"
        print(f"{a.scenario} seed {a.seed}, {name}: {len(s)} frames, law {mean:.3f} ms a frame mean "
              f"({mean / a.calib:.3f} / calib), {tail:.3f} ms at the {PERCENTILE:g}th percentile "
              f"({tail / a.calib:.3f} / calib)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
