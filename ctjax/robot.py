"""The CT-3RPRS described once, as data: coordinates, legs, frames, bodies, closures, home pose.

Every engine in ctjax (the reference :mod:`ctjax.geometry`, the fast path :mod:`ctjax.fast`,
the CasADi model, the Pinocchio and MuJoCo bridges) reads this module instead of listing
the robot again; adding a body riding on an existing frame is one line of :data:`BODIES`.
Conventions: ``docs/conventions.md`` (world frame at the base centre, y up, SI units).

Coordinates ``q`` (24,), the paper's Eq. 10/11 order::

    q = [xQ, yQ, zQ, psiQ, thetaQ, phiQ,   # 0:6   platform Q
         xP, yP, zP, psiP, thetaP, phiP,   # 6:12  middle plane P
         au1, au2, au3, ad1, ad2, ad3,     # 12:18 link angles (passive)
         beta1, beta2, beta3, b1, b2, b3]  # 18:24 actuators

``Xp = q[:18]`` (passive), ``Xa = q[18:]`` (active).  Leg ``i`` is leg 1 turned by
``Ry(gamma_i)`` about the vertical axis.

A vector in a body frame is written as a :data:`Vec`: three entries, each ``0.0`` or
``(coefficient, parameter name)``, e.g. ``(0.0, (-1.0, "d_CQ"), 0.0)`` for ``[0, -d_CQ, 0]``;
:func:`vector` evaluates one on any parameter source (a :class:`~ctjax.params.Params`, a
dict of floats) and skips the zero entries, so an engine builds no operation for them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np

__all__ = [
    "COORD_NAMES", "PASSIVE_NAMES", "ACTIVE_NAMES", "EFFORT_NAMES", "N_Q", "N_PASSIVE", "N_ACTIVE",
    "POSE_Q", "POSE_P", "AU", "AD", "BETA", "B", "IDX_LOWER", "IDX_UPPER", "IDX_IK",
    "LEG_ANGLES", "N_LEGS", "HINGE_THETA", "Vec", "vector", "is_zero",
    "Frame", "FRAMES", "Body", "BODIES", "BODY_NAMES", "body_index",
    "Closure", "CLOSURES", "POINTS", "HOME_B", "home_cosines", "home_heights",
]

# ---------------------------------------------------------------- coordinates
COORD_NAMES: tuple[str, ...] = (
    "xQ", "yQ", "zQ", "psiQ", "thetaQ", "phiQ",
    "xP", "yP", "zP", "psiP", "thetaP", "phiP",
    "au1", "au2", "au3", "ad1", "ad2", "ad3",
    "beta1", "beta2", "beta3", "b1", "b2", "b3",
)
PASSIVE_NAMES = COORD_NAMES[:18]
ACTIVE_NAMES = COORD_NAMES[18:]
# The actuator efforts, in the order of ACTIVE_NAMES: torques at beta_i (N m), forces along b_i (N).
EFFORT_NAMES: tuple[str, ...] = ("T1", "T2", "T3", "F1", "F2", "F3")
N_Q, N_PASSIVE, N_ACTIVE = 24, 18, 6

# Slices of q: the two poses [x, y, z, psi, theta, phi], the link angles, the actuators.
POSE_Q, POSE_P = slice(0, 6), slice(6, 12)
AU, AD, BETA, B = slice(12, 15), slice(15, 18), slice(18, 21), slice(21, 24)

# Passive unknowns of the two halves: the lower half (P pose + ad) is fixed by the base
# constraints f[0:9], the upper half (Q pose + au) then by the platform constraints f[9:18].
IDX_LOWER = np.array([6, 7, 8, 9, 10, 11, 15, 16, 17])
IDX_UPPER = np.array([0, 1, 2, 3, 4, 5, 12, 13, 14])
IDX_IK = np.arange(6, 24)  # unknowns of inverse kinematics: P pose, au, ad, Xa

# ----------------------------------------------------------------------- legs
LEG_ANGLES = (0.0, 2.0 * math.pi / 3.0, -2.0 * math.pi / 3.0)  # gamma_i, rad
N_LEGS = len(LEG_ANGLES)

# DH theta offsets of the two link hinges on a carriage (Eq. 4): the upper link's hinge
# frame is DH(beta - pi/2, b, -h_r, -pi/2), the lower link's DH(beta + pi/2, b, -h_r, -pi/2).
HINGE_THETA = {"Lu": -math.pi / 2, "Ld": math.pi / 2}

# --------------------------------------------------------------------- vectors
Term = float | tuple[float, str]
Vec = tuple[Term, Term, Term]


def _get(values: Any, name: str):
    return values[name] if isinstance(values, Mapping) else getattr(values, name)


def is_zero(term: Term) -> bool:
    """Whether a :data:`Vec` entry is the constant zero."""
    return not isinstance(term, tuple) and term == 0.0


def vector(spec: Vec, values: Any, zero: Any = 0.0) -> tuple:
    """The three components of ``spec`` with the parameters taken from ``values``
    (a ``Params`` or a mapping); zero entries are ``zero``."""
    out = []
    for term in spec:
        if is_zero(term):
            out.append(zero)
        elif isinstance(term, tuple):
            coef, name = term
            v = _get(values, name)
            out.append(v if coef == 1.0 else coef * v)
        else:
            out.append(term)
    return tuple(out)


# --------------------------------------------------------------------- frames
class Frame(NamedTuple):
    """A frame bodies ride on: ``rule`` (the transform, world from frame), ``per_leg``."""

    rule: str
    per_leg: bool


# The frames of the robot (Eq. 2, 4, 6).  Each engine builds every one of them its own way.
FRAMES: dict[str, Frame] = {
    "Q": Frame("H_Q = [Rz(phiQ) Ry(thetaQ) Rx(psiQ), (xQ, yQ, zQ)]", False),
    "P": Frame("H_P = [Rz(phiP) Ry(thetaP) Rx(psiP), (xP, yP, zP)]", False),
    "RA": Frame("H_P Ry(gamma_i) Tz(r_p) Rz(beta_i)", True),
    "SA": Frame("H_P Ry(gamma_i) Tz(b_i) Rz(beta_i)", True),
    "Lu": Frame("H_P Ry(gamma_i) DH(beta_i - pi/2, b_i, -h_r, -pi/2) Rz(au_i)", True),
    "Ld": Frame("H_P Ry(gamma_i) DH(beta_i + pi/2, b_i, -h_r, -pi/2) Rz(ad_i)", True),
}


# --------------------------------------------------------------------- bodies
class Body(NamedTuple):
    """One rigid body (or one per leg).

    ``name`` (per-leg bodies get the leg number appended), ``frame`` (a key of
    :data:`FRAMES`; per-leg frames for per-leg bodies), ``mass`` and ``inertia`` (the
    :class:`~ctjax.params.Params` fields: kg, and kg m² about the COM in the frame's
    axes), ``com`` (a :data:`Vec`: the COM in the frame, m).
    """

    name: str
    frame: str
    mass: str
    inertia: str
    com: Vec

    @property
    def per_leg(self) -> bool:
        return FRAMES[self.frame].per_leg


_0 = 0.0
# The body table (Table 3; Eq. 14-17).  Every per-body array in ctjax follows BODY_NAMES.
BODIES: tuple[Body, ...] = (
    Body("Q", "Q", "m_Q", "I_Q", (_0, (-1.0, "d_CQ"), _0)),     # platform with its joints
    Body("BA", "P", "m_BA", "I_BA", (_0, _0, _0)),              # actuator plate
    Body("RA", "RA", "m_RA", "I_RA", (_0, _0, (1.0, "d_CRA"))),  # revolute actuators
    Body("SA", "SA", "m_SA", "I_SA", (_0, _0, _0)),             # prismatic carriages
    Body("Lu", "Lu", "m_u", "I_Lu", (_0, (1.0, "d_CLu"), _0)),  # upper links
    Body("Ld", "Ld", "m_d", "I_Ld", (_0, (1.0, "d_CLd"), _0)),  # lower links
)
for _b in BODIES:
    assert _b.frame in FRAMES, f"body {_b.name}: unknown frame {_b.frame}"

BODY_NAMES: tuple[str, ...] = tuple(
    n for b in BODIES for n in ([f"{b.name}{i + 1}" for i in range(N_LEGS)] if b.per_leg else [b.name]))


def body_index(body: Body) -> list[int]:
    """Rows of ``body`` in a per-body array (order :data:`BODY_NAMES`): 1 or 3 of them."""
    if body.per_leg:
        return [BODY_NAMES.index(f"{body.name}{i + 1}") for i in range(N_LEGS)]
    return [BODY_NAMES.index(body.name)]


# ------------------------------------------------------------------- closures
class Closure(NamedTuple):
    """A spherical joint closing a loop: the tip ``[0, length, 0]`` of link frame ``link``
    meets point ``point`` (a key of :data:`POINTS`)."""

    link: str
    length: str
    point: str


# Eq. 9, in the order of f: the three lower closures (tip(Ld_i) = A_i), then the upper.
CLOSURES: tuple[Closure, ...] = (Closure("Ld", "l_d", "A"), Closure("Lu", "l_u", "C"))

# The spherical-joint points: (frame they are fixed in, position in that frame turned by
# Ry(gamma_i)).  A_i = Ry(gamma_i) [0, h_s, r_o] (Eq. 1); C_i = H_Q Ry(gamma_i) [0, -h_s, r_Q] (Eq. 3).
POINTS: dict[str, tuple[str, Vec]] = {
    "A": ("world", (_0, (1.0, "h_s"), (1.0, "r_o"))),
    "C": ("Q", (_0, (-1.0, "h_s"), (1.0, "r_Q"))),
}

# ------------------------------------------------------------------ home pose
# beta = 0, all b_i = b, P and Q level and centred (x = z = 0, angles 0), links inwards,
# upper links up and lower links down (docs/conventions.md).
HOME_B = 0.35  # m: the rail position of the default home pose


def home_cosines(values: Any, b):
    """``(cos au, cos ad) = ((b - r_Q)/l_u, (b - r_o)/l_d)`` of the home pose at rail position
    ``b`` (m); it assembles where both lie in [-1, 1]."""
    return (b - _get(values, "r_Q")) / _get(values, "l_u"), (b - _get(values, "r_o")) / _get(values, "l_d")


def home_heights(values: Any, au, ad, sin=math.sin):
    """``(yP, yQ)`` (m) of the home pose with link angles ``au, ad`` (rad), ``sin`` the
    engine's: ``yP = h_s + h_r + l_d sin(ad)``, ``yQ = yP + h_r + l_u sin(au) + h_s``."""
    v = lambda n: _get(values, n)  # noqa: E731
    yP = v("h_s") + v("h_r") + v("l_d") * sin(ad)
    return yP, yP + v("h_r") + v("l_u") * sin(au) + v("h_s")
