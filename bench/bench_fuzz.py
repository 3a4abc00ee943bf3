"""Fuzz both processes' MAVLink inputs during a full five-stage flight, and print what happened.

Run: ``python bench/bench_fuzz.py [--datagrams 100000] [--seed 0] [--run-dir DIR]`` (about 2.5 min, real time).

One real-time flight (case 1, law improved, ideal sensors): ``python -m sitl --speedup 1`` sending to the
companion and to this script (a ground-station link), with a ``--listen`` port; ``python -m companion`` flying
``five_stage.waypoints``. From the moment the vehicle is in the air, this script sends ``--datagrams`` fuzz
datagrams to each process (``labtools.fuzz``), paced to be done before the mission's land time:

- to the SITL's ``--listen`` port, from three sockets (three peers), and ``--link-share`` more (20 % by default,
  counted apart) to the port it sends the companion's telemetry from (found in ``/proc``): that socket is
  connected to the companion's address, so the kernel should drop them before the SITL sees them;
- to the companion's port, from another socket (``spoofed`` frames claim the autopilot's system 1/1).

Then it checks: both processes alive until the companion's normal exit (0), the SITL's heartbeat rate at this
ground-station link and the companion's heartbeat and setpoint rates in the SITL's tlog (per second, over the fuzz
window), mode and arming unchanged from the take-off to the companion's own LAND (truth log, every frame),
parameters unchanged (read before and after), every stage of the mission reached and the vehicle landed (truth
log), no failsafe in the companion's log. It prints the datagrams sent by category and what each process counted
(the SITL's exit summary line, the companion's end record), and exits 1 if a check failed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import socket
import struct
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
from mavwatch import LOOPBACK, MavListener  # noqa: E402
from procnet import udp_sockets  # noqa: E402

from companion.session import PARAM_FS_LAND, PARAM_GUID_TIMEOUT, PARAM_SPEED_UP  # noqa: E402
from flightcore.missionfile import load_mission  # noqa: E402
from labtools.fuzz import FuzzConfig, FuzzStream, Receiver, counts_line, mavlink  # noqa: E402
from mission.fly import free_udp_port, stop_process  # noqa: E402
from mission.flyscore import read_truth, stage_visits  # noqa: E402
from sitl.mav.streams import SIM_EPOCH_UNIX_US  # noqa: E402

COMPANION_FLIGHT_PARAMS = frozenset({PARAM_GUID_TIMEOUT, PARAM_FS_LAND, PARAM_SPEED_UP})
"""Set by the companion for the flight and restored after it: their change is not the fuzz's."""
SCENARIO = "case1"
VEHICLE = "paper_case1"  # the vehicle file sitl/scenarios/case1.toml names
MISSION = "five_stage.waypoints"
LAW = "improved"
RATE_HZ = 100.0
GUIDED = mavlink.COPTER_MODE_GUIDED
LAND = mavlink.COPTER_MODE_LAND
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
COMPANION_IDS = (1, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)
SITL_LISTEN_PEERS = 3
FINISH_MARGIN_S = 12.0
"""The fuzz is paced to end this long (mission time) before the land time."""
STARTUP_TIMEOUT_S = 30.0
SITL_STOP_S = 15.0
"""Wall time the SITL gets to close its logs after SIGTERM."""
FLIGHT_TIMEOUT_S = 300.0
PARAM_READ_S = 1.5
POLL_S = 0.004
BURST = 64
TLOG_STAMP = struct.Struct(">Q")
SIM_EPOCH_S = SIM_EPOCH_UNIX_US / 1e6
HEARTBEAT_GAP_LIMIT_S = 1.5
SETPOINT_GAP_LIMIT_S = 0.5
"""The companion's own stale-telemetry limit: a longer silence would be a failsafe on the other side."""
RATE_TOL = 0.1
"""Heartbeats 1 Hz and setpoints 100 Hz within 10 % over the fuzz window."""
LATE_SETPOINT_S = 0.05
FAILSAFE_WORDS = ("stale", "diverged", "left GUIDED", "link lost", "holding", "passive", "disarmed in flight")


def tlog_packets(path: Path) -> list[tuple[float, int, int, int]]:
    """(time s, system, component, message id) of every packet of a MAVProxy tlog (MAVLink 1 and 2)."""
    data = path.read_bytes()
    out = []
    i, n = 0, len(data)
    while i + 9 < n:
        t_us = TLOG_STAMP.unpack_from(data, i)[0]
        p = i + 8
        magic, ln = data[p], data[p + 1]
        if magic == mavlink.PROTOCOL_MARKER_V2:
            size = 12 + ln + (13 if data[p + 2] & 1 else 0)
            mid = data[p + 7] | data[p + 8] << 8 | data[p + 9] << 16
            out.append((t_us / 1e6, data[p + 5], data[p + 6], mid))
        elif magic == mavlink.PROTOCOL_MARKER_V1:
            size = 8 + ln
            out.append((t_us / 1e6, data[p + 3], data[p + 4], data[p + 5]))
        else:
            break  # not a packet boundary: stop rather than guess
        i = p + size
    return out


def per_second(times: np.ndarray, t0: float, t1: float) -> tuple[float, float, float]:
    """(mean rate, lowest count in a whole second, largest gap) of events at ``times`` within [t0, t1]."""
    t = np.sort(times[(times >= t0) & (times <= t1)])
    if t1 - t0 < 1.0 or len(t) < 2:
        return math.nan, math.nan, math.nan
    counts = np.histogram(t, bins=np.arange(t0, t1 - 1.0 + 1e-9, 1.0).tolist() + [math.floor(t1 - t0) + t0])[0]
    gaps = np.diff(np.concatenate([[t0], t, [t1]]))
    return len(t) / (t1 - t0), float(counts.min()), float(gaps.max())


class Gcs(MavListener):
    """The SITL's ground-station link: heartbeats (wall time, mode, armed) and parameter reads."""

    def __init__(self) -> None:
        super().__init__()
        self.enc = mavlink.MAVLink(None, 255, mavlink.MAV_COMP_ID_MISSIONPLANNER)
        self.heartbeats: list[tuple[float, int, bool]] = []
        self.params: dict[str, float] = {}

    def handle(self, msg: Any, now_s: float) -> None:
        t = msg.get_type()
        if t == "HEARTBEAT" and msg.get_srcComponent() == 1:
            self.heartbeats.append((now_s, int(msg.custom_mode), bool(msg.base_mode & ARMED)))
        elif t == "PARAM_VALUE":
            pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            self.params[pid.rstrip("\0")] = float(msg.param_value)

    def read_params(self) -> dict[str, float]:
        assert self.peer is not None
        self.params = {}
        self.sock.sendto(mavlink.MAVLink_param_request_list_message(1, 1).pack(self.enc), self.peer)
        end = time.monotonic() + PARAM_READ_S
        while time.monotonic() < end:
            self.poll(0.05)
        return dict(self.params)


def last_record(path: Path, kind: str) -> dict[str, Any] | None:
    if not path.exists():
        return None
    data = path.read_bytes()
    for line in reversed(data[: data.rfind(b"\n") + 1].splitlines()):
        if line.startswith(b'{"type": "' + kind.encode()):
            return json.loads(line)
    return None


def sitl_counts(text: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key in ("bad datagrams", "bad messages", "rejected targets", "peers evicted", "failsafe LAND"):
        m = re.search(rf"{key} (\d+)", text)
        out[key] = int(m.group(1)) if m else None
    m = re.search(r"rejected targets \d+ \(([^)]*)\)", text)
    out["rejected by reason"] = m.group(1) if m else ""
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--datagrams", type=int, default=100_000, help="fuzz datagrams per process")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", choices=("sitl", "companion"), default=None, help="fuzz one process only")
    ap.add_argument("--link-share", type=float, default=0.2,
                    help="extra datagrams to the SITL's companion-link port, as a share of --datagrams")
    ap.add_argument("--run-dir", type=Path, default=ROOT / "runs" / time.strftime("bench-fuzz-%Y%m%d-%H%M%S"))
    args = ap.parse_args()
    d: Path = args.run_dir
    d.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "MAVLINK20": "1", "PYTHONUNBUFFERED": "1", "OPENBLAS_NUM_THREADS": "1"}
    comp_port, listen_port = free_udp_port(), free_udp_port()
    gcs = Gcs()
    clog = d / "companion.jsonl"
    land_time_s = load_mission(MISSION).land_time_s() or 0.0
    comp_cmd = [sys.executable, "-m", "companion", f"udpin:{LOOPBACK}:{comp_port}", "--mission", MISSION,
                "--attenuation", LAW, "--vehicle", VEHICLE, "--sensors", "ideal", "--rate-hz", f"{RATE_HZ:g}",
                "--log", str(clog), "--quiet", "--exit-on-link-loss", "--takeoff-handover-m", "0"]
    sitl_cmd = [sys.executable, "-m", "sitl", "--scenario", SCENARIO, "--seed", str(args.seed), "--speedup", "1",
                "--out", f"udpout:{LOOPBACK}:{comp_port}", "--out", f"udpout:{LOOPBACK}:{gcs.port}",
                "--listen", f"udpin:{LOOPBACK}:{listen_port}", "--truth-log", str(d / "truth.csv"),
                "--tlog", str(d / "sitl.tlog")]
    print(f"bench_fuzz: run folder {d}\n  companion: {' '.join(comp_cmd[1:])}\n  sitl: {' '.join(sitl_cmd[1:])}")
    c_out, s_out = open(d / "companion.out", "w"), open(d / "sitl.out", "w")  # noqa: SIM115
    comp = subprocess.Popen(comp_cmd, cwd=ROOT, env=env, stdout=c_out, stderr=subprocess.STDOUT)
    sitl = subprocess.Popen(sitl_cmd, cwd=ROOT, env=env, stdout=s_out, stderr=subprocess.STDOUT)
    streams = {Receiver.VEHICLE: FuzzStream(FuzzConfig(Receiver.VEHICLE, seed=args.seed)),
               Receiver.COMPANION: FuzzStream(FuzzConfig(Receiver.COMPANION, seed=args.seed + 1))}
    if args.only is not None:
        streams = {r: st for r, st in streams.items() if (r == Receiver.VEHICLE) == (args.only == "sitl")}
    link_stream = FuzzStream(FuzzConfig(Receiver.VEHICLE, seed=args.seed + 2))
    link_total = round(args.link_share * args.datagrams) if Receiver.VEHICLE in streams else 0
    link_sent = 0
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(SITL_LISTEN_PEERS + 2)]
    for s in socks:
        s.bind((LOOPBACK, 0))
    sent: Counter[Receiver] = Counter()
    bytes_sent: Counter[Receiver] = Counter()
    send_errors = 0
    checks: list[tuple[str, bool]] = []
    t_fuzz0 = t_fuzz1 = t_m1 = math.nan
    ms_fuzz0 = ms_fuzz1 = 0
    comp_rc: int | None = None
    sitl_alive = False
    params0: dict[str, float] = {}
    params1: dict[str, float] = {}
    try:
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        while not gcs.heartbeats and time.monotonic() < deadline:
            gcs.poll(0.1)
        if not gcs.heartbeats:
            raise SystemExit("bench_fuzz: no heartbeat from the SITL")
        params0 = gcs.read_params()
        gcs_port = gcs.peer[1] if gcs.peer else -1
        link_ports = {port for port, _ in udp_sockets(sitl.pid)} - {listen_port, gcs_port}
        if len(link_ports) != 1:
            raise SystemExit(f"bench_fuzz: cannot tell the SITL's companion link among UDP ports {link_ports}")
        sitl_link = (LOOPBACK, link_ports.pop())
        print(f"  SITL companion link {sitl_link[1]}, --listen {listen_port}, companion {comp_port}; "
              f"{len(params0)} parameters read")
        deadline = time.monotonic() + FLIGHT_TIMEOUT_S
        while last_record(clog, "flight") is None:
            gcs.poll(0.05)
            if comp.poll() is not None or time.monotonic() > deadline:
                raise SystemExit(f"bench_fuzz: the companion never took off (exit {comp.poll()})")
        frame = last_record(clog, "frame")
        t_m0 = frame["t"] if frame else 0.0
        ms_fuzz0 = frame["ms"] if frame else 0
        window_s = max(10.0, land_time_s - t_m0 - FINISH_MARGIN_S)
        rate = args.datagrams / window_s
        print(f"  in the air at mission t {t_m0:.2f} s: fuzzing {args.datagrams} datagrams per process at "
              f"{rate:.0f}/s each for {window_s:.0f} s")
        t_fuzz0 = time.monotonic()
        while (min(sent[r] for r in streams) < args.datagrams or link_sent < link_total) and comp.poll() is None:
            due = min(args.datagrams, int((time.monotonic() - t_fuzz0) * rate) + 1)
            link_due = min(link_total, round(due * args.link_share))
            while link_sent < link_due:
                try:
                    socks[0].sendto(link_stream.next().data, sitl_link)
                except OSError:
                    send_errors += 1
                link_sent += 1
            for rec in streams:
                k = 0
                while sent[rec] < due and k < BURST:
                    data = streams[rec].next().data
                    i = sent[rec]
                    if rec == Receiver.VEHICLE:
                        sock, dest = socks[1 + i % SITL_LISTEN_PEERS], (LOOPBACK, listen_port)
                    else:
                        sock, dest = socks[-1], (LOOPBACK, comp_port)
                    try:
                        sock.sendto(data, dest)
                    except OSError:  # e.g. a 64 kB datagram the loopback refused, or the peer gone
                        send_errors += 1
                    sent[rec] += 1
                    bytes_sent[rec] += len(data)
                    k += 1
            gcs.poll(POLL_S)
        t_fuzz1 = time.monotonic()
        frame = last_record(clog, "frame")
        t_m1 = frame["t"] if frame else math.nan
        ms_fuzz1 = frame["ms"] if frame else 0
        print(f"  fuzz done in {t_fuzz1 - t_fuzz0:.1f} s wall, mission t {t_m0:.2f} -> {t_m1:.2f} s "
              f"(land time {land_time_s:g} s)")
        while comp.poll() is None and time.monotonic() < deadline:
            gcs.poll(0.1)
        comp_rc = comp.poll()
        if comp_rc is None:
            comp.kill()
            comp_rc = comp.wait()
        sitl_alive = sitl.poll() is None
        params1 = gcs.read_params() if sitl_alive else {}
    finally:
        stop_process(sitl, SITL_STOP_S)
        if comp.poll() is None:
            comp.kill()
            comp.wait()
        c_out.close()
        s_out.close()
        for s in socks:
            s.close()

    sitl_text = (d / "sitl.out").read_text(errors="replace")
    end = last_record(clog, "end") or {}
    events = [json.loads(x) for x in clog.read_bytes().splitlines() if x.startswith(b'{"type": "event"')]
    warnings = [e["text"] for e in events if e["level"] != "info"]

    # ---------------------------------------------------------------- rates over the fuzz window
    hb = np.array([h[0] for h in gcs.heartbeats])
    hb_rate, hb_min, hb_gap = per_second(hb, t_fuzz0, t_fuzz1)
    # tlog stamps are the SITL's boot time (simulation time, paced on the wall clock): the fuzz window there is
    # given by the companion's frames logged when the fuzz started and ended
    ours = [(t - SIM_EPOCH_S, mid) for t, s, c, mid in tlog_packets(d / "sitl.tlog") if (s, c) == COMPANION_IDS]
    t_ch = np.array([t for t, mid in ours if mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT])
    t_sp = np.array([t for t, mid in ours if mid == mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED])
    w0, w1 = ms_fuzz0 / 1000.0, ms_fuzz1 / 1000.0
    ch_rate, ch_min, ch_gap = per_second(t_ch, w0, w1)
    sp_rate, sp_min, sp_gap = per_second(t_sp, w0, w1)

    # ---------------------------------------------------------------- the vehicle's state
    truth = read_truth(d / "truth.csv")
    mode, armed = truth["mode"].astype(int), truth["armed"].astype(int)
    i_land = int(np.argmax(mode != GUIDED)) if (mode != GUIDED).any() else len(mode)
    t_land = float(truth["t_s"][i_land]) if i_land < len(mode) else math.nan
    flight = last_record(clog, "flight") or {}
    shift = (flight.get("takeoff_ms", 0) - flight.get("mission_t0_ms", 0)) / 1000.0
    ref = load_mission(MISSION).to_trajectory()
    pos = np.column_stack([truth["x"], truth["y"], truth["z"]])
    visits = stage_visits(truth["t_s"] + shift, pos, ref)
    # the companion sets these for the flight and restores them after landing: their change is its own
    changed = {k: (params0.get(k), params1.get(k)) for k in set(params0) | set(params1)
               if params0.get(k) != params1.get(k) and k not in COMPANION_FLIGHT_PARAMS}
    hb_states = {(m, a) for t, m, a in gcs.heartbeats if t_fuzz0 <= t <= t_fuzz1}

    checks += [
        ("companion exited 0 (mission flown, landed, disarmed)", comp_rc == 0),
        ("SITL alive until stopped, exit 0 on SIGTERM", sitl_alive and sitl.returncode == 0),
        (f"{args.datagrams} datagrams sent to each process during the flight",
         min(sent[r] for r in streams) >= args.datagrams and t_m1 < land_time_s),
        (f"SITL heartbeats at 1 Hz through the fuzz (within 10 %, no gap >= {HEARTBEAT_GAP_LIMIT_S:g} s)",
         abs(hb_rate - 1.0) < RATE_TOL and hb_gap < HEARTBEAT_GAP_LIMIT_S),
        (f"companion heartbeats at 1 Hz through the fuzz (tlog; within 10 %, no gap >= {HEARTBEAT_GAP_LIMIT_S:g} s)",
         abs(ch_rate - 1.0) < RATE_TOL and ch_gap < HEARTBEAT_GAP_LIMIT_S),
        (f"companion setpoints at {RATE_HZ:g} Hz through the fuzz (tlog; within 10 %, no gap >= "
         f"{SETPOINT_GAP_LIMIT_S:g} s)", abs(sp_rate / RATE_HZ - 1.0) < RATE_TOL and sp_gap < SETPOINT_GAP_LIMIT_S),
        ("GUIDED and armed in every heartbeat of the fuzz window", hb_states == {(GUIDED, True)}),
        ("GUIDED and armed in every truth frame until the companion's LAND, at the land time",
         bool((armed[:i_land] == 1).all()) and i_land < len(mode) and mode[i_land] == LAND
         and abs(t_land + shift - land_time_s) < 0.1),
        ("parameters unchanged", not changed and len(params1) == len(params0) > 0),
        ("every stage reached and landed", all(v["reached_s"] is not None for v in visits)),
        ("no failsafe or warning in the companion log", not warnings),
    ]

    # ---------------------------------------------------------------- report
    print("\nsent (datagrams by category):")
    for rec in streams:
        name = "SITL" if rec == Receiver.VEHICLE else "companion"
        print(f"  to the {name}: {counts_line(streams[rec].counts)}; {bytes_sent[rec] / 1e6:.1f} MB")
    if link_total:
        print(f"  to the SITL's companion-link port {sitl_link[1]} (a connected socket): "
              f"{counts_line(link_stream.counts)}")
    print(f"  send errors (refused by the loopback): {send_errors}")
    sc = sitl_counts(sitl_text)
    summary = next((ln for ln in sitl_text.splitlines() if "stopped at" in ln), "(no exit summary)")
    print("\nSITL counted (exit summary):\n  " + summary)
    print("  " + ", ".join(f"{k} {v}" for k, v in sc.items() if v not in (None, "")))
    print("companion counted (end record):")
    keys = ("exit_code", "frames", "targets_sent", "rx_datagrams", "bad_datagrams", "rx_messages", "foreign_messages",
            "spoofed_messages", "non_finite_samples", "diverged")
    print("  " + ", ".join(f"{k} {end.get(k)}" for k in keys))
    lat = end.get("latency_us") or {}
    print(f"  latency frame -> setpoint: median {lat.get('median', math.nan):.0f} us, "
          f"p99 {lat.get('p99', math.nan):.0f} us, max {lat.get('max', math.nan):.0f} us")
    print("\nrates over the fuzz window:")
    print(f"  SITL heartbeat at the GCS link: {hb_rate:.3f} Hz, fewest in a second {hb_min:g}, "
          f"largest gap {hb_gap:.2f} s")
    print(f"  companion heartbeat (tlog):     {ch_rate:.3f} Hz, fewest in a second {ch_min:g}, "
          f"largest gap {ch_gap:.2f} s")
    in_window = np.sort(t_sp[(t_sp >= w0) & (t_sp <= w1)])
    late = int((np.diff(in_window) > LATE_SETPOINT_S).sum()) if len(in_window) > 1 else 0
    print(f"  companion setpoints (tlog):     {sp_rate:.1f} Hz, fewest in a second {sp_min:g}, largest gap "
          f"{sp_gap * 1e3:.0f} ms, gaps > {LATE_SETPOINT_S * 1e3:.0f} ms: {late}")
    print("\nvehicle:")
    print(f"  modes during the fuzz (heartbeats): {sorted(hb_states)}; LAND at mission t {t_land + shift:.2f} s "
          f"(land time {land_time_s:g} s)")
    print("  stages: " + ", ".join(f"{v['stage']} {'ok' if v['reached_s'] is not None else 'MISSED'}" for v in visits))
    print(f"  parameters changed: {changed or 'none'}")
    print(f"  companion warnings: {warnings or 'none'}")
    print("\nchecks:")
    for text, ok in checks:
        print(f"  [{'ok' if ok else 'FAIL'}] {text}")
    if sitl.returncode not in (0, None) or not sitl_alive:
        print("\nSITL output tail:\n  " + "\n  ".join(sitl_text.strip().splitlines()[-12:]))
    result = {
        "sent": {r.value: {c.value: n for c, n in streams[r].counts.items()} for r in streams},
        "sent_to_sitl_link_port": {c.value: n for c, n in link_stream.counts.items()},
        "sitl": sc, "companion_end": end, "rates": {"sitl_hb_hz": hb_rate, "companion_hb_hz": ch_rate,
                                                   "setpoint_hz": sp_rate},
        "checks": {t: ok for t, ok in checks},
    }  # fmt: skip
    (d / "bench_fuzz.json").write_text(json.dumps(result, indent=1, default=str))
    return 0 if all(ok for _, ok in checks) else 1


if __name__ == "__main__":
    sys.exit(main())
