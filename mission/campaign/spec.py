"""A campaign file (TOML) into flights: which factors vary, how they are sampled, and what is held fixed.

```toml
[campaign]
name = "smoke"
scenario = "case1"            # base scenario (name or path); factors override it
laws = ["off", "improved"]    # every condition is flown with each law, so each law has its own `off`
flight_seeds = [100, 101]     # gust and sensor-noise seeds, each condition with each seed
sampling = "random"           # grid | random | lhs (Latin hypercube)
samples = 2                   # draws for random / lhs
rng_seed = 7                  # the sampler's seed: the same file gives the same flights
duration_s = 60.0             # optional: a shorter flight than the scenario's

[factors]
payload_mass_kg = { range = [0.3, 0.6] }        # continuous: uniform (random), stratified (lhs)
gust_intensity_ratio = { values = [0.5, 2.0] }  # discrete: a choice (random / lhs) or every value (grid)
model_mass_scale = { range = [0.7, 1.3], levels = 3 }  # a range on a grid needs its levels
```

A mistake names the file and the key (``CampaignSpecError``).
"""

from __future__ import annotations

import itertools
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.pipeline import LAWS

SAMPLINGS = ("grid", "random", "lhs")
SENSOR_PROFILES = ("ideal", "realistic")
GUST_AXES = frozenset("uvw")
FACTOR_KINDS: dict[str, type] = {
    "payload_mass_kg": float,
    "payload_stiffness_n_m": float,
    "payload_damping_n_s_m": float,
    "model_mass_scale": float,
    "model_stiffness_scale": float,
    "gust_intensity_ratio": float,
    "gust_t_on_s": float,
    "gust_duration_s": float,
    "gust_axes": str,
    "gust_seed_offset": int,
    "sensors": str,
    "link_loss": float,
    "link_burst_len": float,
    "link_latency_ms": float,
    "link_jitter_ms": float,
    "mission": str,
    "vehicle": str,
    "tuning": str,
}
"""Every factor a campaign can vary, and its type (see ``flight.Flight`` for what each one sets)."""
CAMPAIGN_KEYS = frozenset(
    {"name", "scenario", "laws", "flight_seeds", "sampling", "samples", "rng_seed", "duration_s", "description"}
)
FACTOR_KEYS = frozenset({"range", "values", "levels"})


class CampaignSpecError(ValueError):
    """A campaign file that cannot be used; the message names the file and the key."""


@dataclass(frozen=True)
class Factor:
    """One varied factor: a continuous ``range`` (low, high) or discrete ``values``; ``levels`` for a grid."""

    name: str
    low: float | None = None
    high: float | None = None
    values: tuple[Any, ...] = ()
    levels: int | None = None

    @property
    def continuous(self) -> bool:
        return not self.values

    def grid(self) -> tuple[Any, ...]:
        if self.values:
            return self.values
        assert self.levels is not None and self.low is not None and self.high is not None
        return tuple(float(v) for v in np.linspace(self.low, self.high, self.levels))

    def at(self, u: float) -> Any:
        """The factor's value at quantile ``u`` in [0, 1)."""
        if self.values:
            return self.values[min(int(u * len(self.values)), len(self.values) - 1)]
        assert self.low is not None and self.high is not None
        v = self.low + u * (self.high - self.low)
        return int(round(v)) if FACTOR_KINDS[self.name] is int else float(v)


@dataclass(frozen=True)
class CampaignSpec:
    name: str
    source: str
    scenario: str
    laws: tuple[str, ...]
    flight_seeds: tuple[int, ...]
    sampling: str
    samples: int
    rng_seed: int
    factors: tuple[Factor, ...]
    duration_s: float | None = None
    description: str = ""
    fixed: dict[str, Any] = field(default_factory=dict)

    def conditions(self) -> list[dict[str, Any]]:
        """The sampled factor values, one dict per condition (before seeds and laws)."""
        fs = self.factors
        if not fs:
            return [{}]
        if self.sampling == "grid":
            return [dict(zip((f.name for f in fs), combo, strict=True))
                    for combo in itertools.product(*(f.grid() for f in fs))]
        if self.sampling == "random":
            u = np.random.default_rng(self.rng_seed).random((self.samples, len(fs)))
        else:
            from scipy.stats import qmc  # here: scipy.stats costs every `mission` command 0.9 s of start-up
            u = qmc.LatinHypercube(d=len(fs), seed=self.rng_seed).random(self.samples)
        return [{f.name: f.at(float(u[i, j])) for j, f in enumerate(fs)} for i in range(self.samples)]


def _fail(source: str, key: str, msg: str) -> CampaignSpecError:
    return CampaignSpecError(f"{source}: {key}: {msg}")


def _number(source: str, key: str, v: Any, kind: type = float) -> float:
    ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
    if not ok or (kind is int and int(v) != v):
        raise _fail(source, key, f"expected a finite {'integer' if kind is int else 'number'}, got {v!r}")
    return kind(v)


def _check_value(source: str, key: str, name: str, v: Any) -> Any:
    kind = FACTOR_KINDS[name]
    if kind is str:
        if not isinstance(v, str) or not v:
            raise _fail(source, key, f"expected a non-empty string, got {v!r}")
        if name == "sensors" and v not in SENSOR_PROFILES:
            raise _fail(source, key, f"unknown sensor profile {v!r}; choose from {SENSOR_PROFILES}")
        if name == "gust_axes" and not (set(v) <= GUST_AXES):
            raise _fail(source, key, f"gust axes are letters of 'uvw', got {v!r}")
        return v
    x = _number(source, key, v, kind)
    if name.startswith(("payload_", "model_")) and x <= 0.0:
        raise _fail(source, key, f"must be > 0, got {v!r}")
    non_negative = name.startswith("link_") or name in ("gust_intensity_ratio", "gust_t_on_s", "gust_duration_s")
    if non_negative and x < 0.0:
        raise _fail(source, key, f"must be >= 0, got {v!r}")
    if name == "link_loss" and x >= 1.0:
        raise _fail(source, key, f"must be in [0, 1), got {v!r}")
    return x


def _factor(source: str, name: str, table: Any, sampling: str) -> Factor:
    key = f"[factors] {name}"
    if name not in FACTOR_KINDS:
        raise _fail(source, key, f"unknown factor; known: {', '.join(sorted(FACTOR_KINDS))}")
    if not isinstance(table, dict):
        table = {"values": [table]}
    unknown = set(table) - FACTOR_KEYS
    if unknown:
        raise _fail(source, key, f"unknown key(s) {sorted(unknown)}; use range, values or levels")
    if ("range" in table) == ("values" in table):
        raise _fail(source, key, "give exactly one of range = [low, high] or values = [...]")
    if "values" in table:
        vals = table["values"]
        if not isinstance(vals, list) or not vals:
            raise _fail(source, f"{key}.values", "expected a non-empty list")
        return Factor(name, values=tuple(_check_value(source, f"{key}.values", name, v) for v in vals))
    rng = table["range"]
    if FACTOR_KINDS[name] is str or not isinstance(rng, list) or len(rng) != 2:
        raise _fail(source, f"{key}.range", "expected [low, high] of a numeric factor")
    low, high = (_check_value(source, f"{key}.range", name, v) for v in rng)
    if not low <= high:
        raise _fail(source, f"{key}.range", f"low {low} is above high {high}")
    levels = table.get("levels")
    if levels is not None:
        levels = int(_number(source, f"{key}.levels", levels, int))
        if levels < 1:
            raise _fail(source, f"{key}.levels", "must be >= 1")
    if sampling == "grid" and levels is None:
        raise _fail(source, key, "a range on a grid needs levels = N (or give values)")
    return Factor(name, low=float(low), high=float(high), levels=levels)


def parse_spec(data: dict[str, Any], source: str) -> CampaignSpec:
    """A campaign from its parsed TOML tables (``source`` names the file in messages)."""
    unknown = set(data) - {"campaign", "factors"}
    if unknown:
        raise _fail(source, f"[{sorted(unknown)[0]}]", "unknown table; a campaign has [campaign] and [factors]")
    c = data.get("campaign")
    if not isinstance(c, dict):
        raise _fail(source, "[campaign]", "missing table")
    bad = set(c) - CAMPAIGN_KEYS
    if bad:
        raise _fail(source, f"[campaign] {sorted(bad)[0]}", f"unknown key; known: {', '.join(sorted(CAMPAIGN_KEYS))}")
    laws = c.get("laws", ["off", "improved"])
    if not isinstance(laws, list) or not laws or any(w not in LAWS for w in laws):
        raise _fail(source, "[campaign] laws", f"expected a list from {LAWS}, got {laws!r}")
    if "off" not in laws:
        raise _fail(source, "[campaign] laws", "must include 'off': every reduction is against off")
    seeds = c.get("flight_seeds", [0])
    if not isinstance(seeds, list) or not seeds:
        raise _fail(source, "[campaign] flight_seeds", "expected a non-empty list of integers")
    seeds = [int(_number(source, "[campaign] flight_seeds", s, int)) for s in seeds]
    if len(set(seeds)) != len(seeds):
        raise _fail(source, "[campaign] flight_seeds", "seeds repeat")
    sampling = c.get("sampling", "grid")
    if sampling not in SAMPLINGS:
        raise _fail(source, "[campaign] sampling", f"expected one of {SAMPLINGS}, got {sampling!r}")
    samples = int(_number(source, "[campaign] samples", c.get("samples", 1), int))
    if samples < 1:
        raise _fail(source, "[campaign] samples", "must be >= 1")
    duration = c.get("duration_s")
    if duration is not None:
        duration = _number(source, "[campaign] duration_s", duration)
        if duration <= 0.0:
            raise _fail(source, "[campaign] duration_s", "must be > 0")
    tables = data.get("factors", {})
    if not isinstance(tables, dict):
        raise _fail(source, "[factors]", "expected a table")
    factors = tuple(_factor(source, n, t, sampling) for n, t in tables.items())
    scenario = c.get("scenario", "case1")
    if not isinstance(scenario, str):
        raise _fail(source, "[campaign] scenario", "expected a scenario name or path")
    return CampaignSpec(
        name=str(c.get("name", Path(source).stem)), source=source, scenario=scenario, laws=tuple(laws),
        flight_seeds=tuple(seeds), sampling=sampling, samples=samples,
        rng_seed=int(_number(source, "[campaign] rng_seed", c.get("rng_seed", 0), int)), factors=factors,
        duration_s=duration, description=str(c.get("description", "")),
    )


def load_spec(path: str | Path) -> CampaignSpec:
    """Read and check a campaign file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise CampaignSpecError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CampaignSpecError(f"{p}: {exc}") from exc
    return parse_spec(data, str(p))


__all__ = ["CampaignSpec", "CampaignSpecError", "Factor", "load_spec", "parse_spec"]
