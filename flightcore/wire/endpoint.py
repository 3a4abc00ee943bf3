"""UDP endpoints in pymavlink's notation (``udpin:HOST:PORT``, ``udpout:HOST:PORT``; ``udp:`` means ``udpin``).

Shared by the SITL and the companion; it knows nothing of MAVLink messages or of the simulation.
"""

from __future__ import annotations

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

    def __str__(self) -> str:
        return f"{self.kind}:{self.host}:{self.port}"
