"""``python -m mission campaign | campaign-report | campaign-flight``: the campaign commands' parsers and actions."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mission.campaign import store
from mission.campaign.flight import Flight, run_flight
from mission.campaign.report import failures, paired, report_text
from mission.campaign.runner import run_campaign
from mission.campaign.spec import CampaignSpecError, load_spec

REPORT_FILE = "report.txt"
PLOTS_DIR = "plots"
FAILURES_FILE = "failures.csv"


def add_parsers(sub: argparse._SubParsersAction) -> None:
    c = sub.add_parser("campaign", help="many in-process flights over sampled factors, on dask.distributed")
    c.add_argument("spec", type=Path, help="campaign file (TOML), e.g. mission/campaigns/smoke.toml")
    c.add_argument("--out", type=Path, required=True, help="results folder (a rerun resumes in it)")
    c.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="an existing dask scheduler, e.g. tcp://HOST:8786 (default: a local cluster)")
    c.add_argument("--workers", type=int, default=None, help="local cluster processes (default: cores)")
    c.add_argument("--no-report", action="store_true", help="do not write the report at the end")
    c.add_argument("--quiet", action="store_true", help="no progress line")
    c.set_defaults(func=cmd_campaign)
    r = sub.add_parser("campaign-report", help="tables, failures and plots of a campaign's results folder")
    r.add_argument("out", type=Path, help="results folder of `campaign --out`")
    r.add_argument("--no-plots", action="store_true")
    r.set_defaults(func=cmd_report)
    f = sub.add_parser("campaign-flight", help="fly one campaign flight from its JSON (its row's reproducer)")
    f.add_argument("flight", help="the flight's JSON (column flight_json of its row)")
    f.set_defaults(func=cmd_flight)


def write_report(out: Path, plots: bool = True) -> str:
    text = report_text(out)
    (out / REPORT_FILE).write_text(text + "\n")
    rows = store.read_rows(out)
    if not rows.empty:
        laws = paired(rows)
        failures(rows, laws).to_csv(out / FAILURES_FILE, index=False)
        if plots:
            from mission.campaign.plots import plot_campaign

            plot_campaign(rows, laws, out / PLOTS_DIR)
    return text


def cmd_campaign(a: argparse.Namespace) -> int:
    try:
        spec = load_spec(a.spec)
    except CampaignSpecError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    res = run_campaign(spec, a.out, a.scheduler, a.workers, a.quiet)
    print(f"{spec.name}: {res.total} flights, {res.skipped} already done, {res.ran} flown, {res.errors} errors")
    if not a.no_report:
        print(write_report(a.out))
        print(f"wrote {a.out / REPORT_FILE}, {a.out / FAILURES_FILE} and {a.out / PLOTS_DIR}/")
    return 0


def cmd_report(a: argparse.Namespace) -> int:
    if not store.flights_dir(a.out).is_dir():
        print(f"error: {a.out}: no campaign results (no {store.FLIGHTS_DIR}/ folder)", file=sys.stderr)
        return 2
    print(write_report(a.out, plots=not a.no_plots))
    return 0


def cmd_flight(a: argparse.Namespace) -> int:
    try:
        Flight.from_json(a.flight)
    except (ValueError, TypeError) as exc:
        print(f"error: not a flight's JSON: {exc}", file=sys.stderr)
        return 2
    row = run_flight(a.flight)
    print(json.dumps(row, indent=1, sort_keys=True, default=str))
    return 0 if row["status"] == "ok" else 1
