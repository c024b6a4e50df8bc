"""Tip-camera renderer: geometry, scenes and the imaging effects the estimators must face."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from devices.physics.camera_scene import (
    MAX_BLUR_PX,
    CameraModel,
    CameraScene,
    Conditions,
    LedSpot,
    Occluder,
    Pose,
    _line_blur,
    _power,
    forget_cached_layers,
    orb_feature_count,
)
from hil import kinematics as km

STRAIGHT = (np.array([0.0, 0.0, 90.0]), np.eye(3))


@pytest.fixture(scope="module")
def lego() -> CameraScene:
    return CameraScene("lego")


@pytest.fixture(scope="module")
def liver() -> CameraScene:
    return CameraScene("liver")


def _bent(bend_deg: float, phi_rad: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    k = math.radians(bend_deg) / 90.0
    return km.cc_tip_position(k, phi_rad, 90.0), km.cc_tip_rotation(k, phi_rad, 90.0)


def test_focal_length_from_the_diagonal_fov() -> None:
    cam = CameraModel()
    assert cam.focal_px == pytest.approx(200 * math.sqrt(2))  # tan(45 deg) = 1
    assert cam.deg_per_px == pytest.approx(0.159, abs=1e-3)  # thesis: 0.16 deg/px
    # The image corner ray is 45 deg off the axis.
    corner = np.array([399 - cam.principal_point_px[0] + 0.5, 399 - cam.principal_point_px[1]
                       + 0.5])
    assert math.degrees(math.atan(np.hypot(*corner) / cam.focal_px)) == pytest.approx(45.0)


def test_projection_matches_the_rendered_plane(lego: CameraScene) -> None:
    pos, rot = _bent(20.0)
    axis_hit = pos + rot[:, 2] * (lego.plane_z_mm - pos[2]) / rot[2, 2]
    uv = lego.camera.project(axis_hit, pos, rot)[0]
    np.testing.assert_allclose(uv, lego.camera.principal_point_px, atol=1e-6)


def test_image_shape_and_type(lego: CameraScene) -> None:
    img = lego.render(*STRAIGHT, Conditions())
    assert img.shape == (400, 400, 3) and img.dtype == np.uint8
    assert 60 < img.mean() < 200


def test_pose_change_changes_the_image(lego: CameraScene) -> None:
    a = lego.render(*_bent(10.0), Conditions()).astype(float)
    b = lego.render(*_bent(12.0), Conditions()).astype(float)
    c = lego.render(*_bent(10.0), Conditions()).astype(float)
    assert np.abs(a - b).mean() > 10.0
    assert np.array_equal(a, c)  # no hidden state without noise


def test_darkness_lowers_the_mean_intensity(lego: CameraScene, liver: CameraScene) -> None:
    for scene in (lego, liver):
        lit = scene.render(*STRAIGHT, Conditions()).mean()
        dim = scene.render(*STRAIGHT, Conditions(gain=0.3)).mean()
        dark = scene.render(*STRAIGHT, Conditions(gain=0.0)).mean()
        assert dark < 1.0 < dim < 0.45 * lit


def test_led_spot_raises_the_local_maximum(liver: CameraScene) -> None:
    centre = (300.0, 100.0)
    base = liver.render(*STRAIGHT, Conditions())
    led = liver.render(*STRAIGHT, Conditions(led=LedSpot(centre, radius_px=20.0)))
    win = (slice(90, 111), slice(290, 311))
    assert led[win].max() == 255 and base[win].max() < 200
    assert led[win].mean() > base[win].mean() + 100
    far = (slice(300, 400), slice(0, 100))
    assert abs(float(led[far].mean()) - float(base[far].mean())) < 3.0


@pytest.mark.parametrize("coverage", [0.25, 0.5, 0.8])
def test_occluder_covers_the_requested_fraction(lego: CameraScene, coverage: float) -> None:
    img = lego.render(*STRAIGHT, Conditions(occluder=Occluder(coverage, 0.7, 1.0)))
    plain = lego.render(*STRAIGHT, Conditions())
    changed = np.abs(img.astype(int) - plain).sum(axis=-1) > 30
    assert changed.mean() == pytest.approx(coverage, abs=0.06)


@pytest.mark.parametrize("scene", ["lego", "liver"])
def test_hand_in_the_shading_matches_the_hand_over_the_image(scene: str) -> None:
    """The hand blended into the smooth shading layers looks like the hand blended over the
    finished image (the latter also covers what clipped at 255 before, hence a few DN)."""
    cam = CameraScene(scene)
    pos, rot = _bent(8.0)
    occ = Occluder(0.45, 0.9, 0.7)
    hand = cam._hand_layers(occ, 1.0)
    fused = cam.render(pos, rot, Conditions(occluder=occ)).astype(int)
    over = cam._occlude(cam.render(pos, rot, Conditions()), hand).astype(int)
    d = np.abs(fused - over)
    assert d.mean() < 0.5 and np.percentile(d, 99) <= 4


@pytest.mark.parametrize("scene", ["lego", "liver"])
@pytest.mark.parametrize("radius_px", [5.0, 40.0])
def test_led_on_the_coarse_grid_matches_the_led_over_the_image(scene: str,
                                                               radius_px: float) -> None:
    """A wide LED goes into the coarse shading layers (lego) or the liver's render grid; it
    looks like the spot added to the finished image. A small one is added to the image."""
    cam = CameraScene(scene)
    pos, rot = _bent(8.0)
    led = LedSpot((230.0, 170.0), radius_px=radius_px)
    fused = cam.render(pos, rot, Conditions(led=led)).astype(int)
    over = cam._led(cam.render(pos, rot, Conditions()), led).astype(int)
    d = np.abs(fused - over)
    assert d.max() > 0 or radius_px < 10  # the wide spot did take the coarse path
    assert d.mean() < 0.5 and np.percentile(d, 99) <= 3 and d.max() <= 12


@pytest.mark.parametrize("length_px", [9.0, 26.0])
def test_liver_blur_on_its_render_grid_matches_the_blur_of_the_image(length_px: float) -> None:
    """The liver is blurred on its 2x coarser grid before the upsampling: close to the line blur
    of the full-resolution image (shorter blurs change the smooth liver by < 1 DN)."""
    cam = CameraScene("liver")
    pos, rot = _bent(8.0)
    # A sideways shift of the previous pose moves the scene ~length_px during the exposure.
    shift = length_px * cam.nominal_distance_mm / cam.camera.focal_px / math.sqrt(2)
    prev = Pose(pos + rot @ np.array([shift, shift, 0.0]), rot)
    on_grid = cam.render(pos, rot, Conditions(exposure_fraction=1.0), previous=prev).astype(int)
    sharp = cam.render(pos, rot, Conditions())
    full = cam._motion_blur(sharp, np.asarray(pos, float), np.asarray(rot, float), prev,
                            1.0).astype(int)
    effect, d = full - sharp.astype(int), on_grid - full
    assert np.sqrt(np.mean(d**2)) < 0.5 * np.sqrt(np.mean(effect**2))
    assert np.percentile(np.abs(d), 99) <= 5


@pytest.mark.parametrize("exponent", [1.0, 2.0, 30.0, 50.0, 7.5])
def test_power_matches_numpy(exponent: float) -> None:
    x = np.linspace(0.0, 1.0, 1001, dtype=np.float32).reshape(7, 143)
    np.testing.assert_allclose(_power(x, exponent), x.astype(float) ** exponent,
                               rtol=1e-5, atol=1e-30)


def test_the_hand_covers_the_sky_too(lego: CameraScene) -> None:
    """Where the horizon crosses the view, the hand is drawn over the black sky as well."""
    pos, rot = _bent(90.0, 0.5)
    plain = lego.render(pos, rot, Conditions())
    img = lego.render(pos, rot, Conditions(occluder=Occluder(1.0)))
    sky = ~plain.any(axis=-1)
    assert sky.mean() > 0.2
    assert img[sky].min() > 60  # skin, not black


@pytest.mark.parametrize("angle_deg", [0.0, 10.0, 30.0, 45.0, 100.0, 200.0])
@pytest.mark.parametrize("length_px", [14.0, 30.0, 40.0])
def test_long_blur_matches_the_line_kernel(lego: CameraScene, angle_deg: float,
                                           length_px: float) -> None:
    """The comb (short line kernel + whole-pixel shifted copies) against the rasterised line
    kernel applied directly: a few DN apart, and as blurred along / across the motion."""
    img = lego.render(*_bent(8.0), Conditions())
    a = math.radians(angle_deg)
    direction = np.array([math.cos(a), math.sin(a)])
    k = int(min(MAX_BLUR_PX, 2 * math.ceil(length_px / 2) + 1))
    kernel = np.zeros((k, k), np.float32)
    pts = np.linspace(-0.5, 0.5, 4 * k)[:, None] * length_px * direction + (k - 1) / 2
    np.add.at(kernel, (np.rint(pts[:, 1]).astype(int), np.rint(pts[:, 0]).astype(int)), 1.0)
    ref = cv2.filter2D(img.astype(np.float32), -1, kernel / kernel.sum(),
                       borderType=cv2.BORDER_REFLECT)
    fast = _line_blur(img, direction, length_px, k).astype(np.float32)
    d = np.abs(fast - ref)
    assert d.mean() < 2.0 and np.percentile(d, 99) < 12.0
    # Sharpness left along / across the motion: the same ratio as the reference (within 15 %).
    def grad(x: np.ndarray, v: np.ndarray) -> float:
        g = x.mean(axis=-1)
        gx, gy = np.gradient(g, axis=1), np.gradient(g, axis=0)
        return float(np.abs(gx * v[0] + gy * v[1]).mean())
    across = np.array([-direction[1], direction[0]])
    assert grad(fast, direction) == pytest.approx(grad(ref, direction), rel=0.15)
    assert grad(fast, across) == pytest.approx(grad(ref, across), rel=0.15)


def test_occlusion_reduces_orb_features(lego: CameraScene) -> None:
    counts = [orb_feature_count(lego.render(*STRAIGHT, Conditions(occluder=Occluder(c))))
              for c in (0.0, 0.5, 0.9, 1.0)]
    assert counts[0] > counts[1] > counts[2] > counts[3]
    assert counts[3] == 0 and counts[1] < 0.75 * counts[0]


def test_lego_has_many_more_features_than_liver(lego: CameraScene, liver: CameraScene) -> None:
    n_lego = orb_feature_count(lego.render(*_bent(8.0), Conditions()))
    n_liver = orb_feature_count(liver.render(*_bent(8.0), Conditions()))
    assert n_lego > 500
    assert n_lego > 10 * max(n_liver, 1)


def test_liver_is_dark_red_with_specular_highlights(liver: CameraScene) -> None:
    img = liver.render(*STRAIGHT, Conditions()).astype(float)
    b, g, r = (img[..., i].mean() for i in range(3))
    assert r > 1.8 * g and r > 1.8 * b and img.mean() < 80
    assert img.max() > 200  # wet highlights


def test_motion_blur_follows_the_pose_change(lego: CameraScene) -> None:
    prev = Pose(*_bent(10.0))
    now = _bent(13.0)
    sharp = lego.render(*now, Conditions())
    blurred = lego.render(*now, Conditions(exposure_fraction=1.0), previous=prev)
    still = lego.render(*now, Conditions(exposure_fraction=1.0), previous=Pose(*now))

    def sharpness(img: np.ndarray) -> float:
        g = img.mean(axis=-1)
        return float(np.abs(np.diff(g, axis=0)).mean() + np.abs(np.diff(g, axis=1)).mean())

    assert sharpness(blurred) < 0.8 * sharpness(sharp)
    assert np.array_equal(still, sharp)


def test_noise_comes_from_the_rng(lego: CameraScene) -> None:
    cond = Conditions(noise_std_dn=3.0)
    a = lego.render(*STRAIGHT, cond, np.random.default_rng(5))
    b = lego.render(*STRAIGHT, cond, np.random.default_rng(5))
    c = lego.render(*STRAIGHT, cond, np.random.default_rng(6))
    clean = lego.render(*STRAIGHT, Conditions()).astype(float)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.std(a.astype(float) - clean) == pytest.approx(3.0, rel=0.25)
    with pytest.raises(ValueError, match="rng"):
        lego.render(*STRAIGHT, cond)


def test_looking_away_from_the_plane_is_black(lego: CameraScene) -> None:
    away = np.diag([1.0, -1.0, -1.0])  # camera z pointing to -z
    assert lego.render(STRAIGHT[0], away, Conditions()).max() == 0


def test_unknown_scene_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="unknown camera scene 'forest'"):
        CameraScene("forest")


# -- the pattern card (training target of the FBG motion network) ---------------------------
@pytest.fixture(scope="module")
def pattern() -> CameraScene:
    return CameraScene("pattern")


def test_pattern_has_far_more_features_than_liver_at_30_mm(pattern: CameraScene,
                                                           liver: CameraScene) -> None:
    assert pattern.nominal_distance_mm == liver.nominal_distance_mm == 30.0
    n_pattern = orb_feature_count(pattern.render(*_bent(8.0), Conditions()))
    n_liver = orb_feature_count(liver.render(*_bent(8.0), Conditions()))
    assert n_pattern > 2000
    assert n_pattern > 20 * max(n_liver, 1)


@pytest.mark.parametrize("distance_mm", [60.0, 150.0])
def test_pattern_is_feature_rich_and_exposed_where_it_is_placed(distance_mm: float) -> None:
    scene = CameraScene("pattern", plane_z_mm=90.0 + distance_mm)
    img = scene.render(*STRAIGHT, Conditions())
    assert orb_feature_count(img) > 2000
    assert 40 < img.mean() < 160  # the card is lit for its distance: neither dark nor burnt


def test_pattern_texture_is_deterministic_and_seeded() -> None:
    from devices.physics.textures import pattern_texture

    a, b = pattern_texture(0, n_px=256), pattern_texture(0, n_px=256)
    assert np.array_equal(a.albedo, b.albedo)
    assert not np.array_equal(a.albedo, pattern_texture(1, n_px=256).albedo)
    assert a.albedo.min() < 0.1 and a.albedo.max() > 0.55  # ink and paper: high contrast
    assert not a.has_relief


def test_pattern_block_matches_in_one_place_only(pattern: CameraScene) -> None:
    """No periodicity: a 100 px block's TM_CCORR_NORMED response (the template matcher's, on
    a zero-mean copy so the peak is sharp) has no second peak near the true one."""
    grey = cv2.cvtColor(pattern.render(*_bent(5.0), Conditions()), cv2.COLOR_BGR2GRAY)
    grey = grey.astype(np.float32)
    block = grey[150:250, 150:250]
    response = cv2.matchTemplate(grey - grey.mean(), block - block.mean(), cv2.TM_CCOEFF_NORMED)
    _, best, _, loc = cv2.minMaxLoc(response)
    assert loc == (150, 150) and best > 0.99
    yy, xx = np.mgrid[0:response.shape[0], 0:response.shape[1]]
    far = np.hypot(xx - 150, yy - 150) > 10
    assert response[far].max() < 0.6


def test_the_cached_hand_renders_as_a_fresh_one(lego: CameraScene) -> None:
    """A still hand is computed once and reused: same frame as with the cache emptied, and the
    cached layers cannot be changed by a caller."""
    occ = Occluder(0.4, 0.3, 1.2)
    pos, rot = _bent(8.0)
    forget_cached_layers()
    first = lego.render(pos, rot, Conditions(occluder=occ))
    again = lego.render(pos, rot, Conditions(occluder=occ))
    forget_cached_layers()
    fresh = lego.render(pos, rot, Conditions(occluder=occ))
    assert np.array_equal(first, again) and np.array_equal(first, fresh)
    hand = lego._hand_layers(occ, 1.0)
    assert hand is lego._hand_layers(Occluder(0.4, 0.3, 1.2), 1.0)
    with pytest.raises(ValueError):
        hand.alpha[0, 0] = 1.0


def test_noise_is_unbiased_and_covers_bright_and_dark_pixels(lego: CameraScene) -> None:
    """The noise runs keep the per-pixel sigma, zero mean and independent channels; saturation
    only clips at 0 / 255."""
    scene = CameraScene("lego", CameraModel(96, 64, 90.0))
    rng = np.random.default_rng(3)
    clean = scene.render(*STRAIGHT, Conditions(gain=0.5)).astype(float)
    noise = np.stack([scene.render(*STRAIGHT, Conditions(gain=0.5, noise_std_dn=2.0), rng)
                      .astype(float) - clean for _ in range(20)])
    assert abs(noise.mean()) < 0.05 and noise.std() == pytest.approx(2.0, rel=0.05)
    per_channel = noise.reshape(-1, 3)
    assert np.abs(np.corrcoef(per_channel.T)[np.triu_indices(3, 1)]).max() < 0.05
