"""Tip-camera renderer: a pinhole camera at the robot tip looking at a textured plane.

Camera model (thesis §6.3.2, REFERENCE.md "tip camera"): 400 × 400 px, 90° *diagonal* field of
view. The focal length comes from the image diagonal::

    f_px = (sqrt(W² + H²) / 2) / tan(fov_diag / 2)        # 282.8 px for 400 × 400, 90°

which gives 70.5° horizontal FOV and ~0.16°/px, as the thesis states. The camera frame is the
tip frame (OpenCV convention): it looks along the tip z axis, image x along tip x, image y
along tip y. A pixel (u, v) is the ray ``d_tip = ((u - cx)/f, (v - cy)/f, 1)``, in the base frame
``d = R_tip · d_tip`` from the camera centre ``C = p_tip``.

Scene: a textured plane ``z = plane_z_mm`` facing the tip (normal -z), placed like the
thesis' set-ups (§6.3.2: the scene surface was 3 cm from the camera for the swine-viscera
"liver" scene and 15 cm for the LEGO scene). Each ray is intersected with the plane
(``t = (z_p - C_z) / d_z``), the hit point is looked up in the texture with ``cv2.remap`` (from a
mip level matched to the footprint; the texture tiles the plane, so a strongly bent tip still
sees the scene), then shaded; rays that never reach the plane (looking away from it) are black:

* illumination by the tip LED, co-located with the camera: inverse-square falloff from the
  nominal scene distance, Lambert ``cos`` of incidence, and a ``cos²`` beam pattern about the
  optical axis (this also gives the vignetting);
* Phong highlights ``ks · (n·v)^shininess`` (light = view direction) with the surface normal from
  the texture's height slopes: the "wet" liver look, the highlights slide as the tip moves;
* ``gain`` multiplies the tip lighting (dim light < 1, darkness = 0);
* an external LED: a saturating bright spot with a halo, added in the image;
* an occluder: a skin-coloured "hand" whose silhouette (palm edge with finger lobes) covers
  exactly the requested fraction of the image, entering from a given direction;
* motion blur: a line kernel along the image motion of the centre ray's scene point between the
  previous and current pose, times ``exposure_fraction`` (exposure time × frame rate);
* sensor noise: Gaussian, ``noise_std_dn`` (8-bit digital numbers), from the caller's rng.

Images are (H, W, 3) uint8 BGR (OpenCV order). Pure numpy/OpenCV; no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from devices.physics.textures import SCENES, Texture, scene_texture

F32 = NDArray[np.float32]
Image = NDArray[np.uint8]

#: Camera-to-scene distance (mm) per scene, thesis §6.3.2.
SCENE_DISTANCE_MM: dict[str, float] = {"lego": 150.0, "liver": 30.0}
#: Skin tone (BGR reflectance) of the occluding hand.
SKIN_BGR = np.array((0.55, 0.68, 0.88), np.float32)
#: Ambient light as a fraction of the tip LED at the nominal distance.
AMBIENT = 0.04
#: Exposure scale: the tip LED at the nominal distance maps albedo 0.6 to ~full scale.
EXPOSURE = 1.7
#: Longest motion-blur kernel (px).
MAX_BLUR_PX = 41


@dataclass(frozen=True)
class CameraModel:
    """Pinhole intrinsics from size and diagonal field of view (px, degrees)."""

    width_px: int = 400
    height_px: int = 400
    fov_diag_deg: float = 90.0

    def __post_init__(self) -> None:
        if self.width_px <= 0 or self.height_px <= 0:
            raise ValueError(f"image size must be > 0, got {self.width_px}x{self.height_px}")
        if not 0 < self.fov_diag_deg < 180:
            raise ValueError(f"fov_diag_deg must be in (0, 180), got {self.fov_diag_deg}")

    @property
    def focal_px(self) -> float:
        """f = (diagonal / 2) / tan(fov_diag / 2) in px."""
        half_diag = 0.5 * math.hypot(self.width_px, self.height_px)
        return half_diag / math.tan(math.radians(self.fov_diag_deg) / 2)

    @property
    def principal_point_px(self) -> tuple[float, float]:
        """(cx, cy): the image centre, in pixel-centre coordinates."""
        return (self.width_px - 1) / 2, (self.height_px - 1) / 2

    @property
    def K(self) -> NDArray[np.float64]:  # noqa: N802 - the usual name of the intrinsics matrix
        """3x3 intrinsic matrix."""
        f = self.focal_px
        cx, cy = self.principal_point_px
        return np.array([[f, 0, cx], [0, f, cy], [0, 0, 1]], dtype=float)

    @property
    def deg_per_px(self) -> float:
        """Mean angular size of a pixel along the diagonal (degrees)."""
        return self.fov_diag_deg / math.hypot(self.width_px, self.height_px)

    def project(self, points_mm: ArrayLike, position_mm: ArrayLike,
                rotation: ArrayLike) -> NDArray[np.float64]:
        """Project base-frame points (N, 3) mm to pixels (N, 2); NaN behind the camera."""
        pts = np.atleast_2d(np.asarray(points_mm, float))
        cam = (pts - np.asarray(position_mm, float)) @ np.asarray(rotation, float)
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = self.focal_px * cam[:, :2] / z[:, None] + np.array(self.principal_point_px)
        uv[z <= 1e-9] = np.nan
        return uv


@dataclass(frozen=True)
class LedSpot:
    """An external bright LED seen in the image: centre (px), radius (px), intensity (1 = white)."""

    center_px: tuple[float, float]
    radius_px: float = 30.0
    intensity: float = 1.5


@dataclass(frozen=True)
class Occluder:
    """A hand covering ``coverage`` (0..1) of the image, entering from ``angle_rad``.

    ``angle_rad`` = 0 enters from the left edge; ``phase`` shifts the finger lobes (animate both
    for a moving hand). ``brightness`` scales its (LED-lit) skin colour.
    """

    coverage: float
    angle_rad: float = 0.0
    phase: float = 0.0
    brightness: float = 1.0


@dataclass(frozen=True)
class Conditions:
    """Per-frame imaging conditions (all optional effects off by default)."""

    gain: float = 1.0
    led: LedSpot | None = None
    occluder: Occluder | None = None
    noise_std_dn: float = 0.0
    exposure_fraction: float = 0.0
    """Exposure time × frame rate: 0 = no motion blur, 1 = shutter open the whole frame."""


@dataclass(frozen=True)
class Pose:
    """Camera (tip) pose: position (3,) mm and rotation (3, 3) in the base frame."""

    position_mm: NDArray[np.float64]
    rotation: NDArray[np.float64] = field(default_factory=lambda: np.eye(3))


def _mip_levels(tex: NDArray[np.float32], n: int) -> list[NDArray[np.float32]]:
    levels = [tex]
    for _ in range(n):
        levels.append(cv2.pyrDown(levels[-1]))
    return levels


class CameraScene:
    """Render a named scene (``lego`` / ``liver``) from a tip pose.

    ``plane_z_mm``: height of the scene plane in the base frame; default is
    ``robot_length_mm + SCENE_DISTANCE_MM[scene]`` (camera looking down a straight robot).
    """

    def __init__(self, scene: str = "lego", camera: CameraModel | None = None, *,
                 robot_length_mm: float = 90.0, plane_z_mm: float | None = None,
                 texture_seed: int = 0) -> None:
        if scene not in SCENES:
            raise ValueError(f"unknown camera scene {scene!r}; known: {', '.join(SCENES)}")
        self.scene = scene
        self.camera = camera or CameraModel()
        self.nominal_distance_mm = SCENE_DISTANCE_MM[scene]
        self.plane_z_mm = (robot_length_mm + self.nominal_distance_mm if plane_z_mm is None
                           else float(plane_z_mm))
        self.texture: Texture = scene_texture(scene, texture_seed)

    # -- cached geometry ---------------------------------------------------------------------
    @cached_property
    def _rays_uv(self) -> tuple[F32, F32]:
        """Normalised image coordinates (u, v), each (H, W): the tip-frame ray is (u, v, 1)."""
        cam = self.camera
        cx, cy = cam.principal_point_px
        u = (np.arange(cam.width_px, dtype=np.float32) - cx) / np.float32(cam.focal_px)
        v = (np.arange(cam.height_px, dtype=np.float32) - cy) / np.float32(cam.focal_px)
        uu, vv = np.meshgrid(u, v)
        return uu, vv

    @cached_property
    def _beam(self) -> F32:
        """cos² of each ray's angle to the optical axis (LED beam pattern, vignetting)."""
        u, v = self._rays_uv
        return (1.0 / (u * u + v * v + 1.0)).astype(np.float32)

    @cached_property
    def _albedo_mips(self) -> list[F32]:
        return _mip_levels(self.texture.albedo, 4)

    @cached_property
    def _grad_mips(self) -> list[F32]:
        return _mip_levels(self.texture.height_grad, 4)

    @cached_property
    def _pixel_grid(self) -> tuple[F32, F32]:
        cam = self.camera
        yy, xx = np.mgrid[0:cam.height_px, 0:cam.width_px].astype(np.float32)
        return xx, yy

    # -- rendering ---------------------------------------------------------------------------
    def render(self, position_mm: ArrayLike, rotation: ArrayLike, conditions: Conditions,
               rng: np.random.Generator | None = None,
               previous: Pose | None = None) -> Image:
        """Render one frame (H, W, 3) uint8 BGR from the tip pose (position (3,) mm, R (3, 3)).

        ``previous`` is the pose at the previous frame (for motion blur); ``rng`` draws the
        sensor noise (required when ``conditions.noise_std_dn > 0``).
        """
        c = np.asarray(position_mm, np.float32).reshape(3)
        rot = np.asarray(rotation, np.float32).reshape(3, 3)
        u, v = self._rays_uv
        # Base-frame ray directions d = R (u, v, 1), one (H, W) array per component.
        dx = rot[0, 0] * u + rot[0, 1] * v + rot[0, 2]
        dy = rot[1, 0] * u + rot[1, 1] * v + rot[1, 2]
        dz = rot[2, 0] * u + rot[2, 1] * v + rot[2, 2]
        valid = dz > 1e-6
        if self.plane_z_mm <= c[2]:
            valid[:] = False
        t = (self.plane_z_mm - c[2]) / np.where(valid, dz, 1.0)
        t[~valid] = 0.0
        norm = np.sqrt(dx * dx + dy * dy + dz * dz)
        dist = t * norm  # ray length to the hit point (mm)

        tex = self.texture
        # Mip level: texel size close to the footprint of a pixel at the optical-axis distance.
        axis_z = float(rot[2, 2])
        axis_dist = ((self.plane_z_mm - c[2]) / axis_z if axis_z > 1e-3
                     else self.nominal_distance_mm)
        footprint_mm = max(axis_dist, 1e-3) / self.camera.focal_px
        level = int(np.clip(np.floor(np.log2(max(footprint_mm / tex.mm_per_px, 1.0))), 0, 4))
        scale = tex.mm_per_px * 2**level
        map_x = (c[0] + t * dx - tex.origin_mm[0]) / scale
        map_y = (c[1] + t * dy - tex.origin_mm[1]) / scale
        map_x[~valid] = -10.0
        map_y[~valid] = -10.0
        albedo = cv2.remap(self._albedo_mips[level], map_x, map_y, cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_WRAP)

        # Shading by the co-located tip LED; n . v with v = -d/|d| (hit point -> camera).
        falloff = np.minimum((self.nominal_distance_mm / np.maximum(dist, 1e-3)) ** 2, 4.0)
        light = EXPOSURE * falloff * self._beam
        if tex.has_relief:
            grad = cv2.remap(self._grad_mips[level], map_x, map_y, cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_WRAP)
            gx, gy = grad[..., 0], grad[..., 1]
            # Surface normal n = (gx, gy, -1)/|.| facing the camera.
            n_dot_v = (dz - gx * dx - gy * dy) / (norm * np.sqrt(gx * gx + gy * gy + 1.0))
        else:
            n_dot_v = dz / norm
        np.clip(n_dot_v, 0.0, 1.0, out=n_dot_v)
        lit = light * conditions.gain
        img = albedo * (lit * n_dot_v + AMBIENT * conditions.gain)[..., None]
        if tex.specular > 0:
            img += (lit * (tex.specular * n_dot_v**tex.shininess))[..., None]
        img[~valid] = 0.0

        if conditions.occluder is not None and conditions.occluder.coverage > 0:
            img = self._occlude(img, conditions.occluder, conditions.gain)
        if conditions.led is not None:
            img = self._led(img, conditions.led)
        if previous is not None and conditions.exposure_fraction > 0:
            img = self._motion_blur(img, c, rot, previous, conditions.exposure_fraction)

        out = img * 255.0
        if conditions.noise_std_dn > 0:
            if rng is None:
                raise ValueError("render: noise_std_dn > 0 needs an rng")
            out += conditions.noise_std_dn * rng.standard_normal(out.shape, dtype=np.float32)
        return np.clip(out + 0.5, 0, 255).astype(np.uint8)

    def _occlude(self, img: F32, occ: Occluder, gain: float) -> F32:
        """Blend a skin-coloured hand silhouette covering ``occ.coverage`` of the image.

        The silhouette is computed on a 4x coarser grid (exact coverage there) and upsampled
        linearly, which also gives the soft, out-of-focus edge of a hand close to the lens.
        """
        cam = self.camera
        h, w = max(cam.height_px // 4, 1), max(cam.width_px // 4, 1)
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        size = float(max(h, w))
        ca, sa = math.cos(occ.angle_rad), math.sin(occ.angle_rad)
        # s: depth into the image from the entry edge; p: position across the entry edge.
        s = ((xx - (w - 1) / 2) * ca + (yy - (h - 1) / 2) * sa) / size
        p = (-(xx - (w - 1) / 2) * sa + (yy - (h - 1) / 2) * ca) / size
        # Finger lobes: the boundary reaches further where the fingers are.
        shift = 0.05 * math.sin(occ.phase)
        fingers = np.zeros_like(s)
        for k in range(4):
            fingers += np.exp(-(((p - (k - 1.5) * 0.16 - shift) / 0.05) ** 2))
        score = s - 0.18 * fingers
        if occ.coverage >= 1.0:
            small = np.ones_like(score)
        else:
            flat = np.sort(score, axis=None)
            k_cov = round(occ.coverage * flat.size)
            small = (score < flat[k_cov]).astype(np.float32) if k_cov > 0 else np.zeros_like(s)
            small = cv2.GaussianBlur(small, (0, 0), 1.5)  # out of focus: ~6 px soft edge
        mask = cv2.resize(small, (cam.width_px, cam.height_px), interpolation=cv2.INTER_LINEAR)
        # The hand is close to the LED: bright, smoothly shaded, no texture.
        shade_small = 0.9 - 0.25 * (s - s.min()) / max(float(np.ptp(s)), 1e-6)
        shade = cv2.resize(shade_small.astype(np.float32), (cam.width_px, cam.height_px))
        hand = SKIN_BGR[None, None, :] * (shade * occ.brightness * max(gain, 0.0))[..., None]
        m = mask[..., None]
        return img * (1 - m) + hand * m

    def _led(self, img: F32, led: LedSpot) -> F32:
        """Add a saturating LED spot (Gaussian core + wide halo), white-blue."""
        xx, yy = self._pixel_grid
        r2 = (xx - led.center_px[0]) ** 2 + (yy - led.center_px[1]) ** 2
        sigma2 = max(led.radius_px, 1.0) ** 2
        spot = led.intensity * (np.exp(-r2 / (0.5 * sigma2)) + 0.25 * np.exp(-r2 / (6 * sigma2)))
        colour = np.array((1.0, 0.97, 0.92), np.float32)
        return img + spot.astype(np.float32)[..., None] * colour

    def _motion_blur(self, img: F32, c: F32, rot: F32, previous: Pose,
                     exposure_fraction: float) -> F32:
        """Blur along the image motion of the centre ray's scene point since ``previous``."""
        axis = rot[:, 2]
        if axis[2] <= 1e-6:
            return img
        point = c + axis * (self.plane_z_mm - c[2]) / axis[2]
        uv_prev = self.camera.project(point, previous.position_mm, previous.rotation)[0]
        if not np.all(np.isfinite(uv_prev)):
            return img
        centre = np.array(self.camera.principal_point_px)
        motion = (centre - uv_prev) * exposure_fraction  # px during the exposure
        length = float(np.hypot(*motion))
        if length < 1.0:
            return img
        k = int(min(MAX_BLUR_PX, 2 * math.ceil(length / 2) + 1))
        kernel = np.zeros((k, k), np.float32)
        half = (k - 1) / 2
        direction = motion / length
        n_samples = 4 * k
        for a in np.linspace(-0.5, 0.5, n_samples):
            x, y = half + a * min(length, k - 1) * direction
            kernel[round(y), round(x)] += 1.0
        kernel /= kernel.sum()
        return cv2.filter2D(img, -1, kernel, borderType=cv2.BORDER_REFLECT)


def orb_feature_count(image: Image, n_features: int = 20000) -> int:
    """Number of ORB keypoints (grey image, default FAST threshold): the 'matchable features'."""
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    orb = cv2.ORB_create(nfeatures=n_features)
    return len(orb.detect(grey, None))
