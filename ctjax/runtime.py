"""Runtime policy: float64 always; the compilation cache and the XLA settings, on request.

Importing ctjax does one thing to the process's JAX: it switches on ``jax_enable_x64``,
because closed-loop dynamics needs float64 (Newton tolerances of 1e-12, round-off agreement
between two formulations).  Every public entry point calls :func:`ensure_x64`, so a user who
turns 64-bit mode off again gets a :class:`PrecisionError`, never silent float32 results.

Everything else is opt-in, through one call that ctjax's own entry points (the ``ctjax``
command, the experiments, the benchmarks, the tests) make first, and that a user's script
makes in one line::

    import ctjax
    ctjax.configure()          # before the first JAX computation

:func:`configure` does three things (each can be turned off by its argument):

* **Compiled programs persist on disk** (``cache=True``): JAX's persistent compilation cache,
  in ``$CTJAX_CACHE_DIR``, else ``$XDG_CACHE_HOME/ctjax``, else ``~/.cache/ctjax``;
  ``CTJAX_CACHE_DIR=off`` turns it off.  JAX keys each entry by the program, the jax and
  jaxlib versions and the compile options, so a changed program or version compiles anew.
  Beside it, ``programs/`` keeps ctjax's large traced programs (``jax.export``), so that a
  new process loads them instead of tracing them again (:mod:`ctjax.program_store`).
* **One XLA intra-op thread** (``single_thread=True``, ``PJRT_NPROC=1``).  jaxlib's CPU
  LAPACK kernels (the LU behind ``jnp.linalg.solve``, the SVD) split a large batch across
  XLA's intra-op thread pool and block the calling pool thread until the pieces finish; when
  every pool thread blocks that way at once, the jitted call never returns
  (``docs/known-issues.md`` has the measurements).  With one thread the kernels run the batch
  inline.  Parallelism across cores then comes from several CPU devices
  (``jax_num_cpu_devices`` and ``ctjax.simulate(..., mesh=...)``).
* **XLA:CPU's classic emitters** (``classic_emitters=True``,
  ``--xla_cpu_use_fusion_emitters=false``): ctjax's programs are thousands of small scalar
  fusions, which the MLIR fusion emitters compile about twice as slowly for the same run
  time (``docs/performance.md``).

A setting the user made already (``PJRT_NPROC`` in the environment, the flag in
``XLA_FLAGS``) is kept.  The thread count and flags are read when JAX creates its CPU client,
so :func:`configure` warns when it comes after the first computation.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import jax

from ctjax import program_store

jax.config.update("jax_enable_x64", True)

__all__ = ["PrecisionError", "RuntimeThreadsWarning", "ensure_x64", "configure", "cache_dir",
           "enable_compilation_cache", "backend_started"]

CACHE_ENV = "CTJAX_CACHE_DIR"
_FUSION_FLAG = "--xla_cpu_use_fusion_emitters"
# Programs that compile faster than this are not worth a disk entry (JAX's default is 1 s;
# ctjax's small programs still cost a few hundred ms each, many times per command).
MIN_COMPILE_S = 0.2


class PrecisionError(RuntimeError):
    """Raised when JAX's 64-bit mode has been switched off after importing ctjax."""


class RuntimeThreadsWarning(RuntimeWarning):
    """JAX's CPU client was created before :func:`configure` could set its threads and flags."""


def ensure_x64() -> None:
    """Raise :class:`PrecisionError` unless ``jax_enable_x64`` is on."""
    if not jax.config.jax_enable_x64:
        raise PrecisionError(
            "ctjax needs float64: jax_enable_x64 was switched off after importing ctjax. "
            "Remove the jax.config.update('jax_enable_x64', False) call (or the "
            "JAX_ENABLE_X64=0 setting)."
        )


def backend_started() -> bool:
    """Whether JAX has created its backends (after which thread and device counts are fixed)."""
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except Exception:  # a JAX without this private helper: nothing to check
        return False


def cache_dir() -> Path | None:
    """The compilation cache folder that :func:`configure` uses, or None when turned off."""
    env = os.environ.get(CACHE_ENV, "").strip()
    if env.lower() in ("off", "0", "no", "false", "none"):
        return None
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME", "").strip() or str(Path.home() / ".cache")
    return Path(base).expanduser() / "ctjax"


def enable_compilation_cache(path: str | os.PathLike | None = None) -> Path | None:
    """Keep compiled XLA programs in ``path`` (default :func:`cache_dir`); return the folder.

    Returns None, changing nothing, when the cache is turned off (``CTJAX_CACHE_DIR=off``)
    or the folder cannot be created (a read-only home: ctjax then just compiles).
    """
    folder = Path(path).expanduser() if path is not None else cache_dir()
    if folder is None:
        return None
    try:
        folder.mkdir(parents=True, exist_ok=True)
        if not os.access(folder, os.W_OK):
            raise PermissionError(folder)
    except OSError as exc:
        warnings.warn(f"compilation cache disabled: cannot write {folder} ({exc})", RuntimeWarning, stacklevel=2)
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_S)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    program_store.set_store_dir(folder / "programs")  # traced programs too (ctjax/program_store.py)
    return folder


def configure(*, cache: bool = True, single_thread: bool = True, classic_emitters: bool = True) -> Path | None:
    """Apply ctjax's runtime policy (module docstring); return the cache folder or None.

    Call it once, before the first JAX computation; later calls change only the cache.
    """
    if not (single_thread or classic_emitters):
        pass
    elif not backend_started():
        if single_thread:
            os.environ.setdefault("PJRT_NPROC", "1")
        if classic_emitters and _FUSION_FLAG not in os.environ.get("XLA_FLAGS", ""):
            os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + f" {_FUSION_FLAG}=false").strip()
    elif not ((not single_thread or os.environ.get("PJRT_NPROC") == "1")
              and (not classic_emitters or _FUSION_FLAG in os.environ.get("XLA_FLAGS", ""))):
        # too late, and not already in effect (an earlier call or the user's environment set
        # them before the backend started: then a later call, such as the command line run in
        # a configured process, has nothing to say)
        warnings.warn(
            "ctjax.configure() came after JAX started its CPU backend, so the one-thread setting "
            "(PJRT_NPROC=1) and XLA flags no longer apply to this process; call it before the first "
            "JAX computation, or set PJRT_NPROC=1 in the environment.",
            RuntimeThreadsWarning,
            stacklevel=2,
        )
    return enable_compilation_cache() if cache else None
