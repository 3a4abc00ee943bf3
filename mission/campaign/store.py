"""A campaign's results folder: one Parquet file per finished flight, named by the flight's key.

``DIR/flights/<key>.parquet`` is written to a temporary name and renamed, so a killed campaign leaves only whole
rows; a rerun skips every key already there. ``read_rows`` loads the folder as one table (pyarrow's dataset
reader; pandas for the report).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

FLIGHTS_DIR = "flights"
SUFFIX = ".parquet"


def flights_dir(out: Path) -> Path:
    return out / FLIGHTS_DIR


def done_keys(out: Path) -> set[str]:
    """Keys of the flights whose rows are in ``out`` (a missing folder has none)."""
    d = flights_dir(out)
    return {p.name.removesuffix(SUFFIX) for p in d.glob(f"*{SUFFIX}")} if d.is_dir() else set()


def write_row(out: Path, key: str, row: dict[str, Any]) -> Path:
    """Persist one flight's row atomically (tmp + rename)."""
    d = flights_dir(out)
    d.mkdir(parents=True, exist_ok=True)
    final = d / f"{key}{SUFFIX}"
    tmp = d / f".{key}.{os.getpid()}.tmp"
    pq.write_table(pa.Table.from_pylist([{**row, "key": key}]), tmp)
    os.replace(tmp, final)
    return final


def read_rows(out: Path) -> pd.DataFrame:
    """Every row under ``out`` as one frame (columns unioned; a factor a flight did not vary is null)."""
    files = sorted(flights_dir(out).glob(f"*{SUFFIX}"))
    if not files:
        return pd.DataFrame()
    tables = [pq.read_table(f) for f in files]
    return pa.concat_tables(tables, promote_options="default").to_pandas()
