"""What a tip-camera frame is rendered from (`camera_scene`): the pinhole camera model, the
camera (tip) pose and the per-frame imaging conditions (gain, external LED, occluding hand,
sensor noise, exposure for motion blur).

Plain frozen dataclasses with no dependencies, so the renderer and its effect modules
(`camera_layers`, `camera_blur`) all share them without import cycles. Units: pixels (px),
millimetres (mm), degrees, 8-bit digital numbers (DN).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray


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
