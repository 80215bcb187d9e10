"""Forward simulation of the reduced model (Eq. 36): state ``x = [Xa, Ẋa]`` (12,).

The passive coordinates are recovered from the loop constraints at every evaluation
(forward kinematics warm-started from the last one), so the loop never drifts open.

Core step API (stable; other modules build on it):

* :func:`state_derivative` — ``ẋ = [Ẋa, Ẍa]`` from ``x`` and the efforts; the ONE
  place where the simulator calls the dynamics;
* :func:`rk4_step` — one classical RK4 step with efforts linear over the step.

Simulators built on them:

* :func:`rollout` — fixed-step RK4 as a ``lax.scan`` (unbatched, jit/vmap/grad-able),
  checkpointed per block of steps so that reverse-mode memory stays bounded;
* :func:`rollout_adaptive` — Dormand–Prince 5(4) with error control, for accuracy
  studies (forward-mode only: its step loop is a ``while_loop``);
* :func:`simulate` — the batched front end: ``vmap`` over initial states, inputs and
  ``Params`` (:func:`ctjax.stack_params`), optionally sharded over devices
  (``jax.sharding``) and run in chunks with a progress line on stderr.

Inputs are actuator efforts ``[T1, T2, T3, F1, F2, F3]`` (N·m about the beta axes, N
along the rails) tabulated over time (linear interpolation, held constant beyond the
table), plus an optional feedback law ``feedback(t, x, args) -> (6,)`` added to them and
evaluated at every RK stage (continuous-time control), e.g. :func:`pd_feedback`.

Every trajectory carries a status (:data:`STATUS_NAMES`): when a step fails (non-finite
state, kinematics not converged, ``cond(J_p)`` above ``cond_max``) the trajectory is
frozen at its last good state with ``jnp.where`` (so no NaN reaches later steps or
other members of a batch), its status and stop time are recorded, and every row up to
the failure is kept (``valid`` marks them).
"""

from __future__ import annotations

import functools
import math
import sys
import warnings
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ctjax import fast
from ctjax.geometry import constraint_residual
from ctjax.integrators import carry_init, explicit_rk_stages, linear_inputs, rk4
from ctjax.kinematics import forward_kinematics, split_jacobian
from ctjax.params import Params
from ctjax.runtime import ensure_x64
from ctjax.virtual_work import forward_dynamics

__all__ = [
    "state_derivative", "rk4_step",
    "STATUS_OK", "STATUS_SINGULAR", "STATUS_KINEMATICS", "STATUS_NONFINITE",
    "STATUS_STEP_BUDGET", "STATUS_NAMES", "COND_MAX", "DYNAMICS", "ROWS_PER_CALL",
    "SimulationResult", "interpolate_efforts", "pd_feedback", "initial_state",
    "rollout", "rollout_adaptive", "simulate", "status_name",
    "PaperCheck", "paper_forward_check", "paper_pd_gains", "growth_rate_fit",
    "linearised_growth_rates", "write_paper_check",
]

# ------------------------------------------------------------------- status codes
STATUS_OK = 0
STATUS_SINGULAR = 1      # cond(J_p) above cond_max: too close to a singular configuration
STATUS_KINEMATICS = 2    # forward kinematics did not converge (the loop cannot close)
STATUS_NONFINITE = 3     # the state or the accelerations became inf/NaN
STATUS_STEP_BUDGET = 4   # adaptive integrator: step budget exhausted / step size underflow
STATUS_NAMES: tuple[str, ...] = (
    "ok", "singular", "kinematics_not_converged", "non_finite", "step_budget_exhausted",
)
# Default singularity threshold on cond(J_p): about 20 at home, about 150 within 5 mm of
# the stretched-lower-link boundary (b → r_o + l_d); 1e5 flags only a true singularity.
COND_MAX = 1e5

Feedback = Callable[..., jax.Array]

# Which implementation of the model a simulator runs: ``"fast"`` (:mod:`ctjax.fast`, the
# default) or ``"reference"`` (this module's :func:`state_derivative`, the paper's Eq. 36
# as written); the same model to round-off (``tests/test_simulation.py``).
DYNAMICS = ("fast", "reference")

#: Rows per device in one call of the batched simulator (:func:`simulate`) when
#: ``chunk_size`` is not given and ``dynamics="fast"``.  Beyond a few hundred rows a step's
#: working set leaves the cache: measured (one core, 100 steps, µs per trajectory-step) 51
#: at 256 rows, 67 at 512, 72 at 1024; 1024 rows as 4 calls of 256: 48 (as 8 of 128: 59).
ROWS_PER_CALL = 256


def status_name(code: int) -> str:
    """Name of a status code (see :data:`STATUS_NAMES`)."""
    return STATUS_NAMES[int(code)]


# ------------------------------------------------------------------ the step API
def state_derivative(params: Params, x: jax.Array, efforts: jax.Array, xp_guess: jax.Array):
    """``ẋ = [Ẋa, M̃⁻¹(F̄ − S̃Ẋa − G̃)]`` (12,) (Eq. 36).

    Args:
      x: state ``[beta1..3, b1..3, dbeta1..3, db1..3]`` (12,), rad, m, rad/s, m/s.
      efforts: ``[T1, T2, T3, F1, F2, F3]`` (6,), N·m and N.
      xp_guess: passive coordinates (18,) to warm-start forward kinematics.

    Returns:
      ``(xdot (12,), xp (18,), converged ())``.
    """
    sol = forward_kinematics(params, x[:6], xp_guess)
    xadd = forward_dynamics(params, sol.q, x[6:], efforts)
    return jnp.concatenate([x[6:], xadd]), sol.xp, sol.converged


def rk4_step(
    params: Params,
    x: jax.Array,
    xp_guess: jax.Array,
    u0: jax.Array,
    u1: jax.Array,
    dt: float | jax.Array,
):
    """One RK4 step of length ``dt`` (s) with efforts linear from ``u0`` to ``u1`` (6,).

    Returns ``(x_next (12,), xp_next (18,), converged ())``; ``xp_next`` is the passive
    configuration at ``x_next`` (the warm start of the next step), ``converged`` is
    True when every kinematics solve of the step converged.
    """
    ref = _MODELS["reference"]
    return rk4(_derivative(params, ref), _projection(params, ref), linear_inputs(u0, u1), x,
               xp_guess, dt, deps=(params, u0, u1, dt))


class _Model(NamedTuple):
    """What a simulator calls, from one implementation (:data:`DYNAMICS`); each has the
    signature and meaning of the reference function named, and ``rk4_rows`` steps a batch
    (:func:`_rk4_rows_vmapped`)."""

    forward_kinematics: Callable   # ctjax.kinematics.forward_kinematics
    state_derivative: Callable     # state_derivative (this module)
    jacobian_p: Callable           # J_p (18, 18): ctjax.kinematics.split_jacobian(...)[0]
    loop_residual: Callable        # ctjax.geometry.constraint_residual
    rk4_rows: Callable             # _rk4_rows_vmapped


def _rk4_rows_vmapped(params, model, X, XP, t, dt, efforts_row, data, data_axes, deps):
    """One RK4 step of every row: ``X`` (B, 12), ``XP`` (B, 18); the efforts at stage time
    ``t_`` and state ``x_`` (12,) are ``efforts_row(t_, x_, d)`` with ``d`` row ``i`` of
    ``data`` (leading axes ``data_axes``, ``None`` where shared).  Returns
    ``(X_next, XP_next, converged (B,))``.  This one ``vmap``s the unbatched step."""
    def one(x, xp, d):
        return _rk4_law(params, model, x, xp, t, dt, lambda t_, x_: efforts_row(t_, x_, d), deps)

    return jax.vmap(one, in_axes=(0, 0, data_axes))(X, XP, data)


def _rk4_rows_fast(params, model, X, XP, t, dt, efforts_row, data, data_axes, deps):
    """:func:`_rk4_rows_vmapped` by :func:`ctjax.fast.rk4_law_batch`: the fast path with the
    batch as its last axis, about twice as fast as ``vmap`` of the unbatched step (whose
    batch-first layout leaves XLA tiny inner loops of 3 legs)."""
    def inputs(c, xs):
        return jax.vmap(lambda x_, d: efforts_row(t + c * dt, x_, d), in_axes=(0, data_axes))(
            xs, data)

    return fast.rk4_law_batch(params, X, XP, inputs, dt, deps=(t, dt, deps))


_MODELS = {
    "fast": _Model(fast.forward_kinematics, fast.state_derivative,
                   fast.passive_constraint_jacobian, fast.loop_residual, _rk4_rows_fast),
    "reference": _Model(forward_kinematics, state_derivative,
                        lambda p, q: split_jacobian(p, q)[0], constraint_residual,
                        _rk4_rows_vmapped),
}


def _model(dynamics: str) -> _Model:
    if dynamics not in _MODELS:
        raise ValueError(f"dynamics must be one of {DYNAMICS}, got {dynamics!r}")
    return _MODELS[dynamics]


def _derivative(params: Params, model: _Model):
    return lambda x, u, xp: model.state_derivative(params, x, u, xp)


def _projection(params: Params, model: _Model):
    def project(xa, xp):
        sol = model.forward_kinematics(params, xa, xp)
        return sol.xp, sol.converged

    return project


# ------------------------------------------------------------------------ inputs
def interpolate_efforts(table_t: jax.Array, table_u: jax.Array, t: jax.Array) -> jax.Array:
    """Efforts (6,) at time ``t`` (s), linear between rows of ``table_u`` (K, 6) at
    ``table_t`` (K,) (strictly increasing), held at the end values outside the table."""
    return jax.vmap(lambda col: jnp.interp(t, table_t, col), in_axes=1)(table_u)


@functools.cache
def pd_feedback(path: Callable[[jax.Array], jax.Array]) -> Feedback:
    """PD tracking law around a desired actuator path ``Xa_d(t)`` (6,):

    ``u_fb = Kp (Xa_d − Xa) + Kd (Ẋa_d − Ẋa)`` with ``args = (Kp (6,), Kd (6,))``
    (N·m/rad, N·m·s/rad for the revolute axes; N/m, N·s/m for the rails).  Added to
    a feed-forward table (e.g. inverse dynamics along the same path) it is the
    "feed-forward plus tracking feedback" of the Fig. 9–12 pipeline.  Cached, so the
    same ``path`` gives the same function object (and jit reuses its compilation).
    """

    def law(t, x, args):
        Kp, Kd = args
        xa_d, xad_d = jax.jvp(path, (t,), (jnp.ones_like(t),))
        return Kp * (xa_d - x[:6]) + Kd * (xad_d - x[6:])

    law.__name__ = f"pd_feedback({getattr(path, '__name__', 'path')})"
    return law


def initial_state(
    params: Params, x0: jax.Array | None = None, xp_guess: jax.Array | None = None,
    dynamics: str = "fast",
) -> tuple[jax.Array, jax.Array]:
    """Initial state (12,) and its closed passive configuration (18,).

    ``x0`` defaults to rest at the MODEL.md home pose with ``b = 0.35`` m.  The passive
    coordinates come from forward kinematics started at ``xp_guess`` or at the home pose
    at the mean of ``b``; the result is not checked here (see ``SimulationResult``).
    ``dynamics``: whose forward kinematics (:data:`DYNAMICS`; the same root to round-off).
    """
    if x0 is None:
        x0 = jnp.concatenate([jnp.zeros(3), jnp.full(3, 0.35), jnp.zeros(6)])
    x0 = jnp.asarray(x0, dtype=jnp.float64)
    sol = _fk_jit(dynamics)(params, x0[:6], xp_guess)
    return x0, sol.xp


# Jitted once: eager forward kinematics would retrace its Newton loops on every call.
@functools.cache
def _fk_jit(dynamics: str):
    return jax.jit(_model(dynamics).forward_kinematics)


# ----------------------------------------------------------------------- results
class SimulationResult(NamedTuple):
    """Output of a simulation (leading batch axes ``...`` for :func:`simulate`).

    ``t`` (T,) s, the output times; ``x`` (..., T, 12) states ``[Xa, Ẋa]``;
    ``xp`` (..., T, 18) passive coordinates (MODEL.md order); ``residual`` (..., T)
    loop-closure max-norm (m); ``valid`` (..., T) rows reached before any failure;
    ``status`` (...,) int code (:data:`STATUS_NAMES`); ``t_stop`` (...,) s, the time of
    the last good row (the end time when ``status == 0``); ``n_steps`` (...,) accepted
    integration steps.  Rows after a failure repeat the last good state.
    """

    t: jax.Array
    x: jax.Array
    xp: jax.Array
    residual: jax.Array
    valid: jax.Array
    status: jax.Array
    t_stop: jax.Array
    n_steps: jax.Array

    @property
    def ok(self) -> jax.Array:
        return self.status == STATUS_OK

    def status_names(self) -> list[str] | str:
        s = np.asarray(self.status)
        names = [STATUS_NAMES[int(c)] for c in s.reshape(-1)]
        return names[0] if s.ndim == 0 else names


def _classify(params, model: _Model, x1, xp1, converged, cond_max):
    """Status of candidate step results, rows ``x1`` (B, 12), ``xp1`` (B, 18), ``converged``
    (B,): the first failure reason that applies, per row."""
    # A status carries no derivative: keep the SVD of J_p out of every JVP/VJP.
    params, x1, xp1 = jax.lax.stop_gradient((params, x1, xp1))
    finite = jnp.all(jnp.isfinite(x1), axis=1) & jnp.all(jnp.isfinite(xp1), axis=1)
    q1 = jnp.where(finite[:, None], jnp.concatenate([xp1, x1[:, :6]], axis=1), 0.0)
    if cond_max is None:
        singular = jnp.zeros_like(finite)
    else:
        singular = _singular(params, model, q1, cond_max)
    return jnp.where(
        ~finite, STATUS_NONFINITE,
        jnp.where(~converged, STATUS_KINEMATICS,
                  jnp.where(singular, STATUS_SINGULAR, STATUS_OK)))


def _singular(params, model: _Model, q, cond_max):
    """``cond(J_p) >= cond_max`` (or not finite) per row of ``q`` (B, 24).

    ``cond₂(J) <= ‖J‖_F ‖J⁻¹‖_F`` (at most 18·cond₂ for 18×18), so a row whose bound is
    below ``cond_max`` is not singular; the singular values are computed only when some
    row's bound reaches it (batch 256: J_p 5.5 µs per state, its singular values 24 µs).
    No batched LAPACK: jaxlib 0.10's batched kernels deadlock when several CPU devices
    run them at once (``mesh=``; every one of LU, QR, SVD and eigh hung on two devices),
    so the bound's inverse is plain JAX (:func:`_inverse_frobenius`) and the SVD runs
    one matrix per call.
    """
    J = jax.vmap(lambda q_: model.jacobian_p(params, q_))(q)
    bound = jnp.linalg.norm(J, axis=(1, 2)) * _inverse_frobenius(J)
    near = ~(bound < cond_max)

    def exact(J):
        s = jax.lax.map(lambda j: jnp.linalg.svd(j, compute_uv=False), J)
        return near & ~(s[:, 0] / s[:, -1] < cond_max)

    return jax.lax.cond(jnp.any(near), exact, lambda J: jnp.zeros_like(near), J)


# J_p is block lower-triangular: the lower loops (rows 0–8) involve neither Q's pose nor
# the upper link angles (columns 0:6 and 12:15).
_LOWER_COLS = np.r_[6:12, 15:18]
_UPPER_COLS = np.r_[0:6, 12:15]


def _inverse_frobenius(J):
    """``‖J_p⁻¹‖_F`` (B,) for ``J`` (B, 18, 18), from its 9×9 diagonal blocks ``A, D``:
    ``J⁻¹ = [[A⁻¹, 0], [−D⁻¹ C A⁻¹, D⁻¹]]`` (columns permuted, which the norm ignores)."""
    A, C, D = J[:, :9][..., _LOWER_COLS], J[:, 9:][..., _LOWER_COLS], J[:, 9:][..., _UPPER_COLS]
    Ai, Di = jax.vmap(_inverse)(A), jax.vmap(_inverse)(D)
    X = jnp.einsum("bij,bjk,bkl->bil", Di, C, Ai)
    return jnp.sqrt(sum(jnp.sum(m * m, axis=(1, 2)) for m in (Ai, Di, X)))


def _inverse(A):
    """``A⁻¹`` (n, n) by Gauss–Jordan elimination with partial pivoting, in plain JAX ops
    (no LAPACK, see :func:`_singular`); a singular ``A`` gives inf/NaN."""
    n = A.shape[-1]
    idx = jnp.arange(n)

    def eliminate(k, M):
        p = jnp.argmax(jnp.where(idx >= k, jnp.abs(M[:, k]), -1.0))  # pivot row
        rk, rp = M[k], M[p]
        M = M.at[p].set(rk).at[k].set(rp)
        row = M[k] / M[k, k]
        return (M - M[:, k][:, None] * row[None, :]).at[k].set(row)

    M = jnp.concatenate([A, jnp.eye(n, dtype=A.dtype)], axis=-1)
    return jax.lax.fori_loop(0, n, eliminate, M)[:, n:]


def _loop_residual(params, model: _Model, xp, xa):
    return jnp.max(jnp.abs(model.loop_residual(params, jnp.concatenate([xp, xa]))))


# ------------------------------------------------------------- fixed-step RK4
def _explicit_rk(params, model, x, xp_guess, t, h, efforts_fn, A, C, deps=()):
    """Stages of an explicit RK scheme at time ``t`` with efforts ``efforts_fn(t, x)``
    (:func:`ctjax.integrators.explicit_rk_stages`; ``deps``: what ``efforts_fn`` reads)."""
    return explicit_rk_stages(_derivative(params, model), lambda c, xs: efforts_fn(t + c * h, xs),
                              x, xp_guess, h, A, C, deps=(params, t, h, deps))


def _rk4_law(params, model, x, xp_guess, t, dt, efforts_fn, deps=()):
    """RK4 step with efforts ``efforts_fn(t, x)`` at each stage; as :func:`rk4_step`."""
    return rk4(_derivative(params, model), _projection(params, model),
               lambda c, xs: efforts_fn(t + c * dt, xs), x, xp_guess, dt,
               deps=(params, t, dt, deps))


def _efforts_row(table_t, feedback):
    """``efforts(t, x, (table_u, fb_args)) -> (6,)``: the table plus the feedback law."""
    def fn(t, x, data):
        table_u, fb_args = data
        u = interpolate_efforts(table_t, table_u, t)
        if feedback is not None:
            u = u + (feedback(t, x) if fb_args is None else feedback(t, x, fb_args))
        return u

    return fn


def _efforts_fn(table_t, table_u, feedback, fb_args):
    fn = _efforts_row(table_t, feedback)
    return lambda t, x: fn(t, x, (table_u, fb_args))


@functools.partial(
    jax.jit, static_argnames=("feedback", "max_steps", "block", "cond_max", "dynamics"))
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
    cond_max: float | None = COND_MAX,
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
      cond_max: ``cond(J_p)`` above which a state counts as singular (None: no check).
      dynamics: ``"fast"`` (:mod:`ctjax.fast`) or ``"reference"`` (:func:`state_derivative`,
        the paper's formulation as written): the same model to round-off (:data:`DYNAMICS`).

    Returns:
      :class:`SimulationResult` with ``max_steps + 1`` rows; rows beyond ``n_steps``
      or after a failure repeat the last state and have ``valid == False``.
    """
    x0 = jnp.asarray(x0, jnp.float64)
    res = _rollout_rows(params, x0[None], jnp.asarray(xp0, jnp.float64)[None], table_t,
                        (table_u, fb_args), (None, None), dt, n_steps, t0, feedback=feedback,
                        max_steps=max_steps, block=block, cond_max=cond_max, dynamics=dynamics)
    return res._replace(**{k: getattr(res, k)[0] for k in res._fields if k != "t"})


def _rollout_rows(params, x0, xp0, table_t, data, data_axes, dt, n_steps, t0, *, feedback,
                  max_steps, block, cond_max, dynamics):
    """:func:`rollout` of a batch of rows: ``x0`` (B, 12), ``xp0`` (B, 18); ``data =
    (table_u, fb_args)`` per row along ``data_axes`` (``None``: shared).  One step of all
    rows at a time (``_Model.rk4_rows``); a row that fails is frozen, the others go on."""
    model = _model(dynamics)
    dt = jnp.asarray(dt, jnp.float64)
    t0 = jnp.asarray(t0, jnp.float64)
    efforts_row = _efforts_row(table_t, feedback)
    deps = (params, x0, table_t, data, dt, t0)
    block = max(1, min(block, max_steps))
    n_blocks = -(-max_steps // block)

    def classify(x_, xp_, ok_):
        return _classify(params, model, x_, xp_, ok_, cond_max)

    def step(carry, k):
        x, xp, status, k_stop = carry
        t = t0 + k * dt
        active = (k < n_steps) & (status == STATUS_OK)

        def advance(_):
            x1, xp1, ok = model.rk4_rows(params, model, x, xp, t, dt, efforts_row, data,
                                         data_axes, deps)
            s = classify(x1, xp1, ok)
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
    sol0 = jax.vmap(lambda a, g: model.forward_kinematics(params, a, g))(x0[:, :6], xp0)
    status0 = classify(x0, sol0.xp, sol0.converged)
    k0 = jnp.zeros(x0.shape[0], dtype=int)
    carry0 = (*carry_init((x0, sol0.xp), deps), status0, k0)
    (_, _, status, k_stop), (X, XP) = jax.lax.scan(run_block, carry0, ks)
    B = x0.shape[0]
    X = jnp.concatenate([x0[None], X.reshape(-1, B, 12)[:max_steps]]).swapaxes(0, 1)
    XP = jnp.concatenate([sol0.xp[None], XP.reshape(-1, B, 18)[:max_steps]]).swapaxes(0, 1)
    rows = jnp.arange(max_steps + 1)
    valid = (rows <= k_stop[:, None]) & (status0 == STATUS_OK)[:, None]
    res = jax.vmap(jax.vmap(lambda xp, x: _loop_residual(params, model, xp, x[:6])))(XP, X)
    t = t0 + rows * dt
    return SimulationResult(t, X, XP, res, valid, status, t0 + k_stop * dt, k_stop)


# ----------------------------------------------------- adaptive Dormand–Prince 5(4)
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


@functools.partial(jax.jit, static_argnames=("feedback", "max_steps", "cond_max", "dynamics"))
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
    cond_max: float | None = COND_MAX,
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
    ``dynamics``: as in :func:`rollout`.

    Returns :class:`SimulationResult`; ``n_steps`` counts accepted steps.
    """
    model = _model(dynamics)
    x0 = jnp.asarray(x0, jnp.float64)
    t_out = jnp.asarray(t_out, jnp.float64)
    efforts_fn = _efforts_fn(table_t, table_u, feedback, fb_args)
    deps = (table_t, table_u, fb_args)
    A, C = jnp.asarray(_DP_A), jnp.asarray(_DP_C)
    b5, b4 = jnp.asarray(_DP_B5), jnp.asarray(_DP_B4)
    h_min = 1e-12 * jnp.maximum(1.0, jnp.max(jnp.abs(t_out)))

    def dp_step(x, xp, t, h):
        K, _, xp_last, ok = _explicit_rk(params, model, x, xp, t, h, efforts_fn, A, C, deps)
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
            s = _classify(params, model, x5[None], xp5[None], ok[None], cond_max)[0]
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

    sol0 = model.forward_kinematics(params, x0[:6], xp0)
    status0 = _classify(params, model, x0[None], sol0.xp[None], sol0.converged[None],
                        cond_max)[0]
    carry0 = (x0, sol0.xp, t_out[0], jnp.asarray(h0, jnp.float64), status0,
              jnp.array(0), jnp.array(0))
    (_, _, t_last, _, status, n_acc, _), (X, XP, reached, _) = jax.lax.scan(
        interval, carry0, t_out[1:])
    X = jnp.concatenate([x0[None], X])
    XP = jnp.concatenate([sol0.xp[None], XP])
    valid = jnp.concatenate([(status0 == STATUS_OK)[None], reached])
    res = jax.vmap(lambda xp, x: _loop_residual(params, model, xp, x[:6]))(XP, X)
    k_last = jnp.sum(valid) - 1
    t_stop = jnp.where(k_last >= 0, t_out[jnp.maximum(k_last, 0)], t_out[0])
    return SimulationResult(t_out, X, XP, res, valid, status, t_stop, n_acc)


# ------------------------------------------------------------- batched front end
def _is_batched_params(params: Params) -> bool:
    return jnp.ndim(params.m_Q) > 0


def _batch_size(*sizes: int | None) -> int:
    sizes_ = {s for s in sizes if s is not None}
    if len(sizes_) > 1:
        raise ValueError(f"batched inputs disagree on the batch size: {sorted(sizes_)}")
    return sizes_.pop() if sizes_ else 0


def _take(tree, idx):
    return jax.tree.map(lambda a: a[idx], tree)


def _pad_to(tree, n):
    """Pad the leading axis to ``n`` rows by repeating the last one (results discarded)."""

    def pad(a):
        extra = n - a.shape[0]
        if extra <= 0:
            return a
        return jnp.concatenate([a, jnp.repeat(a[-1:], extra, axis=0)])

    return jax.tree.map(pad, tree)


@functools.cache
def _batched_fk(params_batched: bool, dynamics: str):
    fk = _model(dynamics).forward_kinematics
    return jax.jit(jax.vmap(lambda p, x: fk(p, x[:6]).xp,
                            in_axes=(0 if params_batched else None, 0)))


@functools.cache
def _batched_rollout(axes: tuple, feedback, max_steps, block, cond_max, dynamics):
    """The batch as one rollout of B rows (every step of all rows at once, the fast path's
    batch layout); a parameter sweep (batched ``Params``) ``vmap``s the one-trajectory
    rollout instead."""
    kw = dict(feedback=feedback, max_steps=max_steps, block=block, cond_max=cond_max,
              dynamics=dynamics)
    if axes[0] is None:
        def rows(params, x0, xp0, table_u, fb_args, table_t, dt, n_steps, t0):
            return _rollout_rows(params, x0, xp0, table_t, (table_u, fb_args), axes[3:], dt,
                                 n_steps, t0, **kw)

        return jax.jit(rows)

    def one(params, x0, xp0, table_u, fb_args, table_t, dt, n_steps, t0):
        return rollout(params, x0, xp0, table_t, table_u, dt, n_steps, fb_args, t0, **kw)

    out_axes = SimulationResult(None, 0, 0, 0, 0, 0, 0, 0)
    return jax.jit(jax.vmap(one, in_axes=(*axes, None, None, None, None), out_axes=out_axes))


def _default_chunk(B: int, n_devices: int) -> int:
    """Rows per call for ``B`` trajectories over ``n_devices``: the batch in equal calls of
    about :data:`ROWS_PER_CALL` rows per device (at least one call; the last call is padded
    by fewer rows than there are calls)."""
    calls = max(1, round(B / (ROWS_PER_CALL * n_devices)))
    return -(-B // calls)


def simulate(
    params: Params,
    efforts: tuple[Any, Any],
    *,
    dt: float,
    duration: float | None = None,
    n_steps: int | None = None,
    x0: jax.Array | None = None,
    xp0: jax.Array | None = None,
    t0: float | None = None,
    feedback: Feedback | None = None,
    feedback_args: Any = None,
    feedback_args_batched: bool = False,
    batch: bool | None = None,
    chunk_size: int | None = None,
    mesh: jax.sharding.Mesh | None = None,
    progress: bool = False,
    max_steps: int | None = None,
    block: int = 32,
    cond_max: float | None = COND_MAX,
    dynamics: str = "fast",
) -> SimulationResult:
    """Fixed-step RK4 simulation, one trajectory or a batch (Eq. 36).

    Args:
      params: ``Params``, or batched ``Params`` (:func:`ctjax.stack_params`, leading
        axis B) for a parameter sweep in one call.
      efforts: ``(table_t (K,), table_u (K, 6) or (B, K, 6))``, efforts
        ``[T1, T2, T3, F1, F2, F3]`` (N·m, N) at times (s), linearly interpolated.
      dt: step (s).  ``duration`` (s) or ``n_steps``: horizon (default: to the last
        row of the table).  ``t0``: start time (default the first row's time).
      x0: initial states (12,) or (B, 12) (default: rest at home with b = 0.35 m);
        ``xp0`` passive coordinates or guesses, (18,) or (B, 18) (default from forward
        kinematics started at the home pose).
      feedback, feedback_args: feedback law added to the efforts (see :func:`rollout`);
        with ``feedback_args_batched`` every leaf of ``feedback_args`` has a leading
        axis B (e.g. a gain sweep), otherwise they are shared by the batch.
      batch: force batching (default: on when any input has a batch axis).
      chunk_size: run the batch in chunks of this many trajectories (one compilation,
        bounded memory), with a progress line on stderr when ``progress``.  Default:
        about :data:`ROWS_PER_CALL` rows per device in each chunk for ``dynamics="fast"``
        (larger calls are slower per trajectory: 1024 rows on one core 72 against 48 µs
        per trajectory-step as 4 × 256), the whole batch at once for the reference.
        The chunks' results are concatenated: peak memory about twice the result's.
      mesh: a 1-D ``jax.sharding.Mesh``: each chunk is split over its devices along the
        batch axis (``NamedSharding``); the batch is padded to a multiple of the mesh.
        (``dynamics="reference"`` warns in a process with several CPU devices: jaxlib's
        batched LAPACK kernels, which the reference calls, can deadlock there.)
      max_steps: static scan length (default ``n_steps``); a larger value lets several
        horizons share one compilation.
      block, cond_max: see :func:`rollout`.
      dynamics: ``"fast"`` (:mod:`ctjax.fast`, the default) or ``"reference"`` (the
        paper's formulation as written; 6× slower for one trajectory, 15× for a batch of
        64): the same model to round-off.

    Returns:
      :class:`SimulationResult` with batch axis B first when batched.
    """
    ensure_x64()
    _model(dynamics)  # a bad name fails here, before any compilation
    table_t = jnp.asarray(efforts[0], jnp.float64)
    table_u = jnp.asarray(efforts[1], jnp.float64)
    if table_t.ndim != 1 or table_t.shape[0] < 1:
        raise ValueError(f"effort table times must have shape (K,), got {table_t.shape}")
    if table_u.shape[-2:] != (table_t.shape[0], 6) or table_u.ndim not in (2, 3):
        raise ValueError(
            f"effort table must have shape ({table_t.shape[0]}, 6) or (B, {table_t.shape[0]}, 6)"
            f" to match its {table_t.shape[0]} times, got {table_u.shape}")
    if table_t.shape[0] > 1 and not bool(jnp.all(jnp.diff(table_t) > 0)):
        k = int(jnp.argmin(jnp.diff(table_t) > 0))
        raise ValueError(f"effort table times must increase strictly; row {k + 1} "
                         f"({float(table_t[k + 1])} s) follows {float(table_t[k])} s")
    if not bool(jnp.all(jnp.isfinite(table_u))):
        raise ValueError("effort table holds non-finite values")
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt must be a positive number of seconds, got {dt}")
    t0 = float(table_t[0]) if t0 is None else float(t0)
    if n_steps is None:
        if duration is None:
            duration = float(table_t[-1]) - t0
        n_steps = int(round(duration / dt))
    if n_steps < 1:
        raise ValueError(f"the horizon must be at least one step (dt = {dt} s), got {n_steps}")
    max_steps = n_steps if max_steps is None else max_steps
    if max_steps < n_steps:
        raise ValueError(f"max_steps ({max_steps}) < n_steps ({n_steps})")

    bp = _is_batched_params(params)
    sizes = [
        params.m_Q.shape[0] if bp else None,
        table_u.shape[0] if table_u.ndim == 3 else None,
        None if x0 is None or jnp.ndim(x0) == 1 else jnp.shape(x0)[0],
        None if xp0 is None or jnp.ndim(xp0) == 1 else jnp.shape(xp0)[0],
    ]
    B = _batch_size(*sizes)
    if batch is None:
        batch = B > 0 or chunk_size is not None or mesh is not None
    if not batch:
        x0_, xp0_ = initial_state(params, x0, xp0, dynamics)
        return rollout(params, x0_, xp0_, table_t, table_u, dt, n_steps, feedback_args, t0,
                       feedback=feedback, max_steps=max_steps, block=block,
                       cond_max=cond_max, dynamics=dynamics)

    if B == 0:
        B = 1
    # Broadcast what is shared; vmap the rest.
    if x0 is None:
        x0 = jnp.concatenate([jnp.zeros(3), jnp.full(3, 0.35), jnp.zeros(6)])
    x0 = jnp.asarray(x0, jnp.float64)
    x0 = jnp.broadcast_to(x0, (B, 12)) if x0.ndim == 1 else x0
    if xp0 is None:
        xp0 = _batched_fk(bp, dynamics)(params, x0)
    xp0 = jnp.asarray(xp0, jnp.float64)
    xp0 = jnp.broadcast_to(xp0, (B, 18)) if xp0.ndim == 1 else xp0
    if feedback_args_batched:
        bad = [jnp.shape(a) for a in jax.tree.leaves(feedback_args)
               if jnp.ndim(a) == 0 or jnp.shape(a)[0] != B]
        if bad:
            raise ValueError(f"feedback_args_batched: every leaf needs a leading axis of "
                             f"{B}; got shapes {bad}")
    axes = (0 if bp else None, 0, 0, 0 if table_u.ndim == 3 else None,
            0 if feedback_args_batched else None)
    fn = _batched_rollout(axes, feedback, max_steps, block, cond_max, dynamics)
    batched_args = [params, x0, xp0, table_u, feedback_args]

    nd = 1 if mesh is None else mesh.devices.size
    if chunk_size is not None:
        chunk = max(1, min(chunk_size, B))
    elif dynamics == "fast":
        chunk = _default_chunk(B, nd)
    else:
        chunk = B
    if dynamics == "reference" and len(jax.devices()) > 1:
        warnings.warn(
            "dynamics='reference' in a process with several CPU devices: its Newton solves "
            "and singularity checks call jaxlib's batched LAPACK kernels, which can then "
            "deadlock (a call that never returns); the default dynamics='fast' calls none",
            RuntimeWarning, stacklevel=2)
    chunk = -(-chunk // nd) * nd  # the mesh splits every chunk evenly
    outs = []
    n_chunks = -(-B // chunk)
    for c in range(n_chunks):
        lo, hi = c * chunk, min((c + 1) * chunk, B)
        args = [_pad_to(_take(a, slice(lo, hi)), chunk) if ax == 0 else a
                for a, ax in zip(batched_args, axes, strict=True)]
        if mesh is not None:
            from jax.sharding import NamedSharding, PartitionSpec

            shard = NamedSharding(mesh, PartitionSpec(mesh.axis_names[0]))
            args = [jax.device_put(a, shard) if ax == 0 else a
                    for a, ax in zip(args, axes, strict=True)]
        out = fn(*args, table_t, dt, n_steps, t0)
        m = hi - lo
        outs.append(jax.tree.map(lambda a, m=m: a[:m], out._replace(t=out.t[None])))
        if progress:
            jax.block_until_ready(outs[-1].x)
            print(f"\rsimulate: chunk {c + 1}/{n_chunks} ({hi}/{B} trajectories)",
                  end="" if c + 1 < n_chunks else "\n", file=sys.stderr, flush=True)
    if len(outs) == 1:
        res = outs[0]
    else:
        res = jax.tree.map(lambda *a: jnp.concatenate(a), *outs)
    return res._replace(t=res.t[0])



# ------------------------------------------- the paper's Fig. 9–12 pipeline (Eq. 42)
class PaperCheck(NamedTuple):
    """Inverse-then-forward check along a paper path (Fig. 9–12).

    ``t`` (T,) s; ``desired_q`` (T, 24) the desired configuration (forward kinematics
    along the path); ``efforts`` (T, 6) virtual-work efforts (Eq. 40) along it;
    ``open_loop`` and ``closed_loop`` :class:`SimulationResult` of the replay without
    and with PD feedback; ``closed_loop_efforts`` (T, 6) the efforts applied in closed
    loop; ``open_loop_error``/``closed_loop_error`` (T,) max-norm actuator error
    ``|Xa_sim − Xa_d|`` (rad or m); ``summary`` a dict of the measured numbers.
    """

    t: jax.Array
    desired_q: jax.Array
    efforts: jax.Array
    open_loop: SimulationResult
    closed_loop: SimulationResult
    closed_loop_efforts: jax.Array
    open_loop_error: jax.Array
    closed_loop_error: jax.Array
    summary: dict


def growth_rate_fit(t, err, lo: float = 1e-10, hi: float = 1e-4):
    """Least-squares fit ``log err ≈ a + λ t`` over the samples with ``lo < err < hi``
    before ``err`` first reaches ``hi`` (below ``lo`` the error is the integrator's
    floor, above ``hi`` the motion is no longer near the desired one).

    Returns ``(λ (1/s), a, (t_first, t_last))``; NaNs when fewer than 3 samples fit.
    """
    t = np.asarray(t)
    err = np.asarray(err)
    above = np.nonzero(~(err < hi))[0]
    end = above[0] if above.size else len(err)
    m = np.zeros(len(err), bool)
    m[:end] = (err[:end] > lo) & (err[:end] < hi)
    if m.sum() < 3:
        return math.nan, math.nan, (math.nan, math.nan)
    lam, a = np.polyfit(t[m], np.log(err[m]), 1)
    return float(lam), float(a), (float(t[m].min()), float(t[m].max()))


def linearised_growth_rates(params: Params, x: jax.Array, xp: jax.Array, u: jax.Array):
    """Largest real part of the eigenvalues of ``∂ẋ/∂x`` (12×12) at states ``x`` (n, 12)
    with closed ``xp`` (n, 18) and efforts ``u`` (n, 6) held fixed (1/s): the local
    exponential growth rate of open-loop deviations (Eq. 36 linearised)."""

    def jac(x_, xp_, u_):
        return jax.jacfwd(lambda z: state_derivative(params, z, u_, xp_)[0])(x_)

    J = np.asarray(jax.jit(jax.vmap(jac))(x, xp, u))
    return np.array([np.max(np.linalg.eigvals(Ji).real) for Ji in J])


def paper_pd_gains(params: Params, omega: float = 30.0, zeta: float = 1.0,
                   q: jax.Array | None = None):
    """PD gains from the reduced inertia, ``Kp = M̃_ii ω²``, ``Kd = 2ζω M̃_ii`` (6,) each:
    a critically damped ``ω`` rad/s loop per actuator, well above the open-loop growth
    rate.  ``M̃`` at the closed configuration ``q`` (24,), by default the home pose of
    :func:`initial_state` (``ctjax.fast.reduced_model_fast``: the reference's to round-off)."""
    if q is None:
        x0, xp0 = initial_state(params)
        q = jnp.concatenate([xp0, x0[:6]])
    m = jnp.diag(_reduced_model_jit(params, q, jnp.zeros(6)).M_tilde)
    return m * omega**2, 2.0 * zeta * omega * m


_reduced_model_jit = jax.jit(fast.reduced_model_fast)


def paper_forward_check(
    params: Params,
    path: str = "eq42",
    *,
    duration: float = 10.0,
    dt: float = 0.002,
    omega: float = 30.0,
    zeta: float = 1.0,
    agreement_tol: float = 1e-3,
    linearised: bool = True,
    progress: bool = False,
    dynamics: str = "fast",
) -> PaperCheck:
    """The paper's inverse-then-forward validation (Fig. 9–12), honestly done.

    1. Efforts by virtual work (Eq. 40) along ``path`` (``ctjax.trajectories``),
       tabulated every ``dt/2`` so that RK4's stage times fall on table rows (the
       linear interpolation then adds no error of its own);
    2. open-loop RK4 replay from the path's initial state: under gravity the mechanism
       is unstable, so round-off grows exponentially; its rate is fitted
       (:func:`growth_rate_fit`) and, with ``linearised``, compared with the largest
       eigenvalue of the linearised dynamics along the path;
    3. closed loop: the same feed-forward plus :func:`pd_feedback` with
       :func:`paper_pd_gains` over the full horizon; the tracking error is reported.

    ``agreement_tol`` (rad or m) defines the open-loop agreement horizon; ``dynamics``
    chooses the simulator's implementation (:data:`DYNAMICS`).
    """
    _model(dynamics)
    from ctjax.inverse_dynamics import inverse_dynamics_path
    from ctjax.trajectories import PATHS, sample

    n = int(round(duration / dt))
    t_fine = np.linspace(0.0, n * dt, 2 * n + 1)
    s = sample(path, t_fine)
    idr = inverse_dynamics_path(params, s.xa, s.xad, s.xadd)
    if not bool(jnp.all(idr.converged)):
        k = int(np.argmin(np.asarray(idr.converged)))
        raise ValueError(f"{path}: the robot does not assemble at t = {t_fine[k]:.4g} s")
    table = (jnp.asarray(t_fine), idr.efforts)
    x0 = jnp.concatenate([s.xa[0], s.xad[0]])
    xp0 = idr.q[0, :18]
    rows = slice(None, None, 2)  # the RK4 grid: every other row of the fine table
    desired_q = idr.q[rows]
    xa_d = s.xa[rows]

    def say(msg):
        if progress:
            print(f"paper check: {msg}", file=sys.stderr, flush=True)

    say(f"open-loop replay, {n} RK4 steps of {dt} s")
    ol = simulate(params, table, dt=dt, n_steps=n, x0=x0, xp0=xp0, dynamics=dynamics)
    e_ol = np.max(np.abs(np.asarray(ol.x[:, :6]) - np.asarray(xa_d)), axis=1)
    e_ol = np.where(np.asarray(ol.valid), e_ol, np.inf)
    Kp, Kd = paper_pd_gains(params, omega, zeta)
    law = pd_feedback(PATHS[path])
    say(f"closed-loop run, omega = {omega} rad/s, zeta = {zeta}")
    cl = simulate(params, table, dt=dt, n_steps=n, x0=x0, xp0=xp0, feedback=law,
                  feedback_args=(Kp, Kd), dynamics=dynamics)
    e_cl_vec = np.abs(np.asarray(cl.x[:, :6]) - np.asarray(xa_d))
    e_cl = e_cl_vec.max(axis=1)
    tt = np.asarray(ol.t)
    u_cl = np.asarray(idr.efforts[rows]) + np.asarray(
        jax.vmap(lambda ti, xi: law(ti, xi, (Kp, Kd)))(cl.t, cl.x))
    lam, a, window = growth_rate_fit(tt, e_ol)
    beyond = np.nonzero(~(e_ol < agreement_tol))[0]
    horizon = float(tt[max(beyond[0] - 1, 0)]) if beyond.size else float(tt[-1])
    summary = {
        "path": path, "duration_s": float(n * dt), "dt_s": dt,
        "growth_rate_per_s": lam, "fit_intercept": a, "fit_window_s": list(window),
        "doubling_time_s": math.log(2) / lam if lam > 0 else math.inf,
        "agreement_tol": agreement_tol, "agreement_horizon_s": horizon,
        "open_loop_status": status_name(ol.status), "open_loop_stop_s": float(ol.t_stop),
        "closed_loop_status": status_name(cl.status),
        "omega_rad_s": omega, "zeta": zeta,
        "Kp": np.asarray(Kp).tolist(), "Kd": np.asarray(Kd).tolist(),
        "gain_units": "Kp: N m/rad (beta), N/m (b); Kd: N m s/rad, N s/m",
        "closed_loop_max_error_rad": float(e_cl_vec[:, :3].max()),
        "closed_loop_max_error_m": float(e_cl_vec[:, 3:].max()),
        "closed_loop_rms_error_rad": float(np.sqrt(np.mean(e_cl_vec[:, :3] ** 2))),
        "closed_loop_rms_error_m": float(np.sqrt(np.mean(e_cl_vec[:, 3:] ** 2))),
        "closed_loop_peak_feedback_effort": np.abs(u_cl - np.asarray(idr.efforts[rows]))
        .max(axis=0).tolist(),
        "max_loop_residual_m": float(max(np.max(np.where(ol.valid, ol.residual, 0)),
                                         np.max(cl.residual))),
    }
    if linearised:
        say("linearised growth rates along the path")
        k = np.arange(0, n + 1, max(1, n // 100))
        rates = linearised_growth_rates(params, jnp.concatenate([xa_d, s.xad[rows]], 1)[k],
                                        desired_q[k, :18], idr.efforts[rows][k])
        summary["linearised_rate_max_per_s"] = float(rates.max())
        summary["linearised_rate_mean_per_s"] = float(rates.mean())
    return PaperCheck(jnp.asarray(tt), desired_q, idr.efforts[rows], ol, cl,
                      jnp.asarray(u_cl), jnp.asarray(e_ol), jnp.asarray(e_cl), summary)


def write_paper_check(check: PaperCheck, folder) -> list:
    """CSV files of Fig. 10 (link angles), 11 (planes Q, P), 12 (efforts) and
    ``summary.json``, written atomically into ``folder``; returns their paths."""
    import json
    from pathlib import Path

    from ctjax.geometry import PASSIVE_NAMES
    from ctjax.io import atomic_path, write_table

    folder = Path(folder)
    t = np.asarray(check.t)
    idx = {name: i for i, name in enumerate(PASSIVE_NAMES)}
    ok = np.asarray(check.open_loop.valid)

    def cols(names):
        out = {"t": t}
        for nme in names:
            i = idx[nme]
            out[f"{nme}_desired"] = np.asarray(check.desired_q)[:, i]
            out[f"{nme}_closed_loop"] = np.asarray(check.closed_loop.xp)[:, i]
            out[f"{nme}_open_loop"] = np.where(ok, np.asarray(check.open_loop.xp)[:, i], np.nan)
        return out

    files = []
    f10 = folder / "fig10_link_angles.csv"
    write_table(f10, cols(["au1", "au2", "au3", "ad1", "ad2", "ad3"]))
    f11 = folder / "fig11_planes.csv"
    write_table(f11, cols(list(PASSIVE_NAMES[:12])))
    eff = {"t": t}
    names = ("T1", "T2", "T3", "F1", "F2", "F3")
    for k, nme in enumerate(names):
        eff[f"{nme}_virtual_work"] = np.asarray(check.efforts)[:, k]
    for k, nme in enumerate(names):
        eff[f"{nme}_closed_loop"] = np.asarray(check.closed_loop_efforts)[:, k]
    eff["open_loop_error"] = np.asarray(check.open_loop_error)
    eff["closed_loop_error"] = np.asarray(check.closed_loop_error)
    f12 = folder / "fig12_efforts.csv"
    write_table(f12, eff)
    fs = folder / "summary.json"
    with atomic_path(fs) as tmp:
        tmp.write_text(json.dumps(check.summary, indent=2) + "\n")
    files += [f10, f11, f12, fs]
    return files
