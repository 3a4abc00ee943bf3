"""Shared test setup: MAVLink 2 for pymavlink, free loopback ports, and SITL subprocesses."""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"  # before anything imports pymavlink

import socket  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
from collections.abc import Callable, Iterator  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
STOP_TIMEOUT_S = 10.0
SHORT_MISSION = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t-22.0\t-47.9\t0.0\t1
1\t0\t1\t22\t0\t0\t0\t0\t0\t0\t-3\t1
2\t0\t1\t16\t2\t0\t0\t0\t0\t0\t-3\t1
3\t0\t1\t21\t0\t0\t0\t0\t0\t0\t0\t1
"""
"""Take off to 3 m, hold 2 s, land."""


def free_udp_port() -> int:
    """A loopback UDP port nobody is bound to right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def sitl_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "sitl", *args]


@pytest.fixture
def start_sitl() -> Iterator[Callable[..., subprocess.Popen]]:
    """Start ``python -m sitl ARGS`` (stdout/stderr piped); every process is stopped at teardown."""
    procs: list[subprocess.Popen] = []

    def start(*args: str) -> subprocess.Popen:
        p = subprocess.Popen(
            sitl_command(*args),
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "MAVLINK20": "1"},
        )
        procs.append(p)
        return p

    yield start
    for p in procs:
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for f in (p.stdout, p.stderr):
            if f is not None:
                f.close()


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels() -> None:
    """Compile the numba kernels (or load them from their cache) once, here, before any test starts a SITL or
    companion process: in a fresh clone each of those would otherwise compile them itself (about 10 CPU
    seconds) while the test waits for its first heartbeat (``make`` has compiled them at set-up; this loads
    them, or compiles what a source edit since has invalidated)."""
    from mission.precompile import compile_kernels

    compile_kernels()
