"""The per-step screen of a simulation: which status a candidate step gets.

A step fails when its state is not finite, its kinematics did not converge, or
``cond(J_p)`` reaches ``cond_max`` (:data:`~ctjax.simulation.result.SINGULAR_COND` by
default); the first reason that applies is its status
(:data:`~ctjax.simulation.result.STATUS_NAMES`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ctjax.backend import Backend
from ctjax.simulation.result import STATUS_KINEMATICS, STATUS_NONFINITE, STATUS_OK, STATUS_SINGULAR

__all__ = ["classify", "singular", "inverse_frobenius", "loop_residual_norm", "loop_residual_rows"]


def classify(params, be: Backend, x1, xp1, converged, cond_max, params_axis=None):
    """Status of candidate step results, rows ``x1`` (B, 12), ``xp1`` (B, 18), ``converged``
    (B,): the first failure reason that applies, per row.  ``params_axis``: ``0`` when
    ``params`` has one robot per row (leading axis B), ``None`` when shared."""
    # A status carries no derivative: keep the SVD of J_p out of every JVP/VJP.
    params, x1, xp1 = jax.lax.stop_gradient((params, x1, xp1))
    finite = jnp.all(jnp.isfinite(x1), axis=1) & jnp.all(jnp.isfinite(xp1), axis=1)
    q1 = jnp.where(finite[:, None], jnp.concatenate([xp1, x1[:, :6]], axis=1), 0.0)
    if cond_max is None:
        near = jnp.zeros_like(finite)
    else:
        near = singular(params, be, q1, cond_max, params_axis)
    return jnp.where(
        ~finite, STATUS_NONFINITE,
        jnp.where(~converged, STATUS_KINEMATICS,
                  jnp.where(near, STATUS_SINGULAR, STATUS_OK)))


def singular(params, be: Backend, q, cond_max, params_axis=None):
    """``cond(J_p) >= cond_max`` (or not finite) per row of ``q`` (B, 24) (``params_axis``
    as in :func:`classify`).

    ``cond₂(J) <= ‖J‖_F ‖J⁻¹‖_F`` (at most 18·cond₂ for 18×18), so a row whose bound is
    below ``cond_max`` is not singular; the singular values are computed only when some
    row's bound reaches it (batch 256: J_p 5.5 µs per state, its singular values 24 µs).
    No batched LAPACK: jaxlib 0.10's batched kernels deadlock when several CPU devices
    run them at once (``mesh=``; every one of LU, QR, SVD and eigh hung on two devices),
    so the bound's inverse is plain JAX (:func:`inverse_frobenius`) and the SVD runs
    one matrix per call.
    """
    J = jax.vmap(be.jacobian_p, in_axes=(params_axis, 0))(params, q)
    bound = jnp.linalg.norm(J, axis=(1, 2)) * inverse_frobenius(J)
    near = ~(bound < cond_max)

    def exact(J):
        s = jax.lax.map(lambda j: jnp.linalg.svd(j, compute_uv=False), J)
        return near & ~(s[:, 0] / s[:, -1] < cond_max)

    return jax.lax.cond(jnp.any(near), exact, lambda J: jnp.zeros_like(near), J)


# J_p is block lower-triangular: the lower loops (rows 0–8) involve neither Q's pose nor
# the upper link angles (columns 0:6 and 12:15).
_LOWER_COLS = np.r_[6:12, 15:18]
_UPPER_COLS = np.r_[0:6, 12:15]


def inverse_frobenius(J):
    """``‖J_p⁻¹‖_F`` (B,) for ``J`` (B, 18, 18), from its 9×9 diagonal blocks ``A, D``:
    ``J⁻¹ = [[A⁻¹, 0], [−D⁻¹ C A⁻¹, D⁻¹]]`` (columns permuted, which the norm ignores)."""
    A, C, D = J[:, :9][..., _LOWER_COLS], J[:, 9:][..., _LOWER_COLS], J[:, 9:][..., _UPPER_COLS]
    Ai, Di = jax.vmap(_inverse)(A), jax.vmap(_inverse)(D)
    X = jnp.einsum("bij,bjk,bkl->bil", Di, C, Ai)
    return jnp.sqrt(sum(jnp.sum(m * m, axis=(1, 2)) for m in (Ai, Di, X)))


def _inverse(A):
    """``A⁻¹`` (n, n) by Gauss–Jordan elimination with partial pivoting, in plain JAX ops
    (no LAPACK, see :func:`singular`); a singular ``A`` gives inf/NaN."""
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


def loop_residual_norm(params, be: Backend, xp, xa):
    """Loop-closure max-norm (m) at passive ``xp`` (18,) and actuators ``xa`` (6,)."""
    return jnp.max(jnp.abs(be.loop_residual(params, jnp.concatenate([xp, xa]))))


def loop_residual_rows(params, be: Backend, XP, X, params_axis=None):
    """:func:`loop_residual_norm` (B, T) of every saved state of every row: ``XP`` (B, T, 18),
    ``X`` (B, T, 12); ``params_axis`` as in :func:`classify`."""
    def row(p, xp_row, x_row):
        return jax.vmap(lambda xp, x: loop_residual_norm(p, be, xp, x[:6]))(xp_row, x_row)

    return jax.vmap(row, in_axes=(params_axis, 0, 0))(params, XP, X)
