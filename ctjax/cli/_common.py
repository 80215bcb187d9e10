"""Options and helpers shared by the sub-commands."""

from __future__ import annotations

import argparse
from pathlib import Path

from ctjax.params import Params


def add_params_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--params", metavar="P", type=Path, default=None,
        help="JSON or TOML file overriding any subset of the parameters "
        "(names of shared/MODEL.md, SI units); the paper's robot when omitted",
    )


def load_params(path: Path | None) -> Params:
    return Params.paper() if path is None else Params.from_file(path)
