"""The bounded local map: recent keyframes and the 3-D points they observe.

Points are rows of arrays (position in the SLAM frame, ORB descriptor, a growing id);
keyframes hold their pose (world -> camera, ``x_c = R x_w + t``) and observations (point id,
pixel). The map keeps the last ``max_keyframes`` keyframes; a point no kept keyframe observes
is dropped, so memory and matching cost stay bounded however long the run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]
IDS = NDArray[np.int64]


@dataclass(eq=False)
class Keyframe:
    """A keyframe: its id, pose (world -> camera) and observations (point ids, pixels (m, 2))."""

    id: int
    rotation: F64
    translation: F64
    point_ids: IDS
    uv_px: F64

    @property
    def centre(self) -> F64:
        """Camera centre in the SLAM frame: ``-R^T t``."""
        return -self.rotation.T @ self.translation


class LocalMap:
    """Map points and a window of keyframes."""

    def __init__(self, max_keyframes: int = 10) -> None:
        self.max_keyframes = max_keyframes
        self.xyz = np.zeros((0, 3))
        self.descriptors = np.zeros((0, 32), np.uint8)
        self.ids = np.zeros(0, np.int64)
        self.keyframes: list[Keyframe] = []
        self._next_point = 0
        self._next_keyframe = 0

    def __len__(self) -> int:
        return len(self.ids)

    def add_points(self, xyz: F64, descriptors: NDArray[np.uint8]) -> IDS:
        """Append points; their new ids (increasing, so ``ids`` stays sorted)."""
        new = np.arange(self._next_point, self._next_point + len(xyz), dtype=np.int64)
        self._next_point += len(xyz)
        self.xyz = np.vstack([self.xyz, np.asarray(xyz, float).reshape(-1, 3)])
        self.descriptors = np.vstack([self.descriptors, descriptors])
        self.ids = np.concatenate([self.ids, new])
        return new

    def rows(self, point_ids: IDS) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
        """Row indices of the point ids still in the map, and which of the ids those are."""
        ids = np.asarray(point_ids, np.int64)
        if len(self.ids) == 0:
            return np.zeros(0, np.intp), np.zeros(len(ids), bool)
        pos = np.minimum(np.searchsorted(self.ids, ids), len(self.ids) - 1)
        found = self.ids[pos] == ids
        return pos[found], found

    def add_keyframe(self, rotation: F64, translation: F64, point_ids: IDS,
                     uv_px: F64) -> Keyframe:
        """Insert a keyframe, then drop the oldest beyond the window and orphaned points."""
        kf = Keyframe(self._next_keyframe, np.array(rotation, float),
                      np.array(translation, float).reshape(3), np.asarray(point_ids, np.int64),
                      np.asarray(uv_px, float).reshape(-1, 2))
        self._next_keyframe += 1
        self.keyframes.append(kf)
        if len(self.keyframes) > self.max_keyframes:
            del self.keyframes[: len(self.keyframes) - self.max_keyframes]
            seen = np.unique(np.concatenate([k.point_ids for k in self.keyframes]))
            keep = np.isin(self.ids, seen)
            self.xyz, self.descriptors, self.ids = (self.xyz[keep], self.descriptors[keep],
                                                    self.ids[keep])
        return kf

    def plane(self) -> tuple[F64, float]:
        """Dominant plane of the points: unit normal n and offset c with ``n . x = c``."""
        centroid = self.xyz.mean(axis=0)
        _, _, vt = np.linalg.svd(self.xyz - centroid, full_matrices=False)
        n = vt[2]
        return n, float(n @ centroid)
