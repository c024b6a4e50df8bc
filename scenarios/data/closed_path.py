"""What the closed-path generators share: equal arc-length resampling of a densely sampled
closed curve, and the closed ``u,v`` CSV they write (first point repeated at the end)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def resample_closed(dense: np.ndarray, n_points: int) -> np.ndarray:
    """``n_points`` (n, 2) equally spaced in arc length around ``dense`` (m, 2), whose last
    sample closes the curve (equals the first)."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    s_new = np.arange(n_points) * s[-1] / n_points
    return np.column_stack([np.interp(s_new, s, dense[:, 0]), np.interp(s_new, s, dense[:, 1])])


def write_closed_csv(out: Path, comments: list[str], pts: np.ndarray, decimals: int) -> np.ndarray:
    """Write ``# comments``, a ``u,v`` header and the points closed (first repeated at the
    end); return the intervals (n,) between consecutive points, the closing one last."""
    closed = np.vstack([pts, pts[:1]])
    lines = [f"# {c}" for c in comments] + ["u,v"]
    lines += [f"{u:.{decimals}f},{v:.{decimals}f}" for u, v in closed]
    out.write_text("\n".join(lines) + "\n")
    return np.linalg.norm(np.diff(closed, axis=0), axis=1)
