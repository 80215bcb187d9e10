"""Geometry of the CT-3RPRS: frames of the 14 bodies, joint points, loop constraints.

The readable reference: every frame is a product of 4×4 transforms, as the paper writes
it.  The robot itself (coordinates, leg angles, frames, bodies, closures, home pose) is
described once in :mod:`ctjax.robot`; conventions: ``docs/conventions.md`` (world frame O
at the base centre, **y up**; ``R = Rz(phi) @ Ry(theta) @ Rx(psi)``, Eq. 2; leg ``i`` is leg
1 rotated by ``Ry(gamma_i)``).  Lengths in m, angles in rad; ``q`` (24,) in the order of
:data:`ctjax.robot.COORD_NAMES`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ctjax import robot
from ctjax._api import public
from ctjax.params import Params
from ctjax.robot import (
    ACTIVE_NAMES,
    BODY_NAMES,
    COORD_NAMES,
    EFFORT_NAMES,
    IDX_LOWER,
    IDX_UPPER,
    LEG_ANGLES,
    N_ACTIVE,
    N_PASSIVE,
    N_Q,
    PASSIVE_NAMES,
)

__all__ = [
    "COORD_NAMES", "PASSIVE_NAMES", "ACTIVE_NAMES", "EFFORT_NAMES", "BODY_NAMES", "LEG_ANGLES",
    "N_Q", "N_PASSIVE", "N_ACTIVE", "IDX_LOWER", "IDX_UPPER",
    "rot_x", "rot_y", "rot_z", "euler_to_matrix", "homogeneous", "dh",
    "split_q", "join_q", "BodyPoses", "body_poses", "body_masses", "body_inertias",
    "JointPoints", "joint_points", "constraint_residual", "constraint_lower",
    "constraint_upper", "home_configuration",
]

_GAMMA = np.array(LEG_ANGLES)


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
_UPPER, _LOWER = robot.HINGE_THETA["Lu"], robot.HINGE_THETA["Ld"]  # DH theta offsets (Eq. 4)
_ANGLE = {"Lu": "au", "Ld": "ad"}  # the link-angle coordinates of each link frame


def _vec(spec, params: Params) -> jax.Array:
    """A :data:`ctjax.robot.Vec` as a (3,) array."""
    zero = jnp.zeros_like(params.h_s)
    return jnp.stack(robot.vector(spec, params, zero))


def _hinge_frame(params: Params, H_P, gamma, beta, b, offset):
    """World frame of a link hinge: ``H_P Ry(gamma) DH(beta + offset, b, -h_r, -pi/2)``."""
    return H_P @ _rot4(rot_y(gamma)) @ dh(beta + offset, b, -params.h_r, -math.pi / 2)


def _link_frame(params: Params, H_P, gamma, beta, b, angle, offset):
    """World frame of a link: its hinge frame turned by the link angle about local z."""
    return _hinge_frame(params, H_P, gamma, beta, b, offset) @ _rot4(rot_z(angle))


def _leg_frames(params: Params, H_P, gamma, beta, b, au, ad):
    """The per-leg frames of :data:`ctjax.robot.FRAMES` of one leg in the world (4×4 each)."""
    H_leg = H_P @ _rot4(rot_y(gamma))
    z = jnp.zeros_like(b)
    return {
        "RA": H_leg @ _trans4(jnp.stack([z, z, params.r_p])) @ _rot4(rot_z(beta)),
        "SA": H_leg @ _trans4(jnp.stack([z, z, b])) @ _rot4(rot_z(beta)),
        "Lu": _link_frame(params, H_P, gamma, beta, b, au, _UPPER),
        "Ld": _link_frame(params, H_P, gamma, beta, b, ad, _LOWER),
    }


def _frames(params: Params, c: Coordinates) -> dict[str, jax.Array]:
    """Every frame of :data:`ctjax.robot.FRAMES` at ``c``: (1, 4, 4) or (3 legs, 4, 4)."""
    H_P = _pose_matrix(c.pose_P)
    legs = jax.vmap(lambda gm, be, bb, u, d: _leg_frames(params, H_P, gm, be, bb, u, d))(
        jnp.asarray(_GAMMA), c.beta, c.b, c.au, c.ad)
    return {"Q": _pose_matrix(c.pose_Q)[None], "P": H_P[None], **legs}


def _points(params: Params, name: str, H_Q) -> jax.Array:
    """Spherical-joint points of :data:`ctjax.robot.POINTS` (Eq. 1, 3), (3 legs, 3), world:
    ``Ry(gamma_i) p`` in the frame they are fixed in (the world, or ``H_Q``)."""
    frame, spec = robot.POINTS[name]
    local = jnp.einsum("lij,j->li", _leg_rotation_stack(), _vec(spec, params))
    return local if frame == "world" else local @ H_Q[:3, :3].T + H_Q[:3, 3]


def _base_points(params: Params) -> jax.Array:
    """``A_i = Ry(gamma_i) [0, h_s, r_o]`` (Eq. 1), (3 legs, 3)."""
    return _points(params, "A", None)


def _platform_points(params: Params, H_Q) -> jax.Array:
    """``C_i = R_Q Ry(gamma_i) [0, -h_s, r_Q] + Q`` (Eq. 3), (3 legs, 3)."""
    return _points(params, "C", H_Q)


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


def _body_poses(params: Params, q: jax.Array) -> BodyPoses:
    H = _frames(params, split_q(q))
    Hb = jnp.concatenate([H[body.frame] for body in robot.BODIES], axis=0)
    com_local = jnp.stack([_vec(body.com, params) for body in robot.BODIES
                           for _ in robot.body_index(body)])
    R = Hb[:, :3, :3]
    com = jnp.einsum("bij,bj->bi", R, com_local) + Hb[:, :3, 3]
    return BodyPoses(R, com)


@public(shapes={"q": (24,)})
def body_poses(params: Params, q: jax.Array) -> BodyPoses:
    """Rotation and COM of every body at configuration ``q`` (24,) (the body table,
    :data:`ctjax.robot.BODIES`)."""
    return _body_poses(params, q)


def body_masses(params: Params) -> jax.Array:
    """Masses of the 14 bodies (14,), kg."""
    return jnp.concatenate([getattr(params, body.mass) * jnp.ones(len(robot.body_index(body)))
                            for body in robot.BODIES])


def body_inertias(params: Params) -> jax.Array:
    """Local inertias about the COM, in body axes, of the 14 bodies (14, 3, 3), kg m²."""
    return jnp.stack([getattr(params, body.inertia) for body in robot.BODIES
                      for _ in robot.body_index(body)])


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


@public(shapes={"q": (24,)})
def joint_points(params: Params, q: jax.Array) -> JointPoints:
    """Positions of every joint at ``q`` (24,) (Eq. 1, 3, 6, 8)."""
    c = split_q(q)
    H = _frames(params, c)
    tip = {cl.link: H[cl.link][:, :3, 3] + getattr(params, cl.length) * H[cl.link][:, :3, 1]
           for cl in robot.CLOSURES}  # Eq. 6: l [-sin a, cos a, 0]
    return JointPoints(
        _base_points(params), _platform_points(params, H["Q"][0]),
        H["Lu"][:, :3, 3], H["Ld"][:, :3, 3], tip["Lu"], tip["Ld"], H["SA"][:, :3, 3],
        H["RA"][:, :3, 3])


def _closure(params: Params, c: Coordinates, closure: robot.Closure) -> jax.Array:
    """``tip(link_i) − point_i`` (9,), m, of one row of :data:`ctjax.robot.CLOSURES`."""
    angles = getattr(c, _ANGLE[closure.link])
    tips = _tips(params, _pose_matrix(c.pose_P), c.beta, c.b, angles, robot.HINGE_THETA[closure.link],
                 getattr(params, closure.length))
    H_Q = _pose_matrix(c.pose_Q) if robot.POINTS[closure.point][0] == "Q" else None
    return (tips - _points(params, closure.point, H_Q)).reshape(9)


def constraint_lower(params: Params, q: jax.Array) -> jax.Array:
    """Base loop constraints ``tip(Ld_i) − A_i`` (9,), m; depend on P pose, ad, Xa only."""
    return _closure(params, split_q(q), robot.CLOSURES[0])


def constraint_upper(params: Params, q: jax.Array) -> jax.Array:
    """Platform loop constraints ``tip(Lu_i) − C_i`` (9,), m."""
    return _closure(params, split_q(q), robot.CLOSURES[1])


def _constraint_residual(params: Params, q: jax.Array) -> jax.Array:
    c = split_q(q)
    return jnp.concatenate([_closure(params, c, cl) for cl in robot.CLOSURES])


@public(shapes={"q": (24,)})
def constraint_residual(params: Params, q: jax.Array) -> jax.Array:
    """The 18 loop-closure constraints ``f(q)`` of Eq. 9, m, in the order of
    :data:`ctjax.robot.CLOSURES`.

    ``f = [tip(Ld_1) − A_1, tip(Ld_2) − A_2, tip(Ld_3) − A_3,
           tip(Lu_1) − C_1, tip(Lu_2) − C_2, tip(Lu_3) − C_3]``.
    """
    return _constraint_residual(params, q)


def _home_configuration(params: Params, b, check: bool = False, xp=jnp) -> jax.Array:
    """The home pose with the array module ``xp``: ``jnp`` (traceable) or ``np`` (on the host,
    for concrete inputs: eager ``jnp`` would compile a program per operation)."""
    b = xp.asarray(b, dtype=xp.float64)
    cu, cd = robot.home_cosines(params, b)
    if check and not (abs(float(cu)) <= 1 and abs(float(cd)) <= 1):
        raise ValueError(
            f"home pose with b = {float(b)} m does not assemble: needs |b - r_Q| <= l_u "
            "and |b - r_o| <= l_d"
        )
    au = xp.arccos(xp.clip(cu, -1.0, 1.0))
    ad = xp.arccos(xp.clip(cd, -1.0, 1.0))
    yP, yQ = robot.home_heights(params, au, ad, sin=xp.sin)
    z = xp.zeros(())
    return xp.concatenate([
        xp.stack([z, yQ, z, z, z, z]), xp.stack([z, yP, z, z, z, z]),
        xp.full(3, au), xp.full(3, ad), xp.zeros(3), xp.full(3, b),
    ])


# The parameters the home pose reads (robot.home_cosines, robot.home_heights).
_HOME_FIELDS = ("r_Q", "l_u", "r_o", "l_d", "h_s", "h_r")


@public(shapes={"b": ()}, jit=False)
def home_configuration(
    params: Params, b: float | jax.Array = robot.HOME_B, *, check: bool = True
) -> jax.Array:
    """The home pose ``q`` (24,) (:mod:`ctjax.robot`): beta = 0, all ``b_i = b`` (m), P and Q level.

    ``cos(au) = (b − r_Q)/l_u``, ``cos(ad) = (b − r_o)/l_d``, links inwards, upper links
    up and lower links down.  With ``check`` (the default, needs a concrete ``b``) a
    ``b`` that cannot assemble raises ``ValueError``; without it (jit-safe) the cosines
    are clipped, and a Newton solve started there reports non-convergence.
    """
    try:  # concrete, unbatched inputs: computed on the host
        values = {n: float(getattr(params, n)) for n in _HOME_FIELDS}
        b_host = float(b)
    except TypeError:  # traced (a ConcretizationTypeError is a TypeError) or batched
        return _home_configuration(params, b, check)
    return jnp.asarray(_home_configuration(values, b_host, check, xp=np))
