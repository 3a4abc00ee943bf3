"""Scenario and configuration files: strict loading with errors that name the problem."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

from companion.model import load_config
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


def test_companion_config_is_its_own_and_layers_sensor_assumptions() -> None:
    ideal, real = load_config("case1", sensors="ideal"), load_config("case1", sensors="realistic")
    assert ideal.kalman.pos_std_m < real.kalman.pos_std_m
    assert load_config("case2").model.payload_mass_kg == pytest.approx(0.275)
    assert load_config("case1_fast", sensors="ideal").kalman.gust_force_psd > ideal.kalman.gust_force_psd


def test_companion_config_per_sensor_profile_tables(tmp_path) -> None:
    cfg = tmp_path / "veh.toml"
    cfg.write_text(
        'extends = "case1"\n[kalman]\ngust_force_psd = 100.0\n'
        "[sensors.ideal.kalman]\ngust_force_psd = 700.0\n[sensors.realistic.law]\ndamping_ratio = 0.1\n"
    )
    ideal, real, bare = (load_config(str(cfg), sensors=s) for s in ("ideal", "realistic", None))
    assert ideal.kalman.gust_force_psd == 700.0  # the profile's own table wins over the vehicle's [kalman]
    assert ideal.law.damping_ratio == load_config("case1", sensors="ideal").law.damping_ratio
    assert real.kalman.gust_force_psd == 100.0 and real.law.damping_ratio == 0.1
    assert bare.kalman.gust_force_psd == 100.0
    cfg.write_text('extends = "case1"\n[sensors.ideal.kalman]\ngust_psd = 1.0\n')
    with pytest.raises(ScenarioError, match=r"sensors\.ideal.*unknown key\(s\) gust_psd"):
        load_config(str(cfg), sensors="realistic")  # a typo in an unused profile's table is still an error
    cfg.write_text('extends = "case1"\n[sensors.exact.kalman]\ngust_force_psd = 1.0\n')
    with pytest.raises(ScenarioError, match="no sensor assumption named 'sensors_exact'"):
        load_config(str(cfg))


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
