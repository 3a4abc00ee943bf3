"""In-process experiments: the closed loop (plant, autopilot, sensors, estimator, law) over seeds and laws.

``run_one`` is one flight; ``run_many`` spreads flights over the machine's cores. Results are plain dicts in the
JSON shape other tools read (``docs/reproduction.md``); scoring is ``mission.metrics``, from truth only.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from companion.model import load_config
from companion.pipeline import CompanionPipeline
from flightcore.config import ScenarioError
from flightcore.missionfile import load_mission
from mission.metrics import crashed_from_log, metrics_from_log
from sitl.params import Scenario, load_scenario
from sitl.sim import run


@dataclass(frozen=True)
class RunSpec:
    """One in-process flight. ``vehicle`` defaults to the vehicle file the scenario names."""

    scenario: str
    law: str
    seed: int
    mission: str | None = None
    sensors: str | None = None
    vehicle: str | None = None
    tuning: str | None = None
    estimator: str | None = None
    model_mass_scale: float = 1.0
    model_stiffness_scale: float = 1.0
    initial_zp_offset_m: float = 0.0
    keep_log: bool = False
    overrides: dict[str, Any] = field(default_factory=dict)
    """Companion configuration overrides (tables as in the TOML files)."""
    scenario_overrides: dict[str, Any] = field(default_factory=dict)
    """Scenario overrides (tables as in the scenario files: the true plant, gust, duration)."""


def vehicle_of(sc: Scenario, given: str | None) -> str:
    """The companion's vehicle file: the one given, else the one the scenario names (neither: an error)."""
    if given:
        return given
    if not sc.vehicle:
        raise ScenarioError(f"scenario {sc.name!r} names no vehicle file (`vehicle = ...`) and none was given "
                            "(--vehicle)")
    return sc.vehicle


def run_one(spec: RunSpec, link: Callable[[CompanionPipeline], Any] | None = None) -> dict[str, Any]:
    """Fly one spec in-process and score it; returns the JSON run record (plus ``log`` if asked).

    ``link`` wraps the companion (e.g. a lossy in-process link, ``mission.campaign.flight.InProcessLink``)."""
    wall0 = time.perf_counter()
    sc = load_scenario(spec.scenario, sensors=spec.sensors, overrides=spec.scenario_overrides or None)
    mission = load_mission(spec.mission or sc.mission)
    ref = mission.to_trajectory()
    cfg = load_config(vehicle_of(sc, spec.vehicle), sc.sensors.profile, spec.tuning, spec.overrides or None)
    if spec.model_mass_scale != 1.0 or spec.model_stiffness_scale != 1.0:
        cfg = replace(cfg, model=cfg.model.scaled(spec.model_mass_scale, spec.model_stiffness_scale))
    comp = CompanionPipeline(cfg, ref, spec.law, spec.estimator, initial_zp_offset_m=spec.initial_zp_offset_m)
    log = run(sc, ref, seed=spec.seed, companion=comp if link is None else link(comp))
    m = metrics_from_log(log)
    rec: dict[str, Any] = {
        "attenuation": spec.law,
        "seed": spec.seed,
        **m.as_dict(),
        "sim_s": log.meta["sim_s"],
        "wall_s": time.perf_counter() - wall0,
        "estimator": comp.estimator_kind,
        "vehicle": cfg.name,
        "slack_events": int(log.meta["slack_events"]),
        "crashed": crashed_from_log(log),
    }
    rec.update(estimate_error_split(log))
    if spec.model_mass_scale != 1.0 or spec.model_stiffness_scale != 1.0:
        rec["model_mass_scale"], rec["model_stiffness_scale"] = (
            spec.model_mass_scale,
            spec.model_stiffness_scale,
        )
    if spec.keep_log:
        rec["log"] = {
            **log.arrays,
            "sag_m": np.array(sc.sag_m),
            "rest_length_m": np.array(sc.plant.payload.rest_length_m),
        }
    return rec


GUST_TAIL_S = 2.0
"""The gust's effect on the estimate outlasts its window by about the payload's settling; counted as 'gust'."""


def estimate_error_split(log) -> dict[str, float]:
    """RMS of the payload estimate's error outside and inside the gust window (+ GUST_TAIL_S), from truth."""
    g = log.scenario.gust
    t, zp_hat, zp = log.arrays.get("frame_t"), log.arrays.get("diag_zp_hat_m"), log.arrays.get("frame_zp")
    if t is None or zp_hat is None or zp is None:
        return {}
    e = zp_hat - zp
    ok = np.isfinite(e)
    inside = (t >= g.t_on_s) & (t <= g.t_off_s + GUST_TAIL_S) if g.enabled else np.zeros_like(ok)
    rms = lambda m: float(np.sqrt(np.mean(e[m] ** 2))) if m.any() else float("nan")  # noqa: E731
    return {"observer_rms_calm_m": rms(ok & ~inside), "observer_rms_gust_m": rms(ok & inside)}


def default_workers() -> int:
    return max(1, os.cpu_count() or 1)


def run_many(
    specs: Iterable[RunSpec],
    workers: int | None = None,
    progress: Callable[[int, int, dict], None] | None = None,
) -> list[dict[str, Any]]:
    """Run specs over ``workers`` processes (default: one per core); results in the order of ``specs``."""
    specs = list(specs)
    n = workers or default_workers()
    out: list[dict[str, Any] | None] = [None] * len(specs)
    if n <= 1 or len(specs) <= 1:
        for i, s in enumerate(specs):
            out[i] = run_one(s)
            if progress:
                progress(i + 1, len(specs), out[i])  # type: ignore[arg-type]
        return out  # type: ignore[return-value]
    with ProcessPoolExecutor(max_workers=n) as ex:
        futs = {ex.submit(run_one, s): i for i, s in enumerate(specs)}
        for done, f in enumerate(as_completed(futs), start=1):
            out[futs[f]] = f.result()
            if progress:
                progress(done, len(specs), out[futs[f]])  # type: ignore[arg-type]
    return out  # type: ignore[return-value]
