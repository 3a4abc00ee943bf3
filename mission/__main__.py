"""``python -m mission``: run experiments in-process (``simulate``) or over MAVLink (``fly``).

Examples:
    python -m mission simulate --scenario case1 --attenuation off,paper,improved --seeds 5 --json out/case1.json
    python -m mission simulate --scenario case1 --sensors realistic --plots out/plots
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from companion.pipeline import ESTIMATORS, LAWS
from mission.report import format_table, summarize, write_json
from mission.simulate import RunSpec, default_workers, run_many
from mission.waypoints import MissionError, load_mission
from sitl.params import ScenarioError, load_scenario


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


def add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="case1", help="scenario name (case1, case2, circle) or TOML path")
    p.add_argument("--mission", default=None, help="QGC WPL 110 mission file (default: the scenario's)")
    p.add_argument(
        "--attenuation", type=_laws, default=list(LAWS), help="comma-separated: off,paper,improved"
    )
    p.add_argument("--seeds", type=int, default=1, help="number of seeds (0..N-1)")
    p.add_argument("--sensors", choices=("ideal", "realistic"), default=None, help="sensor profile")
    p.add_argument("--json", type=Path, default=None, help="write results here")
    p.add_argument("--plots", type=Path, default=None, help="write PNG figures into this folder")
    p.add_argument("--quiet", action="store_true", help="no progress output")


def cmd_simulate(a: argparse.Namespace) -> int:
    sc = load_scenario(a.scenario, sensors=a.sensors)
    mission = a.mission or sc.mission
    load_mission(mission)  # validate before spending time
    specs = [
        RunSpec(
            scenario=a.scenario,
            law=law,
            seed=seed,
            mission=a.mission,
            sensors=a.sensors,
            companion_config=a.companion_config,
            estimator=a.estimator,
            model_mass_scale=a.model_mass_scale,
            model_stiffness_scale=a.model_stiffness_scale,
            keep_log=bool(a.plots) and seed == 0,
        )
        for law in a.attenuation
        for seed in range(a.seeds)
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mission", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sim = sub.add_parser("simulate", help="in-process closed loop over seeds and laws")
    add_common(sim)
    sim.add_argument("--workers", type=int, default=default_workers(), help="processes (default: cores)")
    sim.add_argument(
        "--companion-config", default=None, help="companion model config (default: per scenario)"
    )
    sim.add_argument("--estimator", choices=ESTIMATORS, default=None, help="override the law's estimator")
    sim.add_argument("--model-mass-scale", type=float, default=1.0, help="companion's payload mass x this")
    sim.add_argument("--model-stiffness-scale", type=float, default=1.0, help="companion's stiffness x this")
    sim.set_defaults(func=cmd_simulate)
    demo = sub.add_parser("demo", help="the main job: the five-stage flight, case 1, all three laws")
    demo.set_defaults(func=cmd_demo)
    demo.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    try:
        return a.func(a)
    except (ScenarioError, MissionError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def cmd_demo(a: argparse.Namespace) -> int:
    ns = argparse.Namespace(
        scenario="case1",
        mission=None,
        attenuation=list(LAWS),
        seeds=1,
        sensors=None,
        json=Path("runs/demo/summary.json"),
        plots=Path("runs/demo/plots"),
        quiet=a.quiet,
        workers=default_workers(),
        companion_config=None,
        estimator=None,
        model_mass_scale=1.0,
        model_stiffness_scale=1.0,
    )
    return cmd_simulate(ns)


if __name__ == "__main__":
    sys.exit(main())
