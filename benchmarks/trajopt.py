"""The minimum-effort problem solved by ctjax and by two IPOPT baselines.

Same machine, same run, same discretised problem (the defaults of
``ctjax.optimize.TrajOptProblem``: T = 1 s, 50 intervals, RK4 1 ms) and the same start
point (the quintic rest-to-rest guess with its inverse-dynamics efforts).  The rows:

* ``ctjax``: ctjax's SQP (:func:`ctjax.optimize.compile_solver`);
* ``ipopt_casadi``: CasADi + IPOPT as CasADi is meant to be used (:mod:`ctjax.ipopt_casadi`:
  lifted, every RK4 stage's passive coordinates, velocities, accelerations and loop-closure
  forces NLP variables with the stage's equations as constraints; the constraint Jacobian
  one step's SX Jacobian mapped over the steps);
* ``ipopt_jax``: IPOPT driven by ctjax's own jitted continuity, Jacobian and Hessian
  (:mod:`ctjax.ipopt_jax`), so that solver and evaluation speed are measured apart;
* ``ipopt`` (``--ipopt-rootfinder`` or ``--ipopt-warm``): the Opti-stack baseline with a root
  finder at every RK4 stage (:mod:`ctjax.ipopt_baseline`).

Each prints cost, its difference to ctjax's, the violation (its own, and by ctjax's
continuity at its answer), iterations, set-up (compile or NLP build) and solve times, seconds
per iteration; then a batch of goals (default 64) solved by one vmapped ctjax call against
the same goals solved one after another by ``ipopt_jax`` (``--ipopt-batch K`` solves only
the first K of them and reports the time per goal of those).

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
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import ctjax
from ctjax import fast
from ctjax.ipopt_baseline import IpoptBaseline
from ctjax.ipopt_casadi import CASADI_HESSIANS, CasadiIpopt
from ctjax.ipopt_jax import JAX_HESSIANS, JaxIpopt
from ctjax.optimize import (
    SolverOptions,
    TrajOptProblem,
    check_goal,
    compile_solver,
    continuity,
    goal_actuators,
    goal_pose,
    initial_guess,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run import machine  # noqa: E402  (the same machine record as the full benchmark's)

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


def ctjax_violation(params, problem, efforts, nodes, xp):
    """Max-norm of ctjax's continuity residuals (fast path, warm starts ``xp`` (N, 18)) and the
    limits' excess at node efforts (N+1, 6) and node states (N+1, 12): every row's answer
    measured by the same function."""
    U, X = jnp.asarray(efforts), jnp.asarray(nodes)
    c, _, ok = _continuity(params, problem, X[0], X[-1], U, X[1:-1], jnp.asarray(xp))
    b_min, b_max, beta_max = (float(np.asarray(v)) for v in problem.limits(params))
    inner = np.asarray(nodes)[1:-1]
    excess = 0.0 if not len(inner) else max(
        0.0, float(np.abs(inner[:, :3]).max()) - beta_max, float(inner[:, 3:6].max()) - b_max,
        b_min - float(inner[:, 3:6].min()))
    return max(float(jnp.max(jnp.abs(c))), excess) if bool(ok) else float("inf")


_continuity = jax.jit(continuity, static_argnums=1)


def _row(res, ref_cost, common_violation, **extra):
    """A baseline's row from its :class:`~ctjax.ipopt_baseline.IpoptResult`."""
    return dict(cost=res.cost, cost_diff=abs(res.cost - ref_cost),
                relative_cost=abs(res.cost - ref_cost) / abs(ref_cost), violation=res.violation,
                violation_ctjax=common_violation, iterations=res.iterations, setup_s=res.build_s,
                solve_s=res.solve_s, s_per_iter=res.solve_s / max(res.iterations, 1),
                converged=res.success, status=res.status, **extra)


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
                    help="ctjax's Hessian for the single solve (SolverOptions.hessian)")
    ap.add_argument("--jax-exact-after", type=int, default=0,
                    help="with an exact Hessian, Gauss-Newton trial points before Newton (SolverOptions.exact_after)")
    ap.add_argument("--jax-batch-hessian", default="exact", choices=("exact", "gauss-newton"),
                    help="the batch part's Hessian (default exact, after --jax-batch-exact-after trial points)")
    ap.add_argument("--jax-batch-exact-after", type=int, default=100,
                    help="the batch part's Gauss-Newton trial points before Newton (default 100)")
    ap.add_argument("--jax-devices", type=int, default=1,
                    help="the single solve's segments split over this many CPU devices "
                         "(SolverOptions.devices; needs --batch 0)")
    ap.add_argument("--progress", action="store_true", help="print each solver's iterations")
    ap.add_argument("--baselines", default="casadi,jax",
                    help="comma-separated: casadi (ipopt_casadi), jax (ipopt_jax); '' for none")
    ap.add_argument("--casadi-hessian", default="gauss-newton", choices=CASADI_HESSIANS,
                    help="ipopt_casadi's Hessian")
    ap.add_argument("--ipopt-jax-hessian", default="gauss-newton", choices=JAX_HESSIANS,
                    help="ipopt_jax's Hessian")
    ap.add_argument("--ipopt-max-time", type=float, default=None,
                    help="IPOPT wall-time limit per solve, s, every baseline (its time is then a lower bound)")
    ap.add_argument("--ipopt-rootfinder", action="store_true",
                    help="also the Opti-stack baseline with a root finder per RK4 stage (row 'ipopt')")
    ap.add_argument("--ipopt-hessian", default="exact", choices=("exact", "limited-memory"),
                    help="the 'ipopt' row's Hessian")
    ap.add_argument("--ipopt-jit", action="store_true", help="the 'ipopt' row: CasADi C code generation")
    ap.add_argument("--ipopt-warm", action="store_true",
                    help="also start the 'ipopt' row's NLP at ctjax's answer (is it a KKT point of "
                         "IPOPT's NLP, at the same cost?); its own row 'ipopt_warm'")
    ap.add_argument("--ipopt-warm-max-time", type=float, default=None,
                    help="IPOPT's wall-clock limit for the warm start, s")
    ap.add_argument("--jax-batch-max-iter", type=int, default=None,
                    help="ctjax trial-point limit in the batch part (default: --jax-max-iter's)")
    ap.add_argument("--output", type=Path, default=None, help="write results.json here")
    args = ap.parse_args(argv)
    baselines = [b for b in args.baselines.split(",") if b]
    bad = set(baselines) - {"casadi", "jax"}
    if bad:
        ap.error(f"--baselines: unknown {sorted(bad)}")
    if args.jax_devices < 1:
        ap.error(f"--jax-devices must be >= 1, got {args.jax_devices}")
    if args.jax_devices > 1:
        if args.batch:
            # a batch's LAPACK kernels can deadlock in a process of several CPU devices
            ap.error("--jax-devices > 1 times the single solve only: add --batch 0 "
                     "(docs/known-issues.md: batched LAPACK on several devices)")
        jax.config.update("jax_num_cpu_devices", args.jax_devices)  # before JAX starts its backend
    params = ctjax.Params.paper()
    problem = SMALL if args.quick else TrajOptProblem()
    opts = SolverOptions(progress=args.progress, hessian=args.jax_hessian, exact_after=args.jax_exact_after,
                         devices=args.jax_devices,
                         **({} if args.jax_max_iter is None else {"max_iter": args.jax_max_iter}))
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"jax {jax.__version__} on {jax.devices()[0].platform}")
    print(f"problem: T = {problem.T} s, {problem.n_intervals} intervals, dt = {problem.dt} s")
    xa = check_goal(params, problem)
    init = jax.block_until_ready(initial_guess(params, problem, xa))
    init_np = tuple(np.asarray(v) for v in init)
    xp_warm = init_np[2][:-1]
    common = lambda e, x: ctjax_violation(params, problem, e, x, xp_warm)  # noqa: E731
    pl = 5 if args.progress else 0
    rows = {}
    command = "benchmarks/trajopt.py " + " ".join(argv if argv is not None else sys.argv[1:])

    def save(result):  # after every row, so that a run cut short keeps the rows it finished
        if args.output:
            args.output.mkdir(parents=True, exist_ok=True)
            (args.output / "results.json").write_text(json.dumps(result, indent=2))

    host = machine()  # CPU, vector extensions, load: the run's conditions
    partial = lambda: save({"problem": dataclasses.asdict(problem), "single": rows,  # noqa: E731
                            "command": command, "machine": host})

    # ---- ctjax
    solver = compile_solver(params, problem, opts, xa, init)
    jax_compile = solver.compile_s
    t0 = time.perf_counter()
    r = jax.block_until_ready(solver(params, xa, init))
    jax_solve = time.perf_counter() - t0
    ref = float(r.cost)
    rows["ctjax"] = dict(cost=ref, cost_diff=0.0, relative_cost=0.0,
                          violation=float(r.violation),
                          violation_ctjax=common(r.efforts, r.nodes),
                          iterations=int(r.iterations), evaluations=int(r.evaluations),
                          setup_s=jax_compile, compile_s=jax_compile, solve_s=jax_solve,
                          s_per_iter=jax_solve / max(int(r.iterations), 1),
                          converged=bool(r.converged), status="", hessian=opts.hessian,
                          devices=opts.devices)
    partial()
    print(f"ctjax: cost {ref:.10g}, violation {float(r.violation):.2e}, "
          f"{int(r.iterations)} steps, compile {jax_compile:.1f} s, solve {jax_solve:.1f} s",
          flush=True)
    # ---- IPOPT on ctjax's derivatives
    jb = None
    if "jax" in baselines or args.batch:
        jb = JaxIpopt(params, problem, hessian=args.ipopt_jax_hessian, print_level=pl,
                      max_wall_time=args.ipopt_max_time)
    if "jax" in baselines:
        ij = jb.solve(np.asarray(xa), init_np)
        rows["ipopt_jax"] = _row(ij, ref, common(ij.efforts, ij.nodes),
                                 hessian=args.ipopt_jax_hessian, eval_s=ij.history["eval_s"],
                                 ipopt_own_s=ij.solve_s - ij.history["eval_s"],
                                 eval_calls=ij.history["eval_calls"])
        partial()
        print(f"ipopt_jax: cost {ij.cost:.10g}, {ij.iterations} iterations, {ij.status}, "
              f"build {ij.build_s:.1f} s, solve {ij.solve_s:.1f} s", flush=True)
    # ---- CasADi + IPOPT
    if "casadi" in baselines:
        cb = CasadiIpopt(params, problem, hessian=args.casadi_hessian,
                         print_level=pl, max_wall_time=args.ipopt_max_time)
        print(f"ipopt_casadi: NLP built in {cb.build_s:.1f} s", flush=True)
        ic = cb.solve(np.asarray(xa), init_np)
        rows["ipopt_casadi"] = _row(ic, ref, common(ic.efforts, ic.nodes),
                                    hessian=args.casadi_hessian, start_s=ic.history["start_s"],
                                    jac_g_s=ic.history["jac_g_s"])
        partial()
        print(f"ipopt_casadi: cost {ic.cost:.10g}, {ic.iterations} iterations, {ic.status}, "
              f"solve {ic.solve_s:.1f} s", flush=True)
    # ---- the root-finder baseline (slow on the full problem)
    if args.ipopt_rootfinder or args.ipopt_warm:
        base = IpoptBaseline(params, problem, hessian=args.ipopt_hessian, jit=args.ipopt_jit,
                             max_wall_time=args.ipopt_max_time, print_level=pl)
        if args.ipopt_rootfinder:
            ip = base.solve(np.asarray(xa), init_np)
            rows["ipopt"] = _row(ip, ref, common(ip.efforts, ip.nodes), hessian=args.ipopt_hessian)
    if args.ipopt_warm:
        # the root finder's warm starts: ctjax's passive coordinates at its own nodes
        fk = jax.jit(fast.forward_kinematics_batch)(params, r.nodes[:, :6], init[2])
        warm = IpoptBaseline(params, problem, hessian=args.ipopt_hessian, jit=args.ipopt_jit,
                             max_wall_time=args.ipopt_warm_max_time, print_level=pl,
                             model=base.model)
        iw = warm.solve(np.asarray(xa), (np.asarray(r.efforts), np.asarray(r.nodes),
                                         np.asarray(fk.q[:, :18])), warm=True)
        rows["ipopt_warm"] = _row(iw, ref, common(iw.efforts, iw.nodes),
                                  start_cost=iw.history["cost"][0] if iw.history["cost"] else None,
                                  start_violation=(iw.history["violation"][0]
                                                   if iw.history["violation"] else None))
    print(f"\n{'':13s}{'cost':>15s}{'|dcost|':>10s}{'violation':>11s}{'(ctjax)':>10s}{'iters':>7s}"
          f"{'setup s':>9s}{'solve s':>9s}{'s/iter':>8s}")
    for k, v in rows.items():
        print(f"{k:13s}{v['cost']:15.10g}{v['cost_diff']:10.1e}{v['violation']:11.1e}"
              f"{v['violation_ctjax']:10.1e}{v['iterations']:7d}{v['setup_s']:9.1f}{v['solve_s']:9.1f}"
              f"{v['s_per_iter']:8.2f}  {'converged' if v['converged'] else 'NOT converged'} "
              f"{v.get('status', '')}")
    result = {"problem": dataclasses.asdict(problem), "single": rows, "command": command, "machine": host}

    # ---- batch
    if args.batch:
        goals = batch_goals(params, problem, args.batch)
        inits = [tuple(np.asarray(v) for v in initial_guess(params, problem, jnp.asarray(g)))
                 for g in goals]
        stacked = tuple(jnp.asarray(np.stack([i[j] for i in inits])) for j in range(3))
        bopts = dataclasses.replace(opts, hessian=args.jax_batch_hessian, exact_after=args.jax_batch_exact_after,
                                    **({} if args.jax_batch_max_iter is None
                                       else {"max_iter": args.jax_batch_max_iter}))
        bsolver = compile_solver(params, problem, bopts, jnp.asarray(goals), stacked, batched=True)
        b_compile = bsolver.compile_s
        t0 = time.perf_counter()
        rb = jax.block_until_ready(bsolver(params, jnp.asarray(goals), stacked))
        b_solve = time.perf_counter() - t0
        k_ip = len(goals) if args.ipopt_batch is None else min(args.ipopt_batch, len(goals))
        ip_times, ip_costs, ip_ok = [], [], []
        for g, i0 in zip(goals[:k_ip], inits[:k_ip], strict=True):
            t0 = time.perf_counter()
            res = jb.solve(g, i0)
            ip_times.append(time.perf_counter() - t0)
            ip_costs.append(res.cost)
            ip_ok.append(res.success and res.violation <= 1e-6)
        jc = np.asarray(rb.cost)
        rel_b = np.abs(jc[:k_ip] - np.asarray(ip_costs)) / np.asarray(ip_costs)
        print(f"\nbatch of {len(goals)} goals: ctjax vmapped compile {b_compile:.1f} s, solve "
              f"{b_solve:.2f} s = {b_solve / len(goals):.3f} s/goal, converged "
              f"{int(np.asarray(rb.converged).sum())}/{len(goals)}, max violation "
              f"{float(np.asarray(rb.violation).max()):.1e}")
        if k_ip:
            print(f"ipopt_jax one at a time ({k_ip} solves): {np.sum(ip_times):.2f} s = "
                  f"{np.mean(ip_times):.3f} s/goal, solved {sum(ip_ok)}/{k_ip}; max relative "
                  f"cost difference {rel_b.max():.2e}")
        result["batch"] = dict(goals=len(goals), jax_hessian=bopts.hessian, jax_exact_after=bopts.exact_after,
                               jax_max_iter=bopts.max_iter, jax_compile_s=b_compile, jax_solve_s=b_solve,
                               jax_per_goal_s=b_solve / len(goals),
                               jax_converged=int(np.asarray(rb.converged).sum()),
                               ipopt="ipopt_jax", ipopt_solves=k_ip,
                               ipopt_per_goal_s=float(np.mean(ip_times)) if k_ip else None,
                               ipopt_solved=int(sum(ip_ok)),
                               max_relative_cost=float(rel_b.max()) if k_ip else None)
    save(result)
    return result


__all__ = ["main", "batch_goals", "ctjax_violation", "goal_actuators", "goal_pose"]

if __name__ == "__main__":
    main()
