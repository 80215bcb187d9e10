"""Actuator efforts and joint reactions along a motion given in a CSV file.

Input columns (by header name, SI units): t, beta1..3, b1..3 (rad, m), their rates
dbeta1..3, db1..3 and accelerations ddbeta1..3, ddb1..3.  Output columns: t, the
efforts T1..3 (N m, about the beta axes) and F1..3 (N, along the rails), the 18
passive coordinates (xQ .. ad3, names of docs/conventions.md), the 18 spherical-joint reactions
lam1..lam18 (N, world axes, the sign of the paper's Eq. 30), and last the input's
actuator positions beta1..3, b1..3 (so that the file alone describes the motion).

Forward kinematics starts at the home pose (docs/conventions.md) at the mean of the first row's b
values, walks to the first row in actuator space, then follows the rows warm-started.
`ctjax paper-path` writes the paper's Eq. 41/42 motions in this input format.

Long files stream: the rows are read, computed and written in blocks of BLOCK_ROWS
(the last block padded by repeating its last row), the continuation carried from one
block to the next, so memory does not grow with the file and files of any length run
the same compiled program; the results equal the one-shot
``ctjax.inverse_dynamics_path`` to round-off.  The output is written to a temporary
file as the blocks come and appears only when every row has succeeded.
"""

from __future__ import annotations

import argparse
import warnings
from functools import partial
from pathlib import Path

import jax
import numpy as np

from ctjax.cli._common import add_params_option, load_params
from ctjax.geometry import ACTIVE_NAMES, PASSIVE_NAMES
from ctjax.inverse_dynamics import METHODS, follow_path, inverse_dynamics
from ctjax.io import InputError, check_output, iter_table, open_table
from ctjax.kinematics import ACCEPT_TOL
from ctjax.program_store import stored
from ctjax.robot import EFFORT_NAMES
from ctjax.workspace import WORKSPACE_COND, SingularityWarning, condition_numbers

COMMAND = "inverse-dynamics"
HELP = "efforts T1..3, F1..3 and reactions along a motion (CSV in, CSV out)"

RATE_NAMES = tuple("d" + n for n in ACTIVE_NAMES)
ACCEL_NAMES = tuple("dd" + n for n in ACTIVE_NAMES)
INPUT_COLUMNS = ("t", *ACTIVE_NAMES, *RATE_NAMES, *ACCEL_NAMES)
LAMBDA_NAMES = tuple(f"lam{k}" for k in range(1, 19))
OUTPUT_COLUMNS = ("t", *EFFORT_NAMES, *PASSIVE_NAMES, *LAMBDA_NAMES, *ACTIVE_NAMES)
BLOCK_ROWS = 1024  # rows per compiled block (memory ~ 200 kB per row of a block)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--input", required=True, type=Path, metavar="X.csv",
                   help="motion: columns " + ", ".join(INPUT_COLUMNS))
    add_params_option(p)
    p.add_argument("--method", choices=METHODS, default="virtual-work",
                   help="virtual work (Eq. 40, default) or Euler-Lagrange with multipliers "
                   "(Eq. 30); they agree to round-off")
    p.add_argument("--output", required=True, type=Path, metavar="Y.csv",
                   help="output CSV (written only when every row succeeds)")


@partial(stored, name="inverse_dynamics_block", static_argnums=(5,))
def _block(params, xa, xad, xadd, guess, method):
    """One block: FK continued from ``guess`` (18,) (None: from home), then Eq. 30 / 40."""
    sols = follow_path(params, xa, guess)
    eff, lam = jax.vmap(lambda q, v, a: inverse_dynamics(params, q, v, a, method))(sols.q, xad, xadd)
    return eff, sols.q, lam, sols.residual, sols.converged


def _pad(a: np.ndarray, n: int) -> np.ndarray:
    return a if len(a) == n else np.concatenate([a, np.repeat(a[-1:], n - len(a), axis=0)])


def blocks(params, table_blocks, method: str, block_rows: int):
    """Inverse dynamics over an iterable of row blocks (dicts of ``INPUT_COLUMNS``).

    Yields ``(table, efforts, q, lam, residual, converged)`` per block, trimmed to its
    rows; the continuation's last configuration seeds the next block.
    """
    guess = None
    for tab in table_blocks:
        n = len(tab["t"])
        xa, xad, xadd = (_pad(np.column_stack([tab[c] for c in names]), block_rows)
                         for names in (ACTIVE_NAMES, RATE_NAMES, ACCEL_NAMES))
        eff, q, lam, res, ok = (np.asarray(a)[:n] for a in _block(params, xa, xad, xadd, guess, method))
        # the scan keeps the last converged configuration as its carry
        good = np.nonzero(ok)[0]
        if good.size:
            guess = q[good[-1], :18]
        yield tab, eff, q, lam, res, ok


def run(args: argparse.Namespace) -> int:
    check_output(args.output, inputs=[("--input", args.input), ("--params", args.params)])
    params = load_params(args.params)
    peak = np.zeros(6)
    rows = 0
    n_bad, first_bad, worst = 0, None, (-np.inf, None)
    with open_table(args.output, OUTPUT_COLUMNS) as out:
        source = iter_table(args.input, INPUT_COLUMNS, block=BLOCK_ROWS)
        for tab, eff, q, lam, res, ok in blocks(params, source, args.method, BLOCK_ROWS):
            if not ok.all():
                k = int(np.argmin(ok))
                xa = np.column_stack([tab[c] for c in ACTIVE_NAMES])
                raise InputError(
                    f"{args.input}: line {tab['_line'][k]}: the robot does not assemble at actuators "
                    f"{dict(zip(ACTIVE_NAMES, np.round(xa[k], 6).tolist(), strict=True))} "
                    f"(loop-closure residual {float(res[k]):.3e} m > {ACCEPT_TOL:g} m); "
                    "no output written")
            if not np.isfinite(eff).all():
                k = int(np.argmin(np.isfinite(eff).all(axis=1)))
                raise InputError(f"{args.input}: line {tab['_line'][k]}: non-finite efforts (singular "
                                 "configuration?); no output written")
            cond = condition_numbers(params, q)
            bad = ~(cond <= WORKSPACE_COND)
            if bad.any():
                n_bad += int(bad.sum())
                if first_bad is None:
                    first_bad = float(tab["t"][int(np.argmax(bad))])
                c = np.where(np.isfinite(cond), cond, np.inf)
                j = int(np.argmax(c))
                if c[j] > worst[0]:
                    worst = (float(c[j]), float(tab["t"][j]))
            cols = {"t": tab["t"]}
            cols.update({n: eff[:, i] for i, n in enumerate(EFFORT_NAMES)})
            cols.update({n: q[:, i] for i, n in enumerate(PASSIVE_NAMES)})
            cols.update({n: lam[:, i] for i, n in enumerate(LAMBDA_NAMES)})
            cols.update({n: tab[n] for n in ACTIVE_NAMES})
            out.write(cols)
            peak = np.maximum(peak, np.abs(eff).max(axis=0))
            rows += len(eff)
    if n_bad:
        warnings.warn(
            f"{args.input}: passes close to a singular configuration: cond(J_p) exceeds "
            f"{WORKSPACE_COND:g} on {n_bad} of {rows} rows, first at t = {first_bad:.4g} s; "
            f"largest {worst[0]:.4g} at t = {worst[1]:.4g} s", SingularityWarning, stacklevel=1)
    print(f"wrote {args.output}: {rows} rows ({args.method}); peak |T| = "
          f"{peak[:3].max():.4g} N m, peak |F| = {peak[3:].max():.4g} N")
    return 0
