"""Trajectory optimisation (issue 5) on a small version of the benchmark problem.

T = 0.15 s, 3 control intervals, RK4 with dt = 50 ms (1 step per interval), a small goal:
the same structure as the full problem (multiple shooting, limits, goal at rest), small
enough that every jitted function compiles once and solves in seconds.
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ctjax
from ctjax.optimize import (
    SolverOptions,
    TrajOptError,
    TrajOptProblem,
    _index,
    _initial_guess_jit,
    _linearize,
    _node_states,
    _scatter_blocks,
    _segments_curvature,
    _unpack,
    check_goal,
    effort_cost,
    effort_hessian,
    merit,
    solve,
    solve_batch,
    start_state,
)

SMALL = TrajOptProblem(T=0.15, n_intervals=3, dt=0.05, goal_shift=(0.01, 0.005, -0.005),
                       goal_angles=(0.0, 0.05, 0.0))
OPTS = SolverOptions(max_iter=60)  # the zero start takes ≈ 14 trial points, the ID start ≈ 16

SAME_OPTIMUM = 1e-3     # relative cost difference the issue asks for (both feasible)
FEASIBLE = 1e-6         # goal pose / final velocity / continuity tolerance of the issue
FD_REL = 1e-5           # central differences with h = 1e-6 on an O(1) merit: O(h^2) + round-off/h
CURVATURE_REL = 1e-4    # one-sided steps of 1e-6 relative (O(h |∇³|)) vs central ones of 1e-5


@pytest.fixture(scope="module")
def params():
    with pytest.warns(ctjax.ParamsWarning):  # the paper's I_Q (MODEL.md)
        return ctjax.Params.paper()


@pytest.fixture(scope="module")
def goal(params):
    return check_goal(params, SMALL)


@pytest.fixture(scope="module")
def init(params, goal):
    # zero efforts: saves compiling the inverse dynamics (the solver finds the gravity load)
    return _initial_guess_jit(params, SMALL, goal, "zero")


@pytest.fixture(scope="module")
def jax_solution(params, goal, init):
    return solve(params, SMALL, OPTS, xa_goal=goal, init=init)


def test_effort_cost_is_exact_integral():
    """uᵀHu equals a fine trapezoid quadrature of the weighted piecewise-linear square."""
    rng = np.random.default_rng(1)
    U = rng.normal(size=(SMALL.n_intervals + 1, 6))
    t_nodes = np.linspace(0, SMALL.T, SMALL.n_intervals + 1)
    t = np.linspace(0, SMALL.T, 40001)
    u = np.column_stack([np.interp(t, t_nodes, U[:, j]) for j in range(6)])
    ref = np.trapezoid((u ** 2) @ np.asarray(SMALL.weights), t)
    H = effort_hessian(SMALL)
    assert abs(U.ravel() @ H @ U.ravel() - ref) < 1e-7 * ref  # trapezoid error O(dt^2)
    assert abs(float(effort_cost(SMALL, jnp.asarray(U))) - ref) < 1e-7 * ref


@pytest.fixture(scope="module")
def linearized(params, goal, init):
    """The small problem's linearisation, jitted once: ``z ↦ (c, C, ok, xp, Jac)``."""
    _, _, xp = init
    x0 = start_state(params, SMALL)
    xg = jnp.concatenate([goal, jnp.zeros(6)])
    return jax.jit(lambda z_: _linearize(params, SMALL, x0, xg, z_, xp[:-1]))


def test_merit_gradient_matches_finite_differences(params, goal, init, linearized):
    """The solver's gradient of the merit ``E + λᵀc + ρ/2 |c|²`` in the controls and node
    states (``2Hu + Cᵀ(λ + ρc)``, ``C`` by forward-mode autodiff through the RK4 rollout
    and the implicit-function derivatives of forward kinematics) vs central differences."""
    eff, nodes, xp = init
    z = jnp.concatenate([eff.reshape(-1), nodes[1:-1].reshape(-1)])
    n = SMALL.n_intervals
    rng = np.random.default_rng(2)
    lam = jnp.asarray(rng.normal(size=12 * n))
    mu = jnp.zeros(4 * 3 * (n - 1))
    rho = 1e3
    x0 = start_state(params, SMALL)
    xg = jnp.concatenate([goal, jnp.zeros(6)])
    c, C, ok, _, _ = linearized(z)
    assert bool(ok)
    H = jnp.asarray(effort_hessian(SMALL))
    nu = _index(SMALL).nu
    g = jnp.concatenate([2 * H @ z[:nu], jnp.zeros(z.size - nu)]) + C.T @ (lam + rho * c)
    f = jax.jit(lambda z_: merit(params, SMALL, x0, xg, z_, xp[:-1], lam, mu, rho))
    h = 1e-6
    for _ in range(3):
        d = jnp.asarray(rng.normal(size=_index(SMALL).nz))
        fd = (f(z + h * d) - f(z - h * d)) / (2 * h)
        assert abs(float(g @ d) - float(fd)) <= FD_REL * (1 + abs(float(fd)))
    # and the cost alone in the controls: E = uᵀHu, exact integral, gradient 2Hu
    du = jnp.asarray(rng.normal(size=nu))
    fd = (effort_cost(SMALL, (z[:nu] + h * du).reshape(-1, 6))
          - effort_cost(SMALL, (z[:nu] - h * du).reshape(-1, 6))) / (2 * h)
    assert abs(float(2 * H @ z[:nu] @ du) - float(fd)) <= FD_REL * (1 + abs(float(fd)))


def test_segment_curvature_matches_differences_of_the_jacobian(params, goal, init,
                                                               linearized):
    """The exact Hessian's constraint part, ``Σ_k P_kᵀ ∇²(λ_kᵀΦ_k) P_k`` (one-sided
    differences of reverse-mode gradients), times random directions, vs central
    differences of ``Cᵀλ`` with ``C`` from forward mode: two AD modes, two difference
    schemes."""
    eff, nodes, xp = init
    z = jnp.concatenate([eff.reshape(-1), nodes[1:-1].reshape(-1)])
    n = SMALL.n_intervals
    rng = np.random.default_rng(3)
    lam = jnp.asarray(rng.normal(size=12 * n))
    x0 = start_state(params, SMALL)
    xg = jnp.concatenate([goal, jnp.zeros(6)])
    _, _, _, _, Jac = linearized(z)

    @jax.jit
    def curvature(z_, Jac_):
        U, Xi = _unpack(SMALL, z_)
        X = _node_states(SMALL, x0, xg, Xi)
        B = _segments_curvature(params, SMALL, X[:-1], xp[:-1], U[:-1], U[1:], Jac_,
                                lam.reshape(n, 12), "fast")
        return _scatter_blocks(SMALL, B)

    Hc = np.asarray(curvature(z, Jac))
    np.testing.assert_allclose(Hc, Hc.T, atol=1e-12 * np.abs(Hc).max())
    h = 1e-5
    for _ in range(3):
        d = jnp.asarray(rng.normal(size=_index(SMALL).nz))
        fd = (linearized(z + h * d)[1].T @ lam - linearized(z - h * d)[1].T @ lam) / (2 * h)
        err = np.abs(Hc @ np.asarray(d) - np.asarray(fd)).max()
        assert err <= CURVATURE_REL * np.abs(fd).max(), (err, np.abs(fd).max())


def test_jax_solution_feasible(jax_solution, params, goal):
    r = jax_solution
    assert bool(r.converged) and bool(r.kinematics_ok)
    assert float(r.violation) <= FEASIBLE
    np.testing.assert_allclose(np.asarray(r.nodes[-1, :6]), np.asarray(goal), atol=0)
    # the continuity residual of the last segment is the final-state error
    assert np.abs(np.asarray(r.continuity)).max() <= FEASIBLE


def test_same_optimum_as_ipopt(jax_solution, params, goal, init):
    """ctjax's solver and IPOPT on the same discretised problem: same cost, both feasible."""
    from ctjax.ipopt_baseline import IpoptBaseline

    ip = IpoptBaseline(params, SMALL).solve(np.asarray(goal), init)
    assert ip.success, ip.status
    assert ip.violation <= FEASIBLE
    assert float(jax_solution.violation) <= FEASIBLE
    rel = abs(float(jax_solution.cost) - ip.cost) / ip.cost
    assert rel < SAME_OPTIMUM, (float(jax_solution.cost), ip.cost)
    # the efforts themselves agree too (a strictly convex cost has one minimiser nearby)
    peak = np.abs(ip.efforts).max()
    assert np.abs(np.asarray(jax_solution.efforts) - ip.efforts).max() <= 1e-2 * peak


def test_inverse_dynamics_start_reaches_the_same_optimum(params, goal, jax_solution):
    """From the quintic's inverse-dynamics efforts (a start whose first step leaves the
    constraints nearly satisfied, where the earlier ℓ1-merit line search crawled) the
    filter line search ends at the zero-efforts start's minimiser."""
    init_id = _initial_guess_jit(params, SMALL, goal)
    r = solve(params, SMALL, OPTS, xa_goal=goal, init=init_id)
    assert float(r.violation) <= FEASIBLE and bool(r.kinematics_ok)
    rel = abs(float(r.cost) - float(jax_solution.cost)) / float(jax_solution.cost)
    assert rel < SAME_OPTIMUM, (float(r.cost), float(jax_solution.cost))


def test_batch_equals_one_at_a_time(params, jax_solution, goal, init):
    """A vmapped solve over goals gives each goal's unbatched answer."""
    other = dataclass_goal(params, (0.0, 0.01, 0.0), (0.0, -0.04, 0.0))
    goals = jnp.stack([goal, other])
    inits = [_initial_guess_jit(params, SMALL, g, "zero") for g in goals]
    stacked = tuple(jnp.stack([i[j] for i in inits]) for j in range(3))
    rb = solve_batch(params, SMALL, goals, OPTS, init=stacked)
    r2 = solve(params, SMALL, OPTS, xa_goal=other, init=inits[1])
    for k, r in enumerate((jax_solution, r2)):
        assert bool(rb.converged[k])
        np.testing.assert_allclose(np.asarray(rb.efforts[k]), np.asarray(r.efforts),
                                   rtol=1e-7, atol=1e-7 * float(np.abs(r.efforts).max()))
        assert abs(float(rb.cost[k]) - float(r.cost)) <= 1e-8 * float(r.cost)


def dataclass_goal(params, shift, angles):
    import dataclasses
    return check_goal(params, dataclasses.replace(SMALL, goal_shift=shift, goal_angles=angles))


def test_unreachable_goal_has_clear_message(params):
    import dataclasses
    far = dataclasses.replace(SMALL, goal_shift=(0.0, 0.5, 0.0))
    with pytest.raises(TrajOptError, match="outside the workspace"):
        check_goal(params, far)
    tilted = dataclasses.replace(SMALL, goal_shift=(0.0, 0.0, 0.0), goal_angles=(0.0, 0.0, 0.0),
                                 b_start=0.35, b_max=0.34)
    with pytest.raises(TrajOptError, match=r"outside the limits: .*b1 = 0\.35"):
        check_goal(params, tilted)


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
    """summary.json keys promised by the issue are written by the CLI (source check)."""
    import inspect

    from ctjax.cli import optimize as cli
    src = inspect.getsource(cli.run)
    for key in ("cost", "max_violation", "iterations", "compile_s", "solve_s", "method"):
        assert f'"{key}"' in src
    json.dumps({})  # json is what writes it
