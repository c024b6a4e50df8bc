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
"liver" scene and 15 cm for the LEGO scene). The pixel -> plane map is a homography, so the
texture lookup is one ``cv2.warpPerspective`` (uint8, from a mip level matched to the footprint;
the texture tiles the plane, so a strongly bent tip still sees the scene). Smooth shading is
computed on a coarse grid and upsampled; textures without fine detail (liver) are shaded on a
2x coarser grid, and their (small) LED spot and motion blur are applied there too, before the
one upsampling. Shading layers are quantised to uint8 and multiplied / added into the uint8
albedo (no float pass at full resolution). Rays that never reach the plane (looking away from
it) are black:

* illumination by the tip LED, co-located with the camera: inverse-square falloff from the
  nominal scene distance, Lambert ``cos`` of incidence, and a ``cos²`` beam pattern about the
  optical axis (this also gives the vignetting);
* Phong highlights ``ks · (n·v)^shininess`` (light = view direction) with the surface normal from
  the texture's height slopes: the "wet" liver look, the highlights slide as the tip moves;
* ``gain`` multiplies the tip lighting (dim light < 1, darkness = 0);
* an external LED: a saturating bright spot with a halo, added in the image (a wide spot goes
  into the additive shading layer on the 4x coarse grid, as does the hand's colour: the two
  tinted layers and the grey highlights make one BGR layer in one merge);
* an occluder: a skin-coloured "hand" whose silhouette (palm edge with finger lobes) covers
  exactly the requested fraction of the image, entering from a given direction; its soft mask
  and colour are as smooth as the shading, so they are blended into the shading layers on the
  coarse grid (into the image only where the horizon crosses it); cached per occluder, so a
  still hand is computed once;
* motion blur: a line kernel along the image motion of the centre ray's scene point between the
  previous and current pose, times ``exposure_fraction`` (exposure time × frame rate); long
  lines are a short line kernel and a comb of whole-pixel shifted copies (step doubling, summed
  in int16); on the liver's coarse grid they rotate into a canvas sampled every 1.5 px along
  the motion, box-average, rotate back;
* sensor noise: Gaussian, ``noise_std_dn`` (8-bit digital numbers): a window of a fixed noise
  tile at an offset and sign drawn from the caller's rng.

Images are (H, W, 3) uint8 BGR (OpenCV order); the pipeline is uint8, so values saturate at 255
before the blur (and before the hand's soft edge where the horizon is in view). Pure
numpy/OpenCV; no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cache, lru_cache

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from devices.physics.textures import SCENES, Texture, scene_texture

F32 = NDArray[np.float32]
Image = NDArray[np.uint8]

#: Camera-to-scene distance (mm) per scene, thesis §6.3.2; the ``pattern`` card is placed at
#: the liver's working distance (where the FBG motion network is trained) and lit for it.
SCENE_DISTANCE_MM: dict[str, float] = {"lego": 150.0, "liver": 30.0, "pattern": 30.0}
#: Scenes whose lighting / exposure is set for wherever they are placed (a calibration card:
#: the lab adjusts the exposure to the card), instead of for their SCENE_DISTANCE_MM.
EXPOSED_WHERE_PLACED = frozenset({"pattern"})
#: Skin tone (BGR reflectance) of the occluding hand.
SKIN_BGR = np.array((0.55, 0.68, 0.88), np.float32)
SKIN_TUPLE = tuple(float(b) for b in SKIN_BGR)
#: Colour (BGR) of the external LED: white-blue.
LED_BGR = (1.0, 0.97, 0.92)
#: Ambient light as a fraction of the tip LED at the nominal distance.
AMBIENT = 0.04
#: Exposure scale: the tip LED at the nominal distance maps albedo 0.6 to ~full scale.
EXPOSURE = 1.7
#: Longest motion-blur kernel (px).
MAX_BLUR_PX = 41
#: Longer blur kernels than this go through a comb (or rotate + box average on a coarse grid)
#: instead of one ``cv2.filter2D``.
DIRECT_BLUR_PX = 11
#: Box lengths (px) from which the long blur samples the motion line every ~BLUR_SAMPLE_PX.
SPARSE_BLUR_PX = 24
#: Spacing (px) of the samples along a long motion line: the bilinear taps still cover every
#: pixel (about as close to the line kernel as 1 px sampling; at 2 px they alias), with 2/3 of
#: the canvas to warp.
BLUR_SAMPLE_PX = 1.5
#: Longest short line (px) a long (non-splat) blur is built from: the rest is a comb of
#: whole-pixel shifted copies (about 5 filter2D taps plus one image add per doubling).
COMB_SEGMENT_PX = 6.0
#: Splatted line-kernel cells with less weight than this many of its samples are dropped.
SPLAT_MIN_SAMPLES = 0.5
#: Mip levels below the full-resolution texture.
MIP_LEVELS = 4
#: Step (px) of the coarse grid the smooth shading of flat textures is computed on.
SHADING_STEP_PX = 4
#: Extra rows / columns of the sensor-noise tile: the range of the per-frame offsets.
NOISE_PAD_PX = 256
#: Rays with a smaller z component (per unit tip-frame z) never reach the plane: black.
RAY_DZ_MIN = 1e-6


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


def _mip_levels(tex: F32, n: int) -> list[F32]:
    levels = [tex]
    for _ in range(n):
        levels.append(cv2.pyrDown(levels[-1]))
    return levels


@dataclass(frozen=True, eq=False)
class _Grid:
    """A sampling grid over the image: ``size`` (w, h) points whose bilinear upsampling by
    ``cv2.resize`` lands on the full-resolution pixels (pixel-centre convention)."""

    size: tuple[int, int]
    to_pixel: NDArray[np.float64]
    """3x3: grid (j, i, 1) -> full-resolution pixel (x, y, 1)."""
    rays: F32
    """(h, w, 3) unit tip-frame rays of the grid points."""
    beam: F32
    """(h, w) cos² of each ray's angle to the optical axis (LED beam pattern, vignetting)."""


@cache
def _noise_tiles(std_dn: float, height_px: int, width_px: int) -> tuple[Image, Image]:
    """Rounded Gaussian sensor noise (std ``std_dn``) split as (positive part, negative part).

    One tile (H + pad, W + pad, 3) from a fixed seed; a frame's noise is a window of it at an
    offset (and sign) drawn from the caller's rng, so frames stay independent and seeded.
    """
    gen = np.random.default_rng(0x5EED)
    shape = (height_px + NOISE_PAD_PX, width_px + NOISE_PAD_PX, 3)
    noise = np.rint(std_dn * gen.standard_normal(shape, dtype=np.float32))
    np.clip(noise, -255, 255, out=noise)
    return (np.maximum(noise, 0).astype(np.uint8), np.maximum(-noise, 0).astype(np.uint8))


@dataclass(frozen=True, eq=False)
class _TextureTables:
    """Render tables of one texture, shared by every scene that uses it."""

    albedo_scale: float
    """Albedo per uint8 step of ``albedo_mips`` (the max albedo maps to 255)."""
    albedo_mips: list[Image]
    normal_mips: list[F32]
    """Per-texel ``(-gx, -gy, 1) / |.|`` from the slope mips (empty for a flat texture):
    its dot product with the unit ray is n . v."""


@cache
def _texture_tables(tex: Texture) -> _TextureTables:
    """uint8 albedo mips (+ unit-normal mips for relief); built once per texture."""
    scale = max(float(tex.albedo.max()), 1e-6) / 255.0
    albedo = [np.clip(np.rint(a / scale), 0, 255).astype(np.uint8)
              for a in _mip_levels(tex.albedo, MIP_LEVELS)]
    normals = []
    if tex.has_relief:
        for g in _mip_levels(tex.height_grad, MIP_LEVELS):
            n = np.concatenate([-g, np.ones_like(g[..., :1])], axis=-1)
            normals.append((n / np.linalg.norm(n, axis=-1, keepdims=True)).astype(np.float32))
    return _TextureTables(scale, albedo, normals)


@dataclass(frozen=True, eq=False)
class _HandLayers:
    """The occluding hand on its coarse (H // 4, W // 4) grid."""

    alpha: F32
    """(h, w) coverage 0..1."""
    weight: F32
    """(h, w) skin brightness premultiplied by alpha (DN per unit of ``SKIN_BGR``)."""

    def on_grid(self, size: tuple[int, int]) -> tuple[F32, F32]:
        """(alpha, weight), both (h, w), resampled to ``size`` (w, h)."""
        return self.alpha_on(size), self.weight_on(size)

    def alpha_on(self, size: tuple[int, int]) -> F32:
        """alpha resampled to ``size`` (w, h)."""
        return _resampled(self.alpha, size)

    def weight_on(self, size: tuple[int, int]) -> F32:
        """weight resampled to ``size`` (w, h)."""
        return _resampled(self.weight, size)


def _resampled(layer: F32, size: tuple[int, int]) -> F32:
    """A smooth (h, w[, c]) layer bilinearly resampled to ``size`` (w, h) (itself if it fits)."""
    if (layer.shape[1], layer.shape[0]) == tuple(size):
        return layer
    return cv2.resize(layer, size, interpolation=cv2.INTER_LINEAR)


def _bgr_layer(grey: F32 | None, *tinted: tuple[F32, tuple[float, ...]]) -> F32:
    """(h, w, 3) BGR layer (DN): ``grey`` on every channel plus each (h, w) layer times its BGR
    colour (the hand's skin, the LED's white-blue): one merge, no 3-channel products."""
    channels = []
    for c in range(3):
        ch = grey
        for layer, bgr in tinted:
            ch = layer * np.float32(bgr[c]) if ch is None else cv2.scaleAdd(layer, bgr[c], ch)
        channels.append(ch)
    return cv2.merge(channels)


class CameraScene:
    """Render a named scene (``lego`` / ``liver`` / ``pattern``) from a tip pose.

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
        if scene in EXPOSED_WHERE_PLACED and self.plane_z_mm > robot_length_mm:
            self.nominal_distance_mm = self.plane_z_mm - robot_length_mm
        self.texture: Texture = scene_texture(scene, texture_seed)
        #: Render-grid step (px): smooth textures are shaded on a 2x coarser grid.
        self.render_step = 2 if self.texture.feature_texels >= 8 else 1
        self._k_inv = np.linalg.inv(self.camera.K)

    # -- cached tables -----------------------------------------------------------------------
    def _grid(self, step: int) -> _Grid:
        grids: dict[int, _Grid] = self.__dict__.setdefault("_grids", {})
        if step not in grids:
            cam = self.camera
            w, h = max(-(-cam.width_px // step), 1), max(-(-cam.height_px // step), 1)
            sx, sy = cam.width_px / w, cam.height_px / h
            to_pixel = np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1]])
            kinv = np.linalg.inv(cam.K) @ to_pixel
            jj, ii = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
            rays = np.stack([jj, ii, np.ones_like(jj)], axis=-1) @ kinv.T
            inv_norm2 = 1.0 / np.sum(rays * rays, axis=-1)
            grids[step] = _Grid((w, h), to_pixel,
                                (rays * np.sqrt(inv_norm2)[..., None]).astype(np.float32),
                                inv_norm2.astype(np.float32))
        return grids[step]

    @property
    def _albedo_scale(self) -> float:
        return _texture_tables(self.texture).albedo_scale

    @property
    def _albedo_mips(self) -> list[Image]:
        return _texture_tables(self.texture).albedo_mips

    @property
    def _normal_mips(self) -> list[F32]:
        return _texture_tables(self.texture).normal_mips

    def prepare(self, noise_std_dn: float = 0.0) -> None:
        """Build the lookup tables now (texture mips, grids, noise tile), not at the first frame.

        A server calls this before it announces itself, so its first frames are on time.
        """
        _texture_tables(self.texture)
        self._grid(self.render_step if self.texture.has_relief else 1)
        self._grid(SHADING_STEP_PX)
        if noise_std_dn > 0:
            _noise_tiles(float(noise_std_dn), self.camera.height_px, self.camera.width_px)

    # -- rendering ---------------------------------------------------------------------------
    def render(self, position_mm: ArrayLike, rotation: ArrayLike, conditions: Conditions,
               rng: np.random.Generator | None = None,
               previous: Pose | None = None) -> Image:
        """Render one frame (H, W, 3) uint8 BGR from the tip pose (position (3,) mm, R (3, 3)).

        ``previous`` is the pose at the previous frame (for motion blur); ``rng`` draws the
        sensor noise (required when ``conditions.noise_std_dn > 0``).
        """
        if conditions.noise_std_dn > 0 and rng is None:
            raise ValueError("render: noise_std_dn > 0 needs an rng")
        c = np.asarray(position_mm, float).reshape(3)
        rot = np.asarray(rotation, float).reshape(3, 3)
        occ = conditions.occluder
        hand = (self._hand_layers(occ, conditions.gain)
                if occ is not None and occ.coverage > 0 else None)
        blur = previous is not None and conditions.exposure_fraction > 0
        led = conditions.led
        # Relief scenes are shaded on a coarser grid: the LED (if it is not tiny on that grid)
        # and the blur are as smooth, so they are applied there, before the upsampling.
        on_grid = (self.render_step > 1 and (led is not None or blur)
                   and (led is None or led.radius_px >= 4 * self.render_step))
        # The smooth layers are on a 4x coarser grid: a wide LED goes in there too.
        led_in = led if led is not None and led.radius_px >= 4 * SHADING_STEP_PX else None
        img, drawn = self._shade(c, rot, conditions.gain, hand, led_in, upsample=not on_grid)
        if img.shape[:2] != (self.camera.height_px, self.camera.width_px):
            to_pixel = self._grid(self.render_step).to_pixel
            if led is not None and led_in is None:
                img = self._led(img, led, to_pixel)
            if blur and previous is not None:
                img = self._motion_blur(img, c, rot, previous, conditions.exposure_fraction,
                                        to_pixel)
            img = cv2.resize(img, (self.camera.width_px, self.camera.height_px),
                             interpolation=cv2.INTER_LINEAR)
        else:
            if hand is not None and not drawn:
                img = self._occlude(img, hand)
            if led is not None and not (drawn and led_in is not None):
                img = self._led(img, led)
            if blur and previous is not None:
                img = self._motion_blur(img, c, rot, previous, conditions.exposure_fraction)
        if conditions.noise_std_dn > 0 and rng is not None:
            img = self._add_noise(img, conditions.noise_std_dn, rng)
        return img

    def _shade(self, c: NDArray[np.float64], rot: NDArray[np.float64], gain: float,
               hand: _HandLayers | None = None, led: LedSpot | None = None,
               upsample: bool = True) -> tuple[Image, bool]:
        """The lit plane as uint8 BGR, black where the rays miss it; and whether ``hand`` (and
        ``led``, flat textures only) are in.

        ``upsample=False``: a relief scene's image may stay on its render grid (when the plane
        fills the view and the hand is in); the caller upsamples it.

        The hand is blended into the smooth shading layers (its mask and colour are as smooth),
        before they are upsampled: that costs next to nothing. Where the horizon crosses the
        image (or the plane is out of view) the caller blends it into the image instead.

        The pixel -> hit-point map of a plane is a homography, so the texture lookup is one
        ``cv2.warpPerspective``: with ``d = R K⁻¹ (x, y, 1)`` and ``h = z_p - C_z`` the hit point
        is ``(C_x d_z + h d_x, C_y d_z + h d_y) / d_z``.
        """
        cam, tex = self.camera, self.texture
        out_w, out_h = cam.width_px, cam.height_px
        h_mm = self.plane_z_mm - c[2]
        ray = rot @ self._k_inv  # full-res pixel (x, y, 1) -> base-frame direction
        corners = np.array([[0, out_w - 1, 0, out_w - 1], [0, 0, out_h - 1, out_h - 1],
                            [1, 1, 1, 1]], float)
        dz_corners = ray[2] @ corners
        if h_mm <= 0 or dz_corners.max() <= RAY_DZ_MIN:
            return np.zeros((out_h, out_w, 3), np.uint8), False
        partial = bool(dz_corners.min() <= RAY_DZ_MIN)  # the horizon crosses the image
        if partial:
            hand = led = None

        step = self.render_step if tex.has_relief else 1
        grid = self._grid(step)
        # Mip level: texel size close to the footprint of a grid cell at the axis distance.
        axis_z = float(rot[2, 2])
        axis_dist = h_mm / axis_z if axis_z > 1e-3 else self.nominal_distance_mm
        footprint_mm = max(axis_dist, 1e-3) / cam.focal_px * step
        level = min(math.floor(math.log2(max(footprint_mm / tex.mm_per_px, 1.0))), MIP_LEVELS)
        scale = tex.mm_per_px * 2**level
        hit = np.array([[h_mm, 0, c[0]], [0, h_mm, c[1]], [0, 0, 1]])
        to_texel = np.array([[1 / scale, 0, -tex.origin_mm[0] / scale],
                             [0, 1 / scale, -tex.origin_mm[1] / scale], [0, 0, 1]])
        homography = to_texel @ hit @ ray @ grid.to_pixel
        albedo_tex = self._albedo_mips[level]
        homography, border = _tile_shift(homography, grid.size, albedo_tex.shape, partial)
        warp = {"dsize": grid.size, "flags": cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                "borderMode": border}
        albedo = cv2.warpPerspective(albedo_tex, homography, **warp)
        dn_per_albedo = 255.0 * self._albedo_scale
        lit_gain = EXPOSURE * gain
        distance_gain = (self.nominal_distance_mm / h_mm) ** 2  # falloff = this * cos² (<= 4)
        if tex.has_relief:
            img8 = self._shade_relief(albedo, self._normal_mips[level], homography, warp, grid,
                                      rot, lit_gain, distance_gain, gain, dn_per_albedo, hand,
                                      led)
            if img8.shape[:2] != (out_h, out_w) and (upsample or partial):
                img8 = cv2.resize(img8, (out_w, out_h), interpolation=cv2.INTER_LINEAR)
        else:
            img8 = self._shade_flat(albedo, rot, lit_gain, distance_gain, gain, dn_per_albedo,
                                    hand, led)
        if partial:
            yy, xx = np.mgrid[0:out_h, 0:out_w]
            img8[ray[2, 0] * xx + ray[2, 1] * yy + ray[2, 2] <= RAY_DZ_MIN] = 0
        return img8, not partial

    def _shade_relief(self, albedo: Image, normal_mip: F32, homography: NDArray[np.float64],
                      warp: dict[str, object], grid: _Grid, rot: NDArray[np.float64],
                      lit_gain: float, distance_gain: float, gain: float, dn_per_albedo: float,
                      hand: _HandLayers | None, led: LedSpot | None = None) -> Image:
        """Texture with relief, on the render grid: ``albedo × diffuse + specular`` (uint8).

        ``n . v`` comes from the warped unit normals; the diffuse layer (DN per albedo step) is
        quantised to uint8 at its own scale and multiplied into the uint8 albedo, the specular
        layer (DN) is added: no float pass over the 3-channel image. A hand scales both layers
        by ``1 - alpha`` and adds its colour to the additive one; that colour and an LED spot
        (``led``) are made on the 4x coarser grid and upsampled.
        """
        tex = self.texture
        normal = cv2.warpPerspective(normal_mip, homography, **warp)
        rot32 = rot.astype(np.float32)
        view = cv2.transform(grid.rays, rot32)  # unit rays, base frame
        n_dot_v = cv2.transform(cv2.multiply(normal, view), _SUM3)
        np.clip(n_dot_v, 0.0, 1.0, out=n_dot_v)
        cos_inc = cv2.extractChannel(view, 2)
        falloff = cv2.multiply(cos_inc, cos_inc, scale=distance_gain)
        np.minimum(falloff, 4.0, out=falloff)
        lit = cv2.multiply(grid.beam, falloff, scale=lit_gain)
        diffuse = cv2.multiply(lit, n_dot_v, scale=dn_per_albedo)
        diffuse += np.float32(dn_per_albedo * AMBIENT * gain)
        spec_dn: F32 | None = None
        if tex.specular > 0:
            spec_dn = cv2.multiply(lit, _power(n_dot_v, tex.shininess), scale=255.0 * tex.specular)
        if hand is not None:  # the hand hides (1 - alpha) of both layers, adds its colour
            keep = 1.0 - hand.alpha_on(grid.size)
            diffuse = cv2.multiply(diffuse, keep)
            if spec_dn is not None:
                spec_dn = cv2.multiply(spec_dn, keep)
        q = max(float(diffuse.max()), 1e-9) / 255.0
        d8 = cv2.convertScaleAbs(diffuse, alpha=1.0 / q)
        img8 = cv2.multiply(albedo, cv2.cvtColor(d8, cv2.COLOR_GRAY2BGR), scale=q)
        if spec_dn is not None:
            img8 = cv2.add(img8, cv2.cvtColor(cv2.convertScaleAbs(spec_dn), cv2.COLOR_GRAY2BGR))
        # The hand's colour and the LED spot are as smooth as a flat texture's shading: made
        # on its 4x coarser grid, upsampled to the render grid and added.
        coarse = self._grid(SHADING_STEP_PX)
        tinted: list[tuple[F32, tuple[float, ...]]] = []
        if hand is not None:
            tinted.append((hand.weight_on(coarse.size), SKIN_TUPLE))
        if led is not None:
            tinted.append((_led_grey(led, coarse), LED_BGR))
        if tinted:  # (a float 3-channel resize is ~2x faster than a uint8 one)
            img8 = cv2.add(img8, cv2.convertScaleAbs(
                _resampled(_bgr_layer(None, *tinted), grid.size)))
        return img8

    def _shade_flat(self, albedo: Image, rot: NDArray[np.float64], lit_gain: float,
                    distance_gain: float, gain: float, dn_per_albedo: float,
                    hand: _HandLayers | None, led: LedSpot | None = None) -> Image:
        """Flat texture: the shading is smooth, so it is computed on a 4x coarser grid.

        ``albedo × diffuse + specular``; a hand scales both layers by ``1 - alpha`` and adds
        its colour to the additive one, still on the coarse grid; so does a (wide) LED spot.
        """
        cam, tex = self.camera, self.texture
        coarse = self._grid(SHADING_STEP_PX)
        cos_inc = cv2.transform(coarse.rays, rot[2:3].astype(np.float32))
        np.clip(cos_inc, 0.0, 1.0, out=cos_inc)
        falloff = cv2.multiply(cos_inc, cos_inc, scale=distance_gain)
        np.minimum(falloff, 4.0, out=falloff)
        lit = cv2.multiply(coarse.beam, falloff, scale=lit_gain)
        diffuse = cv2.multiply(lit, cos_inc, scale=dn_per_albedo)
        diffuse += np.float32(dn_per_albedo * AMBIENT * gain)
        q = max(float(diffuse.max()), 1e-9) / 255.0
        size = (cam.width_px, cam.height_px)
        alpha = weight = None
        if hand is not None:
            alpha, weight = hand.on_grid(coarse.size)
            diffuse = cv2.multiply(diffuse, 1.0 - alpha)
        d8 = cv2.resize(cv2.convertScaleAbs(diffuse, alpha=1.0 / q), size,
                        interpolation=cv2.INTER_LINEAR)  # grey: upsampled as one channel
        img8 = cv2.multiply(albedo, cv2.cvtColor(d8, cv2.COLOR_GRAY2BGR), scale=q)
        extra: F32 | None = None  # the additive layer (DN): specular, hand colour, LED
        if tex.specular > 0:
            spec = cv2.multiply(lit, _power(cos_inc, tex.shininess), scale=255.0 * tex.specular)
            if spec.max() >= 0.5:
                extra = np.minimum(spec, np.float32(255.0))
        tinted: list[tuple[F32, tuple[float, ...]]] = []
        if alpha is not None and weight is not None:
            if extra is not None:
                extra = cv2.multiply(extra, 1.0 - alpha)
            tinted.append((weight, SKIN_TUPLE))
        if led is not None:
            tinted.append((_led_grey(led, coarse), LED_BGR))
        if tinted:
            extra = _bgr_layer(extra, *tinted)
        if extra is not None:
            e8 = cv2.resize(cv2.convertScaleAbs(extra), size, interpolation=cv2.INTER_LINEAR)
            img8 = cv2.add(img8, e8 if e8.ndim == 3 else cv2.cvtColor(e8, cv2.COLOR_GRAY2BGR))
        return img8

    def _hand_layers(self, occ: Occluder, gain: float) -> _HandLayers:
        """The hand on a 4x coarser grid (see `_hand_layers_on`); cached per occluder."""
        cam = self.camera
        return _hand_layers_on(max(cam.height_px // 4, 1), max(cam.width_px // 4, 1), occ,
                               float(gain))

    def _occlude(self, img: Image, hand: _HandLayers) -> Image:
        """Blend the hand into a finished image (where it could not go into the shading).

        Only the bounding box of the coarse cells the hand touches is upsampled and blended
        (outside it the image is unchanged), when the image is a whole number of cells.
        """
        cam = self.camera
        h, w = hand.alpha.shape
        r0, r1, c0, c1 = 0, h, 0, w
        whole_cells = cam.height_px == 4 * h and cam.width_px == 4 * w
        if whole_cells:
            # Cells below half a DN and their neighbours upsample to 0: the image is unchanged.
            seen = hand.alpha >= 0.5 / 255
            rows, cols = np.flatnonzero(seen.any(axis=1)), np.flatnonzero(seen.any(axis=0))
            if rows.size == 0:
                return img
            r0, r1 = max(rows[0] - 1, 0), min(rows[-1] + 2, h)
            c0, c1 = max(cols[0] - 1, 0), min(cols[-1] + 2, w)
        # Crop with one more cell each side: a 4x bilinear resize of the crop is then the
        # full upsampling on the inner cells (same weights, same source cells).
        m0, m1, n0, n1 = max(r0 - 1, 0), min(r1 + 1, h), max(c0 - 1, 0), min(c1 + 1, w)
        cell = (slice(m0, m1), slice(n0, n1))
        if whole_cells:
            up = ((n1 - n0) * 4, (m1 - m0) * 4)
            inner = (slice(4 * (r0 - m0), 4 * (r1 - m0)), slice(4 * (c0 - n0), 4 * (c1 - n0)))
            roi = (slice(4 * r0, 4 * r1), slice(4 * c0, 4 * c1))
        else:
            up, inner = (cam.width_px, cam.height_px), (slice(None), slice(None))
            roi = inner
        m8 = cv2.convertScaleAbs(cv2.resize(hand.alpha[cell], up, interpolation=cv2.INTER_LINEAR),
                                 alpha=255.0)[inner]
        colour = cv2.resize(cv2.convertScaleAbs(_bgr_layer(None, (hand.weight, SKIN_TUPLE))[cell]),
                            up, interpolation=cv2.INTER_LINEAR)[inner]
        out = img.copy()
        out[roi] = cv2.add(cv2.multiply(img[roi], cv2.merge([255 - m8] * 3), scale=1 / 255),
                           colour)
        return out

    def _led(self, img: Image, led: LedSpot,
             to_pixel: NDArray[np.float64] | None = None) -> Image:
        """Add a saturating LED spot (Gaussian core + wide halo), white-blue.

        ``img`` is on a coarser grid when ``to_pixel`` (grid -> full-resolution pixel) is
        given: the spot is evaluated at the grid points' full-resolution positions.
        """
        h, w = img.shape[:2]
        rows, cols = _led_profiles(led, (w, h), to_pixel)
        # Only the rows / columns where the spot can reach half a DN (it rounds to 0 elsewhere;
        # the profiles are <= 1, so a row's sum bounds the spot along it).
        ys = np.flatnonzero(rows.sum(axis=1) >= 0.5)
        xs = np.flatnonzero((cols * rows.max(axis=0)[:, None]).sum(axis=0) >= 0.5)
        if ys.size == 0 or xs.size == 0:
            return img
        y0, y1, x0, x1 = int(ys[0]), int(ys[-1]) + 1, int(xs[0]), int(xs[-1]) + 1
        out = img.copy()
        out[y0:y1, x0:x1] = cv2.add(img[y0:y1, x0:x1],
                                    cv2.convertScaleAbs(_led_spot(rows[y0:y1], cols[:, x0:x1])))
        return out

    def _motion_blur(self, img: Image, c: NDArray[np.float64], rot: NDArray[np.float64],
                     previous: Pose, exposure_fraction: float,
                     to_pixel: NDArray[np.float64] | None = None) -> Image:
        """Blur along the image motion of the centre ray's scene point since ``previous``.

        With ``to_pixel`` (grid -> full-resolution pixel) ``img`` is on a coarser grid: the
        line is scaled to it, and short lines are splatted bilinearly into the kernel (on the
        grid they may be shorter than a pixel).
        """
        axis = rot[:, 2]
        if axis[2] <= 1e-6:
            return img
        point = c + axis * (self.plane_z_mm - c[2]) / axis[2]
        # The point in the previous camera frame (CameraModel.project, inlined): its image
        # motion to the centre, where it is now.
        prev_cam = (point - np.asarray(previous.position_mm, float)) @ np.asarray(
            previous.rotation, float)
        if not prev_cam[2] > 1e-9:
            return img
        scale = -self.camera.focal_px * exposure_fraction / float(prev_cam[2])
        motion = prev_cam[:2] * scale  # px during the exposure
        length = math.hypot(float(motion[0]), float(motion[1]))
        if length < 1.0:
            return img
        k = int(min(MAX_BLUR_PX, 2 * math.ceil(length / 2) + 1))
        if to_pixel is None:
            return _line_blur(img, motion / length, min(length, k - 1), k)
        motion = motion * min(length, k - 1) / length / np.diag(to_pixel)[:2]
        length = float(np.hypot(*motion))
        k = 2 * math.ceil(length / 2) + 1
        return _line_blur(img, motion / length, length, k, splat=True)

    def _add_noise(self, img: Image, std_dn: float, rng: np.random.Generator) -> Image:
        """Add rounded Gaussian noise: a window of a fixed tile at an rng-drawn offset/sign."""
        h, w = img.shape[:2]
        pos, neg = _noise_tiles(float(std_dn), h, w)
        pick = int(rng.integers(2 * (NOISE_PAD_PX + 1) ** 2))
        sign, pick = divmod(pick, (NOISE_PAD_PX + 1) ** 2)
        oy, ox = divmod(pick, NOISE_PAD_PX + 1)
        if sign:
            pos, neg = neg, pos
        win = (slice(oy, oy + h), slice(ox, ox + w))
        return cv2.subtract(cv2.add(img, pos[win]), neg[win])


_SUM3 = np.ones((1, 3), np.float32)


def _power(x: F32, exponent: float) -> F32:
    """``x ** exponent`` for x in [0, 1] (float32) with ``cv2.pow`` (several times faster than
    repeated squaring or exp-log at these sizes). Bases are floored where the power falls below
    1e-33 (it never shows, and float32 denormals are ~100x slower)."""
    if exponent <= 0:
        return np.ones_like(x)
    floor = np.float32(1e-33 ** (1.0 / exponent))
    return cv2.pow(np.maximum(x, floor), exponent)


@cache
def _hand_grid(h: int, w: int) -> tuple[F32, F32]:
    """Coarse-grid (x, y) cell coordinates about the image centre for the hand silhouette."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    return xx - np.float32((w - 1) / 2), yy - np.float32((h - 1) / 2)


#: Finger lobes of the hand silhouette: centres across the entry edge (fraction of the image
#: size, before the phase shift), half-width (same unit) and how far they reach in.
_FINGER_CENTRES = ((np.arange(4) - 1.5) * 0.16).tolist()
_FINGER_WIDTH = 0.05
_FINGER_REACH = 0.18


@lru_cache(maxsize=8)
def _hand_layers_on(h: int, w: int, occ: Occluder, gain: float) -> _HandLayers:
    """The hand on an (h, w) grid: alpha covering exactly ``occ.coverage`` of the cells,
    Gaussian-softened (the out-of-focus edge of a hand close to the lens, ~6 px at 4 px per
    cell), and its brightness premultiplied by alpha (DN, times ``SKIN_BGR`` for the colour):
    bright, smoothly shaded, untextured skin lit by the LED right next to it. Cached (a still
    hand costs nothing after its first frame); the arrays are read-only."""
    xx, yy = _hand_grid(h, w)
    size = float(max(h, w))
    ca, sa = math.cos(occ.angle_rad), math.sin(occ.angle_rad)
    # s: depth into the image from the entry edge; p: position across the entry edge.
    s = cv2.addWeighted(xx, ca / size, yy, sa / size, 0.0)
    # Finger lobes: the boundary reaches further where the fingers are. All four Gaussians in
    # one exp over a (4, h * w) array, across the edge in units of the lobe width.
    p = cv2.addWeighted(yy, ca / (size * _FINGER_WIDTH), xx, -sa / (size * _FINGER_WIDTH), 0.0)
    shift = 0.05 * math.sin(occ.phase)
    z = p.reshape(1, -1) - np.array([[(c + shift) / _FINGER_WIDTH] for c in _FINGER_CENTRES],
                                    np.float32)
    z = cv2.multiply(z, z, scale=-1.0)
    # (exp(-40) ~ 4e-18: capped so the far cells never reach slow float32 denormals)
    np.maximum(z, np.float32(-40.0), out=z)
    lobes = cv2.reduce(cv2.exp(z), 0, cv2.REDUCE_SUM).reshape(h, w)
    score = s - np.float32(_FINGER_REACH) * lobes
    if occ.coverage >= 1.0:
        alpha = np.ones_like(score)
    else:
        k_cov = round(occ.coverage * score.size)
        if k_cov > 0:
            kth = np.partition(score, k_cov, axis=None)[k_cov]
            alpha = (score < kth).astype(np.float32)
        else:
            alpha = np.zeros_like(s)
        alpha = cv2.GaussianBlur(alpha, (0, 0), 1.5)
    # Shade 0.9 at the entry edge down to 0.65 at the far side, times the skin's DN scale.
    s_min, s_max = float(s.min()), float(s.max())
    dn = 255.0 * occ.brightness * max(gain, 0.0)
    slope = -0.25 * dn / max(s_max - s_min, 1e-6)
    weight = (s * np.float32(slope) + np.float32(0.9 * dn - slope * s_min)) * alpha
    alpha.flags.writeable = False
    weight.flags.writeable = False
    return _HandLayers(alpha, weight)


def _led_profiles(led: LedSpot, size: tuple[int, int],
                  to_pixel: NDArray[np.float64] | None) -> tuple[F32, F32]:
    """The LED spot as a rank-2 product: rows (h, 2) DN and cols (2, w) of the core and halo
    Gaussians, over ``size`` (w, h) pixels (grid points when ``to_pixel`` maps them)."""
    x = np.arange(size[0], dtype=np.float64)
    y = np.arange(size[1], dtype=np.float64)
    if to_pixel is not None:
        x = to_pixel[0, 0] * x + to_pixel[0, 2]
        y = to_pixel[1, 1] * y + to_pixel[1, 2]
    r2 = np.square(np.concatenate([x - led.center_px[0], y - led.center_px[1]]))
    sigma2 = max(led.radius_px, 1.0) ** 2
    # One exp for both axes and both Gaussians: core exp(-2 r²/σ²), halo exp(-r²/(6σ²)).
    g = np.exp(np.array([[-2 / sigma2], [-1 / (6 * sigma2)]]) * r2).astype(np.float32)
    cols = g[:, :size[0]]
    rows = g[:, size[0]:].T * np.float32(255.0 * led.intensity) * np.float32((1.0, 0.25))
    return rows, np.ascontiguousarray(cols)


def _led_spot(rows: F32, cols: F32) -> F32:
    """(h, w, 3) BGR spot (DN) from its profiles: one product with the colour folded in."""
    h, w = rows.shape[0], cols.shape[1]
    cols3 = (cols[:, :, None] * np.asarray(LED_BGR, np.float32)).reshape(2, 3 * w)
    return (rows @ cols3).reshape(h, w, 3)


def _led_grey(led: LedSpot, grid: _Grid) -> F32:
    """(h, w) LED spot (DN per unit of ``LED_BGR``) at the points of ``grid``."""
    rows, cols = _led_profiles(led, grid.size, grid.to_pixel)
    return rows @ cols


def _tile_shift(homography: NDArray[np.float64], size: tuple[int, int],
                tex_shape: tuple[int, ...], partial: bool) -> tuple[NDArray[np.float64], int]:
    """Shift the texel map by whole texture periods so the footprint lies inside the texture.

    The texture tiles the plane (``BORDER_WRAP``); when the whole footprint fits in one period
    after the shift, ``BORDER_REPLICATE`` gives the same samples and is ~3x faster.
    """
    if partial:
        return homography, cv2.BORDER_WRAP
    w, h = size
    pts = homography @ np.array([[0, w - 1, 0, w - 1], [0, 0, h - 1, h - 1], [1, 1, 1, 1]],
                                float)
    uv = pts[:2] / pts[2]
    tex_h, tex_w = tex_shape[:2]
    kx, ky = np.floor(uv[0].min() / tex_w), np.floor(uv[1].min() / tex_h)
    if (uv[0].max() - kx * tex_w < tex_w - 1 - 1e-6
            and uv[1].max() - ky * tex_h < tex_h - 1 - 1e-6):
        shift = np.array([[1, 0, -kx * tex_w], [0, 1, -ky * tex_h], [0, 0, 1]])
        return shift @ homography, cv2.BORDER_REPLICATE
    return homography, cv2.BORDER_WRAP


def _line_blur(img: Image, direction: NDArray[np.float64], length_px: float, k: int,
               splat: bool = False) -> Image:
    """Average along a line of ``length_px`` in ``direction`` (unit, image x/y), kernel k x k.

    Short lines: the rasterised line kernel with ``cv2.filter2D`` (``splat``: the samples
    spread bilinearly over their 4 cells, for lines of a few px or less). Long ones (where a dense
    k x k filter gets slow): ``_comb_line_blur``; with ``splat`` (a coarse render grid): rotate
    so the motion is along x, box-average, rotate back. Lines of
    ``SPARSE_BLUR_PX`` or more are sampled every ~``BLUR_SAMPLE_PX`` along the motion in the
    rotated canvas (the box of n px is then ~n / 1.5 samples of exactly the same length): the
    average along the line removes those frequencies anyway, and detail across the motion keeps
    full resolution.
    """
    if k > DIRECT_BLUR_PX and not splat:
        return _comb_line_blur(img, direction, length_px)
    if k <= DIRECT_BLUR_PX:
        kernel = _line_kernel(direction, length_px, k, splat)
        return cv2.filter2D(img, -1, kernel, borderType=cv2.BORDER_REFLECT)
    h, w = img.shape[:2]
    n = max(round(length_px) + 1, 1)  # box length (px)
    n_samples = max(round(n / BLUR_SAMPLE_PX), 1) if n >= SPARSE_BLUR_PX else n
    step = n / n_samples  # px along the motion per canvas column
    angle = math.atan2(direction[1], direction[0])
    ca, sa = abs(math.cos(angle)), abs(math.sin(angle))
    cw = math.ceil((w * ca + h * sa + 2 * k) / step)  # canvas
    ch = math.ceil(w * sa + h * ca) + 2
    # Reflect-pad by what the box can reach (warpAffine's own border modes are slow); canvas
    # pixels further out are never averaged into the image.
    pad = k // 2 + 2
    src = cv2.copyMakeBorder(img, pad, pad, pad, pad, cv2.BORDER_REFLECT)
    centre = np.array([(w - 1) / 2, (h - 1) / 2])
    squeeze = np.diag([1.0 / step, 1.0])  # canvas column = ``step`` px along the motion
    to_canvas = squeeze @ cv2.getRotationMatrix2D(tuple(centre), math.degrees(angle), 1.0)
    to_canvas[:, 2] += np.array([(cw - 1) / 2, (ch - 1) / 2]) - squeeze @ centre
    from_padded = to_canvas.copy()
    from_padded[:, 2] -= to_canvas[:, :2] @ np.array([pad, pad], float)
    canvas = cv2.warpAffine(src, from_padded, (cw, ch), flags=cv2.INTER_LINEAR)
    canvas = cv2.blur(canvas, (n_samples, 1), borderType=cv2.BORDER_REFLECT)
    return cv2.warpAffine(canvas, to_canvas, (w, h),
                          flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)


def _line_kernel(direction: NDArray[np.float64], length_px: float, k: int,
                 splat: bool = False) -> F32:
    """k x k line kernel (sums to 1): 4k samples along ``length_px`` in ``direction``, each on
    its nearest cell or (``splat``) spread bilinearly over its 4 cells. Splatted cells below
    ``SPLAT_MIN_SAMPLES`` samples' worth (corner slivers, a few % of the weight in all) are
    dropped: ``cv2.filter2D`` costs about one image pass per non-zero cell."""
    n = 4 * k
    a = np.linspace(-0.5, 0.5, n)[:, None] * length_px * direction + (k - 1) / 2
    if not splat:
        cells = np.rint(a[:, 1]).astype(int) * k + np.rint(a[:, 0]).astype(int)
        kernel = np.bincount(cells, minlength=k * k).astype(np.float32)
    else:
        a0 = np.minimum(np.floor(a).astype(int), k - 2)
        fx, fy = (a - a0).T
        base = a0[:, 1] * k + a0[:, 0]
        cells = np.concatenate([base, base + 1, base + k, base + k + 1])
        weights = np.concatenate([(1 - fy) * (1 - fx), (1 - fy) * fx, fy * (1 - fx), fy * fx])
        kernel = np.bincount(cells, weights, minlength=k * k).astype(np.float32)
        kernel[kernel < SPLAT_MIN_SAMPLES] = 0.0
    return (kernel / kernel.sum()).reshape(k, k)


def _comb_line_blur(img: Image, direction: NDArray[np.float64], length_px: float) -> Image:
    """A long line average as a short line kernel (``cv2.filter2D``, <= ``COMB_SEGMENT_PX``)
    convolved with a comb: each stage sums two copies of the image shifted by whole pixels
    ``step`` apart along the motion (step doubling: 2**n segments in n stages). The comb shifts
    are integer views (no resampling, detail across the motion keeps full resolution); their
    rounding moves the centre by up to 0.5 px per stage, which the short kernel takes back.
    """
    h, w = img.shape[:2]
    n_seg = 1 << max(math.ceil(math.log2(length_px / COMB_SEGMENT_PX)), 0)
    seg = length_px / n_seg
    shifts = []  # (back, forward) integer (x, y) offsets per stage
    step = seg
    while step < length_px - 1e-9:
        v = step * direction
        back = np.rint(v / 2).astype(int)
        shifts.append((back, np.rint(v).astype(int) - back))
        step *= 2
    # Sample offset centre of the comb (filter2D correlates: a tap at q reads img(p + q)).
    centre = sum(((fwd - back) / 2 for back, fwd in shifts), np.zeros(2))
    k = 2 * math.ceil(seg / 2 + float(np.abs(centre).max())) + 1
    kernel = np.zeros((k, k), np.float32)
    a = np.linspace(-0.5, 0.5, 4 * k)[:, None] * seg * direction + (k - 1) / 2 - centre
    np.add.at(kernel, (np.rint(a[:, 1]).astype(int), np.rint(a[:, 0]).astype(int)), 1.0)
    kernel /= kernel.sum()
    # Reflect-pad by all the line can reach, so the comb's views stay inside the image.
    pad = math.ceil(length_px / 2) + k // 2 + 2
    out = cv2.copyMakeBorder(img, pad, pad, pad, pad, cv2.BORDER_REFLECT)
    # The comb sums whole int16 copies (exact, one rounding at the end instead of a float
    # average per stage): the short line is filtered to int16 with 7 - stages bits of fraction,
    # so the 2**stages-fold sum stays below 32767.
    gain = 2.0 ** (7 - len(shifts))
    out = cv2.filter2D(out, cv2.CV_16S, kernel * np.float32(gain), borderType=cv2.BORDER_REFLECT)
    oy = ox = 0  # padded-image coordinates of out[0, 0]
    for back, fwd in shifts:
        hy, wx = out.shape[:2]
        y0, y1 = oy + max(back[1], -fwd[1]), oy + hy + min(back[1], -fwd[1])
        x0, x1 = ox + max(back[0], -fwd[0]), ox + wx + min(back[0], -fwd[0])
        out = cv2.add(
            out[y0 - back[1] - oy:y1 - back[1] - oy, x0 - back[0] - ox:x1 - back[0] - ox],
            out[y0 + fwd[1] - oy:y1 + fwd[1] - oy, x0 + fwd[0] - ox:x1 + fwd[0] - ox])
        oy, ox = y0, x0
    return cv2.convertScaleAbs(out[pad - oy:pad - oy + h, pad - ox:pad - ox + w],
                               alpha=1.0 / (gain * 2 ** len(shifts)))


def forget_cached_layers() -> None:
    """Drop the per-conditions caches (the hand layers of recent occluders), so that a benchmark
    rendering one frame several ways times the hand each time, as a moving hand costs."""
    _hand_layers_on.cache_clear()


def orb_feature_count(image: Image, n_features: int = 20000) -> int:
    """Number of ORB keypoints (grey image, default FAST threshold): the 'matchable features'."""
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    orb = cv2.ORB_create(nfeatures=n_features)
    return len(orb.detect(grey, None))
