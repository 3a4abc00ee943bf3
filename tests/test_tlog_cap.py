"""The SITL's tlog is size-capped like its other logs: whole records only, at most ``keep`` files."""

from __future__ import annotations

from pathlib import Path

from flightcore.rotlog import LogCap, log_files
from sitl.mav.links import TLOG_STAMP, TLog

PACKET = bytes(range(20))
RECORD = TLOG_STAMP.size + len(PACKET)


def test_tlog_rotates_in_whole_records_and_keeps_at_most_keep_files(tmp_path: Path) -> None:
    path = tmp_path / "sitl.tlog"
    cap = LogCap(max_mb=0.002, keep=3)  # 2 kB per file
    log = TLog(str(path), lambda: 1_700_000_000_000_000, cap)
    n = 1000  # 28 kB: many rotations
    for _ in range(n):
        log.write(PACKET)
    log.close()
    files = log_files(path)
    assert len(files) == 3 and files[-1] == path
    sizes = [f.stat().st_size for f in files]
    assert all(s % RECORD == 0 and 0 < s <= cap.max_bytes for s in sizes)  # whole records, under the cap
    data = path.read_bytes()
    assert data[-len(PACKET):] == PACKET  # the newest record is there
    assert sum(sizes) < n * RECORD  # the oldest went
