"""Adaptive Dormand–Prince 5(4) simulation with error control (:func:`rollout_adaptive`),
for accuracy studies; forward-mode only (its step loop is a ``while_loop``)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ctjax._api import public
from ctjax.backend import Backend, backend
from ctjax.integrators import explicit_rk_stages
from ctjax.params import Params
from ctjax.simulation.inputs import Feedback, efforts_fn
from ctjax.simulation.result import SINGULAR_COND, STATUS_OK, STATUS_STEP_BUDGET, SimulationResult
from ctjax.simulation.screen import classify, loop_residual_norm

__all__ = ["rollout_adaptive"]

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


def _explicit_rk(params, be: Backend, x, xp_guess, t, h, efforts, A, C, deps=()):
    """Stages of an explicit RK scheme at time ``t`` with efforts ``efforts(t, x)``
    (:func:`ctjax.integrators.explicit_rk_stages`; ``deps``: what ``efforts`` reads)."""
    return explicit_rk_stages(lambda x_, u, xp: be.state_derivative(params, x_, u, xp),
                              lambda c, xs: efforts(t + c * h, xs),
                              x, xp_guess, h, A, C, deps=(params, t, h, deps))


@public(shapes={"x0": (12,), "xp0": (18,), "table_t": (None,), "table_u": (None, 6), "t_out": (None,)},
        static_argnames=("feedback", "max_steps", "cond_max", "dynamics"))
def rollout_adaptive(
    params: Params,
    x0: jax.Array,
    xp0: jax.Array,
    table_t: jax.Array,
    table_u: jax.Array,
    t_out: jax.Array,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    fb_args: Any = None,
    h0: float = 1e-3,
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
    be = backend(dynamics)
    x0 = jnp.asarray(x0, jnp.float64)
    t_out = jnp.asarray(t_out, jnp.float64)
    efforts = efforts_fn(table_t, table_u, feedback, fb_args)
    deps = (table_t, table_u, fb_args)
    A, C = jnp.asarray(_DP_A), jnp.asarray(_DP_C)
    b5, b4 = jnp.asarray(_DP_B5), jnp.asarray(_DP_B4)
    h_min = 1e-12 * jnp.maximum(1.0, jnp.max(jnp.abs(t_out)))

    def dp_step(x, xp, t, h):
        K, _, xp_last, ok = _explicit_rk(params, be, x, xp, t, h, efforts, A, C, deps)
        x5 = x + h * (b5 @ K)
        err = h * ((b5 - b4) @ K)
        scale = atol + rtol * jnp.maximum(jnp.abs(x), jnp.abs(x5))
        en = jnp.sqrt(jnp.mean((err / scale) ** 2))
        return x5, xp_last, ok, en

    def interval(carry, t_end):
        def cond(c):
            x, xp, t, h, status, n_acc, n_tot = c
            return (t < t_end) & (status == STATUS_OK)

        def body(c):
            x, xp, t, h, status, n_acc, n_tot = c
            h_try = jnp.minimum(h, t_end - t)
            x5, xp5, ok, en = dp_step(x, xp, t, h_try)
            # The last stage sits at x5, so xp5 is its closed configuration.
            s = classify(params, be, x5[None], xp5[None], ok[None], cond_max)[0]
            en = jnp.where(jnp.isfinite(en), en, jnp.inf)
            kin_fail = s != STATUS_OK
            accept = (~kin_fail) & (en <= 1.0)
            fac = jnp.clip(0.9 * jnp.where(en > 0, en, 1e-10) ** (-0.2), 0.2, 5.0)
            h_new = jnp.where(kin_fail, 0.25 * h_try, h_try * fac)
            lands = accept & (h_try >= t_end - t)
            t_new = jnp.where(lands, t_end, jnp.where(accept, t + h_try, t))
            n_tot = n_tot + 1
            status_new = jnp.where(
                (h_new < h_min) | (n_tot >= max_steps),
                jnp.where(kin_fail, s, STATUS_STEP_BUDGET), STATUS_OK)
            status_new = jnp.where(accept, STATUS_OK, status_new)
            # A step that landed on t_end may have been shortened: do not let it
            # shrink the next interval's first step.
            h_keep = jnp.where(lands, jnp.maximum(h_new, h), h_new)
            return (jnp.where(accept, x5, x), jnp.where(accept, xp5, xp), t_new, h_keep,
                    status_new, n_acc + accept, n_tot)

        x, xp, t, h, status, n_acc, n_tot = jax.lax.while_loop(
            cond, body, (*carry[:4], carry[4], carry[5], carry[6]))
        reached = status == STATUS_OK
        return (x, xp, t, h, status, n_acc, n_tot), (x, xp, reached, t)

    sol0 = be.forward_kinematics(params, x0[:6], xp0)
    status0 = classify(params, be, x0[None], sol0.xp[None], sol0.converged[None], cond_max)[0]
    carry0 = (x0, sol0.xp, t_out[0], jnp.asarray(h0, jnp.float64), status0,
              jnp.array(0), jnp.array(0))
    (_, _, t_last, _, status, n_acc, _), (X, XP, reached, _) = jax.lax.scan(
        interval, carry0, t_out[1:])
    X = jnp.concatenate([x0[None], X])
    XP = jnp.concatenate([sol0.xp[None], XP])
    valid = jnp.concatenate([(status0 == STATUS_OK)[None], reached])
    res = jax.vmap(lambda xp, x: loop_residual_norm(params, be, xp, x[:6]))(XP, X)
    k_last = jnp.sum(valid) - 1
    t_stop = jnp.where(k_last >= 0, t_out[jnp.maximum(k_last, 0)], t_out[0])
    return SimulationResult(t_out, X, XP, res, valid, status, t_stop, n_acc)
