"""The UDP sockets a process holds, from Linux /proc (for the benches that watch the SITL and companion)."""

from __future__ import annotations

import os


def udp_sockets(pid: int) -> list[tuple[int, int]]:
    """(local port, receive-queue bytes) of every UDP socket process ``pid`` holds."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = []
    with open("/proc/net/udp") as f:
        for line in f.readlines()[1:]:
            cols = line.split()
            if cols[9] in inodes:
                out.append((int(cols[1].split(":")[1], 16), int(cols[4].split(":")[1], 16)))
    return out
