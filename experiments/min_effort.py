"""Minimum-effort motion to a goal pose (no paper figure: an extension of the
paper's inverse/forward dynamics study, Fig. 9-12, to optimal control).

Solves the benchmark problem (``ctjax.optimize.TrajOptProblem`` defaults: from home at
b = 0.35 m to Q shifted by (+0.03, +0.02, -0.02) m with thetaQ = +0.30 rad, at rest, in
1 s) with ctjax's solver and with CasADi + IPOPT from the same start point, and writes:

* ``min_effort_efforts.png`` — both solvers' efforts (IPOPT dashed);
* ``min_effort_motion.png`` — the pose of Q and P along ctjax's optimal motion;
* ``min_effort_convergence.png`` — cost and violation per iteration, both solvers;
* ``min_effort.json`` — cost, violation, iterations, times of both, the cost against the
  known optimum (full problem) and the re-simulation check (fine fixed-step RK4 from the
  start, single shooting).

``--no-ipopt`` leaves the IPOPT baseline out (the reproduction runs it so: on the full problem
that baseline takes longer than the whole reproduction; ``benchmarks/trajopt.py`` times it).
``--quick`` solves the small problem of the tests (T = 0.15 s, 3 intervals) instead.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import numpy as np

import ctjax
from ctjax.io import atomic_path
from ctjax.ipopt_baseline import IpoptBaseline
from ctjax.optimize import (
    SolverOptions,
    TrajOptProblem,
    check_goal,
    compile_solver,
    goal_pose,
    initial_guess,
    segment_trajectory,
    verify,
)
from ctjax.plots.optimisation import plot_convergence, plot_efforts, plot_motion

# The full problem's optimum, found by ctjax's solver and reached independently by CasADi + IPOPT
# (docs/optimisation.md, "Results"): the reproduction reports its cost against it.
KNOWN_OPTIMUM = 6.4749834516
# Relative agreement expected with it: the optimum is printed to 11 significant digits, and the
# solver's stopping tolerance moves the cost by far less than that.
KNOWN_OPTIMUM_RTOL = 1e-9

SMALL = TrajOptProblem(T=0.15, n_intervals=3, dt=0.05, goal_shift=(0.01, 0.005, -0.005),
                       goal_angles=(0.0, 0.05, 0.0))


def main(argv: list[str] | None = None) -> dict:
    ctjax.configure()  # compilation cache, one XLA thread (ctjax/runtime.py)
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--output", type=Path, required=True, help="output folder")
    ap.add_argument("--quick", action="store_true", help="small problem (seconds, not minutes)")
    ap.add_argument("--no-ipopt", action="store_true", help="skip the IPOPT baseline")
    args = ap.parse_args(argv)
    params = ctjax.Params.paper()
    problem = SMALL if args.quick else TrajOptProblem()
    xa = check_goal(params, problem)
    init = jax.block_until_ready(initial_guess(params, problem, xa))
    opts = SolverOptions()
    solver = compile_solver(params, problem, opts, xa, init)
    compile_s = solver.compile_s
    t0 = time.perf_counter()
    r = jax.block_until_ready(solver(params, xa, init))
    solve_s = time.perf_counter() - t0
    it = int(r.iterations)
    n_trials = int(r.evaluations)  # history rows: one per trial point
    hist = {"ctjax": {k: np.asarray(getattr(r.history, k))[:n_trials]
                      for k in ("cost", "violation")}}
    out = {"ctjax": {"cost": float(r.cost), "max_violation": float(r.violation),
                     "iterations": it, "compile_s": compile_s, "solve_s": solve_s,
                     "converged": bool(r.converged)}}
    if not args.quick:
        rel = abs(float(r.cost) - KNOWN_OPTIMUM) / KNOWN_OPTIMUM
        out["known_optimum"] = {"cost": KNOWN_OPTIMUM, "relative_difference": rel,
                                "agrees": bool(rel <= KNOWN_OPTIMUM_RTOL), "rtol": KNOWN_OPTIMUM_RTOL}
    U = np.asarray(r.efforts)
    others = []
    if not args.no_ipopt:
        ip = IpoptBaseline(params, problem).solve(np.asarray(xa), tuple(np.asarray(v)
                                                                       for v in init))
        out["ipopt"] = {"cost": ip.cost, "max_violation": ip.violation,
                        "iterations": ip.iterations, "compile_s": ip.build_s,
                        "solve_s": ip.solve_s, "converged": ip.success}
        out["relative_cost_difference"] = abs(ip.cost - float(r.cost)) / ip.cost
        hist["ipopt"] = ip.history
        others.append(("IPOPT", ip.efforts))
    out["verification"] = verify(params, problem, U, np.asarray(xa), goal_pose(params, problem))
    d = args.output
    d.mkdir(parents=True, exist_ok=True)
    t_nodes = np.linspace(0, problem.T, problem.n_intervals + 1)
    plot_efforts(d / "min_effort_efforts.png", t_nodes, U, "ctjax", others)
    t, _, q = segment_trajectory(params, problem, U, np.asarray(r.nodes))
    plot_motion(d / "min_effort_motion.png", t, q)
    plot_convergence(d / "min_effort_convergence.png", hist, None if args.quick else KNOWN_OPTIMUM)
    with atomic_path(d / "min_effort.json") as tmp:
        tmp.write_text(json.dumps(out, indent=2))
    print(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
