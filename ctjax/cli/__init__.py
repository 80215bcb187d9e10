"""The ``ctjax`` command line.

Each sub-command lives in its own module of this package and defines ``COMMAND`` (its
name), ``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``.  Modules
are discovered, so adding a command means adding a file.  Errors that a user can fix
(bad input file, bad parameters, unreachable pose) print one clear line and exit 2.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
import warnings

from ctjax import console, runtime
from ctjax._version import __version__
from ctjax.io import InputError
from ctjax.kinematics import KinematicsError
from ctjax.params import ParamsError

USER_ERRORS = (InputError, ParamsError, KinematicsError, FileNotFoundError, ValueError)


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
        "(SI units throughout; conventions of shared/MODEL.md).",
    )
    parser.add_argument("--version", action="version", version=f"ctjax {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for mod in _commands():
        p = sub.add_parser(mod.COMMAND, help=mod.HELP, description=mod.__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    runtime.configure()  # compiled programs cached on disk, one XLA thread (ctjax/runtime.py)
    # Warnings are for the user here: one line each, without source excerpts.
    warnings.formatwarning = lambda msg, cat, *_a, **_k: f"ctjax {args.command}: warning: {msg}\n"
    try:
        with warnings.catch_warnings():
            # The paper's own I_Q triggers a ParamsWarning; say it once, briefly.
            warnings.simplefilter("once")
            with console.compile_notices(f"ctjax {args.command}", enabled=not getattr(args, "quiet", False)):
                return int(args._run(args) or 0)
    except USER_ERRORS as exc:
        print(f"ctjax {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ctjax {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
