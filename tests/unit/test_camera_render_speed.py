"""The fast tip-camera renderer against the direct per-ray formulation it replaced.

`reference_render` below is the former `CameraScene.render` (float32, one ray per pixel: ray-plane
intersection, ``cv2.remap`` of the texture mip, shading per pixel; LED, hand and blur as before).
The fast renderer (homography warp, coarse shading tables, uint8 pipeline) must match it within a
few 8-bit digital numbers on poses that cover straight, bent, oblique, horizon-crossing and
off-texture (tiled) views, and with each image effect on. Plus a wide-margin speed ratio.
"""

from __future__ import annotations

import math
import time

import cv2
import numpy as np
import pytest

from devices.physics.camera_scene import (
    AMBIENT,
    EXPOSURE,
    MAX_BLUR_PX,
    SKIN_BGR,
    CameraModel,
    CameraScene,
    Conditions,
    LedSpot,
    Occluder,
    Pose,
)
from hil import kinematics as km


def _mips(tex: np.ndarray, n: int = 4) -> list[np.ndarray]:
    levels = [tex]
    for _ in range(n):
        levels.append(cv2.pyrDown(levels[-1]))
    return levels


def _reference_base(scene: CameraScene, c: np.ndarray, rot: np.ndarray, gain: float) -> np.ndarray:
    """The lit plane, float (H, W, 3) in [0, ~]: the former per-ray formulation."""
    cam, tex = scene.camera, scene.texture
    cx, cy = cam.principal_point_px
    u = (np.arange(cam.width_px, dtype=np.float32) - cx) / np.float32(cam.focal_px)
    v = (np.arange(cam.height_px, dtype=np.float32) - cy) / np.float32(cam.focal_px)
    u, v = np.meshgrid(u, v)
    c, rot = c.astype(np.float32), rot.astype(np.float32)
    dx = rot[0, 0] * u + rot[0, 1] * v + rot[0, 2]
    dy = rot[1, 0] * u + rot[1, 1] * v + rot[1, 2]
    dz = rot[2, 0] * u + rot[2, 1] * v + rot[2, 2]
    valid = dz > 1e-6
    if scene.plane_z_mm <= c[2]:
        valid[:] = False
    t = (scene.plane_z_mm - c[2]) / np.where(valid, dz, 1.0)
    t[~valid] = 0.0
    norm = np.sqrt(dx * dx + dy * dy + dz * dz)
    axis_z = float(rot[2, 2])
    axis_dist = (scene.plane_z_mm - c[2]) / axis_z if axis_z > 1e-3 else scene.nominal_distance_mm
    footprint = max(axis_dist, 1e-3) / cam.focal_px
    level = int(np.clip(np.floor(np.log2(max(footprint / tex.mm_per_px, 1.0))), 0, 4))
    scale = tex.mm_per_px * 2**level
    map_x = (c[0] + t * dx - tex.origin_mm[0]) / scale
    map_y = (c[1] + t * dy - tex.origin_mm[1]) / scale
    map_x[~valid] = -10.0
    map_y[~valid] = -10.0
    albedo = cv2.remap(_mips(tex.albedo)[level], map_x, map_y, cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_WRAP)
    falloff = np.minimum((scene.nominal_distance_mm / np.maximum(t * norm, 1e-3)) ** 2, 4.0)
    light = EXPOSURE * falloff / (u * u + v * v + 1.0)
    if tex.has_relief:
        grad = cv2.remap(_mips(tex.height_grad)[level], map_x, map_y, cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_WRAP)
        gx, gy = grad[..., 0], grad[..., 1]
        n_dot_v = (dz - gx * dx - gy * dy) / (norm * np.sqrt(gx * gx + gy * gy + 1.0))
    else:
        n_dot_v = dz / norm
    np.clip(n_dot_v, 0.0, 1.0, out=n_dot_v)
    lit = light * gain
    img = albedo * (lit * n_dot_v + AMBIENT * gain)[..., None]
    if tex.specular > 0:
        img += (lit * (tex.specular * n_dot_v**tex.shininess))[..., None]
    img[~valid] = 0.0
    return img


def _reference_hand(cam: CameraModel, img: np.ndarray, occ: Occluder, gain: float) -> np.ndarray:
    h, w = cam.height_px // 4, cam.width_px // 4
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    size = float(max(h, w))
    ca, sa = math.cos(occ.angle_rad), math.sin(occ.angle_rad)
    s = ((xx - (w - 1) / 2) * ca + (yy - (h - 1) / 2) * sa) / size
    p = (-(xx - (w - 1) / 2) * sa + (yy - (h - 1) / 2) * ca) / size
    fingers = sum(np.exp(-(((p - (k - 1.5) * 0.16 - 0.05 * math.sin(occ.phase)) / 0.05) ** 2))
                  for k in range(4))
    score = s - 0.18 * fingers
    flat = np.sort(score, axis=None)
    small = (score < flat[round(occ.coverage * flat.size)]).astype(np.float32)
    small = cv2.GaussianBlur(small, (0, 0), 1.5)
    mask = cv2.resize(small, (cam.width_px, cam.height_px))[..., None]
    shade = 0.9 - 0.25 * (s - s.min()) / max(float(np.ptp(s)), 1e-6)
    shade = cv2.resize(shade.astype(np.float32), (cam.width_px, cam.height_px))
    hand = SKIN_BGR[None, None, :] * (shade * occ.brightness * gain)[..., None]
    return img * (1 - mask) + hand * mask


def _reference_led(cam: CameraModel, img: np.ndarray, led: LedSpot) -> np.ndarray:
    yy, xx = np.mgrid[0:cam.height_px, 0:cam.width_px].astype(np.float32)
    r2 = (xx - led.center_px[0]) ** 2 + (yy - led.center_px[1]) ** 2
    sigma2 = max(led.radius_px, 1.0) ** 2
    spot = led.intensity * (np.exp(-r2 / (0.5 * sigma2)) + 0.25 * np.exp(-r2 / (6 * sigma2)))
    return img + spot[..., None] * np.array((1.0, 0.97, 0.92), np.float32)


def _reference_blur(scene: CameraScene, img: np.ndarray, c: np.ndarray, rot: np.ndarray,
                    previous: Pose, exposure_fraction: float) -> np.ndarray:
    point = c + rot[:, 2] * (scene.plane_z_mm - c[2]) / rot[2, 2]
    uv_prev = scene.camera.project(point, previous.position_mm, previous.rotation)[0]
    motion = (np.array(scene.camera.principal_point_px) - uv_prev) * exposure_fraction
    length = float(np.hypot(*motion))
    if length < 1.0:
        return img
    k = int(min(MAX_BLUR_PX, 2 * math.ceil(length / 2) + 1))
    kernel = np.zeros((k, k), np.float32)
    for a in np.linspace(-0.5, 0.5, 4 * k):
        x, y = (k - 1) / 2 + a * min(length, k - 1) * motion / length
        kernel[round(y), round(x)] += 1.0
    return cv2.filter2D(img, -1, kernel / kernel.sum(), borderType=cv2.BORDER_REFLECT)


def reference_render(scene: CameraScene, position_mm: np.ndarray, rotation: np.ndarray,
                     cond: Conditions, previous: Pose | None = None) -> np.ndarray:
    """The former renderer (no noise): uint8 BGR."""
    c, rot = np.asarray(position_mm, float), np.asarray(rotation, float)
    img = _reference_base(scene, c, rot, cond.gain)
    if cond.occluder is not None:
        img = _reference_hand(scene.camera, img, cond.occluder, cond.gain)
    if cond.led is not None:
        img = _reference_led(scene.camera, img, cond.led)
    if previous is not None and cond.exposure_fraction > 0:
        img = _reference_blur(scene, img, c, rot, previous, cond.exposure_fraction)
    return np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)


def _bent(bend_deg: float, phi_rad: float) -> tuple[np.ndarray, np.ndarray]:
    k = math.radians(bend_deg) / 90.0
    return km.cc_tip_position(k, phi_rad, 90.0), km.cc_tip_rotation(k, phi_rad, 90.0)


POSES = {
    "straight": (np.array([0.0, 0.0, 90.0]), np.eye(3)),
    "bent 8": _bent(8.0, 0.3),
    "bent 20": _bent(20.0, 1.0),
    "oblique 45": _bent(45.0, 2.0),
    "horizon 90": _bent(90.0, 0.5),
    "away 120": _bent(120.0, 4.0),
    "off texture": (np.array([330.0, -140.0, 90.0]), km.cc_tip_rotation(0.002, 0.7, 90.0)),
    "straddles tile": (np.array([95.0, 0.0, 90.0]), np.eye(3)),
}


def _assert_close(fast: np.ndarray, ref: np.ndarray, mean_dn: float = 1.0, p99_dn: float = 6.0,
                  max_dn: int = 40, frac_over_8: float = 0.005) -> None:
    d = np.abs(fast.astype(int) - ref.astype(int))
    assert fast.shape == ref.shape and fast.dtype == np.uint8
    assert d.mean() < mean_dn, f"mean |diff| {d.mean():.2f} DN"
    assert np.percentile(d, 99) <= p99_dn, f"p99 |diff| {np.percentile(d, 99):.1f} DN"
    assert d.max() <= max_dn, f"max |diff| {d.max()} DN"
    assert (d.max(axis=-1) > 8).mean() < frac_over_8, "too many pixels off by > 8 DN"


@pytest.fixture(scope="module", params=["lego", "liver"])
def scene(request: pytest.FixtureRequest) -> CameraScene:
    return CameraScene(request.param)


@pytest.mark.parametrize("pose", list(POSES))
def test_matches_the_per_ray_reference(scene: CameraScene, pose: str) -> None:
    pos, rot = POSES[pose]
    fast = scene.render(pos, rot, Conditions())
    ref = reference_render(scene, pos, rot, Conditions())
    # The textures are not seamless: where a view straddles the tile seam, the liver's
    # half-resolution shading rounds the seam's step edge off (a few px along one line).
    _assert_close(fast, ref, max_dn=64 if pose == "straddles tile" else 40)
    if pose in ("horizon 90", "away 120"):  # rays that miss the plane are black in both
        sky_fast, sky_ref = ~fast.any(axis=-1), ~ref.any(axis=-1)
        assert sky_ref.mean() > 0.2 and (sky_fast != sky_ref).mean() < 0.005


def test_a_textured_point_lands_where_the_camera_model_projects_it() -> None:
    """A bright dot on the plane shows at CameraModel.project of its position (< 1 px)."""
    scene = CameraScene("liver")
    dot_mm = np.array([4.0, -3.0, scene.plane_z_mm])
    pos, rot = _bent(12.0, 0.8)
    expected = scene.camera.project(dot_mm, pos, rot)[0]
    tex = scene.texture
    albedo = tex.albedo.copy()
    col, row = ((dot_mm[:2] - np.array(tex.origin_mm)) / tex.mm_per_px).round().astype(int)
    cv2.circle(albedo, (int(col), int(row)), 6, (1.0, 1.0, 1.0), -1)
    bright = CameraScene("liver")
    bright.texture = type(tex)(tex.name, albedo, tex.height_grad, tex.origin_mm, tex.mm_per_px,
                               tex.specular, tex.shininess, tex.feature_texels)
    diff = (bright.render(pos, rot, Conditions()).astype(float)
            - scene.render(pos, rot, Conditions()).astype(float)).sum(axis=-1)
    diff[diff < 0.5 * diff.max()] = 0
    yy, xx = np.mgrid[0:diff.shape[0], 0:diff.shape[1]]
    found = np.array([(xx * diff).sum(), (yy * diff).sum()]) / diff.sum()
    np.testing.assert_allclose(found, expected, atol=1.0)


def test_odd_sizes_and_gains_match(scene: CameraScene) -> None:
    small = CameraScene(scene.scene, CameraModel(161, 121, 80.0))
    pos, rot = POSES["bent 20"]
    for gain in (1.0, 0.3, 0.0):
        cond = Conditions(gain=gain)
        _assert_close(small.render(pos, rot, cond), reference_render(small, pos, rot, cond))


@pytest.mark.parametrize("effect", ["hand", "led", "short blur", "long blur", "all"])
def test_effects_match_the_reference(scene: CameraScene, effect: str) -> None:
    pos, rot = POSES["bent 8"]
    hand = Occluder(0.4, 0.7, 1.0)
    led = LedSpot((260.0, 140.0), radius_px=25.0)
    prev = {"short blur": Pose(*_bent(8.0, 0.22)), "long blur": Pose(*_bent(10.0, 0.1)),
            "all": Pose(*_bent(8.0, 0.25))}.get(effect)
    cond = Conditions(occluder=hand if effect in ("hand", "all") else None,
                      led=led if effect in ("led", "all") else None,
                      exposure_fraction=1.0 if prev is not None else 0.0)
    fast = scene.render(pos, rot, cond, previous=prev)
    ref = reference_render(scene, pos, rot, cond, prev)
    # The fast pipeline is uint8: it saturates at 255 *before* the blur average (the reference
    # averaged unclipped values), which shows at the edges of saturated bricks / highlights;
    # long blurs are box averages along the exact direction. The hand goes into the shading
    # layers before anything clips, so alone it matches as closely as the plain frames.
    if effect in ("hand", "led"):
        _assert_close(fast, ref)
    _assert_close(fast, ref, mean_dn=2.0, p99_dn=20.0, max_dn=255, frac_over_8=0.04)
    assert not np.array_equal(fast, scene.render(pos, rot, Conditions()))


def test_noise_windows_differ_between_frames() -> None:
    scene = CameraScene("lego", CameraModel(64, 48, 90.0))
    rng = np.random.default_rng(1)
    cond = Conditions(gain=0.5, noise_std_dn=4.0)
    clean = scene.render(*POSES["straight"], Conditions(gain=0.5)).astype(float)
    frames = [scene.render(*POSES["straight"], cond, rng).astype(float) - clean for _ in range(8)]
    corr = np.corrcoef([f.ravel() for f in frames])
    assert np.abs(corr[np.triu_indices(8, 1)]).max() < 0.1  # independent from frame to frame
    assert np.mean([f.std() for f in frames]) == pytest.approx(4.0, rel=0.1)


def test_much_faster_than_the_reference() -> None:
    """Speed is benchmarked by ``hil bench devices.camera``; here only a very wide ratio."""
    scene = CameraScene("lego")
    pos, rot = POSES["bent 8"]

    def best_ms(fn: object, n: int = 5) -> float:
        out = []
        for _ in range(n):
            t0 = time.perf_counter()
            fn()  # type: ignore[operator]
            out.append(time.perf_counter() - t0)
        return min(out)

    fast = best_ms(lambda: scene.render(pos, rot, Conditions()))
    ref = best_ms(lambda: reference_render(scene, pos, rot, Conditions()))
    assert fast < ref / 2  # measured ~10x
