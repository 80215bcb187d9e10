"""Old public names kept for one release: each call (or attribute read) warns with the new name."""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable

__all__ = ["deprecated_alias", "deprecated_attribute"]


def _warn(old: str, new: str, stacklevel: int = 3) -> None:
    warnings.warn(f"{old} is deprecated and will be removed in the next release; use {new}",
                  DeprecationWarning, stacklevel=stacklevel)


def deprecated_alias(fn: Callable, old: str, new: str) -> Callable:
    """``fn`` under its old name ``old``: calling it warns (``DeprecationWarning``) naming
    ``new``, then calls ``fn``."""

    @functools.wraps(fn)
    def alias(*args, **kwargs):
        _warn(old, new)
        return fn(*args, **kwargs)

    alias.__name__ = old.rsplit(".", 1)[-1]
    alias.__qualname__ = alias.__name__
    alias.__doc__ = f"Deprecated name of :func:`{new}` (removed in the next release)."
    return alias


def deprecated_attribute(module: str, table: dict[str, tuple[str, Callable[[], object]]],
                         stacklevel: int = 3):
    """A module ``__getattr__`` (PEP 562) for old names: ``table[old] = (new name, getter)``;
    reading ``module.old`` warns naming the new one and returns ``getter()``
    (``stacklevel``: one more for each function between the reader and this one)."""

    def __getattr__(name: str):
        if name in table:
            new, get = table[name]
            _warn(f"{module}.{name}", new, stacklevel)
            return get()
        raise AttributeError(f"module {module!r} has no attribute {name!r}")

    return __getattr__
