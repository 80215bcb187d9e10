"""Minimum-effort motion to a goal pose of the platform Q.

Starts at rest at the home pose (docs/conventions.md) (b = --b-start m, beta = 0) and reaches, at
--horizon s and at rest, the pose of Q shifted by --goal DX DY DZ (m, world axes, y up)
from home with Euler angles --orientation PSI THETA PHI (rad), minimising the integral of
T1^2 + T2^2 + T3^2 + 0.01 (F1^2 + F2^2 + F3^2) (N m, N) with efforts piecewise linear on
--intervals intervals, the limits b_min <= b_i <= b_max, |beta_i| <= beta_max (from
--params) at every node, and the dynamics integrated by RK4 with step --dt s.

--method jax: ctjax's SQP solver (Gauss-Newton; with --hessian exact, Newton near the
solution; the limits as a working set of equalities; a filter, Levenberg-Marquardt
damping of rejected trials) on a multiple-shooting transcription, jit-compiled; --method ipopt: the same
discretised problem with CasADi and IPOPT (ctjax.ipopt_casadi: every RK4 stage's equations as
constraints of one large sparse NLP).

Writes to --output DIR: efforts.csv (t, T1..3, F1..3 at the nodes), motion.csv (every
RK4 step: t, beta1..3, b1..3, their rates, the 18 passive coordinates), nodes.csv,
history.csv (per iteration: cost, violation, ...), efforts.png, motion.png,
convergence.png and summary.json (cost, max_violation, iterations, compile_s, solve_s,
method, converged, the goal, the final pose error of a fine re-simulation).  A goal
outside the workspace is an error (exit 2, nothing written); limits that cannot be met
end with exit 2 and a message, with the best point found saved.  Every numeric option
is checked (finite, in range) while the command line is read; --b-start must lie within
[b_min, b_max]; a horizon of more than MAX_STEPS RK4 steps, or a dense KKT system of
more than MAX_MEMORY_BYTES, is refused before anything is compiled.  (--angles and --T
are the deprecated spellings of --orientation and --horizon.)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import numpy as np

from ctjax.cli._common import (
    MAX_MEMORY_BYTES,
    Background,
    add_alias,
    add_params_option,
    add_vector,
    check_steps,
    finite_float,
    load_params,
    positive_float,
    positive_int,
)
from ctjax.geometry import ACTIVE_NAMES, PASSIVE_NAMES
from ctjax.io import check_output, write_json, write_table
from ctjax.ipopt_casadi import BYTES_PER_STEP, CASADI_HESSIANS
from ctjax.optimize import (
    SolverOptions,
    TrajOptError,
    TrajOptProblem,
    check_goal,
    goal_pose,
    limit_violations,
    prepare_checks,
    segment_trajectory,
    verify,
)
from ctjax.robot import EFFORT_NAMES
from ctjax.workspace import singularity_warning

COMMAND = "optimize"
HELP = "minimum-effort efforts to reach a goal pose of Q at rest (ctjax solver or IPOPT)"

OUTPUT_FILES = ("efforts.csv", "nodes.csv", "motion.csv", "history.csv", "efforts.png",
                "motion.png", "convergence.png", "summary.json")


def kkt_bytes(n_intervals: int) -> int:
    """Estimated size of the solver's dense KKT matrix: (18 + 12 + 12) (n + 1) rows of float64."""
    return 8 * (42 * (n_intervals + 1)) ** 2


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = TrajOptProblem()
    add_vector(p, "--goal", ("DX", "DY", "DZ"), default=list(d.goal_shift),
               help="shift of Q from home, m (default "
               f"{' '.join(map(str, d.goal_shift))})")
    add_vector(p, "--orientation", ("PSI", "THETA", "PHI"), default=list(d.goal_angles),
               help="Euler angles of Q at the goal, rad "
               f"(default {' '.join(map(str, d.goal_angles))})")
    add_alias(p, "--angles", "--orientation", "orientation", nargs=3, type=finite_float,
              metavar=("PSI", "THETA", "PHI"))
    p.add_argument("--horizon", type=positive_float, default=d.T, metavar="S",
                   help=f"horizon, s (default {d.T})")
    add_alias(p, "--T", "--horizon", "horizon", type=positive_float)
    p.add_argument("--intervals", type=positive_int, default=d.n_intervals,
                   help=f"control intervals = shooting segments (default {d.n_intervals})")
    p.add_argument("--dt", type=positive_float, default=d.dt, help=f"RK4 step, s (default {d.dt})")
    p.add_argument("--b-start", type=positive_float, default=d.b_start,
                   help=f"b_i of the home start pose, m, within [b_min, b_max] (default {d.b_start})")
    p.add_argument("--method", choices=("jax", "ipopt"), default="jax",
                   help="ctjax's own solver (default) or CasADi + IPOPT")
    p.add_argument("--ipopt-hessian", choices=CASADI_HESSIANS, default=None,
                   help="with --method ipopt: the cost's Hessian only, as ctjax's default "
                   "(gauss-newton, the default) or IPOPT's L-BFGS approximation")
    p.add_argument("--max-iter", type=positive_int, default=None,
                   help="iteration limit (ctjax: trial points, accepted or not, default "
                   "150; IPOPT: iterations, default 500)")
    p.add_argument("--dynamics", choices=("fast", "reference"), default=None,
                   help="with --method jax: the rollouts' dynamics, ctjax.fast (default) or "
                   "the paper's reference formulation (same model to round-off, ~15x slower "
                   "Jacobians)")
    p.add_argument("--hessian", choices=("exact", "gauss-newton"), default=None,
                   help="with --method jax: Gauss-Newton throughout (default; cheap steps, "
                   "linear convergence), or Gauss-Newton then, once the violation is below "
                   "1e-3, the exact Lagrangian Hessian (a few Newton steps at the end, each "
                   "a reverse-mode pass through the rollouts; slower on the full problem)")
    p.add_argument("--quiet", action="store_true",
                   help="no per-iteration progress, nothing on stdout")
    add_params_option(p)
    p.add_argument("--output", required=True, type=Path, metavar="DIR",
                   help="output folder (created)")


def _solve_jax(params, problem, xa_goal, args):
    from ctjax.optimize import compile_solver, initial_guess, prepare_solver
    from ctjax.optimize.solver import TRIAL_LINE

    # progress=False always: a program with host callbacks (jax.debug.print) is neither kept by
    # the program store nor by XLA's cache, so every run would trace and compile it again; the
    # trial lines are printed from the returned history instead
    opts = SolverOptions(dynamics=args.dynamics, hessian=args.hessian,
                         **({} if args.max_iter is None else {"max_iter": args.max_iter}))
    t0 = time.perf_counter()
    ready = Background(prepare_solver, params, problem, opts, xa_goal)  # beside the start point
    init = initial_guess(params, problem, xa_goal, dynamics=opts.dynamics)
    ready.wait()
    solver = compile_solver(params, problem, opts, xa_goal, init)
    compile_s = time.perf_counter() - t0
    if not args.quiet:
        print(f"ctjax optimize: solving ({problem.n_intervals} intervals, at most "
              f"{opts.max_iter} trial points)", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    res = jax.block_until_ready(solver(params, xa_goal, init))
    solve_s = time.perf_counter() - t0
    it = int(res.iterations)
    h = res.history
    hist = {k: np.asarray(getattr(h, k))[:int(res.evaluations)] for k in h._fields}
    if not args.quiet:
        for i in range(len(hist["cost"])):
            print(TRIAL_LINE.format(i=i, c=hist["cost"][i], v=hist["violation"][i], g=hist["grad_norm"][i],
                                    st=hist["step"][i], a=hist["alpha"][i]))
    return dict(efforts=np.asarray(res.efforts), nodes=np.asarray(res.nodes),
                cost=float(res.cost), violation=float(res.violation), iterations=it,
                compile_s=compile_s, solve_s=solve_s, converged=bool(res.converged),
                history=hist)


def _solve_ipopt(params, problem, xa_goal, args):
    from ctjax.ipopt_casadi import CasadiIpopt

    kw = {} if args.max_iter is None else {"max_iter": args.max_iter}
    base = CasadiIpopt(params, problem, print_level=0 if args.quiet else 5,
                       hessian=args.ipopt_hessian, **kw)
    r = base.solve(np.asarray(xa_goal))
    hist = {k: np.asarray(r.history[k]) for k in ("cost", "violation", "grad_norm")}
    return dict(efforts=r.efforts, nodes=r.nodes, cost=r.cost, violation=r.violation,
                iterations=r.iterations, compile_s=r.build_s, solve_s=r.solve_s,
                converged=bool(r.success and r.violation <= 1e-6), history=hist,
                status=r.status)


def _prepare_outputs(params, problem, dynamics) -> None:
    """What the outputs need after the solve, made ready while it runs: the plotting module
    (matplotlib's import), the dense motion's and the re-simulation's programs."""
    import ctjax.plots.optimisation  # noqa: F401

    prepare_checks(params, problem, dynamics)


def run(args: argparse.Namespace) -> int:
    # options of the other method are an error, not silently ignored
    if args.method == "jax" and args.ipopt_hessian is not None:
        raise ValueError("--ipopt-hessian applies to --method ipopt only")
    if args.method == "ipopt" and args.dynamics is not None:
        raise ValueError("--dynamics applies to --method jax only (IPOPT uses the CasADi model)")
    if args.method == "ipopt" and args.hessian is not None:
        raise ValueError("--hessian applies to --method jax only (use --ipopt-hessian)")
    args.ipopt_hessian = args.ipopt_hessian or "gauss-newton"
    args.dynamics = args.dynamics or "fast"
    args.hessian = args.hessian or "gauss-newton"
    check_steps("the horizon", args.horizon, args.dt)
    if args.method == "ipopt":   # the lifted NLP holds every stage of every step
        check_steps("the horizon with --method ipopt", args.horizon, args.dt, bytes_per_step=BYTES_PER_STEP)
    if kkt_bytes(args.intervals) > MAX_MEMORY_BYTES:
        raise ValueError(f"--intervals {args.intervals}: the solver's dense KKT system would take about "
                         f"{kkt_bytes(args.intervals) / 2**30:.3g} GiB, more than the limit of "
                         f"{MAX_MEMORY_BYTES / 2**30:g} GiB; use fewer intervals")
    check_output(args.output, inputs=[("--params", args.params)], files=OUTPUT_FILES)
    params = load_params(args.params)
    try:
        problem = TrajOptProblem(T=args.horizon, n_intervals=args.intervals, dt=args.dt,
                                 b_start=args.b_start, goal_shift=tuple(args.goal),
                                 goal_angles=tuple(args.orientation))
    except ValueError as exc:
        raise ValueError(f"--horizon {args.horizon:g} / --intervals {args.intervals} / --dt {args.dt:g}: "
                         f"{exc}") from None
    b_lo, b_hi = (float(v) for v in problem.limits(params)[:2])
    if not b_lo <= args.b_start <= b_hi:
        raise ValueError(f"--b-start {args.b_start:g}: outside the stroke limits [{b_lo:g}, {b_hi:g}] m "
                         "of the parameters")
    pose = goal_pose(params, problem)
    try:
        xa_goal = check_goal(params, problem)
        limit_msg = None
    except TrajOptError as exc:
        if "outside the workspace" in str(exc):
            raise
        # the goal exists but breaks a limit: solve anyway and save the best point
        limit_msg = str(exc)
        from ctjax.optimize import goal_actuators
        xa_goal = goal_actuators(params, pose, problem.b_start)[0]
    out = args.output
    out.mkdir(parents=True, exist_ok=True)
    solver = _solve_jax if args.method == "jax" else _solve_ipopt
    outputs = Background(_prepare_outputs, params, problem, args.dynamics)  # while the solver works
    r = solver(params, problem, xa_goal, args)
    outputs.wait()
    from ctjax.plots.optimisation import plot_convergence, plot_efforts, plot_motion

    U, nodes = r["efforts"], r["nodes"]
    t_nodes = np.linspace(0.0, problem.T, problem.n_intervals + 1)
    write_table(out / "efforts.csv", {"t": t_nodes, **{n: U[:, i] for i, n in
                                                          enumerate(EFFORT_NAMES)}})
    write_table(out / "nodes.csv", {"t": t_nodes, **{n: nodes[:, i] for i, n in enumerate(
        (*ACTIVE_NAMES, *("d" + a for a in ACTIVE_NAMES)))}})
    t, X, q = segment_trajectory(params, problem, U, nodes, args.dynamics)
    cols = {"t": t}
    cols.update({n: X[:, i] for i, n in enumerate((*ACTIVE_NAMES,
                                                   *("d" + a for a in ACTIVE_NAMES)))})
    cols.update({n: q[:, i] for i, n in enumerate(PASSIVE_NAMES)})
    write_table(out / "motion.csv", cols)
    singularity_warning(params, q, t=t, what="the optimised motion")
    hist = r["history"]
    write_table(out / "history.csv", {"iteration": np.arange(len(hist["cost"])), **hist})
    plot_efforts(out / "efforts.png", t_nodes, U, label=args.method)
    plot_motion(out / "motion.png", t, q)
    plot_convergence(out / "convergence.png", {args.method: hist})
    check = verify(params, problem, U, np.asarray(xa_goal), pose)
    feasible = r["violation"] <= 1e-6 and not limit_msg
    summary = {
        "method": args.method, "dynamics": args.dynamics if args.method == "jax" else "casadi",
        "hessian": args.hessian if args.method == "jax" else args.ipopt_hessian,
        "cost": r["cost"], "max_violation": r["violation"],
        "iterations": r["iterations"], "compile_s": r["compile_s"], "solve_s": r["solve_s"],
        "converged": bool(r["converged"]), "feasible": bool(feasible),
        "goal_pose_Q": np.asarray(pose).tolist(), "goal_actuators": np.asarray(xa_goal).tolist(),
        "problem": {"T": problem.T, "n_intervals": problem.n_intervals, "dt": problem.dt,
                    "b_start": problem.b_start},
        "verification": check,
    }
    if "status" in r:
        summary["ipopt_status"] = r["status"]
    write_json(out / "summary.json", summary)
    print(f"{args.method}: cost {r['cost']:.6g}, max violation {r['violation']:.2e}, "
          f"{r['iterations']} iterations, compile {r['compile_s']:.1f} s, solve "
          f"{r['solve_s']:.2f} s; wrote {out}")
    if not feasible:
        why = limit_msg or ("no feasible motion found (max violation "
                            f"{r['violation']:.2e} > 1e-6)")
        bad = limit_violations(params, problem, np.asarray(xa_goal))
        raise TrajOptError(f"infeasible goal: {why}" + (f" [{'; '.join(bad)}]" if bad and
                           not limit_msg else "") + f"; best point found saved in {out}")
    return 0
