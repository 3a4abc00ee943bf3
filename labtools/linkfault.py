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
import math
import random
import select
import signal
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from types import FrameType
from typing import Any

from flightcore.units import MS_PER_S
from flightcore.wire.endpoint import Endpoint, EndpointError

PROG = "linkfault"
EXIT_USAGE = 2
DEFAULT_LISTEN = "udpin:127.0.0.1:14540"
DEFAULT_TO = "udpout:127.0.0.1:14541"
DIRECTIONS = ("forward", "reverse")
"""forward: from the peers of ``--listen`` to ``--to`` (SITL -> companion); reverse: the replies."""
RECV_BYTES = 65535
SOCKET_BUFFER_BYTES = 1 << 20
MAX_PEERS = 64
"""Distinct source addresses relayed at once (each gets its own socket towards ``--to``)."""
MAX_DATAGRAMS_PER_POLL = 256
WAIT_SLICE_S = 0.1
"""Longest select() wait, so that a signal stops the relay promptly."""
DRAWS_PER_DATAGRAM = 4
"""Uniforms drawn per datagram whatever happens to it: the same seed gives the same draws at any loss level."""


class LinkFaultError(ValueError):
    """A bad fault specification or endpoint (a usage error)."""


class PortInUseError(OSError):
    """The ``--listen`` address is already bound."""


# ------------------------------------------------------------------ parameters
@dataclass(frozen=True)
class FaultParams:
    """One direction's faults. Probabilities are per datagram; times in ms (``start_s`` in s)."""

    loss: float = 0.0
    """Long-run fraction of datagrams dropped, in [0, 1)."""
    burst_len: float = 0.0
    """Mean length (datagrams) of a run of losses: 0 = independent losses; >= 1 = Gilbert-Elliott bursts."""
    latency_ms: float = 0.0
    """Fixed one-way delay added to every datagram."""
    jitter_ms: float = 0.0
    """Extra delay, uniform on [0, jitter_ms]; order is kept (a datagram waits for the one before it)."""
    duplicate: float = 0.0
    """Probability that a datagram is delivered twice (the copy right after the original)."""
    reorder: float = 0.0
    """Probability that a datagram is held back ``reorder_ms`` more, out of order: later ones overtake it."""
    reorder_ms: float = 10.0
    """How long a reordered datagram is held back."""
    start_s: float = 0.0
    """Faults apply to datagrams arriving this long after the relay started; earlier ones pass untouched."""

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v):
                raise LinkFaultError(f"{f.name} must be a finite number, got {v!r}")
        for name in ("duplicate", "reorder"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise LinkFaultError(f"{name} must be in [0, 1], got {getattr(self, name)!r}")
        if not 0.0 <= self.loss < 1.0:
            raise LinkFaultError(f"loss must be in [0, 1), got {self.loss!r}")
        for name in ("latency_ms", "jitter_ms", "reorder_ms", "start_s"):
            if getattr(self, name) < 0.0:
                raise LinkFaultError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if self.burst_len != 0.0 and self.burst_len < 1.0:
            raise LinkFaultError(f"burst_len must be 0 (independent losses) or >= 1, got {self.burst_len!r}")
        if self.burst_len >= 1.0 and self.good_to_bad > 1.0:
            raise LinkFaultError(
                f"loss {self.loss:g} needs bursts of at least {self.loss / (1 - self.loss):.3g} datagrams, "
                f"got burst_len {self.burst_len:g}"
            )

    @property
    def bad_to_good(self) -> float:
        """Gilbert-Elliott: probability per datagram of leaving the lossy state (1 / burst_len)."""
        return 1.0 / self.burst_len if self.burst_len else 1.0

    @property
    def good_to_bad(self) -> float:
        """Gilbert-Elliott: probability per datagram of entering the lossy state, so that the loss is ``loss``."""
        return self.loss * self.bad_to_good / (1.0 - self.loss)

    @property
    def active(self) -> bool:
        """Whether this direction changes anything at all."""
        return any((self.loss, self.latency_ms, self.jitter_ms, self.duplicate, self.reorder))

    def describe(self) -> str:
        """Only the fields that differ from the defaults, ``a=b,c=d`` (``none`` if nothing)."""
        base = FaultParams()
        parts = [f"{f.name}={getattr(self, f.name):.12g}" for f in fields(self)
                 if getattr(self, f.name) != getattr(base, f.name)]  # fmt: skip
        return ",".join(parts) or "none"


FIELD_NAMES = tuple(f.name for f in fields(FaultParams))


@dataclass(frozen=True)
class LinkFault:
    """Both directions' faults and the seed (each direction draws from its own stream of that seed)."""

    forward: FaultParams = field(default_factory=FaultParams)
    reverse: FaultParams = field(default_factory=FaultParams)
    seed: int = 0

    def direction(self, name: str) -> FaultParams:
        return self.forward if name == "forward" else self.reverse

    def model(self, name: str) -> FaultModel:
        return FaultModel(self.direction(name), stream_seed(self.seed, name))

    def to_args(self) -> list[str]:
        """The relay's command-line options for this configuration."""
        return ["--seed", str(self.seed), "--forward", self.forward.describe(), "--reverse", self.reverse.describe()]

    def describe(self) -> str:
        return f"seed {self.seed}; forward {self.forward.describe()}; reverse {self.reverse.describe()}"


def stream_seed(seed: int, direction: str) -> str:
    """The per-direction seed of ``random.Random`` (a string: seeded through SHA-512, stable across runs)."""
    return f"linkfault:{seed}:{direction}"


def _number(key: str, text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise LinkFaultError(f"{key}: not a number: {text!r}") from None


def parse_overrides(text: str, allow_direction: bool = True) -> dict[str, Any]:
    """``key=value,...`` -> {key: value}. Keys: a ``FaultParams`` field (both directions), ``forward.FIELD`` /
    ``reverse.FIELD`` (one direction, applied after the others) or ``seed``; ``none`` or "" is no override."""
    out: dict[str, Any] = {}
    text = text.strip()
    if text in ("", "none"):
        return out
    for item in text.split(","):
        key, eq, val = item.strip().partition("=")
        key = key.strip()
        if not eq or not key:
            raise LinkFaultError(f"bad fault item {item.strip()!r}: expected key=value")
        direction, dot, name = key.rpartition(".")
        if key == "seed":
            try:
                out[key] = int(val)
            except ValueError:
                raise LinkFaultError(f"seed: not an integer: {val!r}") from None
            continue
        if name not in FIELD_NAMES or (dot and (not allow_direction or direction not in DIRECTIONS)):
            known = ", ".join(FIELD_NAMES)
            where = " (optionally prefixed forward. or reverse.)" if allow_direction else ""
            raise LinkFaultError(f"unknown fault {key!r}; choose from seed, {known}{where}")
        out[key] = _number(key, val)
    return out


def parse_spec(text: str, base: LinkFault | None = None) -> LinkFault:
    """A ``LinkFault`` from ``loss=0.1,jitter_ms=20,seed=3,reverse.loss=0`` (over ``base``, default no faults)."""
    lf = base or LinkFault()
    kv = parse_overrides(text)
    both = {k: v for k, v in kv.items() if k in FIELD_NAMES}
    per = {d: {k.partition(".")[2]: v for k, v in kv.items() if k.startswith(d + ".")} for d in DIRECTIONS}
    fwd = replace(lf.forward, **{**both, **per["forward"]})
    rev = replace(lf.reverse, **{**both, **per["reverse"]})
    return LinkFault(fwd, rev, int(kv.get("seed", lf.seed)))


# ------------------------------------------------------------------ the fault model (pure)
@dataclass
class Counters:
    """What one direction did with its datagrams."""

    received: int = 0
    forwarded: int = 0
    """Originals delivered (received - dropped)."""
    dropped: int = 0
    duplicated: int = 0
    """Extra copies delivered."""
    reordered: int = 0
    """Datagrams held back out of order."""
    bursts: int = 0
    """Runs of consecutive losses."""
    longest_burst: int = 0
    send_errors: int = 0
    """Deliveries the operating system refused (e.g. nobody listening yet); counted by the relay."""
    pending_at_exit: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)

    def line(self) -> str:
        return (f"received {self.received}, forwarded {self.forwarded}, dropped {self.dropped} "
                f"({self.bursts} bursts, longest {self.longest_burst}), duplicated {self.duplicated}, "
                f"reordered {self.reordered}, send errors {self.send_errors}, pending at exit {self.pending_at_exit}")


class FaultModel:
    """One direction's faults as a deterministic function of the seed and the arrival sequence.

    ``model(t_s, datagram)`` (arrival time, s, nondecreasing) returns the deliveries ``[(release_s, datagram)]``:
    none (dropped), one, or two (duplicated). Every call draws ``DRAWS_PER_DATAGRAM`` uniforms whatever the
    outcome, so a seed drops the same datagrams at a lower loss as a subset of those at a higher one
    (independent losses) and the delays do not depend on the loss.
    """

    def __init__(self, params: FaultParams, seed: int | str = 0) -> None:
        self.p = params
        self._rng = random.Random(seed)
        self._bad = False
        self._run = 0
        self._last_release_s = -math.inf
        self.counters = Counters()

    def __call__(self, t_s: float, data: bytes) -> list[tuple[float, bytes]]:
        p, c = self.p, self.counters
        u = self._rng.random
        u_loss, u_delay, u_reorder, u_dup = u(), u(), u(), u()
        c.received += 1
        if t_s < p.start_s:
            self._last_release_s = max(self._last_release_s, t_s)
            c.forwarded += 1
            return [(self._last_release_s, data)]
        if self._lost(u_loss):
            c.dropped += 1
            self._run += 1
            if self._run == 1:
                c.bursts += 1
            c.longest_burst = max(c.longest_burst, self._run)
            return []
        self._run = 0
        release = t_s + (p.latency_ms + p.jitter_ms * u_delay) / MS_PER_S
        if u_reorder < p.reorder:
            release += p.reorder_ms / MS_PER_S  # held back: it does not hold the next ones up
            c.reordered += 1
        else:
            release = max(release, self._last_release_s)  # a FIFO link: jitter alone never reorders
            self._last_release_s = release
        c.forwarded += 1
        out = [(release, data)]
        if u_dup < p.duplicate:
            out.append((release, data))
            c.duplicated += 1
        return out

    def _lost(self, u: float) -> bool:
        p = self.p
        if not p.burst_len:
            return u < p.loss
        # Gilbert-Elliott (lossless good state, lossy bad state): transition, then the new state decides
        self._bad = u >= p.bad_to_good if self._bad else u < p.good_to_bad
        return self._bad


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
