"""Animate a motion from a CSV that ctjax wrote (GIF, or MP4 where ffmpeg exists).

The CSV needs a column t (s, increasing) and either all 24 coordinates (xQ .. ad3,
beta1 .. b3, names of docs/conventions.md; e.g. `ctjax inverse-dynamics` output) or the 6 actuators
beta1..3, b1..3 (rad, m; e.g. a simulation or an optimised trajectory), in which case
forward kinematics is solved row by row, warm-started, from the home pose.  When the
efforts T1..3 (N m) and F1..3 (N) are present they are drawn as strip charts beside
the robot.  The condition number of J_p along the motion (the singularity map) is
always drawn, and a warning is printed if it exceeds --cond-max.

The motion is subsampled to --fps frames per second of motion time; more than
MAX_FRAMES (10^5) frames are refused before rendering.  Nothing is written unless
every row assembles and every frame renders.

Example:
  ctjax paper-path eq42 --output x.csv
  ctjax inverse-dynamics --input x.csv --output eff.csv
  ctjax animate --input eff.csv --output motion.gif

(The input as a positional argument, `ctjax animate eff.csv`, is the deprecated spelling.)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ctjax.cli._common import (
    MAX_DPI,
    MAX_FRAMES,
    add_params_option,
    load_params,
    number,
    positive_float,
)
from ctjax.geometry import ACTIVE_NAMES, COORD_NAMES, constraint_residual
from ctjax.inverse_dynamics import follow_path
from ctjax.io import InputError, check_output, read_header, read_table
from ctjax.program_store import stored
from ctjax.robot import EFFORT_NAMES
from ctjax.workspace import WORKSPACE_COND, singularity_warning

COMMAND = "animate"
HELP = "animate a motion CSV (robot, time stamp, efforts, cond(J_p)) as GIF or MP4"

CLOSURE_TOL = 1e-6  # m: stored coordinates (17 digits) close the loop far better than this


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--input", type=Path, metavar="RESULT.csv", default=None,
                   help="CSV with t and either the 24 coordinates or the 6 actuators")
    p.add_argument("motion", type=Path, metavar="RESULT.csv", nargs="?", default=None,
                   help=argparse.SUPPRESS)  # deprecated spelling of --input
    add_params_option(p)
    p.add_argument("--output", required=True, type=Path, metavar="motion.gif",
                   help=".gif (Pillow) or .mp4 (needs ffmpeg)")
    p.add_argument("--fps", type=positive_float, default=20.0,
                   help="frames per second of motion time (default 20)")
    p.add_argument("--dpi", type=number(int, low=1, high=MAX_DPI, name="int"), default=80,
                   help=f"resolution (default 80, at most {MAX_DPI})")
    p.add_argument("--cond-max", type=number(float, low=1.0, name="float"), default=WORKSPACE_COND,
                   help=f"warn above this cond(J_p) (default {WORKSPACE_COND:g}, at least 1)")
    p.add_argument("--quiet", action="store_true", help="no progress line, nothing on stdout")


def read_motion(params, path: Path):
    """``(t (T,), q (T, 24), efforts (T, 6) or None)`` from a motion CSV (see module doc)."""
    header = read_header(path)
    has_q = all(c in header for c in COORD_NAMES)
    has_xa = all(c in header for c in ACTIVE_NAMES)
    if "t" not in header or not (has_q or has_xa):
        raise InputError(
            f"{path}: needs a column t and either the 24 coordinates {list(COORD_NAMES)} or "
            f"the 6 actuators {list(ACTIVE_NAMES)}; the header has {header}")
    has_eff = all(c in header for c in EFFORT_NAMES)
    cols = ("t", *(COORD_NAMES if has_q else ACTIVE_NAMES), *(EFFORT_NAMES if has_eff else ()))
    table = read_table(path, cols)
    t = table["t"]
    # file line of each row (newer read_table gives it; else no blank lines assumed)
    lines = np.asarray(table.get("_line", np.arange(len(t)) + 2))
    if has_q:
        q = np.column_stack([table[c] for c in COORD_NAMES])
        res = np.asarray(_residuals(params, q))
        bad = np.nonzero(~(res <= CLOSURE_TOL))[0]
        if bad.size:
            k = int(bad[0])
            raise InputError(
                f"{path}: line {lines[k]}: the coordinates do not close the loops (residual "
                f"{res[k]:.3e} m > {CLOSURE_TOL:g} m): not a configuration of this robot "
                "(other --params?)")
    else:
        xa = np.column_stack([table[c] for c in ACTIVE_NAMES])
        sol = follow_path(params, xa)
        ok = np.asarray(sol.converged)
        if not ok.all():
            k = int(np.argmin(ok))
            raise InputError(
                f"{path}: line {lines[k]}: the robot does not assemble at actuators "
                f"{dict(zip(ACTIVE_NAMES, np.round(xa[k], 6).tolist(), strict=True))} "
                f"(loop-closure residual {float(np.asarray(sol.residual)[k]):.3e} m)")
        q = np.asarray(sol.q)
    eff = np.column_stack([table[c] for c in EFFORT_NAMES]) if has_eff else None
    return t, q, eff


@stored(name="animation_residuals")
def _residuals(params, q):
    """Max-norm loop-closure residual per row of ``q`` (T, 24), m."""
    return jax.vmap(lambda qq: jnp.max(jnp.abs(constraint_residual(params, qq))))(q)


def run(args: argparse.Namespace) -> int:
    from ctjax.plots.animation import animate_motion, print_progress, writer_for

    if args.motion is not None:
        if args.input is not None:
            raise ValueError(f"give the motion once: --input {args.input} or {args.motion}, not both")
        note = "the motion CSV as a positional argument is deprecated; use --input"
        print(f"ctjax animate: warning: {note}", file=sys.stderr)
        args.input = args.motion
    if args.input is None:
        raise ValueError("give the motion CSV: --input RESULT.csv")
    args.motion = args.input
    writer_for(args.output, args.fps)  # check the format first
    check_output(args.output, inputs=[("--input", args.input), ("--params", args.params)])
    params = load_params(args.params)
    t, q, eff = read_motion(params, args.motion)
    frames = (float(t[-1]) - float(t[0])) * args.fps + 1
    if frames > MAX_FRAMES:
        raise ValueError(f"--fps {args.fps:g}: {args.input} spans {float(t[-1] - t[0]):.4g} s, which "
                         f"would take {frames:.4g} frames, more than the limit of {MAX_FRAMES:g}; "
                         "use a lower --fps")
    cond = singularity_warning(params, q, args.cond_max, t=t, what=str(args.motion))
    n = animate_motion(params, t, q, args.output, efforts=eff, cond=cond,
                       cond_max=args.cond_max, fps=args.fps, dpi=args.dpi,
                       title=args.motion.name,
                       progress=None if args.quiet else print_progress)
    print(f"wrote {args.output}: {n} frames at {args.fps:g} fps from {len(t)} rows "
          f"(t = {t[0]:.4g} .. {t[-1]:.4g} s); max cond(J_p) = {np.nanmax(cond):.4g}")
    return 0
