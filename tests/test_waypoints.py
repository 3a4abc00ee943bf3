"""QGC WPL 110 missions: the shipped files, their timelines, pymavlink compatibility and rejected files."""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path

import pytest
from pymavlink import mavwp

from flightcore.frames import EARTH_RADIUS_M
from flightcore.helix import Helix
from flightcore.missionfile import MissionError, load_mission, parse_mission

SHIPPED = ("five_stage.waypoints", "circle.waypoints")
HOME = "0\t1\t0\t16\t0\t0\t0\t0\t-22.0\t-47.9\t0.0\t1"
TAKEOFF = "1\t0\t1\t22\t0\t0\t0\t0\t0\t0\t-10\t1"
WAYPOINT = "2\t0\t1\t16\t5\t0\t0\t0\t10\t0\t-10\t1"
LAND = "3\t0\t1\t21\t0\t0\t0\t0\t0\t0\t0\t1"

FIVE_STAGE = [
    ("takeoff", 0.0, 17.5),
    ("cruise +x", 17.5, 35.0),
    ("cruise +y", 35.0, 52.5),
    ("cruise -x", 52.5, 70.0),
    ("cruise -y", 70.0, 100.0),
    ("land", 100.0, 118.75),
]


def _mission_file(tmp_path: Path, *lines: str, header: str = "QGC WPL 110") -> Path:
    path = tmp_path / "bad.waypoints"
    path.write_text("\n".join([header, *lines]) + "\n")
    return path


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_missions_load_and_match_mavwp(name: str) -> None:
    mission = load_mission(name)
    assert mission.name == name
    assert mission.home == (-22.0, -47.9, 0.0)
    loader = mavwp.MAVWPLoader()
    with resources.as_file(resources.files("flightcore.missions").joinpath(name)) as path:
        assert loader.load(str(path)) == len(mission.items)
        assert load_mission(path).items == mission.items  # the same file by path
    for ours, theirs in zip(mission.items, loader.wpoints, strict=True):
        assert (ours.index, ours.frame, ours.command) == (theirs.seq, theirs.frame, theirs.command)
        assert (ours.x, ours.y, ours.z) == pytest.approx((theirs.x, theirs.y, theirs.z))
        assert ours.params == pytest.approx((theirs.param1, theirs.param2, theirs.param3, theirs.param4))


def test_five_stage_timeline() -> None:
    mission = load_mission("five_stage.waypoints")
    tr = mission.to_trajectory()
    assert tr.stage_names == [n for n, _, _ in FIVE_STAGE]
    got = tr.stage_intervals()
    assert [n for n, _, _ in got] == [n for n, _, _ in FIVE_STAGE]
    expected_times = [t for _, a, b in FIVE_STAGE for t in (a, b)]
    assert [t for _, a, b in got for t in (a, b)] == pytest.approx(expected_times)
    assert mission.land_time_s() == pytest.approx(100.0)
    assert tr.sample(30.0).pos == pytest.approx((10.0, 0.0, 10.0))
    assert tr.sample(47.5).pos == pytest.approx((10.0, 10.0, 10.0))  # +y is west: NED east -10 m
    assert tr.end_pos_m == pytest.approx((0.0, 0.0, 0.0))
    short = mission.to_trajectory(until_land=False)
    assert short.t_end_s == pytest.approx(100.0) and "land" not in short.stage_names


def test_circle_timeline() -> None:
    mission = load_mission("circle.waypoints")
    tr = mission.to_trajectory()
    names = [n for n, _, _ in tr.stage_intervals()]
    assert names == ["takeoff", "cruise +x", "circle", "land"]
    (helix,) = [s for s in tr.segments if isinstance(s, Helix)]
    assert helix.radius_m == 5.0 and helix.centre_m == (0.0, 0.0)
    assert helix.sweep_rad == pytest.approx(-4.0 * math.pi)  # positive radius: clockwise seen from above
    assert (helix.z0_m, helix.z1_m) == (10.0, 14.0)
    assert helix.t0_s == pytest.approx(23.75)
    assert 88.0 < helix.t0_s + helix.duration_s < 92.0
    gust_on_s, gust_off_s = 30.0, 45.0
    assert helix.t0_s + helix.ramp_s < gust_on_s and gust_off_s < helix.t0_s + helix.duration_s - helix.ramp_s
    assert mission.land_time_s() == pytest.approx(100.0, abs=0.05)


def test_global_relative_alt_frame(tmp_path: Path) -> None:
    deg_per_m = math.degrees(1.0 / EARTH_RADIUS_M)
    lat0, lon0 = -22.0, -47.9
    east_deg = 10.0 * deg_per_m / math.cos(math.radians(lat0))
    path = _mission_file(
        tmp_path, HOME,
        "1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t8\t1",
        f"2\t0\t3\t16\t0\t0\t0\t0\t{lat0 + 5.0 * deg_per_m!r}\t{lon0 + east_deg!r}\t8\t1",
        "3\t0\t6\t18\t1\t0\t-2\t0\t0\t0\t8\t1",
        "4\t0\t3\t21\t0\t0\t0\t0\t0\t0\t0\t1",
    )
    mission = load_mission(path)
    assert mission.items[2].xy_m == pytest.approx((5.0, -10.0), abs=1e-6)
    assert mission.items[3].xy_m is None  # lat = lon = 0: around the current position
    tr = mission.to_trajectory()
    (helix,) = [s for s in tr.segments if isinstance(s, Helix)]
    assert helix.sweep_rad == pytest.approx(2.0 * math.pi)  # negative radius: counter-clockwise
    assert tr.end_pos_m[2] == 0.0


def test_change_speed_applies_to_following_moves(tmp_path: Path) -> None:
    path = _mission_file(tmp_path, HOME, TAKEOFF, "2\t0\t1\t178\t1\t2.0\t-1\t0\t0\t0\t0\t1",
                         "3\t0\t1\t16\t0\t0\t0\t0\t10\t0\t-10\t1")
    tr = load_mission(path).to_trajectory(default_speed_m_s=0.5, climb_speed_m_s=1.0)
    assert [n for n, _, _ in tr.stage_intervals()] == ["takeoff", "cruise +x"]
    assert [b - a for _, a, b in tr.stage_intervals()] == pytest.approx([18.75, 9.375])


@pytest.mark.parametrize(
    ("lines", "line", "reason"),
    [
        (("QGC WPL 100", HOME, TAKEOFF), 1, "header"),
        (("QGC WPL 110", HOME, "1\t0\t1\t22\t0\t0\t0\t0\t0\t0\t1"), 3, "12 columns"),
        (("QGC WPL 110", HOME, TAKEOFF, "2\t0\t1\t9999\t0\t0\t0\t0\t0\t0\t0\t1"), 4, "unsupported command"),
        (("QGC WPL 110", HOME, TAKEOFF, "2\t0\t1\t183\t0\t0\t0\t0\t0\t0\t0\t1"), 4, "DO_SET_SERVO"),
        (("QGC WPL 110", HOME, "1\t0\t1\t22\t0\t0\t0\t0\tten\t0\t-10\t1"), 3, "not a number"),
        (("QGC WPL 110", HOME, "1\t0\t1\t22.5\t0\t0\t0\t0\t0\t0\t-10\t1"), 3, "not an integer"),
        (("QGC WPL 110", HOME, "1\t0\t1\t22\t0\t0\t0\t0\t0\tnan\t-10\t1"), 3, "not finite"),
        (("QGC WPL 110", HOME, "1\t0\t1\t16\t0\t0\t0\t0\t0\t0\t-10\t1", LAND), 3, "NAV_TAKEOFF"),
        (("QGC WPL 110", HOME), 2, "no NAV_TAKEOFF"),
        (("QGC WPL 110", HOME, TAKEOFF, "3\t0\t1\t16\t5\t0\t0\t0\t10\t0\t-10\t1"), 4, "out of sequence"),
        (("QGC WPL 110", HOME, "1\t0\t4\t22\t0\t0\t0\t0\t0\t0\t-10\t1"), 3, "unsupported frame"),
        (("QGC WPL 110", HOME, TAKEOFF, "2\t0\t1\t16\t-1\t0\t0\t0\t10\t0\t-10\t1"), 4, "hold"),
        (("QGC WPL 110", HOME, TAKEOFF, "2\t0\t1\t18\t2\t0\t0\t0\t0\t0\t-10\t1"), 4, "radius"),
        (("QGC WPL 110", HOME, TAKEOFF, "2\t0\t1\t18\t-2\t0\t5\t0\t0\t0\t-10\t1"), 4, "turns"),
        (("QGC WPL 110", HOME, TAKEOFF, "2\t0\t1\t178\t1\t-1\t0\t0\t0\t0\t0\t1"), 4, "speed"),
        (("QGC WPL 110", HOME, TAKEOFF, TAKEOFF.replace("1", "2", 1)), 4, "first navigation"),
        (("QGC WPL 110", HOME, TAKEOFF, LAND.replace("3", "2", 1), "# c", WAYPOINT.replace("2", "3", 1)), 6,
         "after NAV_LAND"),
    ],
)
def test_bad_files_raise_with_file_and_line(tmp_path: Path, lines: tuple[str, ...], line: int,
                                            reason: str) -> None:
    path = _mission_file(tmp_path, *lines[1:], header=lines[0])
    with pytest.raises(MissionError) as err:
        load_mission(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}:{line}: "), msg
    assert reason in msg
    assert err.value.line == line and path.name in msg


def test_comments_and_blank_lines_are_skipped() -> None:
    text = "\n".join(["QGC WPL 110", "# home", HOME, "", TAKEOFF, "# land here", LAND.replace("3", "2", 1)])
    mission = parse_mission(text, "inline.waypoints")
    assert [it.line for it in mission.items] == [3, 5, 7]


def test_unknown_mission_name() -> None:
    with pytest.raises(MissionError, match="five_stage.waypoints"):
        load_mission("no_such_mission.waypoints")


@pytest.mark.parametrize(
    ("item", "reason"),
    [
        ("2\t0\t1\t16\t0\t0\t0\t0\t10\t0\t9\t1", "below home"),  # NED down +9 m: 9 m under home
        ("2\t0\t1\t16\t0\t0\t0\t0\t1e6\t0\t-10\t1", "outside the 300 m fence"),
        ("2\t0\t1\t16\t0\t0\t0\t0\t1e308\t0\t-10\t1", "outside the 300 m fence"),
        ("2\t0\t1\t16\t0\t0\t0\t0\t0\t0\t-150\t1", "above the 100 m ceiling"),
        ("2\t0\t1\t18\t1\t0\t310\t0\t0\t0\t-10\t1", "leaves the 300 m fence"),
        ("2\t0\t1\t178\t1\t250\t-1\t0\t0\t0\t0\t1", "above the 20 m/s limit"),
    ],
)
def test_geometry_outside_the_envelope_is_refused_with_file_and_line(tmp_path: Path, item: str, reason: str) -> None:
    path = _mission_file(tmp_path, HOME, TAKEOFF, item, LAND)
    with pytest.raises(MissionError, match=reason) as err:
        load_mission(path)
    assert str(err.value).startswith(f"{path}:4: ")


def test_a_huge_mission_file_is_refused_without_reading_it_whole(tmp_path: Path) -> None:
    from flightcore.missionfile import MAX_FILE_BYTES

    path = tmp_path / "huge.waypoints"
    with open(path, "w") as f:
        f.write("QGC WPL 110\n")
        f.seek(4 * MAX_FILE_BYTES)
        f.write("\n")
    with pytest.raises(MissionError, match="byte limit") as err:
        load_mission(path)
    assert str(path) in str(err.value)
