"""The SQP solver of the minimum-effort problem: :func:`solve`, :func:`solve_batch`, and
:func:`compile_solver` (compile once, time the compile, solve many times).

**SQP with a Gauss–Newton Hessian, optionally Newton near the solution.**  The cost
``E = uᵀHu`` is an exact quadratic, so its Hessian ``2H`` is the Gauss–Newton Hessian; the
continuity constraints are linearised through the rollout (``C = ∂c/∂z`` assembled from the
12×24 segment Jacobians, forward-mode autodiff through the RK4 steps and the implicit-function
derivatives of forward kinematics), and each iteration solves the dense KKT system
``[W, Cᵀ, G_aᵀ; C, 0, 0; G_a, 0, 0] [dz; λ; ν] = −[∇E; c; g_a]`` for the step and the
multipliers.  ``W = 2H`` (constrained Gauss–Newton, Bock's method; the default,
``SolverOptions(hessian="gauss-newton")``) converges linearly: the full benchmark problem
(20 ms segments) in 15 trial points, the small test problem (50 ms segments) in about 55.
With ``hessian="exact"``, once the violation is below ``SolverOptions.exact_below``, ``W``
also holds the constraints' curvature ``Σ_k ∇²(λ_kᵀΦ_k)``
(:func:`~ctjax.optimize.curvature.segments_curvature`) and the reduced Hessian is shifted to be
positive definite (inertia correction).

**Limits** ``g(z) = Gz − h ≤ 0`` (bounds on the node states, linear in ``z``) enter each KKT
system as equalities for a working set: the violated rows, and the rows at their bound whose
multiplier ``ν`` is positive (a row whose multiplier turns negative is let go).  A full step
puts every working row exactly on its bound.

**Globalisation**: a filter (Wächter & Biegler's, IPOPT's constants) on ``(|c|₁ + limit
excess, objective)``.  A rejected trial re-solves the KKT system at the accepted point with
the primal block damped (Levenberg–Marquardt, ×10 per rejection, ÷10 per acceptance); only
past a damping of 1e6 × the cost's curvature scale is the step length halved instead.

Everything is one ``jax.jit``-compiled ``lax.while_loop`` with a fixed-size history, so it
``vmap``s over a batch of goals.  Why these choices, and what was tried and dropped (an
ℓ1-merit line search, an augmented Lagrangian for the limits, block-BFGS curvature, Newton
from the start): ``docs/optimisation.md``.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from ctjax.optimize.curvature import scatter_blocks, segments_curvature
from ctjax.optimize.guess import initial_guess
from ctjax.optimize.problem import (
    History,
    SolverOptions,
    TrajOptProblem,
    TrajOptResult,
    check_goal,
    effort_cost,
    effort_hessian,
    start_state,
)
from ctjax.optimize.transcription import (
    SEGMENT_AXIS,
    index,
    limits_matrix,
    linearize,
    node_states,
    on_first_device,
    unpack,
)
from ctjax.params import Params
from ctjax.program_store import stored
from ctjax.runtime import ensure_x64

__all__ = ["ACTIVE_TOL", "ACTIVE_WINDOW", "solve", "solve_batch", "compile_solver", "CompiledSolver",
           "prepare_solver"]

# The limits' working set (m and rad): a row is held as an equality when violated by more
# than ACTIVE_TOL (above round-off, so a row the last step put on its bound and let go
# stays let go), or when within ACTIVE_WINDOW of its bound with a positive multiplier.
ACTIVE_TOL = 1e-12
ACTIVE_WINDOW = 1e-6

# The filter line search (Wächter & Biegler 2006, IPOPT's constants): a trial is taken
# when the filter admits it and it improves the objective (Armijo, when the step is a
# descent direction and the point nearly feasible) or the violation.
_GAM_TH, _GAM_F, _ETA, _S_TH, _S_F, _DELTA = 1e-5, 1e-5, 1e-4, 1.1, 2.3, 1.0
# A rejected trial damps the KKT system's primal block (Levenberg–Marquardt), from
# _LM_FIRST, ×10 per rejection, ÷10 per acceptance; the step length is halved only once
# the damping passes _LM_MAX (both relative to the cost's curvature scale).
_LM_FIRST, _LM_MAX = 1e-3, 1e6


class _Setup(NamedTuple):
    """The problem's constant arrays for one goal: the fixed end states (12,), the effort
    cost ``E = uᵀ Hm u`` and its Hessian in ``z``, the limit rows ``g = G z − hv``, the
    cost's curvature scale ``h_scale``."""

    x_start: jax.Array
    x_goal: jax.Array
    Hm: jax.Array
    hess_E: jax.Array
    G: jax.Array
    hv: jax.Array
    h_scale: jax.Array


class _State(NamedTuple):
    z: jax.Array           # accepted point
    xp: jax.Array          # (N, 18) passive warm starts at the segment starts
    c: jax.Array           # (12N,) continuity at z
    C: jax.Array           # (12N, nz) its Jacobian
    ok: jax.Array
    dz: jax.Array          # SQP step from z
    f: jax.Array           # objective (effort + limit terms) at z
    gdz: jax.Array         # ∇f · dz
    filt: jax.Array        # (max_iter + 1, 2) filter entries (θ, f); +inf = empty
    lam: jax.Array         # continuity multipliers (12N,)
    mu: jax.Array          # limit multipliers ν ≥ 0 (n_limits,)
    alpha: jax.Array       # step length of the pending trial
    k: jax.Array           # trials so far
    n_acc: jax.Array       # accepted steps so far
    done: jax.Array
    hist: History
    W: jax.Array           # (nz, nz) the step's model Hessian at z (before damping)
    damp: jax.Array        # Levenberg–Marquardt damping of the next KKT solve
    g: jax.Array           # (n_limits,) limit rows Gz − h at z (≤ 0 feasible)
    act: jax.Array         # (n_limits,) bool, the working set of the step dz



def _setup(params, problem, xa_goal) -> _Setup:
    ix = index(problem)
    Hm = jnp.asarray(effort_hessian(problem))
    G, hv = limits_matrix(params, problem)
    hess_E = jnp.zeros((ix.nz, ix.nz)).at[:ix.nu, :ix.nu].set(2 * Hm)
    return _Setup(start_state(params, problem), jnp.concatenate([xa_goal, jnp.zeros(6)]), Hm,
                  hess_E, G, hv, jnp.max(jnp.diag(Hm)))


def _cost_terms(su: _Setup, z):
    """Effort cost: value, gradient, Hessian; and the limit rows ``g = Gz − h``."""
    nu = su.Hm.shape[0]
    u = z[:nu]
    return (u @ su.Hm @ u, jnp.concatenate([2 * su.Hm @ u, jnp.zeros(z.shape[0] - nu)]), su.hess_E,
            su.G @ z - su.hv)


def _working_set(g, nu):
    """Limit rows held as equalities in the next step: the violated ones, and those at
    their bound whose multiplier says they should stay there (a row whose multiplier
    turned negative is let go)."""
    return (g > ACTIVE_TOL) | ((nu > 0) & (g > -ACTIVE_WINDOW))


def _kkt_step(su: _Setup, opts: SolverOptions, W, damp, C, grad, c, act, g):
    """SQP step and multipliers: the continuity rows and the working set's limit rows
    ``G_a`` as equalities, ``[W + (δ₀ + damp) I, Cᵀ, G_aᵀ; C, 0, 0; G_a, 0, 0]
    [dz; λ; ν] = −[∇E; c; g_a]`` (the other limit rows read ``ν_i = 0``).
    Returns ``(dz, λ, ν ≥ 0)``."""
    nz, nc, ng = W.shape[0], C.shape[0], su.G.shape[0]

    def solve():
        Ga = su.G * act[:, None]
        K = jnp.block([
            [W + (opts.damping0 * su.h_scale + damp) * jnp.eye(nz), C.T, Ga.T],
            [C, jnp.zeros((nc, nc + ng))],
            [Ga, jnp.zeros((ng, nc)), -jnp.diag(1.0 - act)]])
        return jnp.linalg.solve(K, -jnp.concatenate([grad, c, g * act]))

    sol = on_first_device(solve, opts.devices)
    return sol[:nz], sol[nz:nz + nc], jnp.maximum(0.0, sol[nz + nc:])


def _stationarity(su: _Setup, grad, C, lam, nu):
    return jnp.max(jnp.abs(grad + C.T @ lam + su.G.T @ nu)) / (1.0 + jnp.max(jnp.abs(grad)))


def _theta(c, g):
    """The filter's infeasibility: ``|c|₁`` plus the limits' excess."""
    return jnp.sum(jnp.abs(c)) + jnp.sum(jnp.maximum(0.0, g))


def _violation(c, g):
    return jnp.maximum(jnp.max(jnp.abs(c)), jnp.maximum(0.0, jnp.max(g, initial=0.0)))


def _empty_filter(opts: SolverOptions):
    return jnp.full((opts.max_iter + 1, 2), jnp.inf)


def _initial_state(problem, opts: SolverOptions, su: _Setup, init) -> _State:
    """The loop's state before the first trial: ``init``'s point, an empty filter."""
    ix = index(problem)
    nc, ng = 12 * problem.n_intervals, su.G.shape[0]
    eff0, nodes0, xp_nodes0 = init
    z0 = jnp.concatenate([eff0.reshape(-1), nodes0[1:-1].reshape(-1)])
    nan = jnp.full(opts.max_iter, jnp.nan)
    return _State(z0, xp_nodes0[:-1], jnp.zeros(nc), jnp.zeros((nc, ix.nz)), jnp.array(False),
                  jnp.zeros(ix.nz), jnp.array(jnp.inf), jnp.array(0.0), _empty_filter(opts),
                  jnp.zeros(nc), jnp.zeros(ng), jnp.array(1.0), jnp.array(0),
                  jnp.array(0), jnp.array(False), History(nan, nan, nan, nan, nan, nan),
                  jnp.zeros((ix.nz, ix.nz)), jnp.array(0.0), jnp.zeros(ng), jnp.zeros(ng, bool))


def _filter_verdict(opts: SolverOptions, s: _State, f_t, th_t, ok_t, theta_s):
    """Whether the trial (objective ``f_t``, infeasibility ``th_t``) is taken, and the
    filter after it: ``(accept, switching & armijo, filter)``."""
    first = s.k == 0
    admitted = jnp.all((th_t < (1 - _GAM_TH) * s.filt[:, 0])
                       | (f_t < s.filt[:, 1] - _GAM_F * s.filt[:, 0]))
    switching = (s.gdz < 0) & (s.alpha * (-s.gdz) ** _S_F > _DELTA * theta_s ** _S_TH)
    armijo = f_t <= s.f + _ETA * s.alpha * s.gdz
    better = (th_t <= (1 - _GAM_TH) * theta_s) | (f_t <= s.f - _GAM_F * theta_s)
    tiny = s.alpha < 1e-8  # no admissible step along dz: take it (restart the filter)
    accept = first | (jnp.isfinite(f_t) & jnp.isfinite(th_t) & ok_t
                      & ((admitted & jnp.where(switching, armijo, better)) | tiny))
    # a step that is not an objective-descent (f-type) step enters the filter
    grow = accept & ~first & ~(switching & armijo)
    filt = jnp.where(tiny, _empty_filter(opts), s.filt)
    filt = filt.at[s.n_acc + 1].set(jnp.where(
        grow, jnp.array([(1 - _GAM_TH) * theta_s, s.f - _GAM_F * theta_s]),
        filt[s.n_acc + 1]))
    filt = filt.at[0].set(jnp.where(first, jnp.array([1e4 * jnp.maximum(1.0, th_t),
                                                      -jnp.inf]), filt[0]))
    return accept, filt


def _newton_hessian(params, problem, opts: SolverOptions, su: _Setup, s: _State, z_try, C, Jac,
                    grad, hess):
    """The constraints' curvature, weighted by the least-squares multipliers at this point,
    argmin |∇E + Gᵀν + Cᵀλ|.  (The QP's own multipliers feed back: they carry the
    curvature term W dz of the last step, and W is weighted by them; far from the
    solution that loop grows without bound.)  Then the inertia correction: the reduced
    Hessian ZᵀWZ (Z = Vc[nc:]ᵀ, an orthonormal basis of C's null space) shifted to be
    positive definite by δ ZZᵀ, which leaves the QP's multipliers those of the unshifted
    system."""
    nc, n = C.shape[0], problem.n_intervals
    Uc, Sc, Vc = on_first_device(lambda: jnp.linalg.svd(C, full_matrices=True), opts.devices)
    lam_ls = -Uc @ ((Vc[:nc] @ (grad + su.G.T @ s.mu)) / Sc)
    U, Xi = unpack(problem, z_try)
    X = node_states(problem, su.x_start, su.x_goal, Xi)
    B = segments_curvature(params, problem, X[:-1], s.xp, U[:-1], U[1:], Jac,
                           lam_ls.reshape(n, 12), opts.dynamics, opts.devices)
    W = hess + scatter_blocks(problem, B)
    Z = Vc[nc:].T
    lmin = on_first_device(lambda: jnp.linalg.eigvalsh(Z.T @ W @ Z)[0], opts.devices)
    return W + jnp.maximum(0.0, 1e-6 * su.h_scale - lmin) * (Z @ Z.T)


def _at_accepted(params, problem, opts: SolverOptions, su: _Setup, s: _State, z_try, c_t, C, Jac,
                 grad, hess, g, viol_t, axis):
    """At the accepted trial point (continuity ``c_t``, its Jacobian ``C`` and the segment
    Jacobians ``Jac``), solve the KKT system for the next step.  ``axis``: the batch's
    ``vmap`` axis name (None for one goal)."""
    act = _working_set(g, s.mu)
    if opts.hessian == "exact":
        # Newton once the violation is small (and past exact_after trials); Gauss–Newton
        # (the cost's Hessian) before.  In a batch the branch is taken for all goals or
        # none: its predicate reduced over the batch stays a branch under vmap, where a
        # per-goal one would compute the curvature for every goal at every trial.
        use = (viol_t <= opts.exact_below) & (s.k >= opts.exact_after)
        any_use = use if axis is None else jax.lax.pmax(use.astype(jnp.int32), axis) > 0
        newton = functools.partial(_newton_hessian, params, problem, opts, su, s, z_try, C, Jac,
                                   grad, hess)
        hess = jax.lax.cond(any_use, lambda: jnp.where(use, newton(), hess), lambda: hess)
    lm_first = _LM_FIRST * su.h_scale
    damp = jnp.where(s.damp <= lm_first * 1.0001, 0.0, s.damp / 10)  # trust again
    dz_new, lam_new, nu_new = _kkt_step(su, opts, hess, damp, C, grad, c_t, act, g)
    stat = _stationarity(su, grad, C, s.lam, s.mu)
    small = jnp.max(jnp.abs(dz_new)) <= opts.tol_step * (1.0 + jnp.max(jnp.abs(z_try)))
    return (C, nu_new, dz_new, lam_new, grad @ dz_new, viol_t, stat, small, hess, damp, g, act)


def _at_rejected(opts: SolverOptions, su: _Setup, s: _State):
    """The accepted point's numbers again, and a shorter step from it: the KKT system
    re-solved with the primal block damped ten times more."""
    _, grad, _, _ = _cost_terms(su, s.z)
    stat = _stationarity(su, grad, s.C, s.lam, s.mu)
    damp = jnp.maximum(s.damp * 10, _LM_FIRST * su.h_scale)
    dz_new, lam_new, nu_new = _kkt_step(su, opts, s.W, damp, s.C, grad, s.c, s.act, s.g)
    return (s.C, nu_new, dz_new, lam_new, grad @ dz_new, _violation(s.c, s.g),
            stat, jnp.array(False), s.W, damp, s.g, s.act)


# One trial point's progress line (SolverOptions.progress; the command line prints the history
# with it): i trial, c cost, v violation, g |grad L|, st step, a alpha
TRIAL_LINE = ("trial {i:3d}  cost {c:.10e}  violation {v:.2e}  |grad L| {g:.2e}  "
              "step {st:.2e}  alpha {a:.1e}")


def _record(opts: SolverOptions, su: _Setup, s: _State, z, f, viol, stat, step) -> History:
    """The history with trial ``s.k``'s row filled (and printed with ``opts.progress``)."""
    nu = su.Hm.shape[0]
    i = s.k
    h = s.hist
    cost = z[:nu] @ su.Hm @ z[:nu]
    if opts.progress:
        jax.debug.print(TRIAL_LINE, i=i, c=cost, v=viol, g=stat, st=step, a=s.alpha)
    return History(h.cost.at[i].set(cost), h.violation.at[i].set(viol),
                   h.grad_norm.at[i].set(stat), h.step.at[i].set(step),
                   h.alpha.at[i].set(s.alpha), h.merit.at[i].set(f))


def _trial(params, problem, opts: SolverOptions, su: _Setup, s: _State, axis=None) -> _State:
    """One pass of the loop: roll the segments out at the trial point ``z + α dz``,
    accept or reject it by the filter, and from the accepted point solve for the next
    step (under ``vmap`` both branches run)."""
    first = s.k == 0
    z_try = s.z + s.alpha * s.dz
    # the trial's residuals and their Jacobian in one pass through the segments (the RK4
    # steps' variational equations): a rejected trial pays for a Jacobian it does not use,
    # but the program holds one copy of the rollout instead of two (half the compile), and
    # under vmap both branches of the cond below would run anyway
    c_t, C_t, ok_t, xp_t, Jac_t = linearize(params, problem, su.x_start, su.x_goal, z_try, s.xp,
                                            opts.dynamics, opts.devices)
    theta_s = _theta(s.c, s.g)  # at the accepted point
    f_t, grad_t, hess_t, g_t = _cost_terms(su, z_try)
    th_t = _theta(c_t, g_t)
    viol_t = _violation(c_t, g_t)
    accept, filt = _filter_verdict(opts, s, f_t, th_t, ok_t, theta_s)
    sel = lambda a, b: jnp.where(accept, a, b)
    z, c, ok, xp = sel(z_try, s.z), sel(c_t, s.c), sel(ok_t, s.ok), sel(xp_t, s.xp)
    step = jnp.where(first, 0.0, jnp.max(jnp.abs(z_try - s.z))) * accept

    def accepted():
        return _at_accepted(params, problem, opts, su, s, z_try, c_t, C_t, Jac_t, grad_t, hess_t, g_t,
                            viol_t, axis)

    C, mu, dz, lam, gdz, viol, stat, small, W, damp, g, act = jax.lax.cond(
        accept, accepted, lambda: _at_rejected(opts, su, s))
    f = jnp.where(accept, f_t, s.f)
    done = (viol <= opts.tol_violation) & ok & ((stat <= opts.tol_stationarity) | small)
    done = done & ~first & accept
    # full steps while the damping can still grow; past that, halve the step length
    alpha = jnp.where(accept | (damp < _LM_MAX * su.h_scale), 1.0, s.alpha * 0.5)
    hist = _record(opts, su, s, z, f, viol, stat, step)
    return _State(z, xp, c, C, ok, dz, f, gdz, filt, lam, mu, alpha,
                  s.k + 1, s.n_acc + (accept & ~first), done, hist, W, damp, g, act)


def _result(problem, su: _Setup, s: _State) -> TrajOptResult:
    n = problem.n_intervals
    U, Xi = unpack(problem, s.z)
    viol = _violation(s.c, su.G @ s.z - su.hv)
    return TrajOptResult(
        U, node_states(problem, su.x_start, su.x_goal, Xi), effort_cost(problem, U), viol,
        s.c.reshape(n, 12), s.n_acc, s.k, s.done, s.ok, s.lam.reshape(n, 12), s.hist)


def _solve_goal(params, problem, opts, xa_goal, init, axis):
    """One goal; ``init = (efforts (N+1, 6), nodes (N+1, 12), xp_nodes (N+1, 18))``: the
    SQP loop (:func:`_trial`) from :func:`_initial_state` until converged or
    ``opts.max_iter`` trials.  ``axis``: the ``vmap`` axis name of a batch of goals, or None."""
    su = _setup(params, problem, xa_goal)
    s = jax.lax.while_loop(lambda s: (~s.done) & (s.k < opts.max_iter),
                           functools.partial(_trial, params, problem, opts, su, axis=axis),
                           _initial_state(problem, opts, su, init))
    return _result(problem, su, s)


def _solve_core(params, problem, opts, xa_goal, init):
    """One goal (:func:`_solve_goal`); with ``opts.devices > 1`` the whole loop on each of
    that many devices (``shard_map``, every input and output replicated), which split each
    trial's segments between them (:func:`~ctjax.optimize.transcription.split_segments`)."""
    if opts.devices == 1:
        return _solve_goal(params, problem, opts, xa_goal, init, None)
    mesh = Mesh(np.array(jax.devices()[:opts.devices]), (SEGMENT_AXIS,))
    one = lambda p, g, i: _solve_goal(p, problem, opts, g, i, None)  # noqa: E731
    return jax.shard_map(one, mesh=mesh, in_specs=PartitionSpec(), out_specs=PartitionSpec(),
                         check_vma=False)(params, xa_goal, init)


def _solve_batch_core(params, problem, opts, xa_goals, inits):
    """:func:`_solve_goal` ``vmap``-ed over goals (``xa_goals`` (B, 6), ``inits`` batched)."""
    one = lambda g, i: _solve_goal(params, problem, opts, g, i, "goals")  # noqa: E731
    return jax.vmap(one, axis_name="goals")(xa_goals, inits)


_PROBLEM, _OPTIONS = TrajOptProblem(), SolverOptions()  # the defaults (frozen)
# jit-compiled, the traced programs kept on disk (ctjax/program_store.py)
_solve_jit = stored(_solve_core, name="solver", static_argnums=(1, 2))
_solve_batch_jit = stored(_solve_batch_core, name="solver_batch", static_argnums=(1, 2))


def _check_devices(opts: SolverOptions, batched: bool) -> None:
    """Refuse ``opts.devices`` this process cannot give, before any compile."""
    if opts.devices == 1:
        return
    if batched:
        raise ValueError(f"SolverOptions.devices={opts.devices}: a batch of goals runs on one device "
                         "(devices=1); split the goals between calls instead")
    have = jax.device_count()
    if opts.devices > have:
        raise ValueError(
            f"SolverOptions.devices={opts.devices} but this process has {have} JAX device(s); "
            f"call jax.config.update('jax_num_cpu_devices', {opts.devices}) (or set "
            f"JAX_NUM_CPU_DEVICES={opts.devices}) before the first JAX computation")


def _default_init(params, problem, xa_goal, dynamics, batched):
    if not batched:
        return initial_guess(params, problem, xa_goal, dynamics=dynamics)
    # per goal, with the unbatched (already compiled) guess
    inits = [initial_guess(params, problem, g, dynamics=dynamics) for g in xa_goal]
    return tuple(jnp.stack([i[j] for i in inits]) for j in range(3))


def solve(params: Params, problem: TrajOptProblem = _PROBLEM,
          opts: SolverOptions = _OPTIONS, xa_goal: jax.Array | None = None,
          init=None) -> TrajOptResult:
    """Solve the minimum-effort problem for one goal (jit-compiled end to end).

    ``xa_goal`` (6,) the goal actuators (default: :func:`check_goal` of the problem's
    goal pose, which raises :class:`TrajOptError` for an unreachable goal); ``init``
    the start point ``(efforts, nodes, xp_nodes)`` (default :func:`initial_guess`).  Check
    ``result.converged``; an infeasible problem returns its best point with
    ``converged == False`` and its ``violation``.  To time the compile, or to solve many
    times with one compilation, use :func:`compile_solver`.  ``SolverOptions(devices=n)``
    splits the work over ``n`` devices of this process (``docs/optimisation.md``).
    """
    ensure_x64()
    _check_devices(opts, False)
    if xa_goal is None:
        xa_goal = check_goal(params, problem)
    xa_goal = jnp.asarray(xa_goal, jnp.float64)
    init = _default_init(params, problem, xa_goal, opts.dynamics, False) if init is None else init
    return _solve_jit(params, problem.structure(), opts, xa_goal, init)


def solve_batch(params: Params, problem: TrajOptProblem, xa_goals: jax.Array,
                opts: SolverOptions = _OPTIONS, init=None) -> TrajOptResult:
    """Solve for a batch of goals ``xa_goals`` (B, 6) at once (``vmap`` of :func:`solve`);
    every field of the result has a leading batch axis.  One goal's failure does not
    spoil the others (check ``converged`` per item).

    The loop runs until its slowest goal stops, and every trial costs every goal a
    linearisation, so Gauss–Newton's slow goals hold up the batch: ``SolverOptions(
    hessian="exact", exact_after=K)`` gives them Newton's steps after ``K`` cheap ones
    (measurements in ``docs/optimisation.md``)."""
    ensure_x64()
    _check_devices(opts, True)
    xa_goals = jnp.asarray(xa_goals, jnp.float64)
    init = _default_init(params, problem, xa_goals, opts.dynamics, True) if init is None else init
    return _solve_batch_jit(params, problem.structure(), opts, xa_goals, init)


@dataclasses.dataclass(frozen=True, eq=False)
class CompiledSolver:
    """The solver compiled for one problem, options and input shapes (:func:`compile_solver`).

    Call it as ``solver(params, xa_goal, init)`` (or ``solver.solve(...)``): ``xa_goal``
    (6,) (``(B, 6)`` when ``batched``) and ``init`` shaped like the example it was
    compiled with (:func:`initial_guess`'s ``(efforts, nodes, xp_nodes)``, with a leading
    batch axis when ``batched``); it returns a :class:`TrajOptResult` without compiling
    again.  ``init`` and ``xa_goal``: the example inputs (the defaults of a call).

    Timings (s, wall clock): ``trace_s`` tracing the Python program to a jaxpr (or loading
    it, traced by an earlier process, from the program store: :mod:`ctjax.program_store`),
    ``lower_s`` lowering it to StableHLO, ``xla_s`` XLA's compile (or the on-disk cache's
    load, ``ctjax.configure``), ``compile_s`` their sum.
    """

    problem: TrajOptProblem
    options: SolverOptions
    batched: bool
    xa_goal: jax.Array
    init: tuple
    trace_s: float
    lower_s: float
    xla_s: float
    compiled: object = dataclasses.field(repr=False)

    @property
    def compile_s(self) -> float:
        return self.trace_s + self.lower_s + self.xla_s

    def solve(self, params: Params, xa_goal: jax.Array | None = None, init=None) -> TrajOptResult:
        """Run the compiled solver (defaults: the example goal and start point)."""
        ensure_x64()
        xa_goal = self.xa_goal if xa_goal is None else jnp.asarray(xa_goal, jnp.float64)
        return self.compiled(params, xa_goal, self.init if init is None else init)

    __call__ = solve


def compile_solver(params: Params, problem: TrajOptProblem = _PROBLEM,
                   options: SolverOptions = _OPTIONS, xa_goal: jax.Array | None = None,
                   init=None, *, batched: bool = False) -> CompiledSolver:
    """Compile the solver of :func:`solve` (or, ``batched``, of :func:`solve_batch`) for
    ``problem`` and ``options``, ahead of time, and time the compile by stage.

    ``xa_goal``: the example goal actuators (6,) (``(B, 6)`` batched), default
    :func:`check_goal` of the problem's goal pose (unbatched only); ``init`` the example
    start point, default :func:`initial_guess` of each goal (not part of the timings).
    Returns a :class:`CompiledSolver`: ``compile_s`` (``trace_s``, ``lower_s``, ``xla_s``)
    and ``solver(params, xa_goal, init)`` solves without compiling again::

        solver = ctjax.optimize.compile_solver(params, problem, options)
        print(f"compile {solver.compile_s:.1f} s")
        result = solver(params)              # the example goal and start point
    """
    ensure_x64()
    _check_devices(options, batched)
    if xa_goal is None:
        if batched:
            raise ValueError("compile_solver(batched=True) needs the example goals xa_goal (B, 6)")
        xa_goal = check_goal(params, problem)
    xa_goal = jnp.asarray(xa_goal, jnp.float64)
    want = (2 if batched else 1, 6)
    if xa_goal.ndim != want[0] or xa_goal.shape[-1] != 6:
        raise ValueError(f"compile_solver: xa_goal must have shape {'(B, 6)' if batched else '(6,)'}, "
                         f"got {xa_goal.shape}")
    if init is None:
        init = _default_init(params, problem, xa_goal, options.dynamics, batched)
    init = tuple(jnp.asarray(a, jnp.float64) for a in init)
    fn = _solve_batch_jit if batched else _solve_jit
    compiled, trace_s, lower_s, xla_s = fn.aot(params, problem.structure(), options, xa_goal, init)
    return CompiledSolver(problem, options, batched, xa_goal, init, trace_s, lower_s, xla_s, compiled)


def prepare_solver(params: Params, problem: TrajOptProblem = _PROBLEM, options: SolverOptions = _OPTIONS,
                   xa_goal: jax.Array | None = None) -> None:
    """Compile (or load) the program of :func:`compile_solver` for ``problem`` and ``options``
    (one goal, a start point shaped as :func:`initial_guess`'s) without running it, so that a
    later :func:`compile_solver` or :func:`solve` in this process starts at once; meant for a
    background thread while the start point is computed."""
    ensure_x64()
    _check_devices(options, False)
    xa_goal = check_goal(params, problem) if xa_goal is None else xa_goal
    n = problem.n_intervals + 1
    shapes = tuple(np.zeros((n, k)) for k in (6, 12, 18))  # (efforts, nodes, xp_nodes)
    _solve_jit.prepare(params, problem.structure(), options, jnp.asarray(xa_goal, jnp.float64), shapes)
