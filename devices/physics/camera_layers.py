"""The tip camera's image effects drawn as smooth layers: the occluding hand and the external
LED, which `camera_scene` blends into its shading or into the finished image.

Both are described per frame (`camera_model.Occluder`, `camera_model.LedSpot`) and built as
float32 layers in 8-bit digital numbers (DN) per unit of their BGR colour (``SKIN_BGR``,
``LED_BGR``): the hand on a 4x coarser grid (cached per occluder), the LED as a rank-2 product
of its row and column profiles. Sizes and positions are in image pixels (px).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache, lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray

from devices.physics.camera_model import LedSpot, Occluder
from devices.physics.camera_tables import F32, Image, _Grid

#: Skin tone (BGR reflectance) of the occluding hand.
SKIN_BGR = np.array((0.55, 0.68, 0.88), np.float32)
SKIN_TUPLE = tuple(float(b) for b in SKIN_BGR)
#: Colour (BGR) of the external LED: white-blue.
LED_BGR = (1.0, 0.97, 0.92)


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


def _occlude(img: Image, hand: _HandLayers, width_px: int, height_px: int) -> Image:
    """Blend the hand into a finished image (where it could not go into the shading).

    Only the bounding box of the coarse cells the hand touches is upsampled and blended
    (outside it the image is unchanged), when the image (``width_px`` x ``height_px``) is a
    whole number of cells.
    """
    h, w = hand.alpha.shape
    r0, r1, c0, c1 = 0, h, 0, w
    whole_cells = height_px == 4 * h and width_px == 4 * w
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
        up, inner = (width_px, height_px), (slice(None), slice(None))
        roi = inner
    m8 = cv2.convertScaleAbs(cv2.resize(hand.alpha[cell], up, interpolation=cv2.INTER_LINEAR),
                             alpha=255.0)[inner]
    colour = cv2.resize(cv2.convertScaleAbs(_bgr_layer(None, (hand.weight, SKIN_TUPLE))[cell]),
                        up, interpolation=cv2.INTER_LINEAR)[inner]
    out = img.copy()
    out[roi] = cv2.add(cv2.multiply(img[roi], cv2.merge([255 - m8] * 3), scale=1 / 255),
                       colour)
    return out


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


def _add_led(img: Image, led: LedSpot,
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


def forget_cached_layers() -> None:
    """Drop the per-conditions caches (the hand layers of recent occluders), so that a benchmark
    rendering one frame several ways times the hand each time, as a moving hand costs."""
    _hand_layers_on.cache_clear()
