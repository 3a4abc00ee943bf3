"""Run a campaign's flights on dask.distributed: a ``LocalCluster`` by default, or an existing scheduler.

One flight per task (``mission.campaign.flight.run_flight``); each finished flight's row is written at once
(``store.write_row``), so a kill loses only the flights in the air. The progress line (tqdm) shows flights done,
failures so far and the ETA.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import dask.config
import yaml
from dask.distributed import Client, LocalCluster, as_completed
from tqdm import tqdm

from mission.campaign import store
from mission.campaign.flight import FLIGHT_STATUS_OK, Flight, code_version, run_flight
from mission.campaign.spec import CampaignSpec

DASK_CONFIG = Path(__file__).with_name("dask.yaml")
"""Worker settings for long CPU-bound tasks (why each: the file's comments)."""
SPEC_COPY = "campaign.json"
PROGRESS_PERIOD_S = 1.0


def flights(spec: CampaignSpec) -> list[Flight]:
    """Every flight of the campaign: each condition with each seed and each law."""
    out = []
    for i, cond in enumerate(spec.conditions()):
        factors = tuple(sorted(cond.items()))
        for seed in spec.flight_seeds:
            for law in spec.laws:
                out.append(Flight(spec.name, i, spec.scenario, law, seed, factors, spec.duration_s))
    return out


@dataclass
class Outcome:
    total: int
    skipped: int
    ran: int
    errors: int


def apply_worker_config() -> None:
    """Load ``dask.yaml`` into dask's configuration (a LocalCluster's workers inherit it)."""
    dask.config.update(dask.config.config, yaml.safe_load(DASK_CONFIG.read_text()), priority="new")


def local_cluster(workers: int | None) -> LocalCluster:
    """One single-threaded worker process per core (or ``workers``), with the campaign's worker settings."""
    n = workers or max(1, os.cpu_count() or 1)
    apply_worker_config()
    return LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)


def _client(scheduler: str | None, workers: int | None) -> tuple[Client, LocalCluster | None]:
    if scheduler:
        return Client(scheduler), None
    cluster = local_cluster(workers)
    return Client(cluster), cluster


def run_campaign(spec: CampaignSpec, out: Path, scheduler: str | None = None, workers: int | None = None,
                 quiet: bool = False, client: Client | None = None) -> Outcome:
    """Fly every flight not already in ``out``; rows land in ``out/flights`` as they finish.

    ``client``: an already connected dask client to use (and leave open) instead of making one."""
    out.mkdir(parents=True, exist_ok=True)
    version = code_version()
    todo_all = flights(spec)
    done = store.done_keys(out)
    todo = [f for f in todo_all if f.key(version) not in done]
    (out / SPEC_COPY).write_text(json.dumps({"name": spec.name, "source": spec.source, "code_version": version,
                                             "flights": len(todo_all)}, indent=1))
    outcome = Outcome(len(todo_all), len(todo_all) - len(todo), 0, 0)
    if not todo:
        return outcome
    own = client is None
    client, cluster = _client(scheduler, workers) if client is None else (client, None)
    try:
        futs = {client.submit(run_flight, f.to_json(), key=f"flight-{f.key(version)}", pure=False): f
                for f in todo}
        bar = tqdm(total=len(todo), disable=quiet, unit="flight", file=sys.stderr, dynamic_ncols=True,
                   mininterval=PROGRESS_PERIOD_S)
        for fut in as_completed(futs):
            f = futs[fut]
            row = _row(fut, f)
            if row.get("code_version") != version:
                row["error"] = (row.get("error") or "") + f" (worker code version {row.get('code_version')})"
            store.write_row(out, f.key(version), _with_factors(row, f, version))
            outcome.ran += 1
            outcome.errors += row["status"] != FLIGHT_STATUS_OK
            bar.set_postfix(errors=outcome.errors)
            bar.update(1)
            fut.release()
        bar.close()
    finally:
        if own:
            client.close()
        if cluster is not None:
            cluster.close()
    return outcome


def _row(fut: Any, f: Flight) -> dict[str, Any]:
    """The task's row, or an error row when the task itself failed (a worker died)."""
    try:
        return fut.result()
    except Exception as exc:  # noqa: BLE001 - a lost worker is one failed flight
        return {"flight_json": f.to_json(), "reproducer": f.reproducer(), "status": "error",
                "error": f"task failed: {exc!r}", "code_version": code_version()}


def _with_factors(row: dict[str, Any], f: Flight, version: str) -> dict[str, Any]:
    out = {"campaign": f.campaign, "condition": f.condition, "condition_key": f.condition_key(),
           "scenario": f.scenario, "law": f.law, "seed": f.seed, "duration_s": f.duration_s,
           "spec_code_version": version}
    out.update({f"factor_{k}": v for k, v in f.factors})
    out.update({k: v for k, v in row.items() if k not in ("attenuation",)})
    return out
