"""The minimum-effort problem solved by ctjax and by CasADi + IPOPT.

Same machine, same run, same discretised problem (the defaults of
``ctjax.optimize.TrajOptProblem``: T = 1 s, 50 intervals, RK4 1 ms) and the same start
point (the quintic rest-to-rest guess with its inverse-dynamics efforts).  Prints side
by side: cost, constraint violation, iterations, compile (or NLP build) time, solve
time; then a batch of goals (default 64) solved by one vmapped ctjax call against the
same goals solved one after another by IPOPT (``--ipopt-batch K`` solves only the first
K of them and reports the time per goal of those).

    PYTHONPATH=. python benchmarks/trajopt.py                 # full problem
    PYTHONPATH=. python benchmarks/trajopt.py --quick         # the test's small problem
    PYTHONPATH=. python benchmarks/trajopt.py --batch 0       # no batch part
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import ctjax
from ctjax import fast
from ctjax.ipopt_baseline import IpoptBaseline
from ctjax.optimize import (
    SolverOptions,
    TrajOptProblem,
    check_goal,
    compile_solver,
    goal_actuators,
    goal_pose,
    initial_guess,
)

SMALL = TrajOptProblem(T=0.15, n_intervals=3, dt=0.05, goal_shift=(0.01, 0.005, -0.005),
                       goal_angles=(0.0, 0.05, 0.0))


def batch_goals(params, problem, n, seed=0):
    """``n`` goal actuator sets (n, 6): the problem's goal with its shift jittered by
    ±5 mm and thetaQ by ±0.05 rad (all reachable and inside the limits)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        shift = np.asarray(problem.goal_shift) + rng.uniform(-0.005, 0.005, 3)
        ang = np.asarray(problem.goal_angles) + np.array([0.0, rng.uniform(-0.05, 0.05), 0.0])
        p = dataclasses.replace(problem, goal_shift=tuple(shift), goal_angles=tuple(ang))
        out.append(np.asarray(check_goal(params, p)))
    return np.stack(out)


def main(argv=None):
    ctjax.configure(cache=False)  # one XLA thread; no disk cache: compile times are measured
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="the small test problem")
    ap.add_argument("--batch", type=int, default=64, help="goals in the batch part (0: skip)")
    ap.add_argument("--ipopt-batch", type=int, default=None,
                    help="IPOPT solves of the batch part actually run (default: all)")
    ap.add_argument("--jax-max-iter", type=int, default=None, help="ctjax trial-point limit")
    ap.add_argument("--jax-hessian", default="gauss-newton", choices=("exact", "gauss-newton"),
                    help="ctjax's Hessian (SolverOptions.hessian)")
    ap.add_argument("--progress", action="store_true", help="print each solver's iterations")
    ap.add_argument("--ipopt-hessian", default="exact", choices=("exact", "limited-memory"))
    ap.add_argument("--ipopt-max-time", type=float, default=None,
                    help="IPOPT wall-time limit per solve, s (its time is then a lower bound)")
    ap.add_argument("--ipopt-jit", action="store_true", help="CasADi C code generation")
    ap.add_argument("--ipopt-warm", action="store_true",
                    help="also start IPOPT at ctjax's answer (is it a KKT point of IPOPT's NLP, "
                         "at the same cost?); its own row 'ipopt_warm'")
    ap.add_argument("--ipopt-warm-max-time", type=float, default=None,
                    help="IPOPT's wall-clock limit for the warm start, s")
    ap.add_argument("--jax-batch-max-iter", type=int, default=None,
                    help="ctjax trial-point limit in the batch part (default: --jax-max-iter's)")
    ap.add_argument("--output", type=Path, default=None, help="write results.json here")
    args = ap.parse_args(argv)
    params = ctjax.Params.paper()
    problem = SMALL if args.quick else TrajOptProblem()
    opts = SolverOptions(progress=args.progress, hessian=args.jax_hessian,
                         **({} if args.jax_max_iter is None else {"max_iter": args.jax_max_iter}))
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"jax {jax.__version__} on {jax.devices()[0].platform}")
    print(f"problem: T = {problem.T} s, {problem.n_intervals} intervals, dt = {problem.dt} s")
    xa = check_goal(params, problem)
    init = jax.block_until_ready(initial_guess(params, problem, xa))

    # ---- ctjax
    solver = compile_solver(params, problem, opts, xa, init)
    jax_compile = solver.compile_s
    t0 = time.perf_counter()
    r = jax.block_until_ready(solver(params, xa, init))
    jax_solve = time.perf_counter() - t0
    rows = {"ctjax": dict(cost=float(r.cost), violation=float(r.violation),
                          iterations=int(r.iterations), evaluations=int(r.evaluations),
                          compile_s=jax_compile,
                          solve_s=jax_solve, converged=bool(r.converged),
                          hessian=opts.hessian)}
    # ---- IPOPT
    print(f"ctjax: cost {float(r.cost):.10g}, violation {float(r.violation):.2e}, "
          f"{int(r.iterations)} steps, compile {jax_compile:.1f} s, solve {jax_solve:.1f} s",
          flush=True)
    base = IpoptBaseline(params, problem, hessian=args.ipopt_hessian, jit=args.ipopt_jit,
                         max_wall_time=args.ipopt_max_time, print_level=5 if args.progress else 0)
    init_np = tuple(np.asarray(v) for v in init)
    ip = base.solve(np.asarray(xa), init_np)
    rows["ipopt"] = dict(cost=ip.cost, violation=ip.violation, iterations=ip.iterations,
                         compile_s=ip.build_s, solve_s=ip.solve_s, converged=ip.success,
                         status=ip.status)
    if args.ipopt_warm:
        # the root finder's warm starts: ctjax's passive coordinates at its own nodes
        fk = jax.jit(fast.forward_kinematics_batch)(params, r.nodes[:, :6], init[2])
        warm = IpoptBaseline(params, problem, hessian=args.ipopt_hessian, jit=args.ipopt_jit,
                             max_wall_time=args.ipopt_warm_max_time,
                             print_level=5 if args.progress else 0, model=base.model)
        iw = warm.solve(np.asarray(xa), (np.asarray(r.efforts), np.asarray(r.nodes),
                                         np.asarray(fk.q[:, :18])), warm=True)
        rows["ipopt_warm"] = dict(cost=iw.cost, violation=iw.violation,
                                  iterations=iw.iterations, compile_s=iw.build_s,
                                  solve_s=iw.solve_s, converged=iw.success, status=iw.status,
                                  start_cost=iw.history["cost"][0] if iw.history["cost"] else None,
                                  start_violation=(iw.history["violation"][0]
                                                   if iw.history["violation"] else None))
    print(f"\n{'':10s}{'cost':>16s}{'violation':>12s}{'iters':>7s}{'compile s':>11s}"
          f"{'solve s':>10s}")
    for k, v in rows.items():
        print(f"{k:10s}{v['cost']:16.10g}{v['violation']:12.2e}{v['iterations']:7d}"
              f"{v['compile_s']:11.2f}{v['solve_s']:10.2f}  "
              f"{'converged' if v['converged'] else 'NOT converged'} {v.get('status', '')}")
    rel = abs(rows["ctjax"]["cost"] - rows["ipopt"]["cost"]) / rows["ipopt"]["cost"]
    print(f"relative cost difference {rel:.2e}; solve-time ratio ctjax/ipopt "
          f"{jax_solve / ip.solve_s:.3f}")
    result = {"problem": dataclasses.asdict(problem), "single": rows, "relative_cost": rel}
    if args.ipopt_warm:
        w = rows["ipopt_warm"]
        result["relative_cost_warm"] = abs(rows["ctjax"]["cost"] - w["cost"]) / w["cost"]
        print(f"IPOPT started at ctjax's answer: {w['status']}, relative cost difference "
              f"{result['relative_cost_warm']:.2e}")

    # ---- batch
    if args.batch:
        goals = batch_goals(params, problem, args.batch)
        inits = [tuple(np.asarray(v) for v in initial_guess(params, problem, jnp.asarray(g)))
                 for g in goals]
        stacked = tuple(jnp.asarray(np.stack([i[j] for i in inits])) for j in range(3))
        bopts = (opts if args.jax_batch_max_iter is None
                 else dataclasses.replace(opts, max_iter=args.jax_batch_max_iter))
        bsolver = compile_solver(params, problem, bopts, jnp.asarray(goals), stacked, batched=True)
        b_compile = bsolver.compile_s
        t0 = time.perf_counter()
        rb = jax.block_until_ready(bsolver(params, jnp.asarray(goals), stacked))
        b_solve = time.perf_counter() - t0
        k_ip = len(goals) if args.ipopt_batch is None else min(args.ipopt_batch, len(goals))
        ip_times, ip_costs, ip_ok = [], [], []
        for g, i0 in zip(goals[:k_ip], inits[:k_ip], strict=True):
            t0 = time.perf_counter()
            res = base.solve(g, i0)
            ip_times.append(time.perf_counter() - t0)
            ip_costs.append(res.cost)
            ip_ok.append(res.success and res.violation <= 1e-6)
        jc = np.asarray(rb.cost)
        rel_b = np.abs(jc[:k_ip] - np.asarray(ip_costs)) / np.asarray(ip_costs)
        print(f"\nbatch of {len(goals)} goals: ctjax vmapped compile {b_compile:.1f} s, solve "
              f"{b_solve:.2f} s = {b_solve / len(goals):.3f} s/goal, converged "
              f"{int(np.asarray(rb.converged).sum())}/{len(goals)}, max violation "
              f"{float(np.asarray(rb.violation).max()):.1e}")
        print(f"IPOPT one at a time ({k_ip} solves): {np.sum(ip_times):.2f} s = "
              f"{np.mean(ip_times):.3f} s/goal, solved {sum(ip_ok)}/{k_ip}; max relative "
              f"cost difference {rel_b.max():.2e}")
        result["batch"] = dict(goals=len(goals), jax_compile_s=b_compile, jax_solve_s=b_solve,
                               jax_per_goal_s=b_solve / len(goals),
                               jax_converged=int(np.asarray(rb.converged).sum()),
                               ipopt_solves=k_ip, ipopt_per_goal_s=float(np.mean(ip_times)),
                               ipopt_solved=int(sum(ip_ok)),
                               max_relative_cost=float(rel_b.max()))
    if args.output:
        args.output.mkdir(parents=True, exist_ok=True)
        (args.output / "results.json").write_text(json.dumps(result, indent=2))
    return result


__all__ = ["main", "batch_goals", "goal_actuators", "goal_pose"]

if __name__ == "__main__":
    main()
