"""A campaign's figures (matplotlib, Agg): reduction per factor, heat map over declared-model error, CDF."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from mission.campaign.report import PERCENT, factor_columns  # noqa: E402

HEAT_BINS = 5
HEAT_CLIP_PERCENT = 100.0
DPI = 110


def plot_campaign(rows: pd.DataFrame, laws: pd.DataFrame, folder: Path) -> list[Path]:
    """Write the figures into ``folder``; returns their paths."""
    folder.mkdir(parents=True, exist_ok=True)
    files = [_cdf(laws, folder / "cdf_reduction.png")]
    for col in factor_columns(rows):
        files.append(_per_factor(laws, col, folder / f"by_{col.removeprefix('factor_')}.png"))
    if {"factor_model_mass_scale", "factor_model_stiffness_scale"} <= set(factor_columns(rows)):
        files.append(_heat(laws, folder / "heat_declared_model.png"))
    return files


def _cdf(laws: pd.DataFrame, path: Path) -> Path:
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for a, short in zip(ax, ("iae_dyn", "acc_rms"), strict=True):
        for law, g in laws.groupby("law"):
            v = np.sort(g[f"red_{short}"].dropna().to_numpy() * PERCENT)
            a.step(v, np.arange(1, len(v) + 1) / max(len(v), 1), where="post", label=str(law))
        a.axvline(0.0, color="k", lw=0.8)
        a.set(xlabel=f"{short} reduction vs off, %", ylabel="fraction of flights", title=f"CDF of {short} reduction")
        a.legend()
    return _save(fig, path)


def _per_factor(laws: pd.DataFrame, col: str, path: Path) -> Path:
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for a, short in zip(ax, ("iae_dyn", "acc_rms"), strict=True):
        for law, g in laws.groupby("law"):
            x = g[col]
            x = x if pd.api.types.is_numeric_dtype(x) else x.astype("category").cat.codes
            a.scatter(x, g[f"red_{short}"] * PERCENT, s=10, label=str(law), alpha=0.7)
        a.axhline(0.0, color="k", lw=0.8)
        a.set(xlabel=col.removeprefix("factor_"), ylabel=f"{short} reduction, %")
        a.legend()
    return _save(fig, path)


def _heat(laws: pd.DataFrame, path: Path) -> Path:
    """Median IAE_dyn reduction per bin of declared-mass x declared-stiffness error (colours clipped at +-100 %:
    a few diverged flights must not wash the map out)."""
    g = laws.dropna(subset=["red_iae_dyn"])
    xe = np.linspace(g["factor_model_mass_scale"].min(), g["factor_model_mass_scale"].max(), HEAT_BINS + 1)
    ye = np.linspace(g["factor_model_stiffness_scale"].min(), g["factor_model_stiffness_scale"].max(), HEAT_BINS + 1)
    bx = pd.cut(g["factor_model_mass_scale"], xe, include_lowest=True, labels=False)
    by = pd.cut(g["factor_model_stiffness_scale"], ye, include_lowest=True, labels=False)
    med = (g["red_iae_dyn"] * PERCENT).groupby([bx, by]).median()
    grid = np.full((HEAT_BINS, HEAT_BINS), np.nan)
    for (i, j), v in med.items():
        grid[int(j), int(i)] = v
    fig, ax = plt.subplots(figsize=(6, 5))
    m = ax.pcolormesh(xe, ye, grid, cmap="RdYlGn", vmin=-HEAT_CLIP_PERCENT, vmax=HEAT_CLIP_PERCENT, shading="flat")
    fig.colorbar(m, ax=ax, label="median IAE_dyn reduction vs off, %")
    ax.set(xlabel="declared / true payload mass", ylabel="declared / true stiffness",
           title="IAE_dyn reduction over declared-model error")
    return _save(fig, path)


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path
