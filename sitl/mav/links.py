"""UDP links in pymavlink's endpoint notation, each with its own MAVLink sequence numbers and parser.

``udpout:HOST:PORT`` sends to a fixed address from an ephemeral port (replies come back to that port; the socket
is connected to that address, so the kernel drops datagrams from anyone else);
``udpin:HOST:PORT`` binds HOST:PORT and makes one link per peer address that sends to it. Sockets are
non-blocking; outgoing messages of one tick are packed into as few datagrams as possible (at most
``MAX_DATAGRAM_BYTES`` each, so small receive buffers such as MAVSDK's 2 kB one never truncate them). A
datagram that does not parse is counted and dropped, never raised. Every packet in and out can be copied to a
MAVProxy-format telemetry log (``TLog``).

With a signing key (``flightcore.wire.signing``) every packet sent is signed (each link has its own link id, one
timestamp clock for all) and every packet received is verified; what the verifier refuses is counted there and
never reaches the vehicle (nor the tlog). A ``udpin`` peer becomes a link only with its first accepted
message, with a key only with its first signed one (an unsigned HEARTBEAT would otherwise buy a keyless peer
our signed telemetry, to relay to the companion as if it came from us), and at most ``MAX_LISTEN_PEERS`` of
them are kept (the one heard least recently makes room).
"""

from __future__ import annotations

import contextlib
import errno
import select
import socket
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from flightcore.rotlog import LogCap, RotatingLog
from flightcore.wire import COMPONENT_ID, SYSTEM_ID, mavlink
from flightcore.wire.endpoint import Endpoint
from flightcore.wire.fastparse import new_parser, reset_parser
from flightcore.wire.framing import Packed, frame_v2
from flightcore.wire.signing import ACCEPTED, IFLAG_SIGNED, Signer, Verdict, Verifier

MAX_DATAGRAM_BYTES = 1200
"""Largest datagram we build from batched messages (a single bigger message still goes alone)."""
RECV_BYTES = 65535
SOCKET_BUFFER_BYTES = 1 << 20
MAX_DATAGRAMS_PER_POLL = 256
"""Datagrams read from one socket per poll, so one flooding peer cannot starve the simulation."""
MAX_LISTEN_PEERS = 16
"""``udpin`` peers kept as links; a new one beyond this replaces the one heard least recently."""
TLOG_STAMP = struct.Struct(">Q")


class PortInUseError(OSError):
    """A ``udpin`` endpoint whose address is already bound by another socket."""


@dataclass(frozen=True)
class Security:
    """Signing for every link: ``signer`` signs what we send, ``verifier`` checks what we receive."""

    signer: Signer
    verifier: Verifier


TLOG_CHUNK_BYTES = 65536
TLOG_CHUNKS_PER_FILE = 8
"""Records are written in chunks of about TLOG_CHUNK_BYTES (whole records only), at most 1/8 of the size cap."""


class TLog:
    """MAVProxy's .tlog: for every packet, an 8-byte big-endian timestamp (unix µs) then the raw packet.

    Size-capped like the other logs (``flightcore.rotlog``: ``NAME.1`` ... at ``cap``): records are buffered and
    handed over in whole-record chunks, so no record is ever split between two files and each file reads alone.
    """

    def __init__(self, path: str, clock_us: Callable[[], int], cap: LogCap | None = None) -> None:
        cap = cap or LogCap()
        self._log = RotatingLog(path, cap, lambda: b"")
        self._chunk = max(1, min(TLOG_CHUNK_BYTES, int(cap.max_bytes) // TLOG_CHUNKS_PER_FILE))
        self._buf = bytearray()
        self._clock_us = clock_us
        self.records = 0

    def write(self, packet: bytes | bytearray) -> None:
        self._buf += TLOG_STAMP.pack(self._clock_us())
        self._buf += packet
        self.records += 1
        if len(self._buf) >= self._chunk:
            self.flush()

    def flush(self) -> None:
        if self._buf:
            self._log.write(bytes(self._buf))
            self._buf.clear()

    def close(self) -> None:
        self.flush()
        self._log.close()


class Link:
    """One peer: where datagrams go, our sequence numbers towards it and a parser for what it sends."""

    def __init__(
        self,
        sock: socket.socket,
        addr: tuple[str, int],
        name: str,
        tlog: TLog | None,
        security: Security | None = None,
        link_id: int = 0,
        connected: bool = False,
    ) -> None:
        self.sock = sock
        self.addr = addr
        self.connected = connected
        """The socket is connected to ``addr`` (a ``udpout`` link): send() rather than sendto()."""
        self.name = name
        self.tlog = tlog
        self.security = security
        self.link_id = link_id & 0xFF
        """The signature's link id (ArduPilot uses the channel number)."""
        self.enc = mavlink.MAVLink(None, SYSTEM_ID, COMPONENT_ID)
        self.parser = new_parser()
        self.out = bytearray()
        self.rx_packets = 0
        self.rx_errors = 0
        self.rx_rejected = 0
        """Packets refused by the signature check (the verifier counts them by reason)."""
        self.signed_in_last = 0
        """Messages of the latest parsed datagram that were signed with the key (not merely allowed unsigned)."""
        self.rx_seq = 0
        """When this link last delivered a message (LinkSet's receive counter)."""
        self.tx_packets = 0
        self.tx_dropped = 0
        self.state: Any = None
        """Whatever the server keeps per link (stream schedules, protocol state)."""

    def queue(self, msg: Any) -> None:
        """Pack ``msg`` (a pymavlink message or ``Packed``) with this link's sequence number (and signature),
        add it to the pending datagram."""
        enc = self.enc
        sec = self.security
        if type(msg) is Packed:
            mid = msg.msg_id
            flags = 0 if sec is None else IFLAG_SIGNED
            buf = frame_v2(mid, msg.crc_extra, msg.payload, enc.seq, SYSTEM_ID, COMPONENT_ID, trim=False,
                           incompat_flags=flags)
            if sec is not None:
                buf = sec.signer.sign(buf, self.link_id)
        else:
            if sec is not None:
                sec.signer.prepare(enc, self.link_id)
            buf = msg.pack(enc)
        enc.seq = (enc.seq + 1) & 0xFF
        if len(self.out) + len(buf) > MAX_DATAGRAM_BYTES and self.out:
            self.flush()
        self.out += buf
        self.tx_packets += 1
        if self.tlog is not None:
            self.tlog.write(buf)

    def flush(self) -> None:
        if not self.out:
            return
        try:
            if self.connected:
                self.sock.send(self.out)
            else:
                self.sock.sendto(self.out, self.addr)
        except OSError:  # e.g. ICMP port unreachable from a peer not started yet
            self.tx_dropped += 1
        self.out.clear()

    def parse(self, data: bytes) -> list[Any]:
        """The valid messages in one datagram (bad bytes are counted in ``rx_errors``)."""
        p = self.parser
        try:
            msgs = p.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - a garbage datagram must never stop the vehicle
            self.rx_errors += 1
            reset_parser(p)
            return []
        if p.buf_len() > 0:
            self.rx_errors += 1
            reset_parser(p)
        good = []
        verifier = None if self.security is None else self.security.verifier
        signed = 0
        for m in msgs:
            if isinstance(m, mavlink.MAVLink_bad_data | mavlink.MAVLink_unknown):
                self.rx_errors += 1
                continue
            if verifier is not None:
                verdict = verifier.check(m.get_msgbuf(), m.get_msgId())
                if verdict not in ACCEPTED:
                    self.rx_rejected += 1
                    continue
                signed += verdict is Verdict.SIGNED
            good.append(m)
            if self.tlog is not None:
                self.tlog.write(m.get_msgbuf())
        self.rx_packets += len(good)
        self.signed_in_last = signed
        return good


def _udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setblocking(False)
    for opt in (socket.SO_SNDBUF, socket.SO_RCVBUF):
        with contextlib.suppress(OSError):
            s.setsockopt(socket.SOL_SOCKET, opt, SOCKET_BUFFER_BYTES)
    return s


def out_link(ep: Endpoint, tlog: TLog | None, security: Security | None = None, link_id: int = 0) -> Link:
    """A ``udpout`` link: its socket bound to an ephemeral port and connected to the peer."""
    s = _udp_socket()
    try:
        s.bind(("", 0))
        s.connect((ep.host, ep.port))
    except OSError:
        s.close()
        raise
    return Link(s, (ep.host, ep.port), str(ep), tlog, security, link_id, connected=True)


class LinkSet:
    """All the links of the vehicle: fixed ``udpout`` peers and the peers found on ``udpin`` sockets."""

    def __init__(
        self,
        outs: list[Endpoint],
        listens: list[Endpoint],
        tlog: TLog | None = None,
        security: Security | None = None,
    ) -> None:
        self.tlog = tlog
        self.security = security
        self.links: list[Link] = []
        self._out_by_sock: dict[socket.socket, Link] = {}
        self._in_socks: dict[socket.socket, Endpoint] = {}
        self._in_links: dict[tuple[socket.socket, tuple[str, int]], Link] = {}
        self._probes: dict[socket.socket, Link] = {}
        """Per ``udpin`` socket, the parser for peers that are not links yet (its counters are theirs)."""
        self._next_link_id = 0
        self._rx_seq = 0
        self.evicted = 0
        """``udpin`` links dropped to make room for a new peer (``MAX_LISTEN_PEERS``)."""
        self._evicted_errors = 0
        self._evicted_rejected = 0
        try:
            for ep in listens:
                s = _udp_socket()
                try:
                    s.bind((ep.host, ep.port))
                except OSError as exc:
                    s.close()
                    if exc.errno == errno.EADDRINUSE:
                        raise PortInUseError(exc.errno, f"cannot listen on {ep}: address already in use") from exc
                    raise
                self._in_socks[s] = ep
                self._probes[s] = Link(s, (ep.host, ep.port), f"{ep} (new peers)", tlog, security)
            for ep in outs:
                link = out_link(ep, tlog, security, self._take_link_id())
                self.links.append(link)
                self._out_by_sock[link.sock] = link
        except OSError:
            self.close()
            raise
        self.sockets = [*self._out_by_sock, *self._in_socks]
        self.on_new_link: Callable[[Link], None] | None = None

    def _take_link_id(self) -> int:
        lid = self._next_link_id
        self._next_link_id = (lid + 1) & 0xFF
        return lid

    @property
    def rx_errors(self) -> int:
        """Datagrams and packets that did not parse, on every link and from would-be peers."""
        return self._evicted_errors + sum(lk.rx_errors for lk in (*self.links, *self._probes.values()))

    @property
    def rx_rejected(self) -> int:
        """Packets refused by the signature check, on every link and from would-be peers."""
        return self._evicted_rejected + sum(lk.rx_rejected for lk in (*self.links, *self._probes.values()))

    def wait(self, timeout_s: float) -> list[socket.socket]:
        """Block up to ``timeout_s`` until a socket is readable; the readable ones."""
        try:
            r, _, _ = select.select(self.sockets, (), (), max(0.0, timeout_s))
        except InterruptedError:
            return []
        return r

    def _new_in_link(self, sock: socket.socket, addr: tuple[str, int]) -> Link:
        """A ``udpin`` peer that just sent its first accepted message becomes a link."""
        mine = [k for k in self._in_links if k[0] is sock]
        if len(mine) >= MAX_LISTEN_PEERS:
            oldest = self._in_links.pop(min(mine, key=lambda k: self._in_links[k].rx_seq))
            self.links.remove(oldest)
            self.evicted += 1
            self._evicted_errors += oldest.rx_errors
            self._evicted_rejected += oldest.rx_rejected
        link = Link(sock, addr, f"{self._in_socks[sock]}<-{addr[0]}:{addr[1]}", self.tlog, self.security,
                    self._take_link_id())
        self._in_links[(sock, addr)] = link
        self.links.append(link)
        if self.on_new_link is not None:
            self.on_new_link(link)
        return link

    def receive(self, sockets: list[socket.socket] | None = None) -> Iterator[tuple[Link, list[Any]]]:
        """Datagrams waiting now on ``sockets`` (default all), one (link, messages) at a time; stop iterating
        to leave the rest queued."""
        for sock in self.sockets if sockets is None else sockets:
            for _ in range(MAX_DATAGRAMS_PER_POLL):
                try:
                    data, addr = sock.recvfrom(RECV_BYTES)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # e.g. ICMP port unreachable reported on a udpout socket
                    continue
                link = self._out_by_sock.get(sock) or self._in_links.get((sock, addr))
                reader = link if link is not None else self._probes[sock]
                msgs = reader.parse(data)
                if not msgs:
                    continue
                if link is None:
                    if self.security is not None and not reader.signed_in_last:
                        continue  # unsigned (HEARTBEAT, RADIO_STATUS): a keyless peer is never a link
                    link = self._new_in_link(sock, addr)
                self._rx_seq += 1
                link.rx_seq = self._rx_seq
                yield link, msgs

    def flush(self) -> None:
        for link in self.links:
            if link.out:
                link.flush()

    def close(self) -> None:
        for s in [*self._out_by_sock, *self._in_socks]:
            s.close()
