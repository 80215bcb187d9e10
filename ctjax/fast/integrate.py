"""Fast-path simulation: the state derivative ``ẋ = [Ẋa, Ẍa]`` and RK4 steps with the
loop-closure projection, unbatched and over rows (state ``x = [Xa, Ẋa]`` (12,), rad, m,
rad/s, m/s; passive coordinates carried as the warm start of each solve)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from ctjax._api import public
from ctjax.fast._algebra import _col, _f64, _in_chunks, _params_to_cols, _rows_to_cols
from ctjax.fast.dynamics import _forward_dynamics_jacobian, _forward_dynamics_rates
from ctjax.fast.kinematics import _forward_kinematics
from ctjax.integrators import (
    explicit_rk_stages,
    interval_inputs,
    linear_inputs,
    rk4,
    rk4_carried,
    rk4_steps,
    rk4_steps_jacobian,
)
from ctjax.params import Params


class _Warm(NamedTuple):
    """What an RK stage hands the next kinematics solve: the passive coordinates ``lo``,
    ``up`` (9, B) each at actuators ``xa`` (6, B), and their rates ``lo_dot``, ``up_dot`` at
    actuator rates ``xad`` (6, B).  Halves (9, B): reverse mode stacks these over the 4
    stages, and at one state each stack then stays within XLA:CPU's small-buffer limit (see
    _algebra._pack)."""

    lo: jax.Array
    up: jax.Array
    xa: jax.Array
    xad: jax.Array
    lo_dot: jax.Array
    up_dot: jax.Array


def _warm(xp, xa):
    """A :class:`_Warm` at ``xp`` (18, B) and ``xa`` (6, B) with no rates (guess = ``xp``)."""
    zero = jnp.zeros_like(xp[:9])
    return _Warm(xp[:9], xp[9:], xa, jnp.zeros_like(xa), zero, zero)


def _guess(w: _Warm, xa):
    """The warm start at actuators ``xa`` (18, B): ``xp + s q̇_p``, ``s`` the step along
    ``Ẋa`` closest to ``xa − w.xa`` (exact to first order for the stage after the first,
    where ``xa − w.xa = (h/2) Ẋa``; second order elsewhere), so Newton needs one iteration
    instead of two.  No derivative: the solve's root does not depend on its start."""
    w, xa = lax.stop_gradient((w, xa))
    n2 = jnp.sum(w.xad * w.xad, axis=0)
    s = jnp.where(n2 > 0.0, jnp.sum((xa - w.xa) * w.xad, axis=0) / jnp.where(n2 > 0.0, n2, 1.0), 0.0)
    return jnp.concatenate([w.lo + s * w.lo_dot, w.up + s * w.up_dot])


def _state_derivative_core(params: Params, x, efforts, warm: _Warm):
    sol = _forward_kinematics(params, x[:6], _guess(warm, x[:6]))
    xadd, qp_dot = _forward_dynamics_rates(params, sol.q, x[6:], efforts)
    xp = sol.q[:18]
    return (jnp.concatenate([x[6:], xadd]),
            _Warm(xp[:9], xp[9:], x[:6], x[6:], qp_dot[:9], qp_dot[9:]), sol.converged)


# Reverse mode stores nothing of a stage but its inputs and recomputes the stage (its
# kinematics solve included) in the backward pass, instead of storing the linearised
# forward dynamics' many small residual arrays per stage.
_state_derivative = jax.checkpoint(_state_derivative_core)


def _rk4_cols(params: Params, x, xp_guess, inputs, dt, deps):
    """One RK4 step on columns: ``x`` (12, B), ``xp_guess`` (18, B), ``inputs(c, xs) -> (6, B)``;
    ``deps`` as in :func:`ctjax.integrators.rk4` (``params`` added here).  Each stage's
    kinematics solve and the projection start from the previous stage's :func:`_guess`."""
    def project(xa, warm):
        sol = _forward_kinematics(params, xa, _guess(warm, xa))
        return sol.q[:18], sol.converged

    return rk4(lambda xs, u, w: _state_derivative(params, xs, u, w), project, inputs,
               x, _warm(xp_guess, x[:6]), dt, deps=(params, deps))


def _rk4_step(params: Params, x, xp_guess, u0, u1, dt):
    return _rk4_cols(params, x, xp_guess, linear_inputs(u0, u1), dt, (u0, u1))


def _rk4_interval(params: Params, x, xp_guess, u0, u1, dt, m):
    """``m`` RK4 steps on columns (:func:`ctjax.integrators.rk4_steps`), efforts linear from
    ``u0`` to ``u1`` (6, B) over them; returns ``(x_end (12, B), xp_end (18, B), ok (B,))``."""
    x_end, w, ok = rk4_steps(lambda xs, u, w: _state_derivative(params, xs, u, w),
                             interval_inputs(u0, u1, m), x, _warm(xp_guess, x[:6]), dt, m,
                             deps=(params, u0, u1))
    return x_end, jnp.concatenate([w.lo, w.up]), ok


def _state_derivative_jacobian(params: Params, x, efforts, warm: _Warm):
    """:func:`_state_derivative_core` and ``∂Ẍa/∂(Xa, Ẋa, efforts)`` (6, 18, B)
    (:func:`ctjax.fast.dynamics._forward_dynamics_jacobian`)."""
    sol = _forward_kinematics(params, x[:6], _guess(warm, x[:6]))
    xadd, qp_dot, J = _forward_dynamics_jacobian(params, sol.q, x[6:], efforts)
    xp = sol.q[:18]
    return (jnp.concatenate([x[6:], xadd]),
            _Warm(xp[:9], xp[9:], x[:6], x[6:], qp_dot[:9], qp_dot[9:]), sol.converged, J)


def _rk4_interval_jacobian(params: Params, x, xp_guess, u0, u1, dt, m):
    """:func:`_rk4_interval` and ``∂x_end/∂(x, u0, u1)`` (12, 24, B)
    (:func:`ctjax.integrators.rk4_steps_jacobian`)."""
    x_end, w, ok, S = rk4_steps_jacobian(lambda xs, u, w: _state_derivative_jacobian(params, xs, u, w),
                                         x, _warm(xp_guess, x[:6]), u0, u1, dt, m)
    return x_end, jnp.concatenate([w.lo, w.up]), ok, S


@public(shapes={"x": (12,), "efforts": (6,), "xp_guess": (18,)})
def state_derivative(params: Params, x: jax.Array, efforts: jax.Array, xp_guess: jax.Array):
    """``ẋ = [Ẋa, Ẍa]`` (12,) (Eq. 36); same as :func:`ctjax.simulation.state_derivative`.

    ``x`` (12,) ``[Xa, Ẋa]``, ``efforts`` (6,), ``xp_guess`` (18,).  Returns
    ``(xdot (12,), xp (18,), converged ())``.
    """
    x, efforts, xp_guess = _col(x, efforts, xp_guess)
    xdot, w, ok = _state_derivative(params, x, efforts, _warm(xp_guess, x[:6]))
    return xdot[:, 0], jnp.concatenate([w.lo, w.up])[:, 0], ok[0]


@public(shapes={"x": (None, 12), "efforts": (None, 6), "xp_guess": (None, 18)})
def state_jacobian_rows(params: Params, x: jax.Array, efforts: jax.Array, xp_guess: jax.Array) -> jax.Array:
    """``∂ẋ/∂x`` (n, 12, 12) (Eq. 36 linearised, efforts held fixed) at rows ``x`` (n, 12), with
    ``efforts`` (n, 6) and passive warm starts ``xp_guess`` (n, 18).

    ``[[0, I], [∂Ẍa/∂Xa, ∂Ẍa/∂Ẋa]]`` with the acceleration rows from one slope evaluation of
    :func:`_state_derivative_jacobian`, the evaluation the optimiser's variational equations use.
    """
    x, efforts, xp_guess = _f64(x, efforts, xp_guess)
    X = x.T
    J = _state_derivative_jacobian(params, X, efforts.T, _warm(xp_guess.T, X[:6]))[3]  # (6, 18, n)
    upper = jnp.broadcast_to(jnp.eye(6, 12, 6, dtype=X.dtype)[:, :, None], (6, 12, X.shape[1]))
    return jnp.transpose(jnp.concatenate([upper, J[:, :12]]), (2, 0, 1))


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


@public(shapes={"x": (None, 12), "xp_guess": (None, 18), "u0": (None, 6), "u1": (None, 6), "dt": ()},
        static_argnames=("steps",))
def rk4_interval_batch(params: Params, x: jax.Array, xp_guess: jax.Array, u0: jax.Array,
                       u1: jax.Array, dt: float | jax.Array, steps: int):
    """``steps`` RK4 steps of every row, the efforts linear from ``u0`` to ``u1`` (B, 6) over
    all of them (one control interval): ``x`` (B, 12), ``xp_guess`` (B, 18).

    The states of ``steps`` calls of :func:`rk4_step_batch` to round-off, with one loop-closure
    solve per step fewer (:func:`ctjax.integrators.rk4_steps`).  Returns ``(x_end (B, 12),
    xp_end (B, 18), converged (B,))``.
    """
    xn, xp, ok = _in_chunks(lambda *a: _rk4_interval(params, *a, dt, steps),
                            *_rows_to_cols(x, xp_guess, u0, u1))
    return xn.T, xp.T, ok


@public(shapes={"x": (None, 12), "xp_guess": (None, 18), "u0": (None, 6), "u1": (None, 6), "dt": ()},
        static_argnames=("steps",))
def rk4_interval_jacobian_batch(params: Params, x: jax.Array, xp_guess: jax.Array, u0: jax.Array,
                                u1: jax.Array, dt: float | jax.Array, steps: int):
    """:func:`rk4_interval_batch` and each row's Jacobian ``∂x_end/∂(x, u0, u1)`` (B, 12, 24)
    of the discrete map (the RK4 steps' variational equations), equal to forward-mode
    autodiff through :func:`rk4_interval_batch` to round-off, at under half its cost.
    Returns ``(x_end (B, 12), xp_end (B, 18), converged (B,), jacobian (B, 12, 24))``.
    """
    xn, xp, ok, S = _in_chunks(lambda *a: _rk4_interval_jacobian(params, *a, dt, steps),
                               *_rows_to_cols(x, xp_guess, u0, u1))
    return xn.T, xp.T, ok, jnp.transpose(S, (2, 0, 1))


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


def warm_rows(xp: jax.Array, x: jax.Array) -> _Warm:
    """The warm start of :func:`rk4_carried_rows` at rows ``x`` (B, 12) with passive
    coordinates ``xp`` (B, 18), each field with the rows first (no rates yet: a step of
    length 0 computes them)."""
    x, xp = _f64(x, xp)
    return jax.tree.map(lambda a: a.T, _warm(xp.T, x[:, :6].T))


def warm_xp(w: _Warm) -> jax.Array:
    """The passive coordinates (B, 18) of a warm start of :func:`rk4_carried_rows`."""
    return jnp.concatenate([w.lo, w.up], axis=1)


def rk_stages_rows(params: Params, x: jax.Array, w: _Warm, inputs, h: jax.Array, A, C, deps=(),
                   params_axis: int | None = None):
    """The stage slopes of an explicit Runge–Kutta step of every row
    (:func:`ctjax.integrators.explicit_rk_stages`, tableau ``A`` (s, s), ``C`` (s,)): ``x``
    (B, 12), ``w`` from :func:`warm_rows`, ``h`` (B,) or () s the rows' steps, ``inputs(c, xs)
    -> (B, 6)`` the efforts at fraction ``c`` of each row's step at stage states ``xs`` (B, 12);
    ``params_axis`` as in :func:`rk4_carried_rows`.  Returns ``(K (s, B, 12), w at the last
    stage, converged (B,))``."""
    x = _f64(x)[0]
    params = _params_to_cols(params, params_axis)
    K, _, w_last, ok = explicit_rk_stages(lambda xs, u, w_: _state_derivative(params, xs, u, w_),
                                          lambda c, xs: inputs(c, xs.T).T, x.T,
                                          jax.tree.map(lambda a: a.T, w), h, A, C, deps=(params, deps))
    return jnp.swapaxes(K, 1, 2), jax.tree.map(lambda a: a.T, w_last), ok


def rk4_carried_rows(params: Params, x: jax.Array, k1: jax.Array, w: _Warm, inputs,
                     h: float | jax.Array, deps=(), params_axis: int | None = None):
    """One RK4 step of every row with its first slope carried in
    (:func:`ctjax.integrators.rk4_carried`): ``x``, ``k1`` (B, 12), ``w`` from
    :func:`warm_rows` (or the previous step), ``inputs(c, xs) -> (B, 6)`` the efforts at
    fraction ``c`` of the step at stage states ``xs`` (B, 12).  Returns ``(x_next (B, 12),
    k_next (B, 12), w_next, converged (B,))``; ``x_next`` equals :func:`rk4_law_batch`'s to
    round-off, with one kinematics solve per step fewer.  ``params_axis=0``: ``params`` holds
    one robot per row (:func:`ctjax.stack_params`, leading axis B)."""
    x, k1 = _f64(x, k1)
    params = _params_to_cols(params, params_axis)
    xn, kn, wn, ok = rk4_carried(lambda xs, u, w_: _state_derivative(params, xs, u, w_),
                                 lambda c, xs: inputs(c, xs.T).T, x.T, k1.T,
                                 jax.tree.map(lambda a: a.T, w), h, deps=(params, deps))
    return xn.T, kn.T, jax.tree.map(lambda a: a.T, wn), ok
