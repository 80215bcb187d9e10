"""Euler–Lagrange dynamics with multipliers and its null-space reduction (Eq. 22–36).

Equation of motion (Eq. 30), 24 coordinates, 18 multipliers::

    M(q) q̈ + C(q, q̇) q̇ + G(q) + A(q)ᵀ λ = Q,     Q = [0]*18 + [T1, T2, T3, F1, F2, F3]

and, with ``N = [J; I6]`` (Eq. 31–34), the reduced 6×6 model::

    M̃ Ẍa + (Nᵀ M Ṅ + Nᵀ S N) Ẋa + Nᵀ G = F̄,     M̃ = Nᵀ M N.

Energies are pure JAX functions of the 14 bodies' poses (``geometry.body_poses``);
angular velocities come from the rotation matrices, ``skew(ω) = Ṙ Rᵀ``, by autodiff.
``M``, the Coriolis term and ``G`` are autodiff products of the energies (Eq. 27–29).
Units: SI (kg, m, rad, s, N, N·m); ``λ`` are the reaction forces at the six spherical
joints in world axes (N), with the sign of Eq. 30 (``docs/conventions.md``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ctjax._api import public
from ctjax.geometry import body_inertias, body_masses, body_poses
from ctjax.kinematics import null_space, null_space_dot, null_space_drift, split_jacobian
from ctjax.params import Params

__all__ = [
    "vee", "body_velocities", "body_jacobians", "kinetic_energy", "potential_energy",
    "mass_matrix", "mass_matrix_hessian", "coriolis_vector", "coriolis_matrix",
    "mass_matrix_dot", "gravity_vector", "generalized_bias", "multipliers",
    "ReducedModel", "reduced_model", "reduced_matrices", "forward_dynamics_lagrange",
]


def vee(S: jax.Array) -> jax.Array:
    """Vector of a (…, 3, 3) skew matrix (its antisymmetric part), (…, 3)."""
    W = 0.5 * (S - jnp.swapaxes(S, -1, -2))
    return jnp.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], axis=-1)


@public(shapes={"q": (24,), "qd": (24,)})
def body_velocities(params: Params, q: jax.Array, qd: jax.Array) -> tuple[jax.Array, jax.Array]:
    """COM velocities ``v`` (14, 3) (m/s) and angular velocities ``ω`` (14, 3) (rad/s).

    Both in world axes; ``skew(ω) = Ṙ Rᵀ`` with ``Ṙ`` a JVP of the body rotations.
    """
    pose, dpose = jax.jvp(lambda q_: body_poses(params, q_), (q,), (qd,))
    omega = vee(dpose.R @ jnp.swapaxes(pose.R, -1, -2))
    return dpose.com, omega


@public(shapes={"q": (24,), "directions": (24, None)})
def body_jacobians(params: Params, q: jax.Array, directions: jax.Array | None = None):
    """Body Jacobians along the columns of ``directions`` (24, k) (identity if omitted).

    Returns ``(J_v, J_w)``, each (14, 3, k): COM velocity and angular velocity (world
    axes) per unit rate along each direction.  With ``directions = N`` they map Ẋa.
    """
    if directions is None:
        directions = jnp.eye(q.shape[0])
    J_v, J_w = jax.vmap(lambda d: body_velocities(params, q, d), in_axes=1, out_axes=-1)(
        directions)
    return J_v, J_w


def _world_inertias(params: Params, R: jax.Array) -> jax.Array:
    """``R I_local Rᵀ`` (Eq. 14–16) of the 14 bodies, (14, 3, 3)."""
    return R @ body_inertias(params) @ jnp.swapaxes(R, -1, -2)


@public(shapes={"q": (24,), "qd": (24,)})
def kinetic_energy(params: Params, q: jax.Array, qd: jax.Array) -> jax.Array:
    """``T = Σ_b ½ m_b v_b·v_b + ½ ω_b·I_b ω_b`` (Eq. 22–25), J."""
    v, w = body_velocities(params, q, qd)
    I_w = _world_inertias(params, body_poses(params, q).R)
    m = body_masses(params)
    return 0.5 * jnp.sum(m * jnp.sum(v * v, -1)) + 0.5 * jnp.einsum("bi,bij,bj->", w, I_w, w)


@public(shapes={"q": (24,)})
def potential_energy(params: Params, q: jax.Array) -> jax.Array:
    """``U = Σ_b m_b g y_b`` (Eq. 22–25, ``G(2)`` is the height; y is up), J."""
    com = body_poses(params, q).com
    return params.g * jnp.sum(body_masses(params) * com[:, 1])


@public(shapes={"q": (24,)})
def mass_matrix(params: Params, q: jax.Array) -> jax.Array:
    """``M(q)`` (24, 24), kg / kg m², from body Jacobians: ``Σ m J_vᵀJ_v + J_ωᵀ I J_ω``."""
    J_v, J_w = body_jacobians(params, q)
    I_w = _world_inertias(params, body_poses(params, q).R)
    m = body_masses(params)
    return jnp.einsum("b,bik,bil->kl", m, J_v, J_v) + jnp.einsum(
        "bik,bij,bjl->kl", J_w, I_w, J_w)


@public(shapes={"q": (24,)})
def mass_matrix_hessian(params: Params, q: jax.Array) -> jax.Array:
    """``m_ij = ∂²T/∂q̇_i∂q̇_j`` (Eq. 28) literally: the reference for :func:`mass_matrix`."""
    return jax.hessian(kinetic_energy, argnums=2)(params, q, jnp.zeros_like(q))


@public(shapes={"q": (24,), "qd": (24,)})
def coriolis_vector(params: Params, q: jax.Array, qd: jax.Array) -> jax.Array:
    """``C(q, q̇) q̇ = (∂²T/∂q̇∂q) q̇ − ∂T/∂q`` (24,) (Eq. 27–29), N / N·m."""
    dT_dqd = lambda q_: jax.grad(kinetic_energy, argnums=2)(params, q_, qd)
    _, Mdot_qd = jax.jvp(dT_dqd, (q,), (qd,))
    return Mdot_qd - jax.grad(kinetic_energy, argnums=1)(params, q, qd)


@public(shapes={"q": (24,), "qd": (24,)})
def mass_matrix_dot(params: Params, q: jax.Array, qd: jax.Array) -> jax.Array:
    """``Ṁ = dM/dt`` (24, 24) along ``q̇``."""
    return jax.jvp(lambda q_: mass_matrix(params, q_), (q,), (qd,))[1]


@public(shapes={"q": (24,), "qd": (24,)})
def coriolis_matrix(params: Params, q: jax.Array, qd: jax.Array) -> jax.Array:
    """Coriolis matrix ``S`` (24, 24) from Christoffel symbols (Eq. 29).

    ``s_kj = Σ_i c_kij q̇_i``, ``c_kij = ½(∂m_kj/∂q_i + ∂m_ki/∂q_j − ∂m_ij/∂q_k)``.
    Forms the 24×24×24 array: for tests and inspection, not for the hot path.
    """
    dM = jax.jacfwd(mass_matrix, argnums=1)(params, q)  # dM[k, j, i] = ∂m_kj/∂q_i
    c = 0.5 * (dM + jnp.swapaxes(dM, 1, 2) - jnp.transpose(dM, (2, 1, 0)))
    return jnp.einsum("kji,i->kj", c, qd)


@public(shapes={"q": (24,)})
def gravity_vector(params: Params, q: jax.Array) -> jax.Array:
    """``G(q) = ∂U/∂q`` (24,) (Eq. 28)."""
    return jax.grad(potential_energy, argnums=1)(params, q)


@public(shapes={"q": (24,), "qd": (24,)})
def generalized_bias(params: Params, q: jax.Array, qd: jax.Array) -> jax.Array:
    """``C(q, q̇) q̇ + G(q)`` (24,)."""
    return coriolis_vector(params, q, qd) + gravity_vector(params, q)


@public(shapes={"q": (24,), "h": (24,)})
def multipliers(params: Params, q: jax.Array, h: jax.Array) -> jax.Array:
    """``λ`` (18,) from the passive rows of Eq. 30, ``h + Aᵀλ = Q`` with ``Q_p = 0``.

    ``h = M q̈ + C q̇ + G`` (24,).  ``λ = −J_p⁻ᵀ h_p``, N.
    """
    Jp, _ = split_jacobian(params, q)
    return -jnp.linalg.solve(Jp.T, h[:18])


class ReducedModel(NamedTuple):
    """The reduced model at one state (Eq. 34): ``M̃ Ẍa + bias = F̄``.

    ``M_tilde`` (6, 6); ``bias`` (6,) ``= S̃ Ẋa + G̃``; ``G_tilde`` (6,).
    """

    M_tilde: jax.Array
    bias: jax.Array
    G_tilde: jax.Array


@public(shapes={"q": (24,), "xad": (6,)})
def reduced_model(params: Params, q: jax.Array, xad: jax.Array) -> ReducedModel:
    """``M̃ = NᵀMN``, ``S̃Ẋa = Nᵀ(M ṄẊa + C q̇)``, ``G̃ = NᵀG`` at a closed ``q`` (Eq. 33–34).

    ``q`` (24,) must satisfy the loop constraints; ``xad`` (6,) actuator rates.
    """
    N = null_space(params, q)
    qd = N @ xad
    M = mass_matrix(params, q)
    G = gravity_vector(params, q)
    S_xad = N.T @ (M @ null_space_drift(params, q, qd) + coriolis_vector(params, q, qd))
    G_t = N.T @ G
    return ReducedModel(N.T @ M @ N, S_xad + G_t, G_t)


@public(shapes={"q": (24,), "xad": (6,)})
def reduced_matrices(params: Params, q: jax.Array, xad: jax.Array):
    """``(M̃, S̃, G̃)`` as matrices (Eq. 34), ``S̃ = Nᵀ M Ṅ + Nᵀ S N`` (6, 6).

    Uses the Christoffel ``S``: for tests of Eq. 35 (``dM̃/dt − 2S̃`` skew), not speed.
    """
    N = null_space(params, q)
    qd = N @ xad
    M = mass_matrix(params, q)
    S_t = N.T @ M @ null_space_dot(params, q, qd) + N.T @ coriolis_matrix(params, q, qd) @ N
    return N.T @ M @ N, S_t, N.T @ gravity_vector(params, q)


@public(shapes={"q": (24,), "xad": (6,), "efforts": (6,)})
def forward_dynamics_lagrange(
    params: Params, q: jax.Array, xad: jax.Array, efforts: jax.Array
) -> jax.Array:
    """Actuator accelerations ``Ẍa = M̃⁻¹ (F̄ − S̃Ẋa − G̃)`` (6,) (Eq. 36), reference path.

    ``q`` (24,) a closed configuration, ``xad`` (6,), ``efforts`` ``[T1..3, F1..3]``
    (N·m, N).  See :func:`ctjax.forward_dynamics_virtual_work` (Eq. 40) and
    :func:`ctjax.forward_dynamics` (the simulator's fast path).
    """
    red = reduced_model(params, q, xad)
    return jnp.linalg.solve(red.M_tilde, efforts - red.bias)
