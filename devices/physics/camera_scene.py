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

This module holds `CameraScene` (the geometry and the shading); the rest is split by concern,
and every name is importable from here as well: `camera_model` (the camera model, pose and
per-frame conditions), `camera_tables` (grids, texture mips, noise tile), `camera_layers` (the
hand and the external LED) and `camera_blur` (motion blur).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from devices.physics.camera_blur import (
    BLUR_SAMPLE_PX,
    COMB_SEGMENT_PX,
    DIRECT_BLUR_PX,
    MAX_BLUR_PX,
    SPARSE_BLUR_PX,
    SPLAT_MIN_SAMPLES,
    _motion_blur,
)
from devices.physics.camera_blur import _line_blur as _line_blur  # re-exported (tests)
from devices.physics.camera_layers import (
    LED_BGR,
    SKIN_BGR,
    SKIN_TUPLE,
    _add_led,
    _bgr_layer,
    _hand_layers_on,
    _HandLayers,
    _led_grey,
    _occlude,
    _resampled,
    forget_cached_layers,
)
from devices.physics.camera_model import CameraModel, Conditions, LedSpot, Occluder, Pose
from devices.physics.camera_tables import (
    F32,
    MIP_LEVELS,
    NOISE_PAD_PX,
    Image,
    _add_noise,
    _Grid,
    _noise_tiles,
    _texture_tables,
    _tile_shift,
)
from devices.physics.textures import SCENES, Texture, scene_texture

__all__ = [
    # defined here
    "AMBIENT", "EXPOSED_WHERE_PLACED", "EXPOSURE", "RAY_DZ_MIN", "SCENE_DISTANCE_MM",
    "SHADING_STEP_PX", "CameraScene", "orb_feature_count",
    # re-exported from camera_model / camera_layers / camera_blur / camera_tables (importable
    # from here as before the split)
    "CameraModel", "Conditions", "LedSpot", "Occluder", "Pose",
    "LED_BGR", "SKIN_BGR", "SKIN_TUPLE", "forget_cached_layers",
    "BLUR_SAMPLE_PX", "COMB_SEGMENT_PX", "DIRECT_BLUR_PX", "MAX_BLUR_PX", "SPARSE_BLUR_PX",
    "SPLAT_MIN_SAMPLES", "MIP_LEVELS", "NOISE_PAD_PX", "F32", "Image",
]

#: Camera-to-scene distance (mm) per scene, thesis §6.3.2; the ``pattern`` card is placed at
#: the liver's working distance (where the FBG motion network is trained) and lit for it.
SCENE_DISTANCE_MM: dict[str, float] = {"lego": 150.0, "liver": 30.0, "pattern": 30.0}
#: Scenes whose lighting / exposure is set for wherever they are placed (a calibration card:
#: the lab adjusts the exposure to the card), instead of for their SCENE_DISTANCE_MM.
EXPOSED_WHERE_PLACED = frozenset({"pattern"})
#: Ambient light as a fraction of the tip LED at the nominal distance.
AMBIENT = 0.04
#: Exposure scale: the tip LED at the nominal distance maps albedo 0.6 to ~full scale.
EXPOSURE = 1.7
#: Step (px) of the coarse grid the smooth shading of flat textures is computed on.
SHADING_STEP_PX = 4
#: Rays with a smaller z component (per unit tip-frame z) never reach the plane: black.
RAY_DZ_MIN = 1e-6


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
            img = _add_noise(img, conditions.noise_std_dn, rng)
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
        """Blend the hand into a finished image (see `camera_layers._occlude`)."""
        return _occlude(img, hand, self.camera.width_px, self.camera.height_px)

    def _led(self, img: Image, led: LedSpot,
             to_pixel: NDArray[np.float64] | None = None) -> Image:
        """Add the LED spot to a finished image (see `camera_layers._add_led`)."""
        return _add_led(img, led, to_pixel)

    def _motion_blur(self, img: Image, c: NDArray[np.float64], rot: NDArray[np.float64],
                     previous: Pose, exposure_fraction: float,
                     to_pixel: NDArray[np.float64] | None = None) -> Image:
        """Blur along the image motion since ``previous`` (see `camera_blur._motion_blur`)."""
        return _motion_blur(img, c, rot, previous, exposure_fraction, self.camera.focal_px,
                            self.plane_z_mm, to_pixel)


_SUM3 = np.ones((1, 3), np.float32)


def _power(x: F32, exponent: float) -> F32:
    """``x ** exponent`` for x in [0, 1] (float32) with ``cv2.pow`` (several times faster than
    repeated squaring or exp-log at these sizes). Bases are floored where the power falls below
    1e-33 (it never shows, and float32 denormals are ~100x slower)."""
    if exponent <= 0:
        return np.ones_like(x)
    floor = np.float32(1e-33 ** (1.0 / exponent))
    return cv2.pow(np.maximum(x, floor), exponent)


def orb_feature_count(image: Image, n_features: int = 20000) -> int:
    """Number of ORB keypoints (grey image, default FAST threshold): the 'matchable features'."""
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    orb = cv2.ORB_create(nfeatures=n_features)
    return len(orb.detect(grey, None))
