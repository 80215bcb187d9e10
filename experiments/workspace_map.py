"""Workspace of the paper's CT-3RPRS and its convergence under grid refinement.

No figure of the paper shows a workspace; its introduction (and its reference [3])
give the larger reachable workspace as the reason the CT-3RPRS exists.  This
experiment maps it for the paper's dimensions (Table 3) under ctjax's default
actuator limits (0.28 <= b <= 0.50 m, |beta| <= 0.6 rad, cond(J_p) <= 1000):

1. the constant-orientation workspace at the home orientation (level platform) on
   grids of spacing h = 0.15, 0.1, 0.075, 0.06, 0.05, 0.0375 m (--quick: 0.15,
   0.1 m) over the box x, z in [-0.6, 0.6] m, y in [0, 0.9] m (it holds every
   reachable node: a run says when one touches its edge): reachable volume against h
   (volume_convergence.csv / .png; with the share of the counted nodes that lie on the
   workspace's boundary, which is why the curve is not monotonic), slices, 3D cloud and
   grid CSV at the finest h;
2. the total-orientation workspace for psiQ, thetaQ in [-0.1, 0.1] rad (9
   orientations, h = 0.075 m; --quick: 0.15 m): positions reachable at all of them;
3. a drawing of the robot at the home pose and an animation of the first 2 s of the
   paper's Eq. 42 motion with its efforts (inverse dynamics) and cond(J_p), plus
   one frame of it as a PNG (the README figures).

Usage: python experiments/workspace_map.py --output out/workspace [--quick]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import ctjax
from ctjax.io import atomic_path, write_table
from ctjax.plots.animation import animate_motion
from ctjax.plots.robot import plot_robot
from ctjax.plots.workspace import plot_workspace_cloud, plot_workspace_slices
from ctjax.trajectories import sample
from ctjax.workspace import REASONS, condition_numbers, grid_axis, workspace_map

BOX = {"x": (-0.6, 0.6), "y": (0.0, 0.9), "z": (-0.6, 0.6)}
FULL_H = (0.15, 0.1, 0.075, 0.06, 0.05, 0.0375)
QUICK_H = (0.15, 0.1)


def boundary_nodes(reach: np.ndarray) -> int:
    """Reachable nodes (of a boolean grid (nx, ny, nz)) with at least one of their six
    neighbours unreachable or outside the grid: the cells the boundary passes through."""
    pad = np.pad(reach, 1, constant_values=False)
    interior = reach.copy()
    for axis in range(3):
        for shift in (1, -1):
            interior &= np.roll(pad, shift, axis=axis)[1:-1, 1:-1, 1:-1]
    return int((reach & ~interior).sum())


def grid_for(h: float) -> dict[str, np.ndarray]:
    """Cell-centred grid of spacing ``h`` (m) over :data:`BOX`."""
    return {ax: grid_axis(lo, hi, int(round((hi - lo) / h))) for ax, (lo, hi) in BOX.items()}


def main(argv: list[str] | None = None) -> int:
    ctjax.configure()  # compilation cache, one XLA thread (ctjax/runtime.py)
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--output", type=Path, required=True, help="output folder")
    parser.add_argument("--quick", action="store_true", help="coarse grids only (~1 min)")
    parser.add_argument("--cond-max", type=float, default=ctjax.workspace.COND_MAX,
                        help="cond(J_p) threshold (default 1000)")
    args = parser.parse_args(argv)
    out: Path = args.output
    out.mkdir(parents=True, exist_ok=True)
    params = ctjax.Params.paper()

    # 1. home orientation, refinement study
    rows = []
    wmap = None
    for h in (QUICK_H if args.quick else FULL_H):
        g = grid_for(h)
        t0 = time.perf_counter()
        wmap = workspace_map(params, g["x"], g["y"], g["z"], cond_max=args.cond_max)
        sec = time.perf_counter() - t0
        reach = wmap.reachable
        touches = bool(reach[[0, -1]].any() or reach[:, [0, -1]].any()
                       or reach[:, :, [0, -1]].any())
        rows.append(dict(h=h, nx=len(g["x"]), ny=len(g["y"]), nz=len(g["z"]),
                         nodes=reach.size, volume_m3=wmap.volume, n_boundary=boundary_nodes(reach),
                         touches_box=touches, seconds=sec,
                         **{"n_" + k: v for k, v in wmap.counts().items()}))
        print(f"h = {h:.4g} m ({len(g['x'])}x{len(g['y'])}x{len(g['z'])}): volume "
              f"{wmap.volume:.5g} m^3, {int(reach.sum())} reachable nodes, {sec:.1f} s"
              + ("  [touches the box]" if touches else ""))
    write_table(out / "volume_convergence.csv",
                {k: np.array([r[k] for r in rows], dtype=float) for k in rows[0]})
    _plot_convergence(rows, out / "volume_convergence.png")
    plot_workspace_slices(wmap, out / "workspace_slices.png",
                          title="home orientation, default limits")
    plot_workspace_cloud(wmap, out / "workspace_cloud.png")
    pts = wmap.points().reshape(-1, 3)
    q = wmap.q.reshape(-1, 24)
    cols = {"xQ": pts[:, 0], "yQ": pts[:, 1], "zQ": pts[:, 2],
            "status": np.array([REASONS[s] for s in wmap.combined.reshape(-1)]),
            "cond": wmap.cond.reshape(-1)}
    cols.update({n: q[:, 18 + j] for j, n in enumerate(ctjax.ACTIVE_NAMES)})
    write_table(out / "workspace_grid.csv", cols)

    # 2. total-orientation workspace over a range of tilts
    h_tilt = 0.15 if args.quick else 0.075
    g = grid_for(h_tilt)
    tilts = np.array([[a, b, 0.0] for a in (-0.1, 0.0, 0.1) for b in (-0.1, 0.0, 0.1)])
    tmap = workspace_map(params, g["x"], g["y"], g["z"], tilts, cond_max=args.cond_max)
    plot_workspace_slices(tmap, out / "workspace_tilt_slices.png",
                          title="reachable at every psiQ, thetaQ in {-0.1, 0, 0.1} rad")
    print(f"total-orientation workspace (psi, theta in [-0.1, 0.1] rad, h = {h_tilt} m): "
          f"{tmap.volume:.5g} m^3")

    # 3. README figures: the robot at home, one frame of the Eq. 42 motion
    home = np.asarray(ctjax.home_configuration(params, 0.35))
    plot_robot(params, home, out / "robot_home.png",
               title="home pose: beta = 0, b = 0.35 m")
    s = sample("eq42", np.linspace(0.0, 2.0, 41))
    res = ctjax.inverse_dynamics_path(params, s.xa, s.xad, s.xadd)
    if not np.asarray(res.converged).all():
        raise RuntimeError("Eq. 42 motion: forward kinematics failed on some rows")
    qq = np.asarray(res.q)
    animate_motion(params, np.asarray(s.t), qq, out / "eq42_motion.gif",
                   efforts=np.asarray(res.efforts), cond=condition_numbers(params, qq),
                   cond_max=args.cond_max, fps=10,
                   title="Eq. 42 motion (first 2 s): inverse dynamics", progress=None)
    _save_frame(out / "eq42_motion.gif", 16, out / "eq42_frame.png")

    summary = {"box_m": BOX, "limits": {"b_min": 0.28, "b_max": 0.50, "beta_max": 0.6},
               "cond_max": args.cond_max, "refinement": rows,
               "home_orientation_volume_m3": rows[-1]["volume_m3"],
               "finest_grid": {k: rows[-1][k] for k in ("h", "nx", "ny", "nz")},
               "tilt_volume_m3": tmap.volume, "tilt_grid_h": h_tilt,
               "tilt_orientations_rad": tilts.tolist()}
    with atomic_path(out / "summary.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


def _save_frame(gif: Path, k: int, png: Path) -> None:
    """One frame of a GIF as a PNG (a still for the README)."""
    from PIL import Image

    with Image.open(gif) as im:
        im.seek(min(k, im.n_frames - 1))
        with atomic_path(png) as tmp:
            im.convert("RGB").save(tmp)


CONVERGENCE_NOTE = (
    "A cell count on a regular grid, not a Monte-Carlo estimate (so no standard error): each "
    "spacing h places the nodes differently against the workspace's boundary, on which a large "
    "share of the counted nodes lies ({shares}, right axis), so the O(h) boundary error changes "
    "size and sign from grid to grid and the curve is not monotonic.")


def _plot_convergence(rows, path: Path) -> None:
    """Volume (L) against h, and the share (%) of the reachable nodes on the boundary."""
    import matplotlib

    matplotlib.use("Agg")
    import textwrap

    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.2, 4.6))
    h = np.array([r["h"] for r in rows])
    v = np.array([r["volume_m3"] for r in rows])
    share = 100.0 * np.array([r["n_boundary"] / max(r["n_reachable"], 1) for r in rows])
    ax.plot(h, v * 1e3, "o-", color="C0", label="reachable volume (cell count)")
    for r in rows:
        if r["touches_box"]:  # the box cuts the workspace: a lower bound only
            ax.annotate("touches the box", (r["h"], r["volume_m3"] * 1e3), fontsize=7,
                        xytext=(4, 6), textcoords="offset points", color="C0")
    ax.set_xlabel("grid spacing h (m)")
    ax.set_ylabel("reachable volume (L)", color="C0")
    ax.set_title("home orientation, default limits")
    ax.invert_xaxis()
    ax.grid(alpha=0.3)
    ax2 = ax.twinx()
    ax2.plot(h, share, "s--", color="0.45", ms=4, lw=1, label="reachable nodes on the boundary")
    ax2.set_ylabel("reachable nodes on the boundary (%)", color="0.35")
    ax2.set_ylim(0, 100)
    lines = ax.get_lines() + ax2.get_lines()
    fig.legend(lines, [ln.get_label() for ln in lines], fontsize=8, loc="lower center", ncol=2,
               bbox_to_anchor=(0.5, 0.125), frameon=False)
    shares = f"{share[0]:.0f} % at h = {h[0]:g} m, {share[-1]:.0f} % at h = {h[-1]:g} m"
    fig.text(0.02, 0.01, textwrap.fill(CONVERGENCE_NOTE.format(shares=shares), 95), fontsize=7,
             va="bottom")
    fig.subplots_adjust(bottom=0.3, left=0.13, right=0.87, top=0.93)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
