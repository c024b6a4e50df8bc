"""The innovation gate's NIS figure (fusion.gating)."""

from __future__ import annotations

import numpy as np
import pytest

from fusion.gating import InnovationGate


def test_nis_mean_of_consistent_innovations_is_the_dimension() -> None:
    """Innovations drawn from their stated covariance: mean d² ~ 3; scaled covariances show."""
    rng = np.random.default_rng(3)
    cov = np.array([[0.4, 0.1, 0.0], [0.1, 0.3, 0.05], [0.0, 0.05, 0.2]])
    innov = rng.multivariate_normal(np.zeros(3), cov, size=4000)
    for scale, expected in ((1.0, 3.0), (4.0, 0.75)):  # stated 4x too large: NIS 4x too small
        gate = InnovationGate(0.9999)
        for e in innov:
            gate.rejects(float(e @ np.linalg.solve(scale * cov, e)), "em_tip.pose")
        nis = gate.nis_figures()["nis_mean.em_tip.pose"]
        assert nis == pytest.approx(expected, rel=0.08)


def test_rejected_measurements_are_not_in_the_nis() -> None:
    gate = InnovationGate(0.99, relock_after=2)
    assert not gate.rejects(2.0, "slam.pose")
    assert gate.rejects(1e6, "slam.pose") and gate.rejects(1e6, "slam.pose")
    assert not gate.rejects(1e6, "slam.pose")  # re-locked: taken, and counted
    assert gate.nis_figures() == {"nis_mean.slam.pose": pytest.approx((2.0 + 1e6) / 2)}
    assert gate.rejected == {"slam.pose": 2} and gate.relocked == {"slam.pose": 1}
