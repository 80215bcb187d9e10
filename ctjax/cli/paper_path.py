"""Write the paper's actuator motion (Eq. 41 or Eq. 42) as a CSV for inverse-dynamics.

Columns: t, beta1..3, b1..3, dbeta1..3, db1..3, ddbeta1..3, ddb1..3 (SI units); the
derivatives are exact (autodiff of the closed-form paths).  The paths do not depend
on the robot's parameters; --params is checked and otherwise unused (for a uniform
command line).  More than MAX_ROWS (10^7) rows are refused.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ctjax.cli._common import MAX_ROWS, add_params_option, load_params, positive_float
from ctjax.cli.inverse_dynamics import INPUT_COLUMNS
from ctjax.io import check_output, write_table
from ctjax.trajectories import PATHS, sample

COMMAND = "paper-path"
HELP = "write the paper's Eq. 41 / Eq. 42 actuator motion (with exact derivatives) as CSV"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("path", choices=sorted(PATHS), help="eq41 (Fig. 7-8) or eq42 (Fig. 9-12)")
    p.add_argument("--duration", type=positive_float, default=10.0, help="seconds (default 10)")
    p.add_argument("--dt", type=positive_float, default=0.01, help="sample spacing in s (default 0.01)")
    add_params_option(p)
    p.add_argument("--output", required=True, type=Path, metavar="X.csv", help="CSV file to write")


def run(args: argparse.Namespace) -> int:
    rows = args.duration / args.dt + 1
    if rows > MAX_ROWS:
        raise ValueError(f"--duration {args.duration:g} with --dt {args.dt:g} would write {rows:.4g} rows, "
                         f"more than the limit of {MAX_ROWS:g}; use a larger --dt or a shorter --duration")
    check_output(args.output, inputs=[("--params", args.params)])
    if args.params is not None:
        load_params(args.params)  # refuse a bad file, as every command does
    n = int(round(args.duration / args.dt)) + 1
    s = sample(args.path, np.linspace(0.0, args.dt * (n - 1), n))
    data = np.column_stack([np.asarray(s.t), np.asarray(s.xa), np.asarray(s.xad), np.asarray(s.xadd)])
    write_table(args.output, {c: data[:, i] for i, c in enumerate(INPUT_COLUMNS)})
    print(f"wrote {args.output}: {n} rows of {args.path}")
    return 0
