"""The ``ctjax`` command line.

Each sub-command lives in its own module of this package and defines ``COMMAND`` (its
name), ``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``.  Modules
are discovered, so adding a command means adding a file.  Errors that a user can fix
(bad option, input file, output path or parameters, unreachable pose) print one line
``ctjax CMD: error: ...`` and exit 2; SIGINT / SIGTERM / SIGHUP remove the temporary
files of writes in progress and exit 130 / 143 / 129.  Every command has ``--quiet`` (nothing on
stdout; warnings and errors still on stderr).  The conventions are in docs/inputs.md.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import pkgutil
import re
import signal
import sys
import warnings
from typing import NoReturn

from ctjax import console, runtime
from ctjax._version import __version__
from ctjax.cli._common import expand_commas
from ctjax.io import InputError, OutputError, remove_temporaries
from ctjax.kinematics import KinematicsError
from ctjax.params import ParamsError

USER_ERRORS = (InputError, OutputError, ParamsError, KinematicsError, FileNotFoundError, ValueError)


# A value that starts with "-" is a number, not an option, when it matches this (argparse's
# own pattern misses exponents, "-1e-3", and "-inf"); no ctjax option looks like one.
_NEGATIVE_NUMBER = re.compile(r"^-(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?$|^-(?:inf|infinity|nan)$",
                              re.IGNORECASE)


class _Terminated(BaseException):
    """Raised by the SIGTERM handler, so that pending writes clean up on the way out."""


def _commands():
    mods = []
    for info in pkgutil.iter_modules(__path__):
        if info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"{__name__}.{info.name}")
        if hasattr(mod, "COMMAND"):
            mods.append(mod)
    return sorted(mods, key=lambda m: m.COMMAND)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ctjax",
        description="Differentiable kinematics and dynamics of the CT-3RPRS parallel robot "
        "(SI units throughout; conventions of docs/conventions.md; command-line "
        "conventions, refusals and output guarantees in docs/inputs.md).",
    )
    parser.add_argument("--version", action="version", version=f"ctjax {__version__}")
    parser._ctjax_vectors = {}
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for mod in _commands():
        p = sub.add_parser(mod.COMMAND, help=mod.HELP, description=mod.__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        p._negative_number_matcher = _NEGATIVE_NUMBER
        mod.add_arguments(p)
        if "--quiet" not in p._option_string_actions:
            p.add_argument("--quiet", action="store_true",
                           help="print nothing on stdout (warnings and errors still go to stderr)")
        p.set_defaults(_run=mod.run)
        parser._ctjax_vectors[mod.COMMAND] = getattr(p, "_ctjax_vectors", {})
    return parser


def _vectors_of(parser: argparse.ArgumentParser, argv: list[str]) -> dict[str, int]:
    for tok in argv:
        if tok in parser._ctjax_vectors:
            return parser._ctjax_vectors[tok]
    return {}


def _on_sigterm(signum, frame):
    raise _Terminated(signum)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    argv, notes = expand_commas(argv, _vectors_of(parser, argv))
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        if exc.code == 2:  # argparse has printed usage and "ctjax CMD: error: ..."
            return 2
        raise
    cmd = args.command
    for note in notes + getattr(args, "_deprecations", []):
        print(f"ctjax {cmd}: warning: {note}", file=sys.stderr)
    runtime.configure()  # compiled programs cached on disk, one XLA thread (ctjax/runtime.py)
    # Warnings are for the user here: one line each, without source excerpts.
    old_format = warnings.formatwarning
    warnings.formatwarning = lambda msg, cat, *_a, **_k: f"ctjax {cmd}: warning: {msg}\n"
    old_handlers = {}
    with contextlib.suppress(ValueError):  # not the main thread: no handlers
        for sig in (signal.SIGTERM, signal.SIGHUP):
            old_handlers[sig] = signal.signal(sig, _on_sigterm)
    try:
        with warnings.catch_warnings(), contextlib.ExitStack() as stack:
            # each warning (a user's implausible inertia, say) once, briefly
            warnings.simplefilter("once")
            if getattr(args, "quiet", False):
                devnull = stack.enter_context(open(os.devnull, "w"))
                stack.enter_context(contextlib.redirect_stdout(devnull))
            stack.enter_context(console.compile_notices(f"ctjax {cmd}", enabled=not getattr(args, "quiet", False)))
            return int(args._run(args) or 0)
    except USER_ERRORS as exc:
        print(f"ctjax {cmd}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # e.g. the disk filled up while writing
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"ctjax {cmd}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        remove_temporaries()
        print(f"ctjax {cmd}: interrupted (unfinished output files removed)", file=sys.stderr)
        return 130
    except _Terminated as exc:
        remove_temporaries()
        print(f"ctjax {cmd}: terminated (unfinished output files removed)", file=sys.stderr)
        return 128 + int(exc.args[0])
    finally:
        warnings.formatwarning = old_format
        for sig, handler in old_handlers.items():
            signal.signal(sig, handler)


def entry() -> NoReturn:
    """The ``ctjax`` command (and ``python -m ctjax``): :func:`main`, then the process ends at
    once.  Its outputs are complete when :func:`main` returns; the interpreter's own teardown
    (every module, and XLA freeing each loaded program) would add about a second to a command
    that loaded large programs, and a background compile left by an error need not finish."""
    code = main()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):  # a closed pipe: nothing more to say
            stream.flush()
    os._exit(code)


if __name__ == "__main__":
    entry()
