"""Forward-dynamics simulation of the reduced model (Eq. 36) from tabulated efforts.

  ctjax simulate --input E.csv [--initial S0.json] [--params P] [--dt 0.001]
                 [--method rk4|adaptive [--rtol 1e-8] [--atol 1e-10]] --output S.csv

E.csv has columns t, T1, T2, T3, F1, F2, F3 (s; N m about the beta axes, N along the
rails), linearly interpolated between rows; the simulation starts at the first row's t
and runs to the last row's (when dt does not divide the span, the last step passes it
by less than dt, with the efforts held at the last row's values).  S0.json gives the
initial actuator state as keys beta1..3, b1..3 (rad, m) and dbeta1..3, db1..3 (rad/s,
m/s); absent keys default to rest at the home pose (docs/conventions.md) with b = 0.35 m.
Integration: fixed-step RK4 (or, with --method adaptive, Dormand-Prince 5(4) with its
local error per step below atol + rtol |x|, rows every dt s), the passive coordinates
closed by forward kinematics at every stage; --dynamics reference runs the paper's formulation as written instead of
ctjax.fast (the same results to round-off, about 6 times slower: 2.6 ms against 0.42 ms
per RK4 step).

S.csv has t, the actuator positions and velocities (beta1..b3, dbeta1..db3), the 18
passive coordinates (xQ..ad3, names of docs/conventions.md) and a status column.  A run that fails
(singular configuration, kinematics not converged, non-finite state) keeps every row
up to the failure: those rows say "ok" and the last one names the reason; the command
then prints the reason and the time and exits with status 1 (the file is still
written atomically).  A run of more than MAX_STEPS (10^7) steps, or whose results
would take more than MAX_MEMORY_BYTES (4 GiB), is refused before anything is compiled.
(--efforts is the deprecated spelling of --input.)

  ctjax simulate --paper eq42 --output DIR [--quick]

runs the paper's Fig. 9-12 pipeline instead: virtual-work efforts along Eq. 42, then
forward simulation open-loop and with PD tracking feedback added to the feed-forward;
writes fig10/11/12 PNGs and CSVs and summary.json (growth rate, tracking error) to DIR.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ctjax.backend import BACKENDS as DYNAMICS
from ctjax.cli._common import add_alias, add_params_option, check_steps, load_params, positive_float
from ctjax.geometry import ACTIVE_NAMES, PASSIVE_NAMES
from ctjax.io import InputError, check_output, read_json, read_table, write_table
from ctjax.robot import EFFORT_NAMES
from ctjax.simulation.adaptive import ATOL, RTOL
from ctjax.simulation.batch import METHODS
from ctjax.trajectories import PATHS
from ctjax.workspace import singularity_warning

COMMAND = "simulate"
HELP = ("forward-dynamics simulation from tabulated efforts (CSV in, CSV out), or the "
        "Fig. 9-12 pipeline")

RATE_NAMES = tuple("d" + n for n in ACTIVE_NAMES)
STATE_NAMES = (*ACTIVE_NAMES, *RATE_NAMES)
DEFAULT_B = 0.35  # m: home pose of docs/conventions.md
# float64 values kept per step: t, state (12), passive coordinates (18), residual, valid
BYTES_PER_STEP = 8 * (1 + 12 + 18 + 2)
PAPER_FILES = ("fig10_link_angles.csv", "fig11_planes.csv", "fig12_efforts.csv", "summary.json")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--input", dest="efforts", type=Path, metavar="E.csv",
                   help="efforts: columns t, " + ", ".join(EFFORT_NAMES) + " (s, N m, N)")
    add_alias(p, "--efforts", "--input", "efforts", type=Path, metavar="E.csv")
    p.add_argument("--initial", type=Path, metavar="S0.json", default=None,
                   help="initial state, keys " + ", ".join(STATE_NAMES) + " (rad, m, rad/s, "
                   "m/s); missing keys: rest at home with b = 0.35 m")
    add_params_option(p)
    p.add_argument("--dt", type=positive_float, default=None,
                   help="RK4 step in s (default 0.001; with --paper 0.002)")
    p.add_argument("--output", required=True, type=Path, metavar="S.csv|DIR",
                   help="output CSV (or, with --paper, the output folder)")
    p.add_argument("--paper", choices=sorted(PATHS), default=None,
                   help="run the paper's inverse-then-forward pipeline (Fig. 9-12) along "
                   "this path (eq42 is the paper's) instead of --input")
    p.add_argument("--quick", action="store_true",
                   help="with --paper: 2 s horizon and dt = 0.005 s (a smoke run)")
    p.add_argument("--method", choices=METHODS, default="rk4",
                   help="integrator: rk4 (fixed step dt, default) or adaptive (Dormand-Prince "
                   "5(4) with error control; dt is then the interval between output rows)")
    p.add_argument("--rtol", type=positive_float, default=None,
                   help=f"with --method adaptive: relative tolerance per step (default {RTOL:g})")
    p.add_argument("--atol", type=positive_float, default=None,
                   help="with --method adaptive: absolute tolerance per step, in the states' "
                   f"units (rad, m, rad/s, m/s; default {ATOL:g})")
    p.add_argument("--dynamics", choices=DYNAMICS, default="fast",
                   help="model implementation: fast (ctjax.fast, default) or reference (the "
                   "paper's formulation as written, ~6x slower); the same results to round-off")


def read_initial(path: Path) -> np.ndarray:
    """Initial state (12,) from a JSON object with keys beta1..db3 (missing: home, rest)."""
    data = read_json(path, "--initial")
    if not isinstance(data, dict):
        raise InputError(f"{path}: must hold a JSON object with keys {list(STATE_NAMES)}")
    unknown = sorted(set(data) - set(STATE_NAMES))
    if unknown:
        raise InputError(f"{path}: unknown key(s) {unknown}; valid keys are {list(STATE_NAMES)}")
    x0 = np.concatenate([np.zeros(3), np.full(3, DEFAULT_B), np.zeros(6)])
    for i, name in enumerate(STATE_NAMES):
        if name in data:
            v = data[name]
            if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
                raise InputError(f"{path}: key {name!r}: {v!r} is not a finite number")
            x0[i] = float(v)
    return x0


def run(args: argparse.Namespace) -> int:
    if args.method != "adaptive" and (args.rtol is not None or args.atol is not None):
        raise ValueError("--rtol and --atol apply to --method adaptive only")
    if args.paper is not None:
        if args.method != "rk4":
            raise ValueError("--method adaptive applies to --input runs; the --paper pipeline runs RK4")
        return _run_paper(args)
    if args.efforts is None:
        raise ValueError("give --input E.csv (or --paper eq42 for the Fig. 9-12 pipeline)")
    if args.quick:
        raise ValueError("--quick applies to --paper only")
    dt = 0.001 if args.dt is None else args.dt
    check_output(args.output, inputs=[("--input", args.efforts), ("--initial", args.initial),
                                      ("--params", args.params)])

    from ctjax.kinematics import KinematicsError
    from ctjax.simulation import STATUS_NAMES, STATUS_OK, simulate
    from ctjax.simulation.inputs import close_loops

    params = load_params(args.params)
    x0 = read_initial(args.initial) if args.initial is not None else np.concatenate(
        [np.zeros(3), np.full(3, DEFAULT_B), np.zeros(6)])
    table = read_table(args.efforts, ("t", *EFFORT_NAMES))
    t = table["t"]
    if len(t) < 2:
        raise InputError(f"{args.efforts}: needs at least two rows (a start and an end time)")
    u = np.column_stack([table[n] for n in EFFORT_NAMES])
    duration = float(t[-1] - t[0])
    n_steps = check_steps(f"the simulation of {args.efforts}", duration, dt, bytes_per_step=BYTES_PER_STEP)
    sol = close_loops(params, x0[:6], None, args.dynamics)
    if not bool(sol.converged):
        where = args.initial if args.initial is not None else "the default initial state"
        raise KinematicsError(
            f"{where}: the robot does not assemble at actuators "
            f"{dict(zip(ACTIVE_NAMES, np.round(x0[:6], 6).tolist(), strict=True))} "
            f"(loop-closure residual {float(sol.residual):.3e} m); no output written")
    tolerances = {k: v for k, v in (("rtol", args.rtol), ("atol", args.atol)) if v is not None}
    res = simulate(params, (t, u), dt=dt, n_steps=n_steps, x0=x0, xp0=np.asarray(sol.q)[:18],
                   dynamics=args.dynamics, method=args.method, **tolerances)
    valid = np.asarray(res.valid)
    n = int(valid.sum())
    times = np.asarray(res.t)[:n]
    X = np.asarray(res.x)[:n]
    XP = np.asarray(res.xp)[:n]
    code = int(res.status)
    status = np.array(["ok"] * n, dtype=object)
    if code != STATUS_OK:
        status[-1] = STATUS_NAMES[code]
    cols: dict[str, np.ndarray] = {"t": times}
    cols.update({name: X[:, i] for i, name in enumerate(STATE_NAMES)})
    cols.update({name: XP[:, i] for i, name in enumerate(PASSIVE_NAMES)})
    cols["status"] = status
    write_table(args.output, cols)
    if n:
        singularity_warning(params, np.concatenate([XP, X[:, :6]], axis=1), t=times, what="the simulation")
    if code != STATUS_OK:
        print(f"ctjax simulate: the simulation stopped at t = {float(res.t_stop):.6g} s: "
              f"{STATUS_NAMES[code]} (the next step failed); wrote {n} rows up to there "
              f"to {args.output}", file=sys.stderr)
        return 1
    how = "" if args.method == "rk4" else f" (adaptive: {int(res.n_steps)} steps)"
    print(f"wrote {args.output}: {n} rows, t = {times[0]:.6g} .. {times[-1]:.6g} s, dt = "
          f"{dt:g} s{how}; max loop-closure residual {float(np.max(np.asarray(res.residual))):.2e} m")
    return 0


def _run_paper(args: argparse.Namespace) -> int:
    from ctjax.paper import paper_forward_check, write_paper_check
    from ctjax.plots.simulation import plot_paper_check

    if args.efforts is not None or args.initial is not None:
        raise ValueError("--paper runs its own efforts and start: drop --input / --initial")
    if args.quick and args.dt is not None:
        raise ValueError("--quick sets dt = 0.005 s: drop --dt")
    # The pipeline's default step is 0.002 s (tabulated every 0.001 s); --dt overrides it.
    kwargs = {"duration": 2.0, "dt": 0.005} if args.quick else {"dt": 0.002 if args.dt is None else args.dt}
    duration = kwargs.get("duration", 10.0)
    check_steps(f"the {args.paper} pipeline", duration, kwargs["dt"], bytes_per_step=4 * BYTES_PER_STEP)
    pngs = ("fig10_link_angles.png", "fig11_planes.png", "fig12_efforts.png", "error_growth.png")
    check_output(args.output, inputs=[("--params", args.params)], files=PAPER_FILES + pngs)
    params = load_params(args.params)
    check = paper_forward_check(params, args.paper, progress=not args.quiet, dynamics=args.dynamics,
                                **kwargs)
    files = write_paper_check(check, args.output)
    files += plot_paper_check(check, args.output)
    s = check.summary
    print(f"open-loop error growth rate {s['growth_rate_per_s']:.3g} 1/s (doubling every "
          f"{s['doubling_time_s']:.3g} s); open-loop agreement < {s['agreement_tol']:g} up to "
          f"t = {s['agreement_horizon_s']:.3g} s; closed-loop max tracking error "
          f"{s['closed_loop_max_error_rad']:.3g} rad, {s['closed_loop_max_error_m']:.3g} m")
    for f in files:
        print(f"wrote {f}")
    return 0
