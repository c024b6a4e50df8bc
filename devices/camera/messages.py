"""Messages of the tip-camera family (imports only `hil`, so estimators may read them)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from hil.messages import Message


@dataclass(frozen=True, kw_only=True, eq=False)
class CameraFrame(Message):
    """One camera image (H, W) or (H, W, 3) uint8, colour in BGR (OpenCV) order, + its counter."""

    image: NDArray[np.uint8]
    frame_counter: int
    trace_exclude: ClassVar[tuple[str, ...]] = ("image",)
