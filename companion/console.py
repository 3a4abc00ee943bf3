"""The companion's terminal output: messages on stderr and the once-a-second status line.

Kept apart from the log (``companion.flightlog``): the console is for a person watching, rewritten in place on a
terminal, and says nothing the log does not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import IO

PROG = "payload-companion"
STATUS_PERIOD_S = 1.0
"""Wall time between two status lines."""


@dataclass(frozen=True)
class StatusLine:
    """What one status line shows (``t_m`` NaN before the mission clock starts)."""

    phase: str
    frames: int
    boot_s: float
    t_m: float
    stage: str
    law: str
    zp_m: float | None
    """The payload estimate (world z), None without an estimate."""
    dev_m: float | None
    """Its deviation from the model's hanging position, None without an estimate."""


class Console:
    """Messages (info only when not ``quiet``) and the status line (``\\r``-rewritten on a terminal)."""

    def __init__(self, stream: IO[str], quiet: bool) -> None:
        self.stream = stream
        self.quiet = quiet
        self._status_s = -math.inf
        self._status_ref: tuple[float, float] | None = None
        """Wall and autopilot boot time (s) of the last status line: the speed factor's reference."""

    def message(self, text: str, level: str = "info") -> None:
        if level == "info" and self.quiet:
            return
        self.clear()
        prefix = f"{PROG}: " if level == "info" else f"{PROG}: {level}: "
        self.stream.write(prefix + text + "\n")
        self.stream.flush()

    def clear(self) -> None:
        """Erase a status line on a terminal before anything else is written."""
        if not self.quiet and self._status_ref is not None and self.stream.isatty():
            self.stream.write("\r\033[K")

    def status_due(self, wall_s: float) -> bool:
        return not self.quiet and wall_s - self._status_s >= STATUS_PERIOD_S

    def status(self, wall_s: float, s: StatusLine) -> None:
        """Write one status line; the speed factor is boot time over wall time since the previous one."""
        self._status_s = wall_s
        speed = math.nan
        if self._status_ref is not None and wall_s > self._status_ref[0]:
            speed = (s.boot_s - self._status_ref[1]) / (wall_s - self._status_ref[0])
        self._status_ref = (wall_s, s.boot_s)
        zp = f"{s.zp_m:+.3f}" if s.zp_m is not None else "-"
        dev = f"{s.dev_m:+.3f}" if s.dev_m is not None else "-"
        if math.isfinite(s.t_m):
            line = (
                f"{s.phase:9s} stage {s.stage:10s} t {s.t_m:7.2f} s  x{speed:5.1f}  law {s.law:8s} "
                f"zp_hat {zp} m  dev_hat {dev} m"
            )
        else:
            line = f"{s.phase:9s} frames {s.frames}  boot {s.boot_s:7.2f} s"
        end = "\r" if self.stream.isatty() else "\n"
        self.stream.write(line + end)
        self.stream.flush()
