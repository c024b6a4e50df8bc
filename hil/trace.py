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
        self.rows: dict[str, list[Message | _Traced | None]] = {p: [] for p in prefixes}

    def append(self, t_s: float, messages: list[Message | None]) -> None:
        self.t_s.append(t_s)
        for prefix, msg in zip(self.prefixes, messages, strict=True):
            self.rows[prefix].append(_Traced.of(msg) if msg is not None and
                                     type(msg).trace_exclude else msg)

    def table(self) -> Table:
        """Columns ``t_s`` then each prefix's fields, in prefix order."""
        out: Table = {"t_s": np.array(self.t_s, dtype=float)}
        for prefix in self.prefixes:
            out |= _stack(prefix, self.rows[prefix])
        return out


class _Traced:
    """The traced fields of a message with excluded ones (a camera frame's image): a row must
    not keep the excluded data alive (a 20 Hz camera would hold every frame, ~18 MB/s)."""

    def __init__(self, msg_type: type[Message], fields: dict[str, object]) -> None:
        self.msg_type = msg_type
        self.__dict__.update(fields)

    @classmethod
    def of(cls, msg: Message) -> _Traced:
        return cls(type(msg), {n: msg.__dict__.get(n) for n in traced_fields(type(msg))})


def _msg_type(m: Message | _Traced) -> type[Message]:
    return m.msg_type if isinstance(m, _Traced) else type(m)


def _stack(prefix: str, msgs: list[Message | _Traced | None]) -> Table:
    """One prefix's columns over the rows, field by field (rows without a value are NaN).

    The common case, a field of one numeric shape in every message, is one ``np.stack``; a
    field whose shape or type varies is flattened message by message, so nothing is lost.
    """
    present = [i for i, m in enumerate(msgs) if m is not None]
    kept = [m for m in msgs if m is not None]
    names = dict.fromkeys(n for t in dict.fromkeys(_msg_type(m) for m in kept)
                          for n in traced_fields(t))
    cols: Table = {}
    for name in names:
        values = [m.__dict__.get(name) for m in kept]
        first = values[0]
        if isinstance(first, np.ndarray) and first.dtype.kind in "fiub" and all(
                isinstance(v, np.ndarray) and v.shape == first.shape for v in values):
            flat = np.stack(values).reshape(len(values), -1).astype(float)
            for j in range(flat.shape[1]):
                cols[f"{prefix}.{name}[{j}]"] = _spread(len(msgs), present, flat[:, j])
        elif all(isinstance(v, _SCALARS) for v in values):
            cols[f"{prefix}.{name}"] = _spread(len(msgs), present, np.array(values, float))
        else:
            for row, v in zip(present, values, strict=True):
                for key, x in _flatten(f"{prefix}.{name}", v):
                    cols.setdefault(key, np.full(len(msgs), np.nan))[row] = x
    return cols


_SCALARS = (bool, int, float, np.floating, np.integer)


def _spread(n: int, rows: list[int], values: np.ndarray) -> np.ndarray:
    col = np.full(n, np.nan)
    col[rows] = values
    return col


def _flatten(key: str, value: object) -> list[tuple[str, float]]:
    """``key[i]`` per element of a numeric array, ``key`` for a number, nothing otherwise."""
    if isinstance(value, np.ndarray) and value.dtype.kind in "fiub":
        return [(f"{key}[{i}]", float(x)) for i, x in enumerate(value.reshape(-1).tolist())]
    if isinstance(value, _SCALARS):
        return [(key, float(value))]
    return []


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
