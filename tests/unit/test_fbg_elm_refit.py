"""The FBG ELM refits when the robot leaves the region of its first N0 pairs.

Synthetic streams through the real node: 16 "gratings" whose wavelengths are a smooth
nonlinear function of the tip position (x, y), 100 Hz, and a 40 Hz reference pose of the same
tip. For the first 14 s the tip circles at 2 mm radius (the N0 = 450 pairs lie there), then at
12 mm. Without a refit every RBF unit is ~0 out there and the ELM holds the small circle's
mean; with it the ELM follows.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from devices.fbg.messages import FbgPeaks
from fusion.fbg_elm import ElmState, FbgElmNode, FbgElmParams
from hil.clock import SimClock
from hil.graph import GraphBuilder
from hil.messages import PoseEstimate, frozen_array
from hil.node import Context, Node
from hil.runtime import Runtime

GRATINGS = 16
DURATION_S = 30.0


def _tip_mm(t_s: float) -> np.ndarray:
    r = 2.0 if t_s < 14.0 else 12.0
    a = 2 * math.pi * t_s / 5.0
    return np.array([r * math.cos(a), r * math.sin(a), 95.0])


def _wavelengths_nm(p: np.ndarray) -> np.ndarray:
    """Bragg shifts of gratings at angles around a fibre: strain ~ curvature . direction,
    with a quadratic term (the map is smooth but not linear)."""
    ang = np.linspace(0.0, 2 * np.pi, GRATINGS, endpoint=False)
    c = p[0] * np.cos(ang) + p[1] * np.sin(ang)
    return 1530.0 + 0.5 * np.arange(GRATINGS) + 0.01 * c + 2e-4 * c ** 2


class Streams(Node):
    """FBG scans at 100 Hz and the reference pose at 40 Hz."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.declare_output("peaks", FbgPeaks)
        self.declare_output("reference", PoseEstimate)
        self.declare_periodic(0.01, self._scan, name="scan")
        self.declare_periodic(0.025, self._reference, name="ref")

    def initial_state(self, rng: np.random.Generator) -> dict[str, int]:
        return {"n": 0}

    def _scan(self, ctx: Context) -> None:
        ctx.state["n"] += 1
        lam = _wavelengths_nm(_tip_mm(ctx.time_s))
        ctx.emit("peaks", FbgPeaks(t_sample_s=ctx.time_s, wavelength_nm=frozen_array(lam),
                                   frame_counter=ctx.state["n"]))

    def _reference(self, ctx: Context) -> None:
        ctx.emit("reference", PoseEstimate(
            t_sample_s=ctx.time_s, position_mm=frozen_array(_tip_mm(ctx.time_s)),
            rotation=frozen_array(np.eye(3)), position_cov_mm2=frozen_array(np.eye(3) * 0.01)))


class Sink(Node):
    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.declare_input("pose", PoseEstimate, on_message=self._on)

    def initial_state(self, rng: np.random.Generator) -> list[PoseEstimate]:
        return []

    def _on(self, ctx: Context, msg: Any) -> None:
        ctx.state.append(msg)


def _graph(streams: Streams, **params: Any) -> Runtime:
    b = GraphBuilder()
    b.add(streams)
    b.add(FbgElmNode("elm", FbgElmParams(learn_orientation=False, **params)))
    b.add(Sink("sink"))
    b.connect("src.peaks", "elm.peaks")
    b.connect("src.reference", "elm.reference")
    b.connect("elm.pose", "sink.pose")
    return Runtime(b.build(), SimClock(), 1)


def _run(**params: Any) -> tuple[float, ElmState]:
    """RMSE (mm) of the ELM over the last 8 s, and its final state."""
    rt = _graph(Streams("src"), **params)
    rt.run(DURATION_S)
    late = [m for m in rt.contexts["sink"].state if m.t_sample_s > DURATION_S - 8.0]
    err = [np.linalg.norm(np.asarray(m.position_mm) - _tip_mm(m.t_sample_s)) for m in late]
    return float(np.sqrt(np.mean(np.square(err)))), rt.contexts["elm"].state


def test_the_elm_refits_where_its_first_pairs_never_went() -> None:
    rmse, st = _run()
    rmse_fixed, st_fixed = _run(refit_sigma=math.inf)
    assert st.refits >= 1 and st_fixed.refits == 0
    assert rmse_fixed > 5.0  # ~the 12 mm radius: it holds the small circle's mean
    assert rmse < 0.1 * rmse_fixed


def test_off_its_data_the_elm_says_it_does_not_know() -> None:
    """Trained on the 2 mm circle only (no refit), then at 12 mm: the RBF units fade there, so
    only the input's novelty can tell; the stated std must then cover the error, while on the
    trained circle it stays small."""
    rt = _graph(Streams("src"), refit_sigma=math.inf)
    rt.run(DURATION_S)
    poses = rt.contexts["sink"].state

    def stated_and_actual(a: float, b: float) -> tuple[float, float]:
        ms = [m for m in poses if a <= m.t_sample_s < b]
        sd = np.median([np.sqrt(np.trace(np.asarray(m.position_cov_mm2))) for m in ms])
        err = np.median([np.linalg.norm(np.asarray(m.position_mm) - _tip_mm(m.t_sample_s))
                         for m in ms])
        return float(sd), float(err)

    sd_on, err_on = stated_and_actual(12.0, 14.0)
    sd_off, err_off = stated_and_actual(20.0, DURATION_S)
    assert err_on < 0.3 and sd_on < 1.0
    assert err_off > 5.0 and sd_off > 0.5 * err_off
