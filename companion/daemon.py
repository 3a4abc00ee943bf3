"""The companion daemon: MAVLink in, ``CompanionPipeline`` in the middle, GUIDED targets out.

One flight, as a state machine driven by the autopilot's messages (their timestamps are the clock; the wall
clock only paces heartbeats, the status line and link/stale timeouts):

connect   wait for the autopilot's HEARTBEAT (our own HEARTBEAT goes out at 1 Hz from then on)
setup     read MOT_THST_MAX_N (thrust normalisation) and WPNAV_SPEED_UP; request the streams at the telemetry rate
sync      answer every frame (SYSTEM_TIME) until a lockstep SITL says ``Lockstep: engaged`` (or, with an autopilot
          that does not, for ``LOCKSTEP_WAIT_S``)
takeoff   on one frame: GUIDED, arm, MAV_CMD_NAV_TAKEOFF to the mission's take-off altitude. The frame before the
          first one in the air is mission time zero (it is the SITL's physics time zero: its flights start on
          the frame the take-off command arrives).
mission   every frame: Telemetry -> pipeline -> SET_POSITION_TARGET_LOCAL_NED with the frame's time_boot_ms (the
          lockstep answer), from the first frame in the air: the mission's own climb replaces the autopilot's
          take-off. With ``takeoff_handover_m`` > 0 (for an autopilot whose land detector fires under a GUIDED
          target at ground level) WPNAV_SPEED_UP := the mission's climb speed, so that the autopilot's take-off is
          the mission's min-jerk climb, and it flies until the reference is that high (``docs/companion.md``).
landing   at the mission's land time MAV_CMD_NAV_LAND; wait for the disarm; restore WPNAV_SPEED_UP; exit 0.

Failsafes (``companion.failsafe``): stale position -> hold (latched, law off, LAND at the land time as planned);
estimator divergence -> attenuation off (warning in the log, STATUSTEXT to the autopilot); the vehicle leaves
GUIDED -> passive: no command any more, heartbeats and log go on, exit 5 at the disarm; link lost or autopilot
rebooted -> exit 3 with ``exit_on_link_loss``, else wait for the heartbeat (at most ``FailsafeParams.link_wait_s``,
then exit 3) and then hold if the vehicle is still flying in GUIDED (never resume the mission, never re-arm a
rebooted vehicle).

Restart: a companion started next to a vehicle that is already flying (``companion.failsafe.takeover``) holds
position in GUIDED and lands at the mission's land time when an interrupted log of the same mission gives the
mission clock (else it lands now); in LAND after the land time it waits for the disarm; in any other mode it is
passive. It continues such a log (``JsonlLog``) rather than replacing it.

Trust: the autopilot is the system/component of the first autopilot HEARTBEAT, at the address it came from.
Messages with its ids from any other address are counted (``spoofed_messages``) and ignored; the address only
changes while the link is lost (an autopilot restarted on another port).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from enum import StrEnum
from importlib import resources
from pathlib import Path
from typing import IO, Any

from companion import mavlink_io as mio
from companion.failsafe import DivergenceMonitor, FailsafeParams, LinkWatch, Takeover, position_stale, takeover
from companion.laws import OffLaw
from companion.mavlink_io import MavlinkLink, mavlink
from companion.model import CompanionConfig, load_config
from companion.pipeline import CompanionPipeline, make_law
from flightcore.missionfile import Mission, load_mission
from flightcore.records import Target
from flightcore.trajectory import MinJerkLine, Trajectory
from flightcore.units import CM_PER_M
from flightcore.wire.protocol import COMPANION_COMPONENT_ID, COMPANION_SYSTEM_ID, LOCKSTEP_OFF_TEXT, LOCKSTEP_ON_TEXT

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_USAGE = 2
EXIT_LINK_LOST = 3
EXIT_REFUSED = 4
EXIT_ABORTED = 5

DEFAULT_ENDPOINT = "udpin:0.0.0.0:14540"
DEFAULT_RATE_HZ = {"ideal": 100.0, "realistic": 50.0}
"""Telemetry rate of each sensor profile: the streams must come once per autopilot telemetry frame."""
FALLBACK_RATE_HZ = 50.0
POLL_S = 0.05
HEARTBEAT_PERIOD_S = 1.0
REQUEST_TIMEOUT_S = 1.0
REQUEST_RETRIES = 3
LOCKSTEP_WAIT_S = 2.0
"""Wall time of answered frames after which an autopilot that never said ``Lockstep: engaged`` is flown as is."""
STREAM_TIMEOUT_S = 10.0
TAKEOFF_DETECT_S = 2.0
"""Frame time after the take-off command within which EXTENDED_SYS_STATE must leave ON_GROUND."""
STATUS_PERIOD_S = 1.0
DEFAULT_HANDOVER_M = 0.0
HANDOVER_SEARCH_STEPS = 60
ADOPT_ALTITUDE_M = 0.5
"""Without EXTENDED_SYS_STATE, an armed vehicle this high above home counts as flying (take-over)."""
PARAM_THRUST_MAX = "MOT_THST_MAX_N"
PARAM_SPEED_UP = "WPNAV_SPEED_UP"
PARAM_GUID_TIMEOUT = "GUID_TIMEOUT"
PARAM_FS_LAND = "PLD_FS_GUID_TIME"
PARAM_TOL = 1e-6
LOCKSTEP_SPIN_S = 0.001
"""In lockstep the link polls this long before sleeping: the next frame comes within a few hundred µs."""
SPEED_TOL_CM_S = 1e-3
GUIDED = mavlink.COPTER_MODE_GUIDED
IN_AIR_STATES = frozenset({mavlink.MAV_LANDED_STATE_TAKEOFF, mavlink.MAV_LANDED_STATE_IN_AIR})
NOT_AUTOPILOTS = frozenset({mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER})
STREAMS = (
    mavlink.MAVLINK_MSG_ID_ATTITUDE,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink.MAVLINK_MSG_ID_HIGHRES_IMU,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME,
)
"""Requested in this order: SYSTEM_TIME last, so it closes each frame (the lockstep SITL forces that anyway)."""
STATE_TYPES = frozenset({*mio.TELEMETRY_TYPES, "EXTENDED_SYS_STATE"})
USED_FIELDS = {
    "ATTITUDE": ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"),
    "LOCAL_POSITION_NED": ("x", "y", "z", "vx", "vy", "vz"),
    "HIGHRES_IMU": ("xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro"),
    "ATTITUDE_TARGET": ("thrust",),
}
"""The telemetry fields the pipeline reads: a sample with any of them not finite is dropped (counted)."""
LOG_DIGITS = 6
LATENCY_MIN_US = 1.0
LATENCY_BIN_RATIO = 1.01
_LOG_BIN = math.log(LATENCY_BIN_RATIO)


class Phase(StrEnum):
    CONNECT = "connect"
    SETUP = "setup"
    SYNC = "sync"
    TAKEOFF = "takeoff"
    MISSION = "mission"
    HOLD = "hold"
    PASSIVE = "passive"
    LANDING = "landing"
    LINK_LOST = "link-lost"
    IDLE = "idle"


FLYING_PHASES = frozenset({Phase.TAKEOFF, Phase.MISSION, Phase.HOLD})


@dataclass(frozen=True)
class DaemonOptions:
    """Everything the command line sets (``python -m companion --help``)."""

    endpoint: str = DEFAULT_ENDPOINT
    mission: str = "five_stage.waypoints"
    attenuation: str = "improved"
    estimator: str | None = None
    config: str = "default"
    sensors: str | None = "ideal"
    rate_hz: float | None = None
    model_mass_scale: float = 1.0
    model_stiffness_scale: float = 1.0
    log_path: str | None = None
    quiet: bool = False
    exit_on_link_loss: bool = False
    takeoff_handover_m: float = DEFAULT_HANDOVER_M
    system_id: int = COMPANION_SYSTEM_ID
    component_id: int = COMPANION_COMPONENT_ID
    failsafe: FailsafeParams = field(default_factory=FailsafeParams)


def config_for_scenario(scenario: str) -> str:
    """The companion config named like a scenario (``case1``), else ``default`` (as ``mission simulate``)."""
    name = Path(scenario).name.removesuffix(".toml")
    return name if resources.files("companion.configs").joinpath(f"{name}.toml").is_file() else "default"


@dataclass(frozen=True)
class FlightPlan:
    """What the options resolve to before anything is connected (a bad mission or config fails here)."""

    mission: Mission
    reference: Trajectory
    config: CompanionConfig
    rate_hz: float
    takeoff_alt_m: float
    climb_speed_m_s: float
    land_time_s: float
    handover_s: float


def _handover_time(ref: Trajectory, rise_m: float) -> float:
    """First time (s) the reference is ``rise_m`` above its start (bisection on the monotonic take-off climb)."""
    if rise_m <= 0.0:
        return 0.0
    seg = ref.segments[0]
    z0 = ref.start_pos_m[2]
    lo, hi = ref.t_start_s, seg.t0_s + seg.duration_s
    if ref.sample(hi).pos[2] - z0 < rise_m:
        return hi
    for _ in range(HANDOVER_SEARCH_STEPS):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ref.sample(mid).pos[2] - z0 < rise_m else (lo, mid)
    return hi


def build_plan(opts: DaemonOptions) -> FlightPlan:
    """Load and check the mission and the companion config (raises MissionError / ScenarioError / ValueError)."""
    mission = load_mission(opts.mission)
    ref = mission.to_trajectory()
    cfg = load_config(opts.config, sensors=opts.sensors)
    if opts.model_mass_scale != 1.0 or opts.model_stiffness_scale != 1.0:
        cfg = replace(cfg, model=cfg.model.scaled(opts.model_mass_scale, opts.model_stiffness_scale))
    make_law(opts.attenuation, cfg, ref)  # an unknown law fails now
    seg = ref.segments[0]
    if not isinstance(seg, MinJerkLine) or seg.end_pos_m[2] <= seg.start_pos_m[2]:
        raise ValueError(f"{mission.source}: the trajectory does not start with a take-off climb")
    land = mission.land_time_s()
    rate = opts.rate_hz or DEFAULT_RATE_HZ.get(opts.sensors or "", FALLBACK_RATE_HZ)
    if not (math.isfinite(rate) and rate > 0.0):
        raise ValueError(f"telemetry rate must be > 0 Hz, got {rate}")
    return FlightPlan(
        mission=mission,
        reference=ref,
        config=cfg,
        rate_hz=rate,
        takeoff_alt_m=seg.end_pos_m[2],
        climb_speed_m_s=seg.peak_speed_m_s,
        land_time_s=land if land is not None else ref.t_end_s,
        handover_s=_handover_time(ref, opts.takeoff_handover_m),
    )


@dataclass(frozen=True)
class PreviousRun:
    """What an interrupted log (no ``end`` record: the companion was killed) says about its flight."""

    records: int
    source: str | None
    """The mission file of its last ``start`` record."""
    mission_t0_ms: int | None
    """Mission time zero (autopilot boot ms) of its last ``flight`` record after that start."""
    last_frame_ms: int | None
    """The latest frame it logged (autopilot boot ms)."""


def _scan_log(data: bytes) -> tuple[int, PreviousRun | None]:
    """The length of the whole-line prefix of a log, and its ``PreviousRun`` if it was interrupted.

    Only the start, flight and end records and the last frame are decoded (a long flight logs ~45 kB/s)."""
    whole = data.rfind(b"\n") + 1
    records = 0
    last_type: str | None = None
    source: str | None = None
    t0: int | None = None
    last_frame = b""
    for line in data[:whole].splitlines():
        if line.startswith(b'{"type": "frame"'):
            records += 1
            last_type, last_frame = "frame", line
            continue
        try:
            rec = json.loads(line)
        except ValueError:
            continue  # never written by JsonlLog: skip it
        if not isinstance(rec, dict):
            continue
        records += 1
        last_type = rec.get("type")
        if last_type == "start":
            source, t0 = rec.get("source"), None
        elif last_type == "flight" and isinstance(rec.get("mission_t0_ms"), int):
            t0 = rec["mission_t0_ms"]
    if records == 0 or last_type == "end":
        return whole, None
    last_ms = None
    if last_frame:
        try:
            ms = json.loads(last_frame).get("ms")
            last_ms = ms if isinstance(ms, int) else None
        except ValueError:
            last_ms = None
    return whole, PreviousRun(records, source, t0, last_ms)


class JsonlLog:
    """The companion log: one JSON object per line, each written with a single ``write`` of the whole line
    (unbuffered: a kill at any moment leaves whole lines only).

    A log that ends without an ``end`` record belongs to a companion that was killed: it is continued (after
    any partial last line is cut off) and ``previous`` describes it; any other existing log is replaced.
    """

    def __init__(self, path: str | None) -> None:
        self._fd = -1
        self.previous: PreviousRun | None = None
        if not path:
            return
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        whole, prev = _scan_log(p.read_bytes()) if p.is_file() else (0, None)
        if prev is None:
            self._fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            return
        self.previous = prev
        self._fd = os.open(p, os.O_WRONLY | os.O_APPEND)
        os.ftruncate(self._fd, whole)

    def write(self, rec: dict[str, Any]) -> None:
        if self._fd < 0:
            return
        line = (json.dumps(rec) + "\n").encode()
        n = os.write(self._fd, line)
        while n < len(line):  # a regular file short-writes only when the disk is full: keep the line whole
            line = line[n:]
            n = os.write(self._fd, line)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def _r(v: float) -> float:
    return round(v, LOG_DIGITS) if math.isfinite(v) else v


class LatencyStats:
    """Frame arrival -> setpoint send, in seconds (perf_counter differences), in constant memory: a histogram
    with bins ``LATENCY_BIN_RATIO`` wide (quantiles are bin centres, within 0.5 %), the maximum exact."""

    def __init__(self) -> None:
        self.bins: dict[int, int] = {}
        self.n = 0
        self.max_s = -math.inf

    def add(self, dt_s: float) -> None:
        us = max(dt_s * 1e6, LATENCY_MIN_US)
        if not math.isfinite(us):
            return
        k = math.floor(math.log(us / LATENCY_MIN_US) / _LOG_BIN)
        self.bins[k] = self.bins.get(k, 0) + 1
        self.n += 1
        self.max_s = max(self.max_s, dt_s)

    def summary_us(self) -> dict[str, float]:
        if not self.n:
            return {"n": 0, "median": math.nan, "p99": math.nan, "max": math.nan}
        keys = sorted(self.bins)

        def q(p: float) -> float:
            rank = min(self.n - 1, round(p * (self.n - 1)))
            seen = 0
            for k in keys:
                seen += self.bins[k]
                if seen > rank:
                    return min(LATENCY_MIN_US * math.exp((k + 0.5) * _LOG_BIN), self.max_s * 1e6)
            return self.max_s * 1e6

        return {"n": self.n, "median": q(0.5), "p99": q(0.99), "max": self.max_s * 1e6}


class CompanionDaemon:
    """One flight of ``plan`` over ``link``; ``run`` returns the exit status."""

    def __init__(
        self,
        opts: DaemonOptions,
        plan: FlightPlan,
        link: MavlinkLink,
        log: JsonlLog,
        clock: Callable[[], float] = time.monotonic,
        console: IO[str] | None = None,
    ) -> None:
        self.opts = opts
        self.plan = plan
        self.link = link
        self.log = log
        self.clock = clock
        self.console = console if console is not None else sys.stderr
        self.fs = opts.failsafe
        self.pipeline = CompanionPipeline(plan.config, plan.reference, opts.attenuation, opts.estimator)
        self.law_name = opts.attenuation
        self.off_law = OffLaw()
        self.divergence = DivergenceMonitor(self.fs, plan.config.model)
        self.watch = LinkWatch(self.fs)
        self.latency = LatencyStats()
        self.phase = Phase.CONNECT
        self.exit_code: int | None = None
        self.stop_requested = False
        self.ap: tuple[int, int] | None = None
        self.ap_addr: tuple[str, int] | None = None
        """Where the autopilot's first HEARTBEAT came from: its messages from anywhere else are spoofed (the
        address changes only while the link is lost, to the address of the heartbeat that ends the loss)."""
        self.foreign_messages = 0
        self.spoofed_messages = 0
        self.non_finite_samples = 0
        self.link_lost_wall: float | None = None
        self.previous = log.previous
        self.latest: dict[str, Any] = {}
        self._backlog: list[Any] = []
        self.armed = False
        self.mode: int | None = None
        self.lockstep = False
        self.seen_guided = False
        self.thrust_max_n = plan.config.model.thrust_max_n
        self.speed_up_orig: float | None = None
        self.speed_up_set = False
        self.param_orig: dict[str, float] = {}
        """Autopilot parameters set for the flight, with the values to restore after it."""
        self.sync_since_s: float | None = None
        self.takeoff_cmd_ms: int | None = None
        self.prev_frame_ms: int | None = None
        self.last_frame_ms: int | None = None
        self.t0_ms: int | None = None
        self.last_pos: tuple[float, float, float] | None = None
        self.last_pos_t_s = -math.inf
        self.last_pos_wall: float | None = None
        self.last_yaw = 0.0
        self.hold_pos: tuple[float, float, float] | None = None
        self.resume_phase: Phase | None = None
        self.frames = 0
        self.targets_sent = 0
        self.non_finite_targets = 0
        self._hb_sent_s = -math.inf
        self._status_s = -math.inf
        self._status_ref: tuple[float, float] | None = None
        self._stage_names = plan.reference.stage_names
        self.t_m = math.nan
        self.adopted: Takeover | None = None

    # ------------------------------------------------------------------ log and console
    def event(self, text: str, level: str = "info", statustext: int | None = None) -> None:
        """A log event (and, with ``statustext`` severity, a STATUSTEXT to the autopilot)."""
        self.log.write({"type": "event", "ms": self.last_frame_ms, "t": _r(self.t_m), "level": level, "text": text})
        if level != "info" or not self.opts.quiet:
            self._clear_status()
            prefix = "payload-companion: " if level == "info" else f"payload-companion: {level}: "
            self.console.write(prefix + text + "\n")
            self.console.flush()
        if statustext is not None:
            self.link.send(mio.statustext(statustext, f"Companion: {text}"))

    def _clear_status(self) -> None:
        if not self.opts.quiet and self._status_ref is not None and self.console.isatty():
            self.console.write("\r\033[K")

    def _status(self, wall: float) -> None:
        if self.opts.quiet or wall - self._status_s < STATUS_PERIOD_S:
            return
        self._status_s = wall
        sim = (self.last_frame_ms or 0) / mio.MS_PER_S
        speed = math.nan
        if self._status_ref is not None and wall > self._status_ref[0]:
            speed = (sim - self._status_ref[1]) / (wall - self._status_ref[0])
        self._status_ref = (wall, sim)
        est = self.pipeline.estimate
        stage = self._stage_name(self.t_m) if math.isfinite(self.t_m) else "-"
        zp = f"{est.zp_m:+.3f}" if est else "-"
        dev = f"{est.zp_m - (est.z_m - self.divergence.hang_m):+.3f}" if est else "-"
        if math.isfinite(self.t_m):
            line = (
                f"{self.phase.value:9s} stage {stage:10s} t {self.t_m:7.2f} s  x{speed:5.1f}  law {self.law_name:8s} "
                f"zp_hat {zp} m  dev_hat {dev} m"
            )
        else:
            line = f"{self.phase.value:9s} frames {self.frames}  boot {sim:7.2f} s"
        end = "\r" if self.console.isatty() else "\n"
        self.console.write(line + end)
        self.console.flush()

    def _stage_name(self, t_m: float) -> str:
        return self._stage_names[self.plan.reference.stage_at(max(0.0, t_m))]

    # ------------------------------------------------------------------ main loop
    def run(self) -> int:
        plan = self.plan
        self.log.write(
            {
                "type": "start",
                "mission": plan.mission.name,
                "source": plan.mission.source,
                "attenuation": self.opts.attenuation,
                "estimator": self.pipeline.estimator_kind,
                "config": plan.config.name,
                "sensors": self.opts.sensors,
                "endpoint": self.opts.endpoint,
                "rate_hz": plan.rate_hz,
                "land_time_s": plan.land_time_s,
                "handover_s": plan.handover_s,
                "takeoff_alt_m": plan.takeoff_alt_m,
                "climb_speed_m_s": plan.climb_speed_m_s,
                "model": asdict(plan.config.model),
                "failsafe": asdict(self.fs),
                "stages": self._stage_names,
                "continues": asdict(self.previous) if self.previous else None,
            }
        )
        if self.previous is not None:
            self.event(f"continuing the log of an interrupted run ({self.previous.records} records)", "warning")
        self.event(f"waiting for an autopilot on {self.opts.endpoint}")
        try:
            while self.exit_code is None:
                if self.stop_requested:
                    self.finish(EXIT_OK, "stopped by signal")
                    break
                msgs, self._backlog = (self._backlog, []) if self._backlog else (self._receive(POLL_S), [])
                for m in msgs:
                    self._dispatch(m)
                    if self.exit_code is not None:
                        break
                if self.exit_code is None:
                    self._on_wall(self.clock())
        except Exception as exc:  # noqa: BLE001 - log it whole, then fail
            tb = traceback.format_exc()
            self.log.write({"type": "event", "ms": self.last_frame_ms, "level": "error", "text": tb})
            self.finish(EXIT_ERROR, f"internal error: {exc!r}")
        finally:
            self._clear_status()
            lat = self.latency.summary_us()
            self.log.write(
                {
                    "type": "end",
                    "exit_code": self.exit_code,
                    "phase": self.phase.value,
                    "frames": self.frames,
                    "targets_sent": self.targets_sent,
                    "non_finite_targets": self.non_finite_targets,
                    "bad_datagrams": self.link.bad_datagrams,
                    "rx_datagrams": self.link.rx_datagrams,
                    "rx_messages": self.link.rx_messages,
                    "foreign_messages": self.foreign_messages,
                    "spoofed_messages": self.spoofed_messages,
                    "non_finite_samples": self.non_finite_samples,
                    "latency_us": lat,
                    "diverged": self.divergence.reason or None,
                    "last_frame_ms": self.last_frame_ms,
                    "wall_s": self.clock(),
                    "cpu_s": time.process_time(),
                }
            )
            self.log.close()
        assert self.exit_code is not None
        return self.exit_code

    def finish(self, code: int, text: str) -> None:
        """Set the exit status once (a signal wins: a request it interrupted is not a refusal)."""
        if self.stop_requested:
            code, text = EXIT_OK, "stopped by signal"
        if self.exit_code is None:
            self.exit_code = code
            self.event(text, "info" if code == EXIT_OK else "error")

    def _receive(self, timeout_s: float) -> list[Any]:
        """Poll the link; heartbeat bookkeeping happens on arrival (also while a request waits)."""
        msgs = self.link.poll(timeout_s)
        for m in msgs:
            if m.get_type() != "HEARTBEAT":
                continue
            ids = (m.get_srcSystem(), m.get_srcComponent())
            addr = getattr(m, "rx_addr", None)
            if self.ap is None and m.type not in NOT_AUTOPILOTS and m.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
                self.ap, self.ap_addr = ids, addr
            if self.ap != ids:
                continue
            if addr != self.ap_addr:
                if self.phase != Phase.LINK_LOST:
                    continue  # spoofed (counted when dispatched)
                self.event(f"autopilot heartbeat from {addr} (was {self.ap_addr}): following it", "warning")
                self.ap_addr = addr
            self.watch.heartbeat(self.clock())
            if self.link.endpoint.kind == "udpin":
                self.link.peer = addr
        return msgs

    def _from_autopilot(self, m: Any) -> bool:
        return (
            self.ap is not None
            and (m.get_srcSystem(), m.get_srcComponent()) == self.ap
            and getattr(m, "rx_addr", None) == self.ap_addr
        )

    def _dispatch(self, m: Any) -> None:
        if not self._from_autopilot(m):
            if self.ap is None:
                return  # nobody to compare with yet
            if (m.get_srcSystem(), m.get_srcComponent()) == self.ap:
                self.spoofed_messages += 1
            else:
                self.foreign_messages += 1
            return
        t = m.get_type()
        if t in STATE_TYPES:
            if not all(math.isfinite(getattr(m, f)) for f in USED_FIELDS.get(t, ())):
                self.non_finite_samples += 1
                return
            if t == "LOCAL_POSITION_NED":
                prev = self.latest.get(t)
                if prev is None or m.time_boot_ms != prev.time_boot_ms:
                    self.last_pos_wall = self.clock()
            self.latest[t] = m
        elif t == "SYSTEM_TIME":
            self._on_frame(m)
        elif t == "HEARTBEAT":
            self._on_heartbeat(m)
        elif t == "STATUSTEXT":
            self._on_statustext(m)

    # ------------------------------------------------------------------ requests (synchronous)
    def _request(self, msg: Any, match: Callable[[Any], bool], timeout_s: float = REQUEST_TIMEOUT_S) -> Any | None:
        """Send ``msg`` (again after each timeout) until a message satisfying ``match`` comes; others are kept."""
        for _ in range(REQUEST_RETRIES):
            self.link.send(msg)
            deadline = self.clock() + timeout_s
            while not self.stop_requested:
                left = deadline - self.clock()
                if left <= 0.0:
                    break
                msgs = self._receive(left)
                for i, m in enumerate(msgs):
                    if self._from_autopilot(m) and match(m):
                        self._backlog.extend(msgs[i + 1 :])
                        return m
                    self._backlog.append(m)
        return None

    def command(self, cmd: int, *params: float) -> int | None:
        """COMMAND_LONG to the autopilot; its MAV_RESULT (None: no COMMAND_ACK)."""
        assert self.ap is not None
        ack = self._request(
            mio.command_long(*self.ap, cmd, *params),
            lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd and self._for_us(m),
        )
        return None if ack is None else int(ack.result)

    def _for_us(self, m: Any) -> bool:
        """A reply addressed to us (or to nobody in particular): not the ACK of someone else's command."""
        system, component = getattr(m, "target_system", 0), getattr(m, "target_component", 0)
        return system in (0, self.opts.system_id) and component in (0, self.opts.component_id)

    def read_param(self, name: str) -> float | None:
        assert self.ap is not None
        pv = self._request(
            mio.param_request_read(*self.ap, name),
            lambda m: m.get_type() == "PARAM_VALUE" and mio.param_name(m) == name,
        )
        return None if pv is None else float(pv.param_value)

    def set_param(self, name: str, value: float) -> float | None:
        assert self.ap is not None
        pv = self._request(
            mio.param_set(*self.ap, name, value),
            lambda m: m.get_type() == "PARAM_VALUE" and mio.param_name(m) == name,
        )
        return None if pv is None else float(pv.param_value)

    # ------------------------------------------------------------------ autopilot state
    def _on_heartbeat(self, m: Any) -> None:
        self.armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        self.mode = int(m.custom_mode)
        if self.phase == Phase.CONNECT:
            self.event(f"autopilot {m.get_srcSystem()}/{m.get_srcComponent()} found (type {m.type})")
            self._send_heartbeat(self.clock())
            self._setup()
            return
        if self.phase == Phase.LINK_LOST:
            self._reconnected()
            return
        if self.phase in FLYING_PHASES:
            if self.mode == GUIDED and self.armed:
                self.seen_guided = True
            elif self.mode != GUIDED and self.seen_guided:
                self.phase = Phase.PASSIVE
                self.event(f"vehicle left GUIDED (mode {self.mode}): the pilot has it, no more commands", "warning")
                return
            if not self.armed and self.seen_guided:
                self.finish(EXIT_ABORTED, "vehicle disarmed in flight")
                return
        if self.phase in (Phase.LANDING, Phase.PASSIVE) and not self.armed:
            self._restore_speed_param()
            if self.phase == Phase.LANDING:
                self.finish(EXIT_OK, "landed and disarmed")
            else:
                self.finish(EXIT_ABORTED, "vehicle disarmed after the pilot took over")

    def _on_statustext(self, m: Any) -> None:
        text = mio.text_of(m)
        self.log.write({"type": "autopilot", "ms": self.last_frame_ms, "severity": int(m.severity), "text": text})
        if text == LOCKSTEP_ON_TEXT:
            self.lockstep = True
            self.link.spin_s = LOCKSTEP_SPIN_S
        elif text == LOCKSTEP_OFF_TEXT:
            self.lockstep = False
            self.link.spin_s = 0.0
            if self.phase in FLYING_PHASES:
                self.event("autopilot left lockstep (answers too slow): flying in real time", "warning")

    def _setup(self) -> None:
        """Thrust normalisation, the take-off speed (for a handover), and the streams."""
        self.phase = Phase.SETUP
        v = self.read_param(PARAM_THRUST_MAX)
        if v is not None and math.isfinite(v) and v > 0.0:
            self.thrust_max_n = v
            self.event(f"{PARAM_THRUST_MAX} = {v:g} N")
        else:
            self.event(
                f"no {PARAM_THRUST_MAX} from the autopilot: thrust normalised by the config's "
                f"thrust_max_n = {self.thrust_max_n:g} N",
                "warning",
            )
        if self.plan.handover_s > 0.0:
            self.speed_up_orig = self.read_param(PARAM_SPEED_UP)
        self._flight_param(PARAM_GUID_TIMEOUT, self.fs.guid_timeout_s, "s: a dead companion's last target stops soon")
        self._flight_param(PARAM_FS_LAND, self.fs.autopilot_land_s, "s without targets: the autopilot lands")
        for mid in STREAMS:
            r = self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, mio.message_interval_us(self.plan.rate_hz))
            if r != mavlink.MAV_RESULT_ACCEPTED:
                name = mavlink.mavlink_map[mid].msgname
                self.event(f"stream {name} at {self.plan.rate_hz:g} Hz refused (result {r})", "warning")
        self.phase = Phase.SYNC
        self.sync_since_s = self.clock()

    # ------------------------------------------------------------------ frames
    def _answer(self, frame_ms: int) -> None:
        self.link.send(mio.lockstep_answer(frame_ms))

    def _on_frame(self, m: Any) -> None:
        ms = int(m.time_boot_ms)
        if self.watch.frame(ms):
            self._link_lost(f"autopilot rebooted (SYSTEM_TIME went back from {self.last_frame_ms} to {ms} ms)")
            return
        self.frames += 1
        self.last_frame_ms = ms
        ph = self.phase
        if ph == Phase.SYNC:
            self._sync_frame(ms)
        elif ph == Phase.TAKEOFF:
            self._takeoff_frame(ms, m)
        elif ph in (Phase.MISSION, Phase.HOLD):
            self._mission_frame(ms, m)
        else:
            self._answer(ms)
        self.prev_frame_ms = ms

    def _sync_frame(self, ms: int) -> None:
        wall = self.clock()
        have = all(t in self.latest for t in mio.TELEMETRY_TYPES)
        waited = self.sync_since_s is not None and wall - self.sync_since_s > LOCKSTEP_WAIT_S
        if have and (self.lockstep or waited):
            self._start_flight(ms)
            return
        if waited and self.sync_since_s is not None and wall - self.sync_since_s > STREAM_TIMEOUT_S:
            missing = [t for t in mio.TELEMETRY_TYPES if t not in self.latest]
            self.finish(EXIT_REFUSED, f"streams missing after {STREAM_TIMEOUT_S:g} s: {', '.join(missing)}")
            return
        self._answer(ms)

    def _start_flight(self, ms: int) -> None:
        """GUIDED, arm, take off: all on this frame (a lockstep SITL waits for our answer meanwhile)."""
        if self.armed:
            self._take_over(ms)
            return
        plan = self.plan
        want = plan.climb_speed_m_s * CM_PER_M
        handover = plan.handover_s > 0.0
        if handover and self.speed_up_orig is not None and abs(self.speed_up_orig - want) > SPEED_TOL_CM_S:
            got = self.set_param(PARAM_SPEED_UP, want)
            self.speed_up_set = got is not None
            self.event(f"{PARAM_SPEED_UP} {self.speed_up_orig:g} -> {got} cm/s (the mission's climb speed)")
        steps = (
            ("GUIDED", mavlink.MAV_CMD_DO_SET_MODE, (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)),
            ("arm", mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,)),
            ("take-off", mavlink.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, plan.takeoff_alt_m)),
        )
        for name, cmd, params in steps:
            r = self.command(cmd, *params)
            if r != mavlink.MAV_RESULT_ACCEPTED and cmd == mavlink.MAV_CMD_NAV_TAKEOFF and self._taking_off():
                # our first take-off was accepted but its ACK lost: the resent one is refused as "already flying"
                self.event(f"take-off answered {r}, but the vehicle is taking off: its first ACK was lost", "warning")
                r = mavlink.MAV_RESULT_ACCEPTED
            if r != mavlink.MAV_RESULT_ACCEPTED:
                self._answer(ms)
                self.finish(EXIT_REFUSED, f"autopilot refused {name} (result {r}); see its STATUSTEXTs in the log")
                return
        # the take-off deadline runs from the frame the take-off was accepted on: frames queued while lost
        # commands were retried are older than that
        queued = [int(m.time_boot_ms) for m in self._backlog if m.get_type() == "SYSTEM_TIME"]
        self.takeoff_cmd_ms = max([ms, *queued])
        self.phase = Phase.TAKEOFF
        self.event(f"GUIDED, armed, take-off to {plan.takeoff_alt_m:g} m at frame {ms} ms "
                   f"({'lockstep' if self.lockstep else 'real time'})")
        self._answer(ms)

    def _previous_clock(self, ms: int) -> int | None:
        """Mission time zero from an interrupted log of this mission, if this frame is later than its last."""
        prev = self.previous
        if prev is None or prev.mission_t0_ms is None or prev.source != self.plan.mission.source:
            return None
        if prev.last_frame_ms is None or ms < prev.last_frame_ms or ms < prev.mission_t0_ms:
            return None  # another autopilot boot
        return prev.mission_t0_ms

    def _taking_off(self) -> bool:
        """Whether the latest EXTENDED_SYS_STATE (handled or still queued) says the vehicle is taking off or up."""
        states = [m for m in self._backlog if m.get_type() == "EXTENDED_SYS_STATE" and self._from_autopilot(m)]
        st = states[-1] if states else self.latest.get("EXTENDED_SYS_STATE")
        return st is not None and st.landed_state in IN_AIR_STATES

    def _in_air(self) -> bool:
        st = self.latest.get("EXTENDED_SYS_STATE")
        if st is not None:
            return st.landed_state in (*IN_AIR_STATES, mavlink.MAV_LANDED_STATE_LANDING)
        lp = self.latest.get("LOCAL_POSITION_NED")
        return lp is not None and -lp.z > ADOPT_ALTITUDE_M

    def _take_over(self, ms: int) -> None:
        """Started next to an armed vehicle (a restart): hold, land, wait or stay passive (``Takeover``)."""
        t0 = self._previous_clock(ms)
        t_m = None if t0 is None else (ms - t0) / mio.MS_PER_S
        d = takeover(self.armed, self._in_air(), self.mode == GUIDED, self.mode == mavlink.COPTER_MODE_LAND, t_m,
                     self.plan.land_time_s)
        self.adopted = d
        if t_m is not None:
            self.t_m = t_m
        clock = "unknown" if t_m is None else f"t = {t_m:.2f} s (mission time zero {t0} ms, from the log)"
        if d == Takeover.REFUSE:
            self._answer(ms)
            self.finish(EXIT_REFUSED, "vehicle already armed on the ground: the companion only starts a mission "
                                      "from the ground")
            return
        self.event(f"vehicle already flying (mode {self.mode}), mission clock {clock}: {d.value}", "warning")
        if t0 is not None:
            self.t0_ms = t0
            self.pipeline.mission_t0_s = t0 / mio.MS_PER_S
            self.log.write({"type": "flight", "mission_t0_ms": t0, "takeoff_ms": t0, "takeoff_cmd_ms": None,
                            "first_frame_ms": ms, "thrust_max_n": self.thrust_max_n, "lockstep": self.lockstep,
                            "wall_s": self.clock(), "adopted": d.value})
        self.seen_guided = True
        if d == Takeover.HOLD:
            self.pipeline.law = make_law("off", self.plan.config, self.plan.reference)
            self.law_name = "off"
            self.phase = Phase.HOLD
            self.hold_pos = None  # the first fresh position
            self._mission_frame(ms, None)
        elif d == Takeover.LAND:
            self._land(ms)
        else:
            self.phase = Phase.LANDING if d == Takeover.LANDING else Phase.PASSIVE
            self._answer(ms)

    def _takeoff_frame(self, ms: int, frame_msg: Any) -> None:
        st = self.latest.get("EXTENDED_SYS_STATE")
        assert self.takeoff_cmd_ms is not None
        if st is not None and st.landed_state in IN_AIR_STATES:
            t0 = self.prev_frame_ms if self.prev_frame_ms is not None else self.takeoff_cmd_ms
            self.t0_ms = t0
            self.pipeline.mission_t0_s = t0 / mio.MS_PER_S
            self.phase = Phase.MISSION
            self.log.write(
                {
                    "type": "flight",
                    "mission_t0_ms": t0,
                    "takeoff_ms": t0,
                    "takeoff_cmd_ms": self.takeoff_cmd_ms,
                    "first_frame_ms": ms,
                    "thrust_max_n": self.thrust_max_n,
                    "lockstep": self.lockstep,
                    "wall_s": self.clock(),
                }
            )
            self.event(f"in the air: mission time zero = frame {t0} ms")
            self._mission_frame(ms, frame_msg)
            return
        if (ms - self.takeoff_cmd_ms) / mio.MS_PER_S > TAKEOFF_DETECT_S:
            self._answer(ms)
            self.finish(EXIT_REFUSED, "the take-off did not start (EXTENDED_SYS_STATE still on the ground)")
            return
        self._answer(ms)

    def _mission_frame(self, ms: int, frame_msg: Any | None) -> None:
        assert self.t0_ms is not None
        plan = self.plan
        tel = mio.telemetry_from(ms, self.latest, self.thrust_max_n)
        frame_s = tel.t_s
        t_m = (ms - self.t0_ms) / mio.MS_PER_S
        self.t_m = t_m
        stale = position_stale(frame_s, tel.pos_t_s, self.fs.stale_s)
        if not stale:
            self.last_pos, self.last_pos_t_s, self.last_yaw = tel.pos_m, tel.pos_t_s, tel.att_rad[2]
        elif self.phase == Phase.MISSION:
            self._enter_hold(f"stale telemetry: no new LOCAL_POSITION_NED for {frame_s - tel.pos_t_s:.2f} s")
        target: Target | None = None
        if not stale:
            target = self.pipeline.on_telemetry(tel)
            reason = self.divergence.update(self.pipeline.estimate)
            if not target.is_finite():
                self.non_finite_targets += 1
                reason = reason or "non-finite target"
            if reason is not None and self.law_name != "off":
                self._attenuation_off(f"estimator diverged: {reason}")
            if not target.is_finite():
                target = self.off_law.target(t_m, plan.reference.sample(max(0.0, t_m)), None)
        if self.hold_pos is None and self.phase == Phase.HOLD and self.last_pos is not None:
            self.hold_pos = self.last_pos
        sent = "answer"
        if t_m >= plan.land_time_s:
            self._land(ms)
            sent = "land"
        elif self.phase == Phase.HOLD:
            if self.hold_pos is not None:
                self.link.send(mio.hold_target(ms, self.hold_pos, self.last_yaw, *self._target_ids()))
                sent = "hold"
            else:
                self._answer(ms)
        elif t_m < plan.handover_s or target is None:
            self._answer(ms)
        else:
            if self.link.send(mio.position_target(ms, target, *self._target_ids())) and frame_msg is not None:
                self.latency.add(self.link.last_send_s - frame_msg.rx_s)
            self.targets_sent += 1
            sent = "target"
        self._log_frame(ms, t_m, tel.pos_m[2], target, sent)

    def _target_ids(self) -> tuple[int, int]:
        assert self.ap is not None
        return self.ap

    def _log_frame(self, ms: int, t_m: float, z: float, target: Target | None, sent: str) -> None:
        d = self.pipeline.diagnostics()
        est = self.pipeline.estimate
        tgt = None
        if target is not None:
            tgt = [_r(v) for v in (*target.pos_m, *target.vel_m_s, *target.acc_m_s2)]
        self.log.write(
            {
                "type": "frame",
                "ms": ms,
                "t": _r(t_m),
                "phase": self.phase.value,
                "stage": self._stage_name(t_m),
                "law": self.law_name,
                "z": _r(z),
                "zp_hat": _r(d["zp_hat_m"]),
                "vzp_hat": _r(est.vzp_m_s) if est else math.nan,
                "gust_hat": _r(d["gust_force_hat_n"]),
                "nis": _r(d["nis"]),
                "d_est": _r(d["d_est_m"]),
                "corr": _r(d["correction_m"]),
                "sent": sent,
                "tgt": tgt,
            }
        )

    def _attenuation_off(self, why: str) -> None:
        self.pipeline.law = make_law("off", self.plan.config, self.plan.reference)
        self.law_name = "off"
        self.event(f"{why}: attenuation off", "warning", mavlink.MAV_SEVERITY_WARNING)

    def _enter_hold(self, why: str) -> None:
        if self.law_name != "off":
            self.pipeline.law = make_law("off", self.plan.config, self.plan.reference)
            self.law_name = "off"
        self.phase = Phase.HOLD
        self.hold_pos = self.last_pos
        self.event(f"{why}: correction off, holding position {self.hold_pos}", "warning", mavlink.MAV_SEVERITY_WARNING)

    def _land(self, ms: int) -> None:
        r = self.command(mavlink.MAV_CMD_NAV_LAND)
        if r != mavlink.MAV_RESULT_ACCEPTED:
            r = self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                             mavlink.COPTER_MODE_LAND)
        self.phase = Phase.LANDING
        self.event(f"mission land time {self.plan.land_time_s:g} s: LAND ({r})")
        self._answer(ms)

    def _flight_param(self, name: str, value: float, why: str) -> None:
        """Set an autopilot parameter for the flight (``value`` 0: leave it), remembering what to restore."""
        if value <= 0.0:
            return
        orig = self.read_param(name)
        if orig is None:
            self.event(f"autopilot has no {name}: left as it is")
            return
        if abs(orig - value) <= PARAM_TOL:
            return
        got = self.set_param(name, value)
        if got is None or abs(got - value) > PARAM_TOL:
            self.event(f"{name} {orig:g} -> {value:g} refused (now {got})", "warning")
            return
        self.param_orig.setdefault(name, orig)
        self.event(f"{name} {orig:g} -> {value:g} {why}")

    def _restore_speed_param(self) -> None:
        """Put back every autopilot parameter set for the flight."""
        if self.speed_up_set and self.speed_up_orig is not None:
            self.set_param(PARAM_SPEED_UP, self.speed_up_orig)
            self.speed_up_set = False
        for name, v in self.param_orig.items():
            self.set_param(name, v)
        self.param_orig.clear()

    # ------------------------------------------------------------------ wall-clock duties
    def _send_heartbeat(self, wall: float) -> None:
        """One HEARTBEAT; the next is due a period after this one was (not after it went): no drift below 1 Hz."""
        if self.link.send(mio.heartbeat()):
            late = wall - self._hb_sent_s > 2.0 * HEARTBEAT_PERIOD_S
            self._hb_sent_s = wall if late else self._hb_sent_s + HEARTBEAT_PERIOD_S

    def _on_wall(self, wall: float) -> None:
        if self.link.peer is not None and wall - self._hb_sent_s >= HEARTBEAT_PERIOD_S:
            self._send_heartbeat(wall)
        if self.phase not in (Phase.CONNECT, Phase.LINK_LOST) and self.watch.lost(wall):
            self._link_lost(f"no HEARTBEAT for {self.fs.heartbeat_timeout_s:g} s")
        elif (
            self.phase == Phase.LINK_LOST
            and self.link_lost_wall is not None
            and wall - self.link_lost_wall > self.fs.link_wait_s
        ):
            self.finish(EXIT_LINK_LOST, f"link lost: the autopilot did not come back within {self.fs.link_wait_s:g} s")
            return
        elif (
            self.phase == Phase.MISSION
            and not self.lockstep
            and self.last_pos_wall is not None
            and wall - self.last_pos_wall > self.fs.stale_s
        ):
            self._enter_hold(f"stale telemetry: no new LOCAL_POSITION_NED for {wall - self.last_pos_wall:.2f} s (wall)")
            if self.hold_pos is not None and self.last_frame_ms is not None:
                self.link.send(mio.hold_target(self.last_frame_ms, self.hold_pos, self.last_yaw, *self._target_ids()))
        self._status(wall)

    def _link_lost(self, why: str) -> None:
        if self.opts.exit_on_link_loss:
            self.finish(EXIT_LINK_LOST, f"link lost: {why}")
            return
        limit = "" if math.isinf(self.fs.link_wait_s) else f" (at most {self.fs.link_wait_s:g} s)"
        self.event(f"link lost: {why}; waiting for the autopilot{limit}", "warning")
        self.resume_phase = self.phase
        self.phase = Phase.LINK_LOST
        self.link_lost_wall = self.clock()
        self.watch.reset()

    def _reconnected(self) -> None:
        was = self.resume_phase
        self.link_lost_wall = None
        if not self.armed:
            self.phase = Phase.IDLE
            self.event("autopilot back, disarmed (rebooted?): the companion does not re-arm; idle", "warning")
        elif self.mode == GUIDED and was in FLYING_PHASES:
            if self.law_name != "off":
                self.pipeline.law = make_law("off", self.plan.config, self.plan.reference)
                self.law_name = "off"
            self.phase = Phase.HOLD
            self.hold_pos = None  # hold where the vehicle is once its position comes in again
            self.event("autopilot back in GUIDED: holding position (the mission is not resumed)", "warning")
        else:
            self.phase = Phase.PASSIVE
            self.event(f"autopilot back in mode {self.mode}: passive", "warning")
