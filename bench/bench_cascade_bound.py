"""The best IAE_dyn reduction ANY companion can reach through ArduCopter's GUIDED vertical target shaping.

Whatever position, velocity and acceleration targets a companion sends, the ArduCopter-like autopilot (as
ArduCopter's AC_PosControl) moves its own shaped target towards them with the acceleration of that shaped target
changing at most PSC_JERK_Z and staying within WPNAV_ACCEL_Z; its position and velocity are that acceleration's
integrals (``sitl.ac_shaping``). So the shaped target is a triple integrator whose input, the jerk, is bounded,
and every companion law is one choice of that jerk over time.

This script finds the best choice with hindsight: it knows the flight's whole gust in advance, the plant's true
parameters and state, and solves for the jerk that minimises the payload's integral absolute deviation from its
static hanging position (a linear programme: the linear cascade-and-payload model of ``companion.cascade_model``
driven by the recorded gust's drag on both bodies, discretised at ``DT_S``; HiGHS through
``scipy.optimize.linprog``). A causal law, with estimates, cannot do better. The bound is optimistic in the
law's favour: the model has no motor lag, filter or thrust limits, the sqrt controller is linear, and the rest of
the flight (take-off, climbs, landing) is counted as perfect (IAE 0).

    reduction bound = 1 - (optimal IAE_dyn over the gust window) / (off's IAE_dyn over the whole flight)

The window starts at the gust's onset and runs ``TAIL_S`` past its end. Checks printed with it: the linear
model with the target left alone (``off`` in the window) against the real ``off`` flight over the same window,
and the bound with the limits relaxed (PSC_JERK_Z and WPNAV_ACCEL_Z x ``--relax``).

Run: ``python bench/bench_cascade_bound.py [--scenario case1_arducopter] [--first-seed 100] [--seeds 5]``
(about 20 s a seed: one ``off`` flight and three linear programmes).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import scipy.linalg  # noqa: E402
import scipy.optimize  # noqa: E402
import scipy.sparse as sp  # noqa: E402

from companion.cascade_model import CM_PER_M, IF, IQ, IQA, IQV, IZ, IZP, CascadeGains, linear_model  # noqa: E402
from companion.model import AutopilotModel, NominalModel  # noqa: E402
from flightcore.missionfile import load_mission  # noqa: E402
from mission.metrics import compute_metrics, metrics_from_log  # noqa: E402
from mission.simulate import RunSpec, run_one  # noqa: E402
from sitl.params import PlantParams, Scenario, load_scenario  # noqa: E402
from sitl.plant import PlantConstants  # noqa: E402
from sitl.sim import run  # noqa: E402

DT_S = 0.05
"""Step of the discretised model (s); the jerk is held over a step. A finer step lowers the optimum a little
(case 1 seed 0: 0.0149 m s at 0.05 s, 0.0141 at 0.025 s) and made HiGHS's interior point solver stall on some
seeds."""
SOLVER_TIME_LIMIT_S = 300.0
SHAPING_MARGIN = 0.9
"""The programme keeps its jerk and acceleration within this fraction of the limits, so the shaping passes the
target unchanged (as ``companion.laws_cascade`` does)."""
TAIL_S = 15.0
"""How long past the gust's end the window runs (s): the payload settles within a few seconds."""
N_X = 8
"""State: z, vz, z_p, vz_p, the cascade's integrator, the shaped target q, q', q'' (deviations from hover);
``companion.cascade_model``'s indices IZ..IQA (its gust state is an input here: the recorded force)."""
PERCENT = 100.0
WZ = 2
"""Vertical axis of the logged wind and state."""


def continuous(g: CascadeGains, p: PlantParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, E) of x' = A x + B u + E f: ``cascade_model.linear_model`` of the plant's true vehicle, its gust
    state turned into the input f, the gust's drag on the UAV (N; the payload's share follows from the drag
    areas, as there)."""
    if p.payload.damping_n_s_m != 0.0:
        raise ValueError("the cascade's linear model has no attachment damping; this plant has some")
    aero = p.aero
    truth = NominalModel(uav_mass_kg=p.body.mass_kg, payload_mass_kg=p.payload.mass_kg,
                         stiffness_n_m=p.payload.stiffness_n_m, rest_length_m=p.payload.rest_length_m,
                         g_m_s2=p.body.g_m_s2, air_density_kg_m3=aero.air_density_kg_m3,
                         uav_drag_cd_area_m2=aero.uav_cd * aero.uav_area_z_m2,
                         payload_drag_cd_area_m2=aero.payload_cd * aero.payload_area_z_m2,
                         thrust_max_n=p.actuator.thrust_max_n)
    a, b = linear_model(g, truth, GUST_TAU_UNUSED_S)
    return a[:N_X, :N_X], b[:N_X], a[:N_X, IF]


GUST_TAU_UNUSED_S = 1.0
"""``linear_model``'s gust correlation time: it sets only the gust state's own row, which is dropped here."""


def discrete(a: np.ndarray, b: np.ndarray, e: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation of (A, [B E]) over ``dt`` (s)."""
    n = N_X
    big = np.zeros((n + 2, n + 2))
    big[:n, :n] = a * dt
    big[:n, n] = b * dt
    big[:n, n + 1] = e * dt
    x = scipy.linalg.expm(big)
    return x[:n, :n], x[:n, n], x[:n, n + 1]


def simulate_free(ad: np.ndarray, ed: np.ndarray, f: np.ndarray) -> np.ndarray:
    """The payload's deviation (m) with the target left alone (u = 0): ``off`` in the window."""
    x = np.zeros(N_X)
    out = np.empty(len(f))
    for k in range(len(f)):
        x = ad @ x + ed * f[k]
        out[k] = x[IZP]
    return out


def optimal_iae(ad: np.ndarray, bd: np.ndarray, ed: np.ndarray, f: np.ndarray, jerk_max: float,
                accel_max: float, vel_range: tuple[float, float], pos_err_max: float) -> tuple[float, np.ndarray]:
    """min sum |z_p,k| DT_S over x_{k+1} = Ad x_k + Bd u_k + Ed f_k, x_0 = 0, |u_k| <= jerk_max,
    |q''_k| <= accel_max (a linear programme; variables u (N), x_1..x_N (N x 8), s (N) with |z_p,k| <= s_k)."""
    n = len(f)
    per = 1 + N_X + 1  # stage k's variables side by side (u_k, x_{k+1}, s_{k+1}): a banded constraint matrix
    nv = n * per
    iu, ix, isl = 0, 1, 1 + N_X
    col = np.arange(n) * per
    # equalities: x_{k+1} - Ad x_k - Bd u_k = Ed f_k
    rows, cols, vals = [], [], []
    for i in range(N_X):
        r = np.arange(n) * N_X + i
        rows += [r, r]
        cols += [col + ix + i, col + iu]
        vals += [np.ones(n), np.full(n, -bd[i])]
        for j in range(N_X):
            if ad[i, j] != 0.0:
                rows.append(r[1:])
                cols.append(col[:-1] + ix + j)
                vals.append(np.full(n - 1, -ad[i, j]))
    a_eq = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n * N_X, nv))
    b_eq = np.outer(f, ed).ravel()
    # |z_p,k| <= s_k
    r = np.arange(n)
    sel = sp.csr_matrix((np.ones(n), (r, col + ix + IZP)), shape=(n, nv))
    s_m = sp.csr_matrix((np.ones(n), (r, col + isl)), shape=(n, nv))
    q_z = sp.csr_matrix((np.r_[np.ones(n), -np.ones(n)], (np.r_[r, r], np.r_[col + ix + IQ, col + ix + IZ])),
                        shape=(n, nv))
    a_ub = sp.vstack([sel - s_m, -sel - s_m, q_z, -q_z], format="csr")
    b_ub = np.r_[np.zeros(2 * n), np.full(2 * n, pos_err_max)]
    cost = np.zeros(nv)
    cost[col + isl] = DT_S
    lo, hi = np.full(nv, -np.inf), np.full(nv, np.inf)
    lo[col + iu], hi[col + iu] = -jerk_max, jerk_max
    lo[col + ix + IQA], hi[col + ix + IQA] = -accel_max, accel_max
    lo[col + ix + IQV], hi[col + ix + IQV] = vel_range
    lo[col + isl] = 0.0
    bounds = np.column_stack([lo, hi])
    res = scipy.optimize.linprog(cost, A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=b_eq, bounds=bounds, method="highs-ipm",
                                  options={"time_limit": SOLVER_TIME_LIMIT_S})
    if res.status != 0:
        raise RuntimeError(f"linear programme failed: {res.message}")
    stages = res.x.reshape(n, per)
    return float(res.fun), np.column_stack([stages[:, iu], stages[:, ix:isl]])


def gust_forces(log: dict, c: PlantConstants, t_grid: np.ndarray) -> np.ndarray:
    """The gust's drag on the UAV (N) at ``t_grid``, from the logged vertical air velocity with the UAV still (its
    own motion is a small damping, left out)."""
    w = np.interp(t_grid, log["t"], log["wind"][:, WZ])
    return c.kd_z * w * np.abs(w)


def window_iae(log: dict, t0: float, t1: float) -> float:
    """The flight's IAE_dyn over [t0, t1] (m s), by ``mission.metrics``."""
    keep = (log["t"] >= t0) & (log["t"] <= t1)
    return compute_metrics(log["t"][keep], log["state"][keep, 6], log["azp"][keep], log["state"][keep, 0:3],
                           log["ref"][keep, 0:3], float(log["rest_length_m"]), float(log["sag_m"]),
                           t0).iae_dyn_m_s


class PlannedOffset:
    """The mission's reference with the programme's target offset added to its height over the window: the
    offset's jerk is held over each step, its acceleration, velocity and position integrated exactly."""

    def __init__(self, base, t0: float, plan: np.ndarray) -> None:  # noqa: ANN001 - a flightcore Trajectory
        self.base, self.t0, self.plan = base, t0, plan

    def __getattr__(self, name: str):  # noqa: ANN204 - everything else is the mission's
        return getattr(self.base, name)

    def sample(self, t_s: float):  # noqa: ANN201 - a flightcore RefSample
        r = self.base.sample(t_s)
        k = int((t_s - self.t0) // DT_S)
        if t_s <= self.t0 or k >= len(self.plan):
            return r
        tau = t_s - (self.t0 + k * DT_S)
        q, qv, qa = (0.0, 0.0, 0.0) if k == 0 else (self.plan[k - 1, 1 + IQ], self.plan[k - 1, 1 + IQV],
                                                      self.plan[k - 1, 1 + IQA])
        j = self.plan[k, 0]
        dz = (q + qv * tau + qa * tau**2 / 2.0 + j * tau**3 / 6.0, qv + qa * tau + j * tau**2 / 2.0, qa + j * tau)
        pos, vel, acc = (tuple(v + (d if i == WZ else 0.0) for i, v in enumerate(vec))
                         for vec, d in zip((r.pos, r.vel, r.acc), dz, strict=True))
        return r._replace(pos=pos, vel=vel, acc=acc)


def replay(scenario: Scenario, seed: int, t0: float, plan: np.ndarray) -> tuple[float, float]:
    """IAE_dyn (m s) and payload acceleration RMS (m/s/s) of the SITL flying the plan open loop."""
    ref = load_mission(scenario.mission).to_trajectory()
    m = metrics_from_log(run(scenario, PlannedOffset(ref, t0, plan), seed=seed))
    return m.iae_dyn_m_s, m.payload_acc_rms_m_s2


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="case1_arducopter")
    ap.add_argument("--first-seed", type=int, default=100)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--relax", type=float, default=10.0, help="factor on both limits for the relaxed bound")
    ap.add_argument("--replay", action="store_true", help="also fly the default-limits plan open loop on the SITL")
    a = ap.parse_args()
    sc = load_scenario(a.scenario)
    acp = sc.autopilot.arducopter
    apm = AutopilotModel("arducopter", acp.PSC_POSZ_P, acp.PSC_VELZ_P, acp.PSC_ACCZ_P, acp.PSC_ACCZ_I,
                         acp.PSC_JERK_Z, acp.WPNAV_ACCEL_Z)
    c = PlantConstants.from_params(sc.plant)
    gust = sc.gust
    t0, t1 = gust.t_on_s, min(sc.duration_s, gust.t_off_s + gust.ramp_s + TAIL_S)
    vel_range = (-acp.WPNAV_SPEED_DN / CM_PER_M, acp.WPNAV_SPEED_UP / CM_PER_M)
    pos_err_max = apm.WPNAV_ACCEL_Z / CM_PER_M / apm.PSC_POSZ_P**2  # the sqrt controller's linear range
    t_grid = t0 + DT_S * np.arange(1, round((t1 - t0) / DT_S) + 1)
    rows = {"default": apm, f"x{a.relax:g}": replace(apm, PSC_JERK_Z=apm.PSC_JERK_Z * a.relax,
                                                      WPNAV_ACCEL_Z=apm.WPNAV_ACCEL_Z * a.relax)}
    print(f"{a.scenario}: PSC_JERK_Z {apm.PSC_JERK_Z} m/s^3, WPNAV_ACCEL_Z {apm.WPNAV_ACCEL_Z} cm/s^2; "
          f"window {t0:.0f}-{t1:.0f} s; thrust scale {sc.plant.actuator.thrust_max_n} N")
    bounds: dict[str, list[float]] = {k: [] for k in rows}
    for seed in range(a.first_seed, a.first_seed + a.seeds):
        off = run_one(RunSpec(a.scenario, "off", seed, keep_log=True))
        log = off["log"]
        f = gust_forces(log, c, t_grid)
        line = [f"seed {seed}: off IAE_dyn {off['iae_dyn_m_s']:.3f} m s (window {window_iae(log, t0, t1):.3f}"]
        for name, m in rows.items():
            g = CascadeGains.from_autopilot(m, sc.plant.actuator.thrust_max_n)
            ad, bd, ed = discrete(*continuous(g, sc.plant), DT_S)
            if name == "default":
                line[0] += f", linear model {float(np.sum(np.abs(simulate_free(ad, ed, f))) * DT_S):.3f})"
            best, plan = optimal_iae(ad, bd, ed, f, SHAPING_MARGIN * m.PSC_JERK_Z,
                                     SHAPING_MARGIN * m.WPNAV_ACCEL_Z / CM_PER_M, vel_range, pos_err_max)
            red = PERCENT * (1.0 - best / off["iae_dyn_m_s"])
            bounds[name].append(red)
            line.append(f"limits {name}: best window IAE {best:.3f}, bound {red:.1f} %")
            if a.replay and name == "default":
                iae, acc = replay(sc, seed, t0, plan)
                own = PERCENT * (1.0 - iae / off["iae_dyn_m_s"])
                line.append(f"plan flown open loop on the SITL: IAE_dyn {iae:.3f} ({own:.1f} %), acceleration "
                            f"{acc / off['payload_acc_rms_m_s2']:.2f} x off")
        print("; ".join(line), flush=True)
    for name, red in bounds.items():
        print(f"{a.scenario} limits {name}: reduction bound median {statistics.median(red):.1f} %, "
              f"best seed {max(red):.1f} %, worst seed {min(red):.1f} % ({len(red)} seeds)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
