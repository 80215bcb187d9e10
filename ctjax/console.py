"""What a long computation tells its user on stderr: progress bars, compile notices, timings.

* :func:`progress` is a progress bar with rate and ETA.  In a terminal it is a tqdm bar; in a
  log file (stderr not a terminal) it writes whole lines, at most one every
  ``LOG_INTERVAL_S`` seconds plus the last, so logs stay readable.
* :func:`compile_notices` says so on stderr whenever XLA has been compiling one program for
  more than ``NOTICE_AFTER_S`` seconds: what is compiling, and that the next run reuses it
  from the on-disk cache (:func:`ctjax.configure`).  It listens to JAX's own compile log
  (``jax_log_compiles``) and monitoring events; nothing is printed for programs that load
  from the cache or compile quickly.
* With ``CTJAX_TIMINGS=1`` in the environment, :func:`compile_notices` prints at its end how the
  process's time went to JAX: tracing, lowering, XLA compiles, cache loads.  The command-line
  latency benchmark (``benchmarks/cli_latency.py``) reads that line.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import sys
import threading
import time
from collections.abc import Iterator

import jax

__all__ = ["progress", "Progress", "compile_notices", "NOTICE_AFTER_S", "LOG_INTERVAL_S"]

NOTICE_AFTER_S = 2.0   # a compile longer than this is announced
LOG_INTERVAL_S = 10.0  # at most one progress line per this many seconds in a log file


def _is_terminal(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


class Progress:
    """A progress bar; ``update(n)`` after each unit of work, ``close()`` at the end."""

    def __init__(self, total: int, desc: str, unit: str = "it", *, enabled: bool = True, stream=None):
        self.total, self.desc, self.unit = int(total), desc, unit
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled
        self.n = 0
        self._t0 = time.perf_counter()
        self._last = -float("inf")
        self._bar = None
        if enabled and _is_terminal(self.stream):
            from tqdm import tqdm

            self._bar = tqdm(total=self.total, desc=desc, unit=unit, file=self.stream, dynamic_ncols=True)

    def update(self, n: int = 1) -> None:
        self.n += n
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.update(n)
            return
        now = time.perf_counter()
        if now - self._last >= LOG_INTERVAL_S or self.n >= self.total:
            self._last = now
            self.stream.write(self._line(now) + "\n")
            self.stream.flush()

    def _line(self, now: float) -> str:
        elapsed = now - self._t0
        rate = self.n / elapsed if elapsed > 0 else float("nan")
        pct = 100.0 * self.n / self.total if self.total else 100.0
        eta = (self.total - self.n) / rate if rate > 0 else float("nan")
        eta_s = "done" if self.n >= self.total else f"ETA {eta:.0f} s"
        return (f"{self.desc}: {self.n}/{self.total} {self.unit} ({pct:.0f} %), "
                f"{rate:.3g} {self.unit}/s, {elapsed:.0f} s elapsed, {eta_s}")

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def progress(total: int, desc: str, unit: str = "it", *, enabled: bool = True) -> Progress:
    """A :class:`Progress` on stderr (a context manager)."""
    return Progress(total, desc, unit, enabled=enabled)


# ------------------------------------------------------------------ compile notices
_COMPILING = re.compile(r"Compiling (\S+)")
_EVENTS = {
    "/jax/core/compile/jaxpr_trace_duration": "trace",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
    "/jax/core/compile/backend_compile_duration": "xla",
    "/jax/compilation_cache/cache_retrieval_time_sec": "cache_load",
}


class _Watch(logging.Handler):
    """Notices compile starts in JAX's log and compile ends in its monitoring events."""

    def __init__(self, who: str, cache: str | None):
        super().__init__(level=logging.DEBUG)
        self.who, self.cache = who, cache
        self._mu = threading.Lock()
        self.current: tuple[str, float] | None = None
        self.announced = False
        self.totals = dict.fromkeys(["trace", "lower", "xla", "cache_load"], 0.0)
        self.counts = {"xla": 0, "cache_hits": 0}
        self.stop = threading.Event()

    def emit(self, record: logging.LogRecord) -> None:
        m = _COMPILING.search(record.getMessage())
        if m:
            with self._mu:
                name = re.sub(r"^jit[_(](.*?)\)?$", r"\1", m.group(1))
                self.current, self.announced = (name, time.perf_counter()), False

    def duration(self, event: str, secs: float, **_kw) -> None:
        key = _EVENTS.get(event)
        if key is None:
            return
        with self._mu:
            self.totals[key] += secs
            if key in ("xla", "cache_load"):
                self.counts["xla" if key == "xla" else "cache_hits"] += 1
                if self.announced and self.current is not None:
                    name, t0 = self.current
                    sys.stderr.write(f"{self.who}: compiled {name} in {time.perf_counter() - t0:.0f} s\n")
                self.current, self.announced = None, False

    def watch(self) -> None:
        while not self.stop.wait(0.25):
            with self._mu:
                if self.current is None or self.announced:
                    continue
                name, t0 = self.current
                if time.perf_counter() - t0 < NOTICE_AFTER_S:
                    continue
                self.announced = True
            where = f"; the next run loads it from {self.cache}" if self.cache else " (compilation cache off)"
            sys.stderr.write(f"{self.who}: compiling {name}, once per input shape{where}\n")
            sys.stderr.flush()

    def summary(self) -> str:
        t = self.totals
        return (f"{self.who}: timings: trace {t['trace']:.2f} s, lower {t['lower']:.2f} s, "
                f"xla {t['xla']:.2f} s ({self.counts['xla']} compiles), cache loads {t['cache_load']:.2f} s "
                f"({self.counts['cache_hits']} hits)")


_LOGGERS = ("jax._src.interpreters.pxla", "jax._src.dispatch", "jax._src.compiler")


@contextlib.contextmanager
def compile_notices(who: str, *, enabled: bool = True) -> Iterator[None]:
    """Announce long XLA compiles on stderr while the block runs (module docstring)."""
    if not enabled:
        yield
        return
    cache = jax.config.jax_compilation_cache_dir
    watch = _Watch(who, cache)
    loggers = [logging.getLogger(name) for name in _LOGGERS]
    saved = [(lg.level, lg.propagate) for lg in loggers]
    for lg in loggers:
        lg.addHandler(watch)
        lg.setLevel(logging.WARNING)
        lg.propagate = False  # JAX's compile log is for this handler, not for the user's stderr
    old_log = jax.config.jax_log_compiles
    jax.config.update("jax_log_compiles", True)
    jax.monitoring.register_event_duration_secs_listener(watch.duration)
    thread = threading.Thread(target=watch.watch, name="ctjax-compile-notices", daemon=True)
    thread.start()
    try:
        yield
    finally:
        watch.stop.set()
        if os.environ.get("CTJAX_TIMINGS", "") not in ("", "0"):
            sys.stderr.write(watch.summary() + "\n")
        jax.config.update("jax_log_compiles", old_log)
        for lg, (level, prop) in zip(loggers, saved, strict=True):
            lg.removeHandler(watch)
            lg.setLevel(level)
            lg.propagate = prop
        with contextlib.suppress(Exception):  # absent or private in some JAX versions
            jax.monitoring.unregister_event_duration_listener(watch.duration)
