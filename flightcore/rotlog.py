"""Size-capped line logs: one whole line per ``os.write``, rotated to ``NAME.1``, ``NAME.2`` ... at a cap.

Like ArduPilot's log housekeeping (LOG_MAX_FILES, LOG_FILE_MB_FREE), the newest data is kept and the oldest
file goes first. ``LogCap``: the current file ``NAME`` grows to ``max_mb``; the line that would pass it starts a
new ``NAME`` that begins with the writer's ``header`` (the CSV columns, the run's start records) so that every
file is valid on its own; the full one becomes ``NAME.1`` (``NAME.1`` becomes ``NAME.2`` ...) and at most ``keep``
files are kept in all, the current one included: the disk holds at most about ``keep * max_mb``.

No line is ever split: a line longer than the space left goes whole into the next file (a file passes the cap
only by a header plus one line larger than the cap). A kill at any moment leaves valid files: the new file is
written whole as ``NAME.new`` before the renames, and ``recover`` finishes a rotation cut between them.
``log_files`` lists the files oldest first, for readers that follow a rotated log.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

BYTES_PER_MB = 1_000_000
DEFAULT_MAX_MB = 100.0
"""Per file: a 30-minute flight at today's rates (~61 MB companion, ~56 MB truth at 100 Hz) fits in one file."""
DEFAULT_KEEP = 5
"""Files kept in all (the current one included): at most ~500 MB per log."""
NEW_SUFFIX = ".new"
"""The next file while it is written (renamed to ``NAME`` last)."""


@dataclass(frozen=True)
class LogCap:
    """How big a log may grow: ``max_mb`` per file, ``keep`` files in all (the current one included)."""

    max_mb: float = DEFAULT_MAX_MB
    keep: int = DEFAULT_KEEP

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_mb) and self.max_mb > 0.0):
            raise ValueError(f"log max_mb must be a positive number, got {self.max_mb!r}")
        if self.keep < 1:
            raise ValueError(f"log keep must be at least 1 (the current file), got {self.keep!r}")

    @property
    def max_bytes(self) -> int:
        return max(1, int(self.max_mb * BYTES_PER_MB))


def part_path(path: Path, index: int) -> Path:
    """``NAME.index``: the ``index``-th newest rotated file."""
    return path.with_name(f"{path.name}.{index}")


def rotated_parts(path: Path) -> list[tuple[int, Path]]:
    """The rotated files of ``path`` that exist, as (index, path), newest (``NAME.1``) first; gaps allowed."""
    prefix = path.name + "."
    out = []
    if path.parent.is_dir():
        for p in path.parent.iterdir():
            tail = p.name[len(prefix):]
            if p.name.startswith(prefix) and tail.isdigit() and int(tail) > 0:
                out.append((int(tail), p))
    return sorted(out)


def log_files(path: str | Path) -> list[Path]:
    """Every file of the log at ``path`` that exists, oldest first (``NAME.k`` ... ``NAME.1``, ``NAME``)."""
    p = Path(path)
    files = [q for _, q in reversed(rotated_parts(p))]
    return [*files, p] if p.is_file() else files


def recover(path: Path) -> None:
    """Finish or drop a rotation a kill cut short: ``NAME.new`` becomes ``NAME`` if that is gone, else goes."""
    new = path.with_name(path.name + NEW_SUFFIX)
    if new.is_file():
        if path.exists():
            new.unlink()
        else:
            os.replace(new, path)


def remove_parts(path: Path) -> None:
    """Delete the rotated files (and any ``NAME.new``) of a log about to be replaced."""
    for _, p in rotated_parts(path):
        p.unlink(missing_ok=True)
    path.with_name(path.name + NEW_SUFFIX).unlink(missing_ok=True)


def write_all(fd: int, data: bytes) -> None:
    """One ``write`` of ``data``; a regular file short-writes only when the disk is full: keep the line whole."""
    n = os.write(fd, data)
    while n < len(data):
        data = data[n:]
        n = os.write(fd, data)


class RotatingLog:
    """An append-only file of whole lines under ``cap``; ``header()`` gives the bytes a new file begins with.

    ``continue_at`` None replaces the log (its rotated files deleted); an offset continues ``path`` from there
    (the whole-line prefix of an interrupted log), its rotated files kept."""

    def __init__(self, path: str | Path, cap: LogCap, header: Callable[[], bytes],
                 continue_at: int | None = None) -> None:
        self.path = Path(path)
        self.cap = cap
        self.header = header
        self.rotations = 0
        if continue_at is None:
            remove_parts(self.path)
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        else:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)
            os.ftruncate(self._fd, continue_at)
        self.size = 0 if continue_at is None else continue_at
        self._header_size = 0
        """Bytes of the current file that a rotation would only copy again (it rotates once it holds more)."""

    def write(self, line: bytes) -> None:
        """Append ``line`` (ending in a newline) whole, first rotating if it would take the file past the cap."""
        if self._fd < 0:
            return
        if self.size + len(line) > self.cap.max_bytes and self.size > self._header_size:
            self.rotate()
        write_all(self._fd, line)
        self.size += len(line)

    def rotate(self) -> None:
        """Start a new ``NAME`` with the header; the full file becomes ``NAME.1``; at most ``keep`` files stay."""
        head = self.header()
        new = self.path.with_name(self.path.name + NEW_SUFFIX)
        fd = os.open(new, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND, 0o644)
        write_all(fd, head)
        os.close(self._fd)
        for index, p in reversed(rotated_parts(self.path)):  # oldest first: no rename overwrites a newer file
            if index + 1 < self.cap.keep:
                os.replace(p, part_path(self.path, index + 1))
            else:
                p.unlink()
        if self.cap.keep > 1:
            os.replace(self.path, part_path(self.path, 1))
        os.replace(new, self.path)  # NAME missing only between these two: ``recover`` puts NAME.new there
        self._fd = fd
        self.size = self._header_size = len(head)
        self.rotations += 1

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1
