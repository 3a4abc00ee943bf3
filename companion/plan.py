"""Planning: what the command line resolves to before anything is connected.

``build_plan`` loads and checks the mission, its reference trajectory and the companion config, so that a bad
file is a usage error (exit 2) and nothing is flown; ``start_record`` is the plan as the log's first record.
Nothing here touches the link.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

from companion.failsafe import FailsafeParams
from companion.flightlog import PreviousRun, StartRecord
from companion.model import CompanionConfig, load_config
from companion.pipeline import make_law
from flightcore.missionfile import load_mission
from flightcore.missionitems import Mission
from flightcore.rotlog import LogCap
from flightcore.trajectory import MinJerkLine, Trajectory
from flightcore.wire.protocol import COMPANION_COMPONENT_ID, COMPANION_SYSTEM_ID

DEFAULT_ENDPOINT = "udpin:0.0.0.0:14540"
DEFAULT_RATE_HZ = {"ideal": 100.0, "realistic": 50.0}
"""Telemetry rate of each sensor profile: the streams must come once per autopilot telemetry frame."""
FALLBACK_RATE_HZ = 50.0
DEFAULT_HANDOVER_M = 0.0
HANDOVER_SEARCH_STEPS = 60


@dataclass(frozen=True)
class DaemonOptions:
    """Everything the command line sets (``python -m companion --help``)."""

    endpoint: str = DEFAULT_ENDPOINT
    mission: str = "five_stage.waypoints"
    attenuation: str = "improved"
    estimator: str | None = None
    vehicle: str | None = None
    """The vehicle file (``companion/vehicles`` name or TOML path); required."""
    tuning: str | None = None
    """A tuning file over the shipped one (``companion/configs`` name or TOML path)."""
    sensors: str | None = None
    """The sensor profile assumed of the streams (default: the vehicle's)."""
    rate_hz: float | None = None
    model_mass_scale: float = 1.0
    model_stiffness_scale: float = 1.0
    log_path: str | None = None
    log_cap: LogCap = field(default_factory=LogCap)
    """The log's size cap: ``max_mb`` per file, ``keep`` files in all (``flightcore.rotlog``)."""
    quiet: bool = False
    exit_on_link_loss: bool = False
    takeoff_handover_m: float = DEFAULT_HANDOVER_M
    system_id: int = COMPANION_SYSTEM_ID
    component_id: int = COMPANION_COMPONENT_ID
    failsafe: FailsafeParams = field(default_factory=FailsafeParams)
    resume: bool = False
    """Fly the mission even though the continued log's flight was interrupted and the vehicle has landed since."""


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


def handover_time(ref: Trajectory, rise_m: float) -> float:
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
    cfg = load_config(opts.vehicle, sensors=opts.sensors, tuning=opts.tuning)
    if opts.model_mass_scale != 1.0 or opts.model_stiffness_scale != 1.0:
        cfg = replace(cfg, model=cfg.model.scaled(opts.model_mass_scale, opts.model_stiffness_scale))
    make_law(opts.attenuation, cfg, ref)  # an unknown law fails now
    seg = ref.segments[0]
    if not isinstance(seg, MinJerkLine) or seg.end_pos_m[2] <= seg.start_pos_m[2]:
        raise ValueError(f"{mission.source}: the trajectory does not start with a take-off climb")
    land = mission.land_time_s()
    rate = opts.rate_hz or DEFAULT_RATE_HZ.get(cfg.sensors, FALLBACK_RATE_HZ)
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
        handover_s=handover_time(ref, opts.takeoff_handover_m),
    )


def start_record(opts: DaemonOptions, plan: FlightPlan, estimator: str, previous: PreviousRun | None) -> StartRecord:
    """The log's ``start`` record: what this run flies (``estimator``: the pipeline's) and the run it continues."""
    return StartRecord(
        mission=plan.mission.name, source=plan.mission.source, attenuation=opts.attenuation, estimator=estimator,
        vehicle=plan.config.name, tuning=opts.tuning, sensors=plan.config.sensors, endpoint=opts.endpoint,
        rate_hz=plan.rate_hz,
        land_time_s=plan.land_time_s, handover_s=plan.handover_s, takeoff_alt_m=plan.takeoff_alt_m,
        climb_speed_m_s=plan.climb_speed_m_s, model=asdict(plan.config.model), failsafe=asdict(opts.failsafe),
        stages=plan.reference.stage_names, continues=asdict(previous) if previous else None,
    )  # fmt: skip
