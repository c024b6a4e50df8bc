"""The per-control-step trace: recorded messages -> column table, CSV/Parquet writing and reading.

CSV floats are written with 17 significant digits, so a table read back is bit-identical and
the metrics recomputed from it equal the JSON's.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from hil.errors import HilError
from hil.messages import Message, traced_fields
from hil.metrics import Table


class Recording:
    """The messages seen at each control step, flattened into columns only once, at the end.

    Messages are immutable, so a row keeps references; `table` stacks each field over the rows
    (``prefix.field[i]`` columns, row-major, NaN where a stream had no message yet). This keeps
    the per-step cost of tracing to a few list appends.
    """

    def __init__(self, prefixes: list[str]) -> None:
        self.prefixes = prefixes
        self.t_s: list[float] = []
        self.rows: dict[str, list[Message | None]] = {p: [] for p in prefixes}

    def append(self, t_s: float, messages: list[Message | None]) -> None:
        self.t_s.append(t_s)
        for prefix, msg in zip(self.prefixes, messages, strict=True):
            self.rows[prefix].append(msg)

    def __len__(self) -> int:
        return len(self.t_s)

    def table(self) -> Table:
        """Columns ``t_s`` then each prefix's fields, in prefix order."""
        out: Table = {"t_s": np.array(self.t_s, dtype=float)}
        for prefix in self.prefixes:
            out |= _stack(prefix, self.rows[prefix])
        return out


def _stack(prefix: str, msgs: list[Message | None]) -> Table:
    """One prefix's columns over the rows, field by field (rows without a message are NaN)."""
    present = [i for i, m in enumerate(msgs) if m is not None]
    if not present:
        return {}
    kept = [msgs[i] for i in present]
    cols: Table = {}
    for name in traced_fields(type(kept[0])):
        values = [m.__dict__.get(name) for m in kept]  # type: ignore[union-attr]
        first = values[0]
        if isinstance(first, np.ndarray):
            if first.dtype.kind not in "fiub" or any(
                    not isinstance(v, np.ndarray) or v.shape != first.shape for v in values):
                continue  # not numeric, or a shape that changes: left out, as columns() would
            flat = np.stack(values).reshape(len(values), -1).astype(float)
            for j in range(flat.shape[1]):
                col = np.full(len(msgs), np.nan)
                col[present] = flat[:, j]
                cols[f"{prefix}.{name}[{j}]"] = col
        elif isinstance(first, bool | int | float | np.floating | np.integer):
            col = np.full(len(msgs), np.nan)
            col[present] = np.array(values, dtype=float)
            cols[f"{prefix}.{name}"] = col
    return cols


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
