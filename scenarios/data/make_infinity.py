"""Write ``infinity.csv``: the closed "∞" path of thesis §4.3.3.3 (Fig. 4.8), 72 points, in px.

The thesis shows the path only as a figure and states (§6.3.3, recalling §4.3): 72 points on
the 400 px camera frame, mean interval 15.68 px, a closed curve with continuous gradient, the
robot starting at its crossing. It is *not* traced from the figure: it is the lemniscate of
Gerono u = a sin t, v = a sin t cos t (a sideways figure eight, 2:1 like the 60 x 30 mm "∞" of
§5.7), sampled densely, resampled to 72 points equally spaced in arc length starting at the
crossing (t = 0), and scaled so the mean interval is 15.68 px (perimeter 72 x 15.68 px).
Coordinates are (u, v) pixel offsets from the crossing, u right, v down (image axes).
Run: ``python scenarios/data/make_infinity.py``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

N_POINTS = 72
MEAN_INTERVAL_PX = 15.68


def outline() -> np.ndarray:
    """The closed "∞" (72, 2) px, first point at the crossing (0, 0)."""
    t = np.linspace(0.0, 2 * np.pi, 20001)
    dense = np.column_stack([np.sin(t), np.sin(t) * np.cos(t)])  # closed: t = 2 pi meets t = 0
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    s_new = np.arange(N_POINTS) * s[-1] / N_POINTS
    pts = np.column_stack([np.interp(s_new, s, dense[:, 0]), np.interp(s_new, s, dense[:, 1])])
    closed = np.vstack([pts, pts[:1]])
    perimeter = float(np.sum(np.linalg.norm(np.diff(closed, axis=0), axis=1)))
    return pts * (N_POINTS * MEAN_INTERVAL_PX / perimeter)


def main() -> None:
    pts = outline()
    closed = np.vstack([pts, pts[:1]])
    d = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    out = Path(__file__).with_name("infinity.csv")
    lines = ["# The '∞' path of thesis §4.3.3.3: 72 points, mean interval 15.68 px (closed).",
             "# Made by make_infinity.py (lemniscate of Gerono, resampled); see README.md.",
             "# Starts at the crossing; the first point is repeated at the end (closed).",
             "u,v"]
    lines += [f"{u:.3f},{v:.3f}" for u, v in closed]
    out.write_text("\n".join(lines) + "\n")
    print(f"{out}: {len(pts)} points, mean interval {d.mean():.2f} px "
          f"(min {d.min():.2f}, max {d.max():.2f}), "
          f"extent {np.ptp(pts[:, 0]):.1f} x {np.ptp(pts[:, 1]):.1f} px")


if __name__ == "__main__":
    main()
