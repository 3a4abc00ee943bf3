"""The link-fault model (pure, seeded): per-direction loss, bursts, latency, jitter, duplication, reordering.

``FaultModel`` turns an arrival (time, datagram) into its deliveries; it knows no sockets or clocks, so the UDP
relay (``labtools.linkfault``) and the in-process campaign link (``mission.campaign.flight``) share it.
"""

from __future__ import annotations

import math
import random
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

from flightcore.units import MS_PER_S

DIRECTIONS = ("forward", "reverse")
"""forward: from the peers of ``--listen`` to ``--to`` (SITL -> companion); reverse: the replies."""
DRAWS_PER_DATAGRAM = 4
"""Uniforms drawn per datagram whatever happens to it: the same seed gives the same draws at any loss level."""


class LinkFaultError(ValueError):
    """A bad fault specification or endpoint (a usage error)."""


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


