"""Soak: a long real-time flight, both processes' memory, CPU, sockets and rates sampled as it goes.

Run: ``python bench/bench_soak.py [--duration-s 1800] [--sample-s 30] [--run-dir DIR] [--keep-logs]``.

The mission is written for the duration: take off to 10 m, then the five-stage square (four 10 m legs with 5 s
holds) flown again and again, then LAND, so that the LAND begins at about ``--duration-s``. ``python -m sitl
--speedup 1`` (case 1, ideal sensors, 100 Hz frames) and ``python -m companion`` (law improved) fly it in real
time; the SITL also sends to a ground-station socket of this script (heartbeats). Every ``--sample-s`` it records,
for each process, VmRSS and VmHWM (``/proc/PID/status``), CPU time (``/proc/PID/stat``), open descriptors and the
receive queues of its UDP sockets (``/proc/net/udp``: a backlog that grows shows there), and over the interval the
companion's frame rate (telemetry frames logged), its setpoint rate (frames it sent a target on) and the SITL's
heartbeat rate at the ground-station socket. At the end it prints the samples, RSS start/end/max and its slope
(least squares over the samples after the first ``WARMUP_S``), the rates' range, and the companion's end record.
Logs go to a temporary folder (deleted unless ``--keep-logs``): at 100 Hz the companion log grows by ~45 kB/s.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
from mavwatch import LOOPBACK, MavListener  # noqa: E402
from procnet import udp_sockets  # noqa: E402

from flightcore.missionfile import load_mission  # noqa: E402
from mission.fly import free_udp_port, stop_process  # noqa: E402

SCENARIO = "case1"
VEHICLE = "paper_case1"  # the vehicle file sitl/scenarios/case1.toml names
LAW = "improved"
RATE_HZ = 100.0
WARMUP_S = 120.0
"""RSS slope is fitted after this much wall time (imports, caches and the first flight's allocations)."""
STARTUP_TIMEOUT_S = 60.0
SITL_STOP_S = 15.0
"""Wall time the SITL gets to close its logs after SIGTERM."""
END_MARGIN_S = 120.0
CLK_TCK = os.sysconf("SC_CLK_TCK")
PAGE_KB = os.sysconf("SC_PAGE_SIZE") / 1024
HEAD = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t-22.0\t-47.9\t0.0\t1
1\t0\t1\t178\t2\t1.5\t-1\t0\t0\t0\t0\t1
2\t0\t1\t178\t1\t1.5\t-1\t0\t0\t0\t0\t1
3\t0\t1\t22\t0\t0\t0\t0\t0\t0\t-10\t1
"""
SQUARE = ((10.0, 0.0), (10.0, -10.0), (0.0, -10.0), (0.0, 0.0))
"""NED north/east of the legs (the five-stage mission's square)."""
HOLD_S = 5.0


def mission_text(loops: int) -> str:
    lines = [HEAD.rstrip("\n")]
    seq = 4
    lines.append(f"{seq}\t0\t1\t16\t{HOLD_S:g}\t0\t0\t0\t0\t0\t-10\t1")
    for _ in range(loops):
        for n, e in SQUARE:
            seq += 1
            lines.append(f"{seq}\t0\t1\t16\t{HOLD_S:g}\t0\t0\t0\t{n:g}\t{e:g}\t-10\t1")
    lines.append(f"{seq + 1}\t0\t1\t178\t3\t1.0\t-1\t0\t0\t0\t0\t1")
    lines.append(f"{seq + 2}\t0\t1\t21\t0\t0\t0\t0\t0\t0\t0\t1")
    return "\n".join(lines) + "\n"


def write_mission(path: Path, duration_s: float) -> float:
    """The looping mission whose LAND begins at about ``duration_s``; its land time (s)."""
    land = []
    for n in (1, 2):
        path.write_text(mission_text(n))
        land.append(load_mission(str(path)).land_time_s() or 0.0)
    per_loop = land[1] - land[0]
    loops = max(1, round((duration_s - (land[0] - per_loop)) / per_loop))
    path.write_text(mission_text(loops))
    return load_mission(str(path)).land_time_s() or 0.0


@dataclass(frozen=True)
class ProcSample:
    rss_kb: int
    hwm_kb: int
    cpu_s: float
    fds: int
    rx_queue_bytes: int
    """Bytes waiting in the receive queues of the process's UDP sockets."""


def _status_kb(pid: int, key: str) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    return -1


def sample_proc(pid: int) -> ProcSample:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime, stime
    rxq = sum(queued for _, queued in udp_sockets(pid))
    return ProcSample(_status_kb(pid, "VmRSS"), _status_kb(pid, "VmHWM"), cpu, len(os.listdir(f"/proc/{pid}/fd")),
                      rxq)


class LogCounter:
    """Counts the companion log's frame records (and those that sent a target) as the file grows."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.pos = 0
        self.frames = 0
        self.targets = 0
        self.warnings: list[str] = []
        self.end: dict | None = None
        self._rest = b""

    def update(self) -> None:
        if not self.path.exists():
            return
        with open(self.path, "rb") as f:
            f.seek(self.pos)
            chunk = f.read()
            self.pos = f.tell()
        data = self._rest + chunk
        cut = data.rfind(b"\n") + 1
        self._rest = data[cut:]
        for line in data[:cut].splitlines():
            if line.startswith(b'{"type": "frame"'):
                self.frames += 1
                self.targets += b'"sent": "target"' in line
            elif line.startswith(b'{"type": "event"'):
                rec = json.loads(line)
                if rec["level"] != "info":
                    self.warnings.append(rec["text"])
            elif line.startswith(b'{"type": "end"'):
                self.end = json.loads(line)


class Heartbeats(MavListener):
    def __init__(self) -> None:
        super().__init__()
        self.count = 0

    def handle(self, msg: Any, now_s: float) -> None:
        self.count += msg.get_type() == "HEARTBEAT"


def slope_per_min(t_s: np.ndarray, v: np.ndarray) -> float:
    keep = t_s >= WARMUP_S
    if keep.sum() < 3:
        return math.nan
    return float(np.polyfit(t_s[keep] / 60.0, v[keep], 1)[0])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=1800.0, help="flight length (LAND begins about then)")
    ap.add_argument("--sample-s", type=float, default=30.0)
    ap.add_argument("--run-dir", type=Path, default=None)
    ap.add_argument("--keep-logs", action="store_true")
    args = ap.parse_args()
    d = args.run_dir or Path(tempfile.mkdtemp(prefix="bench-soak-"))
    d.mkdir(parents=True, exist_ok=True)
    mission = d / "soak.waypoints"
    land_s = write_mission(mission, args.duration_s)
    comp_port = free_udp_port()
    hb = Heartbeats()
    clog = d / "companion.jsonl"
    env = {**os.environ, "MAVLINK20": "1", "PYTHONUNBUFFERED": "1", "OPENBLAS_NUM_THREADS": "1"}
    comp_cmd = [sys.executable, "-m", "companion", f"udpin:{LOOPBACK}:{comp_port}", "--mission", str(mission),
                "--attenuation", LAW, "--vehicle", VEHICLE, "--sensors", "ideal", "--rate-hz", f"{RATE_HZ:g}",
                "--log", str(clog), "--quiet", "--exit-on-link-loss", "--takeoff-handover-m", "0"]
    sitl_cmd = [sys.executable, "-m", "sitl", "--scenario", SCENARIO, "--speedup", "1",
                "--out", f"udpout:{LOOPBACK}:{comp_port}", "--out", f"udpout:{LOOPBACK}:{hb.port}"]
    print(f"bench_soak: {d}; mission {mission.name}: LAND at {land_s:.1f} s; sampling every {args.sample_s:g} s")
    c_out, s_out = open(d / "companion.out", "w"), open(d / "sitl.out", "w")  # noqa: SIM115
    comp = subprocess.Popen(comp_cmd, cwd=ROOT, env=env, stdout=c_out, stderr=subprocess.STDOUT)
    sitl = subprocess.Popen(sitl_cmd, cwd=ROOT, env=env, stdout=s_out, stderr=subprocess.STDOUT)
    counter = LogCounter(clog)
    rows: list[dict] = []
    t0 = time.monotonic()
    deadline = t0 + land_s + END_MARGIN_S + STARTUP_TIMEOUT_S
    next_sample = t0 + 5.0
    prev = None
    header = (f"{'wall_s':>7} {'sitl_rss':>8} {'comp_rss':>8} {'sitl_cpu%':>9} {'comp_cpu%':>9} {'fds':>7} "
              f"{'rxq_B':>9} {'frame_Hz':>8} {'sp_Hz':>7} {'hb_Hz':>6}")
    print(header)
    try:
        while comp.poll() is None and time.monotonic() < deadline:
            hb.poll(min(0.5, max(0.0, next_sample - time.monotonic())))
            now = time.monotonic()
            if now < next_sample:
                continue
            next_sample += args.sample_s
            try:
                s, c = sample_proc(sitl.pid), sample_proc(comp.pid)
            except OSError:
                break  # one of them is gone
            counter.update()
            row = {"t": now - t0, "sitl": s, "comp": c, "frames": counter.frames, "targets": counter.targets,
                   "hb": hb.count}
            if prev is not None:
                dt = row["t"] - prev["t"]
                row.update(
                    sitl_cpu=(s.cpu_s - prev["sitl"].cpu_s) / dt * 100,
                    comp_cpu=(c.cpu_s - prev["comp"].cpu_s) / dt * 100,
                    frame_hz=(row["frames"] - prev["frames"]) / dt,
                    sp_hz=(row["targets"] - prev["targets"]) / dt,
                    hb_hz=(row["hb"] - prev["hb"]) / dt,
                )
                print(f"{row['t']:7.0f} {s.rss_kb:8d} {c.rss_kb:8d} {row['sitl_cpu']:9.1f} {row['comp_cpu']:9.1f} "
                      f"{s.fds:3d}/{c.fds:<3d} {s.rx_queue_bytes:4d}/{c.rx_queue_bytes:<4d} {row['frame_hz']:8.1f} "
                      f"{row['sp_hz']:7.1f} {row['hb_hz']:6.2f}", flush=True)
            rows.append(row)
            prev = row
        comp_rc = comp.wait(timeout=max(1.0, deadline - time.monotonic()))
    except subprocess.TimeoutExpired:
        comp.kill()
        comp_rc = comp.wait()
    finally:
        stop_process(sitl, SITL_STOP_S)
        if comp.poll() is None:
            comp.kill()
            comp.wait()
        c_out.close()
        s_out.close()
    counter.update()
    wall = time.monotonic() - t0
    flying = [r for r in rows if "frame_hz" in r and r["frame_hz"] > 0]
    t = np.array([r["t"] for r in rows])
    print(f"\ncompanion exit {comp_rc} after {wall:.0f} s wall; SITL exit {sitl.returncode}")
    for name, key in (("SITL", "sitl"), ("companion", "comp")):
        rss = np.array([r[key].rss_kb for r in rows], dtype=float)
        if len(rss) == 0:
            continue
        after = rss[t >= WARMUP_S]
        warm = after[0] / 1024 if len(after) else math.nan
        print(f"  {name:9s} RSS start {rss[0] / 1024:.1f} MiB (after warm-up {warm:.1f}), end {rss[-1] / 1024:.1f} MiB,"
              f" max {rss.max() / 1024:.1f} MiB, HWM {rows[-1][key].hwm_kb / 1024:.1f} MiB,"
              f" slope {slope_per_min(t, rss):+.1f} kB/min after {WARMUP_S:g} s;"
              f" fds {rows[0][key].fds}->{rows[-1][key].fds},"
              f" rx queue max {max(r[key].rx_queue_bytes for r in rows)} B")
    if flying:
        for label, key, unit in (("frames (telemetry at the companion)", "frame_hz", "Hz"),
                                 ("setpoints sent", "sp_hz", "Hz"), ("SITL heartbeats", "hb_hz", "Hz"),
                                 ("SITL CPU", "sitl_cpu", "%"), ("companion CPU", "comp_cpu", "%")):
            v = np.array([r[key] for r in flying[1:-1] or flying])
            print(f"  {label:36s} min {v.min():7.2f}  mean {v.mean():7.2f}  max {v.max():7.2f} {unit}"
                  f"  (intervals in flight, first and last left out)")
    end = counter.end or {}
    lat = end.get("latency_us") or {}
    print(f"  companion end: frames {end.get('frames')}, targets {end.get('targets_sent')}, bad datagrams "
          f"{end.get('bad_datagrams')}, latency median {lat.get('median', math.nan):.0f} us p99 "
          f"{lat.get('p99', math.nan):.0f} us max {lat.get('max', math.nan):.0f} us, "
          f"cpu {end.get('cpu_s', math.nan):.0f} s")
    print(f"  companion warnings: {counter.warnings or 'none'}")
    summary = next((ln for ln in (d / "sitl.out").read_text().splitlines() if "stopped at" in ln), "")
    print(f"  SITL: {summary.removeprefix('payload-sitl: ')}")
    ok = comp_rc == 0 and not counter.warnings
    if not args.keep_logs and args.run_dir is None:
        shutil.rmtree(d, ignore_errors=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
