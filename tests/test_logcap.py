"""Size-capped logs (``flightcore.rotlog``): rotation never tears a line, keeps at most ``keep`` files, keeps the
newest data, and the companion log's continue / grounded logic reads the same from the current file alone.

Pure file tests with tiny caps; ``test_logcap_flight.py`` flies real processes with one.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from companion.failsafe import Takeover
from companion.flight_start import FlightStart
from companion.flight_state import TakeoverSeen
from companion.flightlog import JsonlLog, PreviousRun, log_lines, scan_log
from flightcore.rotlog import NEW_SUFFIX, LogCap, RotatingLog, log_files, part_path, recover
from mission.flyscore import read_companion_log, read_truth
from sitl.mav.truthlog import TRUTH_COLUMNS, TruthLog

HEADER = b"col_a,col_b\n"
CAP = LogCap(max_mb=0.0005, keep=3)  # 500 bytes
LINES = 400


def _line(i: int) -> bytes:
    return f"{i},{'x' * (i % 37)}\n".encode()  # lines of varying length


def _data_lines(files: list[Path]) -> list[bytes]:
    out = []
    for f in files:
        raw = f.read_bytes()
        assert raw.endswith(b"\n") and raw.startswith(HEADER), f  # whole lines, each file starts with the header
        out.extend(raw[len(HEADER):].splitlines(keepends=True))
    return out


def test_rotation_keeps_whole_lines_at_most_keep_files_and_the_newest_data(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    log = RotatingLog(path, CAP, lambda: HEADER)
    log.write(HEADER)
    written: list[bytes] = []
    for i in range(LINES):
        log.write(_line(i))
        written.append(_line(i))
        files = log_files(path)
        assert len(files) <= CAP.keep
        assert all(f.stat().st_size <= CAP.max_bytes for f in files)
        kept = _data_lines(files)
        assert kept == written[len(written) - len(kept):]  # a contiguous run ending with the newest line
    log.close()
    assert log.rotations > CAP.keep and len(log_files(path)) == CAP.keep
    assert [p.name for p in log_files(path)] == ["t.csv.2", "t.csv.1", "t.csv"]
    kept = _data_lines(log_files(path))
    assert len(kept) > CAP.max_bytes // len(_line(LINES))  # more than one file's worth kept


def test_a_line_longer_than_the_cap_is_written_whole(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    log = RotatingLog(path, CAP, lambda: HEADER)
    log.write(HEADER)
    big = b"9," + b"y" * (2 * CAP.max_bytes) + b"\n"
    log.write(_line(1))
    log.write(big)
    log.write(_line(2))
    log.close()
    assert _data_lines(log_files(path)) == [_line(1), big, _line(2)]


def test_keep_one_rotates_in_place(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    log = RotatingLog(path, LogCap(CAP.max_mb, 1), lambda: HEADER)
    log.write(HEADER)
    for i in range(LINES):
        log.write(_line(i))
    log.close()
    assert log_files(path) == [path] and _data_lines([path])[-1] == _line(LINES - 1)


def test_a_new_log_replaces_the_old_one_and_its_rotated_files(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    for _ in range(2):
        log = RotatingLog(path, CAP, lambda: HEADER)
        log.write(HEADER)
        log.close()
        assert log_files(path) == [path] and path.read_bytes() == HEADER
        log = RotatingLog(path, CAP, lambda: HEADER, continue_at=len(HEADER))
        for i in range(LINES):
            log.write(_line(i))
        log.close()
        assert len(log_files(path)) == CAP.keep  # continued: the rotated files are the log's own


def test_recover_finishes_a_rotation_cut_by_a_kill(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    new = path.with_name(path.name + NEW_SUFFIX)
    new.write_bytes(HEADER + _line(7))  # killed after NAME -> NAME.1, before NAME.new -> NAME
    part_path(path, 1).write_bytes(HEADER + _line(6))
    recover(path)
    assert path.read_bytes() == HEADER + _line(7) and not new.exists()
    new.write_bytes(HEADER)  # killed before the renames: NAME is still the current file
    recover(path)
    assert path.read_bytes() == HEADER + _line(7) and not new.exists()


def test_bad_caps_are_refused() -> None:
    for kw in ({"max_mb": 0.0}, {"max_mb": float("nan")}, {"keep": 0}):
        with pytest.raises(ValueError, match="max_mb|keep"):
            LogCap(**kw)  # type: ignore[arg-type]


# ------------------------------------------------------------------ the companion log
START = {"type": "start", "source": "m.waypoints", "pad": "p" * 120}
FLIGHT = {"type": "flight", "mission_t0_ms": 1230}
FRAMES = 300
JCAP = LogCap(max_mb=0.004, keep=3)  # 4 kB: a rotation every ~30 frames


def _frame(ms: int) -> dict:
    return {"type": "frame", "ms": ms, "t": (ms - 1230) / 1000, "phase": "mission", "zp_hat": 0.5, "d_est": 0.1,
            "corr": 0.0, "nis": 1.0, "stage": "hover", "sent": "pos"}


def _fly_log(path: Path, cap: LogCap, frames: int = FRAMES, grounded: bool = False) -> JsonlLog:
    log = JsonlLog(str(path), cap)
    log.write(START)
    if grounded:
        log.write({"type": "grounded", "ms": 900, "reason": "interrupted flight"})
    else:
        log.write(FLIGHT)
    for k in range(frames):
        log.write(_frame(2000 + 10 * k))
        if k % 50 == 0:
            log.write({"type": "event", "ms": 2000 + 10 * k, "t": 0.0, "level": "info", "text": "x" * 40})
    return log


def _previous(path: Path) -> PreviousRun | None:
    return scan_log(path.read_bytes())[1]


def _same_run(a: PreviousRun | None, b: PreviousRun | None) -> None:
    assert a is not None and b is not None
    assert (a.source, a.mission_t0_ms, a.last_frame_ms, a.grounded, a.flew) == (
        b.source, b.mission_t0_ms, b.last_frame_ms, b.grounded, b.flew)


@pytest.mark.parametrize("grounded", [False, True])
def test_the_current_file_alone_describes_the_interrupted_run(tmp_path: Path, grounded: bool) -> None:
    big, small = tmp_path / "big.jsonl", tmp_path / "small.jsonl"
    _fly_log(big, LogCap(), grounded=grounded).close()  # killed: no end record
    log = _fly_log(small, JCAP, grounded=grounded)
    log.close()
    assert log.rotations > JCAP.keep and len(log_files(small)) == JCAP.keep
    for f in log_files(small):
        lines = f.read_bytes().splitlines()
        assert all(isinstance(json.loads(x), dict) for x in lines)  # no torn record in any file
    _same_run(_previous(small), _previous(big))
    first = json.loads(small.read_bytes().splitlines()[0])
    assert first["type"] == "rotated" and first["copied"] == 3  # start, flight or grounded, last frame

    again = JsonlLog(str(small), JCAP)  # a restart continues it, and reads what the unrotated log says
    _same_run(again.previous, JsonlLog(str(big)).previous)
    assert again.previous is not None
    assert again.previous.mission_clock("m.waypoints", 2000 + 10 * FRAMES) == (None if grounded else 1230)
    again.write({"type": "start", "source": "m.waypoints"})
    if grounded:  # the restarted companion refuses to fly again (a grounded record), then its log rotates
        start = FlightStart(None, None, again, resume=False)  # type: ignore[arg-type]  # session unused here
        assert start.take_off(5000, None) == TakeoverSeen(Takeover.GROUNDED)  # type: ignore[arg-type]
    for k in range(FRAMES):
        again.write({"type": "event", "ms": 5000 + k, "t": 0.0, "level": "info", "text": "waiting " * 8}
                    if grounded else _frame(9000 + 10 * k))
    again.write({"type": "end", "exit_code": 4})
    again.close()
    assert again.rotations >= JCAP.keep  # the files with this run's own start and grounded records are gone
    assert len(log_files(small)) == JCAP.keep
    after = _previous(small)
    if grounded:  # the fact outlives the run that ended, across its rotations
        assert after is not None and after.grounded and after.flew
    else:
        assert after is None


def test_readers_follow_the_rotated_files_without_the_copies(tmp_path: Path) -> None:
    big, small = tmp_path / "big.jsonl", tmp_path / "small.jsonl"
    for path, cap in ((big, LogCap()), (small, LogCap(JCAP.max_mb, 1000))):  # keep them all
        log = _fly_log(path, cap)
        log.write({"type": "end", "exit_code": 0})
        log.close()
    assert len(log_files(small)) > 5
    assert list(log_lines(small)) == big.read_bytes().splitlines(keepends=True)
    a, b = read_companion_log(small), read_companion_log(big)
    assert np.array_equal(a["ms"], b["ms"]) and a["flight"] == b["flight"] and a["end"] == b["end"]


def test_readers_of_a_log_that_lost_its_oldest_files(tmp_path: Path) -> None:
    path = tmp_path / "c.jsonl"
    log = _fly_log(path, JCAP)
    log.close()
    clog = read_companion_log(path)  # the oldest file kept begins with the copies: start and flight are there
    assert clog["flight"] == FLIGHT and clog["start"] == START
    assert clog["ms"][-1] == 2000 + 10 * (FRAMES - 1) and np.all(np.diff(clog["ms"]) > 0)


def test_the_truth_log_rotates_with_its_columns_and_reads_whole(tmp_path: Path) -> None:
    path = tmp_path / "truth.csv"
    rows = [[1, 0.01 * k, *([0.25] * (len(TRUTH_COLUMNS) - 4)), 1, 4] for k in range(1, 400)]
    log = TruthLog(str(path), LogCap(0.005, 1000))
    for r in rows:
        log.record(r)
    log.close()
    files = log_files(path)
    assert len(files) > 5 and all(f.read_text().startswith(",".join(TRUTH_COLUMNS) + "\n") for f in files)
    truth = read_truth(path)
    assert np.array_equal(truth["t_s"], [r[1] for r in rows])
    os.unlink(files[0])  # the oldest gone: the rest still reads
    assert read_truth(path)["t_s"][-1] == rows[-1][1]
