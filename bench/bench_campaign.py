"""Campaign benchmark: one flight's cost, throughput, Dask's overhead and its scaling, as ratios of one run.

Prints, all measured in this run:
- one in-process flight's CPU time over ``../shared/tools/calib.py``'s figure, each the best of three (target <= 1.0);
- campaign throughput in flights per hour per core (2 workers);
- Dask's overhead: the same flights on a warmed 2-process ``LocalCluster`` against a warmed bare
  ``ProcessPoolExecutor`` of 2 (target <= 5 %);
- the speed-up from 1 to 2 Dask workers (target >= 1.8x; needs 2 idle cores).

Each configuration runs ``--repeats`` times, interleaved, and the fastest run counts: on this VM the same flights'
wall time varies by +-10 % from run to run, more than the overhead measured.

Run: ``python bench/bench_campaign.py [--flights 24] [--repeats 2]`` (about 4 minutes on 2 idle cores).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dask.distributed import Client  # noqa: E402

from mission.campaign.flight import run_flight  # noqa: E402
from mission.campaign.runner import flights, local_cluster, run_campaign  # noqa: E402
from mission.campaign.spec import parse_spec  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CALIB = ROOT.parent / "shared" / "tools" / "calib.py"
S_PER_H = 3600.0
WARM_S = 0.5
BEST_OF = 3


def calib_cpu_s() -> float:
    out = subprocess.run([sys.executable, str(CALIB)], capture_output=True, text=True, check=True).stdout
    return float(out.split()[0])


def _flight_cpu_s(flight) -> float:
    c0 = time.process_time()
    run_flight(flight.to_json())
    return time.process_time() - c0


def bench_spec(n_flights: int):
    """Case 1 flights over payload mass and gust level, off and improved, as many as asked (even)."""
    return parse_spec({"campaign": {"name": "bench", "laws": ["off", "improved"], "flight_seeds": [300],
                                    "sampling": "random", "samples": max(1, n_flights // 2), "rng_seed": 1},
                       "factors": {"payload_mass_kg": {"range": [0.3, 0.6]},
                                   "gust_intensity_ratio": {"range": [0.5, 2.0]}}}, "bench")


def _warm(_: int) -> int:
    import mission.campaign.flight  # noqa: F401 - imports paid before the clock starts

    time.sleep(WARM_S)
    return os.getpid()


def dask_wall_s(spec, workers: int) -> float:
    with local_cluster(workers) as cl, Client(cl) as client:
        client.run(_warm, 0)
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            run_campaign(spec, Path(d), quiet=True, client=client)
            return time.perf_counter() - t0


def pool_wall_s(spec, workers: int) -> float:
    with ProcessPoolExecutor(max_workers=workers) as ex:
        list(ex.map(_warm, range(workers)))
        t0 = time.perf_counter()
        rows = list(ex.map(run_flight, [f.to_json() for f in flights(spec)]))
        wall = time.perf_counter() - t0
    assert all(r["status"] == "ok" for r in rows)
    return wall


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=24)
    ap.add_argument("--repeats", type=int, default=2)
    a = ap.parse_args()
    spec = bench_spec(a.flights)
    n = len(flights(spec))
    one = flights(spec)[1]
    run_flight(one.to_json())  # imports and caches
    # best of BEST_OF for both (as timeit): on this VM a CPU-second workload varies by +-10 % from run to run
    calib = min(calib_cpu_s() for _ in range(BEST_OF))
    flight_cpu = min(_flight_cpu_s(one) for _ in range(BEST_OF))
    runs: dict[str, list[float]] = {"pool2": [], "dask2": [], "dask1": []}
    for _ in range(a.repeats):
        runs["pool2"].append(pool_wall_s(spec, 2))
        runs["dask2"].append(dask_wall_s(spec, 2))
        runs["dask1"].append(dask_wall_s(spec, 1))
    pool2, dask2, dask1 = (min(runs[k]) for k in ("pool2", "dask2", "dask1"))
    print(f"calib.py: {calib:.3f} CPU s")
    print(f"one flight (case 1, 100 s, improved): {flight_cpu:.3f} CPU s = {flight_cpu / calib:.2f} x calib "
          f"(target <= 1.0)")
    print(f"throughput, 2 Dask workers: {n / (dask2 / S_PER_H) / 2:.0f} flights per hour per core ({n} flights "
          f"in {dask2:.1f} s)")
    print(f"Dask overhead vs a bare process pool (2 workers, same {n} flights): {dask2 / pool2 - 1:+.1%} "
          f"(pool {pool2:.1f} s; target <= +5 %)")
    print(f"speed-up 1 -> 2 Dask workers: {dask1 / dask2:.2f}x (1 worker {dask1:.1f} s; target >= 1.8x)")
    print("all runs, s: " + "; ".join(f"{k} {', '.join(f'{v:.1f}' for v in vs)}" for k, vs in runs.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
