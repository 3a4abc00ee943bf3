"""Process faults: the process that streams GUIDED targets is SIGKILLed in flight.

A real SITL process (``--speedup``) and a pymavlink 'companion' in its own process: the companion takes off,
streams position + velocity + acceleration targets every frame (a cruise north with a small vertical
oscillation, like an attenuation law's corrections), and is killed. The SITL's GUID_TIMEOUT stops the vehicle
(velocity and acceleration of the last target dropped, position kept) and PLD_FS_GUID_TIME lands it. The SITL's
truth log is the evidence; a watcher on a second link sees the STATUSTEXTs and the disarm.

GUID_TIMEOUT is set short, as a companion that streams every frame should set it: the last target's velocity
and acceleration are propagated until then (ArduCopter does the same), so with the default 3 s a law's vertical
acceleration correction (up to 5 m/s^2 in a gust) takes the vehicle metres away before it stops.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, free_udp_port

from flightcore.wire import mavlink as M
from labtools.client import MavClient
from sitl.mav.ramp import SHAPE_ACCEL_XY_M_S2

SPEEDUP = "10"
ALT_M = 5.0
SPEED_M_S = 1.0
GUID_TIMEOUT_S = 0.2
FS_TIME_S = 3.0
WAVE_M = 0.1
WAVE_RAD_S = 2 * 3.141592653589793
"""The vertical oscillation: 0.1 m at 1 Hz (0.63 m/s, 3.9 m/s^2 peaks)."""
LAND_SPEED_CM_S = 200.0
STREAM_S = 3.0
"""Simulation time the companion streams before it says so (and is killed)."""
RAMP_S = 1.0
"""The cruise speed is reached smoothly, over this long (a half-cosine acceleration)."""
HOLD_ALT_ERROR_M = 0.5
MAX_OVERSHOOT_M = 0.2
FRAME_S = 0.01
STILL_M = 1e-6
"""A held target that moves less than this in a frame stands still."""
READY = "STREAMING"
FLIGHT_WALL_TIMEOUT_S = 40.0
COMPANION = f"""
import math
from flightcore.wire import mavlink as M
from labtools.client import MASK_POS_VEL_ACC, MavClient

c = MavClient({{port}})
assert c.wait_heartbeat(10) is not None
for name, value in (("GUID_TIMEOUT", {GUID_TIMEOUT_S}), ("PLD_FS_GUID_TIME", {FS_TIME_S}),
                    ("LAND_SPEED", {LAND_SPEED_CM_S})):
    assert abs(c.param_set(name, value).param_value - value) < 1e-6, name
for mid in (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, M.MAVLINK_MSG_ID_SYSTEM_TIME):
    assert c.set_message_interval(mid, 100) == 0
assert (c.set_mode(M.COPTER_MODE_GUIDED), c.arm(), c.takeoff({ALT_M})) == (0, 0, 0)
assert c.recv_match("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_IN_AIR, 30) is not None
t0 = None
for frame_ms, _msgs in c.frames(5.0):
    t0 = frame_ms if t0 is None else t0
    t = (frame_ms - t0) / 1000.0
    r = min(t, {RAMP_S})
    x = {SPEED_M_S} / 2 * (r - {RAMP_S} / math.pi * math.sin(math.pi * r / {RAMP_S})) + {SPEED_M_S} * (t - r)
    vx = {SPEED_M_S} / 2 * (1 - math.cos(math.pi * r / {RAMP_S}))
    ax = {SPEED_M_S} / 2 * math.pi / {RAMP_S} * math.sin(math.pi * r / {RAMP_S}) if t < {RAMP_S} else 0.0
    s, w = math.sin({WAVE_RAD_S} * t), math.cos({WAVE_RAD_S} * t)
    c.position_target(frame_ms, MASK_POS_VEL_ACC, (x, 0.0, -{ALT_M} - {WAVE_M} * s),
                      (vx, 0.0, -{WAVE_M} * {WAVE_RAD_S} * w), (ax, 0.0, {WAVE_M} * {WAVE_RAD_S} ** 2 * s))
    if t >= {STREAM_S}:
        print("{READY}", flush=True)  # and on streaming until killed
"""


def _truth(path: Path) -> dict[str, np.ndarray]:
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    data = np.loadtxt(lines[1:], delimiter=",", ndmin=2)
    return {k: data[:, i] for i, k in enumerate(header)}


def test_companion_killed_in_flight_hold_then_land(start_sitl, tmp_path: Path) -> None:
    port, watch_port = free_udp_port(), free_udp_port()
    truth = tmp_path / "truth.csv"
    sitl = start_sitl(
        "--speedup", SPEEDUP, "--out", f"udpout:127.0.0.1:{port}", "--out", f"udpout:127.0.0.1:{watch_port}",
        "--truth-log", str(truth),
    )  # fmt: skip
    texts: list[str] = []
    with MavClient(watch_port) as watch:
        assert watch.wait_heartbeat(10) is not None
        comp = subprocess.Popen(
            [sys.executable, "-c", COMPANION.format(port=port)],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "MAVLINK20": "1", "OPENBLAS_NUM_THREADS": "1"},
        )
        try:
            line = comp.stdout.readline() if comp.stdout is not None else ""
            if line.strip() != READY:
                comp.wait(10)
                pytest.fail(f"the companion did not stream: {line!r} {comp.stderr.read() if comp.stderr else ''}")
            os.kill(comp.pid, signal.SIGKILL)
            assert comp.wait(10) == -signal.SIGKILL
        finally:
            if comp.poll() is None:
                comp.kill()
                comp.wait()
            for f in (comp.stdout, comp.stderr):
                if f is not None:
                    f.close()
        deadline = time.monotonic() + FLIGHT_WALL_TIMEOUT_S
        disarmed = None
        while disarmed is None and time.monotonic() < deadline:
            for m in watch.poll(0.2):
                if m.get_type() == "STATUSTEXT":
                    texts.append(m.text)
                elif (
                    m.get_type() == "HEARTBEAT"
                    and "Land complete" in texts
                    and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
                ):
                    disarmed = m
        assert disarmed is not None, f"never disarmed; STATUSTEXTs {texts}"
        assert disarmed.custom_mode == M.COPTER_MODE_LAND
    sitl.send_signal(signal.SIGTERM)
    out, _ = sitl.communicate(timeout=10)
    assert sitl.returncode == 0
    assert "failsafe LAND 1" in out and "rejected targets 0" in out, out
    assert f"Guided: no target for {GUID_TIMEOUT_S:g} s, stopping" in texts, texts
    assert f"Failsafe: no GUIDED target for {FS_TIME_S:g} s, LAND" in texts, texts
    assert "Land complete" in texts and "Disarming motors" in texts, texts

    tr = _truth(truth)
    t, z, tgt_x, mode = tr["t_s"], tr["z"], tr["tgt_x"], tr["mode"]
    guided = mode == M.COPTER_MODE_GUIDED
    # the held target moves north at 1 m/s while targets come (give or take the real-time jitter of their
    # arrival) and for GUID_TIMEOUT after the last one, exactly; then it brakes (a half-cosine speed ramp at
    # SHAPE_ACCEL_XY_M_S2) and stands still until LAND
    i_land = int(np.flatnonzero(mode == M.COPTER_MODE_LAND)[0])
    assert np.all(guided[:i_land]) and np.all(mode[i_land:] == M.COPTER_MODE_LAND)
    step = np.diff(tgt_x[:i_land])
    cruise = np.abs(step - SPEED_M_S * FRAME_S) < STILL_M
    # coasting (no target) is the last run of at least GUID_TIMEOUT of exact cruise steps, less the two frames
    # the last target's arrival can blur; a brake step can pass for a cruise step on its own (the brake starts
    # from the vehicle's speed, which crosses the cruise speed), so the run, not the last cruise step, ends it
    edges = np.flatnonzero(np.diff(np.concatenate(([0], cruise.astype(np.int8), [0]))))
    runs = edges.reshape(-1, 2)
    coast = runs[runs[:, 1] - runs[:, 0] >= round(GUID_TIMEOUT_S / FRAME_S) - 2]
    assert len(coast) > 0, "no coasting after the last target"
    i_brake = int(coast[-1, 1])  # the brake began in (t[i_brake], t[i_brake + 1]]
    t_last = t[i_brake + 1] - GUID_TIMEOUT_S
    assert t[i_land] - t_last == pytest.approx(FS_TIME_S, abs=2 * FRAME_S)
    brake_s = math.pi * SPEED_M_S / (2 * SHAPE_ACCEL_XY_M_S2)
    still = (t > t[i_brake] + brake_s + FRAME_S) & (t < t[i_land])
    assert still.sum() > 100 and np.ptp(tgt_x[still]) < STILL_M
    stop_m = tgt_x[still][0] - tgt_x[i_brake]
    assert stop_m == pytest.approx(SPEED_M_S * brake_s / 2, abs=2 * SPEED_M_S * FRAME_S)
    hold = (t >= t_last) & (t < t[i_land])
    alt_error = np.abs(z[hold] - ALT_M)
    assert hold.sum() > (FS_TIME_S - 0.1) / FRAME_S and alt_error.max() < HOLD_ALT_ERROR_M, alt_error.max()
    overshoot = np.max(tr["x"][hold]) - tgt_x[still][0]
    assert overshoot < MAX_OVERSHOOT_M
    # LAND: down at LAND_SPEED to the ground, where the physics (and the truth log) stops
    assert z[-1] < 0.06 and tr["armed"][-1] == 1
    descent = (t > t[i_land] + 1.0) & (z > 0.5)
    assert np.median(np.diff(z[descent])) / FRAME_S == pytest.approx(-LAND_SPEED_CM_S / 100, rel=0.1)
    print(f"hold: {hold.sum() * FRAME_S:.2f} s, max altitude error {alt_error.max() * 100:.1f} cm, stop in "
          f"{stop_m:.3f} m, overshoot {overshoot * 100:.1f} cm; LAND {t[i_land] - t_last:.3f} s after the last target")
