"""The robustness campaign's subset table (docs/campaigns.md): improved against off of the same condition and seed.

Run: ``python bench/campaign_subsets.py runs/robustness3`` (a folder of ``mission/campaigns/robustness.toml``).
"""

import glob
import sys

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

PERCENT = 100.0
HEADER = ("| subset | flights | IAE_dyn median % | p10 % | worst % | acc RMS median % | acc worse than off "
          "| any worse than off |")


def main() -> int:
    files = glob.glob(f"{sys.argv[1]}/**/*.parquet", recursive=True)
    df = pd.concat([pq.read_table(f).to_pandas() for f in files], ignore_index=True)
    off = df[df.law == "off"].set_index(["condition_key"])
    imp = df[df.law == "improved"].copy()
    imp["red"] = PERCENT * (1 - imp.iae_dyn_m_s.values / off.loc[imp.condition_key, "iae_dyn_m_s"].values)
    off_acc = off.loc[imp.condition_key, "payload_acc_rms_m_s2"].values
    imp["accred"] = PERCENT * (1 - imp.payload_acc_rms_m_s2.values / off_acc)
    jitter = imp.factor_link_jitter_ms.fillna(0) > 0
    loss = imp.factor_link_loss.fillna(0) > 0
    lossy, ideal = loss | jitter, imp.factor_sensors == "ideal"
    ms, ks = imp.factor_model_mass_scale, imp.factor_model_stiffness_scale
    subsets = [("all", np.ones(len(imp), bool)), ("ideal sensors, perfect link", ideal & ~lossy),
               ("realistic sensors, perfect link", ~ideal & ~lossy),
               ("ideal sensors, lossy or late link", ideal & lossy),
               ("realistic sensors, lossy or late link", ~ideal & lossy),
               ("declared m_p > x1.1 and k_p < x0.9", (ms > 1.1) & (ks < 0.9)),
               ("declared model within +-10 %", (abs(ms - 1) <= 0.1) & (abs(ks - 1) <= 0.1)),
               ("20 ms jitter", jitter), ("10 % loss, no jitter", loss & ~jitter)]
    print(HEADER)
    print("|---|---|---|---|---|---|---|---|")
    for name, m in subsets:
        s = imp[np.asarray(m)]
        worse = ((s.accred < 0) | (s.red < 0)).sum()
        print(f"| {name} | {len(s)} | {s.red.median():.1f} | {np.percentile(s.red, 10):.1f} | {s.red.min():.0f} "
              f"| {s.accred.median():.1f} | {(s.accred < 0).sum()} | {worse} |")
    print(f"CPU {df.cpu_s.sum():.0f} s, median {df.cpu_s.median():.2f} s per flight; code {df.code_version.iloc[0]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
