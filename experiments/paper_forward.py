"""Reproduce the paper's inverse-then-forward check (Fig. 9–12) along Eq. 42.

Virtual-work efforts (Eq. 40) along the Eq. 42 actuator path are fed into the forward
dynamics of the reduced model (Eq. 36, RK4):

* open loop (efforts as pure functions of time): under gravity the mechanism is
  unstable, round-off grows exponentially; the growth rate is fitted and compared with
  the largest eigenvalue of the linearised dynamics, and the replay is shown up to where it
  stops (a vertical line with its status), the horizon where it agrees (error < 1e-3) in
  the summary;
* closed loop: the same feed-forward plus PD tracking feedback, for the full 10 s.

Fig. 10-12 put under each quantity its tracking error |simulated - desired| on a log scale
(under each effort, the PD share |applied - virtual work|): at plotting resolution the
desired, closed-loop and open-loop curves lie on top of each other.

Writes fig10_link_angles.png/.csv (Fig. 10), fig11_planes.png/.csv (Fig. 11),
fig12_efforts.png/.csv (Fig. 12), error_growth.png and summary.json to --output.

With --batch B it also runs the batch example: a sweep of B platform masses m_Q
(0.5x to 2x the paper's) along Eq. 42 in closed loop with the nominal feed-forward, as
one vmapped call (``ctjax.stack_params``), and reports the tracking error per mass and
the throughput in trajectory-steps per second (batch.csv, batch.json).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import ctjax
from ctjax.io import atomic_path, write_table
from ctjax.paper import paper_forward_check, paper_pd_gains, write_paper_check
from ctjax.plots.simulation import plot_paper_check
from ctjax.simulation import pd_feedback, simulate
from ctjax.trajectories import PATHS, sample


def batch_example(params, folder: Path, batch: int, duration: float, dt: float,
                  chunk_size: int | None) -> dict:
    """Closed-loop Eq. 42 for ``batch`` platform masses in one call; throughput."""
    n = int(round(duration / dt))
    t_fine = np.linspace(0.0, n * dt, 2 * n + 1)
    s = sample("eq42", t_fine)
    idr = ctjax.inverse_dynamics_path(params, s.xa, s.xad, s.xadd)
    masses = np.linspace(0.5, 2.0, batch) * float(params.m_Q)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ctjax.ParamsWarning)
        P = ctjax.stack_params([params.replace(m_Q=m) for m in masses])
    Kp, Kd = paper_pd_gains(params)
    x0 = jnp.concatenate([s.xa[0], s.xad[0]])
    kw = dict(dt=dt, n_steps=n, x0=jnp.broadcast_to(x0, (batch, 12)),
              xp0=jnp.broadcast_to(idr.q[0, :18], (batch, 18)), feedback=pd_feedback(PATHS["eq42"]),
              feedback_args=(Kp, Kd), chunk_size=chunk_size, progress=True)
    t_c = time.perf_counter()
    res = simulate(P, (t_fine, idr.efforts), **kw)  # first call: compile + run
    jax.block_until_ready(res.x)
    first = time.perf_counter() - t_c
    t_r = time.perf_counter()
    res = simulate(P, (t_fine, idr.efforts), **kw)
    jax.block_until_ready(res.x)
    run = time.perf_counter() - t_r
    dev = jax.devices()[0]
    # Error over the rows each trajectory reached (later rows repeat its last state).
    err = np.abs(np.asarray(res.x[:, :, :6]) - np.asarray(s.xa[::2])[None])
    err = np.where(np.asarray(res.valid)[:, :, None], err, 0.0)
    out = {
        "batch": batch, "steps": n, "dt_s": dt, "chunk_size": chunk_size,
        "machine": f"{platform.processor() or platform.machine()}, {dev.platform} "
                   f"x{len(jax.devices())} ({dev.device_kind}), {os.cpu_count()} CPU cores",
        "compile_plus_first_run_s": first, "run_s": run,
        "trajectory_steps_per_s": batch * n / run,
        "status": [ctjax.simulation.status_name(c) for c in np.asarray(res.status)],
    }
    write_table(folder / "batch.csv", {
        "m_Q": masses, "max_error_rad": err[:, :, :3].max(axis=(1, 2)),
        "max_error_m": err[:, :, 3:].max(axis=(1, 2)),
        "t_stop": np.asarray(res.t_stop),
        "status": np.array(out["status"], dtype=object)})
    with atomic_path(folder / "batch.json") as tmp:
        tmp.write_text(json.dumps(out, indent=2) + "\n")
    return out


def main(argv: list[str] | None = None) -> int:
    ctjax.configure()  # compilation cache, one XLA thread (ctjax/runtime.py)
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--output", type=Path, required=True, help="output folder")
    ap.add_argument("--quick", action="store_true", help="2 s horizon, dt = 0.005 s")
    ap.add_argument("--dt", type=float, default=0.002, help="RK4 step in s (default 0.002)")
    ap.add_argument("--duration", type=float, default=10.0, help="horizon in s (default 10)")
    ap.add_argument("--omega", type=float, default=30.0,
                    help="PD loop bandwidth in rad/s (default 30; gains from M̃ at home)")
    ap.add_argument("--batch", type=int, default=0, metavar="B",
                    help="also run the mass-sweep batch example with B trajectories")
    ap.add_argument("--batch-duration", type=float, default=1.0,
                    help="horizon of the batch example in s (default 1)")
    ap.add_argument("--chunk-size", type=int, default=None,
                    help="batch example: trajectories per chunk (default: all at once)")
    ap.add_argument("--no-linearised", action="store_true",
                    help="skip the eigenvalues of the linearised dynamics")
    args = ap.parse_args(argv)
    duration, dt = (2.0, 0.005) if args.quick else (args.duration, args.dt)
    params = ctjax.Params.paper()
    t0 = time.perf_counter()
    check = paper_forward_check(params, "eq42", duration=duration, dt=dt, omega=args.omega,
                                linearised=not args.no_linearised, progress=True)
    files = write_paper_check(check, args.output) + plot_paper_check(check, args.output)
    s = check.summary
    print(f"Eq. 42, {s['duration_s']} s at dt = {dt} s ({time.perf_counter() - t0:.1f} s wall)")
    print(f"  open loop: error growth rate {s['growth_rate_per_s']:.3g} 1/s (fit over "
          f"t in [{s['fit_window_s'][0]:.3g}, {s['fit_window_s'][1]:.3g}] s), doubling time "
          f"{s['doubling_time_s']:.3g} s; agreement < {s['agreement_tol']:g} up to "
          f"{s['agreement_horizon_s']:.3g} s; status {s['open_loop_status']} "
          f"at {s['open_loop_stop_s']:.4g} s")
    if "linearised_rate_max_per_s" in s:
        print(f"  linearised dynamics: largest Re(eig) {s['linearised_rate_max_per_s']:.3g} 1/s "
              f"(max along the path), {s['linearised_rate_mean_per_s']:.3g} 1/s (mean)")
    print(f"  closed loop (omega = {s['omega_rad_s']} rad/s, zeta = {s['zeta']}): Kp = "
          f"{np.round(s['Kp'], 1).tolist()}, Kd = {np.round(s['Kd'], 2).tolist()}; max error "
          f"{s['closed_loop_max_error_rad']:.3g} rad, {s['closed_loop_max_error_m']:.3g} m "
          f"(rms {s['closed_loop_rms_error_rad']:.3g} rad, {s['closed_loop_rms_error_m']:.3g} m); "
          f"status {s['closed_loop_status']}; max loop residual {s['max_loop_residual_m']:.2g} m")
    if args.batch:
        b = batch_example(params, args.output, args.batch, args.batch_duration, dt,
                          args.chunk_size)
        print(f"  batch: {b['batch']} masses x {b['steps']} steps in {b['run_s']:.2f} s = "
              f"{b['trajectory_steps_per_s']:.4g} trajectory-steps/s on {b['machine']}; "
              f"statuses {sorted(set(b['status']))}")
        files += [args.output / "batch.csv", args.output / "batch.json"]
    for f in files:
        print(f"  wrote {f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
