"""Scenario and configuration files: strict loading with errors that name the problem."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

from companion.model import AutopilotModel, load_config
from companion.vehicle import shipped_vehicles
from mission.simulate import RunSpec, run_one
from sitl.params import ScenarioError, load_scenario


def test_shipped_scenarios_load_and_differ_as_the_paper_says() -> None:
    c1, c2, circ = load_scenario("case1"), load_scenario("case2"), load_scenario("circle")
    assert c1.plant.payload.mass_kg == pytest.approx(0.2 * c1.plant.body.mass_kg)
    assert c2.plant.payload.mass_kg == pytest.approx(0.125 * c2.plant.body.mass_kg)
    assert (c1.gust.t_off_s - c1.gust.t_on_s, c2.gust.t_off_s - c2.gust.t_on_s) == (15.0, 30.0)
    assert c2.gust.scale == pytest.approx(2**0.5 * c1.gust.scale, rel=1e-3)
    assert circ.mission == "circle.waypoints" and c1.mission == "five_stage.waypoints"
    assert load_scenario("case1", sensors="realistic").sensors.profile == "realistic"


def test_unknown_key_and_wrong_type_are_named(tmp_path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('extends = "case1"\n[plant.payload]\nstifness_n_m = 3.0\n')
    with pytest.raises(ScenarioError, match=r"plant\.payload.*stifness_n_m"):
        load_scenario(str(bad))
    bad.write_text('extends = "case1"\n[plant.payload]\nmass_kg = "heavy"\n')
    with pytest.raises(ScenarioError, match=r"plant\.payload\.mass_kg: expected a number"):
        load_scenario(str(bad))
    bad.write_text("[plant\n")
    with pytest.raises(ScenarioError, match="bad.toml"):
        load_scenario(str(bad))
    with pytest.raises(ScenarioError, match="no scenario named 'nope'"):
        load_scenario("nope")


def test_companion_config_is_a_vehicle_file_over_the_shared_tuning() -> None:
    ideal, real = load_config("paper_case1", sensors="ideal"), load_config("paper_case1", sensors="realistic")
    assert ideal.kalman.pos_std_m < real.kalman.pos_std_m
    assert load_config("paper_case1") == ideal  # the vehicle file's own profile
    two = load_config("paper_case2")
    assert two.model.payload_mass_kg == pytest.approx(0.275) and two.name == "paper_case2"
    assert (two.kalman, two.law) == (ideal.kalman, ideal.law)  # nothing tuned per vehicle, let alone per gust
    assert load_config("paper_case1", tuning="fast_gust_state").kalman.gust_force_psd > ideal.kalman.gust_force_psd
    assert sorted(shipped_vehicles()) == ["paper_case1", "paper_case1_arducopter", "paper_case2",
                                          "paper_case2_arducopter"]


def test_vehicle_file_declares_its_autopilot(tmp_path) -> None:
    """The autopilot is the vehicle's: ``[autopilot]`` of the vehicle file (default the sliding-mode one), checked
    key by key and value by value with the file named; a tuning file may not declare it."""
    ac = load_config("paper_case1_arducopter")
    assert ac.autopilot == AutopilotModel(kind="arducopter", PSC_POSZ_P=1.0, PSC_VELZ_P=5.0, PSC_ACCZ_P=0.5,
                                          PSC_ACCZ_I=1.0, PSC_JERK_Z=5.0, WPNAV_ACCEL_Z=100.0)
    assert ac.model == load_config("paper_case1").model  # extends paper_case1: the same airframe and payload
    assert load_config("paper_case1").autopilot.kind == "smc"
    veh = tmp_path / "veh.toml"
    veh.write_text('extends = "paper_case1_arducopter"\nname = "mine"\n[autopilot]\nPSC_JERK_Z = 10.0\n')
    mine = load_config(str(veh))
    assert (mine.autopilot.kind, mine.autopilot.PSC_JERK_Z, mine.autopilot.PSC_ACCZ_P) == ("arducopter", 10.0, 0.5)
    veh.write_text('extends = "paper_case1_arducopter"\nname = "mine"\n[autopilot]\nPSC_JERKZ = 10.0\n')
    with pytest.raises(ScenarioError, match=r"veh\.toml \[autopilot\]: unknown key\(s\) PSC_JERKZ"):
        load_config(str(veh))
    veh.write_text('extends = "paper_case1"\nname = "mine"\n[autopilot]\nkind = "px4"\n')
    with pytest.raises(ScenarioError, match=r"veh\.toml \[autopilot\]: kind must be one of smc, arducopter"):
        load_config(str(veh))
    veh.write_text('extends = "paper_case1"\nname = "mine"\n[autopilot]\nkind = "arducopter"\nPSC_ACCZ_P = 0.0\n')
    with pytest.raises(ScenarioError, match=r"veh\.toml \[autopilot\]: PSC_ACCZ_P must be > 0"):
        load_config(str(veh))
    veh.write_text('extends = "paper_case1"\nname = "mine"\nautopilot = "arducopter"\n')
    with pytest.raises(ScenarioError, match=r"veh\.toml: autopilot must be a table"):
        load_config(str(veh))
    tune = tmp_path / "tune.toml"
    tune.write_text('[autopilot]\nkind = "arducopter"\n')
    with pytest.raises(ScenarioError, match="tune.toml: autopilot belong.* in a vehicle file"):
        load_config("paper_case1", tuning=str(tune))


def test_vehicle_is_explicit_and_holds_only_the_vehicle(tmp_path) -> None:
    shipped = "paper_case1, paper_case1_arducopter, paper_case2, paper_case2_arducopter"
    with pytest.raises(ScenarioError, match=f"no vehicle given.*shipped: {shipped}$"):
        load_config(None)
    with pytest.raises(ScenarioError, match="no vehicle named 'case1'"):
        load_config("case1")
    veh = tmp_path / "veh.toml"
    veh.write_text('name = "mine"\n[model]\npayload_mass_kg = 0.5\n[uncertainty]\nstiffness_rel = 0.3\n')
    mine = load_config(str(veh))
    assert mine.model.payload_mass_kg == 0.5 and mine.identify.stiffness_rel_std == 0.3
    veh.write_text('name = "mine"\n[model]\npayload_mass_kg = 0.5\n[kalman]\ngust_force_psd = 1.0\n')
    with pytest.raises(ScenarioError, match=r"veh\.toml: unknown key\(s\) kalman"):
        load_config(str(veh))  # filter tuning is not a property of the vehicle
    veh.write_text('name = "mine"\n[model]\npayload_mas_kg = 0.5\n')
    with pytest.raises(ScenarioError, match=r"veh\.toml \[model\]: unknown key\(s\) payload_mas_kg"):
        load_config(str(veh))
    veh.write_text('name = "mine"\n')
    with pytest.raises(ScenarioError, match="veh.toml: a vehicle needs its \\[model\\] table"):
        load_config(str(veh))
    tune = tmp_path / "tune.toml"
    tune.write_text("[model]\npayload_mass_kg = 0.3\n")
    with pytest.raises(ScenarioError, match="tune.toml: model belong.* in a vehicle file"):
        load_config("paper_case1", tuning=str(tune))
    tune.write_text("[kalman]\ngust_psd = 1.0\n")
    with pytest.raises(ScenarioError, match=r"tune\.toml.*unknown key\(s\) gust_psd"):
        load_config("paper_case1", tuning=str(tune))


def test_scenario_by_path_uses_the_vehicle_it_names(tmp_path) -> None:
    """A scenario given as a path flies the vehicle it names (relative to itself), never case 1's by default."""
    (tmp_path / "heavy.toml").write_text('name = "heavy"\n[model]\npayload_mass_kg = 0.6\n')
    sc = tmp_path / "mine.toml"
    sc.write_text('extends = "case1"\nname = "mine"\nvehicle = "heavy.toml"\nduration_s = 3.0\n')
    assert load_scenario(str(sc)).vehicle == str(tmp_path / "heavy.toml")
    rec = run_one(RunSpec(scenario=str(sc), law="improved", seed=0))
    assert rec["vehicle"] == "heavy"
    assert run_one(RunSpec(scenario="case2", law="off", seed=0, scenario_overrides={"duration_s": 3.0}))[
        "vehicle"] == "paper_case2"
    sc.write_text('extends = "case1"\nname = "mine"\nvehicle = ""\nduration_s = 3.0\n')
    with pytest.raises(ScenarioError, match="scenario 'mine' names no vehicle file"):
        run_one(RunSpec(scenario=str(sc), law="improved", seed=0))
    rec = run_one(RunSpec(scenario=str(sc), law="improved", seed=0, vehicle="paper_case2"))
    assert rec["vehicle"] == "paper_case2"


BAD_VALUES = [
    ("[plant.payload]\nmass_kg = -0.44\n", "plant.payload: mass_kg must be > 0"),
    ("[plant.payload]\nstiffness_n_m = nan\n", "plant.payload.stiffness_n_m: expected a finite number"),
    ("[plant]\ndt_s = 0.0\n", "plant: dt_s must be > 0"),
    ("[sensors]\ntelemetry_rate_hz = 0\n", "sensors: telemetry_rate_hz must be > 0"),
    ("[autopilot]\nrate_hz = 0\n", "autopilot: rate_hz must be > 0"),
    ("[gust]\nt_on_s = 40.0\nt_off_s = 30.0\n", "gust: t_off_s 30.0 must not be before t_on_s 40.0"),
    ("[plant.actuator]\nthrust_max_n = inf\n", "thrust_max_n: expected a finite number"),
]


@pytest.mark.parametrize(("table", "message"), BAD_VALUES)
def test_scenario_values_are_range_checked_with_file_table_and_key(tmp_path, table: str, message: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text('extends = "case1"\n' + table)
    with pytest.raises(ScenarioError, match=re.escape(message)) as err:
        load_scenario(str(path))
    assert str(path) in str(err.value)


def test_sitl_exits_cleanly_on_a_bad_scenario_value(tmp_path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text('extends = "case1"\n[plant]\ndt_s = 0.0\n')
    r = subprocess.run([sys.executable, "-m", "sitl", "--scenario", str(path), "--duration-s", "1"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "dt_s must be > 0" in r.stderr and "Traceback" not in r.stderr
