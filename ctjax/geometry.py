"""Geometry of the CT-3RPRS: coordinates, frames of the 14 bodies, joint points.

Conventions (``shared/MODEL.md``): world frame O at the base centre, **y up**; Euler
angles ``R = Rz(phi) @ Ry(theta) @ Rx(psi)`` (the paper's Eq. 2); leg ``i`` is leg 1
rotated by ``Ry(gamma_i)``, ``gamma = (0, 2π/3, -2π/3)``.  Lengths in m, angles in rad.

The generalized coordinates ``q`` (24,) are, in the paper's Eq. 10/11 order::

    q = [xQ, yQ, zQ, psiQ, thetaQ, phiQ,   # 0:6   platform Q
         xP, yP, zP, psiP, thetaP, phiP,   # 6:12  middle plane P
         au1, au2, au3, ad1, ad2, ad3,     # 12:18 link angles (passive)
         beta1, beta2, beta3, b1, b2, b3]  # 18:24 actuators

``Xp = q[:18]`` (passive), ``Xa = q[18:]`` (active).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ctjax.params import Params

__all__ = [
    "COORD_NAMES", "PASSIVE_NAMES", "ACTIVE_NAMES", "BODY_NAMES", "LEG_ANGLES",
    "N_Q", "N_PASSIVE", "N_ACTIVE", "IDX_LOWER", "IDX_UPPER",
    "rot_x", "rot_y", "rot_z", "euler_to_matrix", "homogeneous", "dh",
    "split_q", "join_q", "BodyPoses", "body_poses", "body_masses", "body_inertias",
    "JointPoints", "joint_points", "constraint_residual", "constraint_lower",
    "constraint_upper", "home_configuration",
]

COORD_NAMES: tuple[str, ...] = (
    "xQ", "yQ", "zQ", "psiQ", "thetaQ", "phiQ",
    "xP", "yP", "zP", "psiP", "thetaP", "phiP",
    "au1", "au2", "au3", "ad1", "ad2", "ad3",
    "beta1", "beta2", "beta3", "b1", "b2", "b3",
)
PASSIVE_NAMES = COORD_NAMES[:18]
ACTIVE_NAMES = COORD_NAMES[18:]
N_Q, N_PASSIVE, N_ACTIVE = 24, 18, 6

# The 14 bodies, in the order of every per-body array in ctjax.
BODY_NAMES: tuple[str, ...] = (
    "Q", "BA", "RA1", "RA2", "RA3", "SA1", "SA2", "SA3",
    "Lu1", "Lu2", "Lu3", "Ld1", "Ld2", "Ld3",
)
LEG_ANGLES = (0.0, 2.0 * math.pi / 3.0, -2.0 * math.pi / 3.0)
_GAMMA = np.array(LEG_ANGLES)

# Passive unknowns of the two halves (MODEL.md "Structure worth using"): the lower
# half (P pose + ad) is fixed by the base constraints f[0:9], the upper half (Q pose
# + au) then by the platform constraints f[9:18].
IDX_LOWER = np.array([6, 7, 8, 9, 10, 11, 15, 16, 17])
IDX_UPPER = np.array([0, 1, 2, 3, 4, 5, 12, 13, 14])


# ------------------------------------------------------------------ rotations
def rot_x(a: jax.Array) -> jax.Array:
    """Rotation about x by ``a`` rad, (3, 3)."""
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.array([[o, z, z], [z, c, -s], [z, s, c]])


def rot_y(a: jax.Array) -> jax.Array:
    """Rotation about y by ``a`` rad, (3, 3)."""
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.array([[c, z, s], [z, o, z], [-s, z, c]])


def rot_z(a: jax.Array) -> jax.Array:
    """Rotation about z by ``a`` rad, (3, 3)."""
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.array([[c, -s, z], [s, c, z], [z, z, o]])


def euler_to_matrix(psi: jax.Array, theta: jax.Array, phi: jax.Array) -> jax.Array:
    """Yaw-pitch-roll rotation ``Rz(phi) @ Ry(theta) @ Rx(psi)`` (Eq. 2), (3, 3)."""
    return rot_z(phi) @ rot_y(theta) @ rot_x(psi)


def homogeneous(R: jax.Array, p: jax.Array) -> jax.Array:
    """4×4 homogeneous transform from rotation (3, 3) and translation (3,)."""
    top = jnp.concatenate([R, p[:, None]], axis=1)
    return jnp.concatenate([top, jnp.array([[0.0, 0.0, 0.0, 1.0]])], axis=0)


def _rot4(R: jax.Array) -> jax.Array:
    return homogeneous(R, jnp.zeros(3))


def _trans4(p: jax.Array) -> jax.Array:
    return homogeneous(jnp.eye(3), p)


def dh(theta: jax.Array, d: jax.Array, a: jax.Array, alpha: jax.Array) -> jax.Array:
    """Standard Denavit–Hartenberg transform ``Rz(theta) Tz(d) Tx(a) Rx(alpha)`` (Table 1)."""
    z = jnp.zeros_like(d)
    return (
        _rot4(rot_z(theta))
        @ _trans4(jnp.stack([z, z, d]))
        @ _trans4(jnp.stack([a, z, z]))
        @ _rot4(rot_x(alpha))
    )


# ----------------------------------------------------------------- coordinates
class Coordinates(NamedTuple):
    """Named views of ``q`` (24,): poses (6,) each, link angles (3,) each, actuators."""

    pose_Q: jax.Array  # [xQ, yQ, zQ, psiQ, thetaQ, phiQ]
    pose_P: jax.Array  # [xP, yP, zP, psiP, thetaP, phiP]
    au: jax.Array
    ad: jax.Array
    beta: jax.Array
    b: jax.Array


def split_q(q: jax.Array) -> Coordinates:
    """Split ``q`` (24,) into its named parts."""
    return Coordinates(q[0:6], q[6:12], q[12:15], q[15:18], q[18:21], q[21:24])


def join_q(xp: jax.Array, xa: jax.Array) -> jax.Array:
    """``q = [Xp; Xa]`` from passive (18,) and active (6,) coordinates."""
    return jnp.concatenate([xp, xa])


def _pose_matrix(pose: jax.Array) -> jax.Array:
    return homogeneous(euler_to_matrix(pose[3], pose[4], pose[5]), pose[0:3])


# ------------------------------------------------------------------ leg frames
_UPPER, _LOWER = -math.pi / 2, math.pi / 2  # DH theta offsets of the two hinges (Eq. 4)


def _hinge_frame(params: Params, H_P, gamma, beta, b, offset):
    """World frame of a link hinge: ``H_P Ry(gamma) DH(beta + offset, b, -h_r, -pi/2)``."""
    return H_P @ _rot4(rot_y(gamma)) @ dh(beta + offset, b, -params.h_r, -math.pi / 2)


def _link_frame(params: Params, H_P, gamma, beta, b, angle, offset):
    """World frame of a link: its hinge frame turned by the link angle about local z."""
    return _hinge_frame(params, H_P, gamma, beta, b, offset) @ _rot4(rot_z(angle))


def _leg_frames(params: Params, H_P, gamma, beta, b, au, ad):
    """Frames of one leg in the world: RA, SA, Lu, Ld (each 4×4)."""
    H_leg = H_P @ _rot4(rot_y(gamma))
    z = jnp.zeros_like(b)
    H_RA = H_leg @ _trans4(jnp.stack([z, z, params.r_p])) @ _rot4(rot_z(beta))
    H_SA = H_leg @ _trans4(jnp.stack([z, z, b])) @ _rot4(rot_z(beta))
    H_Lu = _link_frame(params, H_P, gamma, beta, b, au, _UPPER)
    H_Ld = _link_frame(params, H_P, gamma, beta, b, ad, _LOWER)
    return H_RA, H_SA, H_Lu, H_Ld


def _base_points(params: Params) -> jax.Array:
    """``A_i = Ry(gamma_i) [0, h_s, r_o]`` (Eq. 1), (3 legs, 3)."""
    zero = jnp.zeros_like(params.h_s)
    return jnp.einsum("lij,j->li", _leg_rotation_stack(), jnp.stack([zero, params.h_s, params.r_o]))


def _platform_points(params: Params, H_Q) -> jax.Array:
    """``C_i = R_Q Ry(gamma_i) [0, -h_s, r_Q] + Q`` (Eq. 3), (3 legs, 3)."""
    zero = jnp.zeros_like(params.h_s)
    local = jnp.einsum("lij,j->li", _leg_rotation_stack(), jnp.stack([zero, -params.h_s, params.r_Q]))
    return local @ H_Q[:3, :3].T + H_Q[:3, 3]


def _leg_rotation_stack() -> jax.Array:
    return jnp.stack([rot_y(jnp.asarray(g)) for g in LEG_ANGLES])


def _tips(params: Params, H_P, beta, b, angles, offset, length) -> jax.Array:
    """Link tips ``H_L [0, l, 0]`` (Eq. 6) of the three legs, (3, 3)."""
    H = jax.vmap(lambda gm, be, bb, a: _link_frame(params, H_P, gm, be, bb, a, offset))(
        jnp.asarray(_GAMMA), beta, b, angles)
    return H[:, :3, 3] + length * H[:, :3, 1]


class BodyPoses(NamedTuple):
    """World poses of the 14 bodies (order ``BODY_NAMES``).

    ``R`` (14, 3, 3): body-frame axes in world axes; ``com`` (14, 3): COM position in
    world coordinates, m.
    """

    R: jax.Array
    com: jax.Array


def body_poses(params: Params, q: jax.Array) -> BodyPoses:
    """Rotation and COM of every body at configuration ``q`` (24,) (MODEL.md body table)."""
    c = split_q(q)
    H_Q = _pose_matrix(c.pose_Q)
    H_P = _pose_matrix(c.pose_P)
    gam = jnp.asarray(_GAMMA)
    H_RA, H_SA, H_Lu, H_Ld = jax.vmap(
        lambda gm, be, bb, u, d: _leg_frames(params, H_P, gm, be, bb, u, d)
    )(gam, c.beta, c.b, c.au, c.ad)
    H = jnp.concatenate([H_Q[None], H_P[None], H_RA, H_SA, H_Lu, H_Ld], axis=0)
    zero = jnp.zeros_like(params.d_CQ)
    com_local = jnp.stack(
        [jnp.stack([zero, -params.d_CQ, zero]), jnp.zeros(3)]
        + [jnp.stack([zero, zero, params.d_CRA])] * 3
        + [jnp.zeros(3)] * 3
        + [jnp.stack([zero, params.d_CLu, zero])] * 3
        + [jnp.stack([zero, params.d_CLd, zero])] * 3
    )
    R = H[:, :3, :3]
    com = jnp.einsum("bij,bj->bi", R, com_local) + H[:, :3, 3]
    return BodyPoses(R, com)


def body_masses(params: Params) -> jax.Array:
    """Masses of the 14 bodies (14,), kg."""
    three = jnp.ones(3)
    return jnp.concatenate([
        jnp.stack([params.m_Q, params.m_BA]),
        params.m_RA * three, params.m_SA * three, params.m_u * three, params.m_d * three,
    ])


def body_inertias(params: Params) -> jax.Array:
    """Local inertias about the COM, in body axes, of the 14 bodies (14, 3, 3), kg m²."""
    return jnp.stack(
        [params.I_Q, params.I_BA]
        + [params.I_RA] * 3 + [params.I_SA] * 3 + [params.I_Lu] * 3 + [params.I_Ld] * 3
    )


# ---------------------------------------------------------------- joint points
class JointPoints(NamedTuple):
    """World positions (m) of the joints, each (3, 3) with one row per leg."""

    A: jax.Array        # base spherical joints (Eq. 1)
    C: jax.Array        # platform spherical joints (Eq. 3)
    hinge_u: jax.Array  # upper link hinges on the carriages
    hinge_d: jax.Array  # lower link hinges
    tip_u: jax.Array    # upper link tips (meet C when the loop is closed)
    tip_d: jax.Array    # lower link tips (meet A)
    rail: jax.Array     # carriage origins on the rails (SA frames)
    revolute: jax.Array  # revolute actuator origins (RA frames)


def joint_points(params: Params, q: jax.Array) -> JointPoints:
    """Positions of every joint at ``q`` (24,) (Eq. 1, 3, 6, 8)."""
    c = split_q(q)
    H_P = _pose_matrix(c.pose_P)
    H_RA, H_SA, H_Lu, H_Ld = jax.vmap(
        lambda gm, be, bb, u, d: _leg_frames(params, H_P, gm, be, bb, u, d)
    )(jnp.asarray(_GAMMA), c.beta, c.b, c.au, c.ad)
    tip_u = H_Lu[:, :3, 3] + params.l_u * H_Lu[:, :3, 1]  # Eq. 6: l [-sin a, cos a, 0]
    tip_d = H_Ld[:, :3, 3] + params.l_d * H_Ld[:, :3, 1]
    return JointPoints(
        _base_points(params), _platform_points(params, _pose_matrix(c.pose_Q)),
        H_Lu[:, :3, 3], H_Ld[:, :3, 3], tip_u, tip_d, H_SA[:, :3, 3], H_RA[:, :3, 3])


def constraint_lower(params: Params, q: jax.Array) -> jax.Array:
    """Base loop constraints ``tip(Ld_i) − A_i`` (9,), m; depend on P pose, ad, Xa only."""
    c = split_q(q)
    tips = _tips(params, _pose_matrix(c.pose_P), c.beta, c.b, c.ad, _LOWER, params.l_d)
    return (tips - _base_points(params)).reshape(9)


def constraint_upper(params: Params, q: jax.Array) -> jax.Array:
    """Platform loop constraints ``tip(Lu_i) − C_i`` (9,), m."""
    c = split_q(q)
    tips = _tips(params, _pose_matrix(c.pose_P), c.beta, c.b, c.au, _UPPER, params.l_u)
    return (tips - _platform_points(params, _pose_matrix(c.pose_Q))).reshape(9)


def constraint_residual(params: Params, q: jax.Array) -> jax.Array:
    """The 18 loop-closure constraints ``f(q)`` of Eq. 9, m, in MODEL.md order.

    ``f = [tip(Ld_1) − A_1, tip(Ld_2) − A_2, tip(Ld_3) − A_3,
           tip(Lu_1) − C_1, tip(Lu_2) − C_2, tip(Lu_3) − C_3]``.
    """
    return jnp.concatenate([constraint_lower(params, q), constraint_upper(params, q)])


def home_configuration(
    params: Params, b: float | jax.Array = 0.35, *, check: bool = True
) -> jax.Array:
    """The MODEL.md home pose ``q`` (24,): beta = 0, all ``b_i = b`` (m), P and Q level.

    ``cos(au) = (b − r_Q)/l_u``, ``cos(ad) = (b − r_o)/l_d``, links inwards, upper links
    up and lower links down.  With ``check`` (the default, needs a concrete ``b``) a
    ``b`` that cannot assemble raises ``ValueError``; without it (jit-safe) the cosines
    are clipped, and a Newton solve started there reports non-convergence.
    """
    b = jnp.asarray(b, dtype=jnp.float64)
    cu = (b - params.r_Q) / params.l_u
    cd = (b - params.r_o) / params.l_d
    if check and not (abs(float(cu)) <= 1 and abs(float(cd)) <= 1):
        raise ValueError(
            f"home pose with b = {float(b)} m does not assemble: needs |b - r_Q| <= l_u "
            "and |b - r_o| <= l_d"
        )
    au = jnp.arccos(jnp.clip(cu, -1.0, 1.0))
    ad = jnp.arccos(jnp.clip(cd, -1.0, 1.0))
    yP = params.h_s + params.h_r + params.l_d * jnp.sin(ad)
    yQ = yP + params.h_r + params.l_u * jnp.sin(au) + params.h_s
    z = jnp.zeros(())
    return jnp.concatenate([
        jnp.stack([z, yQ, z, z, z, z]), jnp.stack([z, yP, z, z, z, z]),
        jnp.full(3, au), jnp.full(3, ad), jnp.zeros(3), jnp.full(3, b),
    ])
