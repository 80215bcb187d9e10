"""The minimum-effort problem written for CasADi + IPOPT as CasADi is meant to be used: lifted.

The same discretised problem as :mod:`ctjax.optimize` (the same intervals, RK4 steps, efforts
linear over each interval, exact cost, the start and goal-at-rest states fixed, the limits as
bounds on the interior node states), transcribed so that every function CasADi differentiates
is small and IPOPT sees the sparsity:

* every RK4 stage of every step has variables of its own, ``z = [x_p (18), ẋ_p (18),
  q̈ (24), λ (18)]``, and the equations of the constrained dynamics at that stage
  (:func:`ctjax.casadi_model.newton_euler`): ``f(q) = 0``, ``A q̇ = 0``,
  ``tau + Aᵀλ = [0; F̄]``, ``A q̈ + Ȧq̇ = 0``.  They are what ctjax's RK4 step solves at each
  stage (forward kinematics, the passive velocities, the forward dynamics), stated as
  constraints instead of solved inside the step, so no expression holds a linear solve;
* the state ``[Xa, Ẋa]`` after every step is a variable too, with the RK4 update as its
  constraint (the state at the nodes, every ``steps_per_interval`` steps, carries the limits);
* IPOPT's constraint Jacobian (``jac_g``) is one step's SX Jacobian mapped over the steps, its
  nonzeros placed into the global pattern by index.  Left to itself, CasADi's MX
  differentiation through the mapped step takes one forward sweep of the step per colour of the
  Jacobian (about 350), an order of magnitude slower;
* ``hessian``: ``"gauss-newton"`` (the cost's constant ``2H`` only, as ctjax's default SQP;
  passed as ``hess_lag``) or ``"limited-memory"`` (IPOPT's L-BFGS);
* MUMPS with pivot tolerance ``1e-2`` and the QAMD ordering (IPOPT's defaults: 1e-6 and
  automatic): with 1 ms steps the defaults misjudged the inertia of the KKT matrix, and IPOPT
  regularised every step and stalled (docs/optimisation.md, Baselines).

At a solution the stage variables are those of ctjax's RK4 step, so the optimum is the same.
Started from :func:`ctjax.optimize.initial_guess` with every segment simulated from its node
under the start's efforts (:meth:`CasadiIpopt.start`, in this module's own model), so the
start's continuity defects are the shooting ones.  Units: SI; conventions:
``docs/conventions.md``.
"""

from __future__ import annotations

import time

import casadi as ca
import jax.numpy as jnp
import numpy as np

from ctjax.casadi_model import newton_euler
from ctjax.ipopt_baseline import IpoptResult
from ctjax.optimize import TrajOptProblem, effort_hessian, initial_guess, start_state
from ctjax.params import Params

__all__ = ["BYTES_PER_STEP", "CASADI_HESSIANS", "CasadiIpopt", "STAGE_SIZE"]

CASADI_HESSIANS = ("gauss-newton", "limited-memory")
STAGE_SIZE = 78   # per RK4 stage: x_p 18, ẋ_p 18, q̈ 24, λ 18
_STEP = 12 + 12 + 6 + 6 + 4 * STAGE_SIZE   # one step's inputs: x, x_next, U_k, U_k+1, 4 stages
# The stage's unknowns and equations in block-triangular order: x_p (loop constraints), ẋ_p
# (velocity constraints), (q̈, λ) (dynamics and acceleration constraints)
_BLOCKS = (slice(0, 18), slice(18, 36), slice(36, STAGE_SIZE))
_QDD_ACTUATED = slice(36 + 18, 36 + 24)   # Ẍa within a stage's unknowns
# Peak memory of a solve per RK4 step, rounded up: the NLP, its Jacobian and MUMPS's factors
# (measured: 1.40 GB for 500 steps, 2.21 GB for 1000, about 0.6 GB of it the process)
BYTES_PER_STEP = 2 * 2**20


class CasadiIpopt:
    """The lifted NLP built once for a problem; :meth:`solve` runs IPOPT for one goal.

    ``tol``: IPOPT's ``tol`` and ``constr_viol_tol``.  ``max_wall_time``: IPOPT's wall-clock
    limit per solve, s.  ``ipopt_options``: more IPOPT options (they override these).

    Attributes: ``sizes = (nu, nx, nz)`` (efforts, step states, stage variables in the decision
    vector ``w = [U, S_1..S_{K-1}, Z_0..Z_{K-1}]`` of ``K`` steps), ``step_residual(v (348,),
    ab (2,)) -> (324,)`` (one step's 4 × 78 stage equations and its 12 state rows, ``v =
    [x, x_next, U_k, U_k+1, z_1..z_4]``, ``ab`` the step's start and end as fractions of its
    interval), ``constraints(w, p) -> g``, ``build_s``.
    """

    def __init__(self, params: Params, problem: TrajOptProblem | None = None, *,
                 hessian: str = "gauss-newton", tol: float = 1e-10, max_iter: int = 500,
                 print_level: int = 0, max_wall_time: float | None = None,
                 ipopt_options: dict | None = None):
        if hessian not in CASADI_HESSIANS:
            raise ValueError(f"CasadiIpopt: hessian must be one of {CASADI_HESSIANS}, got {hessian!r}")
        t0 = time.perf_counter()
        problem = TrajOptProblem() if problem is None else problem
        self.params, self.problem, self.hessian = params, problem, hessian
        n, m, dt = problem.n_intervals, problem.steps_per_interval, problem.dt
        K = n * m
        ne = newton_euler(params)

        def stage(xs, z, u):
            """The 78 stage equations at state ``xs`` (12,) and its derivative ``[Ẋa, Ẍa]``."""
            q = ca.vertcat(z[0:18], xs[:6])
            qd = ca.vertcat(z[18:36], xs[6:])
            qdd, lam = z[36:60], z[60:78]
            f, Aqd, Atl, Aqdd, Adq, tau = ne(q, qd, qdd, lam)
            r = ca.vertcat(f, Aqd, tau + Atl - ca.vertcat(ca.SX.zeros(18), u), Aqdd + Adq)
            return r, ca.vertcat(xs[6:], qdd[18:])

        x, xn = ca.SX.sym("x", 12), ca.SX.sym("x_next", 12)
        Uk, Uk1, ab = ca.SX.sym("U_k", 6), ca.SX.sym("U_k1", 6), ca.SX.sym("ab", 2)
        zs = ca.SX.sym("z", 4 * STAGE_SIZE)
        Z = ca.reshape(zs, STAGE_SIZE, 4)
        u0 = (1 - ab[0]) * Uk + ab[0] * Uk1
        u1 = (1 - ab[1]) * Uk + ab[1] * Uk1
        um = 0.5 * (u0 + u1)
        r1, k1 = stage(x, Z[:, 0], u0)
        r2, k2 = stage(x + 0.5 * dt * k1, Z[:, 1], um)
        r3, k3 = stage(x + 0.5 * dt * k2, Z[:, 2], um)
        r4, k4 = stage(x + dt * k3, Z[:, 3], u1)
        r = ca.vertcat(r1, r2, r3, r4, xn - (x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)))
        v = ca.vertcat(x, xn, Uk, Uk1, zs)
        self.step_residual = ca.Function("step_residual", [v, ab], [r], {"cse": True})
        Jl = ca.jacobian(r, v)
        step_jac = ca.Function("step_jacobian", [v, ab], [Jl.nz[:]], {"cse": True})
        # the start's stage solve: the equations are block triangular in x_p, ẋ_p and (q̈, λ);
        # per block its rows and their Jacobian in its own unknowns, over all segments at once
        xs1, z1, uu = ca.SX.sym("xs", 12), ca.SX.sym("z", STAGE_SIZE), ca.SX.sym("u", 6)
        rs1, _ = stage(xs1, z1, uu)
        self._blocks = tuple(
            ca.Function("stage_block", [xs1, z1, uu], [rs1[b], ca.jacobian(rs1[b], z1[b])],
                        {"cse": True}).map(n) for b in _BLOCKS)

        # ---- decision vector and the gather of every step's inputs from [w; p]
        nu, nx, nz = 6 * (n + 1), 12 * (K - 1), 4 * STAGE_SIZE * K
        self.sizes = (nu, nx, nz)
        nw = nu + nx + nz
        j = np.arange(K)
        k = j // m
        state_col = lambda i: nu + 12 * (i - 1)   # noqa: E731  (S_i, 1 <= i <= K-1)
        col = np.empty((_STEP, K), dtype=np.int64)   # the column in w of each step input, -1: in p
        ramp = np.arange(12)[:, None]
        col[:12] = np.where(j >= 1, state_col(j) + ramp, -1)
        col[12:24] = np.where(j + 1 <= K - 1, state_col(j + 1) + ramp, -1)
        col[24:30] = 6 * k + np.arange(6)[:, None]
        col[30:36] = 6 * (k + 1) + np.arange(6)[:, None]
        col[36:] = nu + nx + 4 * STAGE_SIZE * j + np.arange(4 * STAGE_SIZE)[:, None]
        src = col.copy()   # index into [w; p], p = [x_start (12), x_goal (12)]
        src[:12, 0] = nw + np.arange(12)
        src[12:24, K - 1] = nw + 12 + np.arange(12)
        w = ca.MX.sym("w", nw)
        pv = ca.MX.sym("p", 24)
        V = ca.reshape(ca.vertcat(w, pv)[src.T.ravel().tolist()], _STEP, K)
        AB = ca.DM(np.vstack([(j % m) / m, (j % m + 1) / m]))
        g = ca.vec(self.step_residual.map(K, "serial")(V, AB))
        # every nonzero of every step's Jacobian lands in one place of the global one
        lr, lc = (np.asarray(a) for a in Jl.sparsity().get_triplet())
        grow = (r.shape[0] * j[None, :] + lr[:, None]).T.ravel()
        gcol = col[lc, :].T.ravel()
        keep = np.nonzero(gcol >= 0)[0]
        pick = keep[np.lexsort((grow[keep], gcol[keep]))]   # column-major, as CasADi stores
        sp = ca.Sparsity.triplet(g.shape[0], nw, grow[pick].tolist(), gcol[pick].tolist())
        Jnz = ca.vec(step_jac.map(K, "serial")(V, AB))
        jac_g = ca.Function("jac_g", [w, pv], [g, ca.MX(sp, Jnz[pick.tolist()])],
                            ["x", "p"], ["g", "jac_g_x"])
        self.constraints = ca.Function("g", [w, pv], [g], ["w", "p"], ["g"])
        Hm = effort_hessian(problem)
        f = ca.bilin(ca.DM(Hm), w[:nu], w[:nu])   # node-major efforts, as effort_hessian's
        ipopt = {"tol": tol, "constr_viol_tol": tol, "print_level": print_level,
                 "max_iter": max_iter, "mu_strategy": "adaptive",
                 "mumps_pivtol": 1e-2, "mumps_pivot_order": 6,
                 "hessian_approximation": "limited-memory" if hessian == "limited-memory" else "exact",
                 **({} if max_wall_time is None else {"max_wall_time": float(max_wall_time)}),
                 **(ipopt_options or {})}
        opts = {"print_time": False, "ipopt": ipopt, "jac_g": jac_g}
        if hessian == "gauss-newton":   # σ ∇²E only: constant, on the efforts' block
            sig, lam = ca.MX.sym("sigma"), ca.MX.sym("lam_g", g.shape[0])
            rows, cols = np.nonzero(np.triu(2 * Hm))
            hsp = ca.Sparsity.triplet(nw, nw, rows.tolist(), cols.tolist())
            r_sp, c_sp = (np.asarray(a) for a in hsp.get_triplet())   # column-major order
            opts["hess_lag"] = ca.Function("hess_gn", [w, pv, sig, lam],
                                           [sig * ca.DM(hsp, (2 * Hm)[r_sp, c_sp])])
        self.solver = ca.nlpsol("casadi_ipopt", "ipopt", {"x": w, "p": pv, "f": f, "g": g}, opts)
        b_min, b_max, beta_max = (float(np.asarray(v)) for v in problem.limits(params))
        lo, hi = np.full(nw, -np.inf), np.full(nw, np.inf)
        for kk in range(1, n):   # the interior nodes: S_{kk m}
            base = state_col(kk * m)
            lo[base:base + 3], hi[base:base + 3] = -beta_max, beta_max
            lo[base + 3:base + 6], hi[base + 3:base + 6] = b_min, b_max
        self.lbx, self.ubx = lo, hi
        self.build_s = time.perf_counter() - t0

    def _stage_solve(self, xs, z, u, tol=1e-13, max_iter=30):
        """Every segment's stage at states ``xs`` (n, 12), efforts ``u`` (n, 6), from the
        guesses ``z`` (n, 78): Newton on the loop constraints, then one step each for the
        passive velocities and ``(q̈, λ)`` (linear in them).  Returns ``z`` and the state
        derivatives ``[Ẋa, Ẍa]`` (n, 12)."""
        z = z.copy()

        def newton_step(k):   # one Newton step on block k; returns its residual before it
            r, J = (np.asarray(a) for a in self._blocks[k](xs.T, z.T, u.T))
            nb = r.shape[0]
            J = J.reshape(nb, -1, nb).transpose(1, 0, 2)   # (n, nb, nb)
            z[:, _BLOCKS[k]] -= np.linalg.solve(J, r.T[..., None])[..., 0]
            return np.abs(r).max()

        for _ in range(max_iter):
            if newton_step(0) <= tol:
                break
        else:
            raise RuntimeError("CasadiIpopt.start: forward kinematics did not converge")
        newton_step(1)
        newton_step(2)
        return z, np.concatenate([xs[:, 6:], z[:, _QDD_ACTUATED]], axis=1)

    def start(self, init, x_start, x_goal) -> np.ndarray:
        """The decision vector of ``init = (efforts (N+1, 6), nodes (N+1, 12), xp_nodes (N+1,
        18))``: each segment simulated from its node guess under the interpolated efforts, its
        stage variables solved at every stage (:meth:`_stage_solve`)."""
        prob = self.problem
        n, m, dt = prob.n_intervals, prob.steps_per_interval, prob.dt
        eff, nodes, xpn = (np.asarray(a, dtype=float) for a in init)
        nodes = nodes.copy()
        nodes[0], nodes[-1] = x_start, x_goal
        S = np.zeros((n, m, 12))
        Zs = np.zeros((n, m, 4, STAGE_SIZE))
        xs = nodes[:-1].copy()
        z = np.zeros((n, STAGE_SIZE))
        z[:, :18] = xpn[:-1]
        for jj in range(m):
            a, b = jj / m, (jj + 1) / m
            u0 = (1 - a) * eff[:-1] + a * eff[1:]
            u1 = (1 - b) * eff[:-1] + b * eff[1:]
            um = 0.5 * (u0 + u1)
            S[:, jj] = xs
            ks = []
            for i, (c, u) in enumerate(((0.0, u0), (0.5, um), (0.5, um), (1.0, u1))):
                z, kd = self._stage_solve(xs + c * dt * ks[-1] if ks else xs, z, u)
                Zs[:, jj, i] = z
                ks.append(kd)
            xs = xs + dt / 6.0 * (ks[0] + 2 * ks[1] + 2 * ks[2] + ks[3])
        states = S.reshape(n * m, 12)[1:]   # S_1 .. S_{K-1}; S_{km} are the node guesses
        return np.concatenate([eff.reshape(-1), states.reshape(-1), Zs.reshape(-1)])

    def solve(self, xa_goal, init=None) -> IpoptResult:
        """Solve for goal actuators ``xa_goal`` (6,) from ``init`` = ``(efforts, nodes,
        xp_nodes)`` as from :func:`ctjax.optimize.initial_guess` (computed if omitted).
        ``violation``: the max-norm of all constraints (stage equations, RK4 updates) and of
        the limits' excess at the answer, in this model.  ``build_s`` includes the start's
        simulation."""
        p, prob = self.params, self.problem
        n, m = prob.n_intervals, prob.steps_per_interval
        nu, nx, _ = self.sizes
        xa_goal = np.asarray(xa_goal, dtype=float)
        if init is None:
            init = initial_guess(p, prob, jnp.asarray(xa_goal))
        x_start = np.asarray(start_state(p, prob))
        x_goal = np.concatenate([xa_goal, np.zeros(6)])
        pv = np.concatenate([x_start, x_goal])
        t0 = time.perf_counter()
        w0 = self.start(init, x_start, x_goal)
        start_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        sol = self.solver(x0=w0, p=pv, lbx=self.lbx, ubx=self.ubx, lbg=0.0, ubg=0.0)
        wall = time.perf_counter() - t0
        stats = self.solver.stats()
        ws = np.asarray(sol["x"]).ravel()
        S = ws[nu:nu + nx].reshape(-1, 12)
        nodes = np.vstack([x_start[None], S[m - 1::m], x_goal[None]])
        assert nodes.shape[0] == n + 1
        g = np.asarray(self.constraints(ws, pv)).ravel()
        excess = max(0.0, float(np.max(self.lbx - ws)), float(np.max(ws - self.ubx)))
        it = stats.get("iterations", {})
        hist = {"cost": list(it.get("obj", [])), "violation": list(it.get("inf_pr", [])),
                "grad_norm": list(it.get("inf_du", [])), "start_s": start_s,
                "jac_g_s": float(stats.get("t_wall_nlp_jac_g", 0.0))}
        return IpoptResult(ws[:nu].reshape(n + 1, 6), nodes, float(sol["f"]),
                           float(max(np.abs(g).max(), excess)),
                           int(stats.get("iter_count", len(hist["cost"]))),
                           float(stats.get("t_wall_total", wall)), self.build_s + start_s,
                           str(stats.get("return_status", "")), bool(stats.get("success", False)),
                           hist)
