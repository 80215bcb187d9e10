"""The one switch between the two implementations of the model: ``"fast"`` | ``"reference"``.

A simulator or an optimiser never branches on a backend name: it calls :func:`backend`
once, with the user's ``dynamics="fast"`` / ``"reference"`` option, and from then on uses
the functions of the :class:`Backend` it got back.  Both rows of the table hold the same
model to round-off (``tests/test_fast.py``, ``tests/test_simulation.py``):

* ``"fast"`` (the default): :mod:`ctjax.fast`, closed-form kinematics and dynamics with
  the batch as the last axis;
* ``"reference"``: the paper's Eq. 30–36 and 40 as written (:mod:`ctjax.kinematics`,
  :mod:`ctjax.virtual_work`, :mod:`ctjax.inverse_dynamics`), batched by ``jax.vmap``.

The reference's step functions, :func:`state_derivative` and :func:`rk4_step` (the ones
``ctjax.simulation`` exports), are defined here, beside the table that uses them.
Conventions: ``docs/conventions.md``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ctjax import fast
from ctjax._api import public
from ctjax.geometry import constraint_residual
from ctjax.integrators import explicit_rk_stages, interval_inputs, linear_inputs, rk4, rk4_carried, rk4_steps
from ctjax.inverse_dynamics import inverse_dynamics as _reference_inverse_dynamics
from ctjax.kinematics import forward_kinematics as _reference_forward_kinematics
from ctjax.kinematics import singularity_measure as _reference_singularity_measure
from ctjax.kinematics import split_jacobian
from ctjax.params import Params
from ctjax.virtual_work import forward_dynamics_virtual_work, reduced_model_virtual_work

__all__ = ["BACKENDS", "Backend", "backend", "state_derivative", "rk4_step", "forward_dynamics"]

#: The names :func:`backend` accepts, the values of every ``dynamics=`` option.
BACKENDS: tuple[str, ...] = ("fast", "reference")


class Backend(NamedTuple):
    """What a simulator or optimiser calls, from one implementation.

    Every function is unbatched unless its name says ``batch``/``rows``, takes ``params``
    first and has the meaning of the reference function named:

    * ``forward_kinematics(params, xa (6,), guess (18,) | None)`` → ``KinematicsSolution``
      (:func:`ctjax.kinematics.forward_kinematics`);
    * ``state_derivative(params, x (12,), efforts (6,), xp_guess (18,))`` →
      ``(xdot (12,), xp (18,), converged ())`` (Eq. 36, :func:`state_derivative`);
    * ``state_jacobian_rows(params, x (n, 12), efforts (n, 6), xp_guess (n, 18))`` →
      ``∂ẋ/∂x`` (n, 12, 12) with the efforts held fixed;
    * ``rk4_step(params, x, xp_guess, u0, u1, dt)`` → ``(x_next, xp_next, converged)``,
      efforts linear from ``u0`` to ``u1`` over the step (:func:`rk4_step`);
      ``rk4_step_batch`` the same over rows ``x`` (B, 12), ``xp_guess`` (B, 18),
      ``u0, u1`` (B, 6);
    * ``rk4_interval_batch(params, x (B, 12), xp_guess (B, 18), u0, u1 (B, 6), dt, steps)``:
      ``steps`` RK4 steps of every row, efforts linear from ``u0`` to ``u1`` over all of them,
      with one projection per step fewer (:func:`ctjax.integrators.rk4_steps`); returns
      ``(x_end, xp_end, converged (B,))``;
    * ``rk4_interval_jacobian_batch(params, x, xp_guess, u0, u1, dt, steps)``: the same and each
      row's Jacobian ``∂x_end/∂(x, u0, u1)`` (B, 12, 24); returns ``(x_end, xp_end,
      converged, jacobian)``;
    * ``rk4_carried_rows(params, X (B, 12), K1 (B, 12), W, t, h, efforts_row, data, data_axes,
      deps)``: one RK4 step of length ``h`` (s) of every row from time ``t`` (s) under a control
      law, its first slope ``K1`` carried in and the next one returned
      (:func:`ctjax.integrators.rk4_carried`); the efforts at stage time ``t_`` and state
      ``x_`` (12,) are ``efforts_row(t_, x_, d)`` with ``d`` row ``i`` of ``data`` (leading
      axes ``data_axes``, ``None`` where shared); ``deps`` what ``efforts_row`` reads;
      keyword ``params_axis``: ``0`` for one robot per row (:func:`ctjax.stack_params`),
      ``None`` (default) for one shared robot.
      ``W`` is the backend's warm start, from ``warm_rows(XP (B, 18), X)``, its passive
      coordinates ``warm_xp(W)`` (B, 18).  Returns ``(X_next, K_next, W_next, converged (B,))``;
      ``h = 0`` gives the slope and the loop closure at ``X``;
    * ``rk_stages_rows(params, X (B, 12), W, t (B,), h (B,), efforts_row, data, data_axes, deps,
      A, C, params_axis=None)``: the stage slopes ``K`` (s, B, 12) of one explicit RK step
      (tableau ``A``, ``C``) of every row from its own time ``t`` with its own step ``h``,
      the warm start at the last stage and ``converged`` (B,)
      (:func:`ctjax.integrators.explicit_rk_stages`);
    * ``forward_dynamics(params, q (24,), xad (6,), efforts (6,))`` → ``Ẍa`` (6,);
      ``inverse_dynamics(params, q, xad, xadd, method)`` → ``(efforts (6,), λ (18,))``;
      ``reduced_model(params, q, xad)`` → ``ReducedModel`` (Eq. 34);
    * ``jacobian_p(params, q)`` → ``J_p`` (18, 18); ``loop_residual(params, q)`` → (18,) m;
      ``singularity_measure(params, q)`` → ``cond₂(J_p)`` ();
    * ``rows_per_call``: rows per device in one call of the batched simulator when the
      user gives no chunk size (``None``: the whole batch at once);
    * ``batched_lapack``: True when its batched calls run jaxlib's batched LAPACK kernels,
      which can deadlock with several CPU devices (the simulator then warns).
    """

    name: str
    forward_kinematics: Callable
    state_derivative: Callable
    state_jacobian_rows: Callable
    rk4_step: Callable
    rk4_step_batch: Callable
    rk4_interval_batch: Callable
    rk4_interval_jacobian_batch: Callable
    rk4_carried_rows: Callable
    rk_stages_rows: Callable
    warm_rows: Callable
    warm_xp: Callable
    forward_dynamics: Callable
    inverse_dynamics: Callable
    reduced_model: Callable
    jacobian_p: Callable
    loop_residual: Callable
    singularity_measure: Callable
    rows_per_call: int | None
    batched_lapack: bool


#: Rows per device in one call of the batched simulator (``ctjax.simulate``) on the fast
#: path.  Beyond a few hundred rows a step's working set leaves the cache: measured (one
#: core, 100 steps, µs per trajectory-step) 51 at 256 rows, 67 at 512, 72 at 1024; 1024
#: rows as 4 calls of 256: 48 (as 8 of 128: 59).
ROWS_PER_CALL = 256


def backend(name: str = "fast") -> Backend:
    """The :class:`Backend` called ``name`` (one of :data:`BACKENDS`).

    Raises ``ValueError`` naming the choices for any other value."""
    try:
        return _TABLE[name]
    except (KeyError, TypeError):
        raise ValueError(f"dynamics must be one of {BACKENDS}, got {name!r}") from None


# ------------------------------------------------------- the reference's step
def _state_derivative(params: Params, x, efforts, xp_guess):
    sol = _reference_forward_kinematics(params, x[:6], xp_guess)
    xadd = forward_dynamics_virtual_work(params, sol.q, x[6:], efforts)
    return jnp.concatenate([x[6:], xadd]), sol.xp, sol.converged


def _derivative(params: Params, be_state_derivative):
    return lambda x, u, xp: be_state_derivative(params, x, u, xp)


def _projection(params: Params, be_forward_kinematics):
    def project(xa, xp):
        sol = be_forward_kinematics(params, xa, xp)
        return sol.xp, sol.converged

    return project


def _rk4_step(params: Params, x, xp_guess, u0, u1, dt):
    return rk4(_derivative(params, _state_derivative),
               _projection(params, _reference_forward_kinematics),
               linear_inputs(u0, u1), x, xp_guess, dt, deps=(params, u0, u1, dt))


@public(shapes={"x": (12,), "efforts": (6,), "xp_guess": (18,)})
def state_derivative(params: Params, x: jax.Array, efforts: jax.Array, xp_guess: jax.Array):
    """``ẋ = [Ẋa, M̃⁻¹(F̄ − S̃Ẋa − G̃)]`` (12,) (Eq. 36), the reference formulation.

    Args:
      x: state ``[beta1..3, b1..3, dbeta1..3, db1..3]`` (12,), rad, m, rad/s, m/s.
      efforts: ``[T1, T2, T3, F1, F2, F3]`` (6,), N·m and N.
      xp_guess: passive coordinates (18,) to warm-start forward kinematics.

    Returns:
      ``(xdot (12,), xp (18,), converged ())``.
    """
    return _state_derivative(params, x, efforts, xp_guess)


@public(shapes={"x": (12,), "xp_guess": (18,), "u0": (6,), "u1": (6,), "dt": ()})
def rk4_step(params: Params, x: jax.Array, xp_guess: jax.Array, u0: jax.Array, u1: jax.Array,
             dt: float | jax.Array):
    """One RK4 step of length ``dt`` (s) with efforts linear from ``u0`` to ``u1`` (6,),
    the reference formulation, then the loop-closure projection at the new actuators.

    Returns ``(x_next (12,), xp_next (18,), converged ())``; ``xp_next`` is the passive
    configuration at ``x_next`` (the warm start of the next step), ``converged`` is
    True when every kinematics solve of the step converged.
    """
    return _rk4_step(params, x, xp_guess, u0, u1, dt)


def _state_jacobian_rows(params: Params, x, efforts, xp_guess):
    """``state_jacobian_rows`` of the reference: ``vmap`` of ``jax.jacfwd`` of its state derivative."""
    def one(x_, u_, xp_):
        return jax.jacfwd(lambda z: _state_derivative(params, z, u_, xp_)[0])(x_)

    return jax.vmap(one)(x, efforts, xp_guess)


def _rk4_interval(params: Params, x, xp_guess, u0, u1, dt, steps):
    return rk4_steps(_derivative(params, _state_derivative), interval_inputs(u0, u1, steps), x, xp_guess,
                     dt, steps, deps=(params, u0, u1, dt))


def _rk4_interval_batch(params: Params, x, xp_guess, u0, u1, dt, steps):
    one = lambda x_, xp_, a, b: _rk4_interval(params, x_, xp_, a, b, dt, steps)
    return jax.vmap(one)(x, xp_guess, u0, u1)


def interval_jacobian_by_jvp(rk4_interval_batch: Callable) -> Callable:
    """``rk4_interval_jacobian_batch`` from a backend's ``rk4_interval_batch``: forward-mode
    autodiff through its rollout, the JVP ``vmap``-ed over 24 tangents, each seeding one
    input of every row at once (the rows are independent), the primal computed once: the
    reference backend's (``tests/test_integrators.py`` checks it against the variational
    equations of :func:`ctjax.integrators.rk4_steps_jacobian`)."""
    def jacobian(params, x, xp_guess, u0, u1, dt, steps):
        n = x.shape[0]
        eye = jnp.eye(24)  # tangent k seeds input k of (x (12), u0 (6), u1 (6))
        seed = lambda lo, hi: jnp.broadcast_to(eye[:, None, lo:hi], (24, n, hi - lo))  # noqa: E731

        def ends(x_, a, b):
            xe, xpe, ok = rk4_interval_batch(params, x_, xp_guess, a, b, dt, steps)
            return xe, (xpe, ok)

        xe, S, (xpe, ok) = jax.vmap(
            lambda s, d0, d1: jax.jvp(ends, (x, u0, u1), (s, d0, d1), has_aux=True),
            out_axes=(None, 0, None))(seed(0, 12), seed(12, 18), seed(18, 24))
        return xe, xpe, ok, jnp.transpose(S, (1, 2, 0))

    return jacobian


def _rk4_carried_rows_vmapped(params, X, K1, W, t, h, efforts_row, data, data_axes, deps,
                              params_axis=None):
    """``rk4_carried_rows`` of the reference: ``vmap`` of the unbatched step (``W`` is ``XP``)."""
    def one(p, x, k1, xp, d):
        return rk4_carried(_derivative(p, _state_derivative),
                           lambda c, xs: efforts_row(t + c * h, xs, d), x, k1, xp, h,
                           deps=(p, t, h, deps))

    return jax.vmap(one, in_axes=(params_axis, 0, 0, 0, data_axes))(params, X, K1, W, data)


def _rk4_carried_rows_fast(params, X, K1, W, t, h, efforts_row, data, data_axes, deps,
                           params_axis=None):
    """``rk4_carried_rows`` by :func:`ctjax.fast.rk4_carried_rows`: the batch as its last axis,
    about twice as fast as ``vmap`` of the unbatched step (whose batch-first layout leaves XLA
    tiny inner loops of 3 legs)."""
    def inputs(c, xs):
        return jax.vmap(lambda x_, d: efforts_row(t + c * h, x_, d), in_axes=(0, data_axes))(
            xs, data)

    return fast.rk4_carried_rows(params, X, K1, W, inputs, h, deps=(t, h, deps),
                                 params_axis=params_axis)


def _rk_stages_rows_vmapped(params, X, W, t, h, efforts_row, data, data_axes, deps, A, C,
                            params_axis=None):
    """``rk_stages_rows`` of the reference: ``vmap`` of the unbatched stages (``W`` is ``XP``)."""
    def one(p, x, xp, t_, h_, d):
        K, _, xp_last, ok = explicit_rk_stages(_derivative(p, _state_derivative),
                                               lambda c, xs: efforts_row(t_ + c * h_, xs, d),
                                               x, xp, h_, A, C, deps=(p, t_, h_, deps))
        return K, xp_last, ok

    K, XP, ok = jax.vmap(one, in_axes=(params_axis, 0, 0, 0, 0, data_axes))(params, X, W, t, h, data)
    return jnp.swapaxes(K, 0, 1), XP, ok


def _rk_stages_rows_fast(params, X, W, t, h, efforts_row, data, data_axes, deps, A, C,
                         params_axis=None):
    """``rk_stages_rows`` by :func:`ctjax.fast.rk_stages_rows` (the batch as its last axis)."""
    def inputs(c, xs):
        return jax.vmap(lambda x_, t_, d: efforts_row(t_, x_, d), in_axes=(0, 0, data_axes))(
            xs, t + c * h, data)

    return fast.rk_stages_rows(params, X, W, inputs, h, A, C, deps=(t, h, deps),
                               params_axis=params_axis)


def _reference_reduced_model(params, q, xad):
    return reduced_model_virtual_work(params, q, xad)


_TABLE = {
    "fast": Backend(
        name="fast",
        forward_kinematics=fast.forward_kinematics,
        state_derivative=fast.state_derivative,
        state_jacobian_rows=fast.state_jacobian_rows,
        rk4_step=fast.rk4_step,
        rk4_step_batch=fast.rk4_step_batch,
        rk4_interval_batch=fast.rk4_interval_batch,
        rk4_interval_jacobian_batch=fast.rk4_interval_jacobian_batch,
        rk4_carried_rows=_rk4_carried_rows_fast,
        rk_stages_rows=_rk_stages_rows_fast,
        warm_rows=fast.warm_rows,
        warm_xp=fast.warm_xp,
        forward_dynamics=fast.forward_dynamics,
        inverse_dynamics=fast.inverse_dynamics,
        reduced_model=fast.reduced_model,
        jacobian_p=fast.passive_constraint_jacobian,
        loop_residual=fast.loop_residual,
        singularity_measure=fast.singularity_measure,
        rows_per_call=ROWS_PER_CALL,
        batched_lapack=False,
    ),
    "reference": Backend(
        name="reference",
        forward_kinematics=_reference_forward_kinematics,
        state_derivative=_state_derivative,
        state_jacobian_rows=_state_jacobian_rows,
        rk4_step=_rk4_step,
        rk4_step_batch=jax.vmap(_rk4_step, in_axes=(None, 0, 0, 0, 0, None)),
        rk4_interval_batch=_rk4_interval_batch,
        rk4_interval_jacobian_batch=interval_jacobian_by_jvp(_rk4_interval_batch),
        rk4_carried_rows=_rk4_carried_rows_vmapped,
        rk_stages_rows=_rk_stages_rows_vmapped,
        warm_rows=lambda XP, X: jnp.asarray(XP, jnp.float64),
        warm_xp=lambda W: W,
        forward_dynamics=forward_dynamics_virtual_work,
        inverse_dynamics=_reference_inverse_dynamics,
        reduced_model=_reference_reduced_model,
        jacobian_p=lambda p, q: split_jacobian(p, q)[0],
        loop_residual=constraint_residual,
        singularity_measure=_reference_singularity_measure,
        rows_per_call=None,
        batched_lapack=True,
    ),
}


@public(shapes={"q": (24,), "xad": (6,), "efforts": (6,)})
def forward_dynamics(params: Params, q: jax.Array, xad: jax.Array, efforts: jax.Array) -> jax.Array:
    """Actuator accelerations ``Ẍa`` (6,) (Eq. 36) from a closed ``q`` (24,), ``Ẋa`` (6,) and
    efforts ``[T1, T2, T3, F1, F2, F3]`` (6,) (N·m, N): the function the simulator runs by
    default (``backend("fast").forward_dynamics``, :mod:`ctjax.fast`).  Equals
    :func:`ctjax.forward_dynamics_virtual_work` and :func:`ctjax.forward_dynamics_lagrange`
    to round-off (``tests/test_dynamics.py``, ``tests/test_fast.py``)."""
    return _TABLE["fast"].forward_dynamics(params, q, xad, efforts)
