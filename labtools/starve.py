"""CPU starvation of a process, for the lab: periodic SIGSTOP/SIGCONT, or busy processes competing for the cores.

``Stopper`` stops a process for ``stop_s`` every ``period_s`` (from when ``armed()`` first says so) in a thread
of the caller; ``BusyLoad`` starts ``n`` processes that spin until stopped. Used by ``bench/bench_supervisor.py``
and ``tests/test_starvation.py`` on the companion: what a companion sharing an overloaded machine goes through.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from collections.abc import Callable

ARM_POLL_S = 0.05
BUSY_CODE = "while True: pass"
STOP_TIMEOUT_S = 10.0


class Stopper:
    """SIGSTOP ``pid`` for ``stop_s`` every ``period_s`` once ``armed()`` is true, until ``stop()`` (which leaves
    it running). ``stops`` counts the SIGSTOPs sent."""

    def __init__(self, pid: int, stop_s: float, period_s: float, armed: Callable[[], bool] = lambda: True) -> None:
        if not 0.0 < stop_s < period_s:
            raise ValueError(f"need 0 < stop_s < period_s, got {stop_s}, {period_s}")
        self.pid, self.stop_s, self.period_s, self.armed = pid, stop_s, period_s, armed
        self.stops = 0
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"stopper-{pid}", daemon=True)
        self._thread.start()

    def _signal(self, sig: int) -> bool:
        try:
            os.kill(self.pid, sig)
        except ProcessLookupError:
            return False
        return True

    def _run(self) -> None:
        while not self._halt.is_set() and not self.armed():
            self._halt.wait(ARM_POLL_S)
        while not self._halt.is_set():
            if not self._signal(signal.SIGSTOP):
                return
            self.stops += 1
            self._halt.wait(self.stop_s)
            if not self._signal(signal.SIGCONT):
                return
            self._halt.wait(self.period_s - self.stop_s)

    def stop(self) -> None:
        self._halt.set()
        self._thread.join()
        self._signal(signal.SIGCONT)


class BusyLoad:
    """``n`` processes spinning on the CPU until ``stop()``."""

    def __init__(self, n: int) -> None:
        self.procs = [subprocess.Popen([sys.executable, "-c", BUSY_CODE]) for _ in range(n)]

    def stop(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.terminate()
        for p in self.procs:
            try:
                p.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
