"""The improved law in its cascade form, for the ArduCopter-like autopilot (companion/laws_cascade.py).

In-process flights on sitl/arducopter.py: the law must beat ``off`` by a wide margin where ImprovedLaw (made for
the paper's sliding-mode autopilot) made the payload swing 35 times more, and stay within the shaping limits the
autopilot publishes; the vehicle file's autopilot picks the form; the cascade's inverse holds the UAV still
against a known force on the linear model. Over MAVLink (real SITL and companion processes) the companion flies
with the vertical-loop parameters the autopilot publishes, not the vehicle file's, and says which differ.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, SHORT_MISSION, free_udp_port

from companion.cascade_model import IF, IQ, IQA, IQV, IZ, CascadeGains, CascadeInverse, linear_model
from companion.flight_state import EXIT_OK
from companion.laws import ImprovedLaw
from companion.laws_cascade import CascadeLaw, CascadeLawParams
from companion.model import AutopilotModel, NominalModel, load_config
from companion.pipeline import CompanionPipeline, make_law
from flightcore.config import ScenarioError
from flightcore.missionfile import load_mission
from mission.fly import child_env, stop_process
from mission.metrics import metrics_from_log
from mission.simulate import RunSpec, run_one
from sitl.params import load_scenario
from sitl.sim import run

SHORT_S = 50.0
"""Case 1's flight cut after the gust (30-45 s) has passed: take-off, hold, gust, 5 s of its aftermath."""
IAE_RATIO_MAX = 0.7
"""The law's IAE_dyn over off's on this flight (seed 0, a tuning seed, the weakest of seeds 0-9): 0.585 measured;
ImprovedLaw (the sliding-mode autopilot's form: ``--vehicle paper_case1``, kind "smc") gives 14.8 here."""

PLANNED_IAE_RATIO_MAX = 0.56
"""The same with the planner (``CascadeLawParams.planned()``)."""

FLIGHT_TIMEOUT_S = 120.0
"""Wall-clock bound on the short MAVLink flight (take off to 3 m, hold 2 s, land; lockstep, a loaded machine)."""
RETUNED_ACCZ_P = 0.4
"""The autopilot's PSC_ACCZ_P in the MAVLink test; the vehicle file says ArduCopter's default 0.5."""


def _ref():
    return load_mission("five_stage.waypoints").to_trajectory()


def test_the_vehicle_names_the_autopilot() -> None:
    assert load_config("paper_case1").autopilot.kind == "smc"
    ap = load_config("paper_case1_arducopter").autopilot
    assert ap.kind == "arducopter" and ap.PSC_JERK_Z == 5.0 and ap.WPNAV_ACCEL_Z == 100.0
    two = load_config("paper_case2_arducopter")
    assert two.model.payload_mass_kg == 0.275 and two.autopilot == ap
    # the vehicle's autopilot changes nothing else: the same tuning as its sliding-mode twin
    assert dataclasses.replace(two, name="paper_case2", autopilot=AutopilotModel()) == load_config("paper_case2")
    with pytest.raises(ScenarioError, match=r"paper_case1_arducopter.*autopilot.*kind"):
        load_config("paper_case1_arducopter", overrides={"autopilot": {"kind": "px4"}})
    with pytest.raises(ScenarioError, match=r"autopilot.*PSC_JERK_Z"):
        load_config("paper_case1_arducopter", overrides={"autopilot": {"PSC_JERK_Z": 0.0}})


def test_the_scenarios_name_their_vehicle() -> None:
    for case in ("case1", "case2"):
        assert load_scenario(f"{case}_arducopter").vehicle == f"paper_{case}_arducopter"


def test_the_vehicle_picks_the_form() -> None:
    assert type(make_law("improved", load_config("paper_case1"), _ref())) is ImprovedLaw
    assert type(make_law("improved", load_config("paper_case1_arducopter"), _ref())) is CascadeLaw


def test_inverse_holds_the_uav_against_a_known_force() -> None:
    """A 3 N force pulse on the UAV alone, its opposite asked of the cascade through the inverse's target offset:
    the UAV stays within 3 % of how far the pulse throws it with no offset when the offset changes at the frame
    rate (100 Hz, the acceleration held in between, as the autopilot holds it), within 0.1 % at 1 kHz: the
    inverse is exact and the residue is the hold."""
    g = CascadeGains.from_autopilot(AutopilotModel(kind="arducopter"), 60.0)
    bare = dataclasses.replace(NominalModel(), payload_mass_kg=1.0, stiffness_n_m=1e-9, payload_drag_cd_area_m2=0.0)
    a, b = linear_model(g, bare, gust_tau_s=1.0)
    a[IF, IF] = 0.0  # the force is an input here, set at each step
    dt, steps = 0.001, 6000
    force = [3.0 * np.sin(np.pi * min(1.0, i * dt / 2.0)) ** 2 for i in range(steps)]

    def peak(frame: int | None) -> float:
        inv = CascadeInverse(g)
        x = np.zeros(len(b))
        o = (0.0, 0.0, 0.0)
        worst = 0.0
        for i in range(steps):
            if frame is not None and i % frame == 0:
                o = inv.update(-force[i], frame * dt if i else 0.0)
            x[IF] = force[i]
            x[[IQ, IQV, IQA]] = o  # the target offset (q, q', q''): the autopilot's shaped state follows it
            x = x + dt * (a @ x)
            worst = max(worst, abs(x[IZ]))
        return worst

    free = peak(None)
    assert free > 0.05
    assert peak(10) < 0.03 * free
    assert peak(1) < 0.001 * free


@pytest.fixture(scope="module")
def flights() -> dict[str, dict]:
    spec = dict(scenario="case1_arducopter", seed=0, keep_log=True, scenario_overrides={"duration_s": SHORT_S})
    out = {law: run_one(RunSpec(law=law, **spec)) for law in ("off", "improved")}
    out["planned"] = _planned_flight()
    return out


def _planned_flight() -> dict:
    """The same flight with the law's planner (``CascadeLawParams.planned()``, companion/cascade_mpc.py)."""
    sc = load_scenario("case1_arducopter", overrides={"duration_s": SHORT_S})
    ref = load_mission(sc.mission).to_trajectory()
    cfg = load_config("paper_case1_arducopter")
    pipe = CompanionPipeline(cfg, ref, "improved")
    pipe.law = CascadeLaw(cfg.model, cfg.law, cfg.autopilot, ref, CascadeLawParams.planned())
    pipe._observe = pipe.law.observe_telemetry
    log = run(sc, ref, seed=0, companion=pipe)
    m = metrics_from_log(log)
    return {"iae_dyn_m_s": m.iae_dyn_m_s, "payload_acc_rms_m_s2": m.payload_acc_rms_m_s2, "log": log}


def test_the_planner_beats_the_clipped_lqr(flights: dict[str, dict]) -> None:
    """Planning the jerk within the limits lets stronger weights act (the clipped LQR's 0.585 of off here)."""
    off, planned = flights["off"], flights["planned"]
    assert planned["iae_dyn_m_s"] < PLANNED_IAE_RATIO_MAX * off["iae_dyn_m_s"]
    assert planned["iae_dyn_m_s"] < flights["improved"]["iae_dyn_m_s"]
    assert planned["payload_acc_rms_m_s2"] < off["payload_acc_rms_m_s2"]


def test_cascade_law_beats_off(flights: dict[str, dict]) -> None:
    off, imp = flights["off"], flights["improved"]
    assert not imp["crashed"]
    assert imp["iae_dyn_m_s"] < IAE_RATIO_MAX * off["iae_dyn_m_s"]
    assert imp["payload_acc_rms_m_s2"] < off["payload_acc_rms_m_s2"]


@pytest.mark.parametrize("form", ["improved", "planned"])
def test_targets_stay_within_the_published_shaping_limits(flights: dict[str, dict], form: str) -> None:
    """What the law sends is what the autopilot passes unchanged: |acceleration| <= WPNAV_ACCEL_Z and its
    change between frames at most PSC_JERK_Z per second (the held target's acceleration, logged)."""
    log = flights[form]["log"]
    acc = log["target"][:, 8]
    ap = load_config("paper_case1_arducopter").autopilot
    assert np.max(np.abs(acc)) <= ap.WPNAV_ACCEL_Z / 100.0
    t = log["t"]
    change = np.abs(np.diff(acc))
    steps = change > 0.0
    frame_s = 0.01
    assert np.max(change[steps]) <= ap.PSC_JERK_Z * frame_s * 1.001
    assert len(t) > 0


def test_the_pipeline_rebuilds_the_law_for_the_autopilot_s_gains() -> None:
    cfg = load_config("paper_case1_arducopter")
    pipe = CompanionPipeline(cfg, _ref(), "improved")
    before = pipe.law
    pipe.set_autopilot(cfg.autopilot)  # the same: nothing changes
    assert pipe.law is before
    pipe.set_autopilot(dataclasses.replace(cfg.autopilot, PSC_ACCZ_P=RETUNED_ACCZ_P))
    assert type(pipe.law) is CascadeLaw and pipe.law is not before and pipe.cfg.autopilot.PSC_ACCZ_P == 0.4
    # Pa = PSC_ACCZ_P x 0.001 throttle per cm/s/s x 100 cm/m x the full thrust
    assert pipe.law.gains.accel_p_n_per_m_s2 == pytest.approx(RETUNED_ACCZ_P * 0.1 * cfg.model.thrust_max_n)


def test_over_mavlink_the_autopilot_s_published_gains_are_flown(tmp_path: Path) -> None:
    """A SITL whose PSC_ACCZ_P differs from the vehicle file's: the companion reads the six published parameters
    at connect, names the one that differs, and flies the mission to its end with the cascade form."""
    scenario = tmp_path / "retuned.toml"
    scenario.write_text('extends = "case1_arducopter"\nname = "retuned"\n[gust]\nenabled = false\n'
                        f"[autopilot.arducopter]\nPSC_ACCZ_P = {RETUNED_ACCZ_P}\n")
    mission = tmp_path / "short.waypoints"
    mission.write_text(SHORT_MISSION)
    log = tmp_path / "companion.jsonl"
    port = free_udp_port()
    procs = []
    try:
        for name, args in (
            ("sitl", ["sitl", "--scenario", str(scenario), "--lockstep", "--out", f"udpout:127.0.0.1:{port}"]),
            ("companion", ["companion", f"udpin:127.0.0.1:{port}", "--mission", str(mission), "--attenuation",
                           "improved", "--vehicle", "paper_case1_arducopter", "--log", str(log), "--quiet",
                           "--exit-on-link-loss"]),
        ):
            with open(tmp_path / f"{name}.out", "w") as out:
                procs.append(subprocess.Popen([sys.executable, "-m", *args], cwd=ROOT, env=child_env(), stdout=out,
                                              stderr=subprocess.STDOUT))
        assert procs[1].wait(FLIGHT_TIMEOUT_S) == EXIT_OK, (tmp_path / "companion.out").read_text()[-2000:]
    finally:
        for p in procs:
            stop_process(p)
    recs = [json.loads(line) for line in log.read_text().splitlines()]
    texts = [r["text"] for r in recs if r["type"] == "event"]
    differ = [t for t in texts if t.startswith("autopilot's ")]
    assert differ == [f"autopilot's PSC_ACCZ_P {RETUNED_ACCZ_P:g} (vehicle file 0.5): flying with the autopilot's"]
    assert not any("autopilot has no" in t for t in texts)  # all six published
    assert sum(r["type"] == "frame" and r["sent"] == "target" for r in recs) > 100
    assert recs[-1]["type"] == "end" and recs[-1]["exit_code"] == EXIT_OK
