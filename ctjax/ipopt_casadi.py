"""The minimum-effort problem written for CasADi + IPOPT the way CasADi is meant to be used.

The same discretised problem as :mod:`ctjax.optimize` (the same intervals, RK4 steps, efforts
linear over each interval, exact cost, the start and goal-at-rest states fixed, the limits
as bounds on the interior node states), transcribed for CasADi:

* the RK4 step one flat SX expression (:class:`ctjax.casadi_step.SXModel`: Kane's reduced
  dynamics, forward kinematics by a predictor and a fixed number of Newton steps), so CasADi
  differentiates it as an expression graph instead of through a ``rootfinder`` node;
* the loop closure at the interior nodes as algebraic variables of the NLP: the passive
  coordinates ``xp_k`` (18 each) with ``f(xp_k, Xa_k) = 0`` as constraints, so that each
  segment starts from a closed configuration without an inner solve;
* a segment is the step ``mapaccum``-ed over its RK4 steps, all segments one ``map``; the
  constraint Jacobian is block-sparse (multiple shooting);
* ``hessian``: ``"gauss-newton"`` (the cost's exact Hessian only, as ctjax's default SQP:
  the constant ``2H``, no second derivatives of the dynamics), ``"exact"`` (CasADi's
  Lagrangian Hessian through the steps), or ``"limited-memory"`` (IPOPT's L-BFGS);
* ``jit``: compile the NLP's functions to C (needs a C compiler).

Started from :func:`ctjax.optimize.initial_guess`, its passive coordinates as the start of the
``xp_k``.  Units: SI.
"""

from __future__ import annotations

import time

import casadi as ca
import jax.numpy as jnp
import numpy as np

from ctjax.casadi_step import SXModel
from ctjax.ipopt_baseline import IpoptResult
from ctjax.optimize import TrajOptProblem, effort_hessian, initial_guess, start_state
from ctjax.params import Params

__all__ = ["CASADI_HESSIANS", "CasadiIpopt"]

CASADI_HESSIANS = ("gauss-newton", "exact", "limited-memory")


class CasadiIpopt:
    """The NLP built once for a problem; :meth:`solve` runs IPOPT for one goal.

    ``newton``: Newton steps of forward kinematics per RK4 stage (default: 1 for steps up to
    2 ms, whose stages are close enough for the predictor, else 3).  ``tol``: IPOPT's ``tol``
    and ``constr_viol_tol``.  ``max_wall_time``: IPOPT's wall-clock limit per solve, s.
    """

    def __init__(self, params: Params, problem: TrajOptProblem | None = None, *,
                 hessian: str = "gauss-newton", tol: float = 1e-10, max_iter: int = 500,
                 print_level: int = 0, newton: int | None = None, jit: bool = False,
                 max_wall_time: float | None = None):
        if hessian not in CASADI_HESSIANS:
            raise ValueError(f"CasadiIpopt: hessian must be one of {CASADI_HESSIANS}, got {hessian!r}")
        t0 = time.perf_counter()
        problem = TrajOptProblem() if problem is None else problem
        self.params, self.problem, self.hessian = params, problem, hessian
        n, m, dt = problem.n_intervals, problem.steps_per_interval, problem.dt
        newton = (1 if dt <= 2e-3 else 3) if newton is None else newton
        self.model = SXModel(params, newton=newton)
        step = self.model.step(dt)
        # one segment: m steps, efforts linear from u0 to u1 over the interval
        x0, xp0 = ca.MX.sym("x0", 12), ca.MX.sym("xp0", 18)
        u0, u1 = ca.MX.sym("u0", 6), ca.MX.sym("u1", 6)
        a = ca.DM(np.arange(m)[None, :] / m)
        b = ca.DM(np.arange(1, m + 1)[None, :] / m)
        acc = step.mapaccum("steps", m, [0, 1], [0, 1])
        Xs, XPs = acc(x0, xp0, u0 @ (1 - a) + u1 @ a, u0 @ (1 - b) + u1 @ b)
        seg = ca.Function("segment", [x0, xp0, u0, u1], [Xs[:, -1], XPs[:, -1]],
                          ["x0", "xp0", "u0", "u1"], ["x_end", "xp_end"])
        self.segments = seg.map(n)
        # decision vector w = [U (6(n+1)), Xi (12(n-1)), XPi (18(n-1))], column-major blocks
        nu, nx, npv = 6 * (n + 1), 12 * (n - 1), 18 * (n - 1)
        self.sizes = (nu, nx, npv)
        w = ca.MX.sym("w", nu + nx + npv)
        U = ca.reshape(w[:nu], 6, n + 1)
        Xi = ca.reshape(w[nu:nu + nx], 12, n - 1)
        XPi = ca.reshape(w[nu + nx:], 18, n - 1)
        pv = ca.MX.sym("p", 12 + 12 + 18)   # start state, goal state, passives at the start
        xs, xg, xps = pv[:12], pv[12:24], pv[24:]
        X = ca.horzcat(xs, Xi, xg)
        XP = ca.horzcat(xps, XPi)
        Xend, _ = self.segments(X[:, :n], XP, U[:, :n], U[:, 1:])
        cont = ca.vec(Xend - X[:, 1:])
        closure = ca.vec(self.model.closure.map(n - 1)(XPi, Xi[:6, :])) if n > 1 else ca.MX()
        g = ca.vertcat(cont, closure)
        Hm = effort_hessian(problem)
        self._Hm = Hm
        uu = w[:nu]   # node-major order of effort_hessian = column-major U
        f = ca.bilin(ca.DM(Hm), uu, uu)
        self._cost = ca.Function("cost", [w], [f])
        self._g = ca.Function("g", [w, pv], [cont, closure])
        self._w, self._pv = w, pv
        nlp = {"x": w, "p": pv, "f": f, "g": g}
        ipopt = {"tol": tol, "constr_viol_tol": tol, "print_level": print_level,
                 "max_iter": max_iter, "mu_strategy": "adaptive",
                 "hessian_approximation": "limited-memory" if hessian == "limited-memory" else "exact",
                 **({} if max_wall_time is None else {"max_wall_time": float(max_wall_time)})}
        opts = {"print_time": False, "ipopt": ipopt}
        if hessian == "gauss-newton":   # σ ∇²E only: constant, on the efforts' block
            sig = ca.MX.sym("sigma")
            lam = ca.MX.sym("lam_g", g.shape[0])
            Hfull = np.zeros((w.shape[0], w.shape[0]))
            Hfull[:nu, :nu] = 2 * Hm
            rows, cols = np.nonzero(np.triu(Hfull))
            sp = ca.Sparsity.triplet(w.shape[0], w.shape[0], rows.tolist(), cols.tolist())
            r_sp, c_sp = sp.get_triplet()   # the pattern's own (column-major) order
            Htri = ca.DM(sp, Hfull[np.asarray(r_sp), np.asarray(c_sp)])
            opts["hess_lag"] = ca.Function("hess_gn", [w, pv, sig, lam], [sig * Htri])
        if jit:
            opts.update({"jit": True, "compiler": "shell",
                         "jit_options": {"flags": ["-O1"], "verbose": False}})
        self.solver = ca.nlpsol("casadi_ipopt", "ipopt", nlp, opts)
        b_min, b_max, beta_max = (float(np.asarray(v)) for v in problem.limits(params))
        lo = np.full(w.shape[0], -np.inf)
        hi = np.full(w.shape[0], np.inf)
        for k in range(n - 1):
            base = nu + 12 * k
            lo[base:base + 3], hi[base:base + 3] = -beta_max, beta_max
            lo[base + 3:base + 6], hi[base + 3:base + 6] = b_min, b_max
        self.lbx, self.ubx = lo, hi
        self.build_s = time.perf_counter() - t0

    def solve(self, xa_goal, init=None) -> IpoptResult:
        """Solve for goal actuators ``xa_goal`` (6,) from ``init`` = ``(efforts, nodes,
        xp_nodes)`` as from :func:`ctjax.optimize.initial_guess` (computed if omitted).
        ``violation``: the max-norm of the continuity and loop-closure residuals and the
        limits' excess at the answer, in this model."""
        p, prob = self.params, self.problem
        n = prob.n_intervals
        nu, nx, npv = self.sizes
        xa_goal = np.asarray(xa_goal, dtype=float)
        if init is None:
            init = initial_guess(p, prob, jnp.asarray(xa_goal))
        eff0, nodes0, xp0 = (np.asarray(v) for v in init)
        x_start = np.asarray(start_state(p, prob))
        xp_start = xp0[0]
        for _ in range(3):  # the start's passives to round-off (the guess is already closed)
            xp_start = np.asarray(self.model.newton(xp_start, x_start[:6])).ravel()
        pv = np.concatenate([x_start, xa_goal, np.zeros(6), xp_start])
        w0 = np.concatenate([eff0.reshape(-1), nodes0[1:-1].reshape(-1), xp0[1:-1].reshape(-1)])
        t0 = time.perf_counter()
        sol = self.solver(x0=w0, p=pv, lbx=self.lbx, ubx=self.ubx, lbg=0.0, ubg=0.0)
        wall = time.perf_counter() - t0
        stats = self.solver.stats()
        ws = np.asarray(sol["x"]).ravel()
        U = ws[:nu].reshape(n + 1, 6)
        Xi = ws[nu:nu + nx].reshape(n - 1, 12)
        nodes = np.vstack([x_start[None], Xi, np.concatenate([xa_goal, np.zeros(6)])[None]])
        cont, clo = (np.asarray(v) for v in self._g(ws, pv))
        excess = max(0.0, float(np.max(self.lbx - ws)), float(np.max(ws - self.ubx)))
        viol = float(max(np.max(np.abs(cont)), np.max(np.abs(clo), initial=0.0), excess))
        it = stats.get("iterations", {})
        hist = {"cost": list(it.get("obj", [])), "violation": list(it.get("inf_pr", [])),
                "grad_norm": list(it.get("inf_du", []))}
        return IpoptResult(U, nodes, float(sol["f"]), viol,
                           int(stats.get("iter_count", len(hist["cost"]))),
                           float(stats.get("t_wall_total", wall)), self.build_s,
                           str(stats.get("return_status", "")), bool(stats.get("success", False)),
                           hist)
