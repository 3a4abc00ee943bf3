"""A receding-horizon (model-predictive) planner of the target's jerk for ArduCopter's vertical cascade.

The cascade law's LQR (``companion.cascade_model.lqr_gain``) does not know the shaping limits: its jerk and the
target's acceleration are clipped to them after the fact, and a gain strong enough to matter winds up against
the clip and rings (case 1's seed 0 gust on the linear model, the exact state: weights that cut the payload's IAE
by 76 % unclipped give 3 times ``off``'s once clipped; ``tests/test_cascade_mpc.py``). This module plans within
them: every ``solve`` minimises, over a horizon of ``n``
steps of ``h`` seconds (the jerk held over each step), the same quadratic cost the LQR minimises,

    sum_k x_k' Q h x_k + u_k' R h u_k  +  x_n' P x_n,

subject to |u_k + j_base| <= j_max and |q''_k + a_base| <= a_max (the nominal target's jerk and acceleration
``*_base`` held over the horizon), with x_{k+1} = Ad x_k + Bd u_k the linear model of
``cascade_model.linear_model`` (the gust force as its first-order Markov state: the prediction) discretised
with a zero-order hold. P solves the discrete Riccati equation of the same weights, so that where no limit binds
the plan's first jerk is the discrete LQR's.

The programme is condensed onto the n jerks (x eliminated): min 1/2 U' H U + (G x0)' U subject to
lo <= C U <= hi with C = [I; S_a] (S_a: the target's acceleration at each step). It is solved by the
alternating-direction method of multipliers (the iteration of OSQP, in plain numpy: one n x n matrix, factorised
when the model changes; a fixed number of iterations from the last plan shifted by one step), so the cost per
solve is bounded and known (``bench/bench_cascade_mpc.py``).

What it is worth (scratch runs on the linear model, case 1's seed 0 gust, the exact state and gust force; IAE of
the payload over the gust window against the model's own ``off``): the clipped LQR with the shipped weights
41.5 %; the planner with the same weights 39 % (no limit binds much with them); with stronger weights 54-55 %
where the clipped LQR goes to 3 x ``off``; the planner told the gust force's next 1.5 s exactly 89 % (shipped
weights) to 96 %. Predictions from the force's own past did not close that gap: holding it 52 %, an exponential
of 2 s 54 %, a damped trend 14 %, an AR(3) model fitted to the same record 50-55 % (its coefficients at 50 ms,
0.99, -0.08, 0.05, are nearly a random walk's: the Dryden gust's drag is not predictable from its history beyond
persistence). The rest of the gap to the hindsight bound is the gust's future, not the planning.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from companion.cascade_model import IQA


@dataclass(frozen=True)
class MpcParams:
    """The horizon and the solver's settings."""

    steps: int = 20
    """Horizon length in steps (1 s: the gust force's prediction is worth little further out)."""
    step_s: float = 0.05
    """Length of a step (s): the jerk is held over it."""
    replan_s: float = 0.01
    """How often the law plans again (s; every 100 Hz frame); in between it holds the plan's first jerk.
    Every 50 ms: case 1, seeds 0-4, the payload's acceleration up to 1.01 x ``off``'s, against 0.90."""
    iterations: int = 30
    """ADMM iterations per solve (warm-started: the plan moves little in one frame)."""
    rho: float = 1.0
    """ADMM penalty, relative to the mean diagonal of H (the programme's own scale)."""
    relaxation: float = 1.6
    """ADMM over-relaxation (OSQP's default)."""
    sigma: float = 1e-6
    """Proximal regularisation of the U update (keeps the factorised matrix definite)."""


def zoh(a: np.ndarray, b: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation of x' = A x + b u over ``dt_s`` (a single input)."""
    n = a.shape[0]
    big = np.zeros((n + 1, n + 1))
    big[:n, :n] = a * dt_s
    big[:n, n] = b * dt_s
    e = scipy.linalg.expm(big)
    return e[:n, :n], e[:n, n]


class CascadeMpc:
    """The condensed programme of one model and its solver state (module docstring)."""

    def __init__(self, a: np.ndarray, b: np.ndarray, q: np.ndarray, r: float, p: MpcParams) -> None:
        self.p = p
        n, h = p.steps, p.step_s
        ad, bd = zoh(a, b, h)
        qd, rd = q * h, r * h
        terminal = scipy.linalg.solve_discrete_are(ad, bd[:, None], qd, np.array([[rd]]))
        nx = a.shape[0]
        powers = [np.eye(nx)]
        for _ in range(n):
            powers.append(ad @ powers[-1])
        impulse = [pw @ bd for pw in powers]  # effect of a jerk held over one step, k steps later
        hess = rd * np.eye(n)
        lin = np.zeros((n, nx))
        acc_u = np.zeros((n, n))
        acc_x = np.zeros((n, nx))
        for k in range(n):
            su = np.column_stack([impulse[k - j] if j <= k else np.zeros(nx) for j in range(n)])
            w = terminal if k == n - 1 else qd
            hess += su.T @ w @ su
            lin += su.T @ w @ powers[k + 1]
            acc_u[k] = su[IQA]
            acc_x[k] = powers[k + 1][IQA]
        self.hess, self.lin, self.acc_u, self.acc_x = hess, lin, acc_u, acc_x
        self.c = np.vstack([np.eye(n), acc_u])
        self.rho = p.rho * float(np.mean(np.diag(hess)))
        self.kkt_inv = np.linalg.inv(hess + p.sigma * np.eye(n) + self.rho * self.c.T @ self.c)
        self.discrete_lqr = (bd @ terminal @ ad) / (rd + bd @ terminal @ bd)
        """The discrete LQR's gain of the same weights: the plan's first jerk where no limit binds."""
        self.reset()

    def reset(self) -> None:
        """Forget the last plan (the next solve starts cold)."""
        n = self.p.steps
        self.u = np.zeros(n)
        self.z = np.zeros(2 * n)
        self.y = np.zeros(2 * n)

    def solve(self, x0: np.ndarray, jerk_lo: float, jerk_hi: float, acc_lo: float, acc_hi: float) -> np.ndarray:
        """The planned jerks (m/s/s/s, one a step) from the state ``x0`` within [jerk_lo, jerk_hi] and the
        target offset's acceleration within [acc_lo, acc_hi] at every step."""
        n, p = self.p.steps, self.p
        grad = self.lin @ x0
        free = self.acc_x @ x0
        lo = np.concatenate([np.full(n, jerk_lo), acc_lo - free])
        hi = np.concatenate([np.full(n, jerk_hi), acc_hi - free])
        u = np.concatenate([self.u[1:], self.u[-1:]])
        y = np.concatenate([self.y[1:n], self.y[n - 1:n], self.y[n + 1:], self.y[-1:]])
        z = np.clip(self.c @ u, lo, hi)
        rho, alpha, sigma = self.rho, p.relaxation, p.sigma
        for _ in range(p.iterations):
            u_new = self.kkt_inv @ (sigma * u - grad + self.c.T @ (rho * z - y))
            z_relaxed = alpha * (self.c @ u_new) + (1.0 - alpha) * z
            z_new = np.clip(z_relaxed + y / rho, lo, hi)
            y = y + rho * (z_relaxed - z_new)
            u = alpha * u_new + (1.0 - alpha) * u
            z = z_new
        self.u, self.z, self.y = u, z, y
        return np.clip(u, jerk_lo, jerk_hi)
