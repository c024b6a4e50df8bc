"""Reference paths: built-in shapes and CSV point lists, as polylines in mm.

A path is an (n, 3) array of points; ``closed`` paths return to their first point. Built-ins
are defined in a unit plane (u, v) and placed by the scenario: scaled to ``size_mm``, laid in a
plane (``xz`` for the tendon robot of Fig. 3.6, ``xy`` for Fig. 3.7) and offset. Each built-in
starts at its own local origin (0, 0), so that ``offset_mm`` puts the start on the robot tip.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from hil.errors import HilError

FloatArray = NDArray[np.float64]
PLANES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}


def _square(n: int) -> FloatArray:
    """Unit square, corners (0,0) (1,0) (1,-1) (0,-1), walked clockwise in (u, v)."""
    corners = np.array([[0, 0], [1, 0], [1, -1], [0, -1], [0, 0]], dtype=float)
    s = np.linspace(0.0, 4.0, n, endpoint=False)
    i = np.floor(s).astype(int)
    f = (s - i)[:, None]
    return corners[i] * (1 - f) + corners[i + 1] * f


def _circle(n: int) -> FloatArray:
    """Unit-diameter circle through (0, 0), centred at (0.5, 0)."""
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([0.5 - 0.5 * np.cos(t), 0.5 * np.sin(t)])


def _infinity(n: int) -> FloatArray:
    """Lemniscate of Gerono, 1 wide and 0.5 high, crossing at (0, 0)."""
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([0.5 * np.sin(t), 0.5 * np.sin(t) * np.cos(t)])


def _pentagram(n: int) -> FloatArray:
    """Five-pointed star drawn in one stroke, unit circumscribed diameter, from its top point."""
    k = np.arange(6) * 2
    ang = np.pi / 2 - k * 2 * np.pi / 5
    tips = 0.5 * np.column_stack([np.cos(ang), np.sin(ang)])
    tips -= tips[0]
    seg = np.linspace(0.0, 5.0, n, endpoint=False)
    i = np.floor(seg).astype(int)
    f = (seg - i)[:, None]
    return tips[i] * (1 - f) + tips[i + 1] * f


BUILTIN = {"square": _square, "circle": _circle, "infinity": _infinity, "pentagram": _pentagram}


def builtin_path(name: str, points: int, size_mm: float, plane: str,
                 offset_mm: tuple[float, float, float]) -> FloatArray:
    """A built-in closed path as (points, 3) mm: scaled, laid in ``plane`` and offset."""
    if name not in BUILTIN:
        raise HilError(f"unknown path {name!r}; built-in: {', '.join(BUILTIN)} or a .csv file")
    uv = BUILTIN[name](points) * size_mm
    out = np.zeros((points, 3))
    a, b = PLANES[plane]
    out[:, a], out[:, b] = uv[:, 0], uv[:, 1]
    return out + np.asarray(offset_mm, dtype=float)


def csv_path(path: Path, scale: float, offset_mm: tuple[float, float, float]) -> FloatArray:
    """Points from a CSV file with columns x_mm, y_mm, z_mm (a header row is allowed)."""
    try:
        text = path.read_text().splitlines()
    except OSError as exc:
        raise HilError(f"reference path {path}: cannot read ({exc.strerror})") from None
    rows: list[list[float]] = []
    for lineno, row in enumerate(csv.reader(text), start=1):
        if not row or row[0].strip().startswith("#"):
            continue
        try:
            values = [float(v) for v in row]
        except ValueError:
            if lineno == 1:
                continue  # header
            raise HilError(f"{path}:{lineno}: expected numbers x_mm,y_mm,z_mm, got {row}") from None
        if len(values) != 3:
            raise HilError(f"{path}:{lineno}: expected 3 columns x_mm,y_mm,z_mm, got {len(values)}")
        rows.append(values)
    if len(rows) < 2:
        raise HilError(f"{path}: a path needs at least 2 points, found {len(rows)}")
    return np.asarray(rows) * scale + np.asarray(offset_mm, dtype=float)


def polyline_distance(points: FloatArray, polyline: FloatArray, closed: bool) -> FloatArray:
    """Distance (n,) from each point (n, 3) to the nearest point of a polyline (m, 3)."""
    a = polyline if closed else polyline[:-1]
    b = np.roll(polyline, -1, axis=0) if closed else polyline[1:]
    ab = b - a
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    out = np.empty(len(points))
    for start in range(0, len(points), 256):  # chunks bound memory for long paths
        p = points[start:start + 256]
        ap = p[:, None, :] - a[None, :, :]
        t = np.clip(np.einsum("nij,ij->ni", ap, ab) / denom, 0.0, 1.0)
        closest = a[None, :, :] + t[..., None] * ab[None, :, :]
        out[start:start + 256] = np.sqrt(np.min(np.sum((p[:, None, :] - closest) ** 2, axis=2),
                                                axis=1))
    return out
