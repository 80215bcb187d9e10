"""File input and output at the edge of ctjax: CSV tables and atomic writes.

Every writer goes through :func:`atomic_path`: the file appears complete or not at
all, so a failed command never leaves a half-written output behind (and never
destroys a previous good file until the new one is complete).
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

__all__ = ["InputError", "atomic_path", "read_table", "write_table"]


class InputError(ValueError):
    """A malformed input file; the message names the file, row and column."""


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; move it onto ``path`` only on success.

    The temporary file keeps ``path``'s suffix, so writers that pick a format from the
    extension (matplotlib, imageio) still work.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        # mkstemp makes the file private (0600); give it the permissions of a normal file.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_path, 0o666 & ~umask)
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def read_table(
    path: str | Path,
    required: Sequence[str],
    *,
    increasing: str | None = "t",
) -> dict[str, np.ndarray]:
    """Read a CSV with a header row; return the ``required`` columns as float arrays.

    Columns are found by header name (order and extra columns do not matter).  Errors
    (:class:`InputError`) name the file, the 1-based line number and the column:
    missing file or column, empty table, non-numeric or non-finite cell, and a column
    ``increasing`` (default ``t``) that is not strictly increasing.  The extra key
    ``"_line"`` holds each row's line number in the file, for later error messages.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    with path.open(newline="") as fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise InputError(f"{path}: the file is empty (expected a header row)") from None
        missing = [c for c in required if c not in header]
        if missing:
            raise InputError(
                f"{path}: missing column(s) {missing}; the header has {header}; "
                f"required: {list(required)}"
            )
        index = {c: header.index(c) for c in required}
        rows: list[list[float]] = []
        line_nos: list[int] = []
        for line_no, row in enumerate(reader, start=2):
            if not row or all(not cell.strip() for cell in row):
                continue
            values = []
            for c in required:
                j = index[c]
                cell = row[j].strip() if j < len(row) else ""
                try:
                    v = float(cell)
                except ValueError:
                    raise InputError(
                        f"{path}: line {line_no}, column {c!r}: {cell!r} is not a number"
                    ) from None
                if not math.isfinite(v):
                    raise InputError(f"{path}: line {line_no}, column {c!r}: {cell!r} is not finite")
                values.append(v)
            rows.append(values)
            line_nos.append(line_no)
    if not rows:
        raise InputError(f"{path}: no data rows after the header")
    data = np.asarray(rows, dtype=float)
    out = {c: data[:, k] for k, c in enumerate(required)}
    if increasing is not None and increasing in out:
        bad = np.nonzero(np.diff(out[increasing]) <= 0)[0]
        if bad.size:
            k = int(bad[0])
            raise InputError(
                f"{path}: line {line_nos[k + 1]}, column {increasing!r}: "
                f"{float(out[increasing][k + 1])!r} does not increase from the previous row "
                f"({float(out[increasing][k])!r})"
            )
    out["_line"] = np.asarray(line_nos)
    return out


def write_table(path: str | Path, columns: dict[str, Sequence]) -> None:
    """Write equal-length columns as CSV, atomically.

    Numeric columns are written at full float64 precision (``%.17g``); a column of
    strings (e.g. a ``status``) is written as is.
    """
    names = list(columns)
    cols = [np.asarray(columns[n]) for n in names]
    lengths = {len(c) for c in cols}
    if len(lengths) > 1:
        raise ValueError(f"columns have different lengths: { {n: len(c) for n, c in zip(names, cols, strict=True)} }")
    fmt = [(lambda v: f"{float(v):.17g}") if c.dtype.kind in "fiub" else str for c in cols]
    with atomic_path(path) as tmp, tmp.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(names)
        for row in zip(*cols, strict=True):
            writer.writerow([f(v) for f, v in zip(fmt, row, strict=True)])
