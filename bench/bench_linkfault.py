"""Link-fault benchmark: the five-stage mission over a lossy, jittery link (``labtools.linkfault`` between SITL and
companion), attenuation off and improved, at several loss rates.

Run: ``python bench/bench_linkfault.py [--losses 0,0.05,0.1,0.2] [--jitter-ms 20] [--workers 2]``. Each flight is
``mission.fly`` with a relay process in both directions (the same loss and jitter each way, fault seed
``--fault-seed``), real time by default (``--lockstep`` to compare: there jitter only costs wall time). A
flight that fails (the companion exits non-zero, e.g. during its set-up or take-off when requests were lost) is
flown again with the next fault seed, up to ``--attempts`` times; the attempts and the errors are reported.
Both laws are also flown without the relay (``direct``; ``--no-baseline`` skips them). Printed: per loss, the
mission completion (all five stages visited, landed, companion exit 0), IAE_dyn off / improved and the
reduction, the companion's failsafe events and the relay counters. About 2 minutes of wall time per flight pair
at ``--workers 2``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from labtools.faultmodel import FaultParams, LinkFault  # noqa: E402
from mission.fly import GROUND_HANDOVER_M, POLL_S, Flight, FlyError, FlySpec, stop_process  # noqa: E402

SCENARIO = "case1"
LAWS = ("off", "improved")
FAILSAFE_KINDS = (("stale", "stale telemetry"), ("diverged", "estimator diverged"), ("link", "link lost"),
                  ("lockstep", "left lockstep"))  # fmt: skip


@dataclass
class Job:
    """One (loss, law) cell: its spec and what came of its attempts."""

    loss: float | None
    """None: the direct baseline, no relay."""
    spec: FlySpec
    attempts: int = 0
    record: dict[str, Any] | None = None
    errors: list[str] | None = None


def completed(rec: dict[str, Any] | None) -> bool:
    """All stages visited in order (the last one: on the ground) and the companion exited 0."""
    return rec is not None and all(v["reached_s"] is not None for v in rec["stages"])


def failsafes(rec: dict[str, Any] | None) -> str:
    """The companion's warnings by kind, e.g. ``stale 1, lockstep 12`` (``-`` none)."""
    if rec is None:
        return "n/a"
    texts = [w["text"] for w in rec.get("companion_warning_texts", [])]
    cells = []
    for name, key in FAILSAFE_KINDS:
        n = sum(1 for t in texts if key in t)
        if n:
            cells.append(f"{name} {n}")
    other = len(texts) - sum(1 for t in texts if any(k in t for _, k in FAILSAFE_KINDS))
    if other:
        cells.append(f"other {other}")
    more = rec.get("companion_warnings", 0) - len(texts)
    if more > 0:
        cells.append(f"+{more}")
    return ", ".join(cells) or "-"


def counters(rec: dict[str, Any] | None, direction: str) -> str:
    lf = (rec or {}).get("link_fault") or {}
    c = lf.get(direction)
    if not c:
        return "-"
    return f"{c['received']}/{c['dropped']}/{c['duplicated']}/{c['reordered']}"


def fly_jobs(jobs: list[Job], parallel: int, attempts: int) -> None:
    """Fly every job, ``parallel`` at a time; a failed flight is flown again with the next fault seed."""
    pending = list(jobs)
    active: list[tuple[Job, Flight]] = []
    t0 = time.perf_counter()
    try:
        while pending or active:
            while pending and len(active) < parallel:
                job = pending.pop(0)
                job.attempts += 1
                fl = Flight(job.spec)
                fl.start()
                active.append((job, fl))
            time.sleep(POLL_S)
            still = []
            for job, fl in active:
                if not fl.done():
                    still.append((job, fl))
                    continue
                try:
                    job.record = fl.finish()
                except FlyError as exc:
                    job.errors = [*(job.errors or []), str(exc).splitlines()[0]]
                    lf = job.spec.link_fault
                    if job.attempts < attempts and lf is not None:
                        retry = replace(lf, seed=lf.seed + 1)
                        job.spec = replace(job.spec, link_fault=retry,
                                           run_dir=job.spec.run_dir.with_name(f"{job.spec.run_dir.name}-retry"))
                        pending.append(job)
                state = "ok" if job.record else f"failed ({job.errors[-1] if job.errors else '?'})"
                print(f"  [{time.perf_counter() - t0:5.0f} s] loss {_loss(job.loss)} {job.spec.law}: {state}",
                      file=sys.stderr, flush=True)
            active = still
    finally:
        for _, fl in active:
            for p in fl.processes():
                stop_process(p)


def _loss(loss: float | None) -> str:
    return "direct" if loss is None else f"{100 * loss:g} %"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--losses", default="0,0.05,0.1,0.2", help="comma-separated loss fractions (each direction)")
    ap.add_argument("--jitter-ms", type=float, default=20.0, help="jitter each way (ms)")
    ap.add_argument("--latency-ms", type=float, default=0.0, help="fixed latency each way (ms)")
    ap.add_argument("--burst-len", type=float, default=0.0, help="mean loss burst (datagrams), 0 independent")
    ap.add_argument("--seed", type=int, default=0, help="scenario seed (gust)")
    ap.add_argument("--fault-seed", type=int, default=3, help="relay seed (the next ones for retries)")
    ap.add_argument("--sensors", choices=("ideal", "realistic"), default=None, help="sensor profile")
    ap.add_argument("--lockstep", action="store_true", help="lockstep instead of real time")
    ap.add_argument("--no-baseline", dest="baseline", action="store_false", help="skip the flights without relay")
    ap.add_argument("--workers", type=int, default=2, help="flights at a time (each is three processes)")
    ap.add_argument("--attempts", type=int, default=3, help="tries per flight (each with the next fault seed)")
    ap.add_argument("--runs-dir", type=Path, default=None, help="keep the run folders here")
    a = ap.parse_args()
    losses = [float(x) for x in a.losses.split(",") if x.strip()]
    with tempfile.TemporaryDirectory(prefix="bench-linkfault-") as tmp:
        root = a.runs_dir or Path(tmp)
        jobs: list[Job] = []
        for loss in ([None] if a.baseline else []) + losses:
            lf = None
            if loss is not None:
                p = FaultParams(loss=loss, burst_len=a.burst_len, latency_ms=a.latency_ms, jitter_ms=a.jitter_ms)
                lf = LinkFault(p, p, a.fault_seed)
            for law in LAWS:
                name = "direct" if loss is None else f"loss{100 * loss:g}"
                spec = FlySpec(SCENARIO, law, a.seed, root / name / f"{law}-seed{a.seed}", sensors=a.sensors,
                               lockstep=a.lockstep, takeoff_handover_m=GROUND_HANDOVER_M, link_fault=lf)
                jobs.append(Job(loss, spec))
        t0 = time.perf_counter()
        fly_jobs(jobs, a.workers, a.attempts)
        wall = time.perf_counter() - t0
        print(report(jobs, a, wall))
    return 0


def report(jobs: list[Job], a: argparse.Namespace, wall_s: float) -> str:
    clock = "lockstep" if a.lockstep else "real time"
    burst = f", bursts {a.burst_len:g}" if a.burst_len else ""
    lines = [f"five-stage mission, {SCENARIO} seed {a.seed}, {clock}, relay both ways: loss as below, jitter "
             f"{a.jitter_ms:g} ms, latency {a.latency_ms:g} ms{burst}, fault seed {a.fault_seed} "
             f"({wall_s:.0f} s wall, load {os.getloadavg()[0]:.2f})", ""]
    head = (f"{'loss':>7s} {'completed off/impr':>19s} {'IAE_dyn off':>12s} {'IAE_dyn impr':>13s} "
            f"{'reduction':>10s}   {'failsafes off | impr':<26s}")
    lines += [head, "-" * len(head)]
    by_loss: dict[float | None, dict[str, Job]] = {}
    for j in jobs:
        by_loss.setdefault(j.loss, {})[j.spec.law] = j
    for loss, js in by_loss.items():
        off, imp = js["off"], js["improved"]
        done = "/".join(("yes" if completed(j.record) else "no") + (f"({j.attempts})" if j.attempts > 1 else "")
                        for j in (off, imp))  # fmt: skip
        iae = [j.record["iae_dyn_m_s"] if j.record else float("nan") for j in (off, imp)]
        red = 1.0 - iae[1] / iae[0]
        lines.append(f"{_loss(loss):>7s} {done:>19s} {iae[0]:>10.3f} m {iae[1]:>11.3f} m {100 * red:>9.1f}%   "
                     f"{failsafes(off.record) + ' | ' + failsafes(imp.record):<26s}")
    lines += ["", "relay counters, received/dropped/duplicated/reordered datagrams (forward: SITL -> companion, "
              "reverse: companion -> SITL); wall s; IAE_lit; acc_rms m/s^2", ""]
    for j in jobs:
        r = j.record
        extra = "" if r is None else (f"wall {r['wall_s']:5.0f} s  IAE_lit {r['iae_lit_m_s']:.3f}  "
                                      f"acc_rms {r['payload_acc_rms_m_s2']:.3f}")
        lines.append(f"{_loss(j.loss):>7s} {j.spec.law:9s} fwd {counters(r, 'forward'):>22s}  "
                     f"rev {counters(r, 'reverse'):>22s}  {extra}")
        for e in j.errors or []:
            lines.append(f"{'':17s}failed attempt: {e}")
    lines.append("completed: all five stages visited in order and landed; (n): attempts, each with the next fault "
                 "seed")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
