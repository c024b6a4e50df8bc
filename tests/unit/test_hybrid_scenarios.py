"""The §6.6.3 scenarios' hybrid compensator follows Eq. 6.42-6.43 as printed (dp_e in mm)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from controllers.cc_model import cc_step
from controllers.hybrid_cc_gp import HybridNode, HybridParams
from hil.messages import ActuatorCommand, Target, TipPose
from hil.scenario.loader import load


class _Ctx:
    """The node's context: state, latest inputs by port, emitted commands."""

    def __init__(self, node: HybridNode) -> None:
        self.state = node.initial_state(np.random.default_rng(0))
        self.inputs: dict[str, Any] = {}
        self.commands: list[np.ndarray] = []
        self.time_s = 0.0

    def latest(self, port: str) -> Any:
        return self.inputs.get(port)

    def emit(self, port: str, msg: Any) -> None:
        assert port == "command" and isinstance(msg, ActuatorCommand)
        self.commands.append(np.asarray(msg.position))


def _step_ratio(params: HybridParams, short_mm: float, steps: int = 30) -> float:
    """|du| of the last step over the CC step from the same u, for a tip stuck ``short_mm``
    from a held target: every sample says the step fell short by the whole dp* (Eq. 6.42,
    dz = 0)."""
    u0 = np.full(3, 600.0)
    node = HybridNode("h", params, u0, np.zeros(3), np.full(3, 1500.0))
    ctx = _Ctx(node)
    tip = np.array([0.0, 0.0, 95.0])
    target = tip + np.array([short_mm, 0.0, 0.0])
    for k in range(steps):
        ctx.time_s = 0.05 * k
        ctx.inputs["feedback"] = TipPose(t_sample_s=ctx.time_s, position_mm=tip)
        node._on_target(ctx, Target(t_sample_s=ctx.time_s, position_mm=target, index=k, cycle=0))
    assert ctx.state["compensating"]
    u = ctx.commands[-2]
    du_cc = cc_step(ctx.state["model"], u, tip, target, u0, params.kp, params.beta) - u
    return float(np.linalg.norm(ctx.commands[-1] - u) / np.linalg.norm(du_cc))


@pytest.mark.parametrize("name", ["ch6-hybrid-pentagram", "ch6-hybrid-circle"])
def test_compensation_grows_with_the_square_of_the_error(name: str) -> None:
    """Eq. 6.43, dp~* = dp* + dp_e |dp*| with dp_e in mm: a tip 3 mm short (dp_e = dp*) gets
    1 + 3 = 4x the CC step, 1 mm short 2x. Learning dp_e per mm of |dp*| (the scenarios' old
    setting) gives 2x whatever the error, i.e. only a doubled Kp."""
    params = load(name, []).controller.params
    assert isinstance(params, HybridParams)
    quick = dataclasses.replace(params, n_c=20, n_max=40, refit_every=20, max_step=(),
                                beta=0.0)  # no null-space term: du is J+ dp~* alone
    assert _step_ratio(quick, 3.0) == pytest.approx(4.0, rel=0.02)
    assert _step_ratio(quick, 1.0) == pytest.approx(2.0, rel=0.02)
