"""The fast path (ctjax.fast) equals the readable reference at random states, to round-off.

References: ``ctjax.kinematics.forward_kinematics``, ``ctjax.virtual_work`` (Eq. 37–40),
``ctjax.inverse_dynamics`` (Eq. 30/40) and ``ctjax.simulation``.  Gradients are compared
with the reference's autodiff, or with central differences where the reference would
take minutes to compile.  (The benchmark's smoke run is tests/test_benchmark_smoke.py.)
"""

from __future__ import annotations

import importlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ctjax
from ctjax import fast, kinematics, simulation, virtual_work
from ctjax.kinematics import KinematicsError

reference_id = importlib.import_module("ctjax.inverse_dynamics")

N_STATES = 8
# Both Newton solves stop at |f| < 1e-13 m; cond(J_p) is O(10–100) here, so two roots
# found from different iterates agree to ~1e-11 in q (m, rad).
TOL_Q = 1e-10
# Accelerations / efforts: the same sums in a different order and a different 6×6
# factorisation (Cholesky vs LU); cond(M̃) ~ 1e3 → relative round-off ~1e-12.
RTOL_DYN = 1e-9
# Derivatives by the implicit function theorem / autodiff on both sides: round-off.
RTOL_GRAD = 1e-8


@pytest.fixture(scope="module")
def params():
    return ctjax.Params.paper()


@pytest.fixture(scope="module")
def states(params):
    """Random closed states in the workspace: q (N, 24), xad, efforts, xadd (N, 6)."""
    rng = np.random.default_rng(6)
    xa = np.concatenate([rng.uniform(-0.2, 0.2, (N_STATES, 3)),
                         rng.uniform(0.32, 0.40, (N_STATES, 3))], 1)
    home = ctjax.home_configuration(params, 0.35)[:18]
    sol = jax.jit(jax.vmap(lambda a: kinematics.forward_kinematics(params, a, home)))(xa)
    assert bool(np.all(sol.converged))
    return {
        "xa": jnp.asarray(xa), "guess": jnp.tile(home, (N_STATES, 1)), "q": sol.q,
        "xad": jnp.asarray(rng.normal(0, 0.5, (N_STATES, 6))),
        "eff": jnp.asarray(np.concatenate([rng.normal(0, 1, (N_STATES, 3)),
                                           rng.normal(0, 10, (N_STATES, 3))], 1)),
        "xadd": jnp.asarray(rng.normal(0, 1.0, (N_STATES, 6))),
    }


def _close(a, b, rtol, what):
    a, b = np.asarray(a), np.asarray(b)
    scale = max(1.0, float(np.max(np.abs(b))))
    err = float(np.max(np.abs(a - b)))
    assert err <= rtol * scale, f"{what}: max |fast − reference| = {err:.3e} (scale {scale:.3g})"


# ------------------------------------------------------------------ kinematics
def test_loop_residual_matches_geometry(params, states):
    for q in states["q"][:3]:
        perturbed = q + 0.01
        _close(fast.loop_residual(params, perturbed),
               ctjax.constraint_residual(params, perturbed), 1e-14, "f(q)")


# J_p in closed form against forward mode through the residuals and the reference's Jacobian:
# entries of order 1 (m/rad and unit columns), a few operations each, so round-off.
TOL_JP = 1e-13


def test_passive_jacobian_closed_form_equals_autodiff(params, states):
    """``fast.passive_constraint_jacobian`` (closed form) is ∂f/∂q_p: equal to the JVPs of
    the closed-form residuals and to the reference ``split_jacobian``, at closed states and
    off the constraint manifold (the formula holds for the residual anywhere)."""
    for q in [*states["q"][:3], states["q"][3] + 0.01]:
        J = fast.passive_constraint_jacobian(params, q)
        by_jvp = jax.jacfwd(lambda xp, q=q: fast.loop_residual(params, jnp.concatenate([xp, q[18:]])))(q[:18])
        _close(J, by_jvp, TOL_JP, "J_p (forward mode)")
        _close(J, ctjax.split_jacobian(params, q)[0], TOL_JP, "J_p (reference)")


# cond(J_p): the same 18×18 matrix to round-off (1e-14 relative), so its singular values
# agree to about cond·1e-14; near the threshold (1e5) that is still 1e-9 relative.
RTOL_COND = 1e-9


def test_singularity_measure_matches_reference(params, states):
    """cond(J_p) of the closed-form residuals equals the reference's, in the workspace and
    near a singularity (the lower links nearly stretched: b close to r_o + l_d)."""
    qs = list(states["q"][:4])
    home = ctjax.home_configuration(params, 0.35)[:18]
    b = float(params.r_o + params.l_d) - 2e-4
    near = kinematics.forward_kinematics(params, jnp.array([0, 0, 0, b, b, b]), home)
    assert bool(near.converged)
    qs.append(near.q)
    fast_cond = jax.jit(jax.vmap(lambda q: fast.singularity_measure(params, q)))(jnp.stack(qs))
    ref_cond = jax.jit(jax.vmap(lambda q: kinematics.singularity_measure(params, q)))(jnp.stack(qs))
    assert float(ref_cond[-1]) > 10 * float(np.max(ref_cond[:-1])), ref_cond  # it is near one
    np.testing.assert_allclose(fast_cond, ref_cond, rtol=RTOL_COND)


def test_forward_kinematics_matches_reference(params, states):
    sol = jax.jit(fast.forward_kinematics_batch)(params, states["xa"], states["guess"])
    assert bool(np.all(sol.converged))
    assert float(np.max(sol.residual)) < kinematics.ACCEPT_TOL
    _close(sol.q, states["q"], TOL_Q, "FK q")
    one = fast.forward_kinematics(params, states["xa"][0])  # default guess, unbatched
    _close(one.q, states["q"][0], TOL_Q, "FK q (default guess)")
    assert bool(one.converged)


def test_forward_kinematics_gradients(params, states):
    xa, guess = states["xa"][1], states["guess"][1]
    J_fast = jax.jit(jax.jacrev(lambda a: fast.forward_kinematics(params, a, guess).q))(xa)
    J_ref = jax.jit(jax.jacfwd(lambda a: kinematics.forward_kinematics(params, a, guess).q))(xa)
    _close(J_fast, J_ref, RTOL_GRAD, "dq/dxa")

    def loss(mod, p):
        return jnp.sum(jnp.sin(mod.forward_kinematics(p, xa, guess).q))

    g_fast = jax.jit(jax.grad(lambda p: loss(fast, p)))(params)
    g_ref = jax.jit(jax.grad(lambda p: loss(kinematics, p)))(params)
    for name in ("r_Q", "r_o", "l_u", "l_d", "h_r", "h_s"):
        _close(getattr(g_fast, name), getattr(g_ref, name), RTOL_GRAD, f"d loss / d {name}")


def test_forward_kinematics_reports_failure(params):
    # b = 0.9 m on one rail: the lower link (0.33 m) cannot reach the base joint at 0.24 m.
    xa = jnp.array([0.0, 0.0, 0.0, 0.9, 0.35, 0.35])
    sol = fast.forward_kinematics(params, xa)
    assert not bool(sol.converged)
    with pytest.raises(KinematicsError, match="no assembly"):
        sol.check("fast FK")


# ------------------------------------------------------------------- dynamics
@pytest.fixture(scope="module")
def fd_batch():
    return jax.jit(fast.forward_dynamics_batch)


def test_forward_dynamics_matches_reference(params, states, fd_batch):
    got = fd_batch(params, states["q"], states["xad"], states["eff"])
    ref = jax.jit(jax.vmap(lambda q, v, e: virtual_work.forward_dynamics_virtual_work(params, q, v, e)))(
        states["q"], states["xad"], states["eff"])
    _close(got, ref, RTOL_DYN, "Ẍa")
    one = fast.forward_dynamics(params, states["q"][0], states["xad"][0], states["eff"][0])
    _close(one, ref[0], RTOL_DYN, "Ẍa (unbatched)")


def test_reduced_model_matches_reference(params, states):
    q, xad = states["q"][2], states["xad"][2]
    got = fast.reduced_model(params, q, xad)
    assert fast.reduced_model_fast is fast.reduced_model  # the former name, an alias
    ref = virtual_work.reduced_model_virtual_work(params, q, xad)
    for name, a, b in zip(("M_tilde", "bias", "G_tilde"), got, ref, strict=True):
        _close(a, b, RTOL_DYN, name)


@pytest.mark.slow  # 1-1.5 min of XLA compile; run with -m slow
def test_forward_dynamics_gradients(params, states):
    q, xad, eff = states["q"][3], states["xad"][3], states["eff"][3]
    w = jnp.arange(1.0, 7.0)

    def loss(mod, p, q_, v_, e_):
        return jnp.dot(w, mod.forward_dynamics(p, q_, v_, e_))

    g_fast = jax.jit(jax.grad(lambda *a: loss(fast, *a), argnums=(0, 1, 2, 3)))(params, q, xad, eff)
    g_ref = jax.jit(jax.grad(lambda *a: loss(virtual_work, *a), argnums=(0, 1, 2, 3)))(
        params, q, xad, eff)
    for name, a, b in zip(("q", "xad", "efforts"), g_fast[1:], g_ref[1:], strict=True):
        _close(a, b, RTOL_GRAD, f"d loss / d {name}")
    for name in ("m_Q", "m_u", "d_CLd", "l_u", "r_p"):
        _close(getattr(g_fast[0], name), getattr(g_ref[0], name), RTOL_GRAD, f"d loss / d {name}")
    # The fast path uses the inertias' symmetric parts, the reference all of them: the
    # gradients in an inertia agree along symmetric directions.
    for name in ("I_Q", "I_Lu"):
        a, b = getattr(g_fast[0], name), getattr(g_ref[0], name)
        _close(a + a.T, b + b.T, RTOL_GRAD, f"d loss / d {name} (symmetric part)")


# Central differences with step h: truncation ~h²·|f‴| ≈ 1e-10 and round-off
# ~ε·|f|/h ≈ 1e-10 relative; a wrong or missing term in the rule is O(1).
FD_STEP, RTOL_CENTRAL = 1e-5, 1e-6


def test_forward_dynamics_derivative_rule(params, states):
    """The implicit rule dẌa = M̃⁻¹(dF̄ − dID) against central differences of the
    forward dynamics itself, along a line through every input at once: all scalar
    parameters, a (symmetric) inertia, and a q off the loop-closure manifold."""
    rng = np.random.default_rng(12)
    q, xad, eff = states["q"][2], states["xad"][2], states["eff"][2]
    dq, dv, de = (jnp.asarray(rng.normal(size=n)) for n in (24, 6, 6))
    A = rng.normal(size=(3, 3))

    def direction(path, a):
        if jax.tree_util.keystr(path) == ".I_Lu":
            return jnp.asarray(1e-3 * (A + A.T))
        return jnp.asarray(0.1 * rng.normal() * a if np.ndim(a) == 0 else np.zeros(np.shape(a)))

    dp = jax.tree_util.tree_map_with_path(direction, params)  # a pytree, not validated

    def at(t):
        return fast.forward_dynamics(jax.tree.map(lambda a, d: a + t * d, params, dp),
                                     q + t * dq, xad + t * dv, eff + t * de)

    _, rule = jax.jit(lambda t: jax.jvp(at, (t,), (jnp.ones(()),)))(jnp.zeros(()))
    f = jax.jit(at)
    central = (f(FD_STEP) - f(-FD_STEP)) / (2 * FD_STEP)
    _close(rule, central, RTOL_CENTRAL, "d Ẍa along (params, q off-manifold, Ẋa, F̄)")


def test_inverse_dynamics_matches_reference(params, states, fd_batch):
    eff, lam = jax.jit(fast.inverse_dynamics_batch)(params, states["q"], states["xad"],
                                                    states["xadd"])
    ref_eff, ref_lam = jax.jit(jax.vmap(lambda q, v, a: reference_id.inverse_dynamics(
        params, q, v, a, "virtual-work")))(states["q"], states["xad"], states["xadd"])
    _close(eff, ref_eff, RTOL_DYN, "efforts")
    _close(lam, ref_lam, RTOL_DYN, "λ")
    # exact property: forward dynamics of those efforts gives back the accelerations
    _close(fd_batch(params, states["q"], states["xad"], eff), states["xadd"], RTOL_DYN,
           "FD(ID(Ẍa))")
    e1, l1 = fast.inverse_dynamics(params, states["q"][0], states["xad"][0], states["xadd"][0],
                                   "lagrange")
    _close(e1, ref_eff[0], RTOL_DYN, "efforts (method name 'lagrange')")
    with pytest.raises(ValueError, match="unknown inverse-dynamics method"):
        fast.inverse_dynamics(params, states["q"][0], states["xad"][0], states["xadd"][0], "euler")


# ----------------------------------------------------------------- simulation
@pytest.mark.slow  # 1-1.5 min of XLA compile; run with -m slow
def test_state_derivative_and_rk4(params, states):
    x = jnp.concatenate([states["xa"][4], states["xad"][4]])
    guess, u0, u1, dt = states["guess"][4], states["eff"][4], 1.1 * states["eff"][4], 2e-3
    xd, xp, ok = jax.jit(fast.state_derivative)(params, x, u0, guess)
    xd_ref, xp_ref, ok_ref = jax.jit(simulation.state_derivative)(params, x, u0, guess)
    _close(xd, xd_ref, RTOL_DYN, "ẋ")
    _close(xp, xp_ref, TOL_Q, "xp")
    assert bool(ok) and bool(ok_ref)

    # rk4_step is the classical RK4 of state_derivative (exact property, same function)
    step = jax.jit(fast.rk4_step)
    xn, xpn, okn = step(params, x, guess, u0, u1, dt)
    sd = jax.jit(fast.state_derivative)
    um = 0.5 * (u0 + u1)
    k1, p1, _ = sd(params, x, u0, guess)
    k2, p2, _ = sd(params, x + 0.5 * dt * k1, um, p1)
    k3, p3, _ = sd(params, x + 0.5 * dt * k2, um, p2)
    k4, _, _ = sd(params, x + dt * k3, u1, p3)
    _close(xn, x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), 1e-12, "RK4 combination")
    _close(xpn, fast.forward_kinematics(params, xn[:6], guess).xp, TOL_Q, "projection")
    assert bool(okn)

    # reverse-mode gradient through state_derivative (custom-JVP forward kinematics
    # inside) vs central differences (h = 1e-6: truncation ~1e-12, Newton-tolerance
    # noise 1e-13 / h ~ 1e-7 → tolerance 1e-5 relative).  (The RK4 step is the same
    # composition; its gradient is exercised by the benchmark's rollout gradient.)
    def loss(x_):
        return jnp.sum(jnp.sin(sd(params, x_, u0, guess)[0]))

    g = jax.jit(jax.grad(loss))(x)
    h = 1e-6
    for k in (0, 3, 7, 11):
        e = jnp.zeros(12).at[k].set(h)
        fd = (loss(x + e) - loss(x - e)) / (2 * h)
        assert abs(float(g[k]) - float(fd)) <= 1e-5 * max(1.0, abs(float(fd))), (k, g[k], fd)


def test_failed_row_does_not_spoil_the_batch(params, states):
    """A non-finite row in a batched RK4 step: the other rows get their unbatched results
    (the fusion barriers and the Newton loops act per column) and are reported ok."""
    x = jnp.concatenate([states["xa"][:3], states["xad"][:3]], axis=1)
    x = x.at[1, 0].set(jnp.nan)
    guess, u = states["guess"][:3], states["eff"][:3]
    xn, xpn, ok = jax.jit(fast.rk4_step_batch)(params, x, guess, u, u, 2e-3)
    assert ok.tolist() == [True, False, True]
    assert not bool(jnp.any(jnp.isfinite(xn[1])))
    step = jax.jit(fast.rk4_step)
    for i in (0, 2):
        xi, xpi, oki = step(params, x[i], guess[i], u[i], u[i], 2e-3)
        assert bool(oki)
        _close(xn[i], xi, 1e-12, f"row {i}")
        _close(xpn[i], xpi, TOL_Q, f"row {i} xp")


def test_interval_of_steps_equals_one_step_at_a_time(params, states):
    """``rk4_interval_batch`` (m RK4 steps as one loop of slope evaluations, each step's
    first stage standing in for the previous step's projection) against m calls of the
    per-step ``rk4_step_batch`` (stages, then a projection), efforts linear over the
    interval.  The same states to round-off: each kinematics solve reaches the same root from
    another warm start.  (The reference backend's interval is the same loop,
    ``ctjax.integrators.rk4_steps``, checked in ``tests/test_integrators.py``.)"""
    from ctjax.optimize.transcription import substep_efforts

    m, dt = 5, 2e-3
    x = jnp.concatenate([states["xa"][:3], states["xad"][:3]], axis=1)
    guess, u0 = states["guess"][:3], states["eff"][:3]
    u1 = u0[::-1]
    step = jax.jit(fast.rk4_step_batch)  # the program of test_failed_row_does_not_spoil_the_batch
    xe, xpe, ok = x, guess, True
    for j in range(m):
        xe, xpe, okj = step(params, xe, xpe, *substep_efforts(u0, u1, j, m), dt)
        ok = ok & bool(okj.all())
    xi, xpi, oki = jax.jit(fast.rk4_interval_batch, static_argnames="steps")(params, x, guess, u0, u1, dt,
                                                                               steps=m)
    assert ok and bool(oki.all())
    _close(xi, xe, 1e-12, "x after the interval")
    _close(xpi, xpe, TOL_Q, "xp after the interval")


# Central differences of the interval map with a step of 1e-6: truncation ~1e-12 times its third
# derivative, the kinematics solves' round-off ~1e-16 / 1e-6 ~ 1e-10; so 1e-8 of the Jacobian's
# scale separates them from a wrong column (an effort column mixed up is off by 3.5e-5, see below).
RTOL_FD_INTERVAL = 1e-8


def test_interval_jacobian_matches_differences_of_the_rollout(params, states):
    """``rk4_interval_jacobian_batch`` (the RK4 steps' variational equations, each stage's
    ``∂Ẍa/∂(Xa, Ẋa, u)`` from closed-form tangents) against central differences of
    ``rk4_interval_batch``, all 24 inputs of 3 rows, and its end state against the rollout's
    (the program of :func:`test_interval_of_steps_equals_one_step_at_a_time`).  Measured error
    1.6e-10 at a scale of 1.1; it fails when a stage's efforts are mixed up (checked: swapping
    ``a`` and ``1 − a`` gives 3.5e-5)."""
    m, dt, h = 5, 2e-3, 1e-6
    x = jnp.concatenate([states["xa"][:3], states["xad"][:3]], axis=1)
    guess, u0 = states["guess"][:3], states["eff"][:3]
    u1 = u0[::-1]
    xe, _, ok, J = jax.jit(fast.rk4_interval_jacobian_batch, static_argnames="steps")(
        params, x, guess, u0, u1, dt, steps=m)
    roll = jax.jit(fast.rk4_interval_batch, static_argnames="steps")
    w = jnp.concatenate([x, u0, u1], axis=1)  # (3, 24): the inputs the Jacobian is taken in
    end = lambda w_: roll(params, w_[:, :12], guess, w_[:, 12:18], w_[:, 18:], dt, steps=m)[0]  # noqa: E731
    assert bool(ok.all())
    _close(xe, end(w), 1e-13, "x after the interval")
    fd = np.stack([np.asarray(end(w.at[:, k].add(h)) - end(w.at[:, k].add(-h))) / (2 * h)
                   for k in range(24)], axis=-1)  # (3, 12, 24)
    _close(J, fd, RTOL_FD_INTERVAL, "jacobian")


# Central differences of the state derivative with step 1e-6: truncation ~1e-12 · (third derivative of ẋ), round-off
# ~1e-16 · |ẋ| / 1e-6 ~ 1e-8 for |ẋ| ~ 100; so 1e-6 of the Jacobian's scale separates them.
RTOL_FD_JAC = 1e-6


def test_state_jacobian_rows_match_differences(params, states):
    """``state_jacobian_rows`` (the acceleration rows of one slope evaluation's Jacobian) against central
    differences of the state derivative, column by column, at two states."""
    x = jnp.concatenate([states["xa"][:2], states["xad"][:2]], axis=1)
    u, guess = states["eff"][:2], states["guess"][:2]
    J = jax.jit(fast.state_jacobian_rows)(params, x, u, guess)
    f = jax.jit(lambda z, e, g: fast.state_derivative(params, z, e, g)[0])
    h = 1e-6
    for i in range(2):
        fd = np.stack([(f(x[i] + h * np.eye(12)[k], u[i], guess[i]) - f(x[i] - h * np.eye(12)[k], u[i], guess[i]))
                       / (2 * h) for k in range(12)], axis=1)
        _close(J[i], fd, RTOL_FD_JAC, f"dxdot/dx at state {i}")


def test_large_batches_run_in_chunks_equal_to_unchunked(params, states):
    """A batch of ``2 * CHUNK + 3`` rows runs as a ``lax.map`` over chunks (strided
    columns, the last chunk padded): every row equals the same rows evaluated in one
    unchunked call (a batch below ``2 * CHUNK``), to round-off, and a failed row stays
    confined to its own row."""
    n = 2 * fast.CHUNK + 3
    idx = np.arange(n) % N_STATES
    q, v, e = states["q"][idx], states["xad"][idx], states["eff"][idx]
    xa, guess = states["xa"][idx], states["guess"][idx]
    xa = xa.at[n - 2, 0].set(jnp.nan)           # one failed row, in the padded chunk
    big = jax.jit(fast.forward_dynamics_batch)(params, q, v, e)
    small = jax.jit(fast.forward_dynamics_batch)(params, states["q"], states["xad"], states["eff"])
    _close(big, small[idx], 1e-12, "Ẍa, chunked vs unchunked")
    sol = jax.jit(fast.forward_kinematics_batch)(params, xa, guess)
    ref = jax.jit(fast.forward_kinematics_batch)(params, states["xa"], states["guess"])
    ok = np.ones(n, bool)
    ok[n - 2] = False
    assert np.asarray(sol.converged).tolist() == ok.tolist()
    _close(np.asarray(sol.q)[ok], np.asarray(ref.q)[idx][ok], TOL_Q, "q, chunked vs unchunked")


# The structured solves use the normal equations of K with unit-length columns (accuracy
# cond(K D)²·ε): against LAPACK's pivoted LU on the same K, at random workspace states
# where cond(K D) ≤ 60 (the module's claim, checked here too) → relative differences
# ≲ 60² · 1e-16 · small factor.
COND_MAX = 60.0
RTOL_SOLVE = 1e-11


def test_structured_solves_match_dense_solves(params):
    rng = np.random.default_rng(11)
    n = 256
    xa = np.concatenate([rng.uniform(-0.25, 0.25, (n, 3)), rng.uniform(0.31, 0.41, (n, 3))], 1)
    home = np.asarray(ctjax.home_configuration(params, 0.35)[:18])
    sol = jax.jit(fast.forward_kinematics_batch)(params, jnp.asarray(xa), jnp.tile(home, (n, 1)))
    q = np.asarray(sol.q)[np.asarray(sol.converged)]
    assert len(q) > n // 2
    g = fast._geometry(params, fast._cfg(jnp.asarray(q.T)))
    for rows in (fast._wrench_rows(g.lo, g.lo.r), fast._wrench_rows(g.up, g.s)):
        K = np.moveaxis(np.stack([np.stack(np.broadcast_arrays(*[np.asarray(x) for x in r]))
                                  for r in rows]), -1, 0)          # (states, 6, 6)
        K_unit = K / np.linalg.norm(K, axis=1, keepdims=True)   # columns of unit length
        assert float(np.max(np.linalg.cond(K_unit))) < COND_MAX
        b = rng.normal(size=(len(q), 6))
        fac = fast._factor_small(rows)
        x = np.stack(fast._solve(fac, list(jnp.asarray(b.T))), 1)
        xt = np.stack(fast._solve_t(fac, list(jnp.asarray(b.T))), 1)
        _close(x, np.linalg.solve(K, b[..., None])[..., 0], RTOL_SOLVE, "K x = b")
        _close(xt, np.linalg.solve(np.swapaxes(K, 1, 2), b[..., None])[..., 0], RTOL_SOLVE,
               "Kᵀ x = b")
        # derivatives (the solves' own JVP rules; the factor carries none): along random
        # dK, db against d(K⁻¹b) = K⁻¹(db − dK K⁻¹b) computed with LAPACK
        dK, db = rng.normal(size=K.shape), rng.normal(size=b.shape)
        dK_rows = [[jnp.asarray(dK[:, r, c]) for c in range(6)] for r in range(6)]
        KT, dKT = np.swapaxes(K, 1, 2), np.swapaxes(dK, 1, 2)
        for solve, Km, dKm, name in ((fast._solve, K, dK, "K"), (fast._solve_t, KT, dKT, "Kᵀ")):
            _, dx = jax.jvp(lambda rows_, b_, s=solve: jnp.stack(s(fast._factor_small(rows_), b_), 1),
                            ([[jnp.broadcast_to(e, (len(q),)) for e in r] for r in rows],
                             list(jnp.asarray(b.T))), (dK_rows, list(jnp.asarray(db.T))))
            x_ref = np.linalg.solve(Km, b[..., None])
            dx_ref = np.linalg.solve(Km, db[..., None] - dKm @ x_ref)[..., 0]
            _close(np.asarray(dx), dx_ref, RTOL_SOLVE, f"d({name}⁻¹ b)")


@pytest.mark.parametrize("batch", [1, 100])
def test_barrier_packing_round_trips(batch):
    """``_pack`` (the barriers' outputs in arrays of at most ``PACK_BYTES``) returns exactly
    the leaves it was given, packs small batches and leaves large ones (a row over the
    limit) alone."""
    rng = np.random.default_rng(3)
    leaves = [jnp.asarray(rng.normal(size=s)) for s in
              [(3, batch), (batch,), (6, 3, batch), (2, 5, batch), (), (9, batch), (3, 1)]]
    leaves.append(jnp.asarray(rng.normal(size=(4, batch)) > 0))
    packed, unpack = fast._pack(leaves)
    for got, want in zip(unpack(packed), leaves, strict=True):
        assert got.shape == want.shape and got.dtype == want.dtype
        assert bool(jnp.all(got == want))
    sizes = [a.size * a.dtype.itemsize for a in packed]
    if batch == 1:
        assert len(packed) < len(leaves) and max(sizes) <= fast.PACK_BYTES
    else:
        assert len(packed) == len(leaves)
