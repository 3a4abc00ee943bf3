"""One campaign flight: its record (every factor), how it is flown in-process, and the row it gives.

The row holds every factor, every metric of ``mission.metrics``, wall and CPU time, the code version and the
command that reproduces this one flight (``python -m mission campaign-flight 'JSON'``). A flight that raises
gives a row with its error instead of metrics: a campaign never dies of one flight.

How factors act: ``payload_*`` set the true plant; ``model_*_scale`` set the companion's declared payload as the
true one times the scale (the declared-model error); ``gust_intensity_ratio`` multiplies the scenario's gust
scale, ``gust_t_on_s``/``gust_duration_s`` move its window, ``gust_axes`` picks components (``"uw"``);
``link_*`` put an in-process lossy, late link between vehicle and companion (``InProcessLink``), both ways.
"""

from __future__ import annotations

import hashlib
import json
import shlex
import sys
import time
import traceback
from dataclasses import asdict, dataclass
from functools import cache
from pathlib import Path
from typing import Any

from flightcore.records import Target, Telemetry
from labtools.faultmodel import FaultParams, LinkFault
from mission.simulate import RunSpec, run_one
from sitl.params import load_scenario

ROOT = Path(__file__).resolve().parents[2]
CODE_PACKAGES = ("flightcore", "sitl", "companion")
CODE_FILES = ("mission/simulate.py", "mission/metrics.py", "mission/campaign/flight.py", "labtools/faultmodel.py")
"""What a flight runs: these packages whole and these files (a change to the report or the runner is not a new
version of any flight)."""
CODE_SUFFIXES = (".py", ".toml", ".waypoints")
KEY_HEX_DIGITS = 16
LINK_FACTORS = {"link_loss": "loss", "link_burst_len": "burst_len", "link_latency_ms": "latency_ms",
                "link_jitter_ms": "jitter_ms"}
FLIGHT_STATUS_OK = "ok"
FLIGHT_STATUS_ERROR = "error"


@cache
def code_version() -> str:
    """A hash of the flight code's sources (``CODE_PACKAGES``' .py, .toml and mission files, and ``CODE_FILES``),
    so a changed working tree is a new version even without a commit; the same sources give the same version on
    every machine."""
    h = hashlib.sha256()
    paths = [p for pkg in CODE_PACKAGES for p in (ROOT / pkg).rglob("*")
             if p.suffix in CODE_SUFFIXES and "__pycache__" not in p.parts]
    for path in sorted([*paths, *(ROOT / f for f in CODE_FILES)]):
        h.update(str(path.relative_to(ROOT)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:KEY_HEX_DIGITS]


@dataclass(frozen=True)
class Flight:
    """Everything that decides one flight. ``condition`` numbers the sampled factor set within its campaign."""

    campaign: str
    condition: int
    scenario: str
    law: str
    seed: int
    factors: tuple[tuple[str, Any], ...] = ()
    duration_s: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "factors", tuple(sorted(self.factors)))  # one spelling per flight

    def factor(self, name: str, default: Any = None) -> Any:
        return dict(self.factors).get(name, default)

    def to_json(self) -> str:
        d = asdict(self)
        d["factors"] = dict(self.factors)
        return json.dumps(d, sort_keys=True, separators=(",", ":"))

    @classmethod
    def from_json(cls, text: str) -> Flight:
        d = json.loads(text)
        d["factors"] = tuple(sorted(d.get("factors", {}).items()))
        return cls(**d)

    def condition_key(self) -> str:
        """Hash of what the flight's laws share (all but the law): pairs a law with its own ``off``."""
        d = json.loads(self.to_json())
        d.pop("law")
        d.pop("campaign")
        d.pop("condition")
        return _hash(json.dumps(d, sort_keys=True))

    def key(self, version: str) -> str:
        """The flight's identity in a results folder: its spec and the code version."""
        d = json.loads(self.to_json())
        d.pop("campaign")
        d.pop("condition")
        return _hash(json.dumps(d, sort_keys=True) + version)

    def reproducer(self) -> str:
        return f"{Path(sys.executable).name} -m mission campaign-flight {shlex.quote(self.to_json())}"


def _hash(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:KEY_HEX_DIGITS]


class InProcessLink:
    """A companion behind a lossy, late link (``labtools.faultmodel.FaultModel`` per direction, simulated time).

    Telemetry frames reach the companion when the forward model releases them; its targets reach the autopilot
    when the reverse model does. Between deliveries the autopilot keeps (and propagates) its last target, which
    a non-finite target tells ``sitl.sim.run`` to do.
    """

    HOLD = Target((float("nan"),) * 3)

    def __init__(self, companion: Any, faults: LinkFault) -> None:
        self.companion = companion
        self.fwd = faults.model("forward")
        self.rev = faults.model("reverse")
        self._to_companion: list[tuple[float, Telemetry]] = []
        self._to_vehicle: list[tuple[float, Target]] = []

    def on_telemetry(self, tel: Telemetry) -> Target:
        now = tel.t_s
        self._to_companion.extend(self.fwd(now, tel))
        due = [x for x in self._to_companion if x[0] <= now]
        self._to_companion = [x for x in self._to_companion if x[0] > now]
        for release_s, frame in sorted(due, key=lambda x: x[0]):
            target = self.companion.on_frame(frame, arrival_s=release_s)  # the supervisor sees the delay
            self._to_vehicle.extend(self.rev(release_s, target))
        ready = sorted((x for x in self._to_vehicle if x[0] <= now), key=lambda x: x[0])
        self._to_vehicle = [x for x in self._to_vehicle if x[0] > now]
        return ready[-1][1] if ready else self.HOLD

    def diagnostics(self) -> dict[str, float]:
        return dict(self.companion.diagnostics())


def link_faults(flight: Flight) -> LinkFault | None:
    """The flight's link model (the same both ways, seeded by the flight seed), or None for a perfect link."""
    kw = {p: float(flight.factor(f)) for f, p in LINK_FACTORS.items() if flight.factor(f) is not None}
    if not kw:
        return None
    params = FaultParams(**kw)
    return LinkFault(forward=params, reverse=params, seed=flight.seed) if params.active else None


def run_spec(flight: Flight) -> RunSpec:
    """The in-process ``RunSpec`` of a flight (true plant, gust, sensors and the declared model)."""
    f = flight.factor
    base = load_scenario(flight.scenario, sensors=f("sensors"))
    payload: dict[str, Any] = {}
    for name, key in (("payload_mass_kg", "mass_kg"), ("payload_stiffness_n_m", "stiffness_n_m"),
                      ("payload_damping_n_s_m", "damping_n_s_m")):
        if f(name) is not None:
            payload[key] = float(f(name))
    gust: dict[str, Any] = {}
    if f("gust_intensity_ratio") is not None:
        gust["scale"] = base.gust.scale * float(f("gust_intensity_ratio"))
    t_on = float(f("gust_t_on_s", base.gust.t_on_s))
    if f("gust_t_on_s") is not None or f("gust_duration_s") is not None:
        gust["t_on_s"] = t_on
        gust["t_off_s"] = t_on + float(f("gust_duration_s", base.gust.t_off_s - base.gust.t_on_s))
    if f("gust_axes") is not None:
        gust["axes"] = sorted(set(f("gust_axes")))
    if f("gust_seed_offset") is not None:
        gust["seed_offset"] = int(f("gust_seed_offset"))
    overrides: dict[str, Any] = {}
    if payload:
        overrides["plant"] = {"payload": payload}
    if gust:
        overrides["gust"] = gust
    if flight.duration_s is not None:
        overrides["duration_s"] = flight.duration_s
    true_payload = load_scenario(flight.scenario, sensors=f("sensors"), overrides=overrides or None).plant.payload
    declared = {
        "payload_mass_kg": true_payload.mass_kg * float(f("model_mass_scale", 1.0)),
        "stiffness_n_m": true_payload.stiffness_n_m * float(f("model_stiffness_scale", 1.0)),
    }
    return RunSpec(
        scenario=flight.scenario, law=flight.law, seed=flight.seed, mission=f("mission"), sensors=f("sensors"),
        vehicle=f("vehicle"), tuning=f("tuning"), overrides={"model": declared}, scenario_overrides=overrides,
    )


def run_flight(flight_json: str) -> dict[str, Any]:
    """Fly one flight (its ``Flight.to_json``) and return its row; an exception becomes the row's ``error``."""
    flight = Flight.from_json(flight_json)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    row: dict[str, Any] = {"flight_json": flight_json, "reproducer": flight.reproducer(),
                           "code_version": code_version(), "status": FLIGHT_STATUS_OK, "error": ""}
    try:
        faults = link_faults(flight)
        rec = run_one(run_spec(flight), link=(lambda c: InProcessLink(c, faults)) if faults else None)
        row.update({k: v for k, v in rec.items() if isinstance(v, int | float | str | bool)})
    except Exception as exc:  # noqa: BLE001 - one failed flight is a row, not a dead campaign
        row["status"] = FLIGHT_STATUS_ERROR
        row["error"] = "".join(traceback.format_exception_only(type(exc), exc)).strip()
    row["wall_s"] = time.perf_counter() - wall0
    row["cpu_s"] = time.process_time() - cpu0
    return row
