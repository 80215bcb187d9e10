"""File input and output at the edge of ctjax: CSV tables, strict JSON/TOML, safe writes.

Writing.  Every writer goes through :func:`atomic_path`: the file appears complete or
not at all (a temporary file beside it, renamed at the end), so a failed or killed
command never leaves a half-written output behind and never destroys a previous good
file until the new one is complete.  An existing file keeps its permission bits and
symbolic links are written through (the link stays, its target is replaced).  A
character device (``/dev/null``, a terminal) is written through as is; anything else
that is not a regular file (a folder, a FIFO, a socket, a block device) is refused.
:func:`check_output` makes the same checks up front, before any computing, and also
refuses an output that is one of the inputs (same file by device and inode, so through
symbolic and hard links too).  :func:`remove_temporaries` deletes the temporary files
of writes in progress (the command line calls it on SIGTERM / SIGINT).

Numbers are written as the shortest decimal that reads back to the same float64
(``repr``), with ``-0.0`` written as ``0.0``.

Reading.  :func:`iter_table` / :func:`read_table` read CSV strictly: UTF-8 (an
optional byte-order mark), unique header names, every row as long as the header,
numbers in plain ASCII decimal notation only (``1``, ``-0.5``, ``.5``, ``2e-3``; not
``0.3_5``, ``١``, ``inf``, ``nan``).  :func:`read_json` and :func:`read_toml` read a
small configuration file strictly (UTF-8, no duplicate keys, no ``NaN``/``Infinity``,
a bounded size and depth).  Every error is an :class:`InputError` (or
:class:`OutputError`) whose message names the file and, where there is one, the line
and column.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import re
import shutil
import stat
import tempfile
import tomllib
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "InputError", "OutputError", "MAX_CONFIG_BYTES", "MAX_CONFIG_DEPTH",
    "atomic_path", "check_output", "remove_temporaries", "format_number",
    "iter_table", "read_header", "read_table", "write_table", "open_table", "read_json", "read_toml",
    "write_json",
]

MAX_CONFIG_BYTES = 1 << 20  # a parameter / initial-state file larger than 1 MiB is refused
MAX_CONFIG_DEPTH = 16  # nesting of JSON / TOML arrays and tables (inertias need 2)

# Plain decimal notation, ASCII digits only (Python's float() also takes "0.3_5",
# non-ASCII digits, "infinity", surrounding whitespace ...).
_NUMBER = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?\Z")
_NON_FINITE = re.compile(r"[+-]?(?:inf|infinity|nan)\Z", re.IGNORECASE)

# Temporary files of writes in progress (removed on success, failure or signal).
_TEMPORARIES: set[Path] = set()


class InputError(ValueError):
    """A malformed input file; the message names the file, row and column."""


class OutputError(ValueError):
    """An output path that cannot or must not be written; the message names it."""


# ------------------------------------------------------------------ writing
def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISSOCK, "a socket"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISREG, "a regular file")):
        if test(mode):
            return name
    return "not a regular file"


def _stat(path: str | Path) -> os.stat_result | None:
    try:
        return os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        return None


def _check_file_destination(path: Path, shown: str, inputs: Sequence[tuple[str, Path]]) -> None:
    st = _stat(path)
    if st is None:
        if os.path.islink(path):
            raise OutputError(f"{shown}: a symbolic link to a missing file "
                              f"({os.readlink(path)}); remove it or give another name")
        # Not there yet: the nearest existing ancestor must be a writable folder.
        parent = path.parent
        while _stat(parent) is None and parent != parent.parent:
            parent = parent.parent
        pst = _stat(parent)
        if pst is None or not stat.S_ISDIR(pst.st_mode):
            raise OutputError(f"{shown}: {parent} is {_kind(pst.st_mode) if pst else 'missing'}, "
                              "not a folder; cannot create a file under it")
        if not os.access(parent, os.W_OK | os.X_OK):
            raise OutputError(f"{shown}: cannot create files in {parent} (permission denied)")
        return
    if stat.S_ISCHR(st.st_mode):
        if not os.access(path, os.W_OK):
            raise OutputError(f"{shown}: the device is not writable (permission denied)")
        return  # written through, e.g. /dev/null discards
    if not stat.S_ISREG(st.st_mode):
        raise OutputError(f"{shown}: is {_kind(st.st_mode)}, not a regular file; refusing to "
                          "replace or write into it (give a file name)")
    for option, inp in inputs:
        ist = _stat(inp)
        if ist is not None and (ist.st_dev, ist.st_ino) == (st.st_dev, st.st_ino):
            raise OutputError(f"{shown}: is the same file as the input {option} {inp}; "
                              "refusing to overwrite an input (give another output name)")
    target = Path(os.path.realpath(path))
    if not os.access(target, os.W_OK):
        raise OutputError(f"{shown}: the file is not writable (permission denied)")
    if not os.access(target.parent, os.W_OK | os.X_OK):
        raise OutputError(f"{shown}: cannot replace it, its folder {target.parent} is not "
                          "writable (permission denied)")


def check_output(
    path: str | Path,
    *,
    inputs: Iterable[tuple[str, str | Path | None]] = (),
    files: Sequence[str] | None = None,
    option: str = "--output",
) -> None:
    """Refuse, before any computing, an output that cannot or must not be written.

    Args:
      path: the output as the user gave it: a file, or with ``files`` a folder.
      inputs: ``(option, path)`` pairs of the command's input files (``None`` skipped);
        the output may not be any of them (compared by device and inode).
      files: the names written into the folder ``path``; each is checked as a file.
      option: the option's name, for the messages.

    Raises :class:`OutputError` naming ``path`` (as given): a folder where a file is
    written or the reverse, a FIFO / socket / block device, a path under a file, a
    folder without write permission, an output that is an input.
    """
    if str(path) == "":
        raise OutputError(f"{option}: the output path is empty")
    shown = f"{option} {path}"
    path = Path(path)
    ins = [(opt, Path(p)) for opt, p in inputs if p is not None]
    if files is None:
        _check_file_destination(path, shown, ins)
        return
    st = _stat(path)
    if st is not None and not stat.S_ISDIR(st.st_mode):
        raise OutputError(f"{shown}: is {_kind(st.st_mode)}, not a folder (this command "
                          f"writes several files: {', '.join(files)})")
    if st is None:
        _check_file_destination(path, shown, ins)  # can it be created?
        return
    for name in files:
        _check_file_destination(path / name, f"{option} {path / name}", ins)


def remove_temporaries() -> None:
    """Delete the temporary files of every write in progress (for signal handlers)."""
    for tmp in list(_TEMPORARIES):
        with contextlib.suppress(OSError):
            tmp.unlink()
        _TEMPORARIES.discard(tmp)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path for ``path``; put its content at ``path`` only on success.

    The temporary file keeps ``path``'s suffix, so writers that pick a format from the
    extension (matplotlib, imageio) still work.  A regular file (or a new one) is
    replaced by an atomic rename, keeping the old file's permission bits; a symbolic
    link is written through to its target; a character device (``/dev/null``) gets the
    bytes copied into it.  Anything else raises :class:`OutputError`.
    """
    shown = str(path)
    path = Path(path)
    st = _stat(path)
    device = False
    if st is not None:
        if stat.S_ISCHR(st.st_mode):
            device = True
        elif not stat.S_ISREG(st.st_mode):
            raise OutputError(f"{shown}: is {_kind(st.st_mode)}, not a regular file; refusing "
                              "to replace or write into it")
        else:
            path = Path(os.path.realpath(path))  # keep a symbolic link, replace its target
    if device:
        fd, tmp = tempfile.mkstemp(prefix=".ctjax.", suffix=path.suffix)
    else:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    _TEMPORARIES.add(tmp_path)
    try:
        yield tmp_path
        if device:
            with tmp_path.open("rb") as src, open(path, "wb") as dst:
                shutil.copyfileobj(src, dst)
        else:
            if st is not None:
                mode = stat.S_IMODE(st.st_mode)
                if os.geteuid() == 0 and (st.st_uid, st.st_gid) != (0, 0):
                    with contextlib.suppress(OSError):  # root replacing a user's file: keep the owner
                        os.chown(tmp_path, st.st_uid, st.st_gid)
            else:
                umask = os.umask(0)
                os.umask(umask)
                mode = 0o666 & ~umask
            # mkstemp makes the file private (0600): give it the old file's bits, or a new file's
            os.chmod(tmp_path, mode)
            os.replace(tmp_path, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        _TEMPORARIES.discard(tmp_path)


def format_number(v: Any) -> str:
    """The shortest decimal that reads back to the same float64 (``repr``); ``-0.0`` -> ``0.0``.

    Integers and booleans are written as integers.
    """
    if isinstance(v, bool | np.bool_):
        return str(int(v))
    if isinstance(v, int | np.integer):
        return str(int(v))
    x = float(v)
    return "0.0" if x == 0.0 else repr(x)


def _formatters(cols: Sequence[np.ndarray]):
    out = []
    for c in cols:
        if c.dtype.kind in "iub":
            out.append(lambda v: str(int(v)))
        elif c.dtype.kind == "f":
            out.append(lambda v: "0.0" if v == 0.0 else repr(float(v)))
        else:
            out.append(str)
    return out


class _TableWriter:
    def __init__(self, fh, names: Sequence[str]):
        self._writer = csv.writer(fh, lineterminator="\n")
        self.names = list(names)
        self.rows = 0
        self._writer.writerow(self.names)

    def write(self, columns: dict[str, Sequence]) -> None:
        """Append rows: equal-length columns, keyed by every header name."""
        missing = [n for n in self.names if n not in columns]
        if missing:
            raise ValueError(f"columns missing from a block: {missing}")
        cols = [np.asarray(columns[n]) for n in self.names]
        lengths = {len(c) for c in cols}
        if len(lengths) > 1:
            raise ValueError("columns have different lengths: "
                             f"{ {n: len(c) for n, c in zip(self.names, cols, strict=True)} }")
        fmt = _formatters(cols)
        for row in zip(*cols, strict=True):
            self._writer.writerow([f(v) for f, v in zip(fmt, row, strict=True)])
        self.rows += len(cols[0]) if cols else 0


@contextlib.contextmanager
def open_table(path: str | Path, names: Sequence[str]) -> Iterator[_TableWriter]:
    """Write a CSV incrementally and atomically: ``with open_table(p, names) as w: w.write(block)``.

    Rows go to the temporary file as they come; the file appears at ``path`` only when
    the block ends without an exception.
    """
    with atomic_path(path) as tmp, tmp.open("w", newline="", encoding="utf-8") as fh:
        yield _TableWriter(fh, names)


def write_table(path: str | Path, columns: dict[str, Sequence]) -> None:
    """Write equal-length columns as CSV, atomically.

    Floats are written as the shortest decimal that reads back exactly
    (:func:`format_number`), integers as integers, a column of strings (e.g. a
    ``status``) as is.
    """
    with open_table(path, list(columns)) as w:
        w.write(columns)


def _json_clean(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _json_clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _json_clean(obj.tolist())
    if isinstance(obj, bool | np.bool_):
        return bool(obj)
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        return 0.0 if obj == 0.0 else float(obj)
    return obj


def write_json(path: str | Path, obj: Any) -> None:
    """Write ``obj`` as indented JSON, atomically (floats by ``repr``, ``-0.0`` as ``0.0``)."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(_json_clean(obj), indent=2) + "\n", encoding="utf-8")


# ------------------------------------------------------------------ reading
def _decoded_lines(fh, path: Path) -> Iterator[str]:
    for n, raw in enumerate(fh, start=1):
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise InputError(f"{path}: line {n}, byte {exc.start + 1} of the line: not UTF-8 text "
                             f"({raw[exc.start:exc.start + 4]!r}...); save the file as UTF-8") from None
        if n == 1 and text.startswith("\ufeff"):
            text = text[1:]
        yield text


def parse_number(cell: str, where: str) -> float:
    """``cell`` in plain ASCII decimal notation -> a finite float; :class:`InputError` naming ``where``."""
    s = cell.strip()
    if not _NUMBER.match(s):
        if _NON_FINITE.match(s):
            raise InputError(f"{where}: {cell!r} is not finite")
        raise InputError(f"{where}: {cell!r} is not a number (plain decimal notation, ASCII digits)")
    v = float(s)
    if not math.isfinite(v):
        raise InputError(f"{where}: {cell!r} is not finite (overflows a float64)")
    return v


def iter_table(
    path: str | Path,
    required: Sequence[str],
    *,
    increasing: str | None = "t",
    block: int = 1024,
) -> Iterator[dict[str, np.ndarray]]:
    """Read a CSV with a header row in blocks of at most ``block`` rows (memory bounded).

    Yields dicts of the ``required`` columns as float arrays, plus ``"_line"`` (each
    row's line number in the file, for later error messages).  Checks as
    :func:`read_table`; an error in a late row is raised when its block is read.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file" if _stat(path) is None else f"{path}: not a regular file")
    with path.open("rb") as fh:
        reader = csv.reader(_decoded_lines(fh, path))

        def records():
            while True:
                try:
                    row = next(reader)
                except StopIteration:
                    return
                except csv.Error as exc:
                    raise InputError(f"{path}: line {reader.line_num}: {exc} (not a CSV table "
                                     f"ctjax can read; a cell may hold at most "
                                     f"{csv.field_size_limit()} characters)") from None
                yield reader.line_num, row

        rec = records()
        first = next(rec, None)
        if first is None:
            raise InputError(f"{path}: the file is empty (expected a header row)")
        header = [h.strip() for h in first[1]]
        dups = sorted({h for h in header if header.count(h) > 1})
        if dups:
            raise InputError(f"{path}: line {first[0]}: column name(s) {dups} appear more than "
                             "once in the header (which one is meant is ambiguous)")
        missing = [c for c in required if c not in header]
        if missing:
            raise InputError(
                f"{path}: missing column(s) {missing}; the header has {header}; "
                f"required: {list(required)}"
            )
        index = {c: header.index(c) for c in required}
        prev: tuple[float, int] | None = None
        rows: list[list[float]] = []
        lines: list[int] = []
        n_rows = 0

        def flush():
            data = np.asarray(rows, dtype=float).reshape(len(rows), len(required))
            out = {c: data[:, k] for k, c in enumerate(required)}
            out["_line"] = np.asarray(lines, dtype=int)
            return out

        for line_no, row in rec:
            if not row or all(not cell.strip() for cell in row):
                continue
            if len(row) != len(header):
                raise InputError(f"{path}: line {line_no}: {len(row)} cells, but the header has "
                                 f"{len(header)} columns")
            values = [parse_number(row[index[c]], f"{path}: line {line_no}, column {c!r}")
                      for c in required]
            if increasing is not None and increasing in index:
                v = values[required.index(increasing)]
                if prev is not None and not v > prev[0]:
                    raise InputError(f"{path}: line {line_no}, column {increasing!r}: {v!r} does not "
                                     f"increase from the previous row ({prev[0]!r}, line {prev[1]})")
                prev = (v, line_no)
            rows.append(values)
            lines.append(line_no)
            n_rows += 1
            if len(rows) == block:
                yield flush()
                rows, lines = [], []
        if n_rows == 0:
            raise InputError(f"{path}: no data rows after the header")
        if rows:
            yield flush()


def read_header(path: str | Path) -> list[str]:
    """The header row of a CSV (names stripped), read as strictly as :func:`iter_table`."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file" if _stat(path) is None else f"{path}: not a regular file")
    with path.open("rb") as fh:
        try:
            row = next(csv.reader(_decoded_lines(fh, path)), [])
        except csv.Error as exc:
            raise InputError(f"{path}: line 1: {exc}") from None
    return [h.strip() for h in row]


def read_table(
    path: str | Path,
    required: Sequence[str],
    *,
    increasing: str | None = "t",
) -> dict[str, np.ndarray]:
    """Read a CSV with a header row; return the ``required`` columns as float arrays.

    Columns are found by header name (order and extra columns do not matter).  Errors
    (:class:`InputError`) name the file, the 1-based line number and the column:
    missing file or column, a file that is not UTF-8, a header naming a column twice,
    a row with more or fewer cells than the header, an empty table, a cell that is not
    a finite number in plain decimal notation, a cell over the CSV field limit, and a
    column ``increasing`` (default ``t``) that is not strictly increasing.  The extra
    key ``"_line"`` holds each row's line number in the file, for later error messages.
    """
    blocks = list(iter_table(path, required, increasing=increasing, block=1 << 16))
    return {k: np.concatenate([b[k] for b in blocks]) for k in blocks[0]}


def _read_config_text(path: str | Path, what: str) -> tuple[Path, str]:
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} {path}: no such file" if _stat(path) is None else
                         f"{what} {path}: not a regular file")
    size = path.stat().st_size
    if size > MAX_CONFIG_BYTES:
        raise InputError(f"{what} {path}: {size} bytes, more than the {MAX_CONFIG_BYTES} a "
                         "configuration file may have")
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        col = exc.start - (raw.rfind(b"\n", 0, exc.start) + 1) + 1
        raise InputError(f"{what} {path}: line {line}, column {col}: not UTF-8 text "
                         f"({raw[exc.start:exc.start + 4]!r}...); save the file as UTF-8") from None
    return path, text.removeprefix("\ufeff")


def _depth(obj: Any, limit: int) -> int:
    """Nesting depth of lists/dicts, iteratively (stops counting past ``limit``)."""
    deepest, stack = 0, [(obj, 0)]
    while stack:
        o, d = stack.pop()
        deepest = max(deepest, d)
        if d > limit:
            return d
        if isinstance(o, dict):
            stack.extend((v, d + 1) for v in o.values())
        elif isinstance(o, list):
            stack.extend((v, d + 1) for v in o)
    return deepest


def _bracket_depth(text: str) -> int:
    """Maximum nesting of ``[``/``{`` outside JSON strings (before parsing, so that a
    100 000-deep file is refused without recursion)."""
    depth = deepest = 0
    in_str = esc = False
    for ch in text:
        if in_str:
            if esc:
                esc = False
            elif ch == "\\":
                esc = True
            elif ch == '"':
                in_str = False
        elif ch == '"':
            in_str = True
        elif ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


def read_json(path: str | Path, what: str = "file") -> Any:
    """Parse a small JSON file strictly; :class:`InputError` naming ``what`` and the file.

    Refused: a file over :data:`MAX_CONFIG_BYTES`, not UTF-8, nested deeper than
    :data:`MAX_CONFIG_DEPTH`, a key twice in one object, ``NaN`` / ``Infinity``, and any
    syntax error (with its line and column).
    """
    path, text = _read_config_text(path, what)
    if _bracket_depth(text) > MAX_CONFIG_DEPTH:
        raise InputError(f"{what} {path}: nested more than {MAX_CONFIG_DEPTH} levels deep")

    def pairs(items):
        seen = {}
        for k, v in items:
            if k in seen:
                raise InputError(f"{what} {path}: the key {k!r} appears more than once in one object")
            seen[k] = v
        return seen

    def constant(name):
        raise InputError(f"{what} {path}: {name} is not a number JSON allows (give a finite number)")

    def number(s):
        v = float(s)
        if not math.isfinite(v):
            raise InputError(f"{what} {path}: {s} overflows a float64")
        return v

    try:
        return json.loads(text, object_pairs_hook=pairs, parse_constant=constant, parse_float=number)
    except json.JSONDecodeError as exc:
        raise InputError(f"{what} {path}: line {exc.lineno}, column {exc.colno}: not valid JSON: "
                         f"{exc.msg}") from None
    except RecursionError:
        raise InputError(f"{what} {path}: nested too deeply") from None


def read_toml(path: str | Path, what: str = "file") -> dict[str, Any]:
    """Parse a small TOML file strictly (as :func:`read_json`: also no ``nan`` / ``inf``;
    TOML itself refuses duplicate keys)."""
    path, text = _read_config_text(path, what)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{what} {path}: not valid TOML: {exc}") from None
    except RecursionError:
        raise InputError(f"{what} {path}: nested too deeply") from None
    if _depth(data, MAX_CONFIG_DEPTH) > MAX_CONFIG_DEPTH:
        raise InputError(f"{what} {path}: nested more than {MAX_CONFIG_DEPTH} levels deep")
    stack = [data]
    while stack:
        o = stack.pop()
        if isinstance(o, dict):
            stack.extend(o.values())
        elif isinstance(o, list):
            stack.extend(o)
        elif isinstance(o, float) and not math.isfinite(o):
            raise InputError(f"{what} {path}: {o!r} is not a finite number")
    return data
