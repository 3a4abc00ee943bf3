"""Tables and JSON of experiment results (shared by ``simulate`` and ``fly``)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from mission.metrics import METRIC_KEYS

REDUCTION_KEYS = ("iae_lit_m_s", "iae_dyn_m_s", "peak_dyn_m", "payload_acc_rms_m_s2")


def summarize(runs: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per law: mean and worst (largest) of each metric over seeds, and mean reductions against ``off``.

    The reduction of a metric is 1 - mean(law) / mean(off) over the same seeds.
    """
    laws: dict[str, list[dict[str, Any]]] = {}
    for r in runs:
        laws.setdefault(r["attenuation"], []).append(r)
    out: dict[str, dict[str, Any]] = {}
    for law, rs in laws.items():
        s: dict[str, Any] = {"seeds": len(rs)}
        for k in METRIC_KEYS:
            vals = np.array([r[k] for r in rs], dtype=float)
            ok = vals[np.isfinite(vals)]
            s[k] = {
                "mean": float(ok.mean()) if len(ok) else math.nan,
                "worst": float(ok.max()) if len(ok) else math.nan,
            }
        out[law] = s
    if "off" in out:
        off = out["off"]
        for s in out.values():
            s["reduction"] = {
                k: (1.0 - s[k]["mean"] / off[k]["mean"]) if off[k]["mean"] else math.nan
                for k in REDUCTION_KEYS
            }
            s["track_ratio"] = s["uav_track_rms_m"]["mean"] / off["uav_track_rms_m"]["mean"]
    return out


def format_table(summary: dict[str, dict[str, Any]], title: str = "") -> str:
    """A fixed-width text table: mean (worst) of each metric per law, then reductions against off."""
    cols = [
        ("IAE_lit m s", "iae_lit_m_s", 1.0, "{:.3f}"),
        ("IAE_dyn m s", "iae_dyn_m_s", 1.0, "{:.3f}"),
        ("peak_dyn mm", "peak_dyn_m", 1e3, "{:.1f}"),
        ("acc_rms m/s2", "payload_acc_rms_m_s2", 1.0, "{:.3f}"),
        ("track mm", "uav_track_rms_m", 1e3, "{:.1f}"),
        ("est_err mm", "observer_rms_m", 1e3, "{:.2f}"),
    ]
    lines = [title] if title else []
    head = f"{'law':10s}" + "".join(f"{c[0]:>20s}" for c in cols)
    lines += [head, "-" * len(head)]
    for law, s in summary.items():
        cells = []
        for _, key, scale, fmt in cols:
            cells.append(f"{fmt.format(s[key]['mean'] * scale)} ({fmt.format(s[key]['worst'] * scale)})")
        lines.append(f"{law:10s}" + "".join(f"{c:>20s}" for c in cells))
    if any("reduction" in s for s in summary.values()):
        lines.append("")
        lines.append(
            f"{'vs off':10s}" + "".join(f"{k:>22s}" for k in REDUCTION_KEYS) + f"{'track x off':>14s}"
        )
        for law, s in summary.items():
            if law == "off" or "reduction" not in s:
                continue
            red = "".join(f"{100 * s['reduction'][k]:>21.1f}%" for k in REDUCTION_KEYS)
            lines.append(f"{law:10s}{red}{s['track_ratio']:>14.2f}")
    lines.append("mean (worst) over seeds; reductions are 1 - mean(law)/mean(off)")
    return "\n".join(lines)


def write_json(
    path: str | Path,
    scenario: str,
    mission: str,
    transport: str,
    sensors: str,
    runs: list[dict[str, Any]],
    **extra: Any,
) -> None:
    """The results file: {scenario, mission, transport, sensors, runs: [...]} (+ summary and extras)."""
    clean = [{k: v for k, v in r.items() if k != "log"} for r in runs]
    doc = {
        "scenario": scenario,
        "mission": mission,
        "transport": transport,
        "sensors": sensors,
        "runs": clean,
        "summary": summarize(clean),
        **extra,
    }
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_suffix(p.suffix + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2, allow_nan=True) + "\n")
    tmp.replace(p)
