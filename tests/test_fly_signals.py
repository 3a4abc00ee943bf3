"""``mission fly`` stopped by SIGTERM or SIGINT stops its SITL and companion processes first (no orphans)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT

DEADMAN_S = 300.0
"""Only a dead-man for a hung process; nothing asserts a duration."""
POLL_S = 0.2


def _children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(c) for c in text.split()]


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _as_from_a_terminal() -> None:
    """The child's SIGINT and SIGTERM at their defaults, as a command typed in a terminal has them: a test run
    started in the background by a non-interactive shell inherits SIGINT ignored, which Python then keeps."""
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, signal.SIG_DFL)


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 128 + signal.SIGTERM), (signal.SIGINT, 130)])
def test_fly_stops_its_children_on_a_signal(tmp_path: Path, sig: int, code: int) -> None:
    p = subprocess.Popen(
        [sys.executable, "-m", "mission", "fly", "--attenuation", "off", "--seeds", "1", "--quiet",
         "--runs-dir", str(tmp_path / "runs")],
        cwd=ROOT, env={**os.environ, "MAVLINK20": "1"}, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=_as_from_a_terminal,
    )
    try:
        t0 = time.monotonic()
        kids: list[int] = []
        while len(kids) < 2:  # the SITL and the companion are up
            assert p.poll() is None, p.communicate()[1][-2000:]
            assert time.monotonic() - t0 < DEADMAN_S, "dead-man: no SITL/companion started"
            time.sleep(POLL_S)
            kids = _children(p.pid)
        p.send_signal(sig)
        _, err = p.communicate(timeout=DEADMAN_S)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == code, err[-2000:]
    assert not [k for k in kids if _alive(k)], "children left running"


def test_a_signal_while_processes_start_is_raised_once_they_are_known() -> None:
    """``signals_deferred``: the SIGINT that comes while a flight starts its processes is held, then raised."""
    from mission.fly import signals_deferred

    reached_end = False
    # Python's own SIGINT handler, whatever this process inherited (ignored, when started in the background)
    inherited = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt), signals_deferred():
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):  # the interpreter runs handlers between bytecodes: ours only records it
                pass
            reached_end = True
        assert reached_end
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, inherited)
