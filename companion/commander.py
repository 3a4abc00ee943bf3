"""Is the companion the only one commanding? Its recent targets against the target the autopilot reports.

ArduCopter streams POSITION_TARGET_LOCAL_NED in GUIDED: the target it holds. While the companion flies the
mission, that target is one the companion sent within the last ``window_s`` (the autopilot may have
propagated it with its velocity and acceleration since, hence ``tolerance_m``). A reported target far from
every recent one, ``reports`` times in a row, was sent by someone else: another ground station or script is
commanding the vehicle (ArduCopter obeys any system by default). Pure: positions in the world frame and
autopilot times are passed in.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from flightcore.records import Vec3
from flightcore.units import MS_PER_S

MAX_REMEMBERED = 1000
"""Targets kept at most (10 s at 100 Hz): the window is far shorter, this bounds the memory."""


@dataclass(frozen=True)
class CommanderParams:
    tolerance_m: float = 2.0
    """A reported target within this of a recent one of ours (plus its velocity times its age) is ours (0: the
    check is off). The shipped missions move under 3 m/s, a foreign target that matters is metres away."""
    window_s: float = 1.0
    """Autopilot time over which our targets count as recent."""
    reports: int = 3
    """Foreign reports among the last ``2 reports - 1`` before the companion acts: a report racing our latest
    target is not one, and a commander whose targets interleave with ours (the autopilot reports whichever came
    last) is seen even when ours win some reports."""


def _dist(a: Vec3, b: Vec3) -> float:
    return math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2)


class ForeignTargetWatch:
    """Our recent targets (``sent``) and the autopilot's reports of the held one (``reported``)."""

    def __init__(self, params: CommanderParams) -> None:
        self.p = params
        self.recent: deque[tuple[int, Vec3, float]] = deque(maxlen=MAX_REMEMBERED)
        """(autopilot ms, position, speed) of each target sent."""
        self._latest: deque[bool] = deque(maxlen=2 * params.reports - 1)
        """Whether each of the latest ``2 reports - 1`` reports was foreign."""
        self.foreign_reports = 0
        self.tripped: str | None = None

    @property
    def strikes(self) -> int:
        """Foreign reports among the latest ``2 reports - 1``."""
        return sum(self._latest)

    def sent(self, ms: int, pos_m: Vec3, speed_m_s: float) -> None:
        """A target (or hold) for frame ``ms`` went out."""
        self.recent.append((ms, pos_m, speed_m_s))

    def reported(self, ms: int, pos_m: Vec3) -> str | None:
        """The autopilot reports holding ``pos_m`` at ``ms``: why it is not ours, the first time that is sure."""
        if self.p.tolerance_m <= 0.0 or self.tripped is not None or not self.recent:
            return None
        oldest = ms - self.p.window_s * MS_PER_S
        if ms < self.recent[0][0] or self.recent[-1][0] < oldest:
            self._latest.clear()
            return None  # before our first target (the take-off), or we sent none lately: nothing to compare
        best = math.inf
        for t_ms, pos, speed in reversed(self.recent):
            if t_ms < oldest:
                break
            age_s = max(0.0, (ms - t_ms) / MS_PER_S)
            best = min(best, _dist(pos, pos_m) - speed * age_s)
        foreign = best > self.p.tolerance_m
        self._latest.append(foreign)
        if not foreign:
            return None
        self.foreign_reports += 1
        if self.strikes < self.p.reports:
            return None
        far = "no target of ours" if math.isinf(best) else f"{best:.1f} m from every target we sent"
        self.tripped = (f"the autopilot holds a target we did not send ({far} in the last "
                        f"{self.p.window_s:g} s): another system is commanding the vehicle")
        return self.tripped
