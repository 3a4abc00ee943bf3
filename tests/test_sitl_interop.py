"""Interop with clients nobody here wrote: MAVProxy (headless, driven through stdin) and MAVSDK-Python 4.x.

These need ``pip install --no-deps mavproxy`` (+ pyserial defusedxml) and ``pip install 'mavsdk>=4,<5'``;
the tests skip, saying so, when they are missing. Nothing is installed at test time.
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib.util
import math
import os
import queue
import re
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from conftest import free_udp_port

from flightcore.wire import mavlink as M
from labtools.client import MavClient

MAVPROXY_SCRIPT = Path(sys.executable).with_name("mavproxy.py")
ACCEPTED = M.MAV_RESULT_ACCEPTED


def _mavproxy_missing() -> str | None:
    if importlib.util.find_spec("MAVProxy") is None or not MAVPROXY_SCRIPT.exists():
        return "MAVProxy not installed: pip install --no-deps mavproxy pyserial defusedxml"
    for dep in ("serial", "defusedxml"):
        if importlib.util.find_spec(dep) is None:
            return f"MAVProxy needs {dep}: pip install pyserial defusedxml"
    return None


def _mavsdk_missing() -> str | None:
    try:
        import mavsdk
        from mavsdk.asyncio import Mavsdk  # noqa: F401
    except ImportError:
        return "MAVSDK-Python 4.x not installed: pip install 'mavsdk>=4,<5'"
    if not getattr(mavsdk, "__version__", "0").startswith("4."):
        return f"MAVSDK-Python 4.x needed, found {mavsdk.__version__}"
    return None


class _Lines:
    """The lines a subprocess prints, readable with a timeout."""

    def __init__(self, stream) -> None:
        self.q: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._pump, args=(stream,), daemon=True).start()

    def _pump(self, stream) -> None:
        for line in stream:
            self.q.put(line)

    def expect(self, pattern: str, timeout_s: float = 30.0) -> str:
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.q.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                break
            self.seen.append(line)
            if rx.search(line):
                return line
        raise AssertionError(f"no line matching {pattern!r}; MAVProxy printed:\n{''.join(self.seen[-40:])}")


def _console(mp: subprocess.Popen) -> Callable[[str], None]:
    """Type a command line into MAVProxy's console."""

    def say(cmd: str) -> None:
        assert mp.stdin is not None
        mp.stdin.write(cmd + "\n")
        mp.stdin.flush()

    return say


def _start_mavproxy(port: int, state_dir: Path, modules: str) -> subprocess.Popen:
    """Headless MAVProxy on ``udpin`` ``port`` with these modules, driven through its stdin."""
    return subprocess.Popen(
        [
            sys.executable,
            str(MAVPROXY_SCRIPT),
            f"--master=udpin:127.0.0.1:{port}",
            f"--state-basedir={state_dir}",
            f"--default-modules={modules}",
        ],
        cwd=state_dir,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        bufsize=1,
        env={**os.environ, "MAVLINK20": "1"},
    )


def _stop_mavproxy(mp: subprocess.Popen) -> None:
    """Close its stdin (it exits), kill it if it does not."""
    if mp.stdin is not None:
        mp.stdin.close()
    try:
        mp.wait(10)
    except subprocess.TimeoutExpired:
        mp.kill()
        mp.wait()


@pytest.mark.skipif(_mavproxy_missing() is not None, reason=str(_mavproxy_missing()))
def test_mavproxy_connects_guided_arm_and_param_set(start_sitl, tmp_path: Path) -> None:
    gcs_port, check_port = free_udp_port(), free_udp_port()
    start_sitl(
        "--speedup", "2", "--out", f"udpout:127.0.0.1:{gcs_port}", "--out", f"udpout:127.0.0.1:{check_port}"
    )
    mp = _start_mavproxy(gcs_port, tmp_path, "link,log,wp,rally,fence,param,arm,mode,misc,cmdlong,battery,rc,relay")
    out = _Lines(mp.stdout)

    say = _console(mp)

    try:
        with MavClient(check_port) as check:
            assert check.wait_heartbeat(10) is not None
            out.expect(r"Detected vehicle 1:1|online system 1")
            out.expect(r"Received \d+ parameters")
            say("mode guided")
            out.expect(r"GUIDED>|Mode GUIDED")
            assert (
                check.recv_match("HEARTBEAT", lambda m: m.custom_mode == M.COPTER_MODE_GUIDED, 10) is not None
            )
            say("arm throttle")
            out.expect(r"ARMED|COMPONENT_ARM_DISARM: ACCEPTED")
            assert check.recv_match("HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 10)
            say("param set SIM_PLD_MASS 0.5")
            pv = check.recv_match("PARAM_VALUE", lambda m: m.param_id == "SIM_PLD_MASS", 10)
            assert pv is not None and pv.param_value == pytest.approx(0.5)
            say("param show SIM_PLD_MASS")
            out.expect(r"SIM_PLD_MASS\s+0\.5")
            say("wp list")
            out.expect(r"Requesting 0 waypoints|Saved 0 waypoints|No waypoints", 15)
            say("exit")
    finally:
        _stop_mavproxy(mp)


async def until(gen, cond, timeout_s: float = 30.0):
    """The first item of the async generator ``gen`` that satisfies ``cond`` (dead-man ``timeout_s``)."""

    async def take():
        async for x in gen:
            if cond(x):
                return x

    return await asyncio.wait_for(take(), timeout_s)


@contextlib.asynccontextmanager
async def _mavsdk_telemetry(port: int):
    """MAVSDK (as a ground station) on ``udpin`` ``port``: the telemetry plugin of the first autopilot."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=15.0)
        assert system is not None, "MAVSDK found no autopilot"
        yield TelemetryAsync(system)


@pytest.mark.skipif(_mavsdk_missing() is not None, reason=str(_mavsdk_missing()))
def test_mavsdk_reads_position_velocity_attitude(start_sitl) -> None:
    sdk_port, ctl_port = free_udp_port(), free_udp_port()
    start_sitl(
        "--speedup", "4", "--out", f"udpout:127.0.0.1:{sdk_port}", "--out", f"udpout:127.0.0.1:{ctl_port}"
    )

    async def first(gen, timeout_s: float = 10.0):
        async def take():
            async for x in gen:
                return x

        return await asyncio.wait_for(take(), timeout_s)

    async def run() -> None:
        async with _mavsdk_telemetry(sdk_port) as tel:
            for set_rate in (tel.set_rate_position, tel.set_rate_velocity_ned, tel.set_rate_attitude_euler):
                await set_rate(20.0)
            pos = await first(tel.subscribe_position())
            assert (pos.latitude_deg, pos.longitude_deg) == pytest.approx((-22.0, -47.9), abs=1e-6)
            att = await first(tel.subscribe_attitude_euler())
            assert att.yaw_deg == pytest.approx(-28.6479, abs=0.01)  # initial yaw 0.5 rad in the z-up frame
            with MavClient(ctl_port) as ctl:
                assert ctl.wait_heartbeat(10) is not None
                assert (ctl.set_mode(M.COPTER_MODE_GUIDED), ctl.arm(), ctl.takeoff(10.0)) == (ACCEPTED,) * 3
                vel = await until(tel.subscribe_velocity_ned(), lambda v: v.down_m_s < -1.0)
                assert abs(vel.north_m_s) < 0.1 and abs(vel.east_m_s) < 0.1
                pos = await until(tel.subscribe_position(), lambda p: p.relative_altitude_m > 9.5)
                assert pos.relative_altitude_m < 10.5

    asyncio.run(run())


@pytest.mark.skipif(_mavsdk_missing() is not None, reason=str(_mavsdk_missing()))
def test_mavsdk_gets_telemetry_battery_and_health_without_asking(start_sitl) -> None:
    """The default stream rates (SRn_): MAVSDK calls no set_rate_* and still gets position, attitude, a battery
    that is not NaN and a health that says armable, with a global position; the vehicle then flies for it."""
    sdk_port, ctl_port = free_udp_port(), free_udp_port()
    start_sitl(
        "--speedup", "4", "--out", f"udpout:127.0.0.1:{sdk_port}", "--out", f"udpout:127.0.0.1:{ctl_port}"
    )

    async def run() -> None:
        async with _mavsdk_telemetry(sdk_port) as tel:
            pos = await until(tel.subscribe_position(), lambda p: True)
            assert (pos.latitude_deg, pos.longitude_deg) == pytest.approx((-22.0, -47.9), abs=1e-6)
            att = await until(tel.subscribe_attitude_euler(), lambda a: True)
            assert att.yaw_deg == pytest.approx(-28.6479, abs=0.01)
            bat = await until(tel.subscribe_battery(), lambda b: True)
            assert bat.voltage_v == pytest.approx(16.8, abs=0.1) and bat.remaining_percent == pytest.approx(100.0)
            health = await until(tel.subscribe_health(), lambda h: h.is_armable and h.is_global_position_ok)
            assert health.is_local_position_ok and health.is_gyrometer_calibration_ok
            gps = await until(tel.subscribe_gps_info(), lambda g: True)
            assert gps.num_satellites > 0 and gps.fix_type.name == "FIX_3D"
            with MavClient(ctl_port) as ctl:
                assert ctl.wait_heartbeat(10) is not None
                assert (ctl.set_mode(M.COPTER_MODE_GUIDED), ctl.arm(), ctl.takeoff(5.0)) == (ACCEPTED,) * 3
                pos = await until(tel.subscribe_position(), lambda p: p.relative_altitude_m > 4.5)
                assert pos.relative_altitude_m < 5.5
                loaded = await until(tel.subscribe_battery(), lambda b: b.voltage_v < 16.6)
                assert math.isfinite(loaded.voltage_v) and loaded.remaining_percent <= 100.0

    asyncio.run(run())


@pytest.mark.skipif(_mavproxy_missing() is not None, reason=str(_mavproxy_missing()))
def test_mavproxy_param_list_after_ftp_nak(start_sitl, tmp_path: Path) -> None:
    """MAVProxy with its ftp module (a default one) asks for @PARAM/param.pck first: the NAK sends it straight to
    PARAM_REQUEST_LIST, so the list is complete in about a second instead of after ~12 s of FTP retries;
    ``param show`` then lists every parameter, and a ``param set`` typed at once is applied."""
    from sitl.mav import params as P

    gcs_port, check_port = free_udp_port(), free_udp_port()
    sitl = start_sitl(
        "--speedup", "1", "--out", f"udpout:127.0.0.1:{gcs_port}", "--out", f"udpout:127.0.0.1:{check_port}"
    )
    mp = _start_mavproxy(gcs_port, tmp_path, "link,log,ftp,param,arm,mode,misc,cmdlong,battery")
    out = _Lines(mp.stdout)
    names = {s.name for s in P.PARAMS}
    try:
        out.expect(r"Detected vehicle 1:1|online system 1")
        t_connected = time.monotonic()
        got = out.expect(r"Received \d+ parameters", 60)  # dead-man only: it takes about a second
        list_s = time.monotonic() - t_connected
        assert "(ftp)" not in got and int(re.search(r"\d+", got).group()) == len(names)
        print(f"MAVProxy: parameter list complete {list_s:.2f} s after connecting ({len(names)} parameters)")
        assert mp.stdin is not None
        mp.stdin.write("param set SR1_EXTRA1 10\nparam show *\n")
        mp.stdin.flush()
        shown: set[str] = set()
        while shown != names:  # one "NAME  value" a line (the first one after the prompt)
            line = out.expect(r"\b[A-Z][A-Z0-9_]+\s+-?\d", 20)
            shown.update(n for n in re.findall(r"\b([A-Z][A-Z0-9_]+)\s+-?\d", line) if n in names)
        with MavClient(check_port) as check:
            assert check.wait_heartbeat(10) is not None
            check.send(M.MAVLink_param_request_read_message(1, 1, b"SR1_EXTRA1", -1))
            pv = check.recv_match("PARAM_VALUE", lambda m: m.param_id == "SR1_EXTRA1", 10)
            assert pv is not None and pv.param_value == 10.0
        mp.stdin.write("exit\n")
        mp.stdin.flush()
    finally:
        _stop_mavproxy(mp)
    sitl.terminate()
    summary, _ = sitl.communicate(timeout=10)
    assert "FTP requests refused" in summary


# ------------------------------------------------------------------ the vehicle users fly: goto, missions, AUTO
HOME_LAT_DEG, HOME_LON_DEG = -22.0, -47.9
"""The SITL's default home (SIM_OPOS_LAT/LNG)."""
MISSIONS = sorted((Path(__file__).resolve().parents[1] / "flightcore" / "missions").glob("*.waypoints"))
FLIGHT_TIMEOUT_S = 240.0
"""Wall-clock dead-man of a whole flight (a loaded 2-core machine runs the SITL far slower than --speedup)."""
AGAIN_S = 5.0
"""A MAVProxy command whose effect has not shown after this long (wall) is typed again (a loaded MAVProxy may
still be busy with its parameter download)."""


def _north_east_m(lat_deg: float, lon_deg: float) -> tuple[float, float]:
    from flightcore.frames import latlon_to_ne

    return latlon_to_ne(lat_deg, lon_deg, HOME_LAT_DEG, HOME_LON_DEG)


def _nav_items(path: Path) -> tuple[list[int], int, tuple[float, float]]:
    """(the indices of the navigation items, the number of items, where it lands: north, east of home, m) of a
    QGC WPL 110 file whose last navigation item is a NAV_LAND (at the last position given before it if it has
    none)."""
    rows = [line.split("\t") for line in path.read_text().splitlines()[1:] if line.strip()]
    nav = {M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_LOITER_TURNS,
           M.MAV_CMD_NAV_LOITER_TIME, M.MAV_CMD_NAV_RETURN_TO_LAUNCH}  # fmt: skip
    nav_rows = [r for r in rows[1:] if int(r[3]) in nav]
    assert int(nav_rows[-1][3]) == M.MAV_CMD_NAV_LAND
    placed = [r for r in nav_rows if (float(r[8]), float(r[9])) != (0.0, 0.0)]
    return [int(r[0]) for r in nav_rows], len(rows), _north_east_m(float(placed[-1][8]), float(placed[-1][9]))


class _Watch:
    """A pymavlink client on its own SITL link that keeps what a test checks: MISSION_ITEM_REACHED, MISSION_CURRENT,
    positions, arming."""

    def __init__(self, client: MavClient) -> None:
        self.c = client
        self.reached: list[int] = []
        self.current: list[int] = []
        self.armed_seen = False
        self.armed = False
        self.max_speed_m_s = 0.0
        self.pos: Any = None
        self.mode: int | None = None

    def pump(self, timeout_s: float = 0.2) -> None:
        for m in self.c.poll(timeout_s):
            t = m.get_type()
            if t == "MISSION_ITEM_REACHED" and (not self.reached or self.reached[-1] != m.seq):
                self.reached.append(m.seq)
            elif t == "MISSION_CURRENT" and (not self.current or self.current[-1] != m.seq):
                self.current.append(m.seq)
            elif t == "HEARTBEAT" and m.get_srcComponent() == 1:
                self.mode = m.custom_mode
                self.armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
                self.armed_seen |= self.armed
            elif t == "GLOBAL_POSITION_INT":
                self.pos = m
                self.max_speed_m_s = max(self.max_speed_m_s, math.hypot(m.vx, m.vy) / 100.0)

    def until(self, cond, what: str, timeout_s: float = FLIGHT_TIMEOUT_S, again=None) -> None:
        """Pump until ``cond()``; ``again()`` (a command typed again, as a user would) every ``AGAIN_S`` meanwhile."""
        deadline = time.monotonic() + timeout_s
        next_again = time.monotonic() + AGAIN_S
        while not cond():
            assert time.monotonic() < deadline, f"timed out waiting for {what}; reached {self.reached}"
            if again is not None and time.monotonic() > next_again:
                again()
                next_again = time.monotonic() + AGAIN_S
            self.pump()


@pytest.mark.skipif(_mavproxy_missing() is not None, reason=str(_mavproxy_missing()))
@pytest.mark.parametrize("mission", MISSIONS, ids=lambda p: p.name)
def test_mavproxy_flies_each_shipped_mission_in_auto(start_sitl, tmp_path: Path, mission: Path) -> None:
    """As a MAVProxy user flies ArduCopter: ``wp load FILE``, ``mode guided``, ``arm throttle``, ``takeoff 10``,
    ``mode auto``; the vehicle reaches every navigation item (MISSION_ITEM_REACHED each, in order), lands on the
    mission's NAV_LAND (where the mission last placed it) and disarms."""
    gcs_port, check_port = free_udp_port(), free_udp_port()
    start_sitl("--speedup", "10", "--out", f"udpout:127.0.0.1:{gcs_port}", "--out", f"udpout:127.0.0.1:{check_port}")
    nav, count, land_ne = _nav_items(mission)
    mp = _start_mavproxy(gcs_port, tmp_path, "link,wp,param,arm,mode,misc,cmdlong")
    out = _Lines(mp.stdout)

    say = _console(mp)

    try:
        with MavClient(check_port) as check:
            assert check.wait_heartbeat(10) is not None
            w = _Watch(check)
            out.expect(r"Detected vehicle 1:1|online system 1")
            say(f"wp load {mission}")
            out.expect(rf"Loaded {count} waypoints in", 60)  # the last item sent

            def stored() -> bool:
                check.send(M.MAVLink_mission_request_list_message(1, 1, 0))
                got = check.recv_match("MISSION_COUNT", timeout_s=2)
                return got is not None and got.count == count

            w.until(stored, "the mission stored", 30)
            steps = (("mode guided", lambda: w.mode == M.COPTER_MODE_GUIDED, "GUIDED"),
                     ("arm throttle", lambda: w.armed, "armed"),
                     ("takeoff 10", lambda: w.pos is not None and w.pos.relative_alt > 9500, "10 m up"),
                     ("mode auto", lambda: w.mode == M.COPTER_MODE_AUTO, "AUTO"))  # fmt: skip
            for cmd, done, what in steps:
                say(cmd)
                w.until(done, what, again=lambda cmd=cmd: say(cmd))
            w.until(lambda: w.armed_seen and not w.armed, "the landing and disarm")
            say("exit")
    finally:
        _stop_mavproxy(mp)
    assert [s for s in w.reached if s in nav] == nav, (w.reached, nav)
    assert w.current[-1] == nav[-1] and w.reached == sorted(w.reached)
    north, east = _north_east_m(w.pos.lat / 1e7, w.pos.lon / 1e7)
    assert math.dist((north, east), land_ne) < 1.0 and abs(w.pos.relative_alt) < 200, (north, east, w.pos)


@pytest.mark.skipif(_mavsdk_missing() is not None, reason=str(_mavsdk_missing()))
def test_mavsdk_goto_location_flies_there_at_wpnav_speed(start_sitl) -> None:
    """MAVSDK's ``action.goto_location`` (GUIDED, then MAV_CMD_DO_REPOSITION in COMMAND_INT, altitude above mean
    sea level) takes the vehicle 30 m north and 2 m up; WPNAV_SPEED (set to 3 m/s) bounds the move."""
    sdk_port, ctl_port = free_udp_port(), free_udp_port()
    start_sitl("--speedup", "5", "--out", f"udpout:127.0.0.1:{sdk_port}", "--out", f"udpout:127.0.0.1:{ctl_port}")
    from flightcore.frames import ne_to_latlon

    lat, lon = ne_to_latlon(30.0, 0.0, HOME_LAT_DEG, HOME_LON_DEG)

    async def run() -> None:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{sdk_port}")
            system = await sdk.first_autopilot(timeout_s=15.0)
            assert system is not None
            action, tel = ActionAsync(system), TelemetryAsync(system)
            with MavClient(ctl_port) as ctl:
                assert ctl.wait_heartbeat(10) is not None
                assert ctl.param_set("WPNAV_SPEED", 300.0).param_value == 300.0
                await until(tel.subscribe_health(), lambda h: h.is_armable)
                await action.set_takeoff_altitude(10.0)
                await action.arm()
                await action.takeoff()
                await until(tel.subscribe_position(), lambda p: p.relative_altitude_m > 9.5, 60)
                await action.goto_location(lat, lon, 12.0, float("nan"))  # home is at 0 m above sea level
                w = _Watch(ctl)
                w.until(lambda: w.pos is not None and abs(_north_east_m(w.pos.lat / 1e7, w.pos.lon / 1e7)[0] - 30.0)
                        < 0.3 and abs(w.pos.relative_alt - 12000) < 300, "the vehicle over the goto point")  # fmt: skip
                assert 2.0 < w.max_speed_m_s <= 3.0 * 1.05, w.max_speed_m_s
                assert ctl.latest["HEARTBEAT"].custom_mode == M.COPTER_MODE_GUIDED

    asyncio.run(run())


@pytest.mark.skipif(_mavsdk_missing() is not None, reason=str(_mavsdk_missing()))
def test_mavsdk_uploads_and_starts_a_mission_then_returns_to_launch(start_sitl) -> None:
    """MAVSDK's mission plugin: an upload (ArduPilot keeps item 0 as home, so the plan starts with a dummy item at
    home, as ArduPilot users of MAVSDK do), take-off, ``start_mission`` (AUTO): both waypoints reached
    (MISSION_ITEM_REACHED, and MAVSDK's progress says finished); then ``return_to_launch``: RTL lands at home and
    disarms."""
    sdk_port, ctl_port = free_udp_port(), free_udp_port()
    start_sitl("--speedup", "5", "--out", f"udpout:127.0.0.1:{sdk_port}", "--out", f"udpout:127.0.0.1:{ctl_port}")
    from flightcore.frames import ne_to_latlon

    a, b = ne_to_latlon(20.0, 0.0, HOME_LAT_DEG, HOME_LON_DEG), ne_to_latlon(20.0, 15.0, HOME_LAT_DEG, HOME_LON_DEG)

    async def run() -> None:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        def item(lat_lon: tuple[float, float], alt_m: float, speed: float | None = None) -> MissionItem:
            return MissionItem(latitude_deg=lat_lon[0], longitude_deg=lat_lon[1], relative_altitude_m=alt_m,
                               speed_m_s=speed, is_fly_through=False, acceptance_radius_m=1.0)  # fmt: skip

        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{sdk_port}")
            system = await sdk.first_autopilot(timeout_s=15.0)
            assert system is not None
            action, mission, tel = ActionAsync(system), MissionAsync(system), TelemetryAsync(system)
            with MavClient(ctl_port) as ctl:
                assert ctl.wait_heartbeat(10) is not None
                for name, value in (("LAND_SPEED", 150.0), ("RTL_ALT", 1200.0), ("RTL_LOIT_TIME", 1000.0)):
                    assert ctl.param_set(name, value).param_value == value
                w = _Watch(ctl)
                plan = MissionPlan([item((HOME_LAT_DEG, HOME_LON_DEG), 10.0), item(a, 10.0, speed=4.0), item(b, 12.0)])
                await mission.upload_mission(plan)
                await until(tel.subscribe_health(), lambda h: h.is_armable)
                await action.set_takeoff_altitude(10.0)
                await action.arm()
                await action.takeoff()
                await until(tel.subscribe_position(), lambda p: p.relative_altitude_m > 9.5, 60)
                await mission.start_mission()
                await until(mission.subscribe_mission_progress(), lambda p: p.current == p.total, FLIGHT_TIMEOUT_S)
                assert await mission.is_mission_finished()
                w.until(lambda: 3 in w.reached, "MISSION_ITEM_REACHED of the last waypoint")
                north, east = _north_east_m(w.pos.lat / 1e7, w.pos.lon / 1e7)
                assert math.hypot(north - 20.0, east - 15.0) < 1.0 and abs(w.pos.relative_alt - 12000) < 500
                await action.return_to_launch()
                w.until(lambda: not w.armed and w.armed_seen, "RTL's landing and disarm")
                north, east = _north_east_m(w.pos.lat / 1e7, w.pos.lon / 1e7)
                assert math.hypot(north, east) < 1.0 and abs(w.pos.relative_alt) < 200
            assert w.reached[:3] == [1, 2, 3], w.reached  # waypoint A, its DO_CHANGE_SPEED, waypoint B

    asyncio.run(run())
