"""What a campaign says: per-flight reductions against ``off`` of the same condition, grouped; its failures.

A flight's reduction of metric M is 1 - M(law) / M(off) for the ``off`` flight with the same condition and seed
(``condition_key``). Groups are per law, and per law and value of each factor (continuous factors in
``FACTOR_BINS`` quantile bins). Failures: an error row (the flight raised), a diverged flight (non-finite metric,
or a payload peak over ``DIVERGED_PEAK_M`` where its ``off`` stayed under it) and a flight worse than its ``off``
on IAE_dyn or acceleration RMS; each is listed with the command that reproduces it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from mission.campaign import store

REDUCED = {"iae_dyn_m_s": "iae_dyn", "payload_acc_rms_m_s2": "acc_rms", "peak_dyn_m": "peak_dyn"}
"""Metric column -> short name of its reduction column (``red_<name>``)."""
TABLED = ("iae_dyn", "acc_rms")
"""The reductions the text tables show (all of ``REDUCED`` are columns of ``paired``)."""
DIVERGED_PEAK_M = 2.0
"""A payload further than this from its hanging position has diverged (the companion's last-resort bound)."""
FACTOR_BINS = 3
P10 = 0.10
PERCENT = 100.0
FAILURES_SHOWN = 20


def paired(rows: pd.DataFrame) -> pd.DataFrame:
    """The non-``off`` rows with ``red_*`` columns against their own ``off`` (same condition and seed)."""
    if rows.empty:
        return rows
    ok = rows[rows["status"] == "ok"]
    off = ok[ok["law"] == "off"].set_index("condition_key")
    laws = rows[rows["law"] != "off"].copy()
    for col, short in REDUCED.items():
        ref = laws["condition_key"].map(off[col]) if col in off else np.nan
        laws[f"off_{col}"] = ref
        laws[f"red_{short}"] = 1.0 - laws[col] / ref if col in laws else np.nan
    return laws


def factor_columns(rows: pd.DataFrame) -> list[str]:
    """The factor columns that actually vary in this campaign."""
    cols = [c for c in rows.columns if c.startswith("factor_")]
    return [c for c in cols if rows[c].nunique(dropna=True) > 1]


def _binned(s: pd.Series) -> pd.Series:
    if pd.api.types.is_numeric_dtype(s) and s.nunique() > FACTOR_BINS:
        return pd.qcut(s, FACTOR_BINS, duplicates="drop", precision=3).astype(str)
    return s.map(lambda v: f"{v:.4g}" if isinstance(v, float) else str(v))


def summary(laws: pd.DataFrame, by: list[str] | None = None) -> pd.DataFrame:
    """Median, p10 and worst reduction (percent) per group, and how many flights."""
    if laws.empty:
        return pd.DataFrame()
    keys = ["law", *(by or [])]
    g = laws.groupby(keys, observed=True)
    out = pd.DataFrame({"flights": g.size()})
    for short in TABLED:
        col = g[f"red_{short}"]
        out[f"{short} median %"] = col.median() * PERCENT
        out[f"{short} p10 %"] = col.quantile(P10) * PERCENT
        out[f"{short} worst %"] = col.min() * PERCENT
    return out.reset_index()


def failures(rows: pd.DataFrame, laws: pd.DataFrame) -> pd.DataFrame:
    """Every failed flight: kind, law, seed, the figure that failed and its reproducer."""
    out = []
    for _, r in rows[rows["status"] != "ok"].iterrows():
        out.append({"kind": "crashed", "law": r["law"], "seed": r["seed"], "detail": r.get("error", ""),
                    "reproducer": r["reproducer"]})
    for _, r in laws[laws["status"] == "ok"].iterrows():
        peak, off_peak = r.get("peak_dyn_m", math.nan), r.get("off_peak_dyn_m", math.nan)
        finite = math.isfinite(r.get("iae_dyn_m_s", math.nan)) and math.isfinite(peak)
        if not finite or (peak > DIVERGED_PEAK_M and not off_peak > DIVERGED_PEAK_M):
            out.append({"kind": "diverged", "law": r["law"], "seed": r["seed"],
                        "detail": f"peak {peak:.3g} m (off {off_peak:.3g} m)", "reproducer": r["reproducer"]})
        elif r["red_iae_dyn"] < 0.0 or r["red_acc_rms"] < 0.0:
            detail = (f"reduction IAE_dyn {r['red_iae_dyn'] * PERCENT:+.1f} %, "
                      f"acceleration RMS {r['red_acc_rms'] * PERCENT:+.1f} %")
            out.append({"kind": "worse than off", "law": r["law"], "seed": r["seed"], "detail": detail,
                        "reproducer": r["reproducer"]})
    return pd.DataFrame(out, columns=["kind", "law", "seed", "detail", "reproducer"])


def report_text(out: Path) -> str:
    """The campaign's report as text (tables per law and per factor, failures with reproducers)."""
    rows = store.read_rows(out)
    if rows.empty:
        return f"{out}: no flights yet"
    laws = paired(rows)
    parts = [f"campaign {rows['campaign'].iloc[0]}: {len(rows)} flights in {out} "
             f"(code {', '.join(sorted(set(rows['code_version'].dropna())))}); "
             f"CPU {rows['cpu_s'].sum():.0f} s, median {rows['cpu_s'].median():.2f} s per flight",
             "", "reductions against off of the same condition and seed (1 - law/off):",
             summary(laws).to_string(index=False, float_format=lambda v: f"{v:.1f}")]
    binned = laws.copy()
    for col in factor_columns(rows):
        binned[col] = _binned(binned[col])
        parts += ["", f"by {col.removeprefix('factor_')}:",
                  summary(binned, [col]).to_string(index=False, float_format=lambda v: f"{v:.1f}")]
    fails = failures(rows, laws)
    parts += ["", f"failures: {len(fails)}"]
    if not fails.empty:
        counts = fails.groupby(["kind", "law"]).size().to_string()
        parts += [counts, ""]
        for _, f in fails.head(FAILURES_SHOWN).iterrows():
            parts.append(f"  {f['kind']:15s} {f['law']:9s} seed {f['seed']}: {f['detail']}\n    {f['reproducer']}")
        if len(fails) > FAILURES_SHOWN:
            parts.append(f"  ... {len(fails) - FAILURES_SHOWN} more in {out / 'failures.csv'}")
    return "\n".join(parts)
