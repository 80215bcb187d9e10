"""Explicit Runge–Kutta steps with a loop-closure projection, shared by every dynamics
implementation (the reference in :mod:`ctjax.backend`, the fast path in :mod:`ctjax.fast`).

The state is ``x = [Xa, Ẋa]`` (12, ...) with any trailing batch axes (the fast path's column
layout); the passive coordinates ``xp`` (18, ...), or any pytree of arrays that the callables
agree on, ride along as the warm start of each kinematics solve.  The dynamics come in as
callables, so this module depends on nothing but JAX:

* ``derivative(x, u, xp_guess) -> (xdot, xp, converged)``: ``ẋ`` at state ``x`` under
  efforts ``u`` (6, ...), with the passive coordinates it solved for;
* ``inputs(c, x) -> u``: the efforts at fraction ``c`` of the step, at stage state ``x``
  (a table interpolation, a feedback law);
* ``project(xa, xp_guess) -> (xp, converged)``: the loop closure at the new actuators.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

# Classical RK4 tableau.
RK4_A = np.array([[0, 0, 0, 0], [0.5, 0, 0, 0], [0, 0.5, 0, 0], [0, 0, 1.0, 0]])
RK4_B = np.array([1.0, 2.0, 2.0, 1.0]) / 6.0
RK4_C = np.array([0.0, 0.5, 0.5, 1.0])


@jax.custom_jvp
def carry_init(init, deps):
    """``init`` (a pytree), with a tangent wherever any of ``deps`` (a pytree) has one.

    A loop's JVP and linearisation find which carries have nonzero tangents by a
    fixpoint: a carry that starts as a constant (a symbolic-zero tangent) but picks up
    a tangent in the body costs another trace of the whole body, and nested loops
    multiply (three passes over an RK stage per rollout step).  Starting such carries
    with an explicit zero tangent whenever the body's inputs ``deps`` have one makes the
    first pass the last.  The zero is ``0 ·`` one element of a nonzero input tangent, so
    that it is not a constant that the linearisation would fold back to a symbolic zero.
    """
    del deps
    return init


def _carry_init_jvp(primals, tangents):
    init, _ = primals
    d_init, d_deps = tangents
    live = [t for t in jax.tree.leaves(d_deps, is_leaf=_is_symbolic_zero)
            if not _is_symbolic_zero(t) and jnp.issubdtype(t.dtype, jnp.inexact)]
    if not live:
        return init, d_init
    zero = 0.0 * jnp.ravel(live[0])[0]

    def touch(p, t):
        if not jnp.issubdtype(p.dtype, jnp.inexact):
            return t
        t = jnp.zeros_like(p) if _is_symbolic_zero(t) else t
        return t + zero.astype(p.dtype)

    return init, jax.tree.map(touch, init, d_init, is_leaf=_is_symbolic_zero)


def _is_symbolic_zero(t):
    return isinstance(t, jax.custom_derivatives.SymbolicZero)


carry_init.defjvp(_carry_init_jvp, symbolic_zeros=True)


def explicit_rk_stages(derivative, inputs, x, xp_guess, h, A, C, deps=()):
    """Stage slopes of an explicit Runge–Kutta scheme (tableau ``A`` (s, s), ``C`` (s,)).

    The stages run as one ``fori_loop``: one copy of the dynamics in the program instead
    of one per stage, the same arithmetic as the unrolled step, a half to a quarter of
    its compile time.  Each stage's kinematics is warm-started from the previous one's.

    ``deps`` is a pytree of what ``derivative`` and ``inputs`` read besides ``x`` and
    ``xp_guess`` (parameters, efforts): the loop's carries start with a tangent wherever
    they have one (:func:`carry_init`), so autodiff traces the stage body once.

    Returns ``(K (s, *x.shape), xp of the first stage, xp of the last stage, converged)``.
    """
    s = A.shape[0]
    A = jnp.asarray(A, x.dtype)
    C = jnp.asarray(C, x.dtype)

    def body(i, carry):
        K, xp, xp_first, ok = carry
        xi = x + h * jnp.tensordot(A[i], K, axes=1)
        ki, xpi, oki = derivative(xi, inputs(C[i], xi), xp)
        xp_first = jax.tree.map(lambda a, b: jnp.where(i == 0, a, b), xpi, xp_first)
        return K.at[i].set(ki), xpi, xp_first, ok & oki

    # built from x, so that under shard_map the carry varies over the mesh as x does
    K0 = jnp.zeros_like(x, shape=(s, *x.shape))
    ok0 = jnp.ones_like(x[0], dtype=bool)
    K0, xp_guess = carry_init((K0, xp_guess), (x, xp_guess, deps))
    K, xp_last, xp_first, ok = jax.lax.fori_loop(0, s, body, (K0, xp_guess, xp_guess, ok0))
    return K, xp_first, xp_last, ok


def rk4(derivative, project, inputs, x, xp_guess, h, deps=()):
    """One classical RK4 step of length ``h`` (s), then the loop-closure projection.

    The projection at ``x_next`` is warm-started from the last stage's passive
    coordinates (at ``x + h k3``, the closest to ``x_next``).  Returns
    ``(x_next, xp_next, converged)``, ``converged`` True when every solve converged.
    ``deps``: as in :func:`explicit_rk_stages`.
    """
    x = jnp.asarray(x, jnp.float64)
    K, _, xp_last, ok = explicit_rk_stages(derivative, inputs, x, xp_guess, h, RK4_A, RK4_C, deps)
    x_next = x + h * jnp.tensordot(jnp.asarray(RK4_B, x.dtype), K, axes=1)
    xp_next, ok_p = project(x_next[:6], xp_last)
    return x_next, xp_next, ok & ok_p


# The evaluation points of :func:`rk4_carried` as combinations of the slopes [k1, k2, k3, k4]:
# stages 2–4 and the end of the step, at fractions RK4_END_C of it.
RK4_END_M = np.array([[0.5, 0, 0, 0], [0, 0.5, 0, 0], [0, 0, 1.0, 0], RK4_B])
RK4_END_C = np.array([0.5, 0.5, 1.0, 1.0])


def rk4_carried(derivative, inputs, x, k1, w, h, deps=()):
    """One classical RK4 step whose first slope ``k1`` (the slope at ``x``) comes in, ending
    with the slope at the new state, which is the next step's ``k1``.

    Four slope evaluations in one loop: stages 2–4, then the end of the step, whose
    kinematics solve is the loop closure (projection) at ``x_next``.  One solve per step
    fewer than :func:`rk4` and one copy of the dynamics in the program (no separate
    projection); the same states to round-off.  ``w`` is what ``derivative`` warm-starts
    from (``xp``, or any pytree the callables agree on) and returns; a step of ``h = 0``
    evaluates the slope and the closure at ``x`` (how a rollout gets its first ``k1``).

    ``inputs(c, x) -> u`` and ``deps`` as in :func:`explicit_rk_stages`.  Returns
    ``(x_next, k_next, w_next, converged)``, ``converged`` True when all four solves converged.
    """
    x = jnp.asarray(x, jnp.float64)
    M = jnp.asarray(RK4_END_M, x.dtype)
    C = jnp.asarray(RK4_END_C, x.dtype)

    def body(i, carry):
        K, w_, ok, _ = carry
        xi = x + h * jnp.tensordot(M[i], K, axes=1)
        ki, wi, oki = derivative(xi, inputs(C[i], xi), w_)
        return K.at[jnp.minimum(i + 1, 3)].set(ki), wi, ok & oki, xi

    K0 = jnp.zeros_like(x, shape=(4, *x.shape)).at[0].set(k1)
    ok0 = jnp.ones_like(x[0], dtype=bool)
    K0, w = carry_init((K0, w), (x, w, deps))
    K, w, ok, x_next = jax.lax.fori_loop(0, 4, body, (K0, w, ok0, x))
    return x_next, K[3], w, ok


def linear_inputs(u0, u1):
    """``inputs`` for efforts linear over the step from ``u0`` to ``u1``."""
    return lambda c, _x: u0 + c * (u1 - u0)


def interval_inputs(u0, u1, m):
    """``inputs(j, c, x)`` of :func:`rk4_steps` for efforts linear from ``u0`` to ``u1`` over
    all ``m`` steps (one control interval)."""
    return lambda j, c, _x: u0 + ((j + c) / m) * (u1 - u0)


def rk4_steps(derivative, inputs, x, xp_guess, h, m, deps=()):
    """``m`` classical RK4 steps of length ``h`` (s) in one loop of ``4m + 1`` slope
    evaluations, ending with the loop closure at the last state.

    The first stage of each step evaluates the slope at the previous step's end, so its
    kinematics solve is that step's projection: one solve per step fewer than ``m`` calls
    of :func:`rk4`, and one copy of the dynamics in the program instead of two (the stages
    and the projection).  The last evaluation is the closure at the end state (its slope
    is not used).  The states are those of :func:`rk4` repeated, to round-off (each solve
    converges to the same root from another warm start).

    ``inputs(j, c, x) -> u``: the efforts at fraction ``c`` of step ``j`` (``0 ≤ j ≤ m``)
    at stage state ``x``; ``deps`` as in :func:`explicit_rk_stages`.
    Returns ``(x_end, xp_end, converged)``.
    """
    x = jnp.asarray(x, jnp.float64)
    A = jnp.asarray(RK4_A, x.dtype)
    B = jnp.asarray(RK4_B, x.dtype)
    C = jnp.asarray(RK4_C, x.dtype)

    def body(i, carry):
        xs, K, xp, ok = carry
        j, s = i // 4, i % 4
        xi = xs + h * jnp.tensordot(A[s], K, axes=1)
        ki, xpi, oki = derivative(xi, inputs(j, C[s], xi), xp)
        K = K.at[s].set(ki)
        xs = jnp.where(s == 3, xs + h * jnp.tensordot(B, K, axes=1), xs)
        return xs, K, xpi, ok & oki

    K0 = jnp.zeros_like(x, shape=(4, *x.shape))
    ok0 = jnp.ones_like(x[0], dtype=bool)
    K0, xp_guess = carry_init((K0, xp_guess), (x, xp_guess, deps))
    x_end, _, xp_end, ok = jax.lax.fori_loop(0, 4 * m + 1, body, (x, K0, xp_guess, ok0))
    return x_end, xp_end, ok


def rk4_steps_jacobian(derivative_jacobian, x, xp_guess, u0, u1, h, m):
    """:func:`rk4_steps` with efforts linear from ``u0`` to ``u1`` over the ``m`` steps, and
    the Jacobian of the end state ``∂x_end/∂(x, u0, u1)`` (12, 24, ...) by the variational
    equations of the scheme.

    ``derivative_jacobian(x, u, xp_guess) -> (xdot, xp, converged, A)``, with ``A`` (6, 18,
    ...) the acceleration rows' ``∂Ẍa/∂(Xa, Ẋa, u)``: a stage's slope ``k = f(x_i, u_i)`` has
    the tangent ``dk = [dẊa; A_x dx_i + A_u du_i]``, and ``dx_i``, ``du_i`` follow the
    tableau as the stage states and efforts do, so the result is the derivative of the
    discrete map, not of the ODE.  One loop of ``4m + 1`` evaluations as in
    :func:`rk4_steps` (the last one's Jacobian is not used).  Where the backend's
    ``A`` is cheaper than 24 tangents through the rollout (efforts enter linearly, rates
    skip the kinematics), so is this.  Returns ``(x_end, xp_end, converged, S)``.
    """
    x = jnp.asarray(x, jnp.float64)
    A = jnp.asarray(RK4_A, x.dtype)
    B = jnp.asarray(RK4_B, x.dtype)
    C = jnp.asarray(RK4_C, x.dtype)
    batch = x.shape[1:]

    def body(i, carry):
        xs, S, K, dK, xp, ok = carry
        j, s = i // 4, i % 4
        xi = xs + h * jnp.tensordot(A[s], K, axes=1)
        dxi = S + h * jnp.tensordot(A[s], dK, axes=1)
        a = (j + C[s]) / m
        ki, xpi, oki, Ai = derivative_jacobian(xi, u0 + a * (u1 - u0), xp)
        Au = Ai[:, 12:]
        dacc = jnp.einsum("ij...,jc...->ic...", Ai[:, :12], dxi)
        dacc = dacc + jnp.concatenate([jnp.zeros_like(Au, shape=(6, 12) + batch), (1 - a) * Au, a * Au], axis=1)
        K = K.at[s].set(ki)
        dK = dK.at[s].set(jnp.concatenate([dxi[6:], dacc]))
        xs = jnp.where(s == 3, xs + h * jnp.tensordot(B, K, axes=1), xs)
        S = jnp.where(s == 3, S + h * jnp.tensordot(B, dK, axes=1), S)
        return xs, S, K, dK, xpi, ok & oki

    # built from x, as explicit_rk_stages' carries, so that under shard_map they vary as x does
    S0 = jnp.zeros_like(x, shape=(12, 24) + batch) + jnp.eye(12, 24, dtype=x.dtype).reshape(
        (12, 24) + (1,) * len(batch))
    K0 = jnp.zeros_like(x, shape=(4, *x.shape))
    dK0 = jnp.zeros_like(x, shape=(4, 12, 24) + batch)
    ok0 = jnp.ones_like(x[0], dtype=bool)
    x_end, S, _, _, xp_end, ok = jax.lax.fori_loop(0, 4 * m + 1, body, (x, S0, K0, dK0, xp_guess, ok0))
    return x_end, xp_end, ok, S
