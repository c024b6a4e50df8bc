"""Procedural textures for the tip-camera scenes (fixed seed, no downloads).

A texture is a planar map in millimetres: ``albedo`` (H, W, 3) float32 BGR reflectance in
[0, 1] and ``height_grad`` (H, W, 2) float32, the slope (dh/dx, dh/dy) of a surface height map
(mm per mm), used for wet specular highlights. Pixel (0, 0) sits at ``origin_mm`` (x, y), each
texel is ``mm_per_px`` wide; rows go along +y, columns along +x.

* ``lego``: a grey baseplate with an 8 mm stud grid and randomly placed coloured bricks (outlines,
  studs with highlights and shadows): many corners, ORB finds hundreds of features.
* ``liver``: dark reddish-brown, smooth multi-scale mottling and a gently bumpy height map whose
  highlights under the tip LED give the wet look: few stable corners.
* ``pattern``: a printed calibration card, matte grey high-contrast random blobs at every scale
  from 0.1 mm to ~20 mm (a speckle card as used for image correlation): feature-rich at any
  distance from ~20 mm to a few hundred mm, and aperiodic within its 102.4 mm period, so block
  matching has one clear peak. The target on which a lab trains the FBG motion network at the
  working distance (thesis §6.2.2.1).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache, cached_property

import cv2
import numpy as np
from numpy.typing import NDArray

F32 = NDArray[np.float32]

#: LEGO stud pitch (mm) and stud diameter (mm), as the real bricks.
STUD_PITCH_MM = 8.0
STUD_DIAMETER_MM = 4.8

# BGR reflectances of LEGO-like plastics.
_LEGO_COLOURS_BGR: tuple[tuple[float, float, float], ...] = (
    (0.10, 0.10, 0.75),  # red
    (0.70, 0.35, 0.05),  # blue
    (0.05, 0.75, 0.85),  # yellow
    (0.15, 0.55, 0.10),  # green
    (0.85, 0.85, 0.85),  # white
    (0.08, 0.08, 0.08),  # black
    (0.05, 0.40, 0.90),  # orange
    (0.55, 0.20, 0.45),  # purple
    (0.60, 0.60, 0.20),  # teal
)
# (width, depth) brick footprints in studs.
_BRICK_SIZES: tuple[tuple[int, int], ...] = ((2, 4), (2, 2), (1, 4), (1, 2), (2, 3), (1, 6), (2, 6))


@dataclass(frozen=True, eq=False)
class Texture:
    """A planar texture: albedo (H, W, 3) BGR in [0, 1], slope (H, W, 2), placement in mm."""

    name: str
    albedo: F32
    height_grad: F32
    origin_mm: tuple[float, float]
    mm_per_px: float
    specular: float
    """Specular reflectance ks of the wet / glossy surface (0 = matte)."""
    shininess: float
    """Phong exponent of the highlights."""
    feature_texels: float = 1.0
    """Size of the finest detail (texels): 1 for sharp edges; smooth scenes may be shaded on a
    coarser grid by the renderer without visible loss."""

    @cached_property
    def has_relief(self) -> bool:
        """True when the height map is not flat (normals vary); cached (a full-texture scan)."""
        return bool(np.any(self.height_grad))

    @property
    def extent_mm(self) -> tuple[float, float]:
        """(width, height) of the textured plane in mm."""
        h, w = self.albedo.shape[:2]
        return w * self.mm_per_px, h * self.mm_per_px


def _draw_stud(img: NDArray[np.uint8], cx: int, cy: int, r: int, colour: tuple[int, ...]) -> None:
    """A stud seen from above: shadow, body, rim outline and a specular dot (LINE_AA)."""
    dark = tuple(int(c * 0.55) for c in colour)
    light = tuple(min(255, int(c * 0.6 + 110)) for c in colour)
    cv2.circle(img, (cx + r // 3, cy + r // 3), r, dark, -1, cv2.LINE_AA)
    cv2.circle(img, (cx, cy), r, colour, -1, cv2.LINE_AA)
    cv2.circle(img, (cx, cy), r, dark, max(1, r // 6), cv2.LINE_AA)
    cv2.circle(img, (cx - r // 3, cy - r // 3), max(1, r // 4), light, -1, cv2.LINE_AA)


def lego_texture(seed: int = 0, extent_mm: float = 600.0, mm_per_px: float = 0.25) -> Texture:
    """A LEGO-like baseplate with random bricks, centred on the optical axis (x = y = 0)."""
    rng = np.random.default_rng(seed)
    n = round(extent_mm / mm_per_px)
    pitch = STUD_PITCH_MM / mm_per_px
    r_stud = round(STUD_DIAMETER_MM / mm_per_px / 2)
    img = np.full((n, n, 3), (150, 150, 150), np.uint8)  # light grey baseplate
    n_studs = int(n // pitch)
    for j in range(n_studs):
        for i in range(n_studs):
            _draw_stud(img, int((i + 0.5) * pitch), int((j + 0.5) * pitch), r_stud,
                       (150, 150, 150))
    occupied = np.zeros((n_studs, n_studs), bool)
    for _ in range(n_studs * n_studs // 5):
        w, d = _BRICK_SIZES[rng.integers(len(_BRICK_SIZES))]
        if rng.random() < 0.5:
            w, d = d, w
        i0, j0 = int(rng.integers(0, n_studs - w + 1)), int(rng.integers(0, n_studs - d + 1))
        if occupied[j0:j0 + d, i0:i0 + w].any():
            continue
        occupied[j0:j0 + d, i0:i0 + w] = True
        bgr = np.array(_LEGO_COLOURS_BGR[rng.integers(len(_LEGO_COLOURS_BGR))])
        colour = tuple(int(c) for c in np.clip(bgr * 255 * rng.uniform(0.85, 1.1), 0, 255))
        edge = tuple(int(c * 0.4) for c in colour)
        p0 = (int(i0 * pitch) + 1, int(j0 * pitch) + 1)
        p1 = (int((i0 + w) * pitch) - 2, int((j0 + d) * pitch) - 2)
        cv2.rectangle(img, (p0[0] + 3, p0[1] + 3), (p1[0] + 3, p1[1] + 3), (40, 40, 40), -1)
        cv2.rectangle(img, p0, p1, colour, -1)
        cv2.rectangle(img, p0, p1, edge, 3)
        for jj in range(j0, j0 + d):
            for ii in range(i0, i0 + w):
                _draw_stud(img, int((ii + 0.5) * pitch), int((jj + 0.5) * pitch), r_stud, colour)
    albedo = img.astype(np.float32) / 255.0
    return Texture("lego", albedo, np.zeros((n, n, 2), np.float32),
                   (-extent_mm / 2, -extent_mm / 2), mm_per_px, specular=0.08, shininess=30.0)


def _smooth_noise(rng: np.random.Generator, n: int, sigma_px: float) -> F32:
    """Zero-mean, unit-std smooth noise (n, n) with correlation length ~``sigma_px`` texels.

    Blurred on a coarse grid (4 samples per sigma) and upsampled, so it stays cheap.
    """
    small = max(8, int(np.ceil(4 * n / sigma_px)))
    white = rng.standard_normal((small, small)).astype(np.float32)
    white = cv2.GaussianBlur(white, (0, 0), 4.0, borderType=cv2.BORDER_REFLECT)
    field = cv2.resize(white, (n, n), interpolation=cv2.INTER_LINEAR)
    field = cv2.GaussianBlur(field, (0, 0), 0.6 * n / small)  # no interpolation ridges
    field -= field.mean()
    return field / max(float(field.std()), 1e-9)


def liver_texture(seed: int = 0, extent_mm: float = 200.0, mm_per_px: float = 0.1) -> Texture:
    """Dark reddish-brown, smooth, wet tissue: mottled albedo and a bumpy height map."""
    rng = np.random.default_rng(seed + 1000)
    n = round(extent_mm / mm_per_px)
    base = np.array((0.07, 0.09, 0.30), np.float32)  # BGR, dark red-brown
    mottle = (0.15 * _smooth_noise(rng, n, 120.0) + 0.07 * _smooth_noise(rng, n, 35.0))
    tint = 0.06 * _smooth_noise(rng, n, 200.0)
    albedo = np.empty((n, n, 3), np.float32)
    albedo[..., 0] = base[0] * (1 + mottle - tint)
    albedo[..., 1] = base[1] * (1 + mottle - 0.5 * tint)
    albedo[..., 2] = base[2] * (1 + mottle + tint)
    np.clip(albedo, 0.0, 1.0, out=albedo)
    # Height (mm): broad lobes plus small wet bumps; slopes of a few per cent.
    height_mm = 1.0 * _smooth_noise(rng, n, 150.0) + 0.1 * _smooth_noise(rng, n, 12.0)
    gy, gx = np.gradient(height_mm, mm_per_px)
    grad = np.stack([gx, gy], axis=-1).astype(np.float32)
    return Texture("liver", albedo, grad, (-extent_mm / 2, -extent_mm / 2), mm_per_px,
                   specular=0.5, shininess=50.0, feature_texels=12.0)


#: Finest and coarsest scale (wavelength, mm) of the ``pattern`` card's blobs.
PATTERN_SCALES_MM = (0.1, 20.0)


def _periodic_pink_noise(rng: np.random.Generator, n: int, fine_px: float,
                         coarse_px: float) -> F32:
    """Zero-mean, unit-std noise (n, n) with equal power per octave between wavelengths
    ``fine_px`` and ``coarse_px`` texels (FFT-shaped white noise, so it tiles seamlessly)."""
    white = rng.standard_normal((n, n))
    f = np.hypot(*np.meshgrid(np.fft.fftfreq(n), np.fft.rfftfreq(n), indexing="ij"))
    f_lo, f_hi = 1.0 / coarse_px, 1.0 / fine_px
    with np.errstate(divide="ignore"):
        amplitude = np.where(f > 0, 1.0 / f, 0.0)  # P(f) ~ 1/f^2: equal power per octave
    # smooth band edges (Gaussian roll-off in log-frequency, half an octave wide)
    log_f = np.log2(np.maximum(f, 1e-12))
    amplitude *= np.exp(-0.5 * (np.maximum(np.log2(f_lo) - log_f, 0) / 0.5) ** 2)
    amplitude *= np.exp(-0.5 * (np.maximum(log_f - np.log2(f_hi), 0) / 0.5) ** 2)
    field = np.fft.irfft2(np.fft.rfft2(white) * amplitude, s=(n, n))
    field -= field.mean()
    return (field / max(float(field.std()), 1e-12)).astype(np.float32)


def pattern_texture(seed: int = 0, n_px: int = 2048, mm_per_px: float = 0.05) -> Texture:
    """A printed random-speckle card: grey blobs of every scale in ``PATTERN_SCALES_MM``.

    The pink noise is pushed through a steep ``tanh`` (ink or paper, soft edges ~1 texel), so
    every scale has strong edges and corners; matte (no relief, a faint gloss). The paper's
    albedo (0.61) stays just below the camera's full scale at the card's distance.
    """
    rng = np.random.default_rng(seed + 2000)
    fine_mm, coarse_mm = PATTERN_SCALES_MM
    field = _periodic_pink_noise(rng, n_px, fine_mm / mm_per_px, coarse_mm / mm_per_px)
    grey = (0.33 + 0.28 * np.tanh(2.5 * field)).astype(np.float32)  # 0.05 ink .. 0.61 paper
    albedo = np.repeat(grey[..., None], 3, axis=-1)
    extent_mm = n_px * mm_per_px
    return Texture("pattern", albedo, np.zeros((n_px, n_px, 2), np.float32),
                   (-extent_mm / 2, -extent_mm / 2), mm_per_px, specular=0.02, shininess=10.0)


SCENES = ("lego", "liver", "pattern")


@cache
def scene_texture(scene: str, seed: int = 0) -> Texture:
    """The texture of a named scene (cached: built once per process and seed)."""
    if scene == "lego":
        return lego_texture(seed)
    if scene == "liver":
        return liver_texture(seed)
    if scene == "pattern":
        return pattern_texture(seed)
    raise ValueError(f"unknown camera scene {scene!r}; known: {', '.join(SCENES)}")
