"""The truth outputs, for scoring only: a CSV log and an optional MAVLink stream to a separate endpoint.

The CSV has one line per telemetry frame in flight, each written whole with a single ``write`` (a kill never
leaves half a line); ``mission.fly.read_truth`` reads it, so its columns and number formatting are a contract.
The stream sends DEBUG_VECT ``PLDTRU`` (zp, vzp, azp) and NAMED_VALUE_FLOAT ``PLDTEN`` (tension) to its own
link only, never to the companion's.
"""

from __future__ import annotations

import os
from typing import Any

from flightcore.wire import mavlink
from sitl.mav.links import Link
from sitl.state import Truth, VehicleState

TRUTH_COLUMNS = (
    "flight",
    "t_s",
    "x",
    "y",
    "z",
    "vx",
    "vy",
    "vz",
    "phi",
    "theta",
    "psi",
    "zp",
    "vzp",
    "azp",
    "tension",
    "tgt_x",
    "tgt_y",
    "tgt_z",
    "armed",
    "mode",
    "crashed",
)
"""Truth log columns: world frame (x north, y west, z up), SI; t_s is the physics time since takeoff; crashed is 1
on the flight's last line when the crash check disarmed it."""
TRUTH_VECT_NAME = b"PLDTRU"
TRUTH_TENSION_NAME = b"PLDTEN"


class TruthLog:
    """CSV, one whole line per telemetry frame in flight, each with a single write (never truncated)."""

    def __init__(self, path: str) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self.rows = 0
        self._write(",".join(TRUTH_COLUMNS))

    def _write(self, line: str) -> None:
        os.write(self._fd, (line + "\n").encode())

    def record(self, row: list[Any]) -> None:
        self._write(",".join(map(repr, row)))
        self.rows += 1

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def truth_row(flight: int, st: VehicleState, tr: Truth, armed: bool, mode: int, crashed: bool = False) -> list[Any]:
    """One CSV row in ``TRUTH_COLUMNS`` order."""
    return [
        flight,
        st.t_s,
        *st.pos_m,
        *st.vel_m_s,
        *st.att_rad,
        tr.zp_m,
        tr.vzp_m_s,
        tr.azp_m_s2,
        tr.tension_n,
        *st.target_pos_m,
        int(armed),
        mode,
        int(crashed),
    ]


class TruthOutputs:
    """The CSV log and/or the truth stream link (either may be absent)."""

    def __init__(self, log: TruthLog | None, link: Link | None) -> None:
        self.log = log
        self.link = link

    @property
    def active(self) -> bool:
        return self.log is not None or self.link is not None

    def record(
        self, now_us: int, flight: int, st: VehicleState, tr: Truth, armed: bool, mode: int, crashed: bool = False
    ) -> None:
        """The truth of the telemetry frame at boot time ``now_us``."""
        if self.log is not None:
            self.log.record(truth_row(flight, st, tr, armed, mode, crashed))
        link = self.link
        if link is not None:
            link.queue(mavlink.MAVLink_debug_vect_message(TRUTH_VECT_NAME, now_us, tr.zp_m, tr.vzp_m_s, tr.azp_m_s2))
            link.queue(mavlink.MAVLink_named_value_float_message(now_us // 1000, TRUTH_TENSION_NAME, tr.tension_n))
            link.flush()

    def close(self) -> None:
        if self.log is not None:
            self.log.close()
        if self.link is not None:
            self.link.sock.close()
