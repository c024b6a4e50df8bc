"""``template_motion``: 2D image motion by block template matching (thesis §4.2.2, Eq. 4.6-4.7).

A square block of the previous processed frame (the template T, at the tracked position) is
slid over a search window of the new frame; the coherence is OpenCV's ``TM_CCORR_NORMED``

    R(xi, eta) = sum T(i,j) I(i+xi, j+eta) / sqrt(sum T^2 · sum I(i+xi, j+eta)^2)   (Eq. 4.6)

and the motion is its arg max, ``[dw, dv] = argmax R`` (Eq. 4.7, ``cv2.minMaxLoc``: whole
pixels, as in the thesis). The maximum ``beta = max R`` is the coherence of Eq. 6.6. The
template is re-extracted from each processed frame at the matched position (the thesis tracks
"the same template pattern" by updating it from the previous step), so per-step errors,
including the whole-pixel rounding of slow motion, accumulate into the cumulative position
``z_px``: the drift the thesis reports on the feature-poor liver. Near the border the block stops
at the nearest place whose whole search window is inside the image, as close to its feature as
it can be (z keeps accumulating). It is not sent back to the centre: under a rotation the image
moves faster off-centre (f / cos^2 of the ray's angle), so a centre block would measure
another motion than the feature's, and the loop would drift by that difference every time.

``min_interval_s`` sets the estimation step (thesis §6.3.2: one estimate per actuation step,
~0.6 s for the 127-point Batman path at ~76 s per cycle); frames in between are skipped.

``subpixel = true`` refines each arg max by a parabola through its neighbours (off by default:
Eq. 4.7 as printed).

``anchor = true`` (not the thesis's: Eq. 4.7 chains frame to frame) keeps the first frame's
block, which is the tracked feature itself, and looks for it again in every processed frame
within ``search_px`` of where ``z_px`` puts it. Where it is found (``TM_CCOEFF_NORMED`` >=
``anchor_coherence``, a peak inside the search window: the zero-mean score, unlike
``TM_CCORR_NORMED``, falls well below 1 on another place or a rotated view), ``z_px`` becomes
that block's offset from its start, whole pixels, and the chained matches' drift is gone; the
step's ``dz_px`` carries the correction, so that ``z_px`` stays the sum of the steps, and
``z_chain_px`` keeps the chained matches' own sum. Where it is not found near there (a snap
beyond the search window) it is looked for in the whole image (~2 ms on a 400 x 400 frame,
against ~0.4 ms near); where it is not found at all (the feature near the border, the view
turned or scaled too far) the chain goes on. ``cov_px2`` stays that of the match: a step that
carries a correction is not described by it (no consumer of an anchored estimate fuses it).

Covariance (from beta only, never truth): per axis ``1/12 px^2`` (whole-pixel arg max; 0.01
px^2 refined) plus
``var_per_incoherence_px2 · (1 - beta)``, a heuristic map from incoherence to uncertainty
(1 - beta of a few 1e-3 on a textured match, > 1e-2 on a featureless or dark one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import cv2
import numpy as np
from numpy.typing import NDArray

from devices.camera.messages import CameraFrame
from hil.components import AssemblyContext, Estimator
from hil.messages import FloatArray, Message, frozen_array
from hil.node import Context, Node

U8 = NDArray[np.uint8]
QUANTISATION_VAR_PX2 = 1.0 / 12.0
#: Per-axis variance of a parabola-refined peak (px^2): (0.1 px)^2, a heuristic for a sharp
#: correlation peak on a textured block.
SUBPIXEL_VAR_PX2 = 0.01


@dataclass(frozen=True, kw_only=True, eq=False)
class Motion2dEstimate(Message):
    """2D motion on the image plane between two sample times (px, u right, v down).

    ``dz_px``: motion from ``t_previous_s`` to ``t_sample_s``; ``z_px``: the cumulative motion
    since the first frame; ``beta``: coherence of the match in [0, 1] (NaN if not from a camera
    match); ``cov_px2``: covariance of ``dz_px`` (2, 2). ``box_px``: where the tracked block
    was found in the new frame, (u, v, width, height) px of its top-left corner and size, for
    display (None when not from a camera match; not a trace column). ``z_chain_px``: with an
    anchored ``z_px``, the cumulative of the frame-to-frame matches alone (their motion, free of
    the anchor's corrections: what a learner of motions should see); None = ``z_px``.
    """

    t_previous_s: float
    dz_px: FloatArray
    beta: float
    z_px: FloatArray
    cov_px2: FloatArray
    box_px: FloatArray | None = None
    z_chain_px: FloatArray | None = None
    anchored: bool = False
    """True when ``z_px`` came from finding the first block again (``anchor = true``)."""

    trace_exclude: ClassVar[tuple[str, ...]] = ("box_px", "anchored")


def to_gray(image: U8) -> U8:
    """(H, W) uint8 grey from a BGR or grey frame."""
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


def _parabola_offset(left: float, centre: float, right: float) -> float:
    """Sub-pixel offset (px, in [-0.5, 0.5]) of the peak of a parabola through three samples."""
    curvature = left - 2.0 * centre + right
    if not curvature < 0:  # not a maximum (flat or saturated response): stay on the pixel
        return 0.0
    return float(np.clip(0.5 * (left - right) / curvature, -0.5, 0.5))


def match_block(previous: U8, current: U8, top_left: tuple[int, int], template_px: int,
                search_px: int, subpixel: bool = False) -> tuple[FloatArray, float]:
    """Eq. 4.6-4.7: motion (2,) px of the block at ``top_left`` (u, v) and its coherence beta.

    The template is ``previous[v:v+T, u:u+T]``; it is searched in ``current`` within
    ``search_px`` of its old place (clipped to the image). Returns (dz = (du, dv), beta).
    ``subpixel`` refines the arg max by a parabola through it and its two neighbours on each
    axis (where it has both); otherwise whole pixels, as Eq. 4.7.
    """
    u0, v0 = top_left
    h, w = previous.shape[:2]
    t = template_px
    if not (u0 >= 0 and v0 >= 0 and u0 + t <= w and v0 + t <= h):
        raise ValueError(f"template block at {top_left} of {t} px leaves the {w}x{h} image")
    template = previous[v0:v0 + t, u0:u0 + t]
    us, vs = max(u0 - search_px, 0), max(v0 - search_px, 0)
    ue, ve = min(u0 + t + search_px, w), min(v0 + t + search_px, h)
    window = current[vs:ve, us:ue]
    response = cv2.matchTemplate(window, template, cv2.TM_CCORR_NORMED)
    _, beta, _, loc = cv2.minMaxLoc(response)
    if not math.isfinite(beta):  # an all-black window: no coherence at all
        return np.zeros(2), 0.0
    dz = np.array([us + loc[0] - u0, vs + loc[1] - v0], dtype=float)
    if subpixel:
        x, y = loc
        if 0 < x < response.shape[1] - 1:
            dz[0] += _parabola_offset(*(float(r) for r in response[y, x - 1:x + 2]))
        if 0 < y < response.shape[0] - 1:
            dz[1] += _parabola_offset(*(float(r) for r in response[y - 1:y + 2, x]))
    return dz, float(beta)


def find_block(block: U8, current: U8, near: tuple[int, int] | None, search_px: int,
               min_score: float) -> tuple[int, int] | None:
    """Top-left (u, v) of ``block`` in ``current`` within ``search_px`` of ``near`` (None:
    anywhere in the image), or None if it is not found there.

    Found means a ``TM_CCOEFF_NORMED`` peak >= ``min_score`` that is not on the edge of the
    searched window (there the best place may lie outside it), with the whole window of at
    least one step each way inside the image.
    """
    h, w = current.shape[:2]
    t = block.shape[0]
    if near is None:
        us, vs, ue, ve = 0, 0, w, h
    else:
        us, vs = max(near[0] - search_px, 0), max(near[1] - search_px, 0)
        ue, ve = min(near[0] + t + search_px, w), min(near[1] + t + search_px, h)
    if ue - us < t + 2 or ve - vs < t + 2:
        return None
    response = cv2.matchTemplate(current[vs:ve, us:ue], block, cv2.TM_CCOEFF_NORMED)
    _, score, _, (x, y) = cv2.minMaxLoc(response)
    if not (math.isfinite(score) and score >= min_score):
        return None
    if not (0 < x < response.shape[1] - 1 and 0 < y < response.shape[0] - 1):
        return None
    return us + x, vs + y


@dataclass(frozen=True)
class MotionScoring:
    """How a 2-D motion estimator is scored against the true image motion (never used to
    estimate): the shared ``truth_*`` / scoring keys of every motion estimator's table."""

    truth_plane_z_mm: float = 120.0
    """Scoring only: height of the true scene plane (mm), to project the true image motion;
    120 = 90 mm robot + 30 mm (liver distance, §6.3.2)."""
    truth_focal_px: float = 282.84271247461896
    """Scoring only: focal length of the true camera (px), 400x400 px at 90° diagonal."""
    score_start_s: float = 0.0
    """Scoring only: the accumulated errors count from this time (s) on (after the approach)."""
    cycle_s: float = 0.0
    """Scoring only: length of one path cycle (s) for per-cycle figures; 0 = one window."""

    def __post_init__(self) -> None:
        for name in ("score_start_s", "cycle_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        for name in ("truth_plane_z_mm", "truth_focal_px"):  # else every score is NaN
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")


@dataclass(frozen=True)
class TemplateMotionParams(MotionScoring):
    """Block matching settings (px, s) and the covariance map; ``truth_*`` for scoring only."""

    frames: str = "camera.frames"
    """The camera output by scenario name (``<device>.frames``)."""
    template_px: int = 100
    """Side of the square template block (px); §4.3.3.1 uses a 100 px template."""
    search_px: int = 40
    """Search radius around the block's old place (px): the largest motion per step."""
    min_interval_s: float = 0.0
    """Shortest time between two processed frames (s); 0 = every frame."""
    latency_s: float = 0.004
    """Processing latency (s): the estimate is emitted this long after the frame arrives."""
    var_per_incoherence_px2: float = 2.0e4
    """Variance added per unit of incoherence 1 - beta (px^2), per axis."""
    subpixel: bool = False
    """Refine each match to a fraction of a pixel (a parabola through the response's peak);
    off = whole pixels (Eq. 4.7, as the thesis), whose rounding accumulates in ``z_px``."""
    anchor: bool = False
    """Re-anchor ``z_px`` on the first frame's block wherever it is found again (see the
    module docstring); off = the thesis's chain of frame-to-frame matches."""
    anchor_coherence: float = 0.8
    """Smallest ``TM_CCOEFF_NORMED`` score at which the first block counts as found. On
    ch4-infinity's LEGO frames the blocks found at >= 0.8 lay within 1 px of the true feature
    in 95 % of the frames (at >= 0.7: 3 px), measured once against the trace's truth."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.template_px < 8 or self.search_px < 1:
            raise ValueError(f"template_px must be >= 8 and search_px >= 1, got "
                             f"{self.template_px}, {self.search_px}")
        if not 0 < self.anchor_coherence < 1:
            raise ValueError(f"anchor_coherence must be in (0, 1), got {self.anchor_coherence}")
        for name in ("min_interval_s", "latency_s", "var_per_incoherence_px2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")


@dataclass
class _Track:
    previous: U8 | None = None
    t_previous_s: float = math.nan
    top_left: tuple[int, int] = (0, 0)
    z_px: FloatArray = field(default_factory=lambda: np.zeros(2))
    origin: U8 | None = None  # the first frame's block (anchor = true)
    origin_top_left: tuple[int, int] = (0, 0)
    z_chain_px: FloatArray = field(default_factory=lambda: np.zeros(2))


class TemplateMotionNode(Node):
    """CameraFrame in, Motion2dEstimate out (sample time of the new frame, after latency)."""

    def __init__(self, name: str, params: TemplateMotionParams) -> None:
        super().__init__(name)
        self.params = params
        self.declare_input("frames", CameraFrame, on_message=self._on_frame)
        self.declare_output("motion", Motion2dEstimate)

    def initial_state(self, rng: np.random.Generator) -> Any:
        return _Track()

    def _centred(self, gray: U8) -> tuple[int, int]:
        h, w = gray.shape
        t = self.params.template_px
        if t > min(h, w):
            raise ValueError(f"{self.name}: template_px {t} is larger than the {w}x{h} frame")
        return (w - t) // 2, (h - t) // 2

    def _on_frame(self, ctx: Context, msg: Message) -> None:
        assert isinstance(msg, CameraFrame)
        p, s = self.params, ctx.state
        gray = to_gray(msg.image)
        if s.previous is None:
            s.previous, s.t_previous_s, s.top_left = gray, msg.t_sample_s, self._centred(gray)
            if p.anchor:
                (u, v), t = s.top_left, p.template_px
                s.origin, s.origin_top_left = gray[v:v + t, u:u + t].copy(), s.top_left
            return
        if msg.t_sample_s - s.t_previous_s < p.min_interval_s - 1e-9:
            return
        dz, beta = match_block(s.previous, gray, s.top_left, p.template_px, p.search_px,
                               p.subpixel)
        u, v = s.top_left[0] + round(dz[0]), s.top_left[1] + round(dz[1])
        anchored = False
        if s.origin is not None:
            s.z_chain_px = s.z_chain_px + dz
            u0, v0 = s.origin_top_left
            z = s.z_px + dz
            found = find_block(s.origin, gray, (u0 + round(z[0]), v0 + round(z[1])),
                               p.search_px, p.anchor_coherence)
            if found is None:  # lost (a snap beyond the search window): look everywhere
                found = find_block(s.origin, gray, None, p.search_px, p.anchor_coherence)
            if found is not None:
                u, v = found
                dz = np.array([u - u0, v - v0], dtype=float) - s.z_px
                anchored = True
        s.z_px = s.z_px + dz
        box = frozen_array([u, v, p.template_px, p.template_px])
        h, w = gray.shape
        margin = p.search_px
        u = min(max(u, margin), w - p.template_px - margin)  # the nearest place whose whole
        v = min(max(v, margin), h - p.template_px - margin)  # search window is in the image
        quantisation = SUBPIXEL_VAR_PX2 if p.subpixel else QUANTISATION_VAR_PX2
        var = quantisation + p.var_per_incoherence_px2 * max(1.0 - beta, 0.0)
        est = Motion2dEstimate(t_sample_s=msg.t_sample_s, t_previous_s=s.t_previous_s,
                               dz_px=frozen_array(dz), beta=beta, z_px=frozen_array(s.z_px),
                               cov_px2=frozen_array(np.eye(2) * var), box_px=box,
                               z_chain_px=None if s.origin is None
                               else frozen_array(s.z_chain_px), anchored=anchored)
        s.previous, s.t_previous_s, s.top_left = gray, msg.t_sample_s, (u, v)
        if p.latency_s > 0:
            ctx.schedule(p.latency_s, lambda c: c.emit("motion", est))
        else:
            ctx.emit("motion", est)


class TemplateMotion(Estimator):
    """Image motion and coherence by TM_CCORR_NORMED block matching (``template_motion``)."""

    Params: ClassVar[type] = TemplateMotionParams

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        ctx.builder.add(TemplateMotionNode(name, params))
        ctx.builder.connect(ctx.output(params.frames, f"estimators.{name}.frames"),
                            f"{name}.frames")
        return {"motion": f"{name}.motion"}

    @classmethod
    def metrics(cls, name: str, params: Any, run: Any) -> dict[str, float | int | str]:
        """Accumulated image-space error of ``z_px`` against the true image motion; with
        ``anchor``, the fraction of processed frames whose ``z_px`` came from the first block."""
        from fusion.motion_fusion import score_run

        out: dict[str, float | int | str] = dict(score_run(run, f"{name}.motion", params))
        if params.anchor:
            msgs = [m for m in run.messages(f"{name}.motion") if isinstance(m, Motion2dEstimate)]
            out["anchored_fraction"] = float(np.mean([m.anchored for m in msgs])) if msgs \
                else float("nan")
        return out
