"""UDP endpoints in pymavlink's notation (``udpin:HOST:PORT``, ``udpout:HOST:PORT``; ``udp:`` means ``udpin``).

Shared by the SITL and the companion; it knows nothing of MAVLink messages or of the simulation. Hosts are
resolved once, at start (``resolve``): a name that does not resolve is a usage error naming the host and the option.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass

KINDS = ("udpin", "udpout")
KIND_ALIASES = {"udp": "udpin"}
"""pymavlink reads ``udp:HOST:PORT`` as ``udpin``."""
MAX_PORT = 65535


class EndpointError(ValueError):
    """An endpoint string that is not ``udpin:HOST:PORT`` or ``udpout:HOST:PORT``."""


@dataclass(frozen=True)
class Endpoint:
    kind: str
    host: str
    port: int

    @classmethod
    def parse(cls, text: str) -> Endpoint:
        kind, _, rest = text.partition(":")
        kind = KIND_ALIASES.get(kind, kind)
        host, _, port = rest.rpartition(":")
        if kind not in KINDS or not host or not port.isdigit() or not 0 <= int(port) <= MAX_PORT:
            raise EndpointError(f"bad endpoint {text!r}: expected udpin:HOST:PORT or udpout:HOST:PORT")
        if kind == "udpout" and int(port) == 0:
            raise EndpointError(f"bad endpoint {text!r}: udpout needs a port")
        return cls(kind, host, int(port))

    def resolve(self, option: str) -> tuple[str, int]:
        """The IPv4 address and port of this endpoint; a host that does not resolve is an ``EndpointError`` naming
        the host and ``option`` (the command-line option that gave it), instead of a silent wait."""
        try:
            infos = socket.getaddrinfo(self.host, self.port, socket.AF_INET, socket.SOCK_DGRAM)
        except (OSError, UnicodeError) as exc:
            why = getattr(exc, "strerror", None) or exc
            raise EndpointError(f"{option} {self}: cannot resolve host {self.host!r}: {why}") from None
        if not infos:
            raise EndpointError(f"{option} {self}: host {self.host!r} has no IPv4 address")
        host, port = infos[0][4][:2]
        return str(host), int(port)

    def resolved(self, option: str) -> Endpoint:
        """This endpoint with its host replaced by its IPv4 address (see ``resolve``)."""
        host, port = self.resolve(option)
        return Endpoint(self.kind, host, port)

    def __str__(self) -> str:
        return f"{self.kind}:{self.host}:{self.port}"
