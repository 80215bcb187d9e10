"""The wrapper every public entry point goes through: float64 guard, argument checks, jit.

``@public(shapes={"q": (24,), "xad": (6,)}, static_argnames=("method",))`` on a function
``f(params, q, xad, ..., method=...)`` makes ``ctjax.f``:

* refuse to run in float32 (:class:`~ctjax.runtime.PrecisionError`), also when it is traced
  inside a user's own ``jax.jit`` or ``jax.vmap`` (the check runs at trace time);
* check, before anything is traced, that ``params`` is a :class:`~ctjax.params.Params` and
  that each named array has its documented shape, raising a ``ValueError`` (``TypeError`` for
  a wrong kind of object) that names the function, the argument and the expected shape.
  Functions are unbatched, so the shapes are exact (``jax.vmap`` strips the batch axis
  before the check sees it);
* run under ``jax.jit``: compiled once per input shape and static option, then a plain
  Python call costs the kernel plus dispatch.  ``f.lower(...)`` lowers it, to time a compile.
  A plain call (outside any trace) passes ``params`` packed into two arrays
  (:func:`ctjax.params.pack`, kept on the ``Params``) instead of its 27 leaves: dispatch is
  paid per array, and the single-call entry points are dispatch-bound.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable, Sequence

import jax
import numpy as np

from ctjax.params import Params, pack, unpack
from ctjax.runtime import ensure_x64

try:  # True outside every jit/vmap/grad trace (0.2 µs); without it, params go unpacked
    from jax._src.core import trace_state_clean as _outside_traces
except ImportError:  # pragma: no cover - a JAX without it
    def _outside_traces() -> bool:
        return False

__all__ = ["public", "check_shape"]

Shape = tuple[int | None, ...]


def check_shape(where: str, name: str, value, shape: Shape) -> None:
    """Raise ``ValueError`` unless ``value`` is a real array of ``shape`` (None: any length)."""
    got, dtype = getattr(value, "shape", None), getattr(value, "dtype", None)
    if type(got) is tuple and dtype is not None and len(got) == len(shape):
        # the common case (an array or a tracer), without numpy's conversions
        for s, g in zip(shape, got, strict=True):
            if s is not None and s != g:
                break
        else:
            if getattr(dtype, "kind", None) in ("f", "i", "u", "b"):
                return
    try:
        got = np.shape(value)
        dtype = getattr(value, "dtype", None)
        dtype = np.asarray(value).dtype if dtype is None else dtype
    except Exception as exc:  # ragged lists and other objects numpy cannot read as an array
        raise TypeError(f"{where}: {name} must be an array of shape {shape}, got {type(value).__name__}") from exc
    if len(got) != len(shape) or any(s is not None and s != g for s, g in zip(shape, got, strict=False)):
        want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise ValueError(f"{where}: {name} must have shape {want}, got {tuple(got)} "
                         "(functions are unbatched: jax.vmap them for a batch)")
    if not (np.issubdtype(dtype, np.floating) or np.issubdtype(dtype, np.integer) or np.issubdtype(dtype, np.bool_)):
        raise TypeError(f"{where}: {name} must be a real array, got dtype {dtype}")


def public(fn: Callable | None = None, *, shapes: dict[str, Shape] | None = None,
           static_argnames: Sequence[str] = (), jit: bool = True, params_arg: str | None = "params"):
    """Decorate a public entry point (module docstring).  ``jit=False`` keeps only the checks,
    for functions with Python-level control flow (raising on a failed solve, say)."""
    if fn is None:
        return functools.partial(public, shapes=shapes, static_argnames=static_argnames, jit=jit,
                                 params_arg=params_arg)
    shapes = dict(shapes or {})
    sig = inspect.signature(fn)
    names = list(sig.parameters)
    unknown = [n for n in [*shapes, *static_argnames] if n not in names]
    if unknown:
        raise TypeError(f"public({fn.__name__}): no argument named {unknown}")
    position = {n: i for i, n in enumerate(names)}
    defaults = {n: p.default for n, p in sig.parameters.items() if p.default is not inspect.Parameter.empty}
    target = jax.jit(fn, static_argnames=tuple(static_argnames)) if jit else fn
    where = f"ctjax.{fn.__name__}"

    def _arg(name, args, kwargs):
        i = position[name]
        if i < len(args):
            return args[i]
        return kwargs.get(name, defaults.get(name, inspect.Parameter.empty))

    def _with(name, value, args, kwargs):
        i = position[name]
        if i < len(args):
            return (*args[:i], value, *args[i + 1:]), kwargs
        return args, {**kwargs, name: value}

    packed_target = None
    if jit and params_arg is not None:
        @functools.wraps(fn)
        def from_packed(*args, **kwargs):
            args, kwargs = _with(params_arg, unpack(_arg(params_arg, args, kwargs)), args, kwargs)
            return fn(*args, **kwargs)

        packed_target = jax.jit(from_packed, static_argnames=tuple(static_argnames))

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        ensure_x64()
        if params_arg is not None:
            p = _arg(params_arg, args, kwargs)
            if p is not inspect.Parameter.empty and not isinstance(p, Params):
                raise TypeError(f"{where}: {params_arg} must be a ctjax.Params "
                                f"(ctjax.Params.paper() or Params.from_file), got {type(p).__name__}")
        for name, shape in shapes.items():
            value = _arg(name, args, kwargs)
            if value is None or value is inspect.Parameter.empty:
                continue  # optional argument left out; a missing one fails in the call itself
            check_shape(where, name, value, shape)
        if packed_target is not None and p is not inspect.Parameter.empty and _outside_traces():
            packed = pack(p)
            if packed is not None:
                args, kwargs = _with(params_arg, packed, args, kwargs)
                return packed_target(*args, **kwargs)
        return target(*args, **kwargs)

    if jit:
        wrapper.lower = target.lower
    wrapper.__wrapped__ = fn
    return wrapper
