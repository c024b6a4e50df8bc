"""Write ``batman.csv``: the closed "Batman" outline of thesis §6.3.3, 127 points, in pixels.

The thesis shows the path only as a figure (Fig. 6.6-6.8) and states two numbers: 127 points
and a mean interval of 7.91 px on the 400 px camera frame. The outline here is *not* traced
from that figure: it is the well-known piecewise "Batman curve" (wings as arcs of the ellipse
(x/7)^2 + (y/3)^2 = 1, shoulders, ears, head, and the scalloped lower edge), sampled densely,
resampled to 127 points equally spaced in arc length around the closed curve, and scaled so the
mean interval is 7.91 px (perimeter 127 x 7.91 px). Coordinates are (u, v) pixel offsets from
the logo centre, u right, v down (image axes). Run: ``python scenarios/data/make_batman.py``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from closed_path import resample_closed, write_closed_csv

N_POINTS = 127
MEAN_INTERVAL_PX = 7.91


def _upper(x: np.ndarray) -> np.ndarray:
    a = np.abs(x)
    y = np.empty_like(x)
    wing = a > 3
    y[wing] = 3 * np.sqrt(np.clip(1 - (x[wing] / 7) ** 2, 0, None))
    sh = (a > 1) & (a <= 3)
    y[sh] = (6 * math.sqrt(10) / 7 + (1.5 - 0.5 * a[sh])
             - 6 * math.sqrt(10) / 14 * np.sqrt(np.clip(4 - (a[sh] - 1) ** 2, 0, None)))
    ear = (a > 0.75) & (a <= 1)
    y[ear] = 9 - 8 * a[ear]
    cheek = (a > 0.5) & (a <= 0.75)
    y[cheek] = 3 * a[cheek] + 0.75
    head = a <= 0.5
    y[head] = 2.25
    return y


def _lower(x: np.ndarray) -> np.ndarray:
    a = np.abs(x)
    y = -3 * np.sqrt(np.clip(1 - (x / 7) ** 2, 0, None))
    mid = a < 4
    am = a[mid]
    y[mid] = (np.abs(am / 2) - (3 * math.sqrt(33) - 7) / 112 * am ** 2 - 3
              + np.sqrt(np.clip(1 - (np.abs(am - 2) - 1) ** 2, 0, None)))
    return y


def outline() -> np.ndarray:
    """The closed outline (127, 2) in px, (u, v) with v down, centred on its bounding box."""
    x = np.linspace(-7, 7, 20001)
    top = np.column_stack([x, _upper(x)])
    bottom = np.column_stack([x[::-1], _lower(x[::-1])])
    dense = np.vstack([top, bottom[1:]])  # closed: the last point meets the first
    pts = resample_closed(dense, N_POINTS)
    closed = np.vstack([pts, pts[:1]])
    perimeter = float(np.sum(np.linalg.norm(np.diff(closed, axis=0), axis=1)))
    pts *= N_POINTS * MEAN_INTERVAL_PX / perimeter
    pts[:, 1] *= -1  # image v points down
    return pts - (pts.max(axis=0) + pts.min(axis=0)) / 2


def main() -> None:
    pts = outline()
    out = Path(__file__).with_name("batman.csv")
    d = write_closed_csv(out, [
        "Batman path of thesis §6.3.3: 127 points, mean interval 7.91 px (closed).",
        "Made by make_batman.py (the piecewise 'Batman curve', resampled); see README.md.",
        "The first point is repeated at the end so the path reads as closed."], pts, 3)
    print(f"{out}: {len(pts)} points, mean interval {d.mean():.2f} px, "
          f"extent {np.ptp(pts[:, 0]):.1f} x {np.ptp(pts[:, 1]):.1f} px")


if __name__ == "__main__":
    main()
