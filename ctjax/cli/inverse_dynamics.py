"""Actuator efforts and joint reactions along a motion given in a CSV file.

Input columns (by header name, SI units): t, beta1..3, b1..3 (rad, m), their rates
dbeta1..3, db1..3 and accelerations ddbeta1..3, ddb1..3.  Output columns: t, the
efforts T1..3 (N m, about the beta axes) and F1..3 (N, along the rails), the 18
passive coordinates (xQ .. ad3, MODEL.md names), the 18 spherical-joint reactions
lam1..lam18 (N, world axes, the sign of the paper's Eq. 30), and last the input's
actuator positions beta1..3, b1..3 (so that the file alone describes the motion).

Forward kinematics starts at the MODEL.md home pose at the mean of the first row's b
values, walks to the first row in actuator space, then follows the rows warm-started.
`ctjax paper-path` writes the paper's Eq. 41/42 motions in this input format.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ctjax.cli._common import add_params_option, load_params
from ctjax.geometry import ACTIVE_NAMES, PASSIVE_NAMES
from ctjax.inverse_dynamics import METHODS, inverse_dynamics_path
from ctjax.io import InputError, read_table, write_table
from ctjax.kinematics import ACCEPT_TOL
from ctjax.workspace import singularity_warning

COMMAND = "inverse-dynamics"
HELP = "efforts T1..3, F1..3 and reactions along a motion (CSV in, CSV out)"

RATE_NAMES = tuple("d" + n for n in ACTIVE_NAMES)
ACCEL_NAMES = tuple("dd" + n for n in ACTIVE_NAMES)
INPUT_COLUMNS = ("t", *ACTIVE_NAMES, *RATE_NAMES, *ACCEL_NAMES)
EFFORT_NAMES = ("T1", "T2", "T3", "F1", "F2", "F3")
LAMBDA_NAMES = tuple(f"lam{k}" for k in range(1, 19))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--input", required=True, type=Path, metavar="X.csv",
                   help="motion: columns " + ", ".join(INPUT_COLUMNS))
    add_params_option(p)
    p.add_argument("--method", choices=METHODS, default="virtual-work",
                   help="virtual work (Eq. 40, default) or Euler-Lagrange with multipliers "
                   "(Eq. 30); they agree to round-off")
    p.add_argument("--output", required=True, type=Path, metavar="Y.csv",
                   help="output CSV (written only when every row succeeds)")


def run(args: argparse.Namespace) -> int:
    params = load_params(args.params)
    table = read_table(args.input, INPUT_COLUMNS)
    xa = np.column_stack([table[n] for n in ACTIVE_NAMES])
    xad = np.column_stack([table[n] for n in RATE_NAMES])
    xadd = np.column_stack([table[n] for n in ACCEL_NAMES])
    res = inverse_dynamics_path(params, xa, xad, xadd, args.method)
    ok = np.asarray(res.converged)
    if not ok.all():
        k = int(np.argmin(ok))
        raise InputError(
            f"{args.input}: line {table['_line'][k]}: the robot does not assemble at actuators "
            f"{dict(zip(ACTIVE_NAMES, np.round(xa[k], 6).tolist(), strict=True))} "
            f"(loop-closure residual {float(res.residual[k]):.3e} m > {ACCEPT_TOL:g} m); "
            "no output written"
        )
    eff = np.asarray(res.efforts)
    if not np.isfinite(eff).all():
        k = int(np.argmin(np.isfinite(eff).all(axis=1)))
        raise InputError(f"{args.input}: line {table['_line'][k]}: non-finite efforts (singular "
                         "configuration?); no output written")
    singularity_warning(params, np.asarray(res.q), t=table["t"], what=str(args.input))
    cols = {"t": table["t"]}
    cols.update({n: eff[:, i] for i, n in enumerate(EFFORT_NAMES)})
    q = np.asarray(res.q)
    cols.update({n: q[:, i] for i, n in enumerate(PASSIVE_NAMES)})
    lam = np.asarray(res.lam)
    cols.update({n: lam[:, i] for i, n in enumerate(LAMBDA_NAMES)})
    cols.update({n: xa[:, i] for i, n in enumerate(ACTIVE_NAMES)})
    write_table(args.output, cols)
    peak = np.abs(eff).max(axis=0)
    print(f"wrote {args.output}: {len(eff)} rows ({args.method}); peak |T| = "
          f"{peak[:3].max():.4g} N m, peak |F| = {peak[3:].max():.4g} N")
    return 0
