"""IPOPT driven by ctjax's own compiled derivatives of the minimum-effort problem.

The NLP is ctjax's multiple-shooting transcription itself (:mod:`ctjax.optimize.transcription`):
the decision vector ``z`` of node efforts and interior node states, the continuity residuals
``c(z)`` (12N,) as equality constraints, the limits as bounds on the interior node states, and
the effort cost ``E = uᵀHu`` (:func:`ctjax.optimize.effort_hessian`, exact).  CasADi's
``nlpsol("ipopt")`` runs IPOPT; every model evaluation and derivative it asks for comes from
jitted JAX functions behind ``casadi.Callback``\\ s (the cost ``uᵀHu`` and its gradient ``2Hu``
are NumPy products):

* ``g``: the continuity residuals (one batched RK4 rollout of all segments, the fast path);
* ``jac_g``: ``∂c/∂z`` from the forward-mode segment Jacobians, passed with its structural
  sparsity (the 12×24 segment blocks and the −I of the next node);
* ``hess_lag`` (the Lagrangian's Hessian ``σ∇²E + Σ λ_k ∇²c_k``): ``"gauss-newton"`` keeps
  only ``σ∇²E = 2σH`` (what ctjax's default SQP uses), ``"exact"`` adds the constraints'
  curvature of :func:`ctjax.optimize.curvature.segments_curvature`; ``"limited-memory"`` is
  IPOPT's L-BFGS and needs no Hessian.

So IPOPT and ctjax's SQP see the same functions and the same derivatives, and the comparison
separates the solvers' quality (iterations) from the cost of evaluating the model.  The root
finder's warm starts are the start point's passive coordinates, fixed (they do not move the
answer).  Units: SI.
"""

from __future__ import annotations

import time

import casadi as ca
import jax
import jax.numpy as jnp
import numpy as np

from ctjax.ipopt_baseline import IpoptResult
from ctjax.optimize import TrajOptProblem, effort_hessian, initial_guess, start_state
from ctjax.optimize.curvature import scatter_blocks, segment_index, segments_curvature
from ctjax.optimize.transcription import continuity, index, linearize, node_states, unpack
from ctjax.params import Params
from ctjax.runtime import ensure_x64

__all__ = ["JAX_HESSIANS", "JaxIpopt"]

JAX_HESSIANS = ("gauss-newton", "exact", "limited-memory")


class _Fn(ca.Callback):
    """A casadi Function of dense column inputs backed by a Python function of numpy arrays."""

    def __init__(self, name, fn, sp_in, sp_out, vjp=None):
        ca.Callback.__init__(self)
        self._fn, self._sp_in, self._sp_out, self._vjp = fn, sp_in, sp_out, vjp
        self._rev = None
        self.calls = 0
        self.seconds = 0.0
        self.construct(name, {})

    def get_n_in(self):
        return len(self._sp_in)

    def get_n_out(self):
        return len(self._sp_out)

    def get_sparsity_in(self, i):
        return self._sp_in[i]

    def get_sparsity_out(self, i):
        return self._sp_out[i]

    def has_reverse(self, nadj):
        return self._vjp is not None and nadj == 1

    def get_reverse(self, nadj, name, inames, onames, opts):
        """One adjoint sweep ``(inputs, outputs, adjoint seeds) -> adjoint sensitivities``
        by ``vjp(inputs..., seeds...)``: what CasADi's multiplier recovery asks for."""
        n_in, n_out = len(self._sp_in), len(self._sp_out)
        self._rev = _Fn(name, lambda *a: self._vjp(*a[:n_in], *a[n_in + n_out:]),
                        list(self._sp_in) + list(self._sp_out) + list(self._sp_out),
                        list(self._sp_in))
        return self._rev

    def eval(self, arg):
        t0 = time.perf_counter()
        out = self._fn(*[np.asarray(a) for a in arg])
        self.calls += 1
        self.seconds += time.perf_counter() - t0
        return out


def _pattern(mask: np.ndarray) -> ca.Sparsity:
    """The sparsity of the nonzeros of ``mask`` (2-D)."""
    rows, cols = np.nonzero(mask)
    return ca.Sparsity.triplet(mask.shape[0], mask.shape[1], rows.tolist(), cols.tolist())


def _sparse(values: np.ndarray, sp: ca.Sparsity) -> ca.DM:
    """``values`` (dense 2-D) restricted to the pattern ``sp``."""
    rows, cols = sp.get_triplet()
    return ca.DM(sp, values[np.asarray(rows), np.asarray(cols)])


class JaxIpopt:
    """IPOPT on ctjax's transcription, every function and derivative from jitted JAX.

    ``hessian``: one of :data:`JAX_HESSIANS` (module docstring).  ``tol``: IPOPT's ``tol``
    and ``constr_viol_tol``.  ``dynamics``: the backend of every model evaluation
    (:func:`ctjax.backend.backend`).  The constructor compiles the JAX functions for this
    problem (``build_s``, XLA's compile included); :meth:`solve` runs IPOPT for one goal.
    """

    def __init__(self, params: Params, problem: TrajOptProblem | None = None, *,
                 hessian: str = "gauss-newton", tol: float = 1e-10, max_iter: int = 500,
                 print_level: int = 0, dynamics: str = "fast", max_wall_time: float | None = None):
        if hessian not in JAX_HESSIANS:
            raise ValueError(f"JaxIpopt: hessian must be one of {JAX_HESSIANS}, got {hessian!r}")
        ensure_x64()
        t0 = time.perf_counter()
        problem = TrajOptProblem() if problem is None else problem
        self.params, self.problem, self.hessian = params, problem, hessian
        n = problem.n_intervals
        ix = index(problem)
        self.ix = ix
        Hm = effort_hessian(problem)
        self._Hm = Hm
        x_start = start_state(params, problem)
        xs = jax.ShapeDtypeStruct((12,), jnp.float64)
        zs = jax.ShapeDtypeStruct((ix.nz,), jnp.float64)
        xps = jax.ShapeDtypeStruct((n, 18), jnp.float64)
        lams = jax.ShapeDtypeStruct((12 * n,), jnp.float64)

        def cont(z, xg, xp):
            U, Xi = unpack(problem, z)
            c, _, ok = continuity(params, problem, x_start, xg, U, Xi, xp, dynamics)
            return c.reshape(-1), ok

        def jac(z, xg, xp):
            c, C, ok, _, _ = linearize(params, problem, x_start, xg, z, xp, dynamics)
            return c, C, ok

        def curv(z, xg, xp, lam):
            U, Xi = unpack(problem, z)
            X = node_states(problem, x_start, xg, Xi)
            _, _, _, _, Jac = linearize(params, problem, x_start, xg, z, xp, dynamics)
            B = segments_curvature(params, problem, X[:-1], xp, U[:-1], U[1:], Jac,
                                   lam.reshape(n, 12), dynamics)
            return scatter_blocks(problem, B)

        self._cont = jax.jit(cont).lower(zs, xs, xps).compile()
        self._jac = jax.jit(jac).lower(zs, xs, xps).compile()
        self._curv = (jax.jit(curv).lower(zs, xs, xps, lams).compile() if hessian == "exact"
                      else None)
        self._x_start = np.asarray(x_start)
        # Structural patterns: ∂c/∂z from all-one segment blocks; the Hessian's upper triangle
        C1 = np.zeros((12 * n, ix.nz))
        seg = segment_index(problem)  # (N, 24) positions of (x_k, u_k, u_{k+1}), nz = dropped
        for k in range(n):
            cols = seg[k][seg[k] < ix.nz]
            C1[12 * k:12 * k + 12, cols] = 1.0
            if k + 1 < n:
                C1[12 * k:12 * k + 12, ix.nu + 12 * k:ix.nu + 12 * k + 12] += np.eye(12)
        self.sp_jac = _pattern(C1)
        H1 = np.zeros((ix.nz, ix.nz))
        H1[:ix.nu, :ix.nu] = Hm != 0
        if hessian == "exact":
            for k in range(n):
                cols = seg[k][seg[k] < ix.nz]
                H1[np.ix_(cols, cols)] = 1.0
        self.sp_hess = _pattern(np.triu(H1))
        self._hess_E = np.zeros((ix.nz, ix.nz))
        self._hess_E[:ix.nu, :ix.nu] = 2 * Hm
        # Box bounds: the limits on the interior node states (beta, b); nothing else bounded
        b_min, b_max, beta_max = (float(np.asarray(v)) for v in problem.limits(params))
        lo, hi = np.full(ix.nz, -np.inf), np.full(ix.nz, np.inf)
        for k in range(n - 1):
            base = ix.nu + 12 * k
            lo[base:base + 3], hi[base:base + 3] = -beta_max, beta_max
            lo[base + 3:base + 6], hi[base + 3:base + 6] = b_min, b_max
        self.lbx, self.ubx = lo, hi
        self._max_iter, self._tol, self._print_level = max_iter, tol, print_level
        self._max_wall_time = max_wall_time
        self.build_s = time.perf_counter() - t0

    # ------------------------------------------------------------------ evaluations
    def _ok(self, ok):
        if not bool(ok):
            self.kinematics_ok = False

    def _g(self, z, xg, xp):
        c, ok = self._cont(jnp.asarray(z.ravel()), xg, xp)
        self._ok(ok)
        return np.asarray(c)

    def _nlp(self, xa_goal, xp):
        """The casadi NLP functions for goal actuators ``xa_goal`` and warm starts ``xp``."""
        ix, sp_z = self.ix, ca.Sparsity.dense(self.ix.nz, 1)
        n = self.problem.n_intervals
        xg = jnp.asarray(np.concatenate([xa_goal, np.zeros(6)]))
        xp = jnp.asarray(xp)
        sp_c, sp_p = ca.Sparsity.dense(12 * n, 1), ca.Sparsity.dense(0, 1)
        sp_1 = ca.Sparsity.dense(1, 1)
        Hm = self._Hm

        def f(z, p):
            u = z.ravel()[:ix.nu]
            return [float(u @ Hm @ u)]

        def grad_f(z, p):
            u = z.ravel()[:ix.nu]
            return [float(u @ Hm @ u), np.concatenate([2 * Hm @ u, np.zeros(ix.nx)])]

        def g(z, p):
            return [self._g(z, xg, xp)]

        def jac_g(z, p):
            c, C, ok = self._jac(jnp.asarray(z.ravel()), xg, xp)
            self._ok(ok)
            return [np.asarray(c), _sparse(np.asarray(C), self.sp_jac)]

        def hess_lag(z, p, lam_f, lam_g):
            H = float(lam_f.ravel()[0]) * self._hess_E
            if self._curv is not None:
                H = H + np.asarray(self._curv(jnp.asarray(z.ravel()), xg, xp,
                                              jnp.asarray(lam_g.ravel())))
            return [_sparse(np.triu(H), self.sp_hess)]

        def f_vjp(z, p, w):
            u = z.ravel()[:ix.nu]
            return [float(w.ravel()[0]) * np.concatenate([2 * Hm @ u, np.zeros(ix.nx)]),
                    np.zeros((0, 1))]

        def g_vjp(z, p, w):
            _, C, _ = self._jac(jnp.asarray(z.ravel()), xg, xp)
            return [np.asarray(C).T @ w.ravel(), np.zeros((0, 1))]

        fns = {
            "f": _Fn("jax_f", f, [sp_z, sp_p], [sp_1], vjp=f_vjp),
            "grad_f": _Fn("jax_grad_f", grad_f, [sp_z, sp_p], [sp_1, sp_z]),
            "g": _Fn("jax_g", g, [sp_z, sp_p], [sp_c], vjp=g_vjp),
            "jac_g": _Fn("jax_jac_g", jac_g, [sp_z, sp_p], [sp_c, self.sp_jac]),
        }
        if self.hessian != "limited-memory":
            fns["hess_lag"] = _Fn("jax_hess_lag", hess_lag, [sp_z, sp_p, sp_1, sp_c],
                                  [self.sp_hess])
        return fns

    def solve(self, xa_goal, init=None) -> IpoptResult:
        """Solve for goal actuators ``xa_goal`` (6,) from ``init`` = ``(efforts, nodes,
        xp_nodes)`` as from :func:`ctjax.optimize.initial_guess` (computed if omitted).
        ``IpoptResult.history`` also holds ``eval_s``: the seconds spent in the JAX
        functions (the rest of ``solve_s`` is IPOPT's own work)."""
        p, prob, ix = self.params, self.problem, self.ix
        xa_goal = np.asarray(xa_goal, dtype=float)
        if init is None:
            init = initial_guess(p, prob, jnp.asarray(xa_goal))
        eff0, nodes0, xp0 = (np.asarray(v) for v in init)
        xp = xp0[:-1]
        fns = self._nlp(xa_goal, xp)
        z = ca.MX.sym("z", ix.nz)
        nlp = {"x": z, "f": fns["f"](z, ca.DM.zeros(0, 1)), "g": fns["g"](z, ca.DM.zeros(0, 1))}
        ipopt = {"tol": self._tol, "constr_viol_tol": self._tol, "print_level": self._print_level,
                 "max_iter": self._max_iter, "mu_strategy": "adaptive",
                 "hessian_approximation": ("limited-memory" if self.hessian == "limited-memory"
                                           else "exact"),
                 **({} if self._max_wall_time is None
                    else {"max_wall_time": float(self._max_wall_time)})}
        opts = {"print_time": False, "calc_lam_p": False, "ipopt": ipopt,
                "grad_f": fns["grad_f"], "jac_g": fns["jac_g"]}
        if "hess_lag" in fns:
            opts["hess_lag"] = fns["hess_lag"]
        solver = ca.nlpsol("jax_ipopt", "ipopt", nlp, opts)
        z0 = np.concatenate([eff0.reshape(-1), nodes0[1:-1].reshape(-1)])
        self.kinematics_ok = True
        t0 = time.perf_counter()
        sol = solver(x0=z0, lbx=self.lbx, ubx=self.ubx, lbg=0.0, ubg=0.0)
        wall = time.perf_counter() - t0
        stats = solver.stats()
        zs = np.asarray(sol["x"]).ravel()
        U, Xi = (np.asarray(a) for a in unpack(prob, zs))
        nodes = np.vstack([self._x_start[None], Xi, np.concatenate([xa_goal, np.zeros(6)])[None]])
        c = self._g(zs, jnp.asarray(nodes[-1]), jnp.asarray(xp))
        excess = max(0.0, float(np.max(self.lbx - zs)), float(np.max(zs - self.ubx)))
        viol = float(max(np.max(np.abs(c)), excess))
        it = stats.get("iterations", {})
        hist = {"cost": list(it.get("obj", [])), "violation": list(it.get("inf_pr", [])),
                "grad_norm": list(it.get("inf_du", [])),
                "eval_s": sum(f.seconds for f in fns.values()),
                "eval_calls": {k: f.calls for k, f in fns.items()},
                "kinematics_ok": self.kinematics_ok}
        return IpoptResult(U, nodes, float(sol["f"]), viol,
                           int(stats.get("iter_count", len(hist["cost"]))),
                           float(stats.get("t_wall_total", wall)), self.build_s,
                           str(stats.get("return_status", "")), bool(stats.get("success", False)),
                           hist)
