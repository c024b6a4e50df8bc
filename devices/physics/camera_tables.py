"""Render tables of the tip camera (`camera_scene`), built once and cached.

The sampling grids over the image (unit tip-frame rays and the LED's cos² beam per grid point),
the per-texture uint8 albedo mips and unit-normal mips (from the height slopes, mm per mm), the
texel-map shift that keeps a footprint inside one texture period, and the sensor-noise tile
(8-bit digital numbers, DN). Kept apart from the renderer so the effect modules
(`camera_layers`, `camera_blur`) can use the grid and image types without importing it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import cv2
import numpy as np
from numpy.typing import NDArray

from devices.physics.textures import Texture

#: A float32 layer or table.
F32 = NDArray[np.float32]
#: An (H, W, 3) uint8 BGR image (OpenCV order).
Image = NDArray[np.uint8]

#: Mip levels below the full-resolution texture.
MIP_LEVELS = 4
#: Extra rows / columns of the sensor-noise tile: the range of the per-frame offsets.
NOISE_PAD_PX = 256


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


def _add_noise(img: Image, std_dn: float, rng: np.random.Generator) -> Image:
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
