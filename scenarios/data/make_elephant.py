"""Write ``elephant.csv``: the closed elephant contour of thesis §6.6.4 (Fig. 6.22), 1500 points.

The thesis shows the contour only as a figure and says: 1,500 target points at approximately
equal distances. The outline here is *not* traced from that figure: it is the Fourier
"elephant with four complex parameters" of J. Mayer, K. Khairy and J. Howard, "Drawing an
elephant with four complex parameters", Am. J. Phys. 78, 648 (2010) (von Neumann's joke made
real). Their parameters p1 = 50 - 30i, p2 = 18 + 8i, p3 = 12 - 10i, p4 = -14 - 60i give

    x(t) = 50 sin t + 18 sin 2t + 12 cos 3t - 14 cos 5t
    y(t) = -60 cos t - 30 sin t + 8 sin 2t - 10 sin 3t

drawn as (u, v) = (y, -x) (the paper's plot); their fifth parameter (the eye and the trunk's
wiggle) is not part of the contour and is left out. The curve is sampled densely over
t in [0, 2 pi), resampled to 1500 points equally spaced in arc length around the closed curve
(starting at t = 0), scaled to a largest extent of ``EXTENT_MM`` and centred on its bounding
box, so that the scenario's ``offset_mm`` puts the centre on the robot axis.
Run: ``python scenarios/data/make_elephant.py``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from closed_path import resample_closed, write_closed_csv

N_POINTS = 1500
EXTENT_MM = 30.0
#: Mayer, Khairy & Howard (2010): the four complex parameters of the contour.
P1, P2, P3, P4 = 50 - 30j, 18 + 8j, 12 - 10j, -14 - 60j


def fourier_contour(t: np.ndarray) -> np.ndarray:
    """The paper's contour (len(t), 2) as drawn, (u, v) = (y, -x), in its own units."""
    x = (P1.real * np.sin(t) + P2.real * np.sin(2 * t) + P3.real * np.cos(3 * t)
         + P4.real * np.cos(5 * t))
    y = (P4.imag * np.cos(t) + P1.imag * np.sin(t) + P2.imag * np.sin(2 * t)
         + P3.imag * np.sin(3 * t))
    return np.column_stack([y, -x])


def outline() -> np.ndarray:
    """The closed outline (N_POINTS, 2) in mm, equal arc-length spacing, bounding box centred."""
    t = np.linspace(0.0, 2 * np.pi, 200_001)  # the last sample closes the curve
    pts = resample_closed(fourier_contour(t), N_POINTS)
    pts -= (pts.max(axis=0) + pts.min(axis=0)) / 2
    return pts * EXTENT_MM / float(np.max(np.ptp(pts, axis=0)))


def main() -> None:
    pts = outline()
    out = Path(__file__).with_name("elephant.csv")
    d = write_closed_csv(out, [
        "Elephant contour of thesis §6.6.4 (Fig. 6.22): 1500 points, equal arc length.",
        "Made by make_elephant.py (Mayer, Khairy & Howard, Am. J. Phys. 78, 648 (2010),",
        "resampled); see README.md. The first point is repeated at the end (closed)."], pts, 4)
    print(f"{out}: {len(pts)} points, interval {d.mean():.4f} mm (min {d.min():.4f}, "
          f"max {d.max():.4f}), perimeter {d.sum():.1f} mm, extent "
          f"{np.ptp(pts[:, 0]):.1f} x {np.ptp(pts[:, 1]):.1f} mm, "
          f"farthest from centre {np.max(np.hypot(pts[:, 0], pts[:, 1])):.1f} mm")


if __name__ == "__main__":
    main()
