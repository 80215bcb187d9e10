"""The paper's Fig. 7 and Fig. 8 against two third-party engines, Pinocchio and MuJoCo.

The paper checks its model against Simscape Multibody: actuator efforts along Eq. 41
agree within about 1 % (Fig. 7: the efforts; Fig. 8: the error over time).  Here the
same robot, built independently in Pinocchio (``ctjax.bridges.pinocchio_bridge``:
tree RNEA plus six 3D closures, an algebraic result) and in MuJoCo
(``ctjax.bridges.mujoco_bridge``: a simulation in which stiff PD servos drive the
active joints along the path, as Simscape's motion input does, and the efforts they
apply are recorded), is compared with ctjax's virtual-work inverse dynamics (Eq. 40)
along Eq. 41 and Eq. 42.

Outputs in ``--output`` (default ``results/engine_validation``):

* ``fig7_eq41.png``, ``fig7_eq42.png`` — the six efforts, ctjax and both engines;
* ``fig8_eq41.png``, ``fig8_eq42.png`` — |engine − ctjax| in % of each effort's peak;
* ``convergence.png`` — MuJoCo's error against servo bandwidth and time step;
* ``efforts_eq41.csv``, ``efforts_eq42.csv`` — t and the efforts of all three;
* ``agreement.csv`` — engine × path × effort: max and RMS error, % of peak;
* ``convergence.csv`` — the convergence runs;

and the agreement table is printed.  Each MuJoCo run starts its servos at MuJoCo's own
effort for the path's acceleration at t = 0 (``track_path(..., hold_start=True)``), so the
recorded efforts start on the path's instead of rising from zero; MuJoCo's errors still skip
the first ``--settle`` s, where what is left of the servo's start-up transient decays (0.013 %
of each effort's peak at t = 0 along Eq. 41, from MuJoCo's soft closures).  MuJoCo needs
slightly changed inertias (``mujoco_bridge.adjust_inertia``); its error is given both
against ctjax on the paper's inertias (``mujoco``) and on the adjusted ones
(``mujoco (same inertias)``), and the change itself as ``inertia adjustment``.

Run: ``PYTHONPATH=. python experiments/engine_validation.py [--quick]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

import ctjax
from ctjax.bridges import agreement, percent_of_peak
from ctjax.bridges import mujoco_bridge as mjb
from ctjax.bridges import pinocchio_bridge as pnb
from ctjax.inverse_dynamics import follow_path
from ctjax.io import write_table
from ctjax.plots.engines import plot_convergence, plot_effort_errors, plot_efforts
from ctjax.trajectories import PATHS, sample

EFFORTS = ("T1", "T2", "T3", "F1", "F2", "F3")
CONVERGENCE_SETTLE = 0.05  # s: >= 125 time constants of the slowest servo of the study


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--output", type=Path, default=Path("results/engine_validation"),
                   help="folder for the PNG and CSV files")
    p.add_argument("--quick", action="store_true",
                   help="1 s of each path and a short convergence study (about 1 min)")
    p.add_argument("--t-end", type=float, default=None,
                   help="duration of each path, s (default 10, the paper's; 1 with --quick)")
    p.add_argument("--timestep", type=float, default=1e-4, help="MuJoCo time step, s")
    p.add_argument("--omega", type=float, default=5000.0,
                   help="servo bandwidth, rad/s (needs omega * timestep <= 0.6)")
    p.add_argument("--record-dt", type=float, default=1e-3,
                   help="spacing of the compared samples, s (a multiple of --timestep)")
    p.add_argument("--settle", type=float, default=None,
                   help="servo start-up time left out of MuJoCo's error, s "
                   "(default 50/omega: 50 time constants)")
    args = p.parse_args(argv)
    if args.settle is None:
        args.settle = 50.0 / args.omega
    return args


def run_path(name: str, params, adjusted, robot, args, t_end: float) -> dict:
    """Efforts along one paper path from ctjax, Pinocchio and MuJoCo."""
    path = PATHS[name]
    every = max(1, int(round(args.record_dt / args.timestep)))
    q0 = np.asarray(follow_path(params, np.asarray(path(0.0))[None]).check("start").q[0])
    t0 = time.perf_counter()
    mj = mjb.track_path(params, path, t_end, timestep=args.timestep, omega=args.omega,
                        q0=q0, record_every=every, hold_start=True)
    t_mj = time.perf_counter() - t0
    s = sample(path, mj.t)
    ref = ctjax.inverse_dynamics_path(params, s.xa, s.xad, s.xadd)
    jax.block_until_ready(ref)
    ref_adj = jax.block_until_ready(ctjax.inverse_dynamics_path(adjusted, s.xa, s.xad, s.xadd))
    for r in (ref, ref_adj):
        if not np.asarray(r.converged).all():
            raise RuntimeError(f"{name}: ctjax kinematics failed along the path")
    q = np.asarray(ref.q)
    every_50th = q[:: max(1, len(q) // 50)]
    closure = max(np.abs(pnb.closure_residual(robot, qk)).max() for qk in every_50th)
    eff_pin, lam_pin = pnb.inverse_dynamics_path(robot, q, s.xad, s.xadd)
    return dict(
        t=np.asarray(mj.t), ctjax=np.asarray(ref.efforts), ctjax_adj=np.asarray(ref_adj.efforts),
        pin=eff_pin, mujoco=mj.efforts, lam=np.asarray(ref.lam), lam_pin=lam_pin,
        settled=np.asarray(mj.t) >= args.settle, pin_closure=closure,
        mj_closure=float(mj.closure[np.asarray(mj.t) >= args.settle].max()),
        mj_tracking=np.abs(mj.tracking_error).max(axis=0), mj_seconds=t_mj)


def agreement_rows(name: str, r: dict) -> list[dict]:
    ok = r["settled"]
    pairs = [
        ("pinocchio", r["ctjax"], r["pin"], slice(None)),
        ("mujoco", r["ctjax"], r["mujoco"], ok),
        ("mujoco (same inertias)", r["ctjax_adj"], r["mujoco"], ok),
        ("inertia adjustment", r["ctjax"], r["ctjax_adj"], slice(None)),
    ]
    rows = []
    for engine, ref, other, sel in pairs:
        mx, rms = agreement(ref[sel], other[sel])
        for j, e in enumerate(EFFORTS):
            rows.append(dict(engine=engine, path=name, effort=e, max_pct=mx[j], rms_pct=rms[j]))
    return rows


def convergence(params, adjusted, args, t_end: float) -> list[dict]:
    """MuJoCo's error along Eq. 41 for several servo bandwidths and time steps."""
    runs = [(2500.0, 2.5e-5), (5000.0, 2.5e-5), (1e4, 2.5e-5), (2e4, 2.5e-5),
            (5000.0, 1e-4), (5000.0, 5e-5)]
    out = []
    for omega, dt in runs:
        every = max(1, int(round(1e-3 / dt)))
        mj = mjb.track_path(params, PATHS["eq41"], t_end, timestep=dt, omega=omega,
                            record_every=every, hold_start=True)
        s = sample("eq41", mj.t)
        ref = np.asarray(ctjax.inverse_dynamics_path(adjusted, s.xa, s.xad, s.xadd).efforts)
        ok = mj.t >= CONVERGENCE_SETTLE
        mx, rms = agreement(ref[ok], mj.efforts[ok])
        out.append(dict(omega=omega, timestep=dt, max_pct=float(mx.max()),
                        rms_pct=float(rms.max()),
                        **{f"max_{e}": mx[j] for j, e in enumerate(EFFORTS)},
                        tracking=float(np.abs(mj.tracking_error[ok]).max())))
        print(f"  omega = {omega:7.0f} rad/s, dt = {dt:.1e} s: worst max error "
              f"{mx.max():.2e} % of peak, worst RMS {rms.max():.2e} %")
    return out


def main(argv=None) -> int:
    ctjax.configure()  # compilation cache, one XLA thread (ctjax/runtime.py)
    args = parse_args(argv)
    # Measured: with asynchronous CPU dispatch this script hung for good, twice in five
    # runs, on a 2-core machine, in np.asarray of an inverse_dynamics_path result while
    # a second one was queued (every XLA thread idle).  Synchronous dispatch costs
    # nothing here (each call is consumed at once).
    jax.config.update("jax_cpu_enable_async_dispatch", False)
    t_end = args.t_end if args.t_end is not None else (1.0 if args.quick else 10.0)
    out = Path(args.output)
    params = ctjax.Params.paper()
    adjusted = mjb.adjusted_params(params)
    robot = pnb.build_model(params)
    rows, results = [], {}
    for name in ("eq41", "eq42"):
        print(f"{name}: MuJoCo run of {t_end:g} s (dt = {args.timestep:g} s, "
              f"omega = {args.omega:g} rad/s), ctjax and Pinocchio inverse dynamics ...")
        r = run_path(name, params, adjusted, robot, args, t_end)
        results[name] = r
        rows += agreement_rows(name, r)
        lam_err = 100 * np.abs(r["lam_pin"] - r["lam"]).max() / np.abs(r["lam"]).max()
        print(f"  MuJoCo {r['mj_seconds']:.1f} s wall; loop closure: Pinocchio "
              f"{r['pin_closure']:.1e} m, MuJoCo {r['mj_closure']:.1e} m; servo tracking error "
              f"{r['mj_tracking'].max():.1e}; lambda, Pinocchio vs ctjax: {lam_err:.1e} % of peak")
        lam_rms = 100 * np.sqrt(np.mean((r["lam_pin"] - r["lam"]) ** 2)) / np.abs(r["lam"]).max()
        rows.append(dict(engine="pinocchio lambda", path=name, effort="all 18",
                         max_pct=lam_err, rms_pct=lam_rms))
        cols = {"t": r["t"]}
        for key, label in (("ctjax", "ctjax"), ("pin", "pinocchio"), ("mujoco", "mujoco")):
            cols.update({f"{e}_{label}": r[key][:, j] for j, e in enumerate(EFFORTS)})
        write_table(out / f"efforts_{name}.csv", cols)
        title = f"{name}: actuator efforts, ctjax vs Pinocchio and MuJoCo (paper's Fig. 7)"
        plot_efforts(out / f"fig7_{name}.png", r["t"], r["ctjax"],
                     {"Pinocchio": (r["t"], r["pin"]), "MuJoCo (servo)": (r["t"], r["mujoco"])},
                     title)
        ok = r["settled"]
        plot_effort_errors(
            out / f"fig8_{name}.png",
            {"Pinocchio": (r["t"], percent_of_peak(r["ctjax"], r["pin"])),
             "MuJoCo": (r["t"][ok], percent_of_peak(r["ctjax"], r["mujoco"])[ok]),
             "MuJoCo vs ctjax on MuJoCo's inertias":
                 (r["t"][ok], percent_of_peak(r["ctjax_adj"], r["mujoco"])[ok])},
            f"{name}: |engine - ctjax| in % of each effort's peak (paper's Fig. 8)")

    write_table(out / "agreement.csv", {
        k: [row[k] for row in rows] for k in ("engine", "path", "effort", "max_pct", "rms_pct")})
    print_table(rows)

    conv_t = 0.2 if args.quick else 1.0
    print(f"convergence along eq41 ({conv_t:g} s, against ctjax on the same inertias):")
    conv = convergence(params, adjusted, args, conv_t)
    write_table(out / "convergence.csv", {k: [c[k] for c in conv] for k in conv[0]})
    plot_convergence(out / "convergence.png", conv)
    print(f"wrote {out}/: fig7_*.png, fig8_*.png, convergence.png, efforts_*.csv, "
          "agreement.csv, convergence.csv")
    return 0


def print_table(rows: list[dict]) -> None:
    print("\nagreement with ctjax (virtual work), % of each effort's peak: max / RMS")
    head = f"{'engine':24s} {'path':5s} " + " ".join(f"{e:>19s}" for e in EFFORTS)
    print(head)
    keys = []
    for r in rows:
        if r["effort"] in EFFORTS and (r["engine"], r["path"]) not in keys:
            keys.append((r["engine"], r["path"]))
    for engine, path in keys:
        cells = {r["effort"]: r for r in rows if r["engine"] == engine and r["path"] == path}
        print(f"{engine:24s} {path:5s} " + " ".join(
            f"{cells[e]['max_pct']:9.2e}/{cells[e]['rms_pct']:9.2e}" for e in EFFORTS))
    for r in rows:
        if r["effort"] not in EFFORTS:
            print(f"{r['engine']:24s} {r['path']:5s} all 18 reactions: max {r['max_pct']:.2e} %, "
                  f"RMS {r['rms_pct']:.2e} % of the peak |lambda|")


if __name__ == "__main__":
    raise SystemExit(main())
