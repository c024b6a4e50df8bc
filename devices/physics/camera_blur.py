"""Motion blur of the tip camera (`camera_scene`): a line average along the image motion.

The line is the image motion (px) of the centre ray's scene point between the previous and the
current pose, times the exposure fraction (exposure time × frame rate). Short lines are one
rasterised (or splatted) line kernel; long ones a comb of whole-pixel shifted copies, or on a
coarse render grid a rotate + box average + rotate back. Images are uint8 BGR.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from devices.physics.camera_model import Pose
from devices.physics.camera_tables import F32, Image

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


def _motion_blur(img: Image, c: NDArray[np.float64], rot: NDArray[np.float64],
                 previous: Pose, exposure_fraction: float, focal_px: float, plane_z_mm: float,
                 to_pixel: NDArray[np.float64] | None = None) -> Image:
    """Blur along the image motion of the centre ray's scene point since ``previous``.

    The camera is at ``c`` (3,) mm with rotation ``rot`` now; ``focal_px`` is its focal length
    (px) and the scene plane is ``z = plane_z_mm``.

    With ``to_pixel`` (grid -> full-resolution pixel) ``img`` is on a coarser grid: the
    line is scaled to it, and short lines are splatted bilinearly into the kernel (on the
    grid they may be shorter than a pixel).
    """
    axis = rot[:, 2]
    if axis[2] <= 1e-6:
        return img
    point = c + axis * (plane_z_mm - c[2]) / axis[2]
    # The point in the previous camera frame (CameraModel.project, inlined): its image
    # motion to the centre, where it is now.
    prev_cam = (point - np.asarray(previous.position_mm, float)) @ np.asarray(
        previous.rotation, float)
    if not prev_cam[2] > 1e-9:
        return img
    scale = -focal_px * exposure_fraction / float(prev_cam[2])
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
