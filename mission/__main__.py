"""``python -m mission``: run experiments in-process (``simulate``) or over MAVLink (``fly``).

Examples:
    python -m mission simulate --scenario case1 --attenuation off,paper,improved --seeds 5 --json out/case1.json
    python -m mission simulate --scenario case1 --sensors realistic --plots out/plots
    python -m mission fly --scenario case1 --attenuation off,improved --lockstep --json out/fly.json
"""

from __future__ import annotations

import argparse
import math
import shlex
import signal
import sys
import time
from pathlib import Path
from types import FrameType
from typing import Any

from companion.model import load_config
from companion.pipeline import ESTIMATORS, LAWS
from flightcore.missionfile import MissionError, load_mission
from labtools.faultmodel import LinkFault, LinkFaultError, parse_spec
from mission.campaign.cli import add_parsers as add_campaign_parsers
from mission.report import format_table, summarize, write_json
from mission.simulate import RunSpec, default_workers, run_many, vehicle_of
from sitl.params import ScenarioError, load_scenario

FLY_LOG_PERIOD_S = 10.0
DEMO_ARGS = ("fly", "--scenario", "case1", "--mission", "five_stage.waypoints", "--attenuation", ",".join(LAWS),
             "--seeds", "1", "--lockstep", "--workers", "2", "--json", "runs/demo/summary.json",
             "--plots", "runs/demo/plots", "--runs-dir", "runs/demo/flights")
"""``make demo``: the five-stage mission, case 1, off/paper/improved, over MAVLink in lockstep, through fly's own
parser."""


def _laws(text: str) -> list[str]:
    laws = [w.strip() for w in text.split(",") if w.strip()]
    bad = [w for w in laws if w not in LAWS]
    if bad or not laws:
        raise argparse.ArgumentTypeError(
            f"unknown attenuation {', '.join(bad) or '(none)'}; choose from {LAWS}"
        )
    return laws


def _progress(quiet: bool):
    t0 = time.perf_counter()

    def show(done: int, total: int, rec: dict) -> None:
        if quiet:
            return
        width = 30
        fill = round(width * done / total)
        sys.stderr.write(
            f"\r[{'#' * fill}{'.' * (width - fill)}] {done}/{total} runs  last: {rec['attenuation']} seed "
            f"{rec['seed']} IAE_dyn {rec['iae_dyn_m_s']:.3f}  {time.perf_counter() - t0:.0f} s"
        )
        if done == total:
            sys.stderr.write("\n")
        sys.stderr.flush()

    return show


def _seed_list(text: str) -> list[int]:
    try:
        seeds = [int(w) for w in text.split(",") if w.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from exc
    if not seeds or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"expected distinct comma-separated integers, got {text!r}")
    return seeds


def seeds_of(a: argparse.Namespace) -> list[int]:
    """The seeds a command flies: ``--seed-list``, else ``--first-seed`` .. ``--first-seed + --seeds - 1``."""
    return a.seed_list if a.seed_list is not None else list(range(a.first_seed, a.first_seed + a.seeds))


def add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="case1", help="scenario name (case1, case2, circle) or TOML path")
    p.add_argument("--mission", default=None, help="QGC WPL 110 mission file (default: the scenario's)")
    p.add_argument(
        "--attenuation", type=_laws, default=list(LAWS), help="comma-separated: off,paper,improved"
    )
    p.add_argument("--seeds", type=int, default=1, help="number of seeds (FIRST..FIRST+N-1)")
    p.add_argument("--first-seed", type=int, default=0, help="seeds are FIRST..FIRST+N-1")
    p.add_argument("--seed-list", type=_seed_list, default=None, metavar="3,17,40",
                   help="exactly these seeds (instead of --first-seed/--seeds)")
    p.add_argument("--sensors", choices=("ideal", "realistic"), default=None, help="sensor profile")
    p.add_argument("--vehicle", metavar="NAME|FILE", default=None,
                   help="the companion's vehicle file (default: the one the scenario names)")
    p.add_argument("--tuning", metavar="NAME|FILE", default=None, help="companion tuning file over the shipped one")
    p.add_argument("--json", type=Path, default=None, help="write results here")
    p.add_argument("--plots", type=Path, default=None, help="write PNG figures into this folder")
    p.add_argument("--quiet", action="store_true", help="no progress output")


def cmd_simulate(a: argparse.Namespace) -> int:
    sc = load_scenario(a.scenario, sensors=a.sensors)
    mission = a.mission or sc.mission
    load_mission(mission)  # validate before spending time
    load_config(vehicle_of(sc, a.vehicle), sc.sensors.profile, a.tuning)
    specs = [
        RunSpec(
            scenario=a.scenario,
            law=law,
            seed=seed,
            mission=a.mission,
            sensors=a.sensors,
            vehicle=a.vehicle,
            tuning=a.tuning,
            estimator=a.estimator,
            model_mass_scale=a.model_mass_scale,
            model_stiffness_scale=a.model_stiffness_scale,
            keep_log=bool(a.plots) and seed == seeds_of(a)[0],
        )
        for law in a.attenuation
        for seed in seeds_of(a)
    ]
    runs = run_many(specs, a.workers, _progress(a.quiet))
    title = f"{sc.name}: {sc.description} | mission {mission} | sensors {sc.sensors.profile} | in-process"
    print(format_table(summarize([{k: v for k, v in r.items() if k != "log"} for r in runs]), title))
    if a.json:
        write_json(a.json, sc.name, mission, "inprocess", sc.sensors.profile, runs)
        print(f"wrote {a.json}")
    if a.plots:
        from mission.plots import plot_runs

        files = plot_runs([r for r in runs if "log" in r], a.plots, sc.name)
        print(f"wrote {len(files)} figures to {a.plots}")
    return 0


def _fly_progress(quiet: bool):
    """Progress bar over flights plus each active flight's status: one rewritten line on a terminal, else a
    line every ``FLY_LOG_PERIOD_S`` (and at each finished flight)."""
    t0 = time.perf_counter()
    width = 20
    tty = sys.stderr.isatty()
    last = {"done": -1, "t": -math.inf}

    def show(done: int, total: int, active: list[str]) -> None:
        now = time.perf_counter()
        if quiet or (not tty and done == last["done"] and now - last["t"] < FLY_LOG_PERIOD_S):
            return
        last["done"], last["t"] = done, now
        fill = round(width * done / total)
        line = f"[{'#' * fill}{'.' * (width - fill)}] {done}/{total} flights {now - t0:4.0f} s"
        if active:
            line += " | " + " | ".join(active)
        sys.stderr.write("\r\033[K" + line if tty else line + "\n")
        if done == total and tty:
            sys.stderr.write("\n")
        sys.stderr.flush()

    return show


def _link_fault(text: str) -> LinkFault:
    try:
        return parse_spec(text)
    except LinkFaultError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def link_fault_lines(runs: list[dict[str, Any]]) -> str:
    """Per flight: the relay's counters per direction and the companion's warnings."""
    lines = []
    for r in runs:
        lf = r.get("link_fault") or {}
        cells = []
        for d in ("forward", "reverse"):
            c = lf.get(d)
            cells.append(f"{d} (no counters)" if not c else
                         f"{d} {c['dropped']}/{c['received']} dropped, {c['duplicated']} dup, {c['reordered']} reord")
        lines.append(f"{r['attenuation']}-seed{r['seed']}: relay " + "; ".join(cells)
                     + f"; companion warnings {r.get('companion_warnings', 0)}")
    return "\n".join(lines)


def cmd_fly(a: argparse.Namespace) -> int:
    from mission.fly import (
        GROUND_HANDOVER_M,
        TRANSPORTS,
        FlyError,
        FlySpec,
        default_runs_dir,
        fly_many,
    )

    sc = load_scenario(a.scenario, sensors=a.sensors)
    mission = a.mission or sc.mission
    load_mission(mission)  # a bad mission fails here, before any process starts
    runs_dir = a.runs_dir or default_runs_dir()
    extra = tuple(shlex.split(a.companion_args))
    link_fault = getattr(a, "link_fault", None)
    handover: float | None = None
    if not any(x.startswith("--takeoff-handover-m") for x in extra):
        handover = GROUND_HANDOVER_M
    specs = [
        FlySpec(
            scenario=a.scenario,
            law=law,
            seed=seed,
            run_dir=runs_dir / f"{law}-seed{seed}",
            mission=a.mission,
            sensors=a.sensors,
            lockstep=a.lockstep,
            vehicle=a.vehicle,
            tuning=a.tuning,
            estimator=a.estimator,
            model_mass_scale=a.model_mass_scale,
            model_stiffness_scale=a.model_stiffness_scale,
            keep_log=bool(a.plots) and seed == seeds_of(a)[0],
            takeoff_handover_m=handover,
            companion_args=extra,
            sitl_args=tuple(shlex.split(a.sitl_args)),
            link_fault=link_fault,
        )
        for law in a.attenuation
        for seed in seeds_of(a)
    ]
    transport = TRANSPORTS[a.lockstep]
    if link_fault is not None:
        print(f"link faults between SITL and companion: {link_fault.describe()}", file=sys.stderr)
        if a.lockstep:
            print("note: in lockstep, latency and jitter only cost wall time and a loss makes the SITL fall back "
                  "to real time briefly; use --realtime for link-fault experiments", file=sys.stderr)
    try:
        runs = fly_many(specs, a.workers, _fly_progress(a.quiet))
    except FlyError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    title = f"{sc.name}: {sc.description} | mission {mission} | sensors {sc.sensors.profile} | {transport}"
    print(format_table(summarize([{k: v for k, v in r.items() if k != "log"} for r in runs]), title))
    if link_fault is not None:
        print(link_fault_lines(runs))
    print(f"flights in {runs_dir}")
    if a.json:
        extras = {} if link_fault is None else {"link_fault": link_fault.describe()}
        write_json(a.json, sc.name, mission, transport, sc.sensors.profile, runs, runs_dir=str(runs_dir),
                   takeoff_handover_m=handover, **extras)
        print(f"wrote {a.json}")
    if a.plots:
        from mission.plots import plot_runs

        files = plot_runs([r for r in runs if "log" in r], a.plots, sc.name)
        print(f"wrote {len(files)} figures to {a.plots}")
    return 0


EXIT_TERMINATED = 128 + signal.SIGTERM


class Terminated(SystemExit):
    """SIGTERM, raised in the main thread so that every ``finally`` runs (fly stops its SITL and companions)."""


def _terminate(signum: int, _frame: FrameType | None) -> None:
    raise Terminated(EXIT_TERMINATED)


def main(argv: list[str] | None = None) -> int:
    signal.signal(signal.SIGTERM, _terminate)
    ap = argparse.ArgumentParser(prog="python -m mission", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sim = sub.add_parser("simulate", help="in-process closed loop over seeds and laws")
    add_common(sim)
    sim.add_argument("--workers", type=int, default=default_workers(), help="processes (default: cores)")
    sim.add_argument("--estimator", choices=ESTIMATORS, default=None, help="override the law's estimator")
    sim.add_argument("--model-mass-scale", type=float, default=1.0, help="companion's payload mass x this")
    sim.add_argument("--model-stiffness-scale", type=float, default=1.0, help="companion's stiffness x this")
    sim.set_defaults(func=cmd_simulate)
    fly = sub.add_parser("fly", help="over MAVLink: a SITL and a companion process per flight")
    add_common(fly)
    clock = fly.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", dest="lockstep", action="store_true", default=True,
                       help="SITL in lockstep with the companion (default; reproducible)")
    clock.add_argument("--realtime", dest="lockstep", action="store_false", help="SITL paced at wall time")
    fly.add_argument("--workers", "--jobs", dest="workers", type=int, default=2,
                     help="flights at a time (each is two processes; --jobs is the old name)")
    fly.add_argument("--runs-dir", type=Path, default=None, help="run folders (default runs/fly-<timestamp>)")
    fly.add_argument("--estimator", choices=ESTIMATORS, default=None, help="override the law's estimator")
    fly.add_argument("--model-mass-scale", type=float, default=1.0, help="companion's payload mass x this")
    fly.add_argument("--model-stiffness-scale", type=float, default=1.0, help="companion's stiffness x this")
    fly.add_argument("--companion-args", default="", help="extra companion options, e.g. '--takeoff-handover-m 0'")
    fly.add_argument("--sitl-args", default="", help="extra SITL options, e.g. '--lockstep-timeout-s 5'")
    fly.add_argument("--link-fault", type=_link_fault, default=None, metavar="SPEC",
                     help="relay SITL <-> companion through python -m labtools.linkfault, e.g. "
                     "'loss=0.1,jitter_ms=20,seed=3' (fields of labtools.faultmodel.FaultParams; forward.X / reverse.X "
                     "for one direction); best with --realtime")
    fly.set_defaults(func=cmd_fly)
    demo = sub.add_parser("demo", help="the five-stage flight, case 1, all three laws, over MAVLink (lockstep)")
    demo.set_defaults(func=lambda d: main([*DEMO_ARGS, *(["--quiet"] if d.quiet else [])]))
    demo.add_argument("--quiet", action="store_true")
    add_campaign_parsers(sub)
    a = ap.parse_args(argv)
    try:
        return a.func(a)
    except (ScenarioError, MissionError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
