"""Building blocks of the fast path: tuple vectors, small unrolled solves, fusion barriers,
the batch layout.

A vector (V3) is a tuple ``(x, y, z)`` of arrays of one broadcastable shape (``(B,)`` for a
body, ``(3, B)`` for the three legs: the batch is the last axis); a rotation is the tuple of
its three columns.  Small linear systems are lists of rows of such arrays, solved by
unrolled element-wise code (no LAPACK call), so a batch is vectorised end to end.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jax import lax


# ------------------------------------------------------- tuple-vector algebra
def _add(*vs):
    return tuple(sum(c) for c in zip(*vs, strict=True))


def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _mul(s, v):
    return (s * v[0], s * v[1], s * v[2])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _rot(R, v):
    """``R v`` for R given by its columns."""
    return _add(_mul(v[0], R[0]), _mul(v[1], R[1]), _mul(v[2], R[2]))


def _rot_t(R, v):
    """``Rᵀ v``: the components of world ``v`` in R's axes."""
    return (_dot(R[0], v), _dot(R[1], v), _dot(R[2], v))


def _v3(x):
    return (x[0], x[1], x[2])


def _sincos(*angles):
    """``(cos a, sin a)`` of each angle array, computed once, behind one fusion barrier
    (XLA:CPU would otherwise recompute them, one ``libm`` call per element, in every consumer)."""
    return _barrier(tuple((jnp.cos(a), jnp.sin(a)) for a in angles))


# ---------------------------------------------------------- small dense solves
def _factor_small(K):
    """Factor a small square matrix ``K`` (a list of rows of arrays) for solves with ``K``
    and ``Kᵀ``: ``(K, d, L)`` with ``L Lᵀ = D Kᵀ K D``, ``D = diag(d)`` scaling every column
    of ``K`` to unit length (Cholesky of the equilibrated normal matrix).

    No pivoting (no data-dependent row swaps), at the price of accuracy ``cond(K D)²·ε``:
    the constraint wrenches here are well conditioned over the workspace after the column
    scaling.  Everything stays element-wise over the batch.

    ``d`` and ``L`` carry no derivatives: :func:`_solve` and :func:`_solve_t`
    differentiate through ``K`` alone (``d(K⁻¹b) = K⁻¹(db − dK K⁻¹b)``), so autodiff
    never linearises the factorisation.
    """
    n = len(K)
    Ks = lax.stop_gradient(K)
    G = [[None] * n for _ in range(n)]
    for i in range(n):
        for j in range(i, n):
            G[i][j] = G[j][i] = sum(Ks[r][i] * Ks[r][j] for r in range(n))
    d = [lax.rsqrt(G[i][i]) for i in range(n)]
    return K, d, _cholesky([[d[i] * G[i][j] * d[j] for j in range(n)] for i in range(n)])


def _solve_raw(fac, b):
    K, d, L = fac
    n = len(K)
    y = _cholesky_apply(L, [d[i] * sum(K[r][i] * b[r] for r in range(n)) for i in range(n)])
    return [d[i] * y[i] for i in range(n)]


def _solve_t_raw(fac, b):
    K, d, L = fac
    n = len(K)
    y = _cholesky_apply(L, [d[i] * b[i] for i in range(n)])
    return [sum(K[r][j] * (d[j] * y[j]) for j in range(n)) for r in range(n)]


@partial(jax.custom_jvp, nondiff_argnums=(0,))
def _lin_solve(transpose, fac, b):
    return (_solve_t_raw if transpose else _solve_raw)(fac, b)


@_lin_solve.defjvp
def _lin_solve_jvp(transpose, primals, tangents):
    # d(K⁻¹b) = K⁻¹(db − dK x), d(K⁻ᵀb) = K⁻ᵀ(db − dKᵀ x): the same factor, none linearised
    (fac, b), (dfac, db) = primals, tangents
    raw = _solve_t_raw if transpose else _solve_raw
    x = raw(fac, b)
    n, dK = len(b), dfac[0]
    dKx = [sum((dK[c][r] if transpose else dK[r][c]) * x[c] for c in range(n)) for r in range(n)]
    return x, raw(fac, [db[r] - dKx[r] for r in range(n)])


def _solve(fac, b):
    """Solve ``K x = b`` (b a list of arrays, any broadcastable shapes): ``KᵀK x = Kᵀ b``."""
    return _lin_solve(False, fac, b)


def _solve_t(fac, b):
    """Solve ``Kᵀ x = b``: ``x = K (KᵀK)⁻¹ b``."""
    return _lin_solve(True, fac, b)


def _cholesky(M):
    """Lower Cholesky factor (list of rows) of a small symmetric positive definite M."""
    n = len(M)
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        d = M[j][j] - sum(L[j][k] * L[j][k] for k in range(j))
        L[j][j] = jnp.sqrt(d)
        inv = 1.0 / L[j][j]
        for i in range(j + 1, n):
            L[i][j] = (M[i][j] - sum(L[i][k] * L[j][k] for k in range(j))) * inv
    return L


def _cholesky_apply(L, b):
    """Solve ``L Lᵀ x = b``."""
    n = len(L)
    y = list(b)
    for i in range(n):
        y[i] = (y[i] - sum(L[i][k] * y[k] for k in range(i))) / L[i][i]
    for i in reversed(range(n)):
        y[i] = (y[i] - sum(L[k][i] * y[k] for k in range(i + 1, n))) / L[i][i]
    return y


def _expand(v):
    """A body V3 (shape (batch,)) against leg arrays (3, batch): add the leg axis."""
    return tuple(c[None] for c in v)


# ------------------------------------------------------------ fusion barriers
@jax.custom_batching.custom_vmap
def _all_finite(a):
    return jnp.all(jnp.isfinite(a))


@_all_finite.def_vmap
def _all_finite_vmap(axis_size, in_batched, a):
    # over the whole batch: the predicate stays unbatched, so the barrier's cond stays a
    # cond under a user's vmap (a batched predicate would turn it into a select)
    return jnp.all(jnp.isfinite(a)), False


def _barrier(x, pred_of=None):
    """Materialise ``x`` (a fusion boundary); values and derivatives are ``x``'s.

    XLA:CPU fuses cheap element-wise producers into every consumer and recomputes them
    there; ``optimization_barrier`` does not stop that on CPU, the branches of a
    ``lax.cond`` on a runtime predicate do.  The predicate ("every element of the first
    leaf is finite", over the whole batch, also under ``vmap``, by a custom batching rule:
    a batched predicate would make the ``cond`` a fusible select) chooses between the
    identity and the identity behind an ``optimization_barrier`` (so XLA cannot fold the
    branches), so one failed row does not spoil the others.  ``pred_of`` (default: the
    first leaf of ``x``) is the array the predicate reads; it must be a primal value where
    ``x`` is a tangent (in a JVP rule): a ``cond`` on a tangent cannot be transposed.
    """
    pred = _all_finite(lax.stop_gradient(jax.tree.leaves(x)[0] if pred_of is None else pred_of))
    leaves, tree = jax.tree.flatten(x)
    packed, unpack = _pack(leaves)
    # one barrier per array: a joint one would mark every output as varying under shard_map
    out = jax.lax.cond(pred, lambda y: y, lambda y: jax.tree.map(lax.optimization_barrier, y),
                       packed)
    return jax.tree.unflatten(tree, unpack(out))


# The most bytes in one packed array of :func:`_pack` (XLA:CPU's threshold below).
PACK_BYTES = 512


def _pack(leaves):
    """``leaves`` concatenated into a few arrays of at most :data:`PACK_BYTES` each, and the
    function that slices them apart again: ``(packed, unpack)``, ``unpack(packed) == leaves``.

    Small-batch programs run faster on XLA:CPU when no kernel has more than 12 operands
    and no buffer holds more than 512 bytes, so leaves of one dtype, batch size and
    varying axes (``shard_map``) are packed along their rows up to :data:`PACK_BYTES`;
    from a batch of 64 on, one row is larger, and nothing is packed.
    """
    groups = {}
    for i, a in enumerate(leaves):
        t = jax.typeof(a)
        if t.ndim:
            groups.setdefault((t.dtype, t.shape[-1], getattr(t, "vma", None)), []).append(i)
    plan = [None] * len(leaves)  # leaf -> (packed index, row slice or None, shape)
    packed = []
    for i, a in enumerate(leaves):
        if not jax.typeof(a).ndim:
            plan[i] = (len(packed), None, None)
            packed.append(a)
    for (dtype, n, _), idx in groups.items():
        cap = max(1, PACK_BYTES // (n * dtype.itemsize))  # rows per packed array
        start = 0
        while start < len(idx):
            end, rows = start + 1, leaves[idx[start]].size // n
            while end < len(idx) and rows + leaves[idx[end]].size // n <= cap:
                rows += leaves[idx[end]].size // n
                end += 1
            if end - start == 1:
                plan[idx[start]] = (len(packed), None, None)
                packed.append(leaves[idx[start]])
            else:
                off = 0
                for i in idx[start:end]:
                    r = leaves[i].size // n
                    plan[i] = (len(packed), slice(off, off + r), leaves[i].shape)
                    off += r
                packed.append(jnp.concatenate([leaves[i].reshape(-1, n) for i in idx[start:end]]))
            start = end

    def unpack(arrays):
        return [arrays[k] if rows is None else arrays[k][rows].reshape(shape)
                for k, rows, shape in plan]

    return packed, unpack


# --------------------------------------------------------------- batch layout
def _f64(*arrays):
    return tuple(jnp.asarray(a, dtype=jnp.float64) for a in arrays)


def _col(*arrays):
    """Unbatched (n,) arrays → (n, 1): the internal layout has the batch last."""
    return tuple(jnp.asarray(a, dtype=jnp.float64)[:, None] for a in arrays)


def _rows_to_cols(*arrays):
    """Batched (B, n) arrays → (n, B)."""
    return tuple(jnp.asarray(a, dtype=jnp.float64).T for a in arrays)


def _params_to_cols(params, params_axis: int | None = 0):
    """``params`` in the column layout: one shared robot as it is (``params_axis=None``); one
    robot per row (``params_axis=0``: every leaf with a leading axis B) with the axis moved last
    (a scalar becomes (B,), an inertia (3, 3, B)), where it broadcasts against the batch-last
    arrays as a shared robot's numbers do.  The same arithmetic per column as a ``vmap`` over
    robots, in the fast path's layout (a closed-loop rollout about 3.5 times faster,
    docs/performance.md)."""
    if params_axis is None:
        return params
    if params_axis != 0:
        raise ValueError(f"params_axis must be 0 or None, got {params_axis}")
    return jax.tree.map(lambda a: jnp.moveaxis(jnp.asarray(a, jnp.float64), 0, -1), params)


# Columns per chunk of a large batch: the hundreds of (…, B) intermediates of one chunk
# stay in cache (a large batch otherwise runs memory-bound).
CHUNK = 256


def _in_chunks(core, *cols):
    """``core(*cols)`` for batch-last arrays (…, B), evaluated ``CHUNK`` columns at a time.

    Chunk ``i`` holds columns ``i, i + k, i + 2k, …`` (``k`` chunks); to split a batch over
    devices use ``shard_map`` (as ``benchmarks/run.py`` does), so that each device chunks
    its own rows.  The last columns are padded by repeating the final one (a valid state),
    and cut off again.  Outputs: any pytree of (…, B) arrays.
    """
    B = cols[0].shape[-1]
    if B < 2 * CHUNK:
        return core(*cols)
    k = -(-B // CHUNK)
    pad = k * CHUNK - B

    def split(a):
        if pad:
            a = jnp.concatenate([a, jnp.repeat(a[..., -1:], pad, axis=-1)], axis=-1)
        return jnp.moveaxis(a.reshape(a.shape[:-1] + (CHUNK, k)), -1, 0)

    def merge(o):
        return jnp.moveaxis(o, 0, -1).reshape(o.shape[1:-1] + (CHUNK * k,))[..., :B]

    out = lax.map(lambda xs: core(*xs), tuple(split(a) for a in cols))
    return jax.tree.map(merge, out)
