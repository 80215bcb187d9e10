"""Draw the robot in 3D at given actuator values (a PNG).

The passive coordinates come from forward kinematics, continued from the docs/conventions.md
home pose (beta = 0, every b equal to the mean of the given b) along a straight
line in actuator space, so the drawing shows the home working mode.  World frame,
y up (drawn vertical), m and rad.  A configuration that does not assemble is an
error (no image is written); actuators outside the limits of the parameters
(b_min, b_max, beta_max) and poses close to a singularity (cond(J_p) above
--cond-max) give a warning.

Example:
  ctjax draw --actuators 0.1 0 -0.1 0.33 0.36 0.40 --output robot.png

(The comma-separated --actuators 0.1,0,... is the deprecated spelling.)
"""

from __future__ import annotations

import argparse
import os
import stat
import warnings
from pathlib import Path

import numpy as np

from ctjax.cli._common import add_params_option, add_vector, finite_float, load_params, number
from ctjax.geometry import ACTIVE_NAMES
from ctjax.inverse_dynamics import follow_path
from ctjax.io import check_output
from ctjax.kinematics import KinematicsError
from ctjax.workspace import WORKSPACE_COND, singularity_warning, within_limits

COMMAND = "draw"
HELP = "3D drawing of the robot at given actuators (PNG)"

def add_arguments(p: argparse.ArgumentParser) -> None:
    add_params_option(p)
    add_vector(p, "--actuators", ("BETA1", "BETA2", "BETA3", "B1", "B2", "B3"),
               default=[0.0, 0.0, 0.0, 0.35, 0.35, 0.35],
               help="actuator values, rad and m (default: the home pose, b = 0.35 m)")
    p.add_argument("--cond-max", type=number(float, low=1.0, name="float"), default=WORKSPACE_COND,
                   help=f"warn above this cond(J_p) (default {WORKSPACE_COND:g}, at least 1)")
    p.add_argument("--elev", type=finite_float, default=18.0, help="view elevation, degrees")
    p.add_argument("--azim", type=finite_float, default=-60.0, help="view azimuth, degrees")
    p.add_argument("--output", required=True, type=Path, metavar="robot.png",
                   help="PNG to write (only if the robot assembles)")


def _is_device(path: Path) -> bool:
    try:
        return stat.S_ISCHR(os.stat(path).st_mode)
    except OSError:
        return False


def run(args: argparse.Namespace) -> int:
    from ctjax.plots.robot import plot_robot

    xa = np.asarray(args.actuators, dtype=float)
    if args.output.suffix.lower() != ".png" and not _is_device(args.output):
        raise ValueError(f"--output {args.output}: must be a .png file")
    check_output(args.output, inputs=[("--params", args.params)])
    params = load_params(args.params)
    sol = follow_path(params, xa[None])
    if not bool(np.asarray(sol.converged)[0]):
        raise KinematicsError(
            f"--actuators {dict(zip(ACTIVE_NAMES, xa.tolist(), strict=True))}: the robot does "
            f"not assemble (loop-closure residual {float(np.asarray(sol.residual)[0]):.3e} m); "
            "no image written")
    q = np.asarray(sol.q)[0]
    if not within_limits(params, xa):
        warnings.warn(
            f"actuators {xa.tolist()} are outside the limits |beta| <= "
            f"{float(params.beta_max):g} rad, {float(params.b_min):g} <= b <= "
            f"{float(params.b_max):g} m", UserWarning, stacklevel=1)
    cond = singularity_warning(params, q[None], args.cond_max, what="--actuators")[0]
    title = ("beta = [" + ", ".join(f"{v:.3g}" for v in xa[:3]) + "] rad, b = ["
             + ", ".join(f"{v:.3g}" for v in xa[3:]) + "] m\n"
             f"Q = ({q[0]:.3f}, {q[1]:.3f}, {q[2]:.3f}) m, cond(J_p) = {cond:.3g}")
    plot_robot(params, q, args.output, title=title, elev=args.elev, azim=args.azim)
    print(f"wrote {args.output}: Q at ({q[0]:.4f}, {q[1]:.4f}, {q[2]:.4f}) m, "
          f"cond(J_p) = {cond:.4g}")
    return 0
