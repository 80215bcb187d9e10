"""The constraints' curvature for the exact-Hessian SQP steps: ``∇²(λ_kᵀΦ_k)`` per segment
(:func:`segments_curvature`) and its placement in the decision vector (:func:`scatter_blocks`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ctjax.optimize.transcription import index, segments, split_segments

__all__ = ["HESSIAN_FD_STEP", "segment_index", "segments_curvature", "scatter_blocks"]

HESSIAN_FD_STEP = 1e-6  # relative one-sided step of the curvature's differences


def segment_index(problem):
    """Positions in ``z`` of each segment's inputs ``(x_k, u_k, u_{k+1})``: (N, 24) ints;
    ``nz`` (a dropped slot) for the fixed start state ``x_0``."""
    n = problem.n_intervals
    ix = index(problem)
    k = np.arange(n)[:, None]
    xk = np.where(k >= 1, ix.nu + 12 * (k - 1) + np.arange(12)[None, :], ix.nz)
    return np.concatenate([xk, 6 * k + np.arange(6)[None, :],
                           6 * (k + 1) + np.arange(6)[None, :]], axis=1)


def segments_curvature(params, problem, X0, XP0, Ua, Ub, Jac, lam, dynamics, devices: int = 1):
    """``∇²_w(λ_kᵀΦ_k)`` (N, 24, 24), the multiplier-weighted curvature of each segment in
    its inputs ``w_k = (x_k, u_k, u_{k+1})``, by one-sided differences of its gradient.

    The gradient ``Jac_kᵀλ_k`` at ``w_k`` is exact (forward mode, ``Jac`` (N, 12, 24));
    at ``w_k + h e_j`` it is reverse mode through the rollout, all 24 perturbations of
    all segments one batch of ``24 N`` segments.  Why not ``jax.hessian``: it compiles
    for minutes and (measured) disagrees with differences of this same reverse-mode
    gradient in the position columns.  Error: ``O(h |∇³|)`` plus the solves' round-off
    over ``h``, about 1e-6 relative; symmetrised.  ``devices``: the ``24 N`` perturbed
    segments split over that many devices (:func:`~ctjax.optimize.transcription.split_segments`).
    """
    n = X0.shape[0]
    W = jnp.concatenate([X0, Ua, Ub], axis=1)
    hj = HESSIAN_FD_STEP * (1.0 + jnp.abs(W))  # (N, 24)
    Wp = W[None] + jnp.eye(24)[:, None, :] * hj[None]  # (24, N, 24): input j moved in all
    Wp = Wp.reshape(24 * n, 24)

    def gradients(Wp, XPp, lam_r):  # row i: the gradient of segment row i's λᵀΦ
        def lagrangian(Wp):
            xe = segments(params, problem, Wp[:, :12], XPp, Wp[:, 12:18], Wp[:, 18:], dynamics)[0]
            return jnp.sum(lam_r * xe)

        return jax.grad(lagrangian)(Wp)

    gp = split_segments(gradients, devices, Wp, jnp.tile(XP0, (24, 1)),
                        jnp.tile(lam, (24, 1))).reshape(24, n, 24)
    g0 = jnp.einsum("nij,ni->nj", Jac, lam)
    H = jnp.transpose((gp - g0[None]) / jnp.transpose(hj)[:, :, None], (1, 2, 0))  # [n, i, j]
    return 0.5 * (H + jnp.transpose(H, (0, 2, 1)))


def scatter_blocks(problem, B):
    """``Σ_k P_kᵀ B_k P_k`` (nz, nz): the segment blocks (N, 24, 24) placed at their inputs."""
    nz = index(problem).nz
    idx = segment_index(problem)
    full = jnp.zeros((nz + 1, nz + 1)).at[idx[:, :, None], idx[:, None, :]].add(B)
    return full[:nz, :nz]
