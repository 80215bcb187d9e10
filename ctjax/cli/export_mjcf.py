"""Write the robot as a MuJoCo model (MJCF XML) for simulation or the MuJoCo viewer.

The model has the same 24 coordinates as ctjax (joint names xQ .. b3 of docs/conventions.md), six
`connect` equalities for the spherical joints, a motor on each active joint
(T1..T3 in N m about the beta axes, F1..F3 in N along the rails), gravity along -y and
a keyframe `home` (b = 0.35 m, beta = 0) at which the loops close.  MuJoCo refuses
inertias with a zero principal moment or violating the triangle inequality (the
paper's I_Q does); they are changed minimally (zero moments raised to --min-moment,
the largest lowered onto the limit), which changes the paper-path efforts by less
than 0.01 % of their peaks.  View it with `python -m mujoco.viewer --mjcf robot.xml`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ctjax.cli._common import add_params_option, load_params, positive_float
from ctjax.io import atomic_path, check_output

COMMAND = "export-mjcf"
HELP = "write the robot as a MuJoCo MJCF model (XML)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_params_option(p)
    p.add_argument("--output", required=True, type=Path, metavar="robot.xml",
                   help="MJCF file to write")
    p.add_argument("--timestep", type=positive_float, default=1e-4, metavar="S",
                   help="simulation time step, s (default 1e-4)")
    p.add_argument("--integrator", default="RK4",
                   choices=("RK4", "Euler", "implicit", "implicitfast"),
                   help="MuJoCo integrator (default RK4)")
    p.add_argument("--min-moment", type=positive_float, default=1e-9, metavar="KGM2",
                   help="floor for principal moments of inertia, kg m^2 (default 1e-9)")


def run(args: argparse.Namespace) -> int:
    import mujoco

    from ctjax.bridges.mujoco_bridge import build_mjcf

    check_output(args.output, inputs=[("--params", args.params)])
    params = load_params(args.params)
    xml = build_mjcf(params, timestep=args.timestep, integrator=args.integrator,
                     min_moment=args.min_moment)
    mujoco.MjModel.from_xml_string(xml)  # refuse to write a model MuJoCo cannot load
    with atomic_path(args.output) as tmp:
        tmp.write_text(xml)
    print(f"wrote {args.output}: MJCF of the CT-3RPRS (24 joints, 6 closures, 6 motors, "
          "keyframe 'home')")
    return 0
