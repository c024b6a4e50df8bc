"""Template matching (Eq. 4.6-4.7), the Eq. 6.6 weighting and the image-space scoring."""

from __future__ import annotations

import numpy as np
import pytest

from fusion.motion_fusion import accumulated_error, score_motion, true_step_motion, weighted_motion
from fusion.template_motion import TemplateMotionParams, match_block


def _texture(seed: int = 0, size: int = 300) -> np.ndarray:
    rng = np.random.default_rng(seed)
    import cv2

    noise = rng.uniform(0, 255, (size, size)).astype(np.float32)
    return cv2.GaussianBlur(noise, (0, 0), 2.0).clip(0, 255).astype(np.uint8)


@pytest.mark.parametrize("shift", [(0, 0), (7, -3), (-12, 9), (25, 25)])
def test_shifted_texture_recovers_the_shift_exactly(shift: tuple[int, int]) -> None:
    tex = _texture()
    du, dv = shift
    previous = tex[50:250, 50:250]
    current = tex[50 - dv:250 - dv, 50 - du:250 - du]  # content moved by (du, dv)
    dz, beta = match_block(previous, current, (50, 50), 100, 30)
    assert tuple(dz) == (du, dv)
    assert beta == pytest.approx(1.0, abs=1e-5)


def test_beta_drops_on_a_featureless_dark_image() -> None:
    tex = _texture()
    textured_beta = match_block(tex[:200, :200], tex[3:203, 5:205], (50, 50), 100, 30)[1]
    rng = np.random.default_rng(1)
    dark = rng.normal(6, 3, (200, 200)).clip(0, 255).astype(np.uint8)  # sensor noise only
    dark_next = rng.normal(6, 3, (200, 200)).clip(0, 255).astype(np.uint8)
    dark_beta = match_block(dark, dark_next, (50, 50), 100, 30)[1]
    assert textured_beta > 0.999
    assert dark_beta < textured_beta - 0.02
    black = np.zeros((200, 200), np.uint8)
    assert match_block(black, black, (50, 50), 100, 30)[1] == 0.0


def test_block_outside_the_image_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="leaves the"):
        match_block(np.zeros((100, 100), np.uint8), np.zeros((100, 100), np.uint8),
                    (60, 0), 50, 5)
    with pytest.raises(ValueError, match="template_px"):
        TemplateMotionParams(template_px=4)


def test_eq_6_6_weights_camera_by_alpha_beta() -> None:
    cam, fbg = np.array([10.0, -4.0]), np.array([2.0, 0.0])
    dz, w = weighted_motion(cam, 1.0, fbg, 0.7)
    assert w == pytest.approx(0.7)
    assert np.allclose(dz, 0.7 * cam + 0.3 * fbg)
    dz, w = weighted_motion(cam, 0.5, fbg, 0.7)
    assert np.allclose(dz, 0.35 * cam + 0.65 * fbg)
    dz, w = weighted_motion(cam, float("nan"), fbg, 0.7)  # no camera match: FBG alone
    assert w == 0.0 and np.allclose(dz, fbg)


def _pose_at_rotating(rate_rad_s: float):  # noqa: ANN202 - a small closure for the tests
    def pose_at(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        a = rate_rad_s * t
        rot = np.zeros((len(t), 3, 3))
        rot[:, 0, 0] = np.cos(a)
        rot[:, 0, 2] = np.sin(a)
        rot[:, 1, 1] = 1.0
        rot[:, 2, 0] = -np.sin(a)
        rot[:, 2, 2] = np.cos(a)
        return np.zeros((len(t), 3)), rot
    return pose_at


def test_true_motion_of_a_camera_turning_about_its_centre() -> None:
    """A camera at the origin turning about y by a: the centre point moves by -f·tan(a) in u."""
    f, rate = 282.8, 0.01
    t0, t1 = np.array([0.0]), np.array([1.0])
    dz = true_step_motion(_pose_at_rotating(rate), t0, t1, 100.0, f)
    assert dz[0, 0] == pytest.approx(-f * np.tan(rate), rel=1e-9)
    assert dz[0, 1] == pytest.approx(0.0, abs=1e-9)


def test_accumulated_error_and_per_cycle_scores() -> None:
    f, rate = 282.8, 0.01
    t = np.arange(1, 21, dtype=float)
    pose_at = _pose_at_rotating(rate)
    true = true_step_motion(pose_at, t - 1, t, 100.0, f)
    perfect = score_motion(t - 1, t, true, pose_at, 100.0, f, cycle_s=10.0)
    assert perfect["rmse_px"] == pytest.approx(0.0, abs=1e-9)
    biased = true + np.array([1.0, 0.0])  # 1 px too much per step
    s = score_motion(t - 1, t, biased, pose_at, 100.0, f, cycle_s=10.0)
    assert s["drift_px"] == pytest.approx(20.0)
    assert s["cycle1.drift_px"] == pytest.approx(9.0)  # steps ending at t = 1..9
    assert np.allclose(accumulated_error(biased, true)[:, 0], np.arange(1, 21))
    late = score_motion(t - 1, t, biased, pose_at, 100.0, f, start_s=10.0)
    assert late["steps"] == 10 and late["drift_px"] == pytest.approx(10.0)  # steps from t = 10


class _Ctx:
    """The three things TemplateMotionNode reads from its run-time context."""

    def __init__(self, node: object) -> None:
        self.state = node.initial_state(np.random.default_rng(0))  # type: ignore[attr-defined]
        self.out: list = []

    def emit(self, port: str, msg: object) -> None:
        self.out.append(msg)


def test_block_near_the_border_stays_by_the_feature() -> None:
    """The tracked block follows its feature towards the border and stops at the nearest place
    whose whole search window is inside the image (it is not sent back to the centre, where
    a rotating camera's image moves differently from the feature's)."""
    from devices.camera.messages import CameraFrame
    from fusion.template_motion import TemplateMotionNode

    tex = _texture(3, 700)
    p = TemplateMotionParams(template_px=100, search_px=40, latency_s=0.0)
    node = TemplateMotionNode("template", p)
    ctx = _Ctx(node)
    for k in range(21):  # the content moves 10 px right per frame, 200 px in all
        img = tex[150:550, 300 - 10 * k:700 - 10 * k].copy()
        node._on_frame(ctx, CameraFrame(t_sample_s=0.1 * k, image=img,  # type: ignore[arg-type]
                                        frame_counter=k))
    last = ctx.out[-1]
    np.testing.assert_array_equal(last.z_px, [200.0, 0.0])  # pure translation: exact
    assert ctx.state.top_left == (400 - 100 - 40, 150)  # clamped by the right border


def _shifted(tex: np.ndarray, du: float, dv: float) -> np.ndarray:
    """``tex`` with its content moved by (du, dv) px (bicubic resampling)."""
    import cv2

    m = np.array([[1.0, 0.0, du], [0.0, 1.0, dv]])
    return cv2.warpAffine(tex, m, (tex.shape[1], tex.shape[0]), flags=cv2.INTER_CUBIC)


@pytest.mark.parametrize("shift", [(0.3, -0.2), (2.45, 1.1), (-3.7, 0.5)])
def test_subpixel_refinement_finds_a_fractional_shift(shift: tuple[float, float]) -> None:
    tex = _texture(5)
    current = _shifted(tex, *shift)
    whole, _ = match_block(tex, current, (100, 100), 100, 20)
    fine, beta = match_block(tex, current, (100, 100), 100, 20, subpixel=True)
    assert np.all(whole == np.round(shift))  # Eq. 4.7: the nearest whole pixel
    np.testing.assert_allclose(fine, shift, atol=0.15)
    assert beta > 0.99


def test_subpixel_tracking_does_not_accumulate_the_rounding() -> None:
    """0.4 px per frame for 30 frames: whole-pixel steps round every one to 0 and the track
    stays put; refined steps follow the 12 px within a fraction of a pixel."""
    from devices.camera.messages import CameraFrame
    from fusion.template_motion import TemplateMotionNode

    tex = _texture(6, 400)
    ends, quantisation = {}, {}
    for subpixel in (False, True):
        node = TemplateMotionNode("t", TemplateMotionParams(template_px=100, search_px=20,
                                                            latency_s=0.0, subpixel=subpixel))
        ctx = _Ctx(node)
        for k in range(31):
            node._on_frame(ctx, CameraFrame(t_sample_s=0.1 * k,  # type: ignore[arg-type]
                                            image=_shifted(tex, 0.4 * k, 0.0), frame_counter=k))
        last = ctx.out[-1]
        incoherence = node.params.var_per_incoherence_px2 * max(1.0 - last.beta, 0.0)
        ends[subpixel], quantisation[subpixel] = last.z_px, last.cov_px2[0, 0] - incoherence
    np.testing.assert_array_equal(ends[False], [0.0, 0.0])
    np.testing.assert_allclose(ends[True], [12.0, 0.0], atol=1.0)
    # the covariance's rounding term: 1/12 px^2 for whole pixels, 0.01 px^2 refined
    assert quantisation[False] == pytest.approx(1.0 / 12.0, abs=1e-9)
    assert quantisation[True] == pytest.approx(0.01, abs=1e-9)


def _track(frames: list[np.ndarray], **params: object) -> tuple[list[object], object]:
    """Run a TemplateMotionNode over grey frames 0.1 s apart: its estimates and state."""
    from devices.camera.messages import CameraFrame
    from fusion.template_motion import TemplateMotionNode

    node = TemplateMotionNode("t", TemplateMotionParams(latency_s=0.0, **params))  # type: ignore[arg-type]
    ctx = _Ctx(node)
    for k, img in enumerate(frames):
        node._on_frame(ctx, CameraFrame(t_sample_s=0.1 * k, image=img,  # type: ignore[arg-type]
                                        frame_counter=k))
    return ctx.out, ctx.state


def test_find_block_finds_the_block_and_refuses_what_it_cannot_see() -> None:
    from fusion.template_motion import find_block

    tex = _texture(7, 400)
    block = tex[150:250, 150:250]
    moved = _shifted(tex, 13.0, -6.0)
    assert find_block(block, moved, (150, 150), 30, 0.8) == (163, 144)
    assert find_block(block, moved, None, 30, 0.8) == (163, 144)  # the whole image
    assert find_block(block, moved, (150, 150), 10, 0.8) is None  # beyond the window: an edge peak
    other = _texture(8, 400)
    assert find_block(block, other, None, 30, 0.8) is None  # not in this image


def test_anchor_removes_the_chain_rounding_and_finds_the_feature_after_a_snap() -> None:
    """0.4 px per frame for 20 frames, then a 60 px snap, then still: the chain rounds every
    step to 0 and loses the snap (beyond search_px); the anchor sees the first block again
    and ends on the true 68 px, while z_chain_px keeps the chain's own sum."""
    tex = _texture(6, 500)
    shifts = [0.4 * k for k in range(21)] + [68.0, 68.0]
    frames = [_shifted(tex, s, 0.0)[50:450, 50:450] for s in shifts]
    chain, _ = _track(frames, template_px=100, search_px=20)
    anchored, _ = _track(frames, template_px=100, search_px=20, anchor=True)
    assert abs(chain[-1].z_px[0] - 68.0) > 20  # type: ignore[attr-defined]
    np.testing.assert_allclose(anchored[-1].z_px, [68.0, 0.0], atol=1.0)  # type: ignore[attr-defined]
    for k, est in enumerate(anchored, start=1):  # every step within a pixel of the truth
        assert abs(est.z_px[0] - shifts[k]) <= 1.0, k  # type: ignore[attr-defined]
    np.testing.assert_allclose(np.sum([e.dz_px for e in anchored], axis=0),  # type: ignore[attr-defined]
                               anchored[-1].z_px, atol=1e-9)  # type: ignore[attr-defined]
    assert anchored[-1].z_chain_px is not None and chain[-1].z_chain_px is None  # type: ignore[attr-defined]
    assert sum(e.anchored for e in anchored) == len(anchored)  # type: ignore[attr-defined]
    assert all(e.anchored for e in anchored) and not any(e.anchored for e in chain)  # type: ignore[attr-defined]
    with pytest.raises(ValueError, match="anchor_coherence"):
        TemplateMotionParams(anchor_coherence=1.0)
