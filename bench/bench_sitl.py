"""SITL benchmark: real-time factor in --lockstep and --speedup, and real-time telemetry jitter.

Run: ``python bench/bench_sitl.py [--quick]``. Each figure runs ``python -m sitl`` as a subprocess with a
pymavlink client (``labtools.client``) on loopback UDP:

- lockstep: the 100 s five-stage flight (case1: 1 kHz physics, 500 Hz autopilot, 100 Hz telemetry); the client
  streams ATTITUDE, LOCAL_POSITION_NED, HIGHRES_IMU, ATTITUDE_TARGET at 100 Hz and answers every frame with
  the reference as a position+velocity+acceleration target. RTF = simulated / wall time of the flight.
- speedup: the same flight paced at --speedup X (the client answers too; nobody waits for it).
- real time at 50 Hz telemetry (--sensors realistic): p99 of |arrival interval - 20 ms| of LOCAL_POSITION_NED.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402

from flightcore.frames import world_to_ned  # noqa: E402
from flightcore.missionfile import load_mission  # noqa: E402
from flightcore.wire import mavlink  # noqa: E402
from labtools.client import MavClient, fly_lockstep  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PORT = 17650
TELEMETRY_HZ = 100.0
REALTIME_HZ = 50.0
TAKEOFF_STAGE = "takeoff"
LAND_STAGE = "land"
CLIENT_SPIN_S = 0.001
"""The lockstep client polls this long before sleeping, as the SITL does (``--client-spin-ms``)."""


def five_stage_follow():
    """The five-stage reference after its takeoff (NED) and how long until its landing begins."""
    traj = load_mission("five_stage.waypoints").to_trajectory()
    ivs = traj.stage_intervals()
    t_up = next(end for name, _t0, end in ivs if name == TAKEOFF_STAGE)
    t_land = next(t0 for name, t0, _end in ivs if name == LAND_STAGE)

    def follow(t: float):
        r = traj.sample(t_up + t)
        return world_to_ned(*r.pos), world_to_ned(*r.vel), world_to_ned(*r.acc)

    return follow, t_land - t_up


def _sitl(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "sitl", "--out", f"udpout:127.0.0.1:{PORT}", *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )


def _stop(p: subprocess.Popen) -> float:
    """Stop the SITL; the CPU time (s) of its loop, from its exit summary."""
    p.terminate()
    out, _ = p.communicate(timeout=10)
    m = re.search(r"loop cpu ([0-9.]+) s", out or "")
    return float(m.group(1)) if m else math.nan


def flight(clock_args: list[str], follow, follow_s: float, spin_s: float = CLIENT_SPIN_S) -> dict[str, float]:
    """One flight, with the CPU time of the SITL loop and of the client (less sensitive to other load)."""
    p = _sitl(*clock_args)
    try:
        with MavClient(PORT, spin_s=spin_s) as c:
            if c.wait_heartbeat(10) is None:
                raise TimeoutError("no heartbeat")
            c.param_set("WPNAV_SPEED_UP", 150)  # the mission's climb and descent speeds
            c.param_set("LAND_SPEED", 100)
            cpu0 = time.process_time()
            r = fly_lockstep(c, TELEMETRY_HZ, follow, follow_s, lockstep="--lockstep" in clock_args)
            r["client_cpu_s"] = time.process_time() - cpu0
    finally:
        sitl_cpu = _stop(p)
    r["sitl_cpu_s"] = sitl_cpu
    return r


def realtime_jitter(seconds: float) -> dict[str, float]:
    p = _sitl("--sensors", "realistic")
    try:
        with MavClient(PORT) as c:
            if c.wait_heartbeat(10) is None:
                raise TimeoutError("no heartbeat")
            c.set_message_interval(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, REALTIME_HZ)
            c.set_message_interval(mavlink.MAVLINK_MSG_ID_ATTITUDE, REALTIME_HZ)
            c.set_message_interval(mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, REALTIME_HZ)
            c.set_mode(mavlink.COPTER_MODE_GUIDED)
            c.arm()
            c.takeoff(10.0)
            arrivals = []
            t_end = time.perf_counter() + seconds
            while time.perf_counter() < t_end:
                for m in c.poll(0.1):
                    if m.get_type() == "LOCAL_POSITION_NED":
                        arrivals.append(time.perf_counter())
    finally:
        _stop(p)
    err_ms = np.abs(np.diff(arrivals) - 1.0 / REALTIME_HZ) * 1e3
    return {
        "n": float(err_ms.size),
        "p50_ms": float(np.percentile(err_ms, 50)),
        "p99_ms": float(np.percentile(err_ms, 99)),
        "max_ms": float(err_ms.max()),
        "rate_hz": (len(arrivals) - 1) / (arrivals[-1] - arrivals[0]),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter flights and jitter window")
    ap.add_argument("--speedups", type=float, nargs="*", default=[50.0, 1000.0])
    ap.add_argument("--jitter-s", type=float, default=30.0)
    ap.add_argument("--client-spin-ms", type=float, default=1e3 * CLIENT_SPIN_S,
                    help="lockstep client: poll this long before sleeping (0: sleep at once)")
    args = ap.parse_args()
    follow, follow_s = five_stage_follow()
    if args.quick:
        follow_s, args.jitter_s = 20.0, 10.0
    print(f"five-stage flight: takeoff, {follow_s:.1f} s of reference, LAND; telemetry {TELEMETRY_HZ:g} Hz")
    r = flight(["--lockstep"], follow, follow_s, args.client_spin_ms * 1e-3)
    n = r["frames"]
    print(
        f"lockstep        : {r['sim_s']:.1f} s simulated in {r['wall_s']:.2f} s wall -> RTF {r['rtf']:.1f}x "
        f"({n:.0f} frames answered, {1e6 * r['wall_s'] / n:.0f} us/frame)"
    )
    print(
        f"  cpu per frame : SITL loop {1e6 * r['sitl_cpu_s'] / n:.0f} us (whole run, with its polling), client "
        f"{1e6 * r['client_cpu_s'] / n:.0f} us; the rest of the wall time is waiting (UDP wake-ups, other load)"
    )
    for x in args.speedups:
        r = flight(["--speedup", f"{x:g}"], follow, follow_s)
        print(
            f"speedup {x:<8g}: {r['sim_s']:.1f} s simulated in {r['wall_s']:.2f} s wall -> RTF {r['rtf']:.1f}x "
            f"(SITL loop cpu {r['sitl_cpu_s']:.2f} s)"
        )
    j = realtime_jitter(args.jitter_s)
    print(
        f"real time, 50 Hz: {j['n']:.0f} intervals, rate {j['rate_hz']:.2f} Hz, |interval error| p50 "
        f"{j['p50_ms']:.3f} ms, p99 {j['p99_ms']:.3f} ms, max {j['max_ms']:.3f} ms"
    )


if __name__ == "__main__":
    main()
