"""Direct multiple shooting of the minimum-effort problem: the decision vector, the
segments ``Φ`` and their Jacobians, the continuity residuals and the limit rows.

The decision vector ``z`` holds the node efforts ``u_0 … u_N`` (6 each, node-major) and
the interior node states ``x_1 … x_{N-1}`` (12 each); ``x_0`` (start) and
``x_N = [Xa_goal, 0]`` are fixed.  Segment ``k`` integrates ``steps_per_interval`` RK4 steps
from ``x_k`` with efforts linear from ``u_k`` to ``u_{k+1}``; the continuity residual is
``c_k = Φ(x_k, u_k, u_{k+1}) − x_{k+1}``.  Every model evaluation goes through the backend
named by ``dynamics`` (:func:`ctjax.backend.backend`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ctjax.backend import backend
from ctjax.optimize.problem import TrajOptProblem
from ctjax.params import Params

__all__ = ["segment_rollout", "continuity", "single_shooting_rollout", "split_segments", "on_first_device",
           "SEGMENT_AXIS"]


class Index(NamedTuple):
    """Sizes of the decision vector: ``nu`` efforts, ``nx`` interior node states, ``nz``."""

    nu: int
    nx: int
    nz: int


def index(problem: TrajOptProblem) -> Index:
    n = problem.n_intervals
    nu = (n + 1) * 6
    nx = (n - 1) * 12
    return Index(nu, nx, nu + nx)


def unpack(problem: TrajOptProblem, z):
    """``(efforts (N+1, 6), interior node states (N-1, 12))`` from ``z``."""
    ix = index(problem)
    return z[:ix.nu].reshape(-1, 6), z[ix.nu:].reshape(-1, 12)


def node_states(problem, x_start, x_goal, X_inner):
    """All node states (N+1, 12): the start, the interior ones, the goal at rest."""
    return jnp.concatenate([x_start[None], X_inner, x_goal[None]], axis=0)


def substep_efforts(ua, ub, j, m):
    """Efforts at the start and end of RK4 step ``j`` of ``m`` in an interval whose efforts
    go linearly from ``ua`` to ``ub``."""
    a, b = j / m, (j + 1) / m
    return ua + a * (ub - ua), ua + b * (ub - ua)


def segment_rollout(params: Params, problem: TrajOptProblem, x0, xp0, u0, u1, dynamics: str = "fast"):
    """Φ: integrate one control interval from ``x0`` (12,) with efforts linear from ``u0``
    to ``u1`` (6,): ``steps_per_interval`` RK4 steps of the backend ``dynamics``.  ``xp0``
    (18,) warm-starts forward kinematics (it does not change the result).  Returns
    ``(x_end (12,), xp_end (18,), ok ())``; one row of :func:`segments`."""
    xe, xpe, ok = segments(params, problem, x0[None], xp0[None], u0[None], u1[None], dynamics)
    return xe[0], xpe[0], ok[0]


def segments(params, problem, X0, XP0, Ua, Ub, dynamics):
    """Φ for all segments at once: ``X0`` (N, 12), ``XP0`` (N, 18), ``Ua, Ub`` (N, 6) the
    efforts at each segment's ends.  Returns ``(x_end (N, 12), xp_end (N, 18), ok (N,))``.

    The backend's ``rk4_interval_batch``, the segments as its batch: the RK4 steps of an
    interval as one loop of slope evaluations whose first stage is the previous step's
    loop-closure projection (:func:`ctjax.integrators.rk4_steps`), so the program holds one
    copy of the dynamics.
    """
    return backend(dynamics).rk4_interval_batch(params, X0, XP0, Ua, Ub, problem.dt,
                                                problem.steps_per_interval)


# The mesh axis over which a solver with SolverOptions(devices > 1) splits its segments.
SEGMENT_AXIS = "segments"


def split_segments(fn, devices: int, *arrays):
    """``fn(*arrays)`` for a function whose rows are independent (row ``i`` of every output
    depends on row ``i`` of the inputs only), its rows split over ``devices`` devices: inside
    a ``shard_map`` over the mesh axis :data:`SEGMENT_AXIS` (the solver's, with
    ``SolverOptions(devices > 1)``) where every device holds all the rows, each device
    evaluates its share (the inputs padded with copies of their last row to a multiple of
    ``devices``) and the shares are gathered, so that every device again holds all the
    rows.  ``fn(*arrays)`` when ``devices == 1``."""
    if devices == 1:
        return fn(*arrays)
    n = arrays[0].shape[0]
    share = -(-n // devices)
    pad = share * devices - n
    i = jax.lax.axis_index(SEGMENT_AXIS)
    mine = [jax.lax.dynamic_slice_in_dim(jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)]) if pad else a,
                                         i * share, share, 0) for a in arrays]
    return jax.tree.map(lambda o: jax.lax.all_gather(o, SEGMENT_AXIS, tiled=True)[:n], fn(*mine))


def on_first_device(fn, devices: int):
    """``fn()`` (a pytree of arrays) computed on the first device of the solver's mesh only and
    summed over :data:`SEGMENT_AXIS` (zeros elsewhere), so that every device holds it; ``fn()``
    when ``devices == 1``.  For the dense factorisations of a step: the same factorisation
    on every device at once left the full problem's two-device solve no faster than one
    device's (the copies compete for the cores), one copy made it about 1.3× faster
    (``docs/optimisation.md``)."""
    if devices == 1:
        return fn()
    first = jax.lax.axis_index(SEGMENT_AXIS) == 0
    zeros = lambda: jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), jax.eval_shape(fn))  # noqa: E731
    return jax.lax.psum(jax.lax.cond(first, fn, zeros), SEGMENT_AXIS)


def segments_jacobian(params, problem, X0, XP0, Ua, Ub, dynamics, devices: int = 1):
    """:func:`segments` and ``∂Φ/∂(x_k, u_k, u_{k+1})`` (N, 12, 24): the backend's
    ``rk4_interval_jacobian_batch`` (on the fast path the RK4 steps' variational equations).
    ``devices``: the segments split over that many devices (:func:`split_segments`)."""
    be = backend(dynamics)
    return split_segments(
        lambda *a: be.rk4_interval_jacobian_batch(params, *a, problem.dt, problem.steps_per_interval),
        devices, X0, XP0, Ua, Ub)


def continuity(params, problem, x_start, x_goal, efforts, X_inner, XP, dynamics="fast"):
    """Continuity residuals ``c`` (N, 12), the segments' end passives (N, 18) and ok ()."""
    X = node_states(problem, x_start, x_goal, X_inner)
    xe, xpe, ok = segments(params, problem, X[:-1], XP, efforts[:-1], efforts[1:], dynamics)
    return xe - X[1:], xpe, jnp.all(ok)


def assemble_C(problem, Jac):
    """Dense ``∂c/∂z`` (12N, nz) from the segment Jacobians ``Jac`` (N, 12, 24)."""
    n = problem.n_intervals
    ix = index(problem)
    C = jnp.zeros((n, 12, ix.nz))
    k = np.arange(n)
    ucol = np.arange(6)
    # ∂c_k/∂u_k and ∂c_k/∂u_{k+1}
    C = C.at[k[:, None, None], np.arange(12)[None, :, None],
             (6 * k[:, None, None] + ucol[None, None, :])].set(Jac[:, :, 12:18])
    C = C.at[k[:, None, None], np.arange(12)[None, :, None],
             (6 * (k[:, None, None] + 1) + ucol[None, None, :])].set(Jac[:, :, 18:24])
    # ∂c_k/∂x_k for k >= 1 (x_0 is fixed): column block of interior node k-1
    kk = np.arange(1, n)
    xcol = ix.nu + 12 * (kk[:, None, None] - 1) + np.arange(12)[None, None, :]
    C = C.at[kk[:, None, None], np.arange(12)[None, :, None], xcol].set(Jac[1:, :, :12])
    # ∂c_k/∂x_{k+1} = -I for k+1 <= n-1 (x_n is fixed)
    kk = np.arange(0, n - 1)
    r = np.arange(12)
    C = C.at[kk[:, None], r[None, :], ix.nu + 12 * kk[:, None] + r[None, :]].set(-1.0)
    return C.reshape(12 * n, ix.nz)


def limits_matrix(params, problem):
    """``g(z) = G z − h ≤ 0`` for the interior node states: (4·3·(N−1), nz) and (…,)."""
    n = problem.n_intervals
    ix = index(problem)
    b_min, b_max, beta_max = problem.limits(params)
    rows, cols, sgn, rhs = [], [], [], []
    r = 0
    for k in range(n - 1):
        base = ix.nu + 12 * k
        for i in range(3):  # beta_i <= beta_max, -beta_i <= beta_max
            for s, kind in ((1.0, 0), (-1.0, 0)):
                rows.append(r)
                cols.append(base + i)
                sgn.append(s)
                rhs.append(kind)
                r += 1
        for i in range(3):  # b_i <= b_max, -b_i <= -b_min
            for s, kind in ((1.0, 1), (-1.0, 2)):
                rows.append(r)
                cols.append(base + 3 + i)
                sgn.append(s)
                rhs.append(kind)
                r += 1
    G = np.zeros((r, ix.nz))
    G[rows, cols] = sgn
    kinds = np.array(rhs)
    h = jnp.where(kinds == 0, beta_max, jnp.where(kinds == 1, b_max, -b_min))
    return jnp.asarray(G), h


def linearize(params, problem, x_start, x_goal, z, xp, dynamics="fast", devices: int = 1):
    """Continuity ``c`` (12N,), its Jacobian ``C`` (12N, nz), ok (), next warm starts,
    and the segment Jacobians (N, 12, 24) ``C`` is assembled from; the segments split over
    ``devices`` devices."""
    U, Xi = unpack(problem, z)
    X = node_states(problem, x_start, x_goal, Xi)
    xe, xpe, ok, Jac = segments_jacobian(params, problem, X[:-1], xp, U[:-1], U[1:], dynamics, devices)
    c = (xe - X[1:]).reshape(-1)
    return c, assemble_C(problem, Jac), ok.all(), next_warm_starts(xp, xpe), Jac


def next_warm_starts(xp, xpe):
    """Passive warm starts (N, 18) for the segment starts: the solution reached at each
    segment's end ``xpe`` is the guess for the following one's start (it does not change
    the answer); the first segment keeps its own."""
    return jnp.concatenate([xp[:1], xpe[:-1]], axis=0)


def single_shooting_rollout(params: Params, problem: TrajOptProblem, x_start, efforts, xp_start=None,
                            dynamics: str = "fast"):
    """Single-shooting simulation of the whole horizon, every RK4 step of the backend
    ``dynamics``, from ``x_start`` (12,) under node efforts (N+1, 6).

    Returns ``(X (N·m + 1, 12), XP (N·m + 1, 18), ok ())``: states and passive
    coordinates at ``t = 0, dt, …, T``.
    """
    be = backend(dynamics)
    if xp_start is None:
        xp_start = be.forward_kinematics(params, x_start[:6], None).xp
    m = problem.steps_per_interval

    def seg(carry, uu):
        def step(c, j):
            x, xp, ok = c
            x, xp, ok1 = be.rk4_step(params, x, xp, *substep_efforts(uu[0], uu[1], j, m),
                                     problem.dt)
            return (x, xp, ok & ok1), (x, xp)

        return jax.lax.scan(step, carry, jnp.arange(m))

    pairs = jnp.stack([efforts[:-1], efforts[1:]], axis=1)
    (_, _, ok), (xs, xps) = jax.lax.scan(seg, (x_start, xp_start, jnp.array(True)), pairs)
    X = jnp.concatenate([x_start[None], xs.reshape(-1, 12)])
    XP = jnp.concatenate([xp_start[None], xps.reshape(-1, 18)])
    return X, XP, ok
