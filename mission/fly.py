"""``python -m mission fly``: the experiment over real MAVLink, one SITL and one companion process per flight.

For each law and seed: ``python -m sitl`` (``--lockstep`` or real time, ``--seed k``, truth log, tlog) and
``python -m companion`` on a free loopback port, in a run folder; the companion flies the mission, lands and
exits, the SITL is stopped (SIGTERM), and the SITL's truth log is scored with ``mission.metrics.compute_metrics``
exactly as ``simulate`` scores its in-process log: the true payload height and acceleration, the true UAV
position and the uncorrected mission reference at mission time, over mission time [0, scenario.duration_s].
The companion log gives mission time zero (as a SITL frame) and the estimates (for ``observer_rms_m``).
Processes and files are the edges; scoring (``score_run``) is a pure function of the two logs.

With a ``link_fault`` (``fly --link-fault 'loss=0.1,jitter_ms=20,seed=3'``) a third process,
``python -m labtools.linkfault``, sits between them: the SITL sends to the relay, the relay to the companion, and the
companion's replies go back through it; its counters land in ``linkfault.json`` and in the run record. Real time
(``--realtime``) is the meaningful clock for link faults. In lockstep the SITL waits for every answer, so latency
and jitter only cost wall time, and a lost frame or answer makes it fall back to real time until the next answer
comes: ``fly`` then shortens the SITL's ``--lockstep-timeout-s`` (``lockstep_timeout_for``) so that a loss costs
a short stall rather than a second, and the flight is no longer reproducible.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from flightcore.missionfile import load_mission
from flightcore.units import MS_PER_S
from labtools.faultmodel import LinkFault
from mission.flyscore import COMPANION_LOG, TRUTH_LOG, FlyError, score_run
from mission.simulate import vehicle_of
from sitl.params import Scenario, load_scenario

ROOT = Path(__file__).resolve().parents[1]
LOOPBACK = "127.0.0.1"
SITL_TLOG = "sitl.tlog"
SITL_OUT = "sitl.out"
COMPANION_OUT = "companion.out"
LINKFAULT_STATS = "linkfault.json"
LINKFAULT_OUT = "linkfault.out"
LINKFAULT_LOCKSTEP_TIMEOUT_S = 0.05
"""SITL ``--lockstep-timeout-s`` floor with a link fault: a lost frame or answer costs this much wall time
(plus twice the worst round trip), well under the companion's 0.5 s stale-telemetry limit."""
POLL_S = 0.25
STOP_TIMEOUT_S = 10.0
LOCKSTEP_TIMEOUT_S = 600.0
REALTIME_MARGIN_S = 120.0
GROUND_HANDOVER_M = 0.0
"""Companion ``--takeoff-handover-m`` for this SITL: it lets GUIDED targets take the take-off over at the ground,
so the companion streams the mission's climb from the first frame in the air, as ``simulate`` flies it."""
TRANSPORTS = {True: "mavlink-lockstep", False: "mavlink-realtime"}


def free_udp_port() -> int:
    """A loopback UDP port nobody is bound to right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((LOOPBACK, 0))
        return int(s.getsockname()[1])


@dataclass(frozen=True)
class FlySpec:
    """One flight over MAVLink."""

    scenario: str
    law: str
    seed: int
    run_dir: Path
    mission: str | None = None
    sensors: str | None = None
    lockstep: bool = True
    vehicle: str | None = None
    """The companion's vehicle file (default: the one the scenario names)."""
    tuning: str | None = None
    estimator: str | None = None
    model_mass_scale: float = 1.0
    model_stiffness_scale: float = 1.0
    keep_log: bool = False
    timeout_s: float | None = None
    takeoff_handover_m: float | None = None
    """Passed to the companion (None: its default); ``python -m mission fly`` sets ``GROUND_HANDOVER_M``."""
    companion_args: tuple[str, ...] = ()
    sitl_args: tuple[str, ...] = ()
    link_fault: LinkFault | None = None
    """A ``labtools.linkfault`` relay between SITL and companion (None: they talk directly)."""
    python: str = field(default=sys.executable)

    @property
    def name(self) -> str:
        return f"{self.law}-seed{self.seed}"


def worst_round_trip_s(lf: LinkFault) -> float:
    """The longest delay (s) a datagram and its answer can get from the relay, there and back."""
    return sum((p.latency_ms + p.jitter_ms + (p.reorder_ms if p.reorder else 0.0)) / MS_PER_S
               for p in (lf.forward, lf.reverse))  # fmt: skip


def lockstep_timeout_for(lf: LinkFault) -> float:
    """SITL ``--lockstep-timeout-s`` behind a link fault: long enough for any delayed answer, short enough that a
    lost one costs little (it must also stay well under the companion's ``--stale-s``)."""
    return LINKFAULT_LOCKSTEP_TIMEOUT_S + 2.0 * worst_round_trip_s(lf)


def sitl_command(spec: FlySpec, sc: Scenario, port: int) -> list[str]:
    d = spec.run_dir
    cmd = [spec.python, "-m", "sitl", "--scenario", spec.scenario, "--seed", str(spec.seed),
           "--out", f"udpout:{LOOPBACK}:{port}", "--truth-log", str(d / TRUTH_LOG), "--tlog", str(d / SITL_TLOG)]
    cmd += ["--lockstep"] if spec.lockstep else ["--speedup", "1"]
    if spec.sensors:
        cmd += ["--sensors", spec.sensors]
    if (spec.lockstep and spec.link_fault is not None
            and not any(x.startswith("--lockstep-timeout-s") for x in spec.sitl_args)):
        cmd += ["--lockstep-timeout-s", f"{lockstep_timeout_for(spec.link_fault):.6g}"]
    return cmd + list(spec.sitl_args)


def relay_command(spec: FlySpec, listen_port: int, companion_port: int) -> list[str]:
    """``python -m labtools.linkfault`` from the SITL's port to the companion's, counters into the run folder."""
    assert spec.link_fault is not None
    return [spec.python, "-m", "labtools.linkfault", "--listen", f"udpin:{LOOPBACK}:{listen_port}",
            "--to", f"udpout:{LOOPBACK}:{companion_port}", "--stats", str(spec.run_dir / LINKFAULT_STATS),
            *spec.link_fault.to_args()]  # fmt: skip


def companion_command(spec: FlySpec, sc: Scenario, port: int) -> list[str]:
    mission = spec.mission or sc.mission
    cmd = [spec.python, "-m", "companion", f"udpin:{LOOPBACK}:{port}", "--mission", mission,
           "--attenuation", spec.law, "--vehicle", vehicle_of(sc, spec.vehicle), "--sensors", sc.sensors.profile,
           "--rate-hz", f"{sc.sensors.telemetry_rate_hz:g}", "--log", str(spec.run_dir / COMPANION_LOG),
           "--exit-on-link-loss", "--quiet"]
    if spec.tuning:
        cmd += ["--tuning", spec.tuning]
    if spec.estimator:
        cmd += ["--estimator", spec.estimator]
    if spec.takeoff_handover_m is not None:
        cmd += ["--takeoff-handover-m", repr(spec.takeoff_handover_m)]
    if spec.model_mass_scale != 1.0:
        cmd += ["--model-mass-scale", repr(spec.model_mass_scale)]
    if spec.model_stiffness_scale != 1.0:
        cmd += ["--model-stiffness-scale", repr(spec.model_stiffness_scale)]
    return cmd + list(spec.companion_args)


def child_env() -> dict[str, str]:
    """The environment for a SITL, companion or relay process: MAVLink 2, unbuffered output, one BLAS thread."""
    env = {**os.environ, "MAVLINK20": "1", "PYTHONUNBUFFERED": "1"}
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


@contextlib.contextmanager
def signals_deferred() -> Iterator[None]:
    """SIGINT and SIGTERM held until the block ends, then raised as they came: a KeyboardInterrupt inside
    ``subprocess.Popen`` leaves the child it forked running with no Popen to stop it (an orphan SITL), so the
    processes a flight starts are all known before a signal can stop it. Only the main thread has handlers."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    held = (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.signal(s, lambda n, _f: caught.append(n)) for s in held}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if caught:
            signal.raise_signal(caught[0])  # to the handler the caller had (KeyboardInterrupt, Terminated)


def stop_process(p: subprocess.Popen, timeout_s: float = STOP_TIMEOUT_S) -> int:
    """SIGTERM, then SIGKILL if it has not gone within ``timeout_s``; the exit status."""
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(timeout_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
    return int(p.returncode)


class Flight:
    """One SITL + companion pair, polled by the caller (so two can fly side by side)."""

    def __init__(self, spec: FlySpec) -> None:
        self.spec = spec
        self.sc = load_scenario(spec.scenario, sensors=spec.sensors)
        self.sitl: subprocess.Popen | None = None
        self.comp: subprocess.Popen | None = None
        self.relay: subprocess.Popen | None = None
        self.wall0 = 0.0
        self.wall_s = math.nan
        self._files: list[IO[str]] = []
        self._tail = LogTail(spec.run_dir / COMPANION_LOG)
        self._speed_ref: tuple[float, float] | None = None
        self._speed = math.nan
        self._hang_m = self.sc.plant.payload.rest_length_m + self.sc.sag_m
        mission_t = load_mission(spec.mission or self.sc.mission).land_time_s()
        self.timeout_s = spec.timeout_s or (
            LOCKSTEP_TIMEOUT_S if spec.lockstep else 1.5 * (mission_t or self.sc.duration_s) + REALTIME_MARGIN_S
        )
        if spec.lockstep and spec.link_fault is not None and not spec.timeout_s:
            # every frame waits a round trip, every lost frame or answer a lockstep timeout
            lf = spec.link_fault
            frames = (mission_t or self.sc.duration_s) * self.sc.sensors.telemetry_rate_hz
            p_lost = 1.0 - (1.0 - lf.forward.loss) * (1.0 - lf.reverse.loss)
            self.timeout_s += 2.0 * frames * (worst_round_trip_s(lf) + p_lost * lockstep_timeout_for(lf))

    def processes(self) -> list[subprocess.Popen]:
        return [p for p in (self.comp, self.relay, self.sitl) if p is not None]

    def start(self) -> None:
        with signals_deferred():
            self._start()

    def _start(self) -> None:
        d = self.spec.run_dir
        d.mkdir(parents=True, exist_ok=True)
        port = free_udp_port()
        env = child_env()
        c_out = open(d / COMPANION_OUT, "w")  # noqa: SIM115 - closed in finish()
        s_out = open(d / SITL_OUT, "w")  # noqa: SIM115
        self._files = [c_out, s_out]
        self.wall0 = time.perf_counter()
        # the companion binds the port first, then the relay (if any), then the SITL starts sending
        self.comp = subprocess.Popen(companion_command(self.spec, self.sc, port), cwd=ROOT, env=env,
                                     stdout=c_out, stderr=subprocess.STDOUT)
        sitl_port = port
        if self.spec.link_fault is not None:
            sitl_port = free_udp_port()
            r_out = open(d / LINKFAULT_OUT, "w")  # noqa: SIM115
            self._files.append(r_out)
            self.relay = subprocess.Popen(relay_command(self.spec, sitl_port, port), cwd=ROOT, env=env,
                                          stdout=r_out, stderr=subprocess.STDOUT)
        self.sitl = subprocess.Popen(sitl_command(self.spec, self.sc, sitl_port), cwd=ROOT, env=env,
                                     stdout=s_out, stderr=subprocess.STDOUT)

    def done(self) -> bool:
        assert self.comp is not None and self.sitl is not None
        if self.comp.poll() is not None:
            return True
        if time.perf_counter() - self.wall0 > self.timeout_s:
            stop_process(self.comp)
            return True
        if self.sitl.poll() is not None or (self.relay is not None and self.relay.poll() is not None):
            # the SITL (or the relay) died: the companion exits on link loss within seconds
            try:
                self.comp.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                stop_process(self.comp)
            return True
        return False

    def status(self) -> str:
        """Stage, mission time, speed factor and payload estimate from the companion log's latest frame."""
        rec = self._tail.last_frame()
        if rec is None:
            return f"{self.spec.name}: starting"
        wall = time.perf_counter()
        if self._speed_ref is not None and wall > self._speed_ref[0]:
            self._speed = (rec["t"] - self._speed_ref[1]) / (wall - self._speed_ref[0])
        self._speed_ref = (wall, rec["t"])
        dev = rec["zp_hat"] - (rec["z"] - self._hang_m)
        return (f"{self.spec.name}: {rec['stage']} t {rec['t']:5.1f} s x{self._speed:4.1f} "
                f"zp_hat {rec['zp_hat']:+.3f} m (dev {dev:+.3f})")

    def finish(self) -> dict[str, Any]:
        """Stop the SITL, check the companion's exit and score the flight."""
        assert self.comp is not None and self.sitl is not None
        self.wall_s = time.perf_counter() - self.wall0
        comp_rc = self.comp.wait()
        sitl_rc = stop_process(self.sitl)
        relay_rc = stop_process(self.relay) if self.relay is not None else None
        for f in self._files:
            f.close()
        d = self.spec.run_dir
        if comp_rc != 0:
            tail = (d / COMPANION_OUT).read_text(errors="replace").strip().splitlines()[-5:]
            raise FlyError(f"{self.spec.name}: companion exited {comp_rc} (SITL {sitl_rc}); logs in {d}:\n  "
                           + "\n  ".join(tail))
        rec = score_run(d, self.sc, self.spec.mission or self.sc.mission, self.spec.law, self.spec.seed,
                        keep_log=self.spec.keep_log)
        rec["wall_s"] = self.wall_s
        rec["rtf"] = rec["flight_s"] / self.wall_s if self.wall_s > 0 else math.inf
        rec["sitl_exit"] = sitl_rc
        if self.spec.link_fault is not None:
            rec["link_fault"] = read_link_stats(d, self.spec.link_fault, relay_rc)
        return rec


def read_link_stats(run_dir: Path, lf: LinkFault, relay_rc: int | None) -> dict[str, Any]:
    """The relay's configuration and counters (``linkfault.json``; counters None if it wrote none)."""
    out: dict[str, Any] = {"spec": lf.describe(), "exit": relay_rc}
    try:
        stats = json.loads((run_dir / LINKFAULT_STATS).read_text())
    except (OSError, ValueError):
        return {**out, "forward": None, "reverse": None}
    return {**out, **{k: stats.get(k) for k in ("forward", "reverse", "wall_s")}}


class LogTail:
    """Reads the companion log as it grows (for the live status line)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._pos = 0
        self._ino = -1
        self._last: dict[str, Any] | None = None
        self._partial = ""

    def last_frame(self) -> dict[str, Any] | None:
        try:
            with open(self.path, encoding="utf-8") as f:
                ino = os.fstat(f.fileno()).st_ino
                if ino != self._ino:  # a new file (the log rotated): read it from its start
                    self._ino, self._pos, self._partial = ino, 0, ""
                f.seek(self._pos)
                chunk = f.read()
                self._pos = f.tell()
        except OSError:
            return self._last
        lines = (self._partial + chunk).split("\n")
        self._partial = lines.pop()
        for line in reversed(lines):
            if '"type": "frame"' in line:
                self._last = json.loads(line)
                break
        return self._last


def fly_many(
    specs: list[FlySpec],
    jobs: int = 1,
    status: Callable[[int, int, list[str]], None] | None = None,
) -> list[dict[str, Any]]:
    """Fly ``specs``, ``jobs`` at a time; records in the order of ``specs``. Raises FlyError on a failed flight."""
    out: list[dict[str, Any] | None] = [None] * len(specs)
    pending = list(enumerate(specs))
    active: list[tuple[int, Flight]] = []
    errors: list[str] = []
    done = 0
    try:
        while pending or active:
            while pending and len(active) < max(1, jobs):
                i, spec = pending.pop(0)
                fl = Flight(spec)
                active.append((i, fl))  # before its processes start: a signal inside start() stops them too
                fl.start()
            time.sleep(POLL_S)
            still: list[tuple[int, Flight]] = []
            for i, fl in active:
                if not fl.done():
                    still.append((i, fl))
                    continue
                done += 1
                try:
                    out[i] = fl.finish()
                except FlyError as exc:  # the other flights go on; all failures are reported at the end
                    errors.append(str(exc))
            active = still
            if status is not None:
                status(done, len(specs), [fl.status() for _, fl in active])
    finally:
        for _, fl in active:
            for p in fl.processes():
                stop_process(p)
    if errors:
        raise FlyError("\n".join(errors))
    return out  # type: ignore[return-value]


def default_runs_dir() -> Path:
    return ROOT / "runs" / time.strftime("fly-%Y%m%d-%H%M%S")
