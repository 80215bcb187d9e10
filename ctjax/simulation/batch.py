"""The batched front end :func:`simulate`: one rollout of B rows over initial states, inputs
and ``Params`` (:func:`ctjax.stack_params`), optionally sharded over devices
(``jax.sharding``) and run in chunks with a progress line on stderr.

:func:`simulate` is a sequence of named steps: check the effort table
(:func:`effort_table`) and the horizon (:func:`horizon`), pick the backend
(:func:`ctjax.backend.backend`), find the batch (:func:`batch_size`), the initial states
(:func:`initial_states`), the chunk plan (:func:`chunk_plan`), run the chunks
(:func:`run_chunks`) and assemble the result.
"""

from __future__ import annotations

import functools
import math
import warnings
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

from ctjax._api import public
from ctjax.backend import Backend, backend
from ctjax.console import progress as progress_bar
from ctjax.params import Params
from ctjax.program_store import stored
from ctjax.runtime import ensure_x64
from ctjax.simulation.adaptive import ATOL, H0, RTOL, rollout_adaptive, rollout_adaptive_rows
from ctjax.simulation.fixed import rollout, rollout_rows
from ctjax.simulation.inputs import Feedback, default_x0, initial_state
from ctjax.simulation.result import SINGULAR_COND, SimulationResult

__all__ = ["simulate", "effort_table", "horizon", "batch_size", "initial_states", "chunk_plan",
           "run_chunks", "default_chunk", "METHODS"]

# The integrators simulate runs: fixed-step RK4 (ctjax.simulation.fixed) and Dormand–Prince
# 5(4) with error control (ctjax.simulation.adaptive).
METHODS = ("rk4", "adaptive")


# ----------------------------------------------------------- validate inputs
def effort_table(efforts: tuple[Any, Any]) -> tuple[np.ndarray, np.ndarray]:
    """``(table_t (K,), table_u (K, 6) or (B, K, 6))`` as float64 NumPy arrays, or
    ``ValueError`` saying what is wrong (shapes, times not strictly increasing, non-finite
    efforts).  Checked on the host: no device program is compiled for it."""
    table_t = np.asarray(efforts[0], np.float64)
    table_u = np.asarray(efforts[1], np.float64)
    if table_t.ndim != 1 or table_t.shape[0] < 1:
        raise ValueError(f"effort table times must have shape (K,), got {table_t.shape}")
    if table_u.shape[-2:] != (table_t.shape[0], 6) or table_u.ndim not in (2, 3):
        raise ValueError(
            f"effort table must have shape ({table_t.shape[0]}, 6) or (B, {table_t.shape[0]}, 6)"
            f" to match its {table_t.shape[0]} times, got {table_u.shape}")
    if table_t.shape[0] > 1 and not np.all(np.diff(table_t) > 0):
        k = int(np.argmin(np.diff(table_t) > 0))
        raise ValueError(f"effort table times must increase strictly; row {k + 1} "
                         f"({float(table_t[k + 1])} s) follows {float(table_t[k])} s")
    if not np.all(np.isfinite(table_u)):
        raise ValueError("effort table holds non-finite values")
    return table_t, table_u


def size_class(n: int, least: int = 16) -> int:
    """The smallest of ``least·2^k`` and ``1.5·least·2^k`` (k ≥ 0) that is at least ``n``.

    Horizons and effort tables run padded to their size class, so inputs of nearby sizes share
    one compiled program (at most a third of the rows padded)."""
    size = least
    while size < n:
        size = size * 3 // 2 if size & (size - 1) == 0 else size * 4 // 3
    return size


def pad_table(table_t, table_u, rows: int):
    """The effort table (NumPy arrays) padded to ``rows`` rows: times past the end, each one
    table span (at least 1 s) after the last, with the last row's efforts.  Linear
    interpolation clamps beyond the last time, so every interpolated value is unchanged."""
    extra = rows - table_t.shape[0]
    if extra <= 0:
        return table_t, table_u
    span = max(table_t[-1] - table_t[0], 1.0)
    t_pad = table_t[-1] + span * np.arange(1, extra + 1)
    u_pad = np.broadcast_to(table_u[..., -1:, :], (*table_u.shape[:-2], extra, 6))
    return np.concatenate([table_t, t_pad]), np.concatenate([table_u, u_pad], axis=-2)


def trim_rows(res: SimulationResult, rows: int) -> SimulationResult:
    """The result's first ``rows`` output rows (those of the requested horizon), cut on the
    host (a device slice would compile a program per shape)."""
    def cut(a, axis):
        return jnp.asarray(np.asarray(a)[(Ellipsis, slice(rows)) + (slice(None),) * axis])

    return res._replace(t=cut(res.t, 0), x=cut(res.x, 1), xp=cut(res.xp, 1),
                        residual=cut(res.residual, 0), valid=cut(res.valid, 0))


def horizon(table_t, dt, duration, n_steps, t0, max_steps) -> tuple[float, int, int]:
    """``(t0 (s), n_steps, max_steps)`` from the user's horizon options (``simulate``)."""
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
    return t0, n_steps, max_steps


def _is_batched_params(params: Params) -> bool:
    return jnp.ndim(params.m_Q) > 0


def batch_size(params, table_u, x0, xp0) -> int:
    """The batch size B the inputs agree on (0: none is batched), or ``ValueError``."""
    sizes = {
        params.m_Q.shape[0] if _is_batched_params(params) else None,
        table_u.shape[0] if table_u.ndim == 3 else None,
        None if x0 is None or jnp.ndim(x0) == 1 else jnp.shape(x0)[0],
        None if xp0 is None or jnp.ndim(xp0) == 1 else jnp.shape(xp0)[0],
    } - {None}
    if len(sizes) > 1:
        raise ValueError(f"batched inputs disagree on the batch size: {sorted(sizes)}")
    return sizes.pop() if sizes else 0


# ------------------------------------------------------------- initial state
def initial_states(params, be: Backend, B: int, x0, xp0) -> tuple[jax.Array, jax.Array]:
    """Initial states (B, 12) and passive coordinates (B, 18): what is shared is
    broadcast; missing passive coordinates come from forward kinematics."""
    x0 = default_x0() if x0 is None else x0
    x0 = jnp.asarray(x0, jnp.float64)
    x0 = jnp.broadcast_to(x0, (B, 12)) if x0.ndim == 1 else x0
    if xp0 is None:
        xp0 = _batched_fk(_is_batched_params(params), be.name)(params, x0)
    xp0 = jnp.asarray(xp0, jnp.float64)
    xp0 = jnp.broadcast_to(xp0, (B, 18)) if xp0.ndim == 1 else xp0
    return x0, xp0


@functools.cache
def _batched_fk(params_batched: bool, dynamics: str):
    fk = backend(dynamics).forward_kinematics
    return stored(jax.vmap(lambda p, x: fk(p, x[:6]).xp, in_axes=(0 if params_batched else None, 0)),
                  name="initial_fk", key=(params_batched, dynamics))


# ----------------------------------------------------------------- chunk plan
class ChunkPlan(NamedTuple):
    """``chunk`` rows per call (a multiple of the mesh's devices), ``n_chunks`` calls."""

    chunk: int
    n_chunks: int


def default_chunk(B: int, n_devices: int, rows_per_call: int) -> int:
    """Rows per call for ``B`` trajectories over ``n_devices``: the batch in equal calls of
    about ``rows_per_call`` rows per device (at least one call; the last call is padded
    by fewer rows than there are calls)."""
    calls = max(1, round(B / (rows_per_call * n_devices)))
    return -(-B // calls)


def chunk_plan(be: Backend, B: int, chunk_size: int | None, n_devices: int) -> ChunkPlan:
    """The chunks: ``chunk_size`` if given, else the backend's ``rows_per_call`` per device
    (the whole batch when it has none), rounded up to a multiple of ``n_devices``."""
    if chunk_size is not None:
        chunk = max(1, min(chunk_size, B))
    elif be.rows_per_call is not None:
        chunk = default_chunk(B, n_devices, be.rows_per_call)
    else:
        chunk = B
    chunk = -(-chunk // n_devices) * n_devices  # the mesh splits every chunk evenly
    return ChunkPlan(chunk, -(-B // chunk))


# ----------------------------------------------------------------- run chunks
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
def _single_rollout(feedback, max_steps, block, cond_max, dynamics):
    """One trajectory: :func:`~ctjax.simulation.fixed.rollout` with these options."""
    def one(params, x0, xp0, table_t, table_u, dt, n_steps, fb_args, t0):
        return rollout(params, x0, xp0, table_t, table_u, dt, n_steps, fb_args, t0, feedback=feedback,
                       max_steps=max_steps, block=block, cond_max=cond_max, dynamics=dynamics)

    # a feedback law's closure has no stable key: then the plain jit
    return stored(one, name="rollout_one", key=(feedback, max_steps, block, cond_max, dynamics))


@functools.cache
def _batched_rollout(axes: tuple, feedback, max_steps, block, cond_max, dynamics):
    """The batch as one rollout of B rows (every step of all rows at once, the fast path's
    batch layout), with one shared robot or one per row (batched ``Params``, a parameter
    sweep)."""
    kw = dict(feedback=feedback, max_steps=max_steps, block=block, cond_max=cond_max,
              dynamics=dynamics, params_axis=axes[0])
    key = (axes, feedback, max_steps, block, cond_max, dynamics)  # a feedback law's closure: plain jit

    def rows(params, x0, xp0, table_u, fb_args, table_t, dt, n_steps, t0):
        return rollout_rows(params, x0, xp0, table_t, (table_u, fb_args), axes[3:], dt,
                            n_steps, t0, **kw)

    return stored(rows, name="rollout" if axes[0] is None else "rollout_params", key=key)


@functools.cache
def _single_adaptive(feedback, step_budget, cond_max, dynamics):
    """One trajectory: :func:`~ctjax.simulation.adaptive.rollout_adaptive` with these options."""
    def one(params, x0, xp0, table_t, table_u, t_out, rtol, atol, h0, fb_args):
        return rollout_adaptive(params, x0, xp0, table_t, table_u, t_out, rtol, atol, fb_args, h0,
                                feedback=feedback, max_steps=step_budget, cond_max=cond_max,
                                dynamics=dynamics)

    return stored(one, name="adaptive_one", key=(feedback, step_budget, cond_max, dynamics))


@functools.cache
def _batched_adaptive(axes: tuple, feedback, step_budget, cond_max, dynamics):
    """The batch as one adaptive rollout of B rows, each with its own time and step
    (:func:`~ctjax.simulation.adaptive.rollout_adaptive_rows`)."""
    kw = dict(feedback=feedback, max_steps=step_budget, cond_max=cond_max, dynamics=dynamics,
              params_axis=axes[0])

    def rows(params, x0, xp0, table_u, fb_args, table_t, t_out, rtol, atol, h0):
        return rollout_adaptive_rows(params, x0, xp0, table_t, (table_u, fb_args), axes[3:], t_out,
                                     rtol, atol, h0, **kw)

    return stored(rows, name="adaptive_rows", key=(axes, feedback, step_budget, cond_max, dynamics))


def output_times(t0: float, dt: float, n_steps: int, rows: int) -> jax.Array:
    """The adaptive integrator's output times ``t0 + k dt`` (k = 0 … n_steps), padded to
    ``rows`` by repeating the last: intervals of length zero, which take no step."""
    t = t0 + dt * np.arange(n_steps + 1)
    return jnp.asarray(np.concatenate([t, np.full(rows - t.shape[0], t[-1])]))


def _check_tolerances(rtol, atol, step_budget) -> None:
    for name, v in (("rtol", rtol), ("atol", atol)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not (
                math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a positive number, got {v!r}")
    if isinstance(step_budget, bool) or not isinstance(step_budget, (int, np.integer)) or step_budget < 1:
        raise ValueError(f"step_budget must be a positive whole number of steps, got {step_budget!r}")


@functools.cache
def _split_rows(fn, mesh, axes: tuple, n_shared: int):
    """``fn`` (a stored rows program: every output row depends on its input row only, the
    result's ``t`` on the shared arguments only) as one ``shard_map`` over ``mesh``'s axis:
    each device runs its rows' loop alone.  The one program sharded by propagation made
    every step of every device wait on the others (the loop's condition, "any row still
    running", reduces over the batch)."""
    rows, same = PartitionSpec(mesh.axis_names[0]), PartitionSpec()
    in_specs = tuple(rows if ax == 0 else same for ax in axes) + (same,) * n_shared
    out_specs = SimulationResult(*(same if name == "t" else rows for name in SimulationResult._fields))
    # check_vma=False: the rows' loops hold arrays made inside (their statuses) beside the
    # device's rows; no collective runs, so per-device values are all there is to check
    return jax.jit(jax.shard_map(fn.__wrapped__, mesh=mesh, in_specs=in_specs, out_specs=out_specs,
                                 check_vma=False))


def run_chunks(fn, plan: ChunkPlan, B: int, batched_args: list, axes: tuple, shared: tuple,
               mesh=None, progress_on: bool = False) -> list[SimulationResult]:
    """Call ``fn(*batched_args_chunk, *shared)`` on each chunk of rows (padded to the
    chunk; with ``mesh``, its rows split over the mesh's devices, :func:`_split_rows`);
    returns the chunks' results, trimmed to their rows."""
    if mesh is not None:
        fn = _split_rows(fn, mesh, tuple(axes), len(shared))
        shard = NamedSharding(mesh, PartitionSpec(mesh.axis_names[0]))
    outs = []
    bar = progress_bar(plan.n_chunks, f"simulate ({B} trajectories)", "chunks", enabled=progress_on)
    for c in range(plan.n_chunks):
        lo, hi = c * plan.chunk, min((c + 1) * plan.chunk, B)
        args = [_pad_to(_take(a, slice(lo, hi)), plan.chunk) if ax == 0 else a
                for a, ax in zip(batched_args, axes, strict=True)]
        if mesh is not None:
            args = [jax.device_put(a, shard) if ax == 0 else a
                    for a, ax in zip(args, axes, strict=True)]
        out = fn(*args, *shared)
        m = hi - lo
        outs.append(jax.tree.map(lambda a, m=m: a[:m], out._replace(t=out.t[None])))
        if progress_on:
            jax.block_until_ready(outs[-1].x)
            bar.update(1)
    bar.close()
    return outs


# ------------------------------------------------------------ assemble result
def _assemble(outs: list[SimulationResult]) -> SimulationResult:
    res = outs[0] if len(outs) == 1 else jax.tree.map(lambda *a: jnp.concatenate(a), *outs)
    return res._replace(t=res.t[0])


@public(jit=False)  # Python-level batching and chunking around the jitted rollouts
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
    cond_max: float | None = SINGULAR_COND,
    dynamics: str = "fast",
    method: str = "rk4",
    rtol: float = RTOL,
    atol: float = ATOL,
    step_budget: int = 100_000,
) -> SimulationResult:
    """Simulation of the reduced model (Eq. 36), one trajectory or a batch: fixed-step RK4
    (``method="rk4"``, the default) or Dormand–Prince 5(4) with error control
    (``method="adaptive"``).

    Args:
      params: ``Params``, or batched ``Params`` (:func:`ctjax.stack_params`, leading
        axis B) for a parameter sweep in one call.
      efforts: ``(table_t (K,), table_u (K, 6) or (B, K, 6))``, efforts
        ``[T1, T2, T3, F1, F2, F3]`` (N·m, N) at times (s), linearly interpolated.
      dt: step (s); with ``method="adaptive"`` the interval between output rows, each
        reached exactly.  ``duration`` (s) or ``n_steps``: horizon (default: to the last
        row of the table).  ``t0``: start time (default the first row's time).
      x0: initial states (12,) or (B, 12) (default: rest at home with b = 0.35 m);
        ``xp0`` passive coordinates or guesses, (18,) or (B, 18) (default from forward
        kinematics started at the home pose).
      feedback, feedback_args: feedback law added to the efforts (see :func:`ctjax.rollout`);
        with ``feedback_args_batched`` every leaf of ``feedback_args`` has a leading
        axis B (e.g. a gain sweep), otherwise they are shared by the batch.
      batch: force batching (default: on when any input has a batch axis).
      chunk_size: run the batch in chunks of this many trajectories (one compilation,
        bounded memory), with a progress line on stderr when ``progress``.  Default:
        about :data:`ctjax.simulation.ROWS_PER_CALL` rows per device in each chunk for
        ``dynamics="fast"`` (larger calls are slower per trajectory: 1024 rows on one
        core 72 against 48 µs per trajectory-step as 4 × 256), the whole batch at once
        for the reference.  The chunks' results are concatenated: peak memory about
        twice the result's.
      mesh: a 1-D ``jax.sharding.Mesh``: each chunk is split over its devices along the
        batch axis (``NamedSharding``), each device running its rows' loop alone
        (``shard_map``); the batch is padded to a multiple of the mesh.
        (``dynamics="reference"`` warns in a process with several CPU devices: jaxlib's
        batched LAPACK kernels, which the reference calls, can deadlock there.)
      max_steps: static scan length; the output then has ``max_steps + 1`` rows.  By
        default the scan runs to the horizon's size class (:func:`size_class`: a power of
        two times 16, or 1.5 times one) and the output is trimmed to ``n_steps + 1`` rows, so
        horizons and effort tables of nearby lengths share one compiled program.
      block, cond_max: see :func:`ctjax.rollout` (``cond_max`` default
        :data:`~ctjax.simulation.SINGULAR_COND`).
      dynamics: ``"fast"`` (:mod:`ctjax.fast`, the default) or ``"reference"`` (the
        paper's formulation as written; 6× slower for one trajectory, 15× for a batch of
        64): the same model to round-off (:func:`ctjax.backend.backend`).
      method: ``"rk4"`` or ``"adaptive"``: :func:`ctjax.rollout_adaptive`'s integrator, the
        local error of each step kept below ``atol + rtol·|x|`` (rms over the 12 states;
        ``rtol`` relative, ``atol`` in the states' units, m, rad, m/s, rad/s), each row of a
        batch with its own steps, all rows stepped together in the fast path's batch layout
        (about 2.5 times less time per trajectory than ``vmap`` of one).  At most
        ``step_budget`` steps (accepted and rejected) per trajectory, else
        ``STATUS_STEP_BUDGET``.  Forward-mode only (a ``while_loop``: no ``jax.grad``);
        ``max_steps`` and ``block`` are RK4's.

    Returns:
      :class:`SimulationResult` with batch axis B first when batched.
    """
    ensure_x64()
    be = backend(dynamics)  # a bad name fails here, before any compilation
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    adaptive = method == "adaptive"
    if adaptive:
        _check_tolerances(rtol, atol, step_budget)
        if max_steps is not None:
            raise ValueError("max_steps sets the length of RK4's scan; method='adaptive' bounds "
                             "its steps with step_budget")
    table_t, table_u = effort_table(efforts)
    fixed_length = max_steps is not None
    t0, n_steps, max_steps = horizon(table_t, dt, duration, n_steps, t0, max_steps)
    B = batch_size(params, table_u, x0, xp0)
    if batch is None:
        batch = B > 0 or chunk_size is not None or mesh is not None
    # one program per size class of horizon and table, not per length (results trimmed)
    table_t, table_u = pad_table(table_t, table_u, size_class(table_t.shape[0]))
    if not fixed_length:
        max_steps = size_class(n_steps)
    done = (lambda r: r) if fixed_length else (lambda r: trim_rows(r, n_steps + 1))
    if adaptive:
        # rtol, atol and the first step, traced: another tolerance is the same program
        tol = tuple(jnp.asarray(v, jnp.float64) for v in (rtol, atol, min(dt, H0)))
        t_out = output_times(t0, dt, n_steps, max_steps + 1)
    if not batch:
        x0_, xp0_ = initial_state(params, x0, xp0, dynamics)
        if adaptive:
            one = _single_adaptive(feedback, step_budget, cond_max, dynamics)
            return done(one(params, x0_, xp0_, table_t, table_u, t_out, *tol, feedback_args))
        one = _single_rollout(feedback, max_steps, block, cond_max, dynamics)
        return done(one(params, x0_, xp0_, table_t, table_u, dt, n_steps, feedback_args, t0))

    B = max(B, 1)
    x0, xp0 = initial_states(params, be, B, x0, xp0)
    if feedback_args_batched:
        bad = [jnp.shape(a) for a in jax.tree.leaves(feedback_args)
               if jnp.ndim(a) == 0 or jnp.shape(a)[0] != B]
        if bad:
            raise ValueError(f"feedback_args_batched: every leaf needs a leading axis of "
                             f"{B}; got shapes {bad}")
    axes = (0 if _is_batched_params(params) else None, 0, 0, 0 if table_u.ndim == 3 else None,
            0 if feedback_args_batched else None)
    if adaptive:
        fn = _batched_adaptive(axes, feedback, step_budget, cond_max, dynamics)
        shared = (table_t, t_out, *tol)
    else:
        fn = _batched_rollout(axes, feedback, max_steps, block, cond_max, dynamics)
        shared = (table_t, dt, n_steps, t0)
    plan = chunk_plan(be, B, chunk_size, 1 if mesh is None else mesh.devices.size)
    if be.batched_lapack and len(jax.devices()) > 1:
        warnings.warn(
            f"dynamics={dynamics!r} in a process with several CPU devices: its Newton solves "
            "and singularity checks call jaxlib's batched LAPACK kernels, which can then "
            "deadlock (a call that never returns); the default dynamics='fast' calls none",
            RuntimeWarning, stacklevel=2)
    outs = run_chunks(fn, plan, B, [params, x0, xp0, table_u, feedback_args], axes, shared,
                      mesh=mesh, progress_on=progress)
    return done(_assemble(outs))
