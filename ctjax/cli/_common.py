"""Options, checks and limits shared by the sub-commands (see docs/inputs.md).

Numeric options go through one argparse type (:func:`number`, and the shorthands
:data:`finite_float`, :data:`positive_float`, :data:`positive_int` ...), so a bad
value is refused while the command line is read, with the option's name.  Vectors are
space-separated values (:func:`add_vector`, ``nargs``); the older comma-separated
spelling still works, with a deprecation warning.  Runs that would need more than
the limits below are refused up front, with the number they would need.
"""

from __future__ import annotations

import argparse
import math
import threading
from pathlib import Path

from ctjax.io import InputError, read_json, read_toml
from ctjax.params import Params, ParamsError

# Limits on one command's work, checked before anything is compiled or allocated.
MAX_STEPS = 10**7  # integrator steps of one simulation or optimisation horizon
MAX_ROWS = 10**7  # rows of one generated table (paper-path)
MAX_MEMORY_BYTES = 4 * 2**30  # estimated arrays of one run (4 GiB)
MAX_GRID_NODES = 2 * 10**6  # workspace grid nodes times orientations
MAX_FRAMES = 10**5  # frames of one animation
MAX_DPI = 1200  # resolution of a figure


def number(kind: type = float, *, low: float | None = None, high: float | None = None,
           low_open: bool = False, name: str = "") -> type:
    """An argparse ``type``: a finite ``kind`` (float or int) in ``[low, high]``
    (``(low, high]`` with ``low_open``); the message says what is expected."""

    def convert(text: str):
        what = "an integer" if kind is int else "a finite number"
        try:
            v = kind(text)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
        if kind is float and not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}")
        if low is not None and (v <= low if low_open else v < low):
            rel = ">" if low_open else ">="
            raise argparse.ArgumentTypeError(f"{text!r}: must be {rel} {low:g}")
        if high is not None and v > high:
            raise argparse.ArgumentTypeError(f"{text!r}: must be <= {high:g}")
        return v

    convert.__name__ = name or ("int" if kind is int else "float")
    return convert


finite_float = number(float, name="finite_float")
positive_float = number(float, low=0.0, low_open=True, name="positive_float")
nonnegative_float = number(float, low=0.0, name="nonnegative_float")
positive_int = number(int, low=1, name="positive_int")


# --------------------------------------------------------------- deprecations
def note_deprecated(namespace: argparse.Namespace, message: str) -> None:
    """Record a deprecation; ``ctjax`` prints each as ``ctjax CMD: warning: ...``."""
    notes = getattr(namespace, "_deprecations", None)
    if notes is None:
        notes = []
        namespace._deprecations = notes
    if message not in notes:
        notes.append(message)


class _DeprecatedAlias(argparse.Action):
    def __init__(self, option_strings, dest, use: str = "", **kwargs):
        self.use = use
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, values)
        note_deprecated(namespace, f"{option_string} is deprecated; use {self.use}")


def add_alias(p: argparse.ArgumentParser, old: str, new: str, dest: str, **kwargs) -> None:
    """The old spelling ``old`` of option ``new`` (same ``dest``): works, warns, hidden from help."""
    p.add_argument(old, dest=dest, action=_DeprecatedAlias, use=new, default=argparse.SUPPRESS,
                   help=argparse.SUPPRESS, **kwargs)


def add_vector(p: argparse.ArgumentParser, option: str, names: tuple[str, ...], *,
               default=None, help: str = "", kind=finite_float, **kwargs) -> None:
    """A vector option: ``option V1 V2 ...`` (``len(names)`` space-separated values).

    Negative values need no ``=`` (no ctjax option looks like a negative number).  The
    older comma-separated spelling (``option=V1,V2``) is rewritten by the command line
    before parsing, with a deprecation warning (see :func:`expand_commas`).
    """
    p.add_argument(option, nargs=len(names), type=kind, metavar=names, default=default,
                   help=help, **kwargs)
    vectors = getattr(p, "_ctjax_vectors", None)
    if vectors is None:
        vectors = {}
        p._ctjax_vectors = vectors
    vectors[option] = len(names)


def expand_commas(argv: list[str], vectors: dict[str, int]) -> tuple[list[str], list[str]]:
    """Rewrite ``--opt=a,b`` and ``--opt a,b`` of vector options into ``--opt a b``.

    Returns the new argument list and one deprecation message per option rewritten.
    """
    out: list[str] = []
    notes: list[str] = []
    i = 0
    while i < len(argv):
        tok = argv[i]
        if tok == "--":
            out.extend(argv[i:])
            break
        opt, eq, val = tok.partition("=")
        if opt in vectors and eq and "," in val:
            out += [opt, *val.split(",")]
            notes.append(f"comma-separated {opt} is deprecated; use {opt} with "
                         f"{vectors[opt]} space-separated values")
        elif tok in vectors and i + 1 < len(argv) and "," in argv[i + 1]:
            out += [tok, *argv[i + 1].split(",")]
            notes.append(f"comma-separated {tok} is deprecated; use {tok} with "
                         f"{vectors[tok]} space-separated values")
            i += 1
        else:
            out.append(tok)
        i += 1
    return out, notes


# ------------------------------------------------------------ common options
def add_params_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--params", metavar="P", type=Path, default=None,
        help="JSON or TOML file overriding any subset of the parameters "
        "(names of docs/conventions.md, SI units); the paper's robot when omitted",
    )


def load_params(path: Path | None) -> Params:
    """The paper's parameters, or those of the file ``path`` read strictly (every error
    names the file: encoding, syntax with line and column, duplicate keys, depth, size)."""
    if path is None:
        return Params.paper()
    suffix = Path(path).suffix.lower()
    if suffix == ".json":
        data = read_json(path, "--params")
    elif suffix == ".toml":
        data = read_toml(path, "--params")
    else:
        raise InputError(f"--params {path}: unknown format {suffix!r} (use .json or .toml)")
    if not isinstance(data, dict):
        raise InputError(f"--params {path}: must hold a table of parameter names")
    try:
        return Params.from_file(path)
    except ParamsError:
        raise
    except (TypeError, ValueError, OverflowError, KeyError, IndexError) as exc:
        raise ParamsError(f"parameter file {str(path)!r}: {exc}") from None


def check_steps(what: str, duration: float, dt: float, option: str = "--dt",
                bytes_per_step: int = 0) -> int:
    """Number of fixed steps ``ceil(duration / dt)``; refuse more than :data:`MAX_STEPS`
    (or more than :data:`MAX_MEMORY_BYTES` of ``bytes_per_step``), naming ``option``."""
    steps = duration / dt
    if not math.isfinite(steps) or steps > MAX_STEPS:
        raise ValueError(f"{option} {dt:g}: {what} of {duration:g} s would take {steps:.4g} steps, "
                         f"more than the limit of {MAX_STEPS:g} (ctjax.cli._common.MAX_STEPS); "
                         f"use a larger {option}")
    n = max(1, int(math.ceil(steps - 1e-9)))
    if bytes_per_step and n * bytes_per_step > MAX_MEMORY_BYTES:
        raise ValueError(f"{option} {dt:g}: {what} would need about {n * bytes_per_step / 2**30:.3g} "
                         f"GiB for {n} steps, more than the limit of {MAX_MEMORY_BYTES / 2**30:g} GiB")
    return n


# ------------------------------------------------------------ background work
class Background:
    """``fn(*args)`` running in a thread: a command compiles the programs it needs later
    (``Stored.prepare``) while it works on something else.  :meth:`wait` joins it; a failure
    there is dropped, since the later call compiles for itself and reports.  The thread is
    not a daemon (interpreter shutdown under a running XLA compile is not safe); the command
    ends its process with ``os._exit`` (:func:`ctjax.cli.entry`), so an error or Ctrl-C does
    not wait for the compile to finish."""

    def __init__(self, fn, *args):
        self._thread = threading.Thread(target=self._run, args=(fn, *args), name="ctjax-prepare")
        self._thread.start()

    @staticmethod
    def _run(fn, *args):
        try:
            fn(*args)
        except Exception:  # noqa: BLE001 - the real call reports it
            pass

    def wait(self) -> None:
        self._thread.join()
