"""Virtual-work (Newton–Euler per body) dynamics (Eq. 37–40, after Tsai 2000).

Each body ``b`` carries the inertial-plus-gravity wrench at its COM (Eq. 37)::

    F_b = m_b g − m_b a_b,      T_b = −I_b α_b − ω_b × (I_b ω_b)     (world axes)

and the actuator efforts balance their virtual work (Eq. 40)::

    F̄ = −Σ_b (J_v,bᵀ F_b + J_ω,bᵀ T_b)

where ``J_v,b`` and ``J_ω,b`` map Ẋa to the COM velocity and the **angular velocity**
of body ``b`` (docs/conventions.md: the paper's pairing of torques with Euler-angle rates is only
right through the angular-velocity Jacobian).  This path shares only the body poses
with the Euler–Lagrange one (``ctjax.dynamics``): no energies, no Hessians.

It also gives a forward dynamics without the 24×24 ``M``
(:func:`forward_dynamics_virtual_work`): ``M̃`` from the six body Jacobians along the
columns of ``N`` and the bias ``S̃Ẋa + G̃`` as the efforts at ``Ẍa = 0``
(:func:`reduced_model_virtual_work`).  Conventions: ``docs/conventions.md``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ctjax._api import public
from ctjax._deprecation import deprecated_alias
from ctjax.dynamics import ReducedModel, body_jacobians, vee
from ctjax.geometry import body_inertias, body_masses, body_poses
from ctjax.kinematics import null_space, null_space_drift
from ctjax.params import Params

__all__ = [
    "body_accelerations", "body_wrenches", "generalized_inertial_forces",
    "reduced_model_virtual_work", "forward_dynamics_virtual_work",
]

_Q = {"q": (24,), "qd": (24,), "qdd": (24,)}


@public(shapes=_Q)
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


@public(shapes=_Q)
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


@public(shapes={**_Q, "directions": (24, None)})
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


@public(shapes={"q": (24,), "xad": (6,)})
def reduced_model_virtual_work(params: Params, q: jax.Array, xad: jax.Array) -> ReducedModel:
    """The reduced model (Eq. 34) by virtual work, without the 24×24 ``M``: six JVPs along ``N``.

    ``q`` (24,) a closed configuration, ``xad`` (6,) actuator rates; returns
    ``ReducedModel(M_tilde (6, 6), bias = S̃Ẋa + G̃ (6,), G_tilde (6,))``.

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


@public(shapes={"q": (24,), "xad": (6,), "efforts": (6,)})
def forward_dynamics_virtual_work(params: Params, q: jax.Array, xad: jax.Array,
                                  efforts: jax.Array) -> jax.Array:
    """Actuator accelerations ``Ẍa`` (6,) (Eq. 36) from a closed ``q`` (24,), ``Ẋa`` (6,) and
    efforts ``[T1, T2, T3, F1, F2, F3]`` (6,) (N·m, N), through
    :func:`reduced_model_virtual_work`.  Equals
    :func:`ctjax.dynamics.forward_dynamics_lagrange` to round-off (tested); the simulator's
    reference backend (``ctjax.backend``).
    """
    red = reduced_model_virtual_work(params, q, xad)
    return jnp.linalg.solve(red.M_tilde, efforts - red.bias)


# Old names (one release): ``ctjax.forward_dynamics`` is now the fast path's.
forward_dynamics = deprecated_alias(forward_dynamics_virtual_work, "ctjax.virtual_work.forward_dynamics",
                                    "ctjax.virtual_work.forward_dynamics_virtual_work")
reduced_model_fast = deprecated_alias(reduced_model_virtual_work, "ctjax.virtual_work.reduced_model_fast",
                                      "ctjax.virtual_work.reduced_model_virtual_work")
