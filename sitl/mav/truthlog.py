"""The truth outputs, for scoring only: a CSV log and an optional MAVLink stream to a separate endpoint.

The CSV has one line per telemetry frame in flight, each written whole with a single ``write`` (a kill never
leaves half a line); ``mission.flyscore.read_truth`` reads it, so its columns and number formatting are a contract.
It is size-capped (``flightcore.rotlog``, ``--log-max-mb`` / ``--log-keep``): each rotated file ``NAME.1``,
``NAME.2`` ... begins with the column line too, and ``read_truth`` follows them oldest first.
The stream sends DEBUG_VECT ``PLDTRU`` (zp, vzp, azp) and NAMED_VALUE_FLOAT ``PLDTEN`` (tension) to its own
link only, never to the companion's.
"""

from __future__ import annotations

from typing import Any

from flightcore.rotlog import LogCap, RotatingLog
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


TRUTH_HEADER = (",".join(TRUTH_COLUMNS) + "\n").encode()


class TruthLog:
    """CSV, one whole line per telemetry frame in flight, each with a single write (never truncated), rotated
    under ``cap`` (every file starts with the column line); an existing log and its rotated files are replaced."""

    def __init__(self, path: str, cap: LogCap | None = None) -> None:
        self._file = RotatingLog(path, cap or LogCap(), lambda: TRUTH_HEADER)
        self.rows = 0
        self._file.write(TRUTH_HEADER)

    def record(self, row: list[Any]) -> None:
        self._file.write((",".join(map(repr, row)) + "\n").encode())
        self.rows += 1

    def close(self) -> None:
        self._file.close()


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
