"""A model change (an identified payload) gives the Kalman filter its priors back on what it learnt through the
old model: the payload's state and the gust force (``PayloadKalman.set_model``, docs/estimation.md)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from companion.kalman import GUST_FORCE_INIT_STD_N, PAYLOAD_VEL_INIT_STD_M_S, X_GUST, X_VZP, X_ZP, PayloadKalman
from companion.model import load_config
from flightcore.records import Telemetry

PERIOD_S = 0.02
HOVER_Z_M = 5.0


def _hover(t_s: float, thrust_n: float) -> Telemetry:
    return Telemetry(t_s, (0.0, 0.0, HOVER_Z_M), t_s, (0.0, 0.0, 0.0), t_s, (0.0, 0.0, 0.0), t_s, (0.0, 0.0, 0.0),
                     t_s, (0.0, 0.0, 9.81), t_s, (0.0, 0.0, 0.0), t_s, thrust_n, t_s)


def test_set_model_restores_the_payload_and_gust_priors_and_keeps_the_uav_s() -> None:
    cfg = load_config("paper_case1", "realistic")
    kf = PayloadKalman(cfg.model, cfg.kalman)
    thrust = cfg.model.total_mass_kg * cfg.model.g_m_s2
    for i in range(500):  # 10 s of hover: the filter is sure of the payload it models
        kf.update(_hover(i * PERIOD_S, thrust))
    before = kf.bank.P.copy()
    assert (before[:, X_ZP, X_ZP] < 0.1 * cfg.kalman.init_payload_std_m**2).all()
    kf.set_model(replace(cfg.model, stiffness_n_m=1.3 * cfg.model.stiffness_n_m))
    after = kf.bank.P
    for row, std in ((X_ZP, cfg.kalman.init_payload_std_m), (X_VZP, PAYLOAD_VEL_INIT_STD_M_S),
                     (X_GUST, GUST_FORCE_INIT_STD_N)):
        assert np.allclose(after[:, row, row], std**2)
        off_diagonal = np.delete(after[:, row, :], row, axis=1)
        assert not off_diagonal.any()
    assert np.array_equal(after[:, :2, :2], before[:, :2, :2])  # the UAV's own state is not the model's
    assert all(np.all(np.linalg.eigvalsh(p) > 0.0) for p in after)  # still a covariance
    est = kf.update(_hover(500 * PERIOD_S, thrust))
    assert est is not None and np.isfinite(est.zp_m)
