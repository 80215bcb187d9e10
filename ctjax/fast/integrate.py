"""Fast-path simulation: the state derivative ``ẋ = [Ẋa, Ẍa]`` and RK4 steps with the
loop-closure projection, unbatched and over rows (state ``x = [Xa, Ẋa]`` (12,), rad, m,
rad/s, m/s; passive coordinates carried as the warm start of each solve)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ctjax._api import public
from ctjax.fast._algebra import _col, _f64, _in_chunks, _rows_to_cols
from ctjax.fast.dynamics import _forward_dynamics
from ctjax.fast.kinematics import _forward_kinematics
from ctjax.integrators import linear_inputs, rk4
from ctjax.params import Params


def _state_derivative_core(params: Params, x, efforts, xp_guess):
    sol = _forward_kinematics(params, x[:6], _join(xp_guess))
    xadd = _forward_dynamics(params, sol.q, x[6:], efforts)
    return jnp.concatenate([x[6:], xadd]), _split(sol.q[:18]), sol.converged


# The state derivative takes and returns the passive coordinates as two halves (9, B), so
# they travel through an RK step that way: the warm starts reverse mode keeps, stacked over
# the 4 stages, then stay within XLA:CPU's small-buffer limit (see _algebra._pack).
def _split(xp):
    return xp[:9], xp[9:]


def _join(xp):
    return jnp.concatenate(xp)


# Reverse mode stores nothing of a stage but its inputs and recomputes the stage (its
# kinematics solve included) in the backward pass, instead of storing the linearised
# forward dynamics' many small residual arrays per stage.
_state_derivative = jax.checkpoint(_state_derivative_core)


def _rk4_cols(params: Params, x, xp_guess, inputs, dt, deps):
    """One RK4 step on columns: ``x`` (12, B), ``xp_guess`` (18, B), ``inputs(c, xs) -> (6, B)``;
    ``deps`` as in :func:`ctjax.integrators.rk4` (``params`` added here)."""
    def project(xa, xp):
        sol = _forward_kinematics(params, xa, _join(xp))
        return sol.q[:18], sol.converged

    return rk4(lambda xs, u, xp: _state_derivative(params, xs, u, xp), project, inputs,
               x, _split(xp_guess), dt, deps=(params, deps))


def _rk4_step(params: Params, x, xp_guess, u0, u1, dt):
    return _rk4_cols(params, x, xp_guess, linear_inputs(u0, u1), dt, (u0, u1))


@public(shapes={"x": (12,), "efforts": (6,), "xp_guess": (18,)})
def state_derivative(params: Params, x: jax.Array, efforts: jax.Array, xp_guess: jax.Array):
    """``ẋ = [Ẋa, Ẍa]`` (12,) (Eq. 36); same as :func:`ctjax.simulation.state_derivative`.

    ``x`` (12,) ``[Xa, Ẋa]``, ``efforts`` (6,), ``xp_guess`` (18,).  Returns
    ``(xdot (12,), xp (18,), converged ())``.
    """
    x, efforts, xp_guess = _col(x, efforts, xp_guess)
    xdot, xp, ok = _state_derivative(params, x, efforts, _split(xp_guess))
    return xdot[:, 0], _join(xp)[:, 0], ok[0]


@public(shapes={"x": (12,), "xp_guess": (18,), "u0": (6,), "u1": (6,), "dt": ()})
def rk4_step(params: Params, x: jax.Array, xp_guess: jax.Array, u0: jax.Array, u1: jax.Array,
             dt: float | jax.Array):
    """One RK4 step (efforts linear from ``u0`` to ``u1``), as :func:`ctjax.simulation.rk4_step`.

    Returns ``(x_next (12,), xp_next (18,), converged ())``.  The loop-closure
    projection at ``x_next`` is warm-started from the last stage's passive coordinates
    (closest to ``x_next``); the result is the same root to round-off.
    """
    xn, xp, ok = _rk4_step(params, *_col(x, xp_guess, u0, u1), dt)
    return xn[:, 0], xp[:, 0], ok[0]


@public(shapes={"x": (None, 12), "xp_guess": (None, 18), "u0": (None, 6), "u1": (None, 6), "dt": ()})
def rk4_step_batch(params: Params, x: jax.Array, xp_guess: jax.Array, u0: jax.Array,
                   u1: jax.Array, dt: float | jax.Array):
    """:func:`rk4_step` over rows: ``x`` (B, 12), ``xp_guess`` (B, 18), ``u0, u1`` (B, 6).

    Returns ``(x_next (B, 12), xp_next (B, 18), converged (B,))``.
    """
    xn, xp, ok = _in_chunks(lambda *a: _rk4_step(params, *a, dt),
                            *_rows_to_cols(x, xp_guess, u0, u1))
    return xn.T, xp.T, ok


@public(shapes={"x": (None, 12), "xp_guess": (None, 18), "dt": ()}, jit=False)
def rk4_law_batch(params: Params, x: jax.Array, xp_guess: jax.Array,
                  inputs, dt: float | jax.Array, deps=()):
    """One RK4 step of every row under a control law: ``x`` (B, 12), ``xp_guess`` (B, 18),
    ``inputs(c, xs) -> (B, 6)`` the efforts at fraction ``c`` of the step at stage states
    ``xs`` (B, 12) (a table, feedback, per row).  ``deps``: what ``inputs`` reads (as in
    :func:`ctjax.integrators.rk4`).  Returns ``(x_next (B, 12), xp_next (B, 18),
    converged (B,))``, the rows of :func:`rk4_step`; no chunking (see :data:`CHUNK`).
    """
    x, xp_guess = _f64(x, xp_guess)
    xn, xp, ok = _rk4_cols(params, x.T, xp_guess.T, lambda c, xs: inputs(c, xs.T).T, dt, deps)
    return xn.T, xp.T, ok
