"""Traced programs kept on disk between processes (``jax.export``), beside XLA's compilation cache.

XLA's persistent compilation cache (:func:`ctjax.configure`) saves the XLA compile, but a new
process still traces each program in Python (and lowers it to StableHLO) before it can look it up,
and for ctjax's large programs (the solver, the rollouts) that is most of a warm run.
:func:`stored` wraps a function as ``jax.jit`` does; while the store is on (``ctjax.configure()``
with its cache), the first call for each key and input shapes exports the traced program
(``jax.export``) to ``<cache folder>/programs/``, and later processes load it instead of tracing.

A program's file name is a hash of everything its trace depends on: the program's name and static
key, the input tree, shapes and dtypes, the ctjax source (every ``.py`` file of the package), the
versions of jax and jaxlib, x64, and the platform.  A file that cannot be read is deleted and the
program traced again, so a stale or damaged entry costs a trace, never a wrong answer; files are
written whole (to a temporary name, then renamed).  The folder holds at most :data:`MAX_BYTES`:
a load marks its file as used (its modification time), and each new file removes the least
recently used others beyond that (each change of the ctjax source leaves a set of files that no
process of the new source reads).

The plain ``jax.jit`` runs instead whenever storing could be wrong or is not possible: under
another transformation (an argument is a tracer), with a static key whose ``repr`` is not stable
(a function, an object printed with its address), with several devices or processes, for outputs
other than arrays in (named) tuples, lists and dicts, and where ``jax.export`` refuses the program
(host callbacks).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import inspect
import json
import os
import struct
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ctjax.io import OutputError, atomic_path

__all__ = ["stored", "store_dir", "set_store_dir", "prune", "MAX_BYTES"]

_MAGIC = b"ctjax-program-1\n"
#: The most bytes of exported programs the store keeps (least recently used removed first); one
#: source's programs for the whole test suite take about 20 MB.
MAX_BYTES = 512 * 2**20
_DIR: Path | None = None
_SOURCE_HASH: str | None = None
_JIT = object()  # memo marker: this key runs the plain jit


def set_store_dir(folder: str | os.PathLike | None) -> None:
    """Keep exported programs in ``folder`` (None: off).  :func:`ctjax.configure` calls it with
    ``<cache folder>/programs``."""
    global _DIR
    _DIR = None if folder is None else Path(folder)


def store_dir() -> Path | None:
    """The folder of exported programs, or None when the store is off."""
    return _DIR


def _source_hash() -> str:
    """sha256 of the ctjax package's Python source (paths and contents), computed once."""
    global _SOURCE_HASH
    if _SOURCE_HASH is None:
        root = Path(__file__).resolve().parent
        h = hashlib.sha256()
        for f in sorted(root.rglob("*.py")):
            h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes() + b"\0")
        _SOURCE_HASH = h.hexdigest()
    return _SOURCE_HASH


def _environment() -> dict:
    import jaxlib

    return {"jax": jax.__version__, "jaxlib": jaxlib.__version__, "x64": bool(jax.config.jax_enable_x64),
            "platform": jax.devices()[0].platform, "source": _source_hash()}


# ------------------------------------------------------------------ output structure
def _spec(obj) -> Any:
    """A JSON description of an output pytree (containers and leaf positions), or raise
    TypeError for a container it cannot describe."""
    if isinstance(obj, tuple) and hasattr(obj, "_fields"):
        cls = type(obj)
        return {"nt": f"{cls.__module__}:{cls.__qualname__}", "c": [_spec(v) for v in obj]}
    if isinstance(obj, tuple | list):
        return {"t" if isinstance(obj, tuple) else "l": [_spec(v) for v in obj]}
    if isinstance(obj, dict):
        if not all(isinstance(k, str) for k in obj):
            raise TypeError("dict output with non-string keys")
        return {"d": {k: _spec(obj[k]) for k in sorted(obj)}}
    if obj is None:
        return {"n": 0}
    if isinstance(obj, jax.Array | jax.core.Tracer | np.ndarray | np.generic | float | int | bool):
        return {"a": 0}
    raise TypeError(f"output of type {type(obj).__name__}")


def _build(spec, leaves) -> Any:
    """The output pytree from its :func:`_spec` and an iterator over its leaves."""
    if "a" in spec:
        return next(leaves)
    if "n" in spec:
        return None
    if "t" in spec:
        return tuple(_build(s, leaves) for s in spec["t"])
    if "l" in spec:
        return [_build(s, leaves) for s in spec["l"]]
    if "d" in spec:
        return {k: _build(s, leaves) for k, s in spec["d"].items()}
    module, name = spec["nt"].split(":")
    if not module.startswith("ctjax"):
        raise ValueError(f"output class {spec['nt']} is not ctjax's")
    cls = importlib.import_module(module)
    for part in name.split("."):
        cls = getattr(cls, part)
    return cls(*(_build(s, leaves) for s in spec["c"]))


def _arrays(leaves) -> list:
    """Python and numpy scalars as 0-d arrays (strongly typed, as the stored program's inputs),
    and JAX arrays as numpy arrays: an array an earlier program returned carries its device
    placement into the lowered program, so the same call would lower (and compile) to a second
    program, depending on where its inputs came from."""
    host = lambda x: isinstance(x, float | int | bool | np.generic) or (  # noqa: E731
        isinstance(x, jax.Array) and not isinstance(x, jax.core.Tracer))
    return [np.asarray(x) if host(x) else x for x in leaves]


# ------------------------------------------------------------------ files
def _write(path: Path, header: dict, blob: bytes) -> None:
    head = json.dumps(header, sort_keys=True).encode()
    with atomic_path(path) as tmp:  # whole or absent
        tmp.write_bytes(_MAGIC + struct.pack("<Q", len(head)) + head + blob)


def _read(path: Path) -> tuple[dict, bytes]:
    data = path.read_bytes()
    if not data.startswith(_MAGIC):
        raise ValueError("not a ctjax program file")
    n = struct.unpack("<Q", data[len(_MAGIC):len(_MAGIC) + 8])[0]
    start = len(_MAGIC) + 8
    header = json.loads(data[start:start + n])
    return header, data[start + n:]


class _Entry:
    """One exported program, compiled in this process on its first call."""

    def __init__(self, name: str, exported, out_spec):
        self.out_spec = out_spec
        call = exported.call

        def program(*leaves):
            return call(*leaves)

        program.__name__ = program.__qualname__ = name  # what the compile notices name
        self.jitted = jax.jit(program)

    def __call__(self, leaves):
        return _build(self.out_spec, iter(self.jitted(*leaves)))


# ------------------------------------------------------------------ the wrapper
class Stored:
    """``jax.jit(fn, static_argnums=...)`` whose traced programs persist (module docstring).

    ``name`` and ``key`` (a value with a stable ``repr``: what ``fn`` closes over that changes
    its program) identify the program across processes.  ``lower``, ``trace`` and the other
    attributes of the underlying ``jax.jit`` object are passed through.
    """

    def __init__(self, fn: Callable, name: str, key: Any = (), static_argnums: Sequence[int] = ()):
        self._fn, self._name, self._key = fn, name, key
        self._static = tuple(static_argnums)
        self._jit = jax.jit(fn, static_argnums=self._static)
        self._sig = inspect.signature(fn)
        self._memo: dict = {}
        self.__doc__ = fn.__doc__
        self.__wrapped__ = fn

    def __getattr__(self, attr):
        return getattr(self._jit, attr)

    def _split(self, args):
        static = tuple(args[i] for i in self._static)
        dynamic = tuple(a for i, a in enumerate(args) if i not in self._static)
        return static, dynamic

    def _merge(self, static, dynamic):
        it_s, it_d = iter(static), iter(dynamic)
        n = len(static) + len(dynamic)
        return [next(it_s) if i in self._static else next(it_d) for i in range(n)]

    def entry(self, *args):
        """``(call, leaves)`` for these arguments: ``call(leaves)`` runs the stored program, or
        ``(None, None)`` when this call runs the plain jit."""
        if _DIR is None or len(args) != len(self._sig.parameters):  # defaults: left to the plain jit
            return None, None
        static, dynamic = self._split(args)
        leaves, tree = jax.tree.flatten(dynamic)
        if any(isinstance(x, jax.core.Tracer) for x in leaves):
            return None, None
        key_repr = repr((self._key, static))
        if " at 0x" in key_repr or jax.device_count() != 1 or jax.process_count() != 1:
            return None, None
        leaves = _arrays(leaves)
        avals = tuple((tuple(np.shape(x)), str(getattr(x, "dtype", None) or np.asarray(x).dtype)) for x in leaves)
        memo_key = (key_repr, tree, avals)
        found = self._memo.get(memo_key)
        if found is None:
            found = self._memo[memo_key] = self._load_or_export(key_repr, static, tree, avals, leaves)
        return (None, None) if found is _JIT else (found, leaves)

    def __call__(self, *args):
        call, leaves = self.entry(*args)
        if call is None:
            return self._jit(*args)
        return call(leaves)

    def prepare(self, *args) -> None:
        """Compile (or load from the caches) the program for these arguments without running
        it: a later call with arguments of the same shapes runs at once.  Safe in a
        background thread while this process works on something else."""
        call, leaves = self.entry(*args)
        if call is None:
            self._jit.lower(*args).compile()
        else:
            call.jitted.lower(*leaves).compile()

    def aot(self, *args) -> tuple[Callable, float, float, float]:
        """Compile ahead of time for these arguments: ``(run, trace_s, lower_s, xla_s)``, where
        ``run(*dynamic_args)`` (the non-static arguments, shaped as these) runs the compiled
        program, and the seconds are those of tracing (or loading the stored program),
        lowering and XLA's compile (or its cache's load)."""
        t0 = time.perf_counter()
        call, leaves = self.entry(*args)
        if call is None:
            traced = self._jit.trace(*args)
            t1 = time.perf_counter()
            lowered = traced.lower()
            t2 = time.perf_counter()
            compiled = lowered.compile()
            t3 = time.perf_counter()
            return compiled, t1 - t0, t2 - t1, t3 - t2
        t1 = time.perf_counter()
        lowered = call.jitted.lower(*leaves)
        t2 = time.perf_counter()
        compiled = lowered.compile()
        t3 = time.perf_counter()

        def run(*dynamic):
            return _build(call.out_spec, iter(compiled(*_arrays(jax.tree.leaves(dynamic)))))

        return run, t1 - t0, t2 - t1, t3 - t2

    def _file(self, key_repr, tree, avals) -> tuple[Path, dict]:
        material = {"name": self._name, "key": key_repr, "tree": str(tree), "avals": avals, **_environment()}
        digest = hashlib.sha256(json.dumps(material, sort_keys=True).encode()).hexdigest()[:32]
        return _DIR / f"{self._name}-{digest}.jaxexport", material

    def _load_or_export(self, key_repr, static, tree, avals, leaves):
        path, material = self._file(key_repr, tree, avals)
        if path.exists():
            try:
                header, blob = _read(path)
                if header.get("material") != json.loads(json.dumps(material)):
                    raise ValueError("key mismatch")
                entry = _Entry(self._name, jax.export.deserialize(bytearray(blob)), header["out"])
                with contextlib.suppress(OSError):  # used now (a read-only store: no matter)
                    os.utime(path)
                return entry
            except Exception:  # damaged, truncated, or from elsewhere: trace again
                with contextlib.suppress(OSError):
                    path.unlink()
        box = {}

        def flat(*lv):
            out = self._fn(*self._merge(static, jax.tree.unflatten(tree, lv)))
            box["spec"] = _spec(out)
            return jax.tree.leaves(out)

        flat.__name__ = flat.__qualname__ = self._name
        try:
            exported = jax.export.export(jax.jit(flat))(*leaves)
            blob = exported.serialize()
        except Exception:  # export refuses it (or the call itself fails: the plain jit says why)
            return _JIT
        with contextlib.suppress(OSError, OutputError):  # a read-only cache: this process still uses it
            _write(path, {"material": material, "out": box["spec"]}, bytes(blob))
            prune(path.parent, keep=path)
        return _Entry(self._name, exported, box["spec"])


def prune(folder: Path, max_bytes: int | None = None, keep: Path | None = None) -> list[Path]:
    """Remove the least recently used program files of ``folder`` until the rest take at most
    ``max_bytes`` (default :data:`MAX_BYTES`), never ``keep``; returns the removed paths.  A file
    another process removes or is writing at the same time is skipped."""
    limit = MAX_BYTES if max_bytes is None else max_bytes
    files = []
    for f in folder.glob("*.jaxexport"):
        with contextlib.suppress(OSError):
            st = f.stat()
            files.append((st.st_mtime, st.st_size, f))
    total = sum(size for _, size, _ in files)
    removed = []
    for _, size, f in sorted(files, key=lambda e: e[0]):
        if total <= limit:
            break
        if keep is not None and f == keep:
            continue
        with contextlib.suppress(OSError):
            f.unlink()
            removed.append(f)
            total -= size
    return removed


def stored(fn: Callable | None = None, *, name: str | None = None, key: Any = (),
           static_argnums: Sequence[int] = ()) -> Stored:
    """Wrap ``fn`` as :class:`Stored` (also as a decorator: ``@stored(name=..., static_argnums=...)``)."""
    if fn is None:
        return lambda f: stored(f, name=name, key=key, static_argnums=static_argnums)
    return Stored(fn, name or fn.__name__, key, static_argnums)
