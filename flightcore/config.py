"""Frozen dataclasses from TOML tables: strict, typed, with unknown keys named in the error.

Shared by the SITL's scenarios and the companion's configuration; it knows nothing of either.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from importlib import resources
from pathlib import Path
from typing import Any


class ScenarioError(ValueError):
    """A configuration file (scenario, vehicle, companion) that does not match its schema or its ranges."""


ConfigError = ScenarioError
"""The same error under the name the companion's side uses."""


def check_ranges(obj: Any, positive: tuple[str, ...] = (), non_negative: tuple[str, ...] = ()) -> None:
    """Raise ``ValueError`` naming the first field of ``obj`` that is not > 0 (``positive``) or >= 0
    (``non_negative``). Meant for ``__post_init__``: ``build_dataclass`` adds the file and table."""
    for names, ok, what in ((positive, lambda v: v > 0.0, "> 0"), (non_negative, lambda v: v >= 0.0, ">= 0")):
        for name in names:
            v = getattr(obj, name)
            if v is not None and not ok(v):
                raise ValueError(f"{name} must be {what}, got {v!r}")


def build_dataclass(cls: type, data: dict[str, Any], where: str) -> Any:
    if not isinstance(data, dict):
        raise ScenarioError(f"{where}: expected a table, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ScenarioError(
            f"{where}: unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(names))}"
        )
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        kwargs[name] = _coerce(hints[name], value, f"{where}.{name}")
    try:
        return cls(**kwargs)
    except ValueError as exc:  # a range check of the dataclass: name the file and table too
        if isinstance(exc, ScenarioError):
            raise
        raise ScenarioError(f"{where}: {exc}") from None


def _coerce(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return build_dataclass(tp, value, where)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return _coerce(args[0], value, where)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ScenarioError(f"{where}: expected an array, got {value!r}")
        args = typing.get_args(tp)
        elem = args[0]
        return tuple(_coerce(elem, v, where) for v in value)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ScenarioError(f"{where}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ScenarioError(f"{where}: expected a finite number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{where}: expected true/false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{where}: expected a string, got {value!r}")
        return value
    return value


def merge_tables(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = merge_tables(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def read_toml(package: str, name_or_path: str, what: str) -> tuple[dict[str, Any], str]:
    """A TOML file by path, or by name from ``package``'s data, with its ``extends`` chain merged in.

    Returns the tables and where they came from (for error messages). ``what`` names the kind of file.
    """

    def one(n: str) -> tuple[dict[str, Any], str]:
        path = Path(n)
        try:
            if path.suffix == ".toml" and path.exists():
                return tomllib.loads(path.read_text()), str(path)
            res = resources.files(package).joinpath(f"{n}.toml")
            if not res.is_file():
                avail = sorted(q.name[:-5] for q in resources.files(package).iterdir() if q.name.endswith(".toml"))
                raise ScenarioError(f"no {what} named {n!r}; available: {', '.join(avail)}")
            return tomllib.loads(res.read_text()), f"{package.replace('.', '/')}/{n}.toml"
        except tomllib.TOMLDecodeError as exc:
            raise ScenarioError(f"{n}: {exc}") from exc

    data, where = one(name_or_path)
    while "extends" in data:
        parent, _ = one(str(data.pop("extends")))
        data = merge_tables(parent, data)
    return data, where
