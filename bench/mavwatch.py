"""A ground-station-side MAVLink listener on a loopback UDP port, for the benches that watch the SITL."""

from __future__ import annotations

import select
import socket
import time
from typing import Any

from flightcore.wire import mavlink

LOOPBACK = "127.0.0.1"
MAX_DATAGRAMS_PER_POLL = 256
"""A poll returns after this many datagrams even if more are queued, so a flood cannot starve the caller."""


class MavListener:
    """Binds a free loopback port and parses every datagram sent to it; subclasses override ``handle``."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, 0))
        self.sock.setblocking(False)
        self.port = int(self.sock.getsockname()[1])
        self.parser = mavlink.MAVLink(None, 0, 0)
        self.parser.robust_parsing = True
        self.peer: tuple[str, int] | None = None
        """Where the last datagram came from (the SITL's sending address)."""

    def poll(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for data, then parse what is queued (each datagram on its own)."""
        r, _, _ = select.select([self.sock], [], [], timeout_s)
        if not r:
            return
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, addr = self.sock.recvfrom(65535)
            except BlockingIOError:
                return
            self.peer = addr
            now = time.monotonic()
            for m in self.parser.parse_buffer(data) or []:
                self.handle(m, now)
            self.parser.buf, self.parser.buf_index = bytearray(), 0

    def handle(self, msg: Any, now_s: float) -> None:
        """One parsed message, received at monotonic time ``now_s``."""
