"""Figures analogous to the paper's 3-11 and A1-A2, from run records that kept their logs (seed 0 of each law)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

DPI = 110
COLOURS = {"off": "tab:blue", "paper": "tab:orange", "improved": "tab:green"}


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def plot_runs(runs: list[dict[str, Any]], out_dir: str | Path, scenario: str) -> list[Path]:
    """Write the figures for one scenario into ``out_dir``; returns the files."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    logs = {r["attenuation"]: r["log"] for r in runs if "log" in r}
    files: list[Path] = []
    if not logs:
        return files
    any_log = next(iter(logs.values()))
    lb, sag = float(any_log["rest_length_m"]), float(any_log["sag_m"])

    # Fig. 3a / 5 / 9 / A1: 3-D path of reference, UAV and payload
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    base = logs.get("off", any_log)
    ref, st = base["ref"], base["state"]
    ax.plot(ref[:, 0], ref[:, 1], ref[:, 2], "r-", lw=1, label="desired")
    ax.plot(st[:, 0], st[:, 1], st[:, 2], "b-", lw=1, label="UAV")
    ax.plot(st[:, 0], st[:, 1], st[:, 6], "k--", lw=1, label="payload")
    ax.set_xlabel("x north (m)")
    ax.set_ylabel("y west (m)")
    ax.set_zlabel("z up (m)")
    ax.legend()
    ax.set_title(f"{scenario}: 3-D path (no attenuation)")
    files.append(_save(fig, out / f"{scenario}_path3d.png"))

    # Fig. 3b / 6 / 10 / A2: vertical trajectories
    fig, ax = plt.subplots(figsize=(8, 4))
    t = base["t"]
    ax.plot(t, ref[:, 2], "r-", lw=1, label="desired z_d")
    ax.plot(t, st[:, 2], "b-", lw=1, label="UAV z")
    ax.plot(t, st[:, 6], "k--", lw=1, label="payload z_p")
    ax.plot(t, ref[:, 2] - lb - sag, "m:", lw=1, label="static hanging z_d - l_b - delta")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("height (m)")
    ax.legend(loc="lower right")
    ax.set_title(f"{scenario}: vertical trajectories (no attenuation)")
    files.append(_save(fig, out / f"{scenario}_vertical.png"))

    # Fig. 7 / A2a: estimate vs truth
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for law, log in logs.items():
        if "diag_zp_hat_m" in log:
            axes[0].plot(log["frame_t"], log["diag_zp_hat_m"] - log["frame_zp"], lw=0.8, label=law,
                         color=COLOURS.get(law))
    axes[0].set_ylabel("z_p estimate - truth (m)")
    axes[0].legend()
    if "diag_zp_hat_m" in base:
        axes[1].plot(base["frame_t"], base["frame_zp"], "k--", lw=1, label="payload (truth)")
        axes[1].plot(base["frame_t"], base["diag_zp_hat_m"], "g-.", lw=1, label="estimate")
        axes[1].legend()
    axes[1].set_xlabel("t (s)")
    axes[1].set_ylabel("z_p (m)")
    axes[0].set_title(f"{scenario}: payload estimate")
    files.append(_save(fig, out / f"{scenario}_estimate.png"))

    # Fig. 8: disturbance estimate d_est = z_p_hat - (z_d - l_b)
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for law, log in logs.items():
        if "diag_d_est_m" in log and np.isfinite(log["diag_d_est_m"]).any():
            ax.plot(log["frame_t"], log["diag_d_est_m"], lw=0.8, label=f"d_est ({law})", color=COLOURS.get(law))
        if "diag_correction_m" in log and np.isfinite(log["diag_correction_m"]).any():
            ax.plot(log["frame_t"], log["diag_correction_m"], lw=0.8, ls="--", label=f"z correction ({law})",
                    color=COLOURS.get(law))
    ax.set_xlabel("t (s)")
    ax.set_ylabel("m")
    ax.legend(fontsize=8)
    ax.set_title(f"{scenario}: disturbance estimate and setpoint correction")
    files.append(_save(fig, out / f"{scenario}_disturbance_estimate.png"))

    # Fig. 9 / 11 / A2b: payload deviation from the hanging position, per law
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for law, log in logs.items():
        dev = log["state"][:, 6] - (log["ref"][:, 2] - lb - sag)
        axes[0].plot(log["t"], dev, lw=0.8, label=law, color=COLOURS.get(law))
        axes[1].plot(log["t"], log["azp"], lw=0.6, label=law, color=COLOURS.get(law))
    axes[0].set_ylabel("z_p - (z_d - l_b - delta) (m)")
    axes[1].set_ylabel("payload accel (m/s^2)")
    axes[1].set_xlabel("t (s)")
    axes[0].legend()
    axes[0].set_title(f"{scenario}: payload deviation and acceleration with and without attenuation")
    files.append(_save(fig, out / f"{scenario}_payload_deviation.png"))

    # Fig. 4: the gust
    fig, ax = plt.subplots(figsize=(8, 3))
    ax.plot(base["t"], base["wind"][:, 2], lw=0.8)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("vertical gust w (m/s, up)")
    ax.set_title(f"{scenario}: Dryden vertical gust (seed 0)")
    files.append(_save(fig, out / f"{scenario}_gust.png"))
    return files
