"""Campaigns: the spec, the flights it samples, a real two-worker dask cluster, kill and resume."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pandas as pd
import pytest
from conftest import ROOT

from mission.campaign import store
from mission.campaign.flight import Flight, InProcessLink, run_flight, run_spec
from mission.campaign.report import paired, summary
from mission.campaign.runner import flights
from mission.campaign.spec import CampaignSpecError, load_spec, parse_spec

SMOKE = ROOT / "mission" / "campaigns" / "smoke.toml"
ROBUSTNESS = ROOT / "mission" / "campaigns" / "robustness.toml"
DEADMAN_S = 900.0
"""Only a dead-man: no assertion is about time."""
POLL_S = 0.2
KILL_AFTER_ROWS = 3
COMPARED = ["iae_dyn_m_s", "payload_acc_rms_m_s2", "peak_dyn_m", "uav_track_rms_m", "status", "law", "seed"]


def _env() -> dict[str, str]:
    """The environment of the campaign and of the dask processes (DASK_CONFIG: the campaign's worker settings,
    as docs/campaigns.md tells a cluster's workers)."""
    return {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1", "MAVLINK20": "1",
            "DASK_CONFIG": str(ROOT / "mission" / "campaign")}


def _spec(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("[campaign]\nlaws = ['improved']\n", "laws"),
        ("[campaign]\nsampling = 'sobol'\n", "sampling"),
        ("[campaign]\n[factors]\npayload_mass = { range = [0.1, 0.2] }\n", "payload_mass"),
        ("[campaign]\n[factors]\npayload_mass_kg = { range = [0.5, 0.2] }\n", "payload_mass_kg.range"),
        ("[campaign]\nsampling = 'grid'\n[factors]\nmodel_mass_scale = { range = [0.7, 1.3] }\n",
         "model_mass_scale"),
        ("[campaign]\n[factors]\nsensors = { values = ['perfect'] }\n", "sensors.values"),
        ("[campaign]\n[factors]\nlink_loss = { values = [1.5] }\n", "link_loss.values"),
        ("[campaign]\nflight_seeds = [1, 1]\n", "flight_seeds"),
        ("[campaign\n", "bad.toml"),
    ],
)
def test_invalid_spec_names_file_and_key(tmp_path: Path, text: str, key: str) -> None:
    with pytest.raises(CampaignSpecError, match="bad.toml") as err:
        load_spec(_spec(tmp_path, text))
    assert key in str(err.value)


def test_sampling_grid_random_lhs() -> None:
    base = {"campaign": {"laws": ["off", "improved"], "flight_seeds": [1, 2]}}
    grid = parse_spec({**base, "campaign": {**base["campaign"], "sampling": "grid"},
                       "factors": {"model_mass_scale": {"range": [0.7, 1.3], "levels": 3},
                                   "sensors": {"values": ["ideal", "realistic"]}}}, "g")
    assert len(grid.conditions()) == 6 and len(flights(grid)) == 6 * 2 * 2
    assert sorted({c["model_mass_scale"] for c in grid.conditions()}) == pytest.approx([0.7, 1.0, 1.3])
    lhs = {**base, "campaign": {**base["campaign"], "sampling": "lhs", "samples": 10, "rng_seed": 3},
           "factors": {"gust_intensity_ratio": {"range": [0.0, 1.0]}}}
    draws = sorted(c["gust_intensity_ratio"] for c in parse_spec(lhs, "l").conditions())
    assert [int(d * 10) for d in draws] == list(range(10))  # one draw per stratum
    assert parse_spec(lhs, "l").conditions() == parse_spec(lhs, "l").conditions()
    rnd = {**lhs, "campaign": {**lhs["campaign"], "sampling": "random"}}
    assert parse_spec(rnd, "r").conditions() != parse_spec(lhs, "l").conditions()


def test_shipped_specs_load() -> None:
    smoke, rob = load_spec(SMOKE), load_spec(ROBUSTNESS)
    assert len(flights(smoke)) <= 20
    assert 400 <= len(flights(rob)) <= 600


def test_flight_factors_reach_the_plant_and_the_declared_model() -> None:
    f = Flight("t", 0, "case1", "improved", 5, (("gust_intensity_ratio", 2.0), ("model_mass_scale", 1.3),
                                                ("payload_mass_kg", 0.5), ("gust_axes", "wu")), 30.0)
    spec = run_spec(f)
    assert spec.scenario_overrides["plant"]["payload"]["mass_kg"] == 0.5
    assert spec.scenario_overrides["gust"]["scale"] == pytest.approx(2 * 1.5)
    assert spec.scenario_overrides["gust"]["axes"] == ["u", "w"]
    assert spec.overrides["model"]["payload_mass_kg"] == pytest.approx(0.65)
    assert Flight.from_json(f.to_json()) == f
    assert f.condition_key() == Flight("t", 0, "case1", "off", 5, f.factors, 30.0).condition_key()
    assert f.key("v1") != f.key("v2")


def test_a_failing_flight_is_a_row() -> None:
    row = run_flight(Flight("t", 0, "no_such_scenario", "off", 0).to_json())
    assert row["status"] == "error" and "no_such_scenario" in row["error"]


class _Echo:
    def __init__(self) -> None:
        self.seen: list[float] = []

    def on_frame(self, tel, arrival_s=None):  # noqa: ANN001, ANN201 - a stand-in companion for one unit test
        from flightcore.records import Target

        self.seen.append(tel.t_s)
        return Target((tel.t_s, 0.0, 0.0))


def test_in_process_link_delays_and_drops_in_simulated_time() -> None:
    from flightcore.records import Telemetry
    from labtools.faultmodel import FaultParams, LinkFault

    echo = _Echo()
    link = InProcessLink(echo, LinkFault(FaultParams(loss=0.3, latency_ms=25.0), FaultParams(latency_ms=25.0), 1))
    out = [link.on_telemetry(Telemetry(t_s=k * 0.01)) for k in range(300)]
    held = [o for o in out if not o.is_finite()]
    assert 0.2 < len(echo.seen) / 300 < 0.8  # about 30 % lost
    assert len(held) >= 5  # the first 50 ms and every loss hold the last target
    fresh = [(k * 0.01, o.pos_m[0]) for k, o in enumerate(out) if o.is_finite()]
    assert all(now - sent >= 0.05 - 1e-9 for now, sent in fresh)  # 25 ms each way


def _campaign(*args: str) -> list[str]:
    return [sys.executable, "-m", "mission", "campaign", str(SMOKE), *args, "--quiet", "--no-report"]


def _wait(proc: subprocess.Popen, cond, what: str) -> None:  # noqa: ANN001
    t0 = time.monotonic()
    while not cond():
        assert proc.poll() is None or cond(), f"{what}: process ended with {proc.returncode}"
        assert time.monotonic() - t0 < DEADMAN_S, f"dead-man: {what}"
        time.sleep(POLL_S)


@pytest.fixture(scope="module")
def resumed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, dict[str, int]]]:
    """smoke.toml on a LocalCluster, killed (SIGKILL, whole process group) after a few rows, then resumed."""
    out = tmp_path_factory.mktemp("smoke-local")
    p = subprocess.Popen(_campaign("--out", str(out), "--workers", "2"), cwd=ROOT, env=_env(),
                         start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        _wait(p, lambda: len(store.done_keys(out)) >= KILL_AFTER_ROWS, "first rows")
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
    before = {f.name: f.stat().st_mtime_ns for f in store.flights_dir(out).glob("*.parquet")}
    r = subprocess.run(_campaign("--out", str(out), "--workers", "2"), cwd=ROOT, env=_env(),
                       capture_output=True, text=True, timeout=DEADMAN_S)
    assert r.returncode == 0, r.stderr[-2000:]
    yield out, before


def test_killed_campaign_resumes_without_rerunning_or_losing_a_flight(resumed) -> None:  # noqa: ANN001
    out, before = resumed
    assert len(before) < len(flights(load_spec(SMOKE)))  # the kill did interrupt it
    rows = store.read_rows(out)
    assert len(rows) == len(flights(load_spec(SMOKE))) == rows["key"].nunique()
    after = {f.name: f.stat().st_mtime_ns for f in store.flights_dir(out).glob("*.parquet")}
    assert all(after[name] == mtime for name, mtime in before.items())  # rows done before the kill kept as they were
    assert not list(store.flights_dir(out).glob(".*.tmp"))
    again = subprocess.run(_campaign("--out", str(out)), cwd=ROOT, env=_env(), capture_output=True, text=True,
                           timeout=DEADMAN_S)
    assert "0 flown" in again.stdout and after == {f.name: f.stat().st_mtime_ns
                                                  for f in store.flights_dir(out).glob("*.parquet")}
    table = summary(paired(rows))
    assert list(table["law"]) == ["improved"] and table["flights"].iloc[0] == 4


def test_external_scheduler_gives_the_local_cluster_rows(resumed, tmp_path: Path) -> None:  # noqa: ANN001
    local, _ = resumed
    out = tmp_path / "smoke-cluster"
    port = _free_tcp_port()
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", str(port), "--dashboard-address", ":0"], cwd=ROOT, env=_env(),
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)]
    try:
        procs += [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", f"tcp://127.0.0.1:{port}",
                                    "--nthreads", "1", "--nworkers", "1", "--no-dashboard"], cwd=ROOT, env=_env(),
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
                  for _ in range(2)]
        r = subprocess.run(_campaign("--out", str(out), "--scheduler", f"tcp://127.0.0.1:{port}"), cwd=ROOT,
                           env=_env(), capture_output=True, text=True, timeout=DEADMAN_S)
        assert r.returncode == 0, r.stderr[-2000:]
    finally:
        for p in procs:
            os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            p.wait(timeout=60)
    a = store.read_rows(local).set_index("key").sort_index()
    b = store.read_rows(out).set_index("key").sort_index()
    assert list(a.index) == list(b.index)
    pd.testing.assert_frame_equal(a[COMPARED], b[COMPARED], check_exact=True)


def _free_tcp_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_simulate_seed_selection() -> None:
    import argparse

    from mission.__main__ import _seed_list, seeds_of

    assert seeds_of(argparse.Namespace(seed_list=None, first_seed=100, seeds=3)) == [100, 101, 102]
    assert seeds_of(argparse.Namespace(seed_list=_seed_list("3,17,40"), first_seed=0, seeds=1)) == [3, 17, 40]
    for bad in ("3,x", "", "4,4"):
        with pytest.raises(argparse.ArgumentTypeError):
            _seed_list(bad)
