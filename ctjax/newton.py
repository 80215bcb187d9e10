"""Bounded Newton iterations and the implicit-function-theorem derivative of their root.

One pattern serves every kinematics solve in ctjax (forward and inverse kinematics in the
reference, forward kinematics in the fast path):

* :func:`iterate` runs Newton's method with a fixed maximum number of iterations (usable
  under ``jit`` and ``vmap``), stopping when the residual is below :data:`NEWTON_TOL` or
  not finite;
* :func:`implicit` makes a solve differentiable by the implicit function theorem
  (``jax.custom_jvp``): for ``r(x, θ) = 0`` the root moves by ``dx = −(∂r/∂x)⁻¹ ∂r/∂θ dθ``,
  never by differentiating the iterations; the starting guess carries no derivative;
* :func:`status` turns a final residual into the max-norm and converged flag a
  :class:`~ctjax.kinematics.KinematicsSolution` reports.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

__all__ = ["NEWTON_TOL", "ACCEPT_TOL", "MAX_ITER", "iterate", "dense_step", "implicit",
           "dense_tangent", "status"]

NEWTON_TOL = 1e-13   # m: stop iterating (round-off level for lengths of order 0.3 m)
ACCEPT_TOL = 1e-9    # m: a solve whose residual stays above this has not converged
MAX_ITER = 25


def _active(r, batched: bool):
    """Whether to keep iterating: some (column of the) residual is finite and above the tol."""
    r = jnp.stack([jnp.asarray(a) for a in jax.tree.leaves(r)])
    if not batched:
        return (jnp.max(jnp.abs(r)) > NEWTON_TOL) & jnp.all(jnp.isfinite(r))
    # per column (the batch is last): a failed (non-finite) column does not stop the others
    r = r.reshape(-1, r.shape[-1])
    return jnp.any((jnp.max(jnp.abs(r), axis=0) > NEWTON_TOL) & jnp.all(jnp.isfinite(r), axis=0))


def iterate(evaluate: Callable, step: Callable, z0, *, max_iter: int = MAX_ITER,
            batched: bool = False, with_residual: bool = False):
    """Newton's method on ``z``: ``(z, iterations)``, or ``(z, residual, iterations)`` with
    ``with_residual`` (the residual at the returned ``z``, as ``evaluate`` gave it).

    ``evaluate(z) -> (aux, residual)`` (``residual`` an array or a pytree of arrays; ``aux``
    whatever the step reuses, e.g. the geometry at ``z``) and ``step(z, aux, residual) -> z``.
    Iterates while ``k < max_iter`` and the residual is finite and above :data:`NEWTON_TOL`;
    with ``batched`` the residual's last axis is a batch, and the loop runs while any finite
    column is unconverged.
    """

    def cond(state):
        _, _, r, k = state
        return (k < max_iter) & _active(r, batched)

    def body(state):
        z, aux, r, k = state
        z = step(z, aux, r)
        return (z, *evaluate(z), k + 1)

    z, _, r, k = jax.lax.while_loop(cond, body, (z0, *evaluate(z0), jnp.array(0)))
    return (z, r, k) if with_residual else (z, k)


def dense_step(residual: Callable) -> tuple[Callable, Callable]:
    """``(evaluate, step)`` for :func:`iterate` of plain Newton on ``residual(z) = 0``
    (``z`` (n,), ``residual`` (n,)), the Jacobian by forward-mode autodiff."""
    jac = jax.jacfwd(residual)

    def evaluate(z):
        return None, residual(z)

    def step(z, _, r):
        return z - jnp.linalg.solve(jac(z), r)

    return evaluate, step


def implicit(solve: Callable, tangent: Callable) -> Callable:
    """``root(theta, guess)``: ``solve(theta, guess)`` with the derivative
    ``tangent(theta, x, dtheta)`` of the root ``x`` in ``theta`` (a pytree: parameters,
    actuators, a pose); the guess does not move the root."""

    @jax.custom_jvp
    def root(theta, guess):
        return solve(theta, guess)

    @root.defjvp
    def _root_jvp(primals, tangents):
        theta, guess = primals
        dtheta, _ = tangents
        x = root(theta, guess)
        return x, tangent(theta, x, dtheta)

    return root


def dense_tangent(residual: Callable) -> Callable:
    """The implicit-function-theorem tangent for ``residual(x, theta) = 0`` (``x`` (n,),
    ``residual`` (n,)): ``dx = −(∂r/∂x)⁻¹ (∂r/∂θ dθ)``, both by forward-mode autodiff."""

    def tangent(theta, x, dtheta):
        _, dr = jax.jvp(lambda t: residual(x, t), (theta,), (dtheta,))
        J = jax.jacfwd(residual)(x, theta)
        return -jnp.linalg.solve(J, dr)

    return tangent


def status(residual) -> tuple[jax.Array, jax.Array]:
    """``(max |residual|, converged)`` over the first axis (the 18 constraints; a batch may
    follow): converged means finite and below :data:`ACCEPT_TOL`."""
    res = jnp.max(jnp.abs(residual), axis=0)
    return res, jnp.isfinite(res) & (res < ACCEPT_TOL)
