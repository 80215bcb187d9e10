"""Virtual-work (Newton–Euler per body) dynamics (Eq. 37–40, after Tsai 2000).

Each body ``b`` carries the inertial-plus-gravity wrench at its COM (Eq. 37)::

    F_b = m_b g − m_b a_b,      T_b = −I_b α_b − ω_b × (I_b ω_b)     (world axes)

and the actuator efforts balance their virtual work (Eq. 40)::

    F̄ = −Σ_b (J_v,bᵀ F_b + J_ω,bᵀ T_b)

where ``J_v,b`` and ``J_ω,b`` map Ẋa to the COM velocity and the **angular velocity**
of body ``b`` (MODEL.md: the paper's pairing of torques with Euler-angle rates is only
right through the angular-velocity Jacobian).  This path shares only the body poses
with the Euler–Lagrange one (``ctjax.dynamics``): no energies, no Hessians.

It also gives the fast forward dynamics: ``M̃`` from the six body Jacobians along the
columns of ``N`` and the bias ``S̃Ẋa + G̃`` as the efforts at ``Ẍa = 0``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ctjax.dynamics import ReducedModel, body_jacobians, vee
from ctjax.geometry import body_inertias, body_masses, body_poses
from ctjax.kinematics import null_space, null_space_drift
from ctjax.params import Params

__all__ = [
    "body_accelerations", "body_wrenches", "generalized_inertial_forces",
    "reduced_model_fast", "forward_dynamics",
]


def body_accelerations(params: Params, q: jax.Array, qd: jax.Array, qdd: jax.Array):
    """COM velocity, angular velocity, COM acceleration, angular acceleration of the bodies.

    Along the path ``q(s) = q + s q̇ + ½ s² q̈``; each output (14, 3), world axes, SI.
    """

    def kin(s):
        qs, dqs = q + s * qd + 0.5 * s * s * qdd, qd + s * qdd
        pose, dpose = jax.jvp(lambda q_: body_poses(params, q_), (qs,), (dqs,))
        return dpose.com, vee(dpose.R @ jnp.swapaxes(pose.R, -1, -2))

    (v, w), (a, alpha) = jax.jvp(kin, (jnp.zeros(()),), (jnp.ones(()),))
    return v, w, a, alpha


def body_wrenches(params: Params, q: jax.Array, qd: jax.Array, qdd: jax.Array):
    """Inertial-plus-gravity force ``F_b`` (14, 3), N, and torque ``T_b`` (14, 3), N·m (Eq. 37)."""
    _, w, a, alpha = body_accelerations(params, q, qd, qdd)
    R = body_poses(params, q).R
    I_w = R @ body_inertias(params) @ jnp.swapaxes(R, -1, -2)
    m = body_masses(params)[:, None]
    F = m * params.gravity - m * a
    Iw = jnp.einsum("bij,bj->bi", I_w, w)
    T = -jnp.einsum("bij,bj->bi", I_w, alpha) - jnp.cross(w, Iw)
    return F, T


def generalized_inertial_forces(
    params: Params, q: jax.Array, qd: jax.Array, qdd: jax.Array, directions: jax.Array | None = None
) -> jax.Array:
    """``−Σ_b (J_v,bᵀ F_b + J_ω,bᵀ T_b)`` along the columns of ``directions`` (24, k).

    With the identity (default) this is ``M q̈ + C q̇ + G`` (24,) by virtual work; with
    ``N`` it is ``F̄`` (Eq. 40).
    """
    F, T = body_wrenches(params, q, qd, qdd)
    J_v, J_w = body_jacobians(params, q, directions)
    return -(jnp.einsum("bik,bi->k", J_v, F) + jnp.einsum("bik,bi->k", J_w, T))


def reduced_model_fast(params: Params, q: jax.Array, xad: jax.Array) -> ReducedModel:
    """The reduced model (Eq. 34) without the 24×24 ``M``: six JVPs along ``N``.

    ``M̃ = Σ m J̃_vᵀJ̃_v + J̃_ωᵀ I J̃_ω`` with ``J̃ = J N``; ``bias`` is the virtual-work
    effort at ``Ẍa = 0`` (``q̈ = Ṅ Ẋa``); ``G̃`` the effort at rest.
    """
    N = null_space(params, q)
    qd = N @ xad
    J_v, J_w = body_jacobians(params, q, N)
    R = body_poses(params, q).R
    I_w = R @ body_inertias(params) @ jnp.swapaxes(R, -1, -2)
    m = body_masses(params)
    M_t = jnp.einsum("b,bik,bil->kl", m, J_v, J_v) + jnp.einsum("bik,bij,bjl->kl", J_w, I_w, J_w)
    F, T = body_wrenches(params, q, qd, null_space_drift(params, q, qd))
    bias = -(jnp.einsum("bik,bi->k", J_v, F) + jnp.einsum("bik,bi->k", J_w, T))
    G_t = jnp.einsum("b,bik,i->k", m, J_v, -params.gravity)
    return ReducedModel(M_t, bias, G_t)


def forward_dynamics(params: Params, q: jax.Array, xad: jax.Array, efforts: jax.Array) -> jax.Array:
    """Actuator accelerations ``Ẍa`` (6,) from a closed ``q`` (24,), ``Ẋa`` and efforts.

    ``efforts = [T1, T2, T3, F1, F2, F3]`` (N·m, N).  Equals
    :func:`ctjax.dynamics.forward_dynamics_lagrange` to round-off (tested).
    """
    red = reduced_model_fast(params, q, xad)
    return jnp.linalg.solve(red.M_tilde, efforts - red.bias)
