"""The minimum-effort problem transcribed with CasADi's Opti stack and solved by IPOPT.

The same discretised problem as :mod:`ctjax.optimize`: efforts piecewise linear on the
same ``n_intervals`` (node values are the controls), one multiple-shooting segment per
interval made of the same RK4 steps (:meth:`ctjax.casadi_model.CasadiModel.segment`,
forward kinematics by a root finder at every stage, as in
:func:`ctjax.simulation.rk4_step`), the interior node states as variables with
continuity constraints, the start and the goal-at-rest states fixed, the limits as
bounds on the interior node states, and the exact integral of the piecewise-linear
square as the cost.  So the two optima agree to the solvers' tolerances, not only to
the discretisation error.  CasADi's AD supplies every derivative.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import casadi as ca
import numpy as np

from ctjax.casadi_model import CasadiModel
from ctjax.optimize import TrajOptProblem, initial_guess, start_state
from ctjax.params import Params

__all__ = ["IpoptResult", "IpoptBaseline", "solve_ipopt"]


class IpoptResult(NamedTuple):
    """IPOPT's answer: ``efforts`` (N+1, 6), ``nodes`` (N+1, 12), ``cost``, ``violation``
    (max-norm of continuity residuals and limit excesses, recomputed at the answer),
    ``iterations``, ``solve_s`` (IPOPT's wall time), ``build_s`` (building the NLP),
    ``status`` (IPOPT's return status), ``success``, and the per-iteration ``history``
    dict with ``cost``, ``violation`` (IPOPT's ``inf_pr``), ``grad_norm`` (``inf_du``)."""

    efforts: np.ndarray
    nodes: np.ndarray
    cost: float
    violation: float
    iterations: int
    solve_s: float
    build_s: float
    status: str
    success: bool
    history: dict


class IpoptBaseline:
    """The NLP built once for a problem; :meth:`solve` runs IPOPT for one goal.

    ``hessian``: ``"exact"`` (second derivatives by CasADi through the root finder) or
    ``"limited-memory"`` (L-BFGS).  ``tol``: IPOPT's ``tol`` and ``constr_viol_tol``.
    ``jit``: compile the NLP's functions to C (needs a C compiler; the first solve
    pays the compile, counted in ``build_s`` only if :meth:`solve` is called once).
    ``max_wall_time``: IPOPT's wall-clock limit per solve, s (None: no limit).
    """

    def __init__(self, params: Params, problem: TrajOptProblem | None = None, *,
                 hessian: str = "exact", tol: float = 1e-10, max_iter: int = 500,
                 print_level: int = 0, model: CasadiModel | None = None, jit: bool = False,
                 max_wall_time: float | None = None):
        t0 = time.perf_counter()
        problem = TrajOptProblem() if problem is None else problem
        self.params, self.problem = params, problem
        self.model = model or CasadiModel(params)
        n, h = problem.n_intervals, problem.h
        b_min, b_max, beta_max = (float(np.asarray(v)) for v in problem.limits(params))
        seg = self.model.segment(problem.steps_per_interval, problem.dt)
        F = seg.map(n, "serial")
        opti = ca.Opti()
        U = opti.variable(6, n + 1)
        Xi = opti.variable(12, n - 1) if n > 1 else None
        x0 = opti.parameter(12)
        xg = opti.parameter(12)
        XPg = opti.parameter(18, n)      # root-finder warm starts (do not move the answer)
        X = ca.horzcat(x0, Xi, xg) if n > 1 else ca.horzcat(x0, xg)
        Xend, _ = F(X[:, :n], XPg, U[:, :n], U[:, 1:])
        opti.subject_to(ca.vec(Xend - X[:, 1:]) == 0)
        if n > 1:
            opti.subject_to(opti.bounded(-beta_max, ca.vec(Xi[0:3, :]), beta_max))
            opti.subject_to(opti.bounded(b_min, ca.vec(Xi[3:6, :]), b_max))
        w = ca.DM(problem.weights)
        a, b = U[:, :n], U[:, 1:]
        cost = h / 3 * ca.sum1(ca.sum2(ca.repmat(w, 1, n) * (a * a + a * b + b * b)))
        opti.minimize(cost)
        plugin = {"print_time": False}
        if jit:  # generate C for the NLP functions and their derivatives, compile it
            plugin.update({"jit": True, "compiler": "shell",
                           "jit_options": {"flags": ["-O1"], "verbose": False}})
        self._plugin = plugin
        self._ipopt = {
            "tol": tol, "constr_viol_tol": tol, "print_level": print_level,
            "max_iter": max_iter, "hessian_approximation": hessian,
            "mu_strategy": "adaptive",
            **({} if max_wall_time is None else {"max_wall_time": float(max_wall_time)})}
        opti.solver("ipopt", plugin, self._ipopt)
        self._warm = False
        self.opti, self.U, self.Xi, self.x0, self.xg, self.XPg = opti, U, Xi, x0, xg, XPg
        self.cost, self.F = cost, F
        self.build_s = time.perf_counter() - t0

    def _set_warm(self, warm: bool) -> None:
        if warm == self._warm:
            return
        # Started at (near) a solution: a barrier parameter and bound pushes that keep the
        # start where it is (IPOPT's defaults move every variable 1 % off an active bound),
        # least-squares equality multipliers, bound multipliers from the barrier.
        extra = {"mu_strategy": "monotone", "mu_init": 1e-9, "bound_push": 1e-10,
                 "bound_frac": 1e-10, "slack_bound_push": 1e-10, "slack_bound_frac": 1e-10,
                 "constr_mult_init_max": 1e8, "bound_mult_init_method": "mu-based"}
        self.opti.solver("ipopt", self._plugin, {**self._ipopt, **(extra if warm else {})})
        self._warm = warm

    def solve(self, xa_goal, init=None, *, warm: bool = False) -> IpoptResult:
        """Solve for goal actuators ``xa_goal`` (6,); ``init`` = ``(efforts, nodes,
        xp_nodes)`` as from :func:`ctjax.optimize.initial_guess` (computed if omitted).

        ``warm=True``: ``init`` is (close to) a solution, e.g. ctjax's, and IPOPT should
        check it rather than start an interior-point path from it: barrier parameter
        1e-9 and bound pushes 1e-10 (see :meth:`_set_warm`).  A KKT point of this NLP
        then ends in a few iterations at the same cost."""
        self._set_warm(warm)
        p, prob, opti = self.params, self.problem, self.opti
        n = prob.n_intervals
        xa_goal = np.asarray(xa_goal, dtype=float)
        if init is None:
            init = initial_guess(p, prob, xa_goal)
        eff0, nodes0, xp0 = (np.asarray(v) for v in init)
        opti.set_value(self.x0, np.asarray(start_state(p, prob)))
        opti.set_value(self.xg, np.concatenate([xa_goal, np.zeros(6)]))
        opti.set_value(self.XPg, xp0[:-1].T)
        opti.set_initial(self.U, eff0.T)
        if self.Xi is not None:
            opti.set_initial(self.Xi, nodes0[1:-1].T)
        t0 = time.perf_counter()
        try:
            sol = opti.solve()
            dbg, success = sol, True
        except RuntimeError:  # not converged / infeasible: keep the last iterate
            dbg, success = opti.debug, False
        wall = time.perf_counter() - t0
        stats = dbg.stats()
        U = np.asarray(dbg.value(self.U)).reshape(6, n + 1).T
        Xi = (np.asarray(dbg.value(self.Xi)).reshape(12, n - 1).T if self.Xi is not None
              else np.zeros((0, 12)))
        nodes = np.vstack([np.asarray(start_state(p, prob))[None], Xi,
                           np.concatenate([xa_goal, np.zeros(6)])[None]])
        viol = self.violation(U, nodes, xp0[:-1])
        it = stats.get("iterations", {})
        hist = {"cost": list(it.get("obj", [])), "violation": list(it.get("inf_pr", [])),
                "grad_norm": list(it.get("inf_du", []))}
        return IpoptResult(U, nodes, float(dbg.value(self.cost)), viol,
                           int(stats.get("iter_count", len(hist["cost"]))),
                           float(stats.get("t_wall_total", wall)), self.build_s,
                           str(stats.get("return_status", "")), success, hist)

    def violation(self, U, nodes, xp_guess) -> float:
        """Max-norm of continuity residuals and limit excesses at ``(U, nodes)``."""
        n = self.problem.n_intervals
        Xend = np.asarray(self.F(nodes[:-1].T, xp_guess.T, U[:-1].T, U[1:].T)[0])
        c = np.abs(Xend - nodes[1:].T).max()
        b_min, b_max, beta_max = (float(np.asarray(v)) for v in self.problem.limits(self.params))
        inner = nodes[1:n] if n > 1 else np.zeros((0, 12))
        g = [0.0]
        if len(inner):
            g += [np.abs(inner[:, :3]).max() - beta_max, inner[:, 3:6].max() - b_max,
                  b_min - inner[:, 3:6].min()]
        return float(max(c, max(g)))


def solve_ipopt(params: Params, problem: TrajOptProblem, xa_goal, init=None,
                **options) -> IpoptResult:
    """Build the NLP and solve it once (see :class:`IpoptBaseline` for ``options``)."""
    return IpoptBaseline(params, problem, **options).solve(xa_goal, init)
