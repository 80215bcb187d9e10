"""Workspace map: which platform positions the robot reaches, and how well.

Batched inverse kinematics over a regular grid of positions of Q (cell centres of
the box --x × --y × --z, m, world frame, y up) at the orientation --orientation
(psiQ,thetaQ,phiQ, rad), optionally over a range of orientations around it
(--orientation-range, --orientation-steps; --combine all: reachable at every one of
them, any: at one at least).  Each node is reachable, or unreachable with a reason:
no_assembly (inverse kinematics does not converge), other_mode (it converges only
with a link flipped through its hinge), limits (an actuator outside |beta| <=
beta_max, b_min <= b <= b_max), singular (cond(J_p) > --cond-max).  The limits come
from the parameters (--params) and may be overridden by --b-min/--b-max/--beta-max.

Writes into DIR: workspace_slices.png (three slices), workspace_cloud.png (3D point
cloud of the reachable nodes coloured by cond(J_p)), workspace_grid.csv (one row per
node and orientation) and workspace.json (volume, grid, limits, counts); prints the
reachable volume.

Grids of more than MAX_GRID_NODES nodes (times orientations) are refused up front.

Examples:
  ctjax workspace --n 20 --output ws/
  ctjax workspace --x -0.3 0.3 --z -0.3 0.3 --orientation-range 0.1 0.1 0 --output ws_tilt/
"""

from __future__ import annotations

import argparse
import itertools
import time
import warnings
from pathlib import Path

import numpy as np

from ctjax.cli._common import (
    MAX_GRID_NODES,
    add_params_option,
    add_vector,
    load_params,
    nonnegative_float,
    number,
    positive_float,
    positive_int,
)
from ctjax.geometry import ACTIVE_NAMES
from ctjax.io import check_output, write_json, write_table
from ctjax.workspace import REASONS, WORKSPACE_COND, grid_axis, workspace_map

COMMAND = "workspace"
HELP = "reachable workspace over a grid (slices, 3D cloud, CSV, volume)"

DEFAULT_BOX = {"x": (-0.75, 0.75), "y": (0.0, 0.9), "z": (-0.75, 0.75)}
OUTPUT_FILES = ("workspace_slices.png", "workspace_cloud.png", "workspace_grid.csv", "workspace.json")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_params_option(p)
    for name in ("b_min", "b_max", "beta_max"):
        unit = "rad" if name == "beta_max" else "m"
        p.add_argument("--" + name.replace("_", "-"), type=nonnegative_float if name == "b_min" else
                       positive_float, default=None, help=f"override the parameter {name} ({unit})")
    for ax, (lo, hi) in DEFAULT_BOX.items():
        add_vector(p, f"--{ax}", ("LO", "HI"), default=[lo, hi],
                   help=f"range of {ax}Q in m (default {lo} {hi})")
    p.add_argument("--n", type=positive_int, default=20,
                   help="grid nodes per axis (default 20; --nx/--ny/--nz override)")
    for ax in "xyz":
        p.add_argument(f"--n{ax}", type=positive_int, default=None, help=f"grid nodes along {ax}")
    add_vector(p, "--orientation", ("PSI", "THETA", "PHI"), default=[0.0, 0.0, 0.0],
               help="platform orientation psiQ thetaQ phiQ in rad (default level)")
    add_vector(p, "--orientation-range", ("DPSI", "DTHETA", "DPHI"), kind=nonnegative_float,
               help="also every orientation within +-these half-ranges (rad) of "
               "--orientation, sampled with --orientation-steps per non-zero angle")
    p.add_argument("--orientation-steps", type=number(int, low=2, name="int"), default=3,
                   help="samples per angle of --orientation-range (default 3, at least 2)")
    p.add_argument("--combine", choices=("all", "any"), default="all",
                   help="several orientations: reachable at all (default) or at any")
    p.add_argument("--cond-max", type=number(float, low=1.0, name="float"), default=WORKSPACE_COND,
                   help=f"cond(J_p) above which a node is too close to singular "
                   f"(default {WORKSPACE_COND:g}, at least 1)")
    p.add_argument("--output", required=True, type=Path, metavar="DIR",
                   help="folder for the figures, the grid CSV and workspace.json")


def orientation_set(centre: np.ndarray, half: np.ndarray | None, steps: int) -> np.ndarray:
    """(K, 3) orientations: ``centre`` and, with ``half``, a tensor grid around it."""
    if half is None:
        return centre[None]
    if steps < 2:
        raise ValueError(f"--orientation-steps must be at least 2, got {steps}")
    if np.any(half < 0):
        raise ValueError(f"--orientation-range must be non-negative, got {half.tolist()}")
    per = [np.linspace(c - h, c + h, steps) if h > 0 else np.array([c])
           for c, h in zip(centre, half, strict=True)]
    return np.array(list(itertools.product(*per)))


def run(args: argparse.Namespace) -> int:
    from ctjax.plots.workspace import plot_workspace_cloud, plot_workspace_slices

    axes = {}
    for ax in "xyz":
        lo, hi = getattr(args, ax)
        if not lo < hi:
            raise ValueError(f"--{ax} {lo:g} {hi:g}: LO must be less than HI")
        n = getattr(args, "n" + ax) or args.n
        axes[ax] = grid_axis(lo, hi, n)
    rpy = orientation_set(np.asarray(args.orientation, dtype=float),
                          None if args.orientation_range is None else
                          np.asarray(args.orientation_range, dtype=float),
                          args.orientation_steps)
    nodes = len(rpy) * np.prod([len(a) for a in axes.values()], dtype=float)
    if nodes > MAX_GRID_NODES:
        raise ValueError(f"--n/--nx/--ny/--nz and the orientations give {nodes:.4g} nodes, more than the "
                         f"limit of {MAX_GRID_NODES:g}; use a coarser grid")
    check_output(args.output, inputs=[("--params", args.params)], files=OUTPUT_FILES)
    params = load_params(args.params)
    over = {k: getattr(args, k) for k in ("b_min", "b_max", "beta_max")
            if getattr(args, k) is not None}
    if over:
        try:
            params = params.replace(**over)
        except ValueError as exc:
            opts = " / ".join("--" + k.replace("_", "-") for k in over)
            raise ValueError(f"{opts}: {exc}") from None
    start = time.perf_counter()
    wmap = workspace_map(params, axes["x"], axes["y"], axes["z"], rpy,
                         cond_max=args.cond_max, combine=args.combine)
    seconds = time.perf_counter() - start

    reach = wmap.reachable
    touches = reach.any() and (reach[[0, -1]].any() or reach[:, [0, -1]].any()
                               or reach[:, :, [0, -1]].any())
    if touches:
        warnings.warn("reachable nodes touch the edge of the grid box: the volume is a "
                      "lower bound; enlarge --x/--y/--z", UserWarning, stacklevel=1)

    out = args.output
    out.mkdir(parents=True, exist_ok=True)
    K = len(rpy)
    pts = wmap.points().reshape(-1, 3)
    cols: dict[str, np.ndarray] = {"orientation": np.repeat(np.arange(K), len(pts))}
    for j, name in enumerate(("psiQ", "thetaQ", "phiQ")):
        cols[name] = np.repeat(rpy[:, j], len(pts))
    for j, name in enumerate(("xQ", "yQ", "zQ")):
        cols[name] = np.tile(pts[:, j], K)
    cols["status"] = np.array([REASONS[s] for s in wmap.status.reshape(-1)])
    cols["cond"] = wmap.cond.reshape(-1)
    q = wmap.q.reshape(-1, 24)
    for j, name in enumerate(ACTIVE_NAMES):
        cols[name] = q[:, 18 + j]
    write_table(out / "workspace_grid.csv", cols)

    summary = {
        "volume_m3": wmap.volume,
        "cell_volume_m3": wmap.cell_volume,
        "grid": {ax: {"lo": float(a[0] - (a[1] - a[0]) / 2 if len(a) > 1 else a[0]),
                      "hi": float(a[-1] + (a[1] - a[0]) / 2 if len(a) > 1 else a[0]),
                      "n": int(len(a))} for ax, a in axes.items()},
        "orientations_rad": rpy.tolist(),
        "combine": args.combine,
        "limits": {"b_min_m": float(params.b_min), "b_max_m": float(params.b_max),
                   "beta_max_rad": float(params.beta_max)},
        "cond_max": args.cond_max,
        "counts": wmap.counts(),
        "reachable_touches_box": bool(touches),
        "seconds": seconds,
    }
    write_json(out / "workspace.json", summary)
    lim = (f"|beta| <= {float(params.beta_max):g} rad, {float(params.b_min):g} <= b <= "
           f"{float(params.b_max):g} m")
    plot_workspace_slices(wmap, out / "workspace_slices.png",
                          title=f"workspace ({lim})")
    plot_workspace_cloud(wmap, out / "workspace_cloud.png")
    n_nodes = reach.size
    print(f"reachable volume {wmap.volume:.6g} m^3 ({wmap.volume * 1e3:.4g} L): "
          f"{int(reach.sum())} of {n_nodes} nodes x {wmap.cell_volume:.4g} m^3, "
          f"{K} orientation(s), {lim}, cond_max {args.cond_max:g}; {seconds:.1f} s")
    print("nodes by status: " + ", ".join(f"{k} {v}" for k, v in wmap.counts().items()))
    print(f"wrote {out}/workspace_slices.png, workspace_cloud.png, workspace_grid.csv, "
          "workspace.json")
    return 0
