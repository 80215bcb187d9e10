"""Adaptive Dormand–Prince 5(4) simulation with error control (:func:`rollout_adaptive`),
for accuracy studies; forward-mode only (its step loop is a ``while_loop``)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ctjax._api import public
from ctjax.backend import backend
from ctjax.params import Params
from ctjax.simulation.inputs import Feedback, efforts_row
from ctjax.simulation.result import SINGULAR_COND, STATUS_OK, STATUS_STEP_BUDGET, SimulationResult
from ctjax.simulation.screen import classify, loop_residual_rows

__all__ = ["rollout_adaptive", "rollout_adaptive_rows", "RTOL", "ATOL", "H0"]

# Default tolerances of the local error per step (relative; absolute, in the states' units:
# rad, m, rad/s, m/s) and the first step's length (s), for every adaptive entry point.
RTOL = 1e-8
ATOL = 1e-10
H0 = 1e-3

_DP_C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0])
_DP_A = np.array([
    [0, 0, 0, 0, 0, 0, 0],
    [1 / 5, 0, 0, 0, 0, 0, 0],
    [3 / 40, 9 / 40, 0, 0, 0, 0, 0],
    [44 / 45, -56 / 15, 32 / 9, 0, 0, 0, 0],
    [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729, 0, 0, 0],
    [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656, 0, 0],
    [35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0],
])
_DP_B5 = _DP_A[6]  # FSAL: the last stage is evaluated at the 5th-order solution
_DP_B4 = np.array([5179 / 57600, 0, 7571 / 16695, 393 / 640, -92097 / 339200, 187 / 2100, 1 / 40])


@public(shapes={"x0": (12,), "xp0": (18,), "table_t": (None,), "table_u": (None, 6), "t_out": (None,)},
        static_argnames=("feedback", "max_steps", "cond_max", "dynamics"))
def rollout_adaptive(
    params: Params,
    x0: jax.Array,
    xp0: jax.Array,
    table_t: jax.Array,
    table_u: jax.Array,
    t_out: jax.Array,
    rtol: float = RTOL,
    atol: float = ATOL,
    fb_args: Any = None,
    h0: float = H0,
    *,
    feedback: Feedback | None = None,
    max_steps: int = 100_000,
    cond_max: float | None = SINGULAR_COND,
    dynamics: str = "fast",
) -> SimulationResult:
    """Dormand–Prince 5(4) with step-size control, reporting at ``t_out`` (T,) s.

    Local error per step, in the mixed norm ``rms(e / (atol + rtol·|x|))``, is kept
    below 1 (5th-order solution propagated, 4th-order embedded estimate, PI-free
    controller ``h ← h·clip(0.9·err^{-1/5}, 0.2, 5)``).  Each step is clipped to land on
    the next output time; put ``t_out`` on the effort table's rows so no step straddles
    a kink of the piecewise-linear input.  A step whose kinematics fails is retried with
    a quarter of the step.  ``max_steps`` bounds accepted plus rejected steps
    (``STATUS_STEP_BUDGET`` when exceeded).  Forward-mode only (a ``while_loop``).
    ``x0`` (12,), ``xp0`` (18,), the table, ``cond_max`` and ``dynamics``: as in
    :func:`ctjax.rollout`.

    Returns :class:`SimulationResult`; ``n_steps`` counts accepted steps.
    """
    x0 = jnp.asarray(x0, jnp.float64)
    res = rollout_adaptive_rows(params, x0[None], jnp.asarray(xp0, jnp.float64)[None], table_t,
                                (table_u, fb_args), (None, None), t_out, rtol, atol, h0,
                                feedback=feedback, max_steps=max_steps, cond_max=cond_max,
                                dynamics=dynamics)
    return res._replace(**{k: getattr(res, k)[0] for k in res._fields if k != "t"})


def rollout_adaptive_rows(params, x0, xp0, table_t, data, data_axes, t_out, rtol, atol, h0=H0, *,
                          feedback=None, max_steps=100_000, cond_max=SINGULAR_COND,
                          dynamics="fast", params_axis=None) -> SimulationResult:
    """:func:`rollout_adaptive` of a batch of rows, each with its own time, step and status:
    ``x0`` (B, 12), ``xp0`` (B, 18); ``data = (table_u, fb_args)`` per row along
    ``data_axes`` (``None``: shared); ``params`` shared (``params_axis=None``) or one robot per
    row (``params_axis=0``, :func:`ctjax.stack_params`).  Every loop pass steps all rows that
    have not reached the next output time (``Backend.rk_stages_rows``), in the fast path's
    batch layout; a row that fails stops, the others go on.  The same steps per row as
    ``vmap`` of :func:`rollout_adaptive` (each kinematics solve warm-started from the row's
    previous one).  Returns :class:`SimulationResult` with the rows first."""
    be = backend(dynamics)
    x0 = jnp.asarray(x0, jnp.float64)
    t_out = jnp.asarray(t_out, jnp.float64)
    rtol, atol = jnp.asarray(rtol, jnp.float64), jnp.asarray(atol, jnp.float64)
    row_efforts = efforts_row(table_t, feedback)
    deps = (table_t, data)
    A, C = jnp.asarray(_DP_A), jnp.asarray(_DP_C)
    b5, b4 = jnp.asarray(_DP_B5), jnp.asarray(_DP_B4)
    h_min = 1e-12 * jnp.maximum(1.0, jnp.max(jnp.abs(t_out)))
    B = x0.shape[0]

    def dp_step(x, w, t, h):
        K, w_last, ok = be.rk_stages_rows(params, x, w, t, h, row_efforts, data, data_axes, deps,
                                          A, C, params_axis=params_axis)
        x5 = x + h[:, None] * jnp.tensordot(b5, K, axes=1)
        err = h[:, None] * jnp.tensordot(b5 - b4, K, axes=1)
        scale = atol + rtol * jnp.maximum(jnp.abs(x), jnp.abs(x5))
        en = jnp.sqrt(jnp.mean((err / scale) ** 2, axis=1))
        return x5, w_last, ok, en

    def interval(carry, t_end):
        def cond(c):
            return jnp.any((c[2] < t_end) & (c[4] == STATUS_OK))

        def body(c):
            x, w, t, h, status, n_acc, n_tot = c
            active = (t < t_end) & (status == STATUS_OK)
            h_try = jnp.where(active, jnp.minimum(h, t_end - t), 0.0)
            x5, w5, ok, en = dp_step(x, w, t, h_try)
            # The last stage sits at x5, so w5 holds its closed configuration.
            s = classify(params, be, x5, be.warm_xp(w5), ok, cond_max, params_axis)
            en = jnp.where(jnp.isfinite(en), en, jnp.inf)
            kin_fail = s != STATUS_OK
            accept = active & (~kin_fail) & (en <= 1.0)
            fac = jnp.clip(0.9 * jnp.where(en > 0, en, 1e-10) ** (-0.2), 0.2, 5.0)
            h_new = jnp.where(kin_fail, 0.25 * h_try, h_try * fac)
            lands = accept & (h_try >= t_end - t)
            t_new = jnp.where(lands, t_end, jnp.where(accept, t + h_try, t))
            n_tot = n_tot + active
            status_new = jnp.where(
                (h_new < h_min) | (n_tot >= max_steps),
                jnp.where(kin_fail, s, STATUS_STEP_BUDGET), STATUS_OK)
            status_new = jnp.where(accept | ~active, status, status_new)
            # A step that landed on t_end may have been shortened: do not let it
            # shrink the next interval's first step.
            h_keep = jnp.where(lands, jnp.maximum(h_new, h), h_new)
            keep = lambda new, old: jnp.where(accept.reshape(accept.shape + (1,) * (new.ndim - 1)), new, old)  # noqa: E731
            return (keep(x5, x), jax.tree.map(keep, w5, w), t_new, jnp.where(active, h_keep, h),
                    status_new, n_acc + accept, n_tot)

        out = jax.lax.while_loop(cond, body, carry)
        reached = out[4] == STATUS_OK
        return out, (out[0], be.warm_xp(out[1]), reached)

    sol0 = jax.vmap(lambda p, x, xp: be.forward_kinematics(p, x[:6], xp), in_axes=(params_axis, 0, 0))(
        params, x0, jnp.asarray(xp0, jnp.float64))
    status0 = classify(params, be, x0, sol0.xp, sol0.converged, cond_max, params_axis)
    zeros = jnp.zeros(B, dtype=int)
    carry0 = (x0, be.warm_rows(sol0.xp, x0), jnp.full(B, t_out[0]), jnp.full(B, jnp.asarray(h0, jnp.float64)),
              status0, zeros, zeros)
    (_, _, _, _, status, n_acc, _), (X, XP, reached) = jax.lax.scan(interval, carry0, t_out[1:])
    X = jnp.concatenate([x0[:, None], X.swapaxes(0, 1)], axis=1)
    XP = jnp.concatenate([sol0.xp[:, None], XP.swapaxes(0, 1)], axis=1)
    valid = jnp.concatenate([(status0 == STATUS_OK)[:, None], reached.T], axis=1)
    res = loop_residual_rows(params, be, XP, X, params_axis)
    k_last = jnp.sum(valid, axis=1) - 1
    t_stop = jnp.where(k_last >= 0, t_out[jnp.maximum(k_last, 0)], t_out[0])
    return SimulationResult(t_out, X, XP, res, valid, status, t_stop, n_acc)
