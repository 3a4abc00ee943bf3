"""``python -m labtools.linkfault``: a fault-injecting UDP relay between two loopback peers (e.g. SITL and companion).

Example (the SITL sends to 14540, the companion listens on 14541)::

    python -m companion udpin:127.0.0.1:14541 --mission five_stage.waypoints
    python -m labtools.linkfault --listen udpin:127.0.0.1:14540 --to udpout:127.0.0.1:14541 --loss 0.1 --jitter-ms 20
    python -m sitl --out udpout:127.0.0.1:14540

Datagrams that peers send to ``--listen`` go *forward* to ``--to`` (each peer through its own socket, so the far
side's replies find their way back); what ``--to`` replies goes *reverse*, back to that peer. Each direction has
its own ``FaultModel``: loss (independent or in Gilbert-Elliott bursts), latency, jitter, duplication and
reordering, seeded. The model is pure (arrival time and datagram in, release times out); sockets and the clock
live in ``Relay``. Loopback only. Exit status 0 after SIGINT/SIGTERM (counters printed on stderr), 2 for a usage
error or a port in use. See docs/sitl.md, "Link faults".
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import heapq
import ipaddress
import json
import select
import signal
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from types import FrameType
from typing import Any

from flightcore.wire.endpoint import Endpoint, EndpointError
from labtools.faultmodel import DIRECTIONS, Counters, FaultParams, LinkFault, LinkFaultError, parse_overrides

PROG = "linkfault"
EXIT_USAGE = 2
DEFAULT_LISTEN = "udpin:127.0.0.1:14540"
DEFAULT_TO = "udpout:127.0.0.1:14541"
RECV_BYTES = 65535
SOCKET_BUFFER_BYTES = 1 << 20
MAX_PEERS = 64
"""Distinct source addresses relayed at once (each gets its own socket towards ``--to``)."""
MAX_DATAGRAMS_PER_POLL = 256
WAIT_SLICE_S = 0.1
"""Longest select() wait, so that a signal stops the relay promptly."""


class PortInUseError(OSError):
    """The ``--listen`` address is already bound."""


# ------------------------------------------------------------------ endpoints (loopback only)
def loopback_address(ep: Endpoint) -> tuple[int, str]:
    """Address family and host of a loopback endpoint; LinkFaultError for anything else."""
    host = "127.0.0.1" if ep.host == "localhost" else ep.host.strip("[]")
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        raise LinkFaultError(f"{ep}: {ep.host!r} is not a loopback address (the relay is loopback only; "
                             "use 127.0.0.1)") from None
    if not ip.is_loopback:
        raise LinkFaultError(f"{ep}: {ep.host} is not a loopback address (the relay is loopback only; use 127.0.0.1)")
    return (socket.AF_INET6 if ip.version == 6 else socket.AF_INET), host


def _socket(family: int) -> socket.socket:
    s = socket.socket(family, socket.SOCK_DGRAM)
    s.setblocking(False)
    for opt in (socket.SO_RCVBUF, socket.SO_SNDBUF):
        with contextlib.suppress(OSError):
            s.setsockopt(socket.SOL_SOCKET, opt, SOCKET_BUFFER_BYTES)
    return s


# ------------------------------------------------------------------ the relay (sockets and clock)
class Relay:
    """Relays between the peers of ``listen`` and ``to`` through two ``FaultModel``s, on a monotonic clock."""

    def __init__(
        self,
        listen: Endpoint,
        to: Endpoint,
        faults: LinkFault,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if listen.kind != "udpin":
            raise LinkFaultError(f"--listen takes udpin:HOST:PORT, got {listen}")
        if to.kind != "udpout":
            raise LinkFaultError(f"--to takes udpout:HOST:PORT, got {to}")
        lfam, lhost = loopback_address(listen)
        self._to_family, to_host = loopback_address(to)
        self.listen, self.to, self.faults = listen, to, faults
        self._to_addr = (to_host, to.port)
        self.models = {d: faults.model(d) for d in DIRECTIONS}
        self.clock = clock
        self.stop = False
        self.peers_refused = 0
        self.sock = _socket(lfam)
        try:
            self.sock.bind((lhost, listen.port))
        except OSError as exc:
            self.sock.close()
            if exc.errno == errno.EADDRINUSE:
                raise PortInUseError(exc.errno, f"cannot listen on {listen}: address already in use") from exc
            raise
        self._up_by_peer: dict[Any, socket.socket] = {}
        self._peer_by_up: dict[socket.socket, Any] = {}
        self._queue: list[tuple[float, int, str, socket.socket, Any, bytes]] = []
        self._seq = 0
        self.t0 = clock()

    @property
    def address(self) -> tuple[str, int]:
        """Where the relay listens (the actual port when ``listen`` asked for port 0)."""
        host, port = self.sock.getsockname()[:2]
        return str(host), int(port)

    def close(self) -> None:
        for d in DIRECTIONS:
            self.models[d].counters.pending_at_exit = sum(1 for q in self._queue if q[2] == d)
        self._queue.clear()
        for s in (self.sock, *self._peer_by_up):
            s.close()

    def counters(self) -> dict[str, Counters]:
        return {d: self.models[d].counters for d in DIRECTIONS}

    def run(self) -> None:
        """Relay until ``stop`` is set (by a signal handler)."""
        while not self.stop:
            self._release_due()
            wait = WAIT_SLICE_S
            if self._queue:
                wait = min(wait, max(0.0, self._queue[0][0] - (self.clock() - self.t0)))
            try:
                ready, _, _ = select.select([self.sock, *self._peer_by_up], [], [], wait)
            except InterruptedError:
                continue
            for s in ready:
                self._drain(s)

    def _drain(self, s: socket.socket) -> None:
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, addr = s.recvfrom(RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ECONNREFUSED left by an ICMP error of an earlier send: not a datagram
                continue
            t_s = self.clock() - self.t0
            if s is self.sock:
                up = self._upstream(addr)
                if up is None:
                    continue
                self._deliver("forward", t_s, data, up, self._to_addr)
            else:
                self._deliver("reverse", t_s, data, self.sock, self._peer_by_up[s])

    def _upstream(self, peer: Any) -> socket.socket | None:
        up = self._up_by_peer.get(peer)
        if up is None:
            if len(self._up_by_peer) >= MAX_PEERS:
                self.peers_refused += 1
                return None
            up = _socket(self._to_family)
            up.bind((self._to_addr[0], 0))
            self._up_by_peer[peer] = up
            self._peer_by_up[up] = peer
        return up

    def _deliver(self, direction: str, t_s: float, data: bytes, sock: socket.socket, addr: Any) -> None:
        for release_s, d in self.models[direction](t_s, data):
            if release_s <= t_s:
                self._send(direction, sock, addr, d)
            else:
                self._seq += 1
                heapq.heappush(self._queue, (release_s, self._seq, direction, sock, addr, d))

    def _release_due(self) -> None:
        q = self._queue
        now = self.clock() - self.t0
        while q and q[0][0] <= now:
            _, _, direction, sock, addr, data = heapq.heappop(q)
            self._send(direction, sock, addr, data)

    def _send(self, direction: str, sock: socket.socket, addr: Any, data: bytes) -> None:
        try:
            sock.sendto(data, addr)
        except OSError:
            self.models[direction].counters.send_errors += 1


# ------------------------------------------------------------------ command line
def _endpoint(text: str) -> Endpoint:
    try:
        return Endpoint.parse(text)
    except EndpointError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog=PROG,
        description="Fault-injecting UDP relay (loopback only): loss, bursts, latency, jitter, duplication, "
        "reordering, seeded. Flags set both directions; --forward/--reverse override one.",
    )
    ap.add_argument("--listen", type=_endpoint, default=Endpoint.parse(DEFAULT_LISTEN), metavar="udpin:HOST:PORT",
                    help=f"where the first peer (the SITL) sends (default {DEFAULT_LISTEN})")
    ap.add_argument("--to", type=_endpoint, default=Endpoint.parse(DEFAULT_TO), metavar="udpout:HOST:PORT",
                    help=f"where to relay it (the companion; default {DEFAULT_TO})")
    d = FaultParams()
    ap.add_argument("--loss", type=float, default=d.loss, help="fraction of datagrams dropped, [0, 1)")
    ap.add_argument("--burst-len", type=float, default=d.burst_len,
                    help="mean loss burst (datagrams): 0 independent losses, >= 1 Gilbert-Elliott")
    ap.add_argument("--latency-ms", type=float, default=d.latency_ms, help="fixed delay (ms)")
    ap.add_argument("--jitter-ms", type=float, default=d.jitter_ms, help="extra delay uniform on [0, J] ms, in order")
    ap.add_argument("--duplicate", type=float, default=d.duplicate, help="probability a datagram is sent twice")
    ap.add_argument("--reorder", type=float, default=d.reorder, help="probability a datagram is held back")
    ap.add_argument("--reorder-ms", type=float, default=d.reorder_ms, help="how long it is held back (ms)")
    ap.add_argument("--start-s", type=float, default=d.start_s, help="faults start this long after start (s)")
    ap.add_argument("--seed", type=int, default=0, help="fault seed (each direction its own stream)")
    for name, what in (("forward", "listen -> to (SITL -> companion)"), ("reverse", "to -> listen (replies)")):
        ap.add_argument(f"--{name}", default="", metavar="SPEC",
                        help=f"overrides for {what} only, e.g. 'loss=0.2,burst_len=5' (fields as the flags)")
    ap.add_argument("--stats", type=Path, default=None, metavar="PATH", help="write the counters as JSON at exit")
    ap.add_argument("--quiet", action="store_true", help="no start line (the counters are still printed at exit)")
    return ap


def faults_from_args(a: argparse.Namespace) -> LinkFault:
    base = FaultParams(a.loss, a.burst_len, a.latency_ms, a.jitter_ms, a.duplicate, a.reorder, a.reorder_ms,
                       a.start_s)  # fmt: skip
    out = {}
    for name in DIRECTIONS:
        kv = parse_overrides(getattr(a, name), allow_direction=False)
        if "seed" in kv:
            raise LinkFaultError(f"--{name}: the seed is --seed, for both directions")
        out[name] = replace(base, **kv)
    return LinkFault(out["forward"], out["reverse"], a.seed)


def stats_record(relay: Relay, wall_s: float) -> dict[str, Any]:
    """The ``--stats`` JSON: configuration and counters per direction."""
    lf = relay.faults
    return {
        "listen": str(relay.listen),
        "to": str(relay.to),
        "seed": lf.seed,
        "wall_s": wall_s,
        "peers_refused": relay.peers_refused,
        **{d: {"params": asdict(lf.direction(d)), **relay.models[d].counters.as_dict()} for d in DIRECTIONS},
    }


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    try:
        faults = faults_from_args(a)
        relay = Relay(a.listen, a.to, faults)
    except PortInUseError as exc:
        print(f"{PROG}: {exc.strerror}", file=sys.stderr)
        return EXIT_USAGE
    except (LinkFaultError, EndpointError) as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        print(f"{PROG}: cannot listen on {a.listen}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE

    def _stop(signum: int, _frame: FrameType | None) -> None:
        relay.stop = True

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    if not a.quiet:
        host, port = relay.address
        print(f"{PROG}: udpin:{host}:{port} -> {a.to}; {faults.describe()}", file=sys.stderr, flush=True)
    wall0 = time.perf_counter()
    try:
        relay.run()
    finally:
        relay.close()
        for d, c in relay.counters().items():
            print(f"{PROG}: {d}: {c.line()}", file=sys.stderr, flush=True)
        if a.stats is not None:
            a.stats.parent.mkdir(parents=True, exist_ok=True)
            a.stats.write_text(json.dumps(stats_record(relay, time.perf_counter() - wall0), indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
