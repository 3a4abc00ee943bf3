"""Supervisor benchmark: "never worse than off" in real time, under the issue's link faults and starvation.

Run: ``python bench/bench_supervisor.py [--conditions jitter,bursts,sigstop,busy] [--seeds 0,1]``. Each flight is
``mission.fly`` (``--realtime``, case 1, the five-stage mission, 2 minutes of wall time), ``off`` then
``improved``, one flight at a time, under one condition:

- ``direct``: no fault (the reference figure);
- ``jitter``: a ``labtools.linkfault`` relay both ways, 10 % loss and 0-20 ms of jitter;
- ``bursts``: the relay both ways, 30 % loss in bursts (mean ``--burst-len`` datagrams; the SITL sends a frame's
  messages in one datagram, so 5 datagrams are 50 ms);
  both from ``FAULT_START_S`` after the relay starts; ``bursts_fwd``: the same on the telemetry only (the
  companion's targets all arrive);
- ``sigstop``: the companion SIGSTOPped for 200 ms every second from 2 s into the mission to its exit;
- ``busy``: eight busy processes competing for the cores from the start to the end of the flight (this slows
  everything else on the machine: run it rarely).

Printed: per condition and seed, the load average (``os.getloadavg`` at the end of the pair), IAE_dyn and the
payload's RMS acceleration for off and improved, the change (negative: improved is better), the improved
flight's mean supervisor weight and health and the share of its mission frames with weight below 0.5.
``PYTHONPATH`` selects the code flown (e.g. ``PYTHONPATH=/work/main`` for another checkout).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

if "PYTHONPATH" not in os.environ:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from labtools.faultmodel import FaultParams, LinkFault  # noqa: E402
from labtools.starve import BusyLoad, Stopper  # noqa: E402
from mission.fly import GROUND_HANDOVER_M, POLL_S, Flight, FlyError, FlySpec, LogTail, stop_process  # noqa: E402
from mission.flyscore import COMPANION_LOG  # noqa: E402
from mission.precompile import compile_kernels  # noqa: E402

SCENARIO = "case1"
LAWS = ("off", "improved")
CONDITIONS = ("direct", "jitter", "bursts", "bursts_fwd", "sigstop", "busy")
STOP_S = 0.2
"""SIGSTOP length; one every ``STOP_PERIOD_S``."""
STOP_PERIOD_S = 1.0
ARM_T_S = 2.0
"""The stalls start at this mission time (in the climb, clear of the ground)."""
BUSY_PROCESSES = 8
FAULT_SEED = 3
STALE_S = 1.0
"""The companion's stale-telemetry limit in these flights (its default 0.5 s of wall time): on a loaded machine a
companion that loaded its compiled kernels on its first mission frame took 0.6-1.3 s over it and held the
take-off on the ground (most flights at load 7; it now loads them before the take-off); the stalls here are 0.2 s
and the bursts 50 ms."""
FAULT_START_S = 10.0
"""The relay's faults start this long after it does: the set-up's requests and the take-off pass clean (a lost
request fails the flight before it starts), the faults cover the mission from about 8 s on, the gust included."""


def link_fault(cond: str, burst_len: float, seed: int = FAULT_SEED) -> LinkFault | None:
    if cond == "jitter":
        p = FaultParams(loss=0.1, jitter_ms=20.0, start_s=FAULT_START_S)
    elif cond in ("bursts", "bursts_fwd"):
        p = FaultParams(loss=0.3, burst_len=burst_len, start_s=FAULT_START_S)
    else:
        return None
    return LinkFault(p, FaultParams() if cond == "bursts_fwd" else p, seed)


def in_mission(log: Path) -> Callable[[], bool]:
    """Whether the companion's log has reached mission time ``ARM_T_S`` (read as it grows)."""
    tail = LogTail(log)

    def armed() -> bool:
        r = tail.last_frame()
        return r is not None and r["phase"] == "mission" and r["t"] >= ARM_T_S

    return armed


def supervisor_figures(run_dir: Path) -> dict[str, float]:
    """Mean weight and health of the mission frames, the share with weight < 0.5 (NaN without them)."""
    w, h = [], []
    for line in (run_dir / COMPANION_LOG).read_text().splitlines():
        try:
            r = json.loads(line)
        except ValueError:
            continue
        if r.get("type") == "frame" and r.get("phase") == "mission" and r.get("law") != "off":
            w.append(r.get("weight", math.nan))
            h.append(r.get("health", math.nan))
    n = len(w)
    return {"weight_mean": sum(w) / n if n else math.nan, "health_mean": sum(h) / n if n else math.nan,
            "faded_share": sum(x < 0.5 for x in w) / n if n else math.nan}


def fly_one(spec: FlySpec, cond: str) -> dict[str, Any]:
    """One flight under ``cond``; the run record (with the supervisor's figures) or an ``error``."""
    busy = BusyLoad(BUSY_PROCESSES if cond == "busy" else 0)
    fl = Flight(spec)
    stopper = None
    try:
        fl.start()
        if cond == "sigstop":
            assert fl.comp is not None
            stopper = Stopper(fl.comp.pid, STOP_S, STOP_PERIOD_S, in_mission(spec.run_dir / COMPANION_LOG))
        while not fl.done():
            time.sleep(POLL_S)
        if stopper is not None:
            stopper.stop()
        rec = fl.finish()
    except FlyError as exc:
        lines = str(exc).splitlines()
        return {"error": f"{lines[0].split(';')[0]}: {lines[-1].strip()}"}
    finally:
        if stopper is not None:
            stopper.stop()
        for p in fl.processes():
            stop_process(p)
        busy.stop()
    rec.update(supervisor_figures(spec.run_dir))
    rec["stops"] = stopper.stops if stopper is not None else 0
    return rec


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--conditions", default="jitter,bursts,sigstop", help=f"comma-separated: {','.join(CONDITIONS)}")
    ap.add_argument("--seeds", default="0,1", help="comma-separated scenario seeds")
    ap.add_argument("--burst-len", type=float, default=5.0, help="mean loss burst (datagrams) of 'bursts'")
    ap.add_argument("--guid-timeout-s", type=float, default=None,
                    help="GUID_TIMEOUT the companion sets (default: its own, 0.2 s)")
    ap.add_argument("--stale-s", type=float, default=STALE_S,
                    help="the companion's stale-telemetry limit (its default: 0.5 s)")
    ap.add_argument("--attempts", type=int, default=3, help="tries per flight (link faults: the next fault seed)")
    ap.add_argument("--runs-dir", type=Path, default=None, help="keep the run folders here")
    ap.add_argument("--json", type=Path, default=None, help="append each flight's figures to this JSONL file")
    a = ap.parse_args()
    conds = [c for c in a.conditions.split(",") if c]
    bad = sorted(set(conds) - set(CONDITIONS))
    if bad:
        ap.error(f"unknown condition(s) {', '.join(bad)}; choose from {', '.join(CONDITIONS)}")
    seeds = [int(s) for s in a.seeds.split(",") if s]
    compile_kernels()  # before a real-time flight: a companion compiling on its first frame misses heartbeats
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-supervisor-") as tmp:
        root = a.runs_dir or Path(tmp)
        for cond in conds:
            for seed in seeds:
                recs = {}
                for law in LAWS:
                    extra = ("--stale-s", f"{a.stale_s:g}")
                    if a.guid_timeout_s is not None:
                        extra += ("--guid-timeout-s", f"{a.guid_timeout_s:g}")
                    errors: list[str] = []
                    for attempt in range(a.attempts):  # a failed flight again, with the next fault seed
                        lf = link_fault(cond, a.burst_len, FAULT_SEED + attempt)
                        spec = FlySpec(SCENARIO, law, seed, root / cond / f"{law}-seed{seed}-{attempt}",
                                       lockstep=False, takeoff_handover_m=GROUND_HANDOVER_M, link_fault=lf,
                                       companion_args=extra)
                        recs[law] = fly_one(spec, cond)
                        print(f"  {cond} seed {seed} {law}: {_short(recs[law])}", file=sys.stderr, flush=True)
                        if "error" not in recs[law]:
                            break
                        errors.append(recs[law]["error"])
                    recs[law]["failed_attempts"] = errors
                load = os.getloadavg()
                rows.append((cond, seed, load, recs))
                if a.json:
                    with open(a.json, "a") as f:
                        f.write(json.dumps({"condition": cond, "seed": seed, "load": load,
                                            **{law: _slim(r) for law, r in recs.items()}}) + "\n")
    print(report(rows, a))
    return 0


def _slim(r: dict[str, Any]) -> dict[str, Any]:
    keys = ("error", "failed_attempts", "iae_dyn_m_s", "payload_acc_rms_m_s2", "weight_mean", "health_mean",
            "faded_share", "stops", "wall_s", "diverged", "companion_warnings")
    return {k: r[k] for k in keys if k in r}


def _short(r: dict[str, Any]) -> str:
    if "error" in r:
        return f"failed: {r['error']}"
    return (f"IAE_dyn {r['iae_dyn_m_s']:.3f} acc {r['payload_acc_rms_m_s2']:.3f} weight {r['weight_mean']:.2f} "
            f"load {os.getloadavg()[0]:.1f}")


def report(rows: list[tuple[str, int, tuple[float, float, float], dict[str, dict[str, Any]]]],
           a: argparse.Namespace) -> str:
    guid = "companion default 0.2 s" if a.guid_timeout_s is None else f"{a.guid_timeout_s:g} s"
    lines = [f"{SCENARIO}, five-stage mission, real time; bursts: mean {a.burst_len:g} datagrams; fault seed "
             f"{FAULT_SEED}; GUID_TIMEOUT {guid}; stale-s {a.stale_s:g}; change = improved / off - 1", ""]
    head = (f"{'condition':>9s} {'seed':>4s} {'load 1/5 min':>12s} {'IAE_dyn off':>11s} {'impr':>7s} {'change':>8s} "
            f"{'acc off':>8s} {'impr':>7s} {'change':>8s} {'weight':>7s} {'health':>7s} {'faded':>6s} {'tries':>5s}")
    lines += [head, "-" * len(head)]
    for cond, seed, load, recs in rows:
        off, imp = recs["off"], recs["improved"]
        if "error" in off or "error" in imp:
            lines.append(f"{cond:>9s} {seed:>4d}  failed: {off.get('error') or imp.get('error')}")
            continue
        i0, i1 = off["iae_dyn_m_s"], imp["iae_dyn_m_s"]
        a0, a1 = off["payload_acc_rms_m_s2"], imp["payload_acc_rms_m_s2"]
        lines.append(f"{cond:>9s} {seed:>4d} {load[0]:>5.1f} {load[1]:>5.1f}  {i0:>10.3f} {i1:>7.3f} "
                     f"{100 * (i1 / i0 - 1):>+7.1f}% {a0:>8.3f} {a1:>7.3f} {100 * (a1 / a0 - 1):>+7.1f}% "
                     f"{imp['weight_mean']:>7.2f} {imp['health_mean']:>7.2f} {100 * imp['faded_share']:>5.0f}% "
                     f"{len(off['failed_attempts']) + 1}/{len(imp['failed_attempts']) + 1:<3d}")
    lines.append("weight, health: the improved flight's mission-frame means; faded: its frames with weight < 0.5; "
                 "tries: flights flown off/improved until one completed (each retry: the next fault seed)")
    for cond, seed, _, recs in rows:
        for law, r in recs.items():
            for e in r.get("failed_attempts", []):
                lines.append(f"  failed: {cond} seed {seed} {law}: {e}")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
