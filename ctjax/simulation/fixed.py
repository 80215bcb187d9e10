"""Fixed-step RK4 simulation: :func:`rollout`, a ``lax.scan`` over steps (unbatched,
jit/vmap/grad-able), checkpointed per block of steps so that reverse-mode memory stays
bounded; and its batch form, every step of all rows at once (:func:`rollout_rows`)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from ctjax._api import public
from ctjax.backend import backend
from ctjax.integrators import carry_init
from ctjax.params import Params
from ctjax.simulation.inputs import Feedback, efforts_row
from ctjax.simulation.result import SINGULAR_COND, STATUS_OK, SimulationResult
from ctjax.simulation.screen import classify, loop_residual_norm

__all__ = ["rollout", "rollout_rows"]


@public(shapes={"x0": (12,), "xp0": (18,), "table_t": (None,), "table_u": (None, 6)},
        static_argnames=("feedback", "max_steps", "block", "cond_max", "dynamics"))
def rollout(
    params: Params,
    x0: jax.Array,
    xp0: jax.Array,
    table_t: jax.Array,
    table_u: jax.Array,
    dt: float | jax.Array,
    n_steps: int | jax.Array,
    fb_args: Any = None,
    t0: float | jax.Array = 0.0,
    *,
    feedback: Feedback | None = None,
    max_steps: int,
    block: int = 32,
    cond_max: float | None = SINGULAR_COND,
    dynamics: str = "fast",
) -> SimulationResult:
    """Fixed-step RK4 simulation of one trajectory (unbatched; ``vmap`` it).

    Args:
      params: robot parameters (a pytree; differentiable, e.g. in a mass).
      x0: initial state ``[Xa, Ẋa]`` (12,); ``xp0`` (18,) its closed passive coordinates
        (or a guess: the first step's kinematics closes the loop).
      table_t, table_u: effort table, times (K,) s and efforts (K, 6) (N·m, N),
        linearly interpolated.
      dt: step (s); ``n_steps``: number of steps to take (traced, ``<= max_steps``), so
        several horizons or steps share one compilation.
      fb_args: pytree of arguments of ``feedback`` (e.g. gains), traced (batchable).
      t0: start time (s).
      feedback: static callable ``feedback(t, x, fb_args) -> (6,)`` (or ``(t, x)`` when
        ``fb_args`` is None) added to the table's efforts at every RK stage.
      max_steps: static scan length; output has ``max_steps + 1`` rows.
      block: steps per ``jax.checkpoint`` block: reverse mode stores one state per
        block and recomputes inside a block (memory ~ max_steps/block + block states).
      cond_max: ``cond(J_p)`` at or above which a state counts as singular (None: no
        check; default :data:`~ctjax.simulation.SINGULAR_COND`).
      dynamics: ``"fast"`` (:mod:`ctjax.fast`) or ``"reference"`` (the paper's
        formulation as written), :func:`ctjax.backend.backend`: the same model to round-off.

    Returns:
      :class:`SimulationResult` with ``max_steps + 1`` rows; rows beyond ``n_steps``
      or after a failure repeat the last state and have ``valid == False``.
    """
    x0 = jnp.asarray(x0, jnp.float64)
    res = rollout_rows(params, x0[None], jnp.asarray(xp0, jnp.float64)[None], table_t,
                       (table_u, fb_args), (None, None), dt, n_steps, t0, feedback=feedback,
                       max_steps=max_steps, block=block, cond_max=cond_max, dynamics=dynamics)
    return res._replace(**{k: getattr(res, k)[0] for k in res._fields if k != "t"})


def rollout_rows(params, x0, xp0, table_t, data, data_axes, dt, n_steps, t0, *, feedback,
                 max_steps, block, cond_max, dynamics):
    """:func:`rollout` of a batch of rows: ``x0`` (B, 12), ``xp0`` (B, 18); ``data =
    (table_u, fb_args)`` per row along ``data_axes`` (``None``: shared).  One step of all
    rows at a time (``Backend.rk4_rows``); a row that fails is frozen, the others go on."""
    be = backend(dynamics)
    dt = jnp.asarray(dt, jnp.float64)
    t0 = jnp.asarray(t0, jnp.float64)
    row_efforts = efforts_row(table_t, feedback)
    deps = (params, x0, table_t, data, dt, t0)
    block = max(1, min(block, max_steps))
    n_blocks = -(-max_steps // block)

    def status_of(x_, xp_, ok_):
        return classify(params, be, x_, xp_, ok_, cond_max)

    def step(carry, k):
        x, xp, status, k_stop = carry
        t = t0 + k * dt
        active = (k < n_steps) & (status == STATUS_OK)

        def advance(_):
            x1, xp1, ok = be.rk4_rows(params, x, xp, t, dt, row_efforts, data, data_axes, deps)
            s = status_of(x1, xp1, ok)
            good = active & (s == STATUS_OK)
            # Freeze a failed trajectory at its last good state: no NaN flows onwards.
            return (jnp.where(good[:, None], x1, x), jnp.where(good[:, None], xp1, xp),
                    jnp.where(active, s, status), jnp.where(good, k_stop + 1, k_stop))

        new = jax.lax.cond(jnp.any(active), advance, lambda _: (x, xp, status, k_stop), None)
        return new, (new[0], new[1])

    @jax.checkpoint
    def run_block(carry, ks):
        return jax.lax.scan(step, carry, ks)

    ks = jnp.arange(n_blocks * block).reshape(n_blocks, block)
    # Close the loop at x0 (xp0 may be only a guess) so row 0 is exact too.
    sol0 = jax.vmap(lambda a, g: be.forward_kinematics(params, a, g))(x0[:, :6], xp0)
    status0 = status_of(x0, sol0.xp, sol0.converged)
    k0 = jnp.zeros(x0.shape[0], dtype=int)
    carry0 = (*carry_init((x0, sol0.xp), deps), status0, k0)
    (_, _, status, k_stop), (X, XP) = jax.lax.scan(run_block, carry0, ks)
    B = x0.shape[0]
    X = jnp.concatenate([x0[None], X.reshape(-1, B, 12)[:max_steps]]).swapaxes(0, 1)
    XP = jnp.concatenate([sol0.xp[None], XP.reshape(-1, B, 18)[:max_steps]]).swapaxes(0, 1)
    rows = jnp.arange(max_steps + 1)
    valid = (rows <= k_stop[:, None]) & (status0 == STATUS_OK)[:, None]
    res = jax.vmap(jax.vmap(lambda xp, x: loop_residual_norm(params, be, xp, x[:6])))(XP, X)
    t = t0 + rows * dt
    return SimulationResult(t, X, XP, res, valid, status, t0 + k_stop * dt, k_stop)
