"""The EKF's bias states are the smoother's model: on a linear problem without latency or
robust kernel the filter's estimate equals the fixed-lag smoother's newest state."""

from __future__ import annotations

import numpy as np
import pytest

from fusion.ekf_fuser import EkfNode
from fusion.factor_graph import FactorGraphConfig, FixedLagGraph
from fusion.fuser_inputs import FuserInputParams

RATE = 50.0


def test_the_ekf_with_a_bias_state_equals_the_smoother_on_a_linear_problem() -> None:
    params = FuserInputParams(absolute=("slam", "elm"), absolute_correlation_s=(1.0, 0.3),
                              absolute_bias_fraction=(0.6, 0.0), rate_hz=RATE,
                              initial_position_mm=(0.0, 0.0, 90.0))
    node = EkfNode("ekf", params, None)
    st = node.initial_state(np.random.default_rng(0))
    g = FixedLagGraph(FactorGraphConfig(rate_hz=RATE, lag_s=1.0, kernel="none",
                                        bias_sources=("slam",),
                                        bias_correlation_s=((1.0, 1.0, 1.0),)),
                      np.array([0.0, 0.0, 90.0]))
    rng = np.random.default_rng(4)
    c, q = np.diag([0.3, 0.4, 0.2]), np.eye(3) * 0.05 ** 2
    truth, bias = np.array([0.0, 0.0, 90.0]), np.zeros(3)
    for k in range(150):
        step = np.array([0.1, -0.05, 0.02])
        truth = truth + step
        motion = step + rng.normal(0, 0.05, 3)
        g.add_state(k, motion if k else None, q if k else None)
        if k:  # the graph's first state is the prior alone
            node._predict(st, motion, q)
        bias = 0.98 * bias + rng.normal(0, 0.1, 3)
        if k % 2 == 0 and k >= 10:  # SLAM from 0.2 s on, biased
            z = truth + bias + rng.normal(0, 0.3, 3)
            assert g.add_position(k / RATE, z, 0.4 * c, "slam", bias_cov_mm2=0.6 * c)
            assert node._update(st, z, 0.4 * c, "slam", bias_cov=0.6 * c)
        if k % 5 == 0:  # an unbiased stream
            z = truth + rng.normal(0, 0.5, 3)
            assert g.add_position(k / RATE, z, c, "elm")
            assert node._update(st, z, c, "elm")
        g.update()
        assert st.kf.x[:3] == pytest.approx(g.estimate, abs=1e-6)
    assert st.kf.P[:3, :3] == pytest.approx(g.cov, abs=1e-6)
    assert set(st.bias_cov) == {"slam"} and st.kf.dim_x == 6


def test_a_bias_share_needs_a_correlation_time() -> None:
    with pytest.raises(ValueError, match="slam.*absolute_correlation_s"):
        FuserInputParams(absolute=("slam",), absolute_bias_fraction=(0.5,))
    with pytest.raises(ValueError, match="absolute_bias_fraction"):
        FuserInputParams(absolute=("slam",), absolute_correlation_s=(1.0,),
                         absolute_bias_fraction=(1.5,))
