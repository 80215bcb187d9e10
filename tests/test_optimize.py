"""Trajectory optimisation on the small version of the benchmark problem
(``trajopt_small``): ctjax's solver feasible, at IPOPT's optimum, from two starts, batched
as one at a time; the two IPOPT baselines of ``benchmarks/trajopt.py`` at ctjax's optimum;
unreachable goals and the command line's errors.  The derivatives it
relies on are checked in ``test_optimize_derivatives.py``.

The solver's compile (minutes) is shared by the tests through the ``jax_solution``
fixture; the cheap tests come last, so that pytest-xdist hands this worker its next file
only once the batch solve is done.
"""

from __future__ import annotations

import dataclasses
import json
import textwrap

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import ROOT, finish_script, start_script
from trajopt_small import BASELINE_SAME_COST, EXACT_AFTER, FEASIBLE, OPTS, OPTS_EXACT, SAME_OPTIMUM, SMALL

from ctjax.optimize import (
    TrajOptError,
    check_goal,
    compile_solver,
    initial_guess,
    solve,
    solve_batch,
)


@pytest.fixture(scope="module")
def goal(small_goal):
    return small_goal


@pytest.fixture(scope="module")
def init(small_init):
    return small_init


@pytest.fixture(scope="module")
def two_device_subprocess(tmp_path_factory):
    """The small problem solved with ``SolverOptions(devices=2)`` in a process of two CPU
    devices (``JAX_NUM_CPU_DEVICES``, read when JAX starts), from the zero-efforts start;
    started before the module's own compile, so that the two compile side by side."""
    out = tmp_path_factory.mktemp("two_devices") / "out.npz"
    script = textwrap.dedent(f"""
        import dataclasses, sys, warnings
        sys.path.insert(0, {str(ROOT / "tests")!r})
        import ctjax
        ctjax.configure()
        import jax, numpy as np
        from trajopt_small import OPTS, SMALL
        from ctjax.optimize import check_goal, initial_guess, solve
        warnings.simplefilter("ignore")
        assert jax.device_count() == 2, jax.devices()
        p = ctjax.Params.paper()
        goal = check_goal(p, SMALL)
        r = solve(p, SMALL, dataclasses.replace(OPTS, devices=2), xa_goal=goal,
                  init=initial_guess(p, SMALL, goal, "zero"))
        np.savez({str(out)!r}, efforts=np.asarray(r.efforts), cost=float(r.cost),
                 violation=float(r.violation), converged=bool(r.converged),
                 devices=len(r.efforts.sharding.device_set))
    """)
    proc = start_script(script, JAX_NUM_CPU_DEVICES="2")
    yield proc, out
    if proc.poll() is None:
        proc.kill()


@pytest.fixture(scope="module")
def compiled(params, goal, init, two_device_subprocess):
    """The small problem's solver, compiled once ahead of time for the module."""
    return compile_solver(params, SMALL, OPTS, goal, init)


@pytest.fixture(scope="module")
def jax_solution(params, goal, init, compiled):
    return compiled(params, goal, init)


def test_compile_solver_times_its_stages_and_solves_without_recompiling(params, goal, init, compiled):
    """``compile_solver`` reports trace, lowering and XLA seconds (their sum is
    ``compile_s``); a call with other inputs of the same shapes reuses the compilation
    (the compiled program refuses other shapes instead of compiling again)."""
    assert compiled.trace_s > 0 and compiled.lower_s > 0 and compiled.xla_s > 0
    assert compiled.compile_s == pytest.approx(compiled.trace_s + compiled.lower_s + compiled.xla_s)
    assert not compiled.batched and compiled.problem == SMALL and compiled.options == OPTS
    with pytest.raises(ValueError, match=r"xa_goal must have shape \(6,\)"):
        compile_solver(params, SMALL, OPTS, jnp.zeros(5), init)
    with pytest.raises(TypeError):
        compiled(params, goal, tuple(a[:-1] for a in init))  # other shapes: no silent recompile


def test_jax_solution_feasible(jax_solution, params, goal):
    r = jax_solution
    assert bool(r.converged) and bool(r.kinematics_ok)
    assert float(r.violation) <= FEASIBLE
    np.testing.assert_allclose(np.asarray(r.nodes[-1, :6]), np.asarray(goal), atol=0)
    # the continuity residual of the last segment is the final-state error
    assert np.abs(np.asarray(r.continuity)).max() <= FEASIBLE


# two programs of the same RK4 step (one-step loop against the unrolled step) on O(1) states
DENSE_ROUND_OFF = 1e-12
# IPOPT in checking mode from a KKT point of its NLP: none here; a few allow for round-off,
# far from the ~37 of a start 0.1 % off
WARM_CHECK_ITERATIONS = 3


def test_dense_motion_steps_each_segment_from_its_node(params, jax_solution):
    """``segment_trajectory`` (the motion written to ``motion.csv``): every RK4 state of each
    segment integrated from its node, as separate calls of ``fast.rk4_step`` give them, with
    each state's loop closure; at two steps per interval, so that the steps are chained."""
    from ctjax import fast
    from ctjax.optimize import segment_trajectory
    from ctjax.optimize.transcription import substep_efforts

    problem = dataclasses.replace(SMALL, dt=SMALL.dt / 2)
    m = problem.steps_per_interval
    U, nodes = np.asarray(jax_solution.efforts), np.asarray(jax_solution.nodes)
    t, X, q = segment_trajectory(params, problem, U, nodes)
    assert m == 2 and X.shape == (problem.n_intervals * m + 1, 12) and q.shape == (X.shape[0], 24)
    np.testing.assert_allclose(t, np.arange(X.shape[0]) * problem.dt, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(X[0], nodes[0])
    for k in range(problem.n_intervals):
        x, xp = nodes[k], q[k * m, :18]  # any nearby guess: the closure's root is unique
        for j in range(m):
            x, xp, ok = fast.rk4_step(params, x, xp, *substep_efforts(U[k], U[k + 1], j, m), problem.dt)
            assert bool(ok)
            np.testing.assert_allclose(X[k * m + j + 1], x, rtol=0, atol=DENSE_ROUND_OFF)
            np.testing.assert_allclose(q[k * m + j + 1, :18], xp, rtol=0, atol=DENSE_ROUND_OFF)
            np.testing.assert_array_equal(q[k * m + j + 1, 18:], X[k * m + j + 1, :6])


def test_same_optimum_as_ipopt(jax_solution, params, goal, init):
    """ctjax's answer is a KKT point of the root-finder IPOPT formulation (CasADi's own model
    and derivatives): IPOPT started there in its checking mode (barrier 1e-9, no bound push),
    with ctjax's own feasibility tolerance 1e-9 (IPOPT's 1e-10 would ask for more than ctjax
    stops at, and takes 1 to 10 iterations depending on round-off), stops within
    WARM_CHECK_ITERATIONS at the same cost and efforts.  Its Hessian is L-BFGS's (the
    termination test is first order; CasADi's exact Hessian through the root finder would take
    most of the test's time to build).  A start 0.1 % off in the efforts takes about 37
    iterations; how IPOPT reaches this optimum from the shared start is checked for the lifted
    formulation below."""
    from ctjax.ipopt_baseline import IpoptBaseline

    start = (np.asarray(jax_solution.efforts), np.asarray(jax_solution.nodes), np.asarray(init[2]))
    ip = IpoptBaseline(params, SMALL, hessian="limited-memory", tol=1e-9).solve(np.asarray(goal), start,
                                                                                warm=True)
    _assert_baseline_at_ctjax_optimum(ip, jax_solution)
    assert ip.iterations <= WARM_CHECK_ITERATIONS, ip.iterations


def _assert_baseline_at_ctjax_optimum(res, jax_solution):
    """A baseline's answer: converged, feasible, at ctjax's cost within BASELINE_SAME_COST,
    the same efforts."""
    assert res.success, res.status
    assert res.violation <= FEASIBLE and float(jax_solution.violation) <= FEASIBLE
    ref = float(jax_solution.cost)
    assert abs(res.cost - ref) <= BASELINE_SAME_COST * ref, (res.cost, ref)
    peak = float(np.abs(np.asarray(jax_solution.efforts)).max())
    assert np.abs(np.asarray(jax_solution.efforts) - res.efforts).max() <= 1e-4 * peak


def test_ipopt_on_ctjax_derivatives_reaches_its_optimum(params, goal, jax_solution):
    """IPOPT fed ctjax's own jitted continuity, Jacobian and Gauss–Newton Hessian
    (``ctjax.ipopt_jax``), from the benchmark's inverse-dynamics start, ends at ctjax's
    minimiser: the same NLP, another solver."""
    from ctjax.ipopt_jax import JaxIpopt

    res = JaxIpopt(params, SMALL, hessian="gauss-newton").solve(
        np.asarray(goal), initial_guess(params, SMALL, goal))
    _assert_baseline_at_ctjax_optimum(res, jax_solution)
    assert res.history["kinematics_ok"]


@pytest.fixture(scope="module")
def casadi_nlp(params):
    """The lifted CasADi NLP of the small problem (Gauss–Newton Hessian), built once."""
    from ctjax.ipopt_casadi import CasadiIpopt

    return CasadiIpopt(params, SMALL, hessian="gauss-newton")


def test_casadi_nlp_has_ctjax_continuity(params, goal, casadi_nlp):
    """``ctjax.ipopt_casadi``'s start, simulated in its own model (Newton–Euler residuals,
    every RK4 stage's equations solved), meets every stage equation and RK4 update except at
    the segments' ends, whose state rows equal ctjax's continuity residuals at a point far off
    the solution."""
    from ctjax.optimize import continuity

    eff, nodes, xpn = initial_guess(params, SMALL, goal)
    eff = eff + 0.3 * np.random.default_rng(0).normal(size=eff.shape)
    c, _, ok = continuity(params, SMALL, nodes[0], nodes[-1], eff, nodes[1:-1], xpn[:-1])
    nlp = casadi_nlp
    x_goal = np.asarray(nodes[-1])
    w0 = nlp.start((eff, nodes, xpn), np.asarray(nodes[0]), x_goal)
    g = np.asarray(nlp.constraints(w0, np.concatenate([np.asarray(nodes[0]), x_goal]))).ravel()
    rows = g.reshape(SMALL.n_intervals * SMALL.steps_per_interval, -1)   # per step
    m = SMALL.steps_per_interval
    seg_end = rows[m - 1::m, -12:]                                       # x_node − Φ(...)
    assert bool(ok) and np.abs(np.asarray(c)).max() > 0.05   # far from feasible: a real check
    # two independent models and root finders: agreement to round-off of O(1) residuals
    np.testing.assert_allclose(seg_end, -np.asarray(c), rtol=0, atol=1e-12)
    others = np.delete(rows, np.s_[-12:], axis=1)
    assert np.abs(others).max() <= 1e-12


def test_casadi_ipopt_reaches_ctjax_optimum(params, goal, jax_solution, casadi_nlp):
    """CasADi + IPOPT on its own lifted transcription (``ctjax.ipopt_casadi``, Gauss–Newton
    Hessian) from the benchmark's inverse-dynamics start ends at ctjax's minimiser."""
    res = casadi_nlp.solve(np.asarray(goal), initial_guess(params, SMALL, goal))
    _assert_baseline_at_ctjax_optimum(res, jax_solution)


def test_inverse_dynamics_start_reaches_the_same_optimum(params, goal, jax_solution):
    """From the quintic's inverse-dynamics efforts (a start whose first step leaves the
    constraints nearly satisfied, where the earlier ℓ1-merit line search crawled) the
    filter line search ends at the zero-efforts start's minimiser."""
    init_id = initial_guess(params, SMALL, goal)
    r = solve(params, SMALL, OPTS, xa_goal=goal, init=init_id)  # the jitted entry point
    assert float(r.violation) <= FEASIBLE and bool(r.kinematics_ok)
    rel = abs(float(r.cost) - float(jax_solution.cost)) / float(jax_solution.cost)
    assert rel < SAME_OPTIMUM, (float(r.cost), float(jax_solution.cost))


def test_a_new_goal_reuses_the_compiled_programs(params, goal):
    """Problems that differ only in their goal run the same compiled start point and solver
    (the goal is traced: ``TrajOptProblem.structure``), so a new goal compiles nothing; the
    answer reaches the new goal (its actuators by inverse kinematics)."""
    from ctjax.optimize.guess import _initial_guess
    from ctjax.optimize.solver import _solve_jit

    solve(params, SMALL, OPTS, xa_goal=goal, init=initial_guess(params, SMALL, goal))  # compiled above
    n_guess, n_solve = _initial_guess._cache_size(), _solve_jit._cache_size()
    other = dataclasses.replace(SMALL, goal_shift=(0.0, 0.01, 0.0), goal_angles=(0.0, -0.04, 0.0))
    xa = check_goal(params, other)
    r = solve(params, other, OPTS, xa_goal=xa, init=initial_guess(params, other, xa))
    assert (_initial_guess._cache_size(), _solve_jit._cache_size()) == (n_guess, n_solve)
    assert bool(r.converged) and float(r.violation) <= FEASIBLE
    np.testing.assert_allclose(np.asarray(r.nodes[-1, :6]), np.asarray(xa), atol=0)


def test_batch_equals_one_at_a_time(params, jax_solution, goal, init, compiled):
    """A vmapped solve over goals gives each goal's unbatched answer."""
    other = dataclass_goal(params, (0.0, 0.01, 0.0), (0.0, -0.04, 0.0))
    goals = jnp.stack([goal, other])
    inits = [initial_guess(params, SMALL, g, "zero") for g in goals]
    stacked = tuple(jnp.stack([i[j] for i in inits]) for j in range(3))
    rb = solve_batch(params, SMALL, goals, OPTS, init=stacked)
    r2 = compiled(params, other, inits[1])
    for k, r in enumerate((jax_solution, r2)):
        assert bool(rb.converged[k])
        np.testing.assert_allclose(np.asarray(rb.efforts[k]), np.asarray(r.efforts),
                                   rtol=1e-7, atol=1e-7 * float(np.abs(r.efforts).max()))
        assert abs(float(rb.cost[k]) - float(r.cost)) <= 1e-8 * float(r.cost)


# compiles the Newton phase (reverse-mode curvature): ~3 min idle, past the 6 min default under load
@pytest.mark.timeout(900)
def test_exact_hessian_reaches_the_same_optimum_sooner(params, goal, init, jax_solution):
    """``hessian="exact"`` (Newton once the violation is below ``exact_below``) from the
    same start: the same minimiser, in fewer trial points than Gauss–Newton, whose
    convergence is only linear (measured: about 14 against 54)."""
    r = solve(params, SMALL, OPTS_EXACT, xa_goal=goal, init=init)
    assert bool(r.converged) and float(r.violation) <= FEASIBLE
    rel = abs(float(r.cost) - float(jax_solution.cost)) / float(jax_solution.cost)
    assert rel < SAME_OPTIMUM, (float(r.cost), float(jax_solution.cost))
    assert int(r.evaluations) < int(jax_solution.evaluations)
    # exact_after: Newton waits for trial EXACT_AFTER although the violation fell below
    # exact_below sooner; until then the trial points are the Gauss–Newton solve's (to the
    # round-off of another program), and within a few trials after it they are not
    cols = lambda h: np.stack([np.asarray(h.cost), np.asarray(h.violation)], axis=1)  # noqa: E731
    exact, gn = cols(r.history), cols(jax_solution.history)
    assert np.nonzero(gn[:, 1] <= OPTS_EXACT.exact_below)[0][0] < EXACT_AFTER  # a real delay
    n = EXACT_AFTER + 1  # trial points 0 … EXACT_AFTER come from Gauss–Newton steps
    np.testing.assert_allclose(exact[:n], gn[:n], rtol=1e-9, atol=1e-14)
    v_exact, v_gn = exact[n:n + 3, 1], gn[n:n + 3, 1]
    assert np.nanmax(np.abs(v_exact - v_gn) / v_gn) > 0.1, (v_exact, v_gn)  # Newton's steps now


def test_two_devices_reach_the_one_device_optimum(two_device_subprocess, jax_solution):
    """``SolverOptions(devices=2)``: the segments split between two devices (each trial's
    linearisation), the rest replicated; the answer lives on both devices and is the
    one-device solver's minimiser (another program and another order of the round-off, so
    the trial points may differ: the optimum agrees to the solver's tolerances)."""
    proc, out = two_device_subprocess
    finish_script(proc)
    r = np.load(out)
    assert int(r["devices"]) == 2
    assert bool(r["converged"]) and float(r["violation"]) <= FEASIBLE
    ref = float(jax_solution.cost)
    assert abs(float(r["cost"]) - ref) <= BASELINE_SAME_COST * ref, (float(r["cost"]), ref)
    peak = float(np.abs(np.asarray(jax_solution.efforts)).max())
    assert np.abs(np.asarray(jax_solution.efforts) - r["efforts"]).max() <= 1e-4 * peak


def test_devices_beyond_the_process_are_refused_before_compiling(params, goal, init):
    """More devices than the process has, or several for a batch: a ValueError that says
    how to get them, raised before anything compiles."""
    from ctjax.optimize import SolverOptions

    two = dataclasses.replace(OPTS, devices=2)
    with pytest.raises(ValueError, match="jax_num_cpu_devices"):
        solve(params, SMALL, two, xa_goal=goal, init=init)
    with pytest.raises(ValueError, match="jax_num_cpu_devices"):
        compile_solver(params, SMALL, two, goal, init)
    with pytest.raises(ValueError, match="batch of goals runs on one device"):
        solve_batch(params, SMALL, jnp.stack([goal, goal]), two)
    for bad in (0, 1.5, True, "2"):
        with pytest.raises(ValueError, match="devices"):
            SolverOptions(devices=bad)


def dataclass_goal(params, shift, angles):
    return check_goal(params, dataclasses.replace(SMALL, goal_shift=shift, goal_angles=angles))


def test_unreachable_goal_has_clear_message(params):
    far = dataclasses.replace(SMALL, goal_shift=(0.0, 0.5, 0.0))
    with pytest.raises(TrajOptError, match="outside the workspace"):
        check_goal(params, far)
    tilted = dataclasses.replace(SMALL, goal_shift=(0.0, 0.0, 0.0), goal_angles=(0.0, 0.0, 0.0),
                                 b_start=0.35, b_max=0.34)
    with pytest.raises(TrajOptError, match=r"outside the limits: .*b1 = 0\.35"):
        check_goal(params, tilted)


def test_cli_ipopt_method_reaches_ctjax_optimum(tmp_path, jax_solution):
    """``ctjax optimize --method ipopt`` (the lifted CasADi baseline) on the small problem
    writes its outputs and reports ctjax's optimum, feasible, with IPOPT's history."""
    import json

    from ctjax.cli import main

    out = tmp_path / "opt"
    argv = ["optimize", "--method", "ipopt", "--quiet", "--horizon", str(SMALL.T),
            "--intervals", str(SMALL.n_intervals), "--dt", str(SMALL.dt),
            "--goal", *map(str, SMALL.goal_shift), "--orientation", *map(str, SMALL.goal_angles),
            "--output", str(out)]
    assert main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["method"] == "ipopt" and summary["hessian"] == "gauss-newton"
    assert summary["feasible"] and summary["converged"], summary
    ref = float(jax_solution.cost)
    assert abs(summary["cost"] - ref) <= BASELINE_SAME_COST * ref, (summary["cost"], ref)
    rows = (out / "history.csv").read_text().splitlines()
    assert rows[0] == "iteration,cost,violation,grad_norm" and len(rows) == summary["iterations"] + 2


def test_cli_unreachable_goal_writes_nothing(tmp_path, capsys):
    from ctjax.cli import main

    out = tmp_path / "out"
    rc = main(["optimize", "--goal", "0", "0.5", "0", "--T", "0.2", "--intervals", "4",
               "--dt", "0.025", "--output", str(out)])
    assert rc == 2
    assert "outside the workspace" in capsys.readouterr().err
    assert not out.exists() or not any(out.iterdir())


def test_cli_rejects_the_other_methods_options(tmp_path, capsys):
    """--ipopt-hessian with the ctjax solver (or --dynamics with IPOPT) is an error, not
    silently ignored, and nothing is written."""
    from ctjax.cli import main

    out = tmp_path / "out"
    for argv, what in ((["--method", "jax", "--ipopt-hessian", "limited-memory"], "--ipopt-hessian"),
                       (["--method", "ipopt", "--dynamics", "reference"], "--dynamics"),
                       (["--method", "ipopt", "--hessian", "gauss-newton"], "--hessian")):
        assert main(["optimize", *argv, "--output", str(out)]) == 2
        assert f"{what} applies to" in capsys.readouterr().err
        assert not out.exists()


def test_summary_keys_documented():
    """summary.json keys the command documents are written by the CLI (source check)."""
    import inspect

    from ctjax.cli import optimize as cli
    src = inspect.getsource(cli.run)
    for key in ("cost", "max_violation", "iterations", "compile_s", "solve_s", "method"):
        assert f'"{key}"' in src
    json.dumps({})  # json is what writes it


@pytest.mark.parametrize("bad", [-1, 1.5, True, "3"])
def test_solver_options_reject_a_bad_exact_after(bad):
    from ctjax.optimize import SolverOptions

    with pytest.raises(ValueError, match="exact_after"):
        SolverOptions(hessian="exact", exact_after=bad)
