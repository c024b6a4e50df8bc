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


def _csv_columns(header: list[str], n: int, plane: str) -> list[int] | None:
    """Axis index (0 x, 1 y, 2 z) of each column named in a header row; None if not a header.

    3 columns name x, y, z (``x_mm`` or ``x``), in any order. 2 columns are the in-plane
    coordinates (u, v) of ``plane``: they may be named by the plane's own axes (``x,z`` for
    "xz"), or as ``x,y`` or ``u,v``, read as (u, v); any order.
    """
    names = [h.strip().lower().removesuffix("_mm") for h in header]
    if all(_is_number(h) for h in header):
        return None
    a, b = PLANES[plane]
    axes = "xyz"
    pairs = [(axes[a], axes[b]), ("x", "y"), ("u", "v")] if n == 2 else [("x", "y", "z")]
    for wanted in pairs:
        if sorted(names) == sorted(wanted):
            if n == 3:
                return [axes.index(c) for c in names]
            return [(a, b)[wanted.index(c)] for c in names]
    return []  # a header, but not one we can read


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def csv_path(path: Path, scale: float, offset_mm: tuple[float, float, float], *,
             plane: str = "xz", size_mm: float | None = None, unit: str = "mm",
             what: str = "reference path") -> FloatArray:
    """Points (n, 3) mm from a CSV file of 3 columns (x, y, z) or 2 (u, v in ``plane``).

    A first row of names says which column is which (see `_csv_columns`); without one the
    columns are x, y, z (or u, v). Lines starting with ``#`` are skipped. ``size_mm``, if
    given, rescales the points about the file's origin so that their largest extent (max over
    the axes of max - min) is ``size_mm``; ``scale`` multiplies after that; ``offset_mm`` is
    added last. Errors name the file and line, and say ``what`` it is and its ``unit`` (an
    image path's are pixels).
    """
    try:
        text = path.read_text(encoding="utf-8-sig").splitlines()  # a spreadsheet's BOM too
    except (OSError, UnicodeDecodeError) as exc:
        why = exc.strerror if isinstance(exc, OSError) else "not a text file"
        raise HilError(f"{what} {path}: cannot read ({why})") from None
    rows: list[list[float]] = []
    columns: list[int] | None = None
    n_cols = 0
    for lineno, row in enumerate(csv.reader(text), start=1):
        if not row or not "".join(row).strip() or row[0].strip().startswith("#"):
            continue
        if not n_cols:  # the first row fixes the column count and may be a header
            n_cols = len(row)
            if n_cols not in (2, 3):
                raise HilError(f"{path}:{lineno}: expected 3 columns (x_mm,y_mm,z_mm) or 2 "
                               f"(the two in-plane coordinates of plane {plane!r}), got {n_cols}")
            columns = _csv_columns(row, n_cols, plane)
            if columns == []:
                raise HilError(f"{path}:{lineno}: header {row} does not name the columns; "
                               "expected x_mm,y_mm,z_mm (x,y,z, any order) for 3 columns, or "
                               f"for 2 the axes of plane {plane!r} (or x,y or u,v)")
            if columns is not None:
                continue
        if len(row) != n_cols:
            raise HilError(f"{path}:{lineno}: expected {n_cols} columns like the first row, "
                           f"got {len(row)}")
        try:
            values = [float(v) for v in row]
        except ValueError:
            raise HilError(f"{path}:{lineno}: expected numbers ({unit}), got {row}") from None
        if not all(np.isfinite(values)):
            raise HilError(f"{path}:{lineno}: expected finite numbers ({unit}), got {row}")
        rows.append(values)
    if len(rows) < 2:
        raise HilError(f"{path}: a path needs at least 2 points, found {len(rows)}")
    data = np.asarray(rows, dtype=float)
    if columns is None:
        columns = [0, 1, 2] if n_cols == 3 else list(PLANES[plane])
    pts = np.zeros((len(rows), 3))
    pts[:, columns] = data
    if size_mm is not None:
        extent = float(np.max(pts.max(axis=0) - pts.min(axis=0)))
        if extent == 0:
            raise HilError(f"{path}: all points are the same, so size_mm cannot rescale them")
        pts *= size_mm / extent
    return pts * scale + np.asarray(offset_mm, dtype=float)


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
