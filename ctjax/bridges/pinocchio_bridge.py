"""The CT-3RPRS as a Pinocchio model: a kinematic tree plus six 3D loop closures.

Built from a ctjax :class:`~ctjax.params.Params` with no use of ctjax's own dynamics,
so that Pinocchio's algorithms (RNEA, CRBA, ``constraintDynamics``) give an
independent check of ctjax's Euler–Lagrange and virtual-work models.

The tree (the robot of :mod:`ctjax.robot`, frames of ``docs/conventions.md``; y up, gravity ``[0, -g, 0]``):

* platform Q and middle plane P are each a chain of prismatic x, y, z then revolute
  z (phi), y (theta), x (psi) joints off the world, so ``R = Rz(phi) Ry(theta) Rx(psi)``
  (Eq. 2) and the six joint values are ctjax's pose coordinates;
* leg i off P: revolute actuator ``RA_i`` about local z at ``Ry(gamma_i) Tz(r_p)``
  (value ``beta_i``); prismatic carriage ``SA_i`` along z at ``Tz(-r_p)`` (value
  ``b_i``, so ``SA_i = H_P Ry(gamma_i) Tz(b_i) Rz(beta_i)``); the two link hinges at
  ``Rz(∓π/2) Tx(-h_r) Rx(-π/2)`` on ``SA_i`` (the DH of Eq. 4, since
  ``Rz(beta ∓ π/2) Tz(b) = Tz(b) Rz(beta) Rz(∓π/2)``), values ``au_i`` / ``ad_i``.

Every joint has one coordinate, so Pinocchio's ``q`` (and ``v``, ``a``, ``tau``) is a
permutation of ctjax's 24 coordinates; :func:`to_pinocchio_q` /
:func:`from_pinocchio_q` are that map, the only place it lives.

Loop closures (Eq. 9, docs/conventions.md order): ``RigidConstraintModel`` of type
``CONTACT_3D`` in ``LOCAL_WORLD_ALIGNED`` axes between the lower link tip
``[0, l_d, 0]`` (on ``Ld_i``) and ``A_i`` (on the world), then the upper link tip
``[0, l_u, 0]`` (on ``Lu_i``) and ``C_i`` (on Q).  Their Jacobian is
``∂(tip − point)/∂q``, i.e. ctjax's ``A``; a test checks it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from ctjax import robot
from ctjax.bridges import rotation
from ctjax.params import Params
from ctjax.robot import BODY_NAMES, COORD_NAMES, LEG_ANGLES

__all__ = [
    "PinocchioRobot", "build_model", "to_pinocchio_q", "from_pinocchio_q",
    "closure_residual", "constraint_jacobian", "mass_matrix", "gravity_vector",
    "inverse_dynamics", "forward_dynamics", "body_placements", "point_positions",
    "closure_drift", "closed_motion", "inverse_dynamics_path",
]

_N = 24
# Selection of the actuated coordinates in ctjax order: Q = B^T F_bar (Eq. 26).
_B = np.zeros((6, _N))
_B[:, 18:] = np.eye(6)


class PinocchioRobot(NamedTuple):
    """A Pinocchio model of the CT-3RPRS.

    ``model`` (pin.Model, the tree), ``data`` (its pin.Data, scratch space),
    ``constraint_models`` (list of 6 pin.RigidConstraintModel, docs/conventions.md order: lower
    closures of legs 1–3, then upper), ``constraint_datas`` (their data),
    ``perm`` (24,) int: ``q_pin = q_ctjax[perm]`` (the coordinate map), ``inv_perm``
    its inverse, ``tip_frames`` / ``point_frames`` (6 frame ids each, same order as
    the closures: link tip, and the A_i / C_i point it must meet), ``body_frames``
    (14 frame ids, order ``ctjax.geometry.BODY_NAMES``, each at the body's docs/conventions.md
    frame, not at its COM).
    """

    model: pin.Model
    data: pin.Data
    constraint_models: list
    constraint_datas: list
    perm: np.ndarray
    inv_perm: np.ndarray
    tip_frames: tuple
    point_frames: tuple
    body_frames: tuple


def _f(x) -> float:
    return float(np.asarray(x))


def _se3(R=None, p=None) -> pin.SE3:
    return pin.SE3(np.eye(3) if R is None else np.asarray(R, float),
                   np.zeros(3) if p is None else np.asarray(p, float))


def _inertia(mass, com, I) -> pin.Inertia:
    return pin.Inertia(_f(mass), np.asarray(com, float), np.asarray(I, float))


def _add_free_chain(model: pin.Model, suffix: str) -> int:
    """x, y, z prismatic then z (phi), y (theta), x (psi) revolute; returns last joint id."""
    parent = 0
    kinds = [("x", pin.JointModelPX()), ("y", pin.JointModelPY()), ("z", pin.JointModelPZ()),
             ("phi", pin.JointModelRZ()), ("theta", pin.JointModelRY()),
             ("psi", pin.JointModelRX())]
    for name, joint in kinds:
        parent = model.addJoint(parent, joint, _se3(), f"{name}{suffix}")
    return parent


def hinge_placement(sign: float, h_r: float) -> pin.SE3:
    """Placement of a link hinge on its carriage: ``Rz(sign π/2) Tx(-h_r) Rx(-π/2)``.

    ``sign = -1`` for the upper hinge, ``+1`` for the lower (Eq. 4).
    """
    Rz = rotation("z", sign * math.pi / 2)
    return _se3(Rz @ rotation("x", -math.pi / 2), Rz @ np.array([-h_r, 0.0, 0.0]))


def build_model(params: Params) -> PinocchioRobot:
    """The Pinocchio tree and loop closures of the robot described by ``params``."""
    p = {k: np.asarray(v, float) for k, v in params.to_dict().items()}
    model = pin.Model()
    model.name = "ct3rprs"
    model.gravity = pin.Motion(np.array([0.0, -_f(p["g"]), 0.0]), np.zeros(3))
    body_frames: dict[str, int] = {}

    def body(joint: int, name: str, mass, com, I, placement: pin.SE3 | None = None):
        placement = _se3() if placement is None else placement
        # Inertia given about the COM in the body frame; the body frame sits on the joint.
        model.appendBodyToJoint(joint, _inertia(mass, com, I), placement)
        body_frames[name] = model.addFrame(
            pin.Frame(name, joint, placement, pin.FrameType.BODY))

    # The joints: one per coordinate, named after it; each frame of ctjax.robot.FRAMES is
    # the frame of one joint (per leg: a list of three).
    jQ = _add_free_chain(model, "Q")
    jP = _add_free_chain(model, "P")
    joints = {"Q": [jQ], "P": [jP], "RA": [], "SA": [], "Lu": [], "Ld": []}
    for i, gamma in enumerate(LEG_ANGLES, start=1):
        Ry = rotation("y", gamma)
        jRA = model.addJoint(jP, pin.JointModelRZ(), _se3(Ry, Ry @ [0, 0, p["r_p"]]), f"beta{i}")
        jSA = model.addJoint(jRA, pin.JointModelPZ(), _se3(p=[0, 0, -p["r_p"]]), f"b{i}")
        joints["RA"].append(jRA)
        joints["SA"].append(jSA)
        for link, sign, angle in (("Lu", -1.0, "au"), ("Ld", +1.0, "ad")):
            joints[link].append(model.addJoint(jSA, pin.JointModelRZ(),
                                               hinge_placement(sign, _f(p["h_r"])), f"{angle}{i}"))
    # The bodies of ctjax.robot.BODIES on their frames' joints.
    for b in robot.BODIES:
        com = np.array(robot.vector(b.com, p), dtype=float)
        for i, j in enumerate(joints[b.frame], start=1):
            body(j, f"{b.name}{i}" if b.per_leg else b.name, p[b.mass], com, p[b.inertia])
    # Link tips (Eq. 6) and the spherical-joint points they must meet (Eq. 1, 3).
    tips, points, point_names = {}, {}, {}
    for cl in robot.CLOSURES:
        key = "d" if cl.link == "Ld" else "u"
        frame, spec = robot.POINTS[cl.point]
        for i, gamma in enumerate(LEG_ANGLES, start=1):
            tips[f"{key}{i}"] = (joints[cl.link][i - 1], _se3(p=[0, _f(p[cl.length]), 0]))
            local = rotation("y", gamma) @ np.array(robot.vector(spec, p), dtype=float)
            points[f"{key}{i}"] = (0 if frame == "world" else joints[frame][0], _se3(p=local))
            point_names[f"{key}{i}"] = f"{cl.point}{i}"

    tip_frames, point_frames = [], []
    cmodels = pin.StdVec_RigidConstraintModel()
    for k in tips:  # the order of ctjax.robot.CLOSURES (Eq. 9)
        (j1, M1), (j2, M2) = tips[k], points[k]
        tip_frames.append(model.addFrame(pin.Frame(f"tip_{k}", j1, M1, pin.FrameType.OP_FRAME)))
        name = point_names[k]
        point_frames.append(model.addFrame(pin.Frame(name, j2, M2, pin.FrameType.OP_FRAME)))
        cm = pin.RigidConstraintModel(pin.ContactType.CONTACT_3D, model, j1, M1, j2, M2,
                                      pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        cm.name = f"closure_{k}"
        cmodels.append(cm)

    # The coordinate map, from the joint names (which are ctjax's coordinate names).
    perm = np.empty(_N, dtype=int)
    for jid in range(1, model.njoints):
        perm[model.joints[jid].idx_q] = COORD_NAMES.index(model.names[jid])
    assert model.nq == model.nv == _N and sorted(perm) == list(range(_N))
    inv_perm = np.argsort(perm)
    cdatas = pin.StdVec_RigidConstraintData()
    for cm in cmodels:
        cdatas.append(cm.createData())
    return PinocchioRobot(
        model, model.createData(), cmodels, cdatas, perm,
        inv_perm, tuple(tip_frames), tuple(point_frames),
        tuple(body_frames[n] for n in BODY_NAMES))


# ------------------------------------------------------------ coordinate map
def to_pinocchio_q(robot: PinocchioRobot, q24) -> np.ndarray:
    """ctjax coordinates (…, 24) → Pinocchio's (…, 24); also for rates, accelerations
    and generalized forces, since every joint has one coordinate."""
    return np.asarray(q24, float)[..., robot.perm]


def from_pinocchio_q(robot: PinocchioRobot, qpin) -> np.ndarray:
    """Pinocchio coordinates (…, 24) → ctjax's (…, 24) (inverse of :func:`to_pinocchio_q`)."""
    return np.asarray(qpin, float)[..., robot.inv_perm]


def _from_pin_matrix(robot: PinocchioRobot, M: np.ndarray) -> np.ndarray:
    """A matrix with columns (and rows, if square 24×24) in Pinocchio order → ctjax order."""
    M = M[..., robot.inv_perm]
    if M.shape[0] == _N:
        M = M[robot.inv_perm]
    return M


# ---------------------------------------------------------------- kinematics
def body_placements(robot: PinocchioRobot, q) -> list[pin.SE3]:
    """World placements of the 14 body frames (order ``BODY_NAMES``) at ctjax ``q`` (24,)."""
    pin.framesForwardKinematics(robot.model, robot.data, to_pinocchio_q(robot, q))
    return [robot.data.oMf[f].copy() for f in robot.body_frames]


def point_positions(robot: PinocchioRobot, q) -> tuple[np.ndarray, np.ndarray]:
    """``(tips, points)`` (6, 3) each, m, world: link tips and the A_i/C_i they meet."""
    pin.framesForwardKinematics(robot.model, robot.data, to_pinocchio_q(robot, q))
    tips = np.array([robot.data.oMf[f].translation for f in robot.tip_frames])
    pts = np.array([robot.data.oMf[f].translation for f in robot.point_frames])
    return tips, pts


def closure_residual(robot: PinocchioRobot, q) -> np.ndarray:
    """Loop-closure residual ``tip − point`` (18,), m, docs/conventions.md order (Eq. 9)."""
    tips, pts = point_positions(robot, q)
    return (tips - pts).reshape(_N - 6)


def constraint_jacobian(robot: PinocchioRobot, q) -> np.ndarray:
    """Pinocchio's closure Jacobian (18, 24), world axes, columns in ctjax order."""
    m, d = robot.model, robot.data
    pin.computeJointJacobians(m, d, to_pinocchio_q(robot, q))  # also the joint placements
    for cm, cd in zip(robot.constraint_models, robot.constraint_datas, strict=True):
        cm.calc(m, d, cd)  # contact placements oMc1, oMc2 at this q
    J = pin.getConstraintsJacobian(m, d, robot.constraint_models, robot.constraint_datas)
    return _from_pin_matrix(robot, np.asarray(J))


def closure_drift(robot: PinocchioRobot, q, qd) -> np.ndarray:
    """``Ȧ q̇`` (18,), m/s²: the closures' relative point acceleration at ``q̈ = 0``
    (classical accelerations of the link tips minus those of A_i / C_i, world axes)."""
    m, d = robot.model, robot.data
    pin.forwardKinematics(m, d, to_pinocchio_q(robot, q), to_pinocchio_q(robot, qd), np.zeros(_N))
    pin.updateFramePlacements(m, d)
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    acc = [pin.getFrameClassicalAcceleration(m, d, f, lwa).linear
           for f in (*robot.tip_frames, *robot.point_frames)]
    return (np.array(acc[:6]) - np.array(acc[6:])).reshape(_N - 6)


def closed_motion(robot: PinocchioRobot, q, xad, xadd) -> tuple[np.ndarray, np.ndarray]:
    """``(q̇, q̈)`` (24,) each, ctjax order, that keep the loops closed, from Pinocchio's
    closure Jacobian and drift alone: ``A q̇ = 0``, ``A q̈ = −Ȧ q̇`` with the actuator
    rates ``xad`` and accelerations ``xadd`` (6,) given (Eq. 31 without ctjax).

    ``q`` (24,) must be closed (check with :func:`closure_residual`).
    """
    A = constraint_jacobian(robot, q)
    Jp, Ja = A[:, :18], A[:, 18:]
    xad, xadd = np.asarray(xad, float), np.asarray(xadd, float)
    qd = np.concatenate([-np.linalg.solve(Jp, Ja @ xad), xad])
    rhs = -closure_drift(robot, q, qd) - Ja @ xadd
    qdd = np.concatenate([np.linalg.solve(Jp, rhs), xadd])
    return qd, qdd


# ------------------------------------------------------------------ dynamics
def mass_matrix(robot: PinocchioRobot, q) -> np.ndarray:
    """Tree mass matrix (CRBA) (24, 24), ctjax coordinate order."""
    M = pin.crba(robot.model, robot.data, to_pinocchio_q(robot, q))
    M = np.triu(M) + np.triu(M, 1).T  # crba fills the upper triangle only
    return _from_pin_matrix(robot, M)


def gravity_vector(robot: PinocchioRobot, q) -> np.ndarray:
    """Generalized gravity ``∂U/∂q`` (24,), ctjax order."""
    g = pin.computeGeneralizedGravity(robot.model, robot.data, to_pinocchio_q(robot, q))
    return from_pinocchio_q(robot, g)


def inverse_dynamics(robot: PinocchioRobot, q, qd, qdd) -> tuple[np.ndarray, np.ndarray]:
    """Closed-loop inverse dynamics: efforts (6,) and closure reactions ``λ`` (18,).

    ``q``, ``qd``, ``qdd`` (24,) in ctjax order, a motion consistent with the loops.
    The tree's RNEA gives ``τ_tree = M q̈ + C q̇ + G`` (24,); the closed loop needs
    ``τ_tree = Bᵀ F̄ − Aᵀ λ`` (Eq. 26–30) with ``A`` Pinocchio's closure Jacobian and
    ``B`` the selection of the actuated coordinates, a square 24×24 solve for
    ``F̄ = [T1..3, F1..3]`` (N m, N) and ``λ`` (N, world axes; the force the link tip
    exerts on the base, rows 0–8, or on the platform, rows 9–17: docs/conventions.md's sign).
    """
    m, d = robot.model, robot.data
    tau = from_pinocchio_q(robot, pin.rnea(m, d, to_pinocchio_q(robot, q),
                                           to_pinocchio_q(robot, qd), to_pinocchio_q(robot, qdd)))
    A = constraint_jacobian(robot, q)
    K = np.concatenate([_B.T, -A.T], axis=1)  # (24, 24) unknowns [F_bar; lambda]
    sol = np.linalg.solve(K, tau)
    return sol[:6], sol[6:]


def forward_dynamics(robot: PinocchioRobot, q, qd, efforts, *, return_lambda: bool = False):
    """Constrained forward dynamics: ``q̈`` (24,) (ctjax order) from Pinocchio's
    ``constraintDynamics`` (the KKT system of the tree and the six closures).

    ``q``, ``qd`` (24,) a state consistent with the loops; ``efforts`` (6,)
    ``[T1..3, F1..3]`` (N m, N).  With ``return_lambda`` also the reactions ``λ`` (18,)
    in docs/conventions.md's sign (Pinocchio's constraint forces act on the link tips, which is
    ``−λ``).
    """
    m, d = robot.model, robot.data
    tau = to_pinocchio_q(robot, _B.T @ np.asarray(efforts, float))
    pin.initConstraintDynamics(m, d, robot.constraint_models, robot.constraint_datas)
    prox = pin.ProximalSettings(1e-14, 0.0, 1)  # mu = 0: the exact KKT solve, one pass
    a = pin.constraintDynamics(m, d, to_pinocchio_q(robot, q), to_pinocchio_q(robot, qd), tau,
                               robot.constraint_models, robot.constraint_datas, prox)
    qdd = from_pinocchio_q(robot, a)
    if not return_lambda:
        return qdd
    lam_pin = np.concatenate([np.asarray(f.linear) for f in _contact_forces(robot)])
    return qdd, -lam_pin


def _contact_forces(robot: PinocchioRobot):
    return [cd.contact_force for cd in robot.constraint_datas]


def inverse_dynamics_path(robot: PinocchioRobot, q, xad, xadd) -> tuple[np.ndarray, np.ndarray]:
    """Efforts (T, 6) and reactions ``λ`` (T, 18) along rows of closed configurations
    ``q`` (T, 24) and actuator rates / accelerations (T, 6): :func:`closed_motion`
    then :func:`inverse_dynamics`, row by row (Pinocchio only)."""
    q, xad, xadd = (np.asarray(a, float) for a in (q, xad, xadd))
    eff, lam = np.zeros((len(q), 6)), np.zeros((len(q), _N - 6))
    for k in range(len(q)):
        qd, qdd = closed_motion(robot, q[k], xad[k], xadd[k])
        eff[k], lam[k] = inverse_dynamics(robot, q[k], qd, qdd)
    return eff, lam
