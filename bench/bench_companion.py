"""Companion benchmark: latency per frame, the lockstep chain's real-time factor, and optional comparisons.

Run: ``python bench/bench_companion.py [--agreement] [--realtime]``. Every figure comes from real processes
(``python -m sitl`` + ``python -m companion`` on loopback UDP, through ``mission.fly``):

- latency: frame arrival (the datagram carrying SYSTEM_TIME leaves recvfrom) -> the setpoint's sendto, measured
  inside the companion on every frame it commands (median and p99; targets <= 1 ms and <= 5 ms);
- RTF: simulated / wall time of the five-stage flight in lockstep (case 1, 100 Hz frames), from the take-off
  frame to the disarm, and for the whole run including process start-up (target >= 20x);
- ``--agreement``: lockstep ``fly`` against in-process ``simulate`` per metric, off and improved, one seed;
- ``--realtime``: ``fly --realtime --sensors realistic`` for case 1, off and improved (about 2.5 min): the
  IAE_dyn reduction over real-time MAVLink with noisy 50 Hz telemetry, beside ``simulate``'s.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from flightcore.units import MS_PER_S  # noqa: E402
from mission.fly import (  # noqa: E402
    COMPANION_LOG,
    GROUND_HANDOVER_M,
    SITL_OUT,
    FlySpec,
    fly_many,
    read_companion_log,
)
from mission.metrics import METRIC_KEYS  # noqa: E402
from mission.simulate import RunSpec, run_one  # noqa: E402

SCENARIO = "case1"
LATENCY_MEDIAN_TARGET_US = 1000.0
LATENCY_P99_TARGET_US = 5000.0
RTF_TARGET = 20.0


def _specs(root: Path, laws: list[str], seed: int, lockstep: bool, sensors: str | None) -> list[FlySpec]:
    handover = GROUND_HANDOVER_M
    return [
        FlySpec(SCENARIO, law, seed, root / f"{law}-seed{seed}", lockstep=lockstep, sensors=sensors,
                takeoff_handover_m=handover)
        for law in laws
    ]  # fmt: skip


def _sitl_cpu_s(run_dir: Path) -> float:
    m = re.search(r"loop cpu ([0-9.]+) s", (run_dir / SITL_OUT).read_text())
    return float(m.group(1)) if m else float("nan")


def bench_lockstep(root: Path, law: str, seed: int) -> None:
    (rec,) = fly_many(_specs(root, [law], seed, True, None), jobs=1)
    d = Path(rec["run_dir"])
    clog = read_companion_log(d / COMPANION_LOG)
    fl, end = clog["flight"], clog["end"]
    flight_sim_s = (end["last_frame_ms"] - fl["mission_t0_ms"]) / MS_PER_S
    flight_wall_s = end["wall_s"] - fl["wall_s"]
    lat = end["latency_us"]
    frames = end["frames"]
    print(f"lockstep five-stage flight, {SCENARIO}, {law}, seed {seed} (one flight at a time)")
    print(f"  latency frame arrival -> setpoint send: median {lat['median']:.0f} us (target <= "
          f"{LATENCY_MEDIAN_TARGET_US:.0f}), p99 {lat['p99']:.0f} us (target <= {LATENCY_P99_TARGET_US:.0f}), "
          f"max {lat['max']:.0f} us, {lat['n']} setpoints")
    print(f"  RTF take-off -> disarm: {flight_sim_s / flight_wall_s:.1f}x ({flight_sim_s:.1f} s simulated in "
          f"{flight_wall_s:.1f} s wall; target >= {RTF_TARGET:.0f}x)")
    print(f"  RTF whole run incl. process start: {rec['flight_s'] / rec['wall_s']:.1f}x ({rec['wall_s']:.1f} s wall)")
    comp_cpu, sitl_cpu = end["cpu_s"], _sitl_cpu_s(d)
    print(f"  CPU: companion {comp_cpu:.2f} s ({1e6 * comp_cpu / frames:.0f} us/frame incl. start-up), "
          f"SITL loop {sitl_cpu:.2f} s ({1e6 * sitl_cpu / frames:.0f} us/frame), {frames} frames")
    load = os.getloadavg()
    print(f"  load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} cores")


def bench_agreement(root: Path, seed: int) -> None:
    laws = ["off", "improved"]
    specs = _specs(root, laws, seed, True, None)
    flown = {r["attenuation"]: r for r in fly_many(specs, jobs=2)}
    print(f"agreement, lockstep fly vs in-process simulate, {SCENARIO} seed {seed} "
          f"(take-off handover {specs[0].takeoff_handover_m} m)")
    for law in laws:
        sim = run_one(RunSpec(SCENARIO, law, seed))
        cells = [f"{k} {100 * (flown[law][k] / sim[k] - 1):+.3f}%" for k in METRIC_KEYS]
        print(f"  {law:9s}" + "  ".join(cells))


def bench_realtime(root: Path, seed: int) -> None:
    laws = ["off", "improved"]
    t0 = time.perf_counter()
    flown = {r["attenuation"]: r for r in fly_many(_specs(root, laws, seed, False, "realistic"), jobs=2)}
    red = 1 - flown["improved"]["iae_dyn_m_s"] / flown["off"]["iae_dyn_m_s"]
    sim = {law: run_one(RunSpec(SCENARIO, law, seed, sensors="realistic")) for law in laws}
    red_sim = 1 - sim["improved"]["iae_dyn_m_s"] / sim["off"]["iae_dyn_m_s"]
    print(f"real time, realistic sensors (50 Hz, noise, 10 ms latency), {SCENARIO} seed {seed}, "
          f"{time.perf_counter() - t0:.0f} s wall")
    for law in laws:
        print(f"  {law:9s} IAE_dyn {flown[law]['iae_dyn_m_s']:.3f} m s (simulate {sim[law]['iae_dyn_m_s']:.3f}), "
              f"acc_rms {flown[law]['payload_acc_rms_m_s2']:.3f} m/s^2, latency median "
              f"{flown[law]['latency_us']['median']:.0f} us")
    print(f"  IAE_dyn reduction improved vs off: {100 * red:.1f}% over MAVLink in real time "
          f"({100 * red_sim:.1f}% in-process)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--law", default="improved")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--agreement", action="store_true", help="also fly off+improved and compare with simulate")
    ap.add_argument("--realtime", action="store_true", help="also fly in real time with realistic sensors")
    ap.add_argument("--runs-dir", type=Path, default=None, help="keep the run folders here")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-companion-") as tmp:
        root = a.runs_dir or Path(tmp)
        bench_lockstep(root / "lockstep", a.law, a.seed)
        if a.agreement:
            bench_agreement(root / "agreement", a.seed)
        if a.realtime:
            bench_realtime(root / "realtime", a.seed)
    return 0


if __name__ == "__main__":
    sys.exit(main())
