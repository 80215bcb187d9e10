"""A small sweep around the paper's Eq. 42 closed-loop run (Fig. 9–12): payload mass and initial error.

The feed-forward is the virtual-work efforts (Eq. 40) of the paper's robot along Eq. 42, the PD
loop (``omega = 30`` rad/s, ``zeta = 1``) is designed for that robot; the sweep then changes the
platform mass ``m_Q`` over a grid (0.5x to 1.5x the paper's 1.63 kg) and perturbs the initial
``beta1`` and ``b1`` at random, so the controller meets a robot it was not tuned for.  It runs as
``ctjax sweep`` does (``ctjax.sweep.run_sweep``, resumable: run it again to complete a killed run)
and plots, against the mass, the max tracking error and the peak efforts of every trajectory,
failures marked.

``--quick`` runs a smaller grid over a shorter horizon.

Writes to --output: sweep_mass.zarr (the store), E.csv, X.csv, sweep_mass.toml (its inputs),
sweep_mass.png and sweep_mass.csv (one row per trajectory).
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np

import ctjax

SPEC = """\
n = {n}
seed = 42
dt = {dt}
horizon = {horizon}
save_every = {save_every}
chunk = {chunk}

[sample]
grid = true

[sample.params.m_Q]
values = {masses}

[sample.initial.beta1]
normal = [0.0, 0.01]

[sample.initial.b1]
normal = [0.0, 0.002]

[motion]
efforts = "E.csv"
desired = "X.csv"
omega = 30
zeta = 1
"""


def write_inputs(folder: Path, horizon: float, dt: float, masses: np.ndarray, per_mass: int,
                 chunk: int) -> Path:
    """E.csv, X.csv on a grid of dt/2 (RK4's stage times fall on rows) and the spec."""
    from ctjax.sweep.motion import write_path_tables

    n_steps = int(round(horizon / dt))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ctjax.ParamsWarning)
        write_path_tables(folder, np.linspace(0.0, n_steps * dt, 2 * n_steps + 1))
    spec = folder / "sweep_mass.toml"
    spec.write_text(SPEC.format(n=len(masses) * per_mass, dt=dt, horizon=horizon, chunk=chunk,
                                save_every=max(1, n_steps // 200), masses=[round(float(m), 6) for m in masses]))
    return spec


def plot(ds, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = ds["m_Q"].values
    ok = ds["status"].values == 0
    err = ds["max_tracking_error"].values
    peak = ds["peak_effort"].values
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8), constrained_layout=True)
    panels = [(ax[0], err[:, :3].max(1), "max |beta - beta_d| (rad)"),
              (ax[1], err[:, 3:].max(1), "max |b - b_d| (m)"),
              (ax[2], None, "peak |effort|")]
    for a, y, label in panels[:2]:
        a.semilogy(m[ok], y[ok], "o", ms=4, alpha=0.7, label="ok")
        if (~ok).any():
            a.semilogy(m[~ok], np.nanmax(y[~ok][:, None], 1), "x", color="C3", ms=7, label="failed")
        a.set_xlabel("platform mass m_Q (kg)")
        a.set_ylabel(label)
    a = ax[2]
    a.semilogy(m[ok], peak[ok, :3].max(1), "o", ms=4, alpha=0.7, label="max |T| (N m)")
    a.semilogy(m[ok], peak[ok, 3:].max(1), "s", ms=4, alpha=0.7, label="max |F| (N)")
    if (~ok).any():
        a.semilogy(m[~ok], peak[~ok].max(1), "x", color="C3", ms=7, label="failed (up to t_stop)")
    a.set_xlabel("platform mass m_Q (kg)")
    a.set_ylabel("peak |effort|")
    for a in ax:
        a.axvline(1.63, color="0.6", lw=0.8, ls="--")
        a.legend(fontsize=8)
    fig.suptitle("Eq. 42 closed loop, PD tuned for m_Q = 1.63 kg; random initial beta1, b1 errors")
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--output", type=Path, required=True, help="output folder")
    ap.add_argument("--masses", type=int, default=11, help="grid points of m_Q (default 11)")
    ap.add_argument("--per-mass", type=int, default=8, help="random initial errors per mass (default 8)")
    ap.add_argument("--horizon", type=float, default=2.0, help="s (default 2)")
    ap.add_argument("--dt", type=float, default=0.002, help="RK4 step in s (default 0.002, the paper pipeline's)")
    ap.add_argument("--chunk", type=int, default=44, help="trajectories per chunk (default 44)")
    ap.add_argument("--quick", action="store_true",
                    help="a small sweep: 5 masses x 4 initial errors over 1 s, in chunks of 10")
    args = ap.parse_args(argv)
    if args.quick:
        args.masses, args.per_mass, args.horizon, args.chunk = 5, 4, 1.0, 10
    ctjax.configure()
    from ctjax.io import write_table
    from ctjax.sweep import run_sweep

    args.output.mkdir(parents=True, exist_ok=True)
    masses = np.linspace(0.5, 1.5, args.masses) * 1.63
    spec = write_inputs(args.output, args.horizon, args.dt, masses, args.per_mass, args.chunk)
    store = args.output / "sweep_mass.zarr"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ctjax.ParamsWarning)
        report = run_sweep(spec, store, resume=True)
    import xarray as xr

    ds = xr.open_zarr(store)
    plot(ds, args.output / "sweep_mass.png")
    names = ds["status"].attrs["flag_meanings"].split()
    write_table(args.output / "sweep_mass.csv", {
        "m_Q": ds["m_Q"].values, "initial_beta1": ds["initial_beta1"].values, "initial_b1": ds["initial_b1"].values,
        "status": np.array([names[s] for s in ds["status"].values], dtype=object), "t_stop": ds["t_stop"].values,
        **{f"max_error_{a}": ds["max_tracking_error"].values[:, i] for i, a in enumerate(ctjax.ACTIVE_NAMES)},
        **{f"peak_{e}": ds["peak_effort"].values[:, i] for i, e in enumerate(("T1", "T2", "T3", "F1", "F2", "F3"))},
    })
    print(f"{store}: {int(ds.attrs['n'])} trajectories, status {report.status_counts}; "
          f"wrote {args.output / 'sweep_mass.png'}, {args.output / 'sweep_mass.csv'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
