"""The CT-3RPRS dynamics in CasADi symbols: an independent model for the IPOPT baseline.

Written separately from the JAX code (the same robot description, :mod:`ctjax.robot`, and
``docs/conventions.md``, not the same functions), so that agreeing with ctjax's numbers is a third independent check:

* geometry: body frames of the 14 bodies and the 18 loop constraints ``f(q)`` (Eq. 1–9);
* Euler–Lagrange (Eq. 22–29): kinetic energy ``T`` from the COM velocities and the
  angular velocities ``skew(ω) = Ṙ Rᵀ`` (by CasADi's AD), ``M = ∂²T/∂q̇²``,
  ``C q̇ = (∂²T/∂q̇∂q) q̇ − ∂T/∂q``, ``G = ∂U/∂q``;
* the reduced model (Eq. 31–36): ``N = [−J_p⁻¹ J_a; I]``, ``Ṅ Ẋa = [−J_p⁻¹ Ȧq̇; 0]``,
  ``M̃ = NᵀMN``, ``bias = Nᵀ(M ṄẊa + Cq̇ + G)``, ``Ẍa = M̃⁻¹(F̄ − bias)``;
* forward kinematics by ``casadi.rootfinder`` (Newton) on the 18 passive coordinates,
  so the state is ``[Xa, Ẋa]`` as in :mod:`ctjax.simulation`, and an RK4 step with
  efforts linear over the step that mirrors :func:`ctjax.simulation.rk4_step`.

The element-wise expressions are SX; the linear solves and the root finder are MX
nodes (numeric, differentiable by the implicit-function theorem).  Units: SI.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ctjax import robot
from ctjax.params import Params

__all__ = ["CasadiModel", "newton_euler"]


def _rx(a):
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))


def _ry(a):
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))


def _rz(a):
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))


def _H(R, p):
    return ca.vertcat(ca.horzcat(R, p), ca.DM([[0, 0, 0, 1]]))


def _T(p):
    return _H(ca.DM.eye(3), ca.vertcat(*p))


def _R4(R):
    return _H(R, ca.DM.zeros(3, 1))


def _dh(theta, d, a, alpha):
    return _R4(_rz(theta)) @ _T([0, 0, d]) @ _T([a, 0, 0]) @ _R4(_rx(alpha))


def _pose(x):
    return _H(_rz(x[5]) @ _ry(x[4]) @ _rx(x[3]), x[0:3])


def _vee(S):
    W = 0.5 * (S - S.T)
    return ca.vertcat(W[2, 1], W[0, 2], W[1, 0])


def _rates(R, com, Ib, q, qd):
    """A body's COM velocity ``v``, angular velocity ``ω`` (world frame, ``skew(ω) = ṘRᵀ``) and
    world inertia ``R I Rᵀ`` along ``q̇``."""
    v = ca.jtimes(com, q, qd)
    Rdot = ca.reshape(ca.jtimes(ca.reshape(R, 9, 1), q, qd), 3, 3)
    return v, _vee(Rdot @ R.T), R @ ca.DM(Ib) @ R.T


def _numbers(params: Params):
    """``(scalars, inertias)``: the parameters as Python floats and 3×3 arrays."""
    values = {k: np.asarray(v, dtype=float) for k, v in params.to_dict().items()}
    return ({k: float(v) for k, v in values.items() if v.ndim == 0},
            {k: v for k, v in values.items() if v.ndim == 2})


def newton_euler(params: Params) -> ca.Function:
    """The loop constraints and the equations of motion of the 24 coordinates as residuals,
    one SX function without linear solves (for :mod:`ctjax.ipopt_casadi`, whose every RK4
    stage then stays a small expression):

    ``newton_euler(q (24,), qd (24,), qdd (24,), lam (18,)) -> (f (18,), A q̇ (18,),
    Aᵀλ (24,), A q̈ (18,), Ȧq̇ (18,), tau (24,))`` with ``tau = M q̈ + C q̇ + G`` by
    Newton–Euler projected on the coordinates (the virtual work of Eq. 37–40 for all 24):
    per body ``J_vᵀ(m a + m g e_y) + J_ωᵀ(I_w α + ω × I_w ω)``, ``a`` and ``α`` the COM and
    angular accelerations, ``J_v = ∂c/∂q``, ``J_ω = ∂ω/∂q̇`` (world frame, ``skew(ω) =
    ṘRᵀ``).  The constrained dynamics (Eq. 26–30) are then ``tau + Aᵀλ = [0; F̄]`` with the
    loop constraints differentiated twice, ``A q̈ + Ȧq̇ = 0``.  Units: SI, ``y`` up
    (``docs/conventions.md``)."""
    P, I = _numbers(params)
    q, qd, qdd = ca.SX.sym("q", 24), ca.SX.sym("qd", 24), ca.SX.sym("qdd", 24)
    lam = ca.SX.sym("lam", 18)
    Rs, coms, masses, inertias, f = CasadiModel._bodies(P, I, q)
    tau = ca.SX.zeros(24)
    for R, com, m, Ib in zip(Rs, coms, masses, inertias, strict=True):
        v, w, Iw = _rates(R, com, Ib, q, qd)
        a = ca.jtimes(v, q, qd) + ca.jtimes(com, q, qdd)
        alpha = ca.jtimes(w, q, qd) + ca.jtimes(w, qd, qdd)
        force = m * a + ca.vertcat(0, m * P["g"], 0)
        torque = Iw @ alpha + ca.cross(w, Iw @ w)
        tau = tau + ca.jtimes(com, q, force, True) + ca.jtimes(w, qd, torque, True)
    fd = ca.jtimes(f, q, qd)
    return ca.Function("newton_euler", [q, qd, qdd, lam],
                       [f, fd, ca.jtimes(f, q, lam, True), ca.jtimes(f, q, qdd),
                        ca.jtimes(fd, q, qd), tau],
                       ["q", "qd", "qdd", "lam"], ["f", "A_qd", "At_lam", "A_qdd", "Adot_qd", "tau"],
                       {"cse": True})


class CasadiModel:
    """CasADi functions of the robot with parameters ``params`` baked in as numbers.

    Functions (``casadi.Function``; column vectors):

    * ``f(q) -> (18,)`` loop constraints; ``A(q) -> (18, 24)``;
    * ``lagrange(q, qd) -> (M (24, 24), Cqd (24,), G (24,), Adot_qd (18,))``;
    * ``reduced(q, xad) -> (M_tilde (6, 6), bias (6,), G_tilde (6,))`` at a closed ``q``;
    * ``fk(xp_guess (18,), xa (6,)) -> xp (18,)`` (Newton, rootfinder);
    * ``xdot(x (12,), u (6,), xp_guess (18,)) -> (xdot (12,), xp (18,))``;
    * ``rk4(x, xp_guess, u0, u1, dt) -> (x_next, xp_next)``.
    """

    def __init__(self, params: Params, *, fk_tol: float = 1e-13):
        P, I = _numbers(params)
        self.P = P
        q = ca.SX.sym("q", 24)
        qd = ca.SX.sym("qd", 24)
        Rs, coms, masses, inertias, f = self._bodies(P, I, q)
        self.f = ca.Function("f", [q], [f], ["q"], ["f"])
        A = ca.jacobian(f, q)
        self.A = ca.Function("A", [q], [A], ["q"], ["A"])
        # Kinetic and potential energies (Eq. 22–25)
        Tk = 0
        U = 0
        for R, com, m, Ib in zip(Rs, coms, masses, inertias, strict=True):
            v, w, Iw = _rates(R, com, Ib, q, qd)
            Tk = Tk + 0.5 * m * ca.dot(v, v) + 0.5 * ca.dot(w, Iw @ w)
            U = U + m * P["g"] * com[1]
        M = ca.hessian(Tk, qd)[0]
        dT_dqd = ca.gradient(Tk, qd)
        Cqd = ca.jtimes(dT_dqd, q, qd) - ca.gradient(Tk, q)
        G = ca.gradient(U, q)
        Adq = ca.jtimes(ca.jtimes(f, q, qd), q, qd)
        self.lagrange = ca.Function("lagrange", [q, qd], [M, Cqd, G, Adq],
                                    ["q", "qd"], ["M", "Cqd", "G", "Adot_qd"])
        self.energies = ca.Function("energies", [q, qd], [Tk, U], ["q", "qd"], ["T", "U"])
        # Reduced model (MX: numeric linear solves)
        qm = ca.MX.sym("q", 24)
        xad = ca.MX.sym("xad", 6)
        Am = self.A(qm)
        Jp, Ja = Am[:, :18], Am[:, 18:]
        N = ca.vertcat(-ca.solve(Jp, Ja), ca.MX.eye(6))
        qdm = N @ xad
        Mm, Cm, Gm, Adm = self.lagrange(qm, qdm)
        Nd_xad = ca.vertcat(-ca.solve(Jp, Adm), ca.MX.zeros(6, 1))
        Mt = N.T @ Mm @ N
        Gt = N.T @ Gm
        bias = N.T @ (Mm @ Nd_xad + Cm) + Gt
        self.reduced = ca.Function("reduced", [qm, xad], [Mt, bias, Gt],
                                   ["q", "xad"], ["M_tilde", "bias", "G_tilde"])
        # Forward kinematics: Newton on f([xp; xa]) = 0 for the 18 passives
        xp = ca.MX.sym("xp", 18)
        xa = ca.MX.sym("xa", 6)
        res = ca.Function("fk_res", [xp, xa], [self.f(ca.vertcat(xp, xa))])
        # "fast_newton": plain Newton that CasADi can also generate C code for
        self.fk = ca.rootfinder("fk", "fast_newton", res,
                                {"abstol": fk_tol, "abstolStep": 1e-15, "max_iter": 30,
                                 "error_on_fail": False})
        # State derivative and one RK4 step
        x = ca.MX.sym("x", 12)
        u = ca.MX.sym("u", 6)
        guess = ca.MX.sym("xp_guess", 18)
        xp_s = self.fk(guess, x[:6])
        Mt_s, bias_s, _ = self.reduced(ca.vertcat(xp_s, x[:6]), x[6:])
        xdd = ca.solve(Mt_s, u - bias_s)
        self.xdot = ca.Function("xdot", [x, u, guess], [ca.vertcat(x[6:], xdd), xp_s],
                                ["x", "u", "xp_guess"], ["xdot", "xp"])
        u0 = ca.MX.sym("u0", 6)
        u1 = ca.MX.sym("u1", 6)
        dt = ca.MX.sym("dt")
        um = 0.5 * (u0 + u1)
        k1, p1 = self.xdot(x, u0, guess)
        k2, p2 = self.xdot(x + 0.5 * dt * k1, um, p1)
        k3, p3 = self.xdot(x + 0.5 * dt * k2, um, p2)
        k4, p4 = self.xdot(x + dt * k3, u1, p3)
        xn = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        self.rk4 = ca.Function("rk4", [x, guess, u0, u1, dt], [xn, p4],
                               ["x", "xp_guess", "u0", "u1", "dt"], ["x_next", "xp_next"])

    @staticmethod
    def _frames(P, q):
        """The frames of :data:`ctjax.robot.FRAMES`: 4×4 SX for Q and P, lists of 3 per leg."""
        H_Q, H_P = _pose(q[0:6]), _pose(q[6:12])
        au, ad, beta, b = q[12:15], q[15:18], q[18:21], q[21:24]
        angle = {"Lu": au, "Ld": ad}
        H = {"Q": [H_Q], "P": [H_P], "RA": [], "SA": [], "Lu": [], "Ld": []}
        for i, gm in enumerate(robot.LEG_ANGLES):
            H_leg = H_P @ _R4(ca.DM(_ry(gm)))
            H["RA"].append(H_leg @ _T([0, 0, P["r_p"]]) @ _R4(_rz(beta[i])))
            H["SA"].append(H_leg @ _T([0, 0, b[i]]) @ _R4(_rz(beta[i])))
            for link in ("Lu", "Ld"):
                H[link].append(H_leg @ _dh(beta[i] + robot.HINGE_THETA[link], b[i], -P["h_r"],
                                           -math.pi / 2) @ _R4(_rz(angle[link][i])))
        return H

    @staticmethod
    def _bodies(P, I, q):
        """Rotations, COMs, masses, inertias of the 14 bodies (order
        :data:`ctjax.robot.BODY_NAMES`) and f(q) (order :data:`ctjax.robot.CLOSURES`)."""
        H = CasadiModel._frames(P, q)
        Rs, coms, masses, inertias = [], [], [], []
        for body in robot.BODIES:
            c = ca.DM(robot.vector(body.com, P))
            for Hb in H[body.frame]:
                Rs.append(Hb[:3, :3])
                coms.append(Hb[:3, :3] @ c + Hb[:3, 3] if np.any(np.asarray(c)) else Hb[:3, 3])
                masses.append(P[body.mass])
                inertias.append(I[body.inertia])
        f = []
        for cl in robot.CLOSURES:
            frame, spec = robot.POINTS[cl.point]
            for i, gm in enumerate(robot.LEG_ANGLES):
                point = ca.DM(_ry(gm)) @ ca.DM(robot.vector(spec, P))
                if frame == "Q":
                    point = H["Q"][0][:3, :3] @ point + H["Q"][0][:3, 3]
                H_L = H[cl.link][i]
                f.append(H_L[:3, 3] + P[cl.length] * H_L[:3, 1] - point)
        return Rs, coms, masses, inertias, ca.vertcat(*f)

    def segment(self, m: int, dt: float) -> ca.Function:
        """Φ(x0 (12,), xp0 (18,), u0 (6,), u1 (6,)) -> (x_end, xp_end): ``m`` RK4 steps of
        ``dt`` s with efforts linear from ``u0`` to ``u1`` over the ``m`` steps."""
        x0 = ca.MX.sym("x0", 12)
        xp0 = ca.MX.sym("xp0", 18)
        u0 = ca.MX.sym("u0", 6)
        u1 = ca.MX.sym("u1", 6)
        x, xp = x0, xp0
        for j in range(m):
            a, b = j / m, (j + 1) / m
            x, xp = self.rk4(x, xp, u0 + a * (u1 - u0), u0 + b * (u1 - u0), dt)
        return ca.Function("segment", [x0, xp0, u0, u1], [x, xp],
                           ["x0", "xp0", "u0", "u1"], ["x_end", "xp_end"])
