"""Interop with clients nobody here wrote: MAVProxy (headless, driven through stdin) and MAVSDK-Python 4.x.

These need ``pip install --no-deps mavproxy`` (+ pyserial defusedxml) and ``pip install 'mavsdk>=4,<5'``;
the tests skip, saying so, when they are missing. Nothing is installed at test time.
"""

from __future__ import annotations

import asyncio
import importlib.util
import os
import queue
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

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


@pytest.mark.skipif(_mavproxy_missing() is not None, reason=str(_mavproxy_missing()))
def test_mavproxy_connects_guided_arm_and_param_set(start_sitl, tmp_path: Path) -> None:
    gcs_port, check_port = free_udp_port(), free_udp_port()
    start_sitl(
        "--speedup", "2", "--out", f"udpout:127.0.0.1:{gcs_port}", "--out", f"udpout:127.0.0.1:{check_port}"
    )
    mp = subprocess.Popen(
        [
            sys.executable,
            str(MAVPROXY_SCRIPT),
            f"--master=udpin:127.0.0.1:{gcs_port}",
            f"--state-basedir={tmp_path}",
            "--default-modules=link,log,wp,rally,fence,param,arm,mode,misc,cmdlong,battery,rc,relay",
        ],
        cwd=tmp_path,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        bufsize=1,
        env={**os.environ, "MAVLINK20": "1"},
    )
    out = _Lines(mp.stdout)

    def say(cmd: str) -> None:
        assert mp.stdin is not None
        mp.stdin.write(cmd + "\n")
        mp.stdin.flush()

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
        if mp.stdin is not None:
            mp.stdin.close()
        try:
            mp.wait(10)
        except subprocess.TimeoutExpired:
            mp.kill()
            mp.wait()


@pytest.mark.skipif(_mavsdk_missing() is not None, reason=str(_mavsdk_missing()))
def test_mavsdk_reads_position_velocity_attitude(start_sitl) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    sdk_port, ctl_port = free_udp_port(), free_udp_port()
    start_sitl(
        "--speedup", "4", "--out", f"udpout:127.0.0.1:{sdk_port}", "--out", f"udpout:127.0.0.1:{ctl_port}"
    )

    async def first(gen, timeout_s: float = 10.0):
        async def take():
            async for x in gen:
                return x

        return await asyncio.wait_for(take(), timeout_s)

    async def until(gen, cond, timeout_s: float = 20.0):
        async def take():
            async for x in gen:
                if cond(x):
                    return x

        return await asyncio.wait_for(take(), timeout_s)

    async def run() -> None:
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{sdk_port}")
            system = await sdk.first_autopilot(timeout_s=15.0)
            assert system is not None, "MAVSDK found no autopilot"
            tel = TelemetryAsync(system)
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
