"""The CT-3RPRS RK4 step as one flat CasADi SX expression, for NLPs that CasADi differentiates.

:mod:`ctjax.casadi_model` states the model for checking (the Lagrangian's ``M``, ``Cq̇``, ``G``
and a ``rootfinder``); evaluated 4000 times per rollout in CasADi's virtual machine it is slow,
and the root finder's derivatives go through the implicit-function theorem node by node.  Here
the same model is rewritten for speed, still independent of the JAX code:

* the reduced model by Kane's equations (the projection of Newton–Euler onto the actuator
  velocities, equal to Eq. 31–36): with ``N = [−J_p⁻¹J_a; I]`` and per body the COM velocity
  Jacobian ``J_v``, the angular one ``J_ω`` (world frame, ``skew(ω) = ṘRᵀ``),
  ``M̃ = Σ m (J_vN)ᵀ(J_vN) + (J_ωN)ᵀ I_w (J_ωN)`` and
  ``bias = Σ m (J_vN)ᵀ a₀ + (J_ωN)ᵀ (I_w α₀ + ω × I_w ω) + Nᵀ∂U/∂q``, where ``a₀, α₀`` are the
  body accelerations at ``Ẍa = 0`` (``q̈₀ = [−J_p⁻¹Ȧq̇; 0]``), ``I_w = R I Rᵀ``;
* forward kinematics inside the step: a first-order predictor from the previous stage
  (``x_p + N_p ΔXa``) and ``newton`` Newton steps on the 18 loop constraints (the stages are
  0.5 ms apart, so the predictor is within about 1e-7 m and one step lands at round-off);
* the RK4 step of :func:`ctjax.simulation.rk4_step` (efforts linear over the step, the passive
  coordinates carried to the next stage).

Everything is SX (the 18×18 and 6×6 solves are symbolic), so the step, its Jacobians and
Hessians are flat expression graphs that CasADi can map over steps and compile to C.
Units: SI; conventions: ``docs/conventions.md``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ctjax.casadi_model import CasadiModel, _vee
from ctjax.params import Params

__all__ = ["SXModel"]


class SXModel:
    """SX functions of the robot with ``params`` as numbers.

    * ``acc(q (24,), xad (6,), u (6,)) -> (xadd (6,), Np (18, 6))``: Kane's reduced forward
      dynamics at a closed ``q`` and ``Np = −J_p⁻¹J_a`` (the passive velocity map);
    * ``newton(xp (18,), xa (6,)) -> xp (18,)``: one Newton step on the loop constraints;
    * ``closure(xp, xa) -> (18,)``: the loop constraints ``f([xp; xa])`` (m);
    * :meth:`step` builds ``rk4(x (12,), xp (18,), u0, u1) -> (x_next, xp_next)``.
    """

    def __init__(self, params: Params, *, newton: int = 1):
        self.n_newton = int(newton)
        values = {k: np.asarray(v, dtype=float) for k, v in params.to_dict().items()}
        P = {k: float(v) for k, v in values.items() if v.ndim == 0}
        I = {k: v for k, v in values.items() if v.ndim == 2}
        q = ca.SX.sym("q", 24)
        qd = ca.SX.sym("qd", 24)
        qdd = ca.SX.sym("qdd", 24)
        Rs, coms, masses, inertias, f = CasadiModel._bodies(P, I, q)
        xp, xa = ca.SX.sym("xp", 18), ca.SX.sym("xa", 6)
        fq = ca.Function("f", [q], [f])
        self.closure = ca.Function("closure", [xp, xa], [fq(ca.vertcat(xp, xa))])
        Jp_sym = ca.jacobian(f, q)[:, :18]
        jp = ca.Function("Jp", [q], [Jp_sym])
        qn = ca.vertcat(xp, xa)
        self.newton = ca.Function("newton", [xp, xa],
                                  [xp - ca.solve(jp(qn), fq(qn))])
        # Kane's equations
        A = ca.jacobian(f, q)
        Jp, Ja = A[:, :18], A[:, 18:]
        xad, u = ca.SX.sym("xad", 6), ca.SX.sym("u", 6)
        Np = -ca.solve(Jp, Ja)
        N = ca.vertcat(Np, ca.SX.eye(6))
        qdot = N @ xad
        Adq = ca.jtimes(ca.jtimes(f, q, qd), q, qd)        # Ȧq̇ (18,)
        adq = ca.Function("adq", [q, qd], [Adq])(q, qdot)
        qdd0 = ca.vertcat(-ca.solve(Jp, adq), ca.SX.zeros(6))
        Mt = ca.SX.zeros(6, 6)
        bias = ca.SX.zeros(6)
        grav = ca.SX.zeros(24)
        for R, com, m, Ib in zip(Rs, coms, masses, inertias, strict=True):
            v = ca.jtimes(com, q, qd)
            Rdot = ca.reshape(ca.jtimes(ca.reshape(R, 9, 1), q, qd), 3, 3)
            w = _vee(Rdot @ R.T)
            acc_lin = ca.jtimes(v, q, qd) + ca.jtimes(com, q, qdd)
            acc_ang = ca.jtimes(w, q, qd) + ca.jtimes(w, qd, qdd)
            body = ca.Function("body", [q, qd, qdd], [v, w, acc_lin, acc_ang])
            _, _, a0, al0 = body(q, qdot, qdd0)
            Jv = ca.jacobian(com, q) @ N                      # (3, 6)
            Jw = ca.jacobian(w, qd) @ N                       # (3, 6), w linear in qd
            om = Jw @ xad
            Iw = R @ ca.DM(Ib) @ R.T
            Mt = Mt + m * (Jv.T @ Jv) + Jw.T @ Iw @ Jw
            bias = bias + m * (Jv.T @ a0) + Jw.T @ (Iw @ al0 + ca.cross(om, Iw @ om))
            grav = grav + m * P["g"] * ca.jacobian(com[1], q).T
        bias = bias + N.T @ grav
        xadd = ca.solve(Mt, u - bias)
        self.acc = ca.Function("acc", [q, xad, u], [xadd, Np], ["q", "xad", "u"], ["xadd", "Np"],
                               {"cse": True})
        self.reduced = ca.Function("reduced", [q, xad], [Mt, bias], ["q", "xad"],
                                   ["M_tilde", "bias"], {"cse": True})

    def _fk(self, xp_prev, Np_prev, xa_prev, xa):
        xp = xp_prev + Np_prev @ (xa - xa_prev)   # first-order predictor
        for _ in range(self.n_newton):
            xp = self.newton(xp, xa)
        return xp

    def step(self, dt: float) -> ca.Function:
        """``rk4(x (12,), xp (18,), u0 (6,), u1 (6,)) -> (x_next (12,), xp_next (18,))``: one RK4
        step of ``dt`` s, efforts linear from ``u0`` to ``u1``; ``xp`` the passive coordinates
        closing the loops at ``x`` (used as they are), ``xp_next`` those at ``x_next``."""
        x, xp = ca.SX.sym("x", 12), ca.SX.sym("xp", 18)
        u0, u1 = ca.SX.sym("u0", 6), ca.SX.sym("u1", 6)
        um = 0.5 * (u0 + u1)

        def stage(xs, xp_s, u):
            a, Np = self.acc(ca.vertcat(xp_s, xs[:6]), xs[6:], u)
            return ca.vertcat(xs[6:], a), Np

        k1, N1 = stage(x, xp, u0)
        x2 = x + 0.5 * dt * k1
        p2 = self._fk(xp, N1, x[:6], x2[:6])
        k2, N2 = stage(x2, p2, um)
        x3 = x + 0.5 * dt * k2
        p3 = self._fk(p2, N2, x2[:6], x3[:6])
        k3, N3 = stage(x3, p3, um)
        x4 = x + dt * k3
        p4 = self._fk(p3, N3, x3[:6], x4[:6])
        k4, N4 = stage(x4, p4, u1)
        xn = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        pn = self._fk(p4, N4, x4[:6], xn[:6])
        return ca.Function("rk4_sx", [x, xp, u0, u1], [xn, pn], ["x", "xp", "u0", "u1"],
                           ["x_next", "xp_next"], {"cse": True, "max_num_dir": 4})
