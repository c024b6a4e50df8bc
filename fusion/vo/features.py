"""ORB features of a frame and descriptor matching (Hamming, Lowe ratio test).

Each frame gives keypoint positions (N, 2) px and their 32-byte rBRIEF descriptors (N, 32)
uint8. Matching is brute force in Hamming distance with the ratio test (best / second best <
``ratio``) and an absolute distance cap: the lego scene repeats its stud grid, so an ambiguous
match is dropped rather than guessed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from fusion.vo.match_kernel import two_nearest

#: Hamming distance above which two ORB descriptors (256 bits) are not the same point.
MAX_HAMMING = 64
#: ORB's pyramid scale between levels and its patch (px), as `OrbExtractor` builds it.
SCALE_FACTOR = 1.2
PATCH_PX = 19
#: How ORB ranks the FAST corners it keeps: the Harris response (OpenCV's default) or the FAST
#: score itself (as ORB-SLAM does; it skips the Harris pass).
ORB_SCORES = {"harris": cv2.ORB_HARRIS_SCORE, "fast": cv2.ORB_FAST_SCORE}


def orb_size_error(n_features: int, n_levels: int, width_px: int, height_px: int) -> str:
    """Why ORB with ``n_features`` on ``n_levels`` cannot run on a W x H px image, or "".

    At most one feature per pixel (more is a C int overflow or a huge allocation in OpenCV);
    the coarsest pyramid level must still hold a patch (a level of 0 px was a cv2.error in
    the resize, a smaller one finds nothing).
    """
    if not 1 <= n_features <= width_px * height_px:
        return (f"n_features must be 1..{width_px * height_px} (one per pixel of the "
                f"{width_px}x{height_px} image), got {n_features}")
    side = min(width_px, height_px)
    most = 1 + max(0, int(np.floor(np.log(side / PATCH_PX) / np.log(SCALE_FACTOR))))
    if not 1 <= n_levels <= most:
        return (f"n_levels must be 1..{most} for a {width_px}x{height_px} image (its coarsest "
                f"pyramid level must hold the {PATCH_PX} px ORB patch), got {n_levels}")
    return ""


@dataclass(frozen=True, eq=False)
class Features:
    """Keypoints (N, 2) px (float32) and descriptors (N, 32) uint8 of one frame."""

    uv_px: NDArray[np.float32]
    descriptors: NDArray[np.uint8]

    def __len__(self) -> int:
        return len(self.uv_px)


class OrbExtractor:
    """``cv2.ORB`` on the grey image: ``n_features`` over ``n_levels`` pyramid levels.

    FAST at ``fast_threshold`` (grey levels) on a noisy, textured frame finds a few thousand
    corners of which ORB keeps ``n_features``, and testing them all costs about a fifth of
    the extraction. So, as ORB-SLAM does with its two FAST thresholds, a stricter
    ``rich_fast_threshold`` is tried first: if it yields the full ``n_features`` they are the
    frame's features; if not (dim light, darkness, a poor view), the frame is extracted again
    at ``fast_threshold``, and the next ``backoff_frames`` frames go straight to it (no
    double extraction while the light stays low). ``rich_fast_threshold`` at or below
    ``fast_threshold`` (or None) gives the one extraction at ``fast_threshold``.
    """

    def __init__(self, n_features: int = 500, n_levels: int = 3, fast_threshold: int = 20,
                 rich_fast_threshold: int | None = None, backoff_frames: int = 15,
                 score: str = "harris") -> None:
        if score not in ORB_SCORES:
            raise ValueError(f"score must be one of {', '.join(ORB_SCORES)}, got {score!r}")
        self.n_features = n_features
        self.orb = self._orb(fast_threshold, n_features, n_levels, score)
        self.rich = None if rich_fast_threshold is None or rich_fast_threshold <= fast_threshold \
            else self._orb(rich_fast_threshold, n_features, n_levels, score)
        self.backoff_frames = backoff_frames
        self._backoff = 0

    @staticmethod
    def _orb(fast_threshold: int, n_features: int, n_levels: int, score: str) -> cv2.ORB:
        return cv2.ORB_create(nfeatures=n_features, scaleFactor=SCALE_FACTOR, nlevels=n_levels,
                              edgeThreshold=PATCH_PX, patchSize=PATCH_PX,
                              fastThreshold=fast_threshold, scoreType=ORB_SCORES[score])

    def __call__(self, image: NDArray[np.uint8]) -> Features:
        grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
        if self.rich is not None and self._backoff == 0:
            keypoints, descriptors = self.rich.detectAndCompute(grey, None)
            if descriptors is not None and len(keypoints) >= self.n_features:
                return self._features(keypoints, descriptors)
            self._backoff = self.backoff_frames
        elif self._backoff > 0:
            self._backoff -= 1
        return self._features(*self.orb.detectAndCompute(grey, None))

    @staticmethod
    def _features(keypoints: Sequence[cv2.KeyPoint],
                  descriptors: NDArray[np.uint8] | None) -> Features:
        if descriptors is None or not keypoints:
            return Features(np.zeros((0, 2), np.float32), np.zeros((0, 32), np.uint8))
        return Features(cv2.KeyPoint_convert(keypoints).reshape(-1, 2), descriptors)


def match(query: NDArray[np.uint8], train: NDArray[np.uint8],
          ratio: float = 0.8) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Indices (qi, ti) of query descriptors matched to train descriptors (ratio test).

    A train descriptor claimed by several queries keeps only its best one. The two nearest
    neighbours come from `match_kernel.two_nearest` (the brute force of ``BFMatcher.knnMatch``
    and ``cv2.batchDistance``, with the same matches, ~2.8x faster) as arrays, so no
    per-match Python objects are made.
    """
    if len(query) == 0 or len(train) < 2:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    nidx, best, second = two_nearest(np.ascontiguousarray(query).view(np.uint64),
                                     np.ascontiguousarray(train).view(np.uint64))
    ok = (best < ratio * second) & (best < MAX_HAMMING)
    q = np.flatnonzero(ok).astype(np.intp)
    return _unique_train(q, nidx[q].astype(np.intp), best[q])


def _unique_train(q: NDArray[np.intp], t: NDArray[np.intp], d: NDArray[np.integer],
                  ) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Keep, for each train index claimed by several queries, only the smallest distance."""
    if len(t) == 0:
        return q, t
    order = np.lexsort((d, t))  # by train index, best distance first
    first = np.ones(len(order), bool)
    first[1:] = t[order][1:] != t[order][:-1]
    keep = order[first]
    return q[keep], t[keep]
