"""The per-control-step trace: rows -> column table, CSV/Parquet writing and reading.

CSV floats are written with 17 significant digits, so a table read back is bit-identical and
the metrics recomputed from it equal the JSON's.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from hil.errors import HilError
from hil.metrics import Table


def rows_to_table(rows: list[dict[str, float]]) -> Table:
    """Columns in first-seen order; a value missing from a row is NaN."""
    columns: dict[str, None] = {}
    for row in rows:
        for k in row:
            columns.setdefault(k, None)
    return {c: np.array([row.get(c, np.nan) for row in rows], dtype=float) for c in columns}


def write_trace(path: str | Path, table: Table) -> None:
    """Write ``.csv`` (or ``.parquet`` via pandas + pyarrow)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".parquet":
        try:
            import pandas as pd

            pd.DataFrame(table).to_parquet(path)
        except ImportError as exc:
            raise HilError(f"--trace {path}: parquet needs pandas and pyarrow ({exc})") from None
        return
    names = list(table)
    n = len(table[names[0]]) if names else 0
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for i in range(n):
            w.writerow([format(table[c][i], ".17g") for c in names])


def read_trace(path: str | Path) -> Table:
    """Read a trace written by `write_trace` (CSV) back into a table."""
    path = Path(path)
    if path.suffix == ".parquet":
        import pandas as pd

        df = pd.read_parquet(path)
        return {c: df[c].to_numpy(dtype=float) for c in df.columns}
    with path.open(newline="") as fh:
        reader = csv.reader(fh)
        names = next(reader)
        data = np.array([[float(v) for v in row] for row in reader], dtype=float)
    return {c: data[:, i] if len(data) else np.array([]) for i, c in enumerate(names)}


def write_path(path: str | Path, path_mm: np.ndarray) -> None:
    """Write the reference polyline beside the trace (``x_mm,y_mm,z_mm``)."""
    with Path(path).open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["x_mm", "y_mm", "z_mm"])
        for p in path_mm:
            w.writerow([format(v, ".17g") for v in p])
