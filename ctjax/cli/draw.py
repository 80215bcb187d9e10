"""Draw the robot in 3D at given actuator values (a PNG).

The passive coordinates come from forward kinematics, continued from the MODEL.md
home pose (beta = 0, every b equal to the mean of the given b) along a straight
line in actuator space, so the drawing shows the home working mode.  World frame,
y up (drawn vertical), m and rad.  A configuration that does not assemble is an
error (no image is written); actuators outside the limits of the parameters
(b_min, b_max, beta_max) and poses close to a singularity (cond(J_p) above
--cond-max) give a warning.

Example:
  ctjax draw --actuators 0.1,0,-0.1,0.33,0.36,0.40 --output robot.png
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np

from ctjax.cli._common import add_params_option, load_params
from ctjax.geometry import ACTIVE_NAMES
from ctjax.inverse_dynamics import follow_path
from ctjax.kinematics import KinematicsError
from ctjax.workspace import COND_MAX, singularity_warning, within_limits

COMMAND = "draw"
HELP = "3D drawing of the robot at given actuators (PNG)"

# Forward kinematics along rows (T, 6), continued from home (ctjax.follow_path),
# compiled once per number of rows (draw and animate use it).


def parse_vector(text: str, n: int, what: str) -> np.ndarray:
    """Comma-separated floats -> (n,); ValueError naming ``what`` otherwise."""
    try:
        v = np.array([float(s) for s in text.split(",")], dtype=float)
    except ValueError:
        raise ValueError(f"{what}: {text!r} is not {n} comma-separated numbers") from None
    if v.shape != (n,) or not np.isfinite(v).all():
        raise ValueError(f"{what}: expected {n} finite comma-separated numbers, got {text!r}")
    return v


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_params_option(p)
    p.add_argument("--actuators", default="0,0,0,0.35,0.35,0.35",
                   metavar="beta1,beta2,beta3,b1,b2,b3",
                   help="actuator values, rad and m (default: the home pose, b = 0.35 m; "
                   "write --actuators=-0.1,... when the first is negative)")
    p.add_argument("--cond-max", type=float, default=COND_MAX,
                   help=f"warn above this cond(J_p) (default {COND_MAX:g})")
    p.add_argument("--elev", type=float, default=18.0, help="view elevation, degrees")
    p.add_argument("--azim", type=float, default=-60.0, help="view azimuth, degrees")
    p.add_argument("--output", required=True, type=Path, metavar="robot.png",
                   help="PNG to write (only if the robot assembles)")


def run(args: argparse.Namespace) -> int:
    from ctjax.plots.robot import plot_robot

    params = load_params(args.params)
    xa = parse_vector(args.actuators, 6, "--actuators")
    if args.output.suffix.lower() != ".png":
        raise ValueError(f"--output {args.output}: must be a .png file")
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
