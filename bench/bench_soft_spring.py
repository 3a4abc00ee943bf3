"""A spring declared softer than it is, realistic sensors: where the improved law stops being safe.

Case 1, the companion's declared stiffness scaled by each of ``--stiffness`` (the true one is 15 N/m; mass exact),
identification off and on, with the shipped realistic tuning and with each ``--psd`` as the Kalman filter's
``payload_accel_psd`` (its unmodelled payload acceleration, (m/s^2)^2/Hz; the shipped realistic value is 5e-4).
Prints per condition the per-seed median and worst IAE_dyn reduction and the worst payload acceleration RMS over
``off`` of the same seed. What it showed (docs/reproduction.md, "A spring declared soft, realistic sensors").

Run: ``python bench/bench_soft_spring.py [--seeds 300:6] [--stiffness 0.77,0.85,1,1.25] [--psd 5e-4,0.015]
[--workers 1]`` (about 2 s a flight on one core).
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="300:6", help="FIRST:COUNT (default 300:6)")
    ap.add_argument("--stiffness", default="0.77,0.85,1,1.25", help="declared stiffness over the true one")
    ap.add_argument("--psd", default="5e-4,0.015", help="payload_accel_psd values to fly")
    ap.add_argument("--workers", type=int, default=1)
    a = ap.parse_args()
    first, count = (int(v) for v in a.seeds.split(":"))
    seeds = range(first, first + count)
    conds = [(float(k), float(q), idn) for k in a.stiffness.split(",") for q in a.psd.split(",")
             for idn in (False, True)]
    specs = [RunSpec("case1", "off", s, sensors="realistic") for s in seeds]
    for k, q, idn in conds:
        specs += [RunSpec("case1", "improved", s, sensors="realistic", model_stiffness_scale=k,
                          overrides={"identify": {"enabled": idn}, "kalman": {"payload_accel_psd": q}})
                  for s in seeds]
    res = run_many(specs, a.workers)
    off, rest = res[:count], res[count:]
    for i, (k, q, idn) in enumerate(conds):
        red, acc = against_off(rest[i * count:(i + 1) * count], off)
        print(f"declared k x{k:<5} payload_accel_psd {q:<7g} identification {'on ' if idn else 'off'}: IAE_dyn "
              f"reduction median {statistics.median(red):7.1f} %, worst {min(red):8.1f} % | acceleration / off "
              f"worst {max(acc):6.2f} ({sum(x > 1.0 for x in acc)} of {count} seeds above)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
