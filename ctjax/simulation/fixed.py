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
from ctjax.simulation.screen import classify, loop_residual_rows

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
                 max_steps, block, cond_max, dynamics, params_axis=None):
    """:func:`rollout` of a batch of rows: ``x0`` (B, 12), ``xp0`` (B, 18); ``data =
    (table_u, fb_args)`` per row along ``data_axes`` (``None``: shared); ``params`` one robot
    for all rows (``params_axis=None``) or one per row (``params_axis=0``, leading axis B,
    :func:`ctjax.stack_params`).  One step of all rows at a time
    (``Backend.rk4_carried_rows``); a row that fails is frozen, the others go on.

    The scan's first step has length 0: it closes the loop at ``x0`` (``xp0`` may be only a
    guess, so row 0 is exact too) and computes the first slope, so that the loop body is the
    program's one copy of the dynamics."""
    be = backend(dynamics)
    dt = jnp.asarray(dt, jnp.float64)
    t0 = jnp.asarray(t0, jnp.float64)
    row_efforts = efforts_row(table_t, feedback)
    deps = (params, x0, table_t, data, dt, t0)
    n_rows = max_steps + 1  # the closure at x0, then max_steps steps
    block = max(1, min(block, n_rows))
    n_blocks = -(-n_rows // block)

    def step(carry, k):
        # k = -1: the closure at x0 (a step of length 0); k >= 0: step k, from t0 + k dt
        x, k1, w, status, taken = carry
        h = jnp.where(k < 0, 0.0, dt)
        active = (k < n_steps) & (status == STATUS_OK)

        def advance(_):
            x1, k1n, w1, ok = be.rk4_carried_rows(params, x, k1, w, t0 + jnp.maximum(k, 0) * dt, h,
                                                  row_efforts, data, data_axes, deps,
                                                  params_axis=params_axis)
            s = classify(params, be, x1, be.warm_xp(w1), ok, cond_max, params_axis)
            good = active & (s == STATUS_OK)
            # Freeze a failed trajectory at its last good state: no NaN flows onwards.
            keep = lambda new, old: jnp.where(good[:, None], new, old)  # noqa: E731
            return (keep(x1, x), keep(k1n, k1), jax.tree.map(keep, w1, w),
                    jnp.where(active, s, status), jnp.where(good, taken + 1, taken))

        new = jax.lax.cond(jnp.any(active), advance, lambda _: carry, None)
        return new, (new[0], be.warm_xp(new[2]))

    @jax.checkpoint
    def run_block(carry, ks):
        return jax.lax.scan(step, carry, ks)

    ks = jnp.arange(n_blocks * block).reshape(n_blocks, block) - 1
    B = x0.shape[0]
    w0 = be.warm_rows(xp0, x0)
    carry0 = (*carry_init((x0, jnp.zeros_like(x0), w0), deps), jnp.full(B, STATUS_OK),
              jnp.zeros(B, dtype=int))
    (_, _, _, status, taken), (X, XP) = jax.lax.scan(run_block, carry0, ks)
    X = X.reshape(-1, B, 12)[:n_rows].swapaxes(0, 1)
    XP = XP.reshape(-1, B, 18)[:n_rows].swapaxes(0, 1)
    rows = jnp.arange(n_rows)
    valid = rows < taken[:, None]  # row 0 is valid when the closure at x0 passed the screen
    k_stop = jnp.maximum(taken - 1, 0)
    res = loop_residual_rows(params, be, XP, X, params_axis)
    t = t0 + rows * dt
    return SimulationResult(t, X, XP, res, valid, status, t0 + k_stop * dt, k_stop)
