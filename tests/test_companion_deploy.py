"""The companion deploys without the simulator: ``deploy/companion`` installs ``companion`` + ``flightcore`` only,
and that install flies a mission against the real SITL.

The distribution is installed with the venv's pip (``--no-deps --no-build-isolation --no-index --target``; the
test extra brings setuptools >= 70.1, which builds wheels without the network). The deployed companion runs
under ``python -S -E`` with ``sys.path`` = [the install, the venv's site-packages]: the full project's editable
finder is not active, so ``import sitl`` must fail there.
"""

from __future__ import annotations

import json
import subprocess
import sys
import sysconfig
from pathlib import Path

from conftest import ROOT, SHORT_MISSION, free_udp_port

from mission.fly import child_env, stop_process

DIST = ROOT / "deploy" / "companion"
BUILD_TIMEOUT_S = 60.0
FLIGHT_TIMEOUT_S = 180.0
"""Dead-man only: the flight below takes a few seconds of lockstep."""


def _install(target: Path) -> str:
    """Install the distribution into ``target`` with the venv's pip and setuptools (no index: nothing is
    downloaded); pip's output."""
    cmd = [sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index",
           "--target", str(target), str(DIST)]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=BUILD_TIMEOUT_S)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    return r.stdout


def _deployed(target: Path, code: str, *args: str) -> list[str]:
    """``python -S -E -c CODE ARGS`` with the install and the venv's site-packages (no ``.pth`` processed: the
    editable finder of the full project stays off) in front of the standard library on ``sys.path``."""
    site = sysconfig.get_paths()["purelib"]
    return [sys.executable, "-S", "-E", "-c", f"import sys; sys.path[:0] = [{str(target)!r}, {site!r}]; {code}", *args]


def test_deployed_companion_has_no_simulator_and_flies(tmp_path: Path) -> None:
    target = tmp_path / "site"
    target.mkdir()
    how = _install(target)
    assert sorted(p.name for p in target.iterdir() if (p / "__init__.py").is_file()) == ["companion", "flightcore"], how
    assert (target / "companion" / "vehicles" / "paper_case1.toml").is_file()
    assert (target / "flightcore" / "missions" / "five_stage.waypoints").is_file()

    probe = ("import companion, flightcore, importlib.util as u; "
             "print(companion.__file__); print(u.find_spec('sitl') is None and u.find_spec('mission') is None)")
    out = subprocess.run(_deployed(target, probe), cwd=tmp_path, capture_output=True, text=True,
                         env=child_env(), check=True).stdout.split()
    assert out[0].startswith(str(target)) and out[1] == "True"
    r = subprocess.run(_deployed(target, "import sitl"), cwd=tmp_path, capture_output=True,
                       text=True, env=child_env())
    assert r.returncode != 0 and "ModuleNotFoundError: No module named 'sitl'" in r.stderr

    mission = tmp_path / "short.waypoints"
    mission.write_text(SHORT_MISSION)
    log = tmp_path / "companion.jsonl"
    port = free_udp_port()
    sitl_args = ["--lockstep", "--scenario", "case1", "--out", f"udpout:127.0.0.1:{port}"]
    sitl = subprocess.Popen([sys.executable, "-m", "sitl", *sitl_args], cwd=ROOT, env=child_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    run = "import runpy; runpy.run_module('companion', run_name='__main__', alter_sys=True)"
    try:
        comp = subprocess.run(
            _deployed(target, run, f"udpin:127.0.0.1:{port}", "--mission", str(mission), "--vehicle", "paper_case1",
                      "--log", str(log), "--quiet", "--exit-on-link-loss"),
            cwd=tmp_path, env=child_env(), capture_output=True, text=True, timeout=FLIGHT_TIMEOUT_S,
        )  # fmt: skip
    finally:
        stop_process(sitl)
    assert comp.returncode == 0, comp.stderr[-2000:]
    recs = [json.loads(line) for line in log.read_text().splitlines()]
    kinds = [r["type"] for r in recs]
    assert kinds[0] == "start" and "flight" in kinds and kinds[-1] == "end" and recs[-1]["exit_code"] == 0
    frames = [r for r in recs if r["type"] == "frame"]
    assert any(r["sent"] == "target" for r in frames) and frames[-1]["sent"] in ("land", "answer")
    assert max(r["z"] for r in frames) > 2.5  # it climbed to the mission's 3 m
    assert any("landed and disarmed" in r.get("text", "") for r in recs if r["type"] == "event")
