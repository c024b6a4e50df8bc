"""The scripted teleoperator (§5.4.4): its set-point never runs further ahead of the seen tip
than ``max_lead_mm``, and without the bound it winds up while the tip does not follow."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.messages import Message, TipPose, frozen_array
from hil.tasks import TeleoperatorNode, TeleopParams


class _Ctx:
    """The part of `hil.node.Context` the operator uses."""

    def __init__(self, state: object) -> None:
        self.state, self.time_s, self.rng = state, 0.0, np.random.default_rng(0)
        self.inputs: dict[str, Message] = {}
        self.sent: list[np.ndarray] = []

    def latest(self, port: str) -> Message | None:
        return self.inputs.get(port)

    def emit(self, port: str, msg: Message) -> None:
        self.sent.append(np.asarray(msg.position_mm))  # type: ignore[attr-defined]


def _lead_after_stuck_tip(max_lead_mm: float) -> float:
    """The largest set-point lead over 10 s while the tip stays put 30 mm from the lesion."""
    params = TeleopParams(targets_mm=((30.0, 0.0, 60.0),), timeout_s=100.0,
                          max_lead_mm=max_lead_mm, gain_per_s=1.0, tremor_mm=0.1)
    node = TeleoperatorNode("op", params)
    ctx = _Ctx(node.initial_state(np.random.default_rng(0)))
    tip = np.array([0.0, 0.0, 60.0])
    lead = 0.0
    for k in range(200):  # 10 s at 20 Hz
        ctx.time_s = k / params.rate_hz
        ctx.inputs["feedback"] = TipPose(t_sample_s=ctx.time_s, position_mm=frozen_array(tip),
                                         rotation=frozen_array(np.eye(3)))
        node._tick(ctx)  # type: ignore[arg-type]
        if ctx.sent:
            lead = max(lead, float(np.linalg.norm(ctx.sent[-1] - tip)))
    return lead


def test_the_set_point_lead_is_bounded() -> None:
    assert _lead_after_stuck_tip(8.0) == pytest.approx(8.0, abs=1e-9)
    # unbounded, the hand winds up towards the lesion (and past the stuck tip's error)
    assert _lead_after_stuck_tip(math.inf) > 25.0


def test_a_bad_lead_is_refused() -> None:
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ValueError, match="max_lead_mm"):
            TeleopParams(max_lead_mm=bad)
