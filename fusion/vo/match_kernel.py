"""Compiled (numba) two nearest neighbours in Hamming distance, for `features.match`.

``cv2.batchDistance(..., NORM_HAMMING, K=2)`` (what ``BFMatcher.knnMatch`` runs) costs ~1.8 ms
for 800 ORB descriptors against ~400 map points on this machine, a third of a VO frame. The
same brute force over (n, 4) uint64 words with a popcount per word runs ~2.8x faster here, and
gives the same best and second-best distances; the best index can differ from OpenCV's only on
a tie, which the ratio test rejects anyway, so the matches are the same.
``cache=True`` keeps the machine code under ``__pycache__`` (one compile per machine).
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

_M1 = np.uint64(0x5555555555555555)
_M2 = np.uint64(0x3333333333333333)
_M4 = np.uint64(0x0F0F0F0F0F0F0F0F)
_H01 = np.uint64(0x0101010101010101)
NONE = 1 << 16
"""Distance reported where there is no (second) neighbour: above any 256-bit distance."""


@numba.njit(cache=True)
def _popcount(x: np.uint64) -> int:
    """Set bits of a 64-bit word (the SWAR sum, which LLVM may turn into one instruction)."""
    x = x - ((x >> np.uint64(1)) & _M1)
    x = (x & _M2) + ((x >> np.uint64(2)) & _M2)
    x = (x + (x >> np.uint64(4))) & _M4
    return int((x * _H01) >> np.uint64(56))


@numba.njit(cache=True)
def two_nearest(query: NDArray[np.uint64], train: NDArray[np.uint64],
                ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """For each query row: the train index with the smallest Hamming distance (the first on a
    tie), that distance, and the second smallest (`NONE` without a second train row).
    Descriptors are (n, 4) uint64 views of (n, 32) uint8 ORB descriptors."""
    n, m = query.shape[0], train.shape[0]
    best_j = np.full(n, -1, np.int64)
    best = np.full(n, NONE, np.int64)
    second = np.full(n, NONE, np.int64)
    for i in range(n):
        q0, q1, q2, q3 = query[i, 0], query[i, 1], query[i, 2], query[i, 3]
        b, s, bj = NONE, NONE, -1
        for j in range(m):
            d = (_popcount(q0 ^ train[j, 0]) + _popcount(q1 ^ train[j, 1])
                 + _popcount(q2 ^ train[j, 2]) + _popcount(q3 ^ train[j, 3]))
            if d < b:
                s, b, bj = b, d, j
            elif d < s:
                s = d
        best_j[i], best[i], second[i] = bj, b, s
    return best_j, best, second
