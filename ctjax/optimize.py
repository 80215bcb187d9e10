"""Minimum-effort trajectory optimisation through the differentiable simulator.

The problem (:class:`TrajOptProblem`, defaults = the benchmark of issue 5): start at rest
at the MODEL.md home pose (``b = 0.35`` m, ``beta = 0``), reach at ``T`` and at rest the
platform pose ``Q`` shifted by ``goal_shift`` (m) from home with Euler angles
``goal_angles`` (rad, ``[psiQ, thetaQ, phiQ]``), minimising::

    E = ∫₀ᵀ (T1² + T2² + T3² + 0.01 (F1² + F2² + F3²)) dt       (N² m² s, N² s)

with the efforts ``u = [T1, T2, T3, F1, F2, F3]`` piecewise linear on ``n_intervals``
equal intervals (``u`` at the ``n_intervals + 1`` nodes are the controls), the limits
``b_min ≤ b_i ≤ b_max`` and ``|beta_i| ≤ beta_max`` at every node, and the dynamics the
reduced model (Eq. 36) integrated by RK4 with the loop-closure projection (step ``dt``;
:func:`ctjax.fast.rk4_step_batch` by default, :func:`ctjax.simulation.rk4_step` with
``SolverOptions(dynamics="reference")``).
The piecewise-linear square is integrated exactly: ``h/3 (a² + ab + b²)`` per interval.

**Transcription: direct multiple shooting.**  One shooting segment per control
interval; the states at the interior nodes ``x_1 … x_{N-1}`` (12 each) are decision
variables beside the controls, ``x_0`` (start) and ``x_N = [Xa_goal, 0]`` (goal at rest)
are fixed, and the continuity residuals ``c_k = Φ(x_k, u_k, u_{k+1}) − x_{k+1}`` are
equality constraints.  Why: the open-loop robot is unstable under gravity (a
deviation from a held pose grows exponentially), so the sensitivity of the final state
to early efforts grows exponentially with the horizon; single shooting over 1 s
multiplies those growth factors into one ill-conditioned map.  With multiple shooting
each ``Φ`` covers only ``T / n_intervals`` (20 ms by default), its Jacobian stays of
order one, and the
segments are independent given their start states, so they are rolled out in parallel
(``vmap`` over segments, a short ``scan`` inside each) instead of one long sequential
scan.

**Optimiser: SQP with a Gauss–Newton Hessian, optionally Newton near the solution.**
The cost ``E = uᵀHu`` is an exact quadratic, so its Hessian ``2H`` is the Gauss–Newton
Hessian; the continuity constraints are linearised through the rollout (``C = ∂c/∂z``
assembled from the 12×24 segment Jacobians, forward-mode autodiff through the RK4 steps
and the implicit-function derivatives of forward kinematics), and each iteration solves
the dense KKT system ``[W, Cᵀ, G_aᵀ; C, 0, 0; G_a, 0, 0] [dz; λ; ν] = −[∇E; c; g_a]`` for
the step and the multipliers.  ``W = 2H`` (constrained Gauss–Newton, Bock's method; the
default, ``SolverOptions(hessian="gauss-newton")``): linear convergence, at a rate set by
the constraints' curvature the model leaves out — the full benchmark problem (20 ms
segments) converges in 15 trial points, the small test problem (50 ms segments) in about
55.  With ``hessian="exact"``, once the violation is below ``SolverOptions.exact_below``
``W`` also holds the constraints' curvature ``Σ_k ∇²(λ_kᵀΦ_k)``
(:func:`_segments_curvature`), and the reduced Hessian is shifted to be positive
definite (inertia correction): the small problem then takes 14–16 trial points, but a
curvature evaluation costs 30–100 s on the full one.  Newton from the start does not
work: far from feasibility the multipliers are large and poor, the curvature they weight
dominates, and the step either goes to another, costlier KKT point (7.56 against 5.10 on
the small problem) or, shifted, stalls.  The limits
``g(z) = Gz − h ≤ 0`` (bounds on the node states, linear in ``z``) enter each step's KKT
system as equalities for a working set: the violated rows, and the rows at their bound
whose multiplier ``ν`` is positive (a row whose multiplier turns negative is let go).
A full step puts every working row exactly on its bound.  (An augmented-Lagrangian term
``1/(2ρ) Σ (max(0, μ + ρg)² − μ²)`` with a first-order update of ``μ`` did this first:
on the full problem, with 57 limit rows active at the optimum, it stalled at a limit
excess of 3.3e-8 with the continuity at 1e-16 — the filter, which saw only ``|c|``,
rejected every step that traded cost for the excess.)  The filter's infeasibility is
``|c|₁`` plus the limits' excess.
Globalisation: a filter (Wächter & Biegler's, IPOPT's constants): a trial point is
taken when no earlier (violation, objective) pair dominates it and it improves the
objective (Armijo, for a descent step near feasibility) or the violation.  A rejected
trial re-solves the KKT system at the accepted point with the primal block damped
(Levenberg–Marquardt, ×10 per rejection, relaxed ÷10 per acceptance); only past a
damping of 1e6 × the cost's curvature scale is the step length halved instead.
Halving along the undamped Gauss–Newton direction (the line search before) left the
full problem wandering at violations of 2e-3 – 1e-2 for 150 trial points; damped, it
reached 1e-5 within 100.  An ℓ1-merit line search was used first and stalled: near feasibility its
penalty weight (twice the largest multiplier) makes the second-order growth of the
violation along a full step outweigh the cost decrease, so it took steps of a few per
cent and crawled (the Maratos effect).  Tried and dropped: a damped block-BFGS model
of the curvature (slower than Gauss–Newton: 150 trials without converging), and
clipping each segment's curvature block to positive semidefinite (converges, at 0.9
per step: the blocks' negative curvature cancels the others' in the sum).
Why not single shooting, or a penalty method: see above for conditioning; an
augmented Lagrangian with Levenberg–Marquardt inner steps was tried first and needed
penalties of order 1e6 × the cost curvature (efforts move the state little over one
segment), converging slowly.  Everything is one ``jax.jit``-compiled ``lax.while_loop``
with a fixed-size history, so it ``vmap``s over a batch of goals.

Units: SI throughout (rad, m, s, N·m, N).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ctjax import fast
from ctjax.geometry import home_configuration
from ctjax.inverse_dynamics import inverse_dynamics
from ctjax.kinematics import ACCEPT_TOL, forward_kinematics, inverse_kinematics
from ctjax.params import Params
from ctjax.runtime import ensure_x64
from ctjax.simulation import DYNAMICS, STATUS_NAMES, rk4_step, rollout_adaptive

__all__ = [
    "TrajOptProblem", "SolverOptions", "TrajOptResult", "History", "TrajOptError",
    "EFFORT_WEIGHTS", "goal_pose", "goal_actuators", "start_state", "effort_hessian",
    "effort_cost", "initial_guess", "segment_rollout", "continuity", "rollout",
    "solve", "solve_batch", "check_goal", "limit_violations",
    "segment_trajectory", "verify",
]

EFFORT_WEIGHTS = (1.0, 1.0, 1.0, 0.01, 0.01, 0.01)  # T1..3 (N m)^2, F1..3 N^2
HESSIANS = ("exact", "gauss-newton")  # SolverOptions.hessian


class TrajOptError(ValueError):
    """A goal that cannot be reached (outside the workspace, or outside the limits)."""


@dataclasses.dataclass(frozen=True)
class TrajOptProblem:
    """The minimum-effort problem (issue 5 defaults).  Frozen and hashable: a static
    argument of the jitted solver.

    Attributes:
      T: horizon, s.
      n_intervals: control intervals (efforts piecewise linear, ``n_intervals + 1``
        nodes); also the number of shooting segments.
      dt: RK4 step, s; ``T / n_intervals / dt`` must be a whole number.
      b_start: all three ``b_i`` at the start (home pose, ``beta = 0``), m.
      goal_shift: ``Q`` position at the goal minus its home position, m, world axes.
      goal_angles: ``[psiQ, thetaQ, phiQ]`` at the goal, rad.
      weights: cost weights of ``[T1, T2, T3, F1, F2, F3]``.
      b_min, b_max, beta_max: limits (m, m, rad); ``None`` takes them from ``Params``.
    """

    T: float = 1.0
    n_intervals: int = 50
    dt: float = 1e-3
    b_start: float = 0.35
    goal_shift: tuple[float, float, float] = (0.03, 0.02, -0.02)
    goal_angles: tuple[float, float, float] = (0.0, 0.30, 0.0)
    weights: tuple[float, ...] = EFFORT_WEIGHTS
    b_min: float | None = None
    b_max: float | None = None
    beta_max: float | None = None

    def __post_init__(self):
        if not self.T > 0:
            raise ValueError(f"TrajOptProblem.T must be > 0 s, got {self.T}")
        if int(self.n_intervals) != self.n_intervals or self.n_intervals < 1:
            raise ValueError(f"TrajOptProblem.n_intervals must be a positive integer, "
                             f"got {self.n_intervals}")
        m = self.T / self.n_intervals / self.dt
        if not self.dt > 0 or abs(m - round(m)) > 1e-9 * max(1.0, m) or round(m) < 1:
            raise ValueError(
                f"TrajOptProblem: T / n_intervals / dt = {self.T} / {self.n_intervals} / "
                f"{self.dt} = {m:g} must be a whole number of RK4 steps per interval")
        if len(self.goal_shift) != 3 or len(self.goal_angles) != 3 or len(self.weights) != 6:
            raise ValueError("TrajOptProblem: goal_shift and goal_angles need 3 values, "
                             "weights 6")

    @property
    def steps_per_interval(self) -> int:
        return int(round(self.T / self.n_intervals / self.dt))

    @property
    def h(self) -> float:
        """Length of one control interval, s."""
        return self.T / self.n_intervals

    def limits(self, params: Params) -> tuple:
        """``(b_min, b_max, beta_max)`` (m, m, rad), the problem's or else the params'."""
        pick = lambda v, d: d if v is None else jnp.asarray(v, dtype=jnp.float64)
        return (pick(self.b_min, params.b_min), pick(self.b_max, params.b_max),
                pick(self.beta_max, params.beta_max))


@dataclasses.dataclass(frozen=True)
class SolverOptions:
    """Options of the Gauss–Newton SQP solver.

    ``tol_violation``: max-norm of the continuity residuals and limit excesses at the
    solution (state units: rad, m, rad/s, m/s); ``tol_stationarity``: max-norm of the
    Lagrangian's gradient relative to ``1 + |∇E|``; ``tol_step``: or a step below this
    (relative to ``1 + |z|``); ``max_iter``: trial points (linearisations, the history
    length); ``damping0``: regularisation of the KKT matrix's primal block (relative);
    ``progress``: print one line per trial; ``dynamics``: ``"fast"`` (:mod:`ctjax.fast`,
    the default) or ``"reference"`` (:mod:`ctjax.simulation`, the paper's formulation)
    for the rollouts and their Jacobians — the same RK4 model to round-off
    (``tests/test_fast.py``); the fast one linearises the full benchmark problem about 15×
    sooner.  ``hessian``: ``"gauss-newton"`` (the default: the cost's Hessian only;
    linear convergence, cheap steps, a compile half as long; the full benchmark problem
    in 15 trial points, the small test problem in about 55) or ``"exact"`` (Gauss–Newton
    while the violation is above ``exact_below``, then the Lagrangian's exact Hessian
    with an inertia correction: the test problem in 14–16 trial points, but each Newton
    step costs a reverse-mode pass through the rollouts, 30–100 s on the full problem,
    whose inverse-dynamics start is already below ``exact_below``, so that Newton starts
    with poor multipliers and takes a long detour).
    """

    max_iter: int = 150
    tol_violation: float = 1e-9
    tol_stationarity: float = 1e-8
    tol_step: float = 1e-9
    damping0: float = 1e-10
    progress: bool = False  # print one line per iteration (jax.debug.print)
    dynamics: str = "fast"
    hessian: str = "gauss-newton"
    exact_below: float = 1e-3

    def __post_init__(self):
        if self.dynamics not in DYNAMICS:
            raise ValueError(f"SolverOptions.dynamics must be one of {DYNAMICS}, got {self.dynamics!r}")
        if self.hessian not in HESSIANS:
            raise ValueError(f"SolverOptions.hessian must be one of {HESSIANS}, got {self.hessian!r}")
        if not self.exact_below >= 0:
            raise ValueError(f"SolverOptions.exact_below must be >= 0, got {self.exact_below}")


class History(NamedTuple):
    """Per-trial record, each (max_iter,) (NaN after the last trial): effort cost, max
    constraint violation, Lagrangian gradient max-norm (relative), accepted step
    max-norm (0 for a rejected trial), step length tried, and the filter's objective at
    the accepted point (the effort cost, since the limits became a working set; kept so
    that the history's columns stay the same)."""

    cost: jax.Array
    violation: jax.Array
    grad_norm: jax.Array
    step: jax.Array
    alpha: jax.Array
    merit: jax.Array


class TrajOptResult(NamedTuple):
    """Solution of :func:`solve` (add a leading batch axis for :func:`solve_batch`).

    ``efforts`` (N+1, 6) node efforts ``[T1..3, F1..3]``; ``nodes`` (N+1, 12) the node
    states ``[Xa, Ẋa]`` (``nodes[0]`` the start, ``nodes[-1]`` the goal at rest);
    ``cost`` (); ``violation`` () the max-norm of the constraint residuals;
    ``continuity`` (N, 12); ``iterations`` () SQP steps accepted; ``evaluations`` ()
    trial points linearised (accepted or not; one row of ``history`` each); ``converged`` () the
    tolerances were met; ``kinematics_ok`` () every forward-kinematics solve converged;
    ``multipliers`` (N, 12) of the continuity constraints; ``history``.
    """

    efforts: jax.Array
    nodes: jax.Array
    cost: jax.Array
    violation: jax.Array
    continuity: jax.Array
    iterations: jax.Array
    evaluations: jax.Array
    converged: jax.Array
    kinematics_ok: jax.Array
    multipliers: jax.Array
    history: History


# ------------------------------------------------------------------- the problem
def goal_pose(params: Params, problem: TrajOptProblem) -> jax.Array:
    """Goal pose of ``Q`` ``[x, y, z, psi, theta, phi]`` (6,): home (at ``b_start``) + shift."""
    home = home_configuration(params, problem.b_start, check=False)[:6]
    return jnp.concatenate([home[:3] + jnp.asarray(problem.goal_shift),
                            jnp.asarray(problem.goal_angles, dtype=jnp.float64)])


def start_state(params: Params, problem: TrajOptProblem) -> jax.Array:
    """Start state ``[Xa, Ẋa]`` (12,): ``beta = 0``, ``b = b_start``, at rest."""
    return jnp.concatenate([jnp.zeros(3), jnp.full(3, problem.b_start), jnp.zeros(6)])


def goal_actuators(params: Params, pose_Q: jax.Array, b_guess: float = 0.35):
    """Actuators ``Xa`` (6,) at the goal pose by inverse kinematics, and the
    :class:`~ctjax.kinematics.KinematicsSolution` (check ``converged``)."""
    guess = home_configuration(params, b_guess, check=False)[6:]
    sol = inverse_kinematics(params, pose_Q, guess)
    return sol.xa, sol


def check_goal(params: Params, problem: TrajOptProblem, pose_Q=None) -> jax.Array:
    """The goal's actuators ``Xa`` (6,), or :class:`TrajOptError` saying why not.

    Raises when inverse kinematics finds no assembly (outside the workspace) or the
    goal's actuators break a limit (the limits cannot be met at the goal).
    """
    ensure_x64()
    pose = goal_pose(params, problem) if pose_Q is None else jnp.asarray(pose_Q, jnp.float64)
    xa, sol = _goal_actuators_jit(params, pose, problem.b_start)
    pose_np = np.round(np.asarray(pose), 6).tolist()
    if not bool(sol.converged):
        raise TrajOptError(
            f"goal pose of Q {pose_np} (m, rad) is outside the workspace: inverse "
            f"kinematics finds no assembly (loop-closure residual {float(sol.residual):.3e} m "
            f"> {ACCEPT_TOL:g} m)")
    bad = limit_violations(params, problem, np.asarray(xa))
    if bad:
        raise TrajOptError(f"goal pose of Q {pose_np} (m, rad) needs actuators outside the "
                           "limits: " + "; ".join(bad))
    return xa


_goal_actuators_jit = jax.jit(goal_actuators, static_argnums=2)


def limit_violations(params: Params, problem: TrajOptProblem, xa) -> list[str]:
    """Human-readable list of the limits that actuator values ``xa`` (6,) break."""
    b_min, b_max, beta_max = (float(v) for v in problem.limits(params))
    names = ["beta1", "beta2", "beta3", "b1", "b2", "b3"]
    out = []
    for i in range(3):
        if abs(xa[i]) > beta_max:
            out.append(f"|{names[i]}| = {abs(xa[i]):.4f} rad > beta_max = {beta_max} rad")
        if not b_min <= xa[3 + i] <= b_max:
            out.append(f"{names[3 + i]} = {xa[3 + i]:.4f} m outside [{b_min}, {b_max}] m")
    return out


def effort_hessian(problem: TrajOptProblem) -> np.ndarray:
    """``H`` ((N+1)·6, (N+1)·6) with ``E = uᵀ H u`` for node efforts ``u`` flattened
    node-major: the exact integral of the weighted piecewise-linear square."""
    n, h = problem.n_intervals, problem.h
    P = np.zeros((n + 1, n + 1))  # ∫ of (linear interpolant)^2 = h/3 (a² + ab + b²)
    for k in range(n):
        P[k, k] += h / 3
        P[k + 1, k + 1] += h / 3
        P[k, k + 1] += h / 6
        P[k + 1, k] += h / 6
    return np.kron(P, np.diag(problem.weights))


def effort_cost(problem: TrajOptProblem, efforts: jax.Array) -> jax.Array:
    """``E`` () from node efforts (N+1, 6) (exact integral, N² m² s)."""
    u0, u1 = efforts[:-1], efforts[1:]
    w = jnp.asarray(problem.weights)
    return problem.h / 3 * jnp.sum(w * (u0 * u0 + u0 * u1 + u1 * u1))


# ------------------------------------------------------------------- dynamics
def _substep_efforts(ua, ub, j, m):
    """Efforts at the start and end of RK4 step ``j`` of ``m`` in an interval whose efforts
    go linearly from ``ua`` to ``ub``."""
    a, b = j / m, (j + 1) / m
    return ua + a * (ub - ua), ua + b * (ub - ua)


def segment_rollout(params: Params, problem: TrajOptProblem, x0, xp0, u0, u1):
    """Φ: integrate one control interval from ``x0`` (12,) with efforts linear from ``u0``
    to ``u1`` (6,): ``steps_per_interval`` RK4 steps.  ``xp0`` (18,) warm-starts forward
    kinematics (it does not change the result).  Returns ``(x_end, xp_end, ok)``."""
    m = problem.steps_per_interval
    dt = problem.dt

    def step(carry, j):
        x, xp, ok = carry
        x, xp, ok1 = rk4_step(params, x, xp, *_substep_efforts(u0, u1, j, m), dt)
        return (x, xp, ok & ok1), None

    (x, xp, ok), _ = jax.lax.scan(step, (x0, xp0, jnp.array(True)), jnp.arange(m))
    return x, xp, ok


def _node_states(problem, x_start, x_goal, X_inner):
    return jnp.concatenate([x_start[None], X_inner, x_goal[None]], axis=0)


def _segments(params, problem, X0, XP0, Ua, Ub, dynamics):
    """Φ for all segments at once: ``X0`` (N, 12), ``XP0`` (N, 18), ``Ua, Ub`` (N, 6) the
    efforts at each segment's ends.  Returns ``(x_end (N, 12), xp_end (N, 18), ok (N,))``.

    ``"fast"``: one ``scan`` over the RK4 steps of :func:`ctjax.fast.rk4_step_batch`, the
    segments as its batch; ``"reference"``: ``vmap`` of :func:`segment_rollout`.
    """
    if dynamics not in DYNAMICS:
        raise ValueError(f"dynamics must be one of {DYNAMICS}, got {dynamics!r}")
    if dynamics == "reference":
        return jax.vmap(lambda x, xp, a, b: segment_rollout(params, problem, x, xp, a, b))(
            X0, XP0, Ua, Ub)
    m, dt = problem.steps_per_interval, problem.dt

    def step(carry, j):
        x, xp, ok = carry
        x, xp, ok1 = fast.rk4_step_batch(params, x, xp, *_substep_efforts(Ua, Ub, j, m), dt)
        return (x, xp, ok & ok1), None

    return jax.lax.scan(step, (X0, XP0, jnp.ones(X0.shape[0], bool)), jnp.arange(m))[0]


def _segments_jacobian(params, problem, X0, XP0, Ua, Ub, dynamics):
    """:func:`_segments` and ``∂Φ/∂(x_k, u_k, u_{k+1})`` (N, 12, 24) by forward mode.

    ``"fast"``: the JVP of :func:`_segments` ``vmap``-ed over 24 tangents, each seeding one
    input of every segment at once (the segments are independent), the primal computed
    once.  ``"reference"``: ``jacfwd`` of each segment, ``vmap``-ed over the segments.
    """
    if dynamics == "reference":
        return jax.vmap(lambda x, p, a, b: _segment_jacobian(params, problem, x, p, a, b))(
            X0, XP0, Ua, Ub)
    n = X0.shape[0]
    eye = jnp.eye(24)  # tangent k seeds input k of (x_k (12), u_k (6), u_{k+1} (6))
    seed = lambda lo, hi: jnp.broadcast_to(eye[:, None, lo:hi], (24, n, hi - lo))

    def ends(x, a, b):
        xe, xpe, ok = _segments(params, problem, x, XP0, a, b, dynamics)
        return xe, (xpe, ok)

    xe, S, (xpe, ok) = jax.vmap(
        lambda s, d0, d1: jax.jvp(ends, (X0, Ua, Ub), (s, d0, d1), has_aux=True),
        out_axes=(None, 0, None))(seed(0, 12), seed(12, 18), seed(18, 24))
    return xe, xpe, ok, jnp.transpose(S, (1, 2, 0))


def continuity(params, problem, x_start, x_goal, efforts, X_inner, XP, dynamics="fast"):
    """Continuity residuals ``c`` (N, 12), the segments' end passives (N, 18) and ok ()."""
    X = _node_states(problem, x_start, x_goal, X_inner)
    xe, xpe, ok = _segments(params, problem, X[:-1], XP, efforts[:-1], efforts[1:], dynamics)
    return xe - X[1:], xpe, jnp.all(ok)


def _segment_jacobian(params, problem, x, xp, a, b):
    """Φ and ``∂Φ/∂(x, u_k, u_{k+1})`` (12, 24) by forward-mode autodiff (reference)."""
    def f(v):
        xe, xpe, ok = segment_rollout(params, problem, v[:12], xp, v[12:18], v[18:])
        return xe, (xe, xpe, ok)

    Jac, (xe, xpe, ok) = jax.jacfwd(f, has_aux=True)(jnp.concatenate([x, a, b]))
    return xe, xpe, ok, Jac


def rollout(params: Params, problem: TrajOptProblem, x_start, efforts, xp_start=None):
    """Single-shooting simulation of the whole horizon, every RK4 step.

    Returns ``(X (N·m + 1, 12), XP (N·m + 1, 18), ok ())``: states and passive
    coordinates at ``t = 0, dt, …, T``.
    """
    if xp_start is None:
        xp_start = forward_kinematics(params, x_start[:6]).xp

    def seg(carry, uu):
        x, xp, ok = carry
        m = problem.steps_per_interval

        def step(c, j):
            x, xp, ok = c
            x, xp, ok1 = rk4_step(params, x, xp, *_substep_efforts(uu[0], uu[1], j, m),
                                  problem.dt)
            return (x, xp, ok & ok1), (x, xp)

        (x, xp, ok), (xs, xps) = jax.lax.scan(step, (x, xp, ok), jnp.arange(m))
        return (x, xp, ok), (xs, xps)

    pairs = jnp.stack([efforts[:-1], efforts[1:]], axis=1)
    (_, _, ok), (xs, xps) = jax.lax.scan(seg, (x_start, xp_start, jnp.array(True)), pairs)
    X = jnp.concatenate([x_start[None], xs.reshape(-1, 12)])
    XP = jnp.concatenate([xp_start[None], xps.reshape(-1, 18)])
    return X, XP, ok


# ------------------------------------------------------------------- initial guess
def _quintic(tau):
    s = tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)
    ds = 30 * tau ** 2 * (1 - tau) ** 2
    dds = 60 * tau * (1 - tau) * (1 - 2 * tau)
    return s, ds, dds


def initial_guess(params: Params, problem: TrajOptProblem, xa_goal: jax.Array,
                  efforts: str = "inverse-dynamics"):
    """Rest-to-rest quintic in actuator space (node states) and node efforts.

    ``efforts``: ``"inverse-dynamics"`` (the efforts that drive the quintic, a start
    close to feasible) or ``"zero"`` (cheaper to compile; the first Gauss–Newton step
    finds the gravity load).  Returns ``(efforts (N+1, 6), nodes (N+1, 12),
    xp_nodes (N+1, 18))``.
    """
    n = problem.n_intervals
    x0 = start_state(params, problem)
    tau = jnp.linspace(0.0, 1.0, n + 1)
    s, ds, dds = _quintic(tau)
    d = xa_goal - x0[:6]
    xa = x0[:6] + s[:, None] * d
    xad = ds[:, None] * d / problem.T
    xadd = dds[:, None] * d / problem.T ** 2
    guess = home_configuration(params, problem.b_start, check=False)[:18]

    def fk(g, a):
        sol = forward_kinematics(params, a, g)
        return sol.xp, sol

    _, sols = jax.lax.scan(fk, guess, xa)
    if efforts == "inverse-dynamics":
        eff = jax.vmap(lambda q, v, a: inverse_dynamics(params, q, v, a)[0])(sols.q, xad, xadd)
    elif efforts == "zero":
        eff = jnp.zeros((n + 1, 6))
    else:
        raise ValueError(f"initial_guess: efforts must be 'inverse-dynamics' or 'zero', "
                         f"got {efforts!r}")
    return eff, jnp.concatenate([xa, xad], axis=1), sols.xp


# ------------------------------------------------------------------- the solver
class _Index(NamedTuple):
    nu: int
    nx: int
    nz: int


def _index(problem):
    n = problem.n_intervals
    nu = (n + 1) * 6
    nx = (n - 1) * 12
    return _Index(nu, nx, nu + nx)


def _unpack(problem, z):
    ix = _index(problem)
    return z[:ix.nu].reshape(-1, 6), z[ix.nu:].reshape(-1, 12)


def _assemble_C(problem, Jac):
    """Dense ``∂c/∂z`` (12N, nz) from the segment Jacobians ``Jac`` (N, 12, 24)."""
    n = problem.n_intervals
    ix = _index(problem)
    C = jnp.zeros((n, 12, ix.nz))
    k = np.arange(n)
    ucol = np.arange(6)
    # ∂c_k/∂u_k and ∂c_k/∂u_{k+1}
    C = C.at[k[:, None, None], np.arange(12)[None, :, None],
             (6 * k[:, None, None] + ucol[None, None, :])].set(Jac[:, :, 12:18])
    C = C.at[k[:, None, None], np.arange(12)[None, :, None],
             (6 * (k[:, None, None] + 1) + ucol[None, None, :])].set(Jac[:, :, 18:24])
    # ∂c_k/∂x_k for k >= 1 (x_0 is fixed): column block of interior node k-1
    kk = np.arange(1, n)
    xcol = ix.nu + 12 * (kk[:, None, None] - 1) + np.arange(12)[None, None, :]
    C = C.at[kk[:, None, None], np.arange(12)[None, :, None], xcol].set(Jac[1:, :, :12])
    # ∂c_k/∂x_{k+1} = -I for k+1 <= n-1 (x_n is fixed)
    kk = np.arange(0, n - 1)
    r = np.arange(12)
    C = C.at[kk[:, None], r[None, :], ix.nu + 12 * kk[:, None] + r[None, :]].set(-1.0)
    return C.reshape(12 * n, ix.nz)


def _limits_matrix(params, problem):
    """``g(z) = G z − h ≤ 0`` for the interior node states: (4·3·(N−1), nz) and (…,)."""
    n = problem.n_intervals
    ix = _index(problem)
    b_min, b_max, beta_max = problem.limits(params)
    rows, cols, sgn, rhs = [], [], [], []
    r = 0
    for k in range(n - 1):
        base = ix.nu + 12 * k
        for i in range(3):  # beta_i <= beta_max, -beta_i <= beta_max
            for s, kind in ((1.0, 0), (-1.0, 0)):
                rows.append(r)
                cols.append(base + i)
                sgn.append(s)
                rhs.append(kind)
                r += 1
        for i in range(3):  # b_i <= b_max, -b_i <= -b_min
            for s, kind in ((1.0, 1), (-1.0, 2)):
                rows.append(r)
                cols.append(base + 3 + i)
                sgn.append(s)
                rhs.append(kind)
                r += 1
    G = np.zeros((r, ix.nz))
    G[rows, cols] = sgn
    kinds = np.array(rhs)
    h = jnp.where(kinds == 0, beta_max, jnp.where(kinds == 1, b_max, -b_min))
    return jnp.asarray(G), h


class _State(NamedTuple):
    z: jax.Array           # accepted point
    xp: jax.Array          # (N, 18) passive warm starts at the segment starts
    c: jax.Array           # (12N,) continuity at z
    C: jax.Array           # (12N, nz) its Jacobian
    ok: jax.Array
    dz: jax.Array          # SQP step from z
    f: jax.Array           # objective (effort + limit terms) at z
    gdz: jax.Array         # ∇f · dz
    filt: jax.Array        # (max_iter + 1, 2) filter entries (θ, f); +inf = empty
    lam: jax.Array         # continuity multipliers (12N,)
    mu: jax.Array          # limit multipliers ν ≥ 0 (n_limits,)
    alpha: jax.Array       # step length of the pending trial
    k: jax.Array           # trials so far
    n_acc: jax.Array       # accepted steps so far
    done: jax.Array
    hist: History
    W: jax.Array           # (nz, nz) the step's model Hessian at z (before damping)
    damp: jax.Array        # Levenberg–Marquardt damping of the next KKT solve
    g: jax.Array           # (n_limits,) limit rows Gz − h at z (≤ 0 feasible)
    act: jax.Array         # (n_limits,) bool, the working set of the step dz


def _linearize(params, problem, x_start, x_goal, z, xp, dynamics="fast"):
    """Continuity ``c`` (12N,), its Jacobian ``C`` (12N, nz), ok (), next warm starts,
    and the segment Jacobians (N, 12, 24) ``C`` is assembled from."""
    U, Xi = _unpack(problem, z)
    X = _node_states(problem, x_start, x_goal, Xi)
    xe, xpe, ok, Jac = _segments_jacobian(params, problem, X[:-1], xp, U[:-1], U[1:], dynamics)
    c = (xe - X[1:]).reshape(-1)
    return c, _assemble_C(problem, Jac), ok.all(), _next_warm_starts(xp, xpe), Jac


def _next_warm_starts(xp, xpe):
    """Passive warm starts (N, 18) for the segment starts: the solution reached at each
    segment's end ``xpe`` is the guess for the following one's start (it does not change
    the answer); the first segment keeps its own."""
    return jnp.concatenate([xp[:1], xpe[:-1]], axis=0)


# ------------------------------------------------ curvature of the constraints
def _segment_index(problem):
    """Positions in ``z`` of each segment's inputs ``(x_k, u_k, u_{k+1})``: (N, 24) ints;
    ``nz`` (a dropped slot) for the fixed start state ``x_0``."""
    n = problem.n_intervals
    ix = _index(problem)
    k = np.arange(n)[:, None]
    xk = np.where(k >= 1, ix.nu + 12 * (k - 1) + np.arange(12)[None, :], ix.nz)
    return np.concatenate([xk, 6 * k + np.arange(6)[None, :],
                           6 * (k + 1) + np.arange(6)[None, :]], axis=1)


# The limits' working set (m and rad): a row is held as an equality when violated by more
# than ACTIVE_TOL (above round-off, so a row the last step put on its bound and let go
# stays let go), or when within ACTIVE_WINDOW of its bound with a positive multiplier.
ACTIVE_TOL = 1e-12
ACTIVE_WINDOW = 1e-6

HESSIAN_FD_STEP = 1e-6  # relative one-sided step of the curvature's differences


def _segments_curvature(params, problem, X0, XP0, Ua, Ub, Jac, lam, dynamics):
    """``∇²_w(λ_kᵀΦ_k)`` (N, 24, 24), the multiplier-weighted curvature of each segment in
    its inputs ``w_k = (x_k, u_k, u_{k+1})``, by one-sided differences of its gradient.

    The gradient ``Jac_kᵀλ_k`` at ``w_k`` is exact (forward mode, ``Jac`` (N, 12, 24));
    at ``w_k + h e_j`` it is reverse mode through the rollout, all 24 perturbations of
    all segments one batch of ``24 N`` segments.  Why not ``jax.hessian``: it compiles
    for minutes and (measured) disagrees with differences of this same reverse-mode
    gradient in the position columns.  Error: ``O(h |∇³|)`` plus the solves' round-off
    over ``h``, about 1e-6 relative; symmetrised.
    """
    n = X0.shape[0]
    W = jnp.concatenate([X0, Ua, Ub], axis=1)
    hj = HESSIAN_FD_STEP * (1.0 + jnp.abs(W))  # (N, 24)
    Wp = W[None] + jnp.eye(24)[:, None, :] * hj[None]  # (24, N, 24): input j moved in all
    Wp = Wp.reshape(24 * n, 24)
    lam_r = jnp.tile(lam, (24, 1))

    def lagrangian(Wp):
        xe = _segments(params, problem, Wp[:, :12], jnp.tile(XP0, (24, 1)), Wp[:, 12:18],
                       Wp[:, 18:], dynamics)[0]
        return jnp.sum(lam_r * xe)

    gp = jax.grad(lagrangian)(Wp).reshape(24, n, 24)
    g0 = jnp.einsum("nij,ni->nj", Jac, lam)
    H = jnp.transpose((gp - g0[None]) / jnp.transpose(hj)[:, :, None], (1, 2, 0))  # [n, i, j]
    return 0.5 * (H + jnp.transpose(H, (0, 2, 1)))


def _scatter_blocks(problem, B):
    """``Σ_k P_kᵀ B_k P_k`` (nz, nz): the segment blocks (N, 24, 24) placed at their inputs."""
    nz = _index(problem).nz
    idx = _segment_index(problem)
    full = jnp.zeros((nz + 1, nz + 1)).at[idx[:, :, None], idx[:, None, :]].add(B)
    return full[:nz, :nz]


def _solve_core(params, problem, opts, xa_goal, init):
    """One goal; ``init = (efforts (N+1, 6), nodes (N+1, 12), xp_nodes (N+1, 18))``.

    Each pass rolls the segments out at the trial point, accepts or rejects it by the
    filter, linearises them there if accepted (under ``vmap`` both branches run), and
    from the accepted point solves the Gauss–Newton KKT system for the next step and
    the continuity multipliers."""
    ix = _index(problem)
    n = problem.n_intervals
    nU, nz, nc = ix.nu, ix.nz, 12 * n
    x_start = start_state(params, problem)
    x_goal = jnp.concatenate([xa_goal, jnp.zeros(6)])
    eff0, nodes0, xp_nodes0 = init
    z0 = jnp.concatenate([eff0.reshape(-1), nodes0[1:-1].reshape(-1)])
    Hm = jnp.asarray(effort_hessian(problem))
    G, hv = _limits_matrix(params, problem)
    h_scale = jnp.max(jnp.diag(Hm))
    ng = G.shape[0]
    hess_E = jnp.zeros((nz, nz)).at[:nU, :nU].set(2 * Hm)

    def cost_terms(z):
        """Effort cost: value, gradient, Hessian; and the limit rows ``g = Gz − h``."""
        u = z[:nU]
        return u @ Hm @ u, jnp.concatenate([2 * Hm @ u, jnp.zeros(ix.nx)]), hess_E, G @ z - hv

    def working_set(g, nu):
        """Limit rows held as equalities in the next step: the violated ones, and those
        at their bound whose multiplier says they should stay there (a row whose
        multiplier turned negative is let go)."""
        return (g > ACTIVE_TOL) | ((nu > 0) & (g > -ACTIVE_WINDOW))

    def kkt_step(W, damp, C, grad, c, act, g):
        """SQP step and multipliers: the continuity rows and the working set's limit rows
        ``G_a`` as equalities, ``[W + (δ₀ + damp) I, Cᵀ, G_aᵀ; C, 0, 0; G_a, 0, 0]
        [dz; λ; ν] = −[∇E; c; g_a]`` (the other limit rows read ``ν_i = 0``).
        Returns ``(dz, λ, ν ≥ 0)``."""
        Ga = G * act[:, None]
        K = jnp.block([
            [W + (opts.damping0 * h_scale + damp) * jnp.eye(nz), C.T, Ga.T],
            [C, jnp.zeros((nc, nc + ng))],
            [Ga, jnp.zeros((ng, nc)), -jnp.diag(1.0 - act)]])
        sol = jnp.linalg.solve(K, -jnp.concatenate([grad, c, g * act]))
        return sol[:nz], sol[nz:nz + nc], jnp.maximum(0.0, sol[nz + nc:])

    def stationarity(grad, C, lam, nu):
        return jnp.max(jnp.abs(grad + C.T @ lam + G.T @ nu)) / (1.0 + jnp.max(jnp.abs(grad)))

    def theta(c, g):
        """The filter's infeasibility: ``|c|₁`` plus the limits' excess."""
        return jnp.sum(jnp.abs(c)) + jnp.sum(jnp.maximum(0.0, g))

    def violation(c, g):
        return jnp.maximum(jnp.max(jnp.abs(c)), jnp.maximum(0.0, jnp.max(g, initial=0.0)))

    # filter line search (Wächter & Biegler 2006, IPOPT's constants): a trial is taken
    # when the filter admits it and it improves the objective (Armijo, when the step
    # is a descent direction and the point nearly feasible) or the violation
    gam_th, gam_f, eta, s_th, s_f, delta = 1e-5, 1e-5, 1e-4, 1.1, 2.3, 1.0
    # a rejected trial damps the KKT system's primal block (Levenberg–Marquardt), from
    # lm_first, ×10 per rejection, ÷10 per acceptance; the step length is halved only
    # once the damping passes lm_max (relative to the cost's curvature scale)
    lm_first, lm_max = 1e-3 * h_scale, 1e6 * h_scale
    nan = jnp.full(opts.max_iter, jnp.nan)
    filt0 = jnp.full((opts.max_iter + 1, 2), jnp.inf)
    st = _State(z0, xp_nodes0[:-1], jnp.zeros(nc), jnp.zeros((nc, nz)), jnp.array(False),
                jnp.zeros(nz), jnp.array(jnp.inf), jnp.array(0.0), filt0,
                jnp.zeros(nc), jnp.zeros(ng), jnp.array(1.0), jnp.array(0),
                jnp.array(0), jnp.array(False), History(nan, nan, nan, nan, nan, nan),
                jnp.zeros((nz, nz)), jnp.array(0.0), jnp.zeros(ng), jnp.zeros(ng, bool))

    def cond(s):
        return (~s.done) & (s.k < opts.max_iter)

    def body(s):
        first = s.k == 0
        z_try = s.z + s.alpha * s.dz
        # the trial's residuals alone (one rollout); its Jacobian (24 tangents through the
        # rollout, the iteration's main cost) only once the trial is accepted
        U_t, Xi_t = _unpack(problem, z_try)
        c_t, xpe_t, ok_t = continuity(params, problem, x_start, x_goal, U_t, Xi_t, s.xp,
                                      opts.dynamics)
        c_t = c_t.reshape(-1)
        xp_t = _next_warm_starts(s.xp, xpe_t)
        theta_s = theta(s.c, s.g)  # at the accepted point
        f_t, grad_t, hess_t, g_t = cost_terms(z_try)
        th_t = theta(c_t, g_t)
        viol_t = violation(c_t, g_t)
        admitted = jnp.all((th_t < (1 - gam_th) * s.filt[:, 0])
                           | (f_t < s.filt[:, 1] - gam_f * s.filt[:, 0]))
        switching = (s.gdz < 0) & (s.alpha * (-s.gdz) ** s_f > delta * theta_s ** s_th)
        armijo = f_t <= s.f + eta * s.alpha * s.gdz
        better = (th_t <= (1 - gam_th) * theta_s) | (f_t <= s.f - gam_f * theta_s)
        tiny = s.alpha < 1e-8  # no admissible step along dz: take it (restart the filter)
        accept = first | (jnp.isfinite(f_t) & jnp.isfinite(th_t) & ok_t
                          & ((admitted & jnp.where(switching, armijo, better)) | tiny))
        # a step that is not an objective-descent (f-type) step enters the filter
        grow = accept & ~first & ~(switching & armijo)
        filt = jnp.where(tiny, filt0, s.filt)
        filt = filt.at[s.n_acc + 1].set(jnp.where(
            grow, jnp.array([(1 - gam_th) * theta_s, s.f - gam_f * theta_s]),
            filt[s.n_acc + 1]))
        filt = filt.at[0].set(jnp.where(first, jnp.array([1e4 * jnp.maximum(1.0, th_t),
                                                          -jnp.inf]), filt[0]))
        sel = lambda a, b: jnp.where(accept, a, b)
        z, c, ok, xp = sel(z_try, s.z), sel(c_t, s.c), sel(ok_t, s.ok), sel(xp_t, s.xp)
        step = jnp.where(first, 0.0, jnp.max(jnp.abs(z_try - s.z))) * accept

        def at_accepted():
            """Linearise at the new point, solve the KKT system for the next step."""
            _, C, _, _, Jac = _linearize(params, problem, x_start, x_goal, z_try, s.xp,
                                         opts.dynamics)
            grad, hess, g = grad_t, hess_t, g_t
            act = working_set(g, s.mu)
            if opts.hessian == "exact":
                def newton_hessian():
                    """The constraints' curvature, weighted by the least-squares multipliers
                    at this point, argmin |∇E + Gᵀν + Cᵀλ|.  (The QP's own multipliers feed
                    back: they carry the curvature term W dz of the last step, and W is
                    weighted by them; far from the solution that loop grows without bound.)
                    Then the inertia correction: the reduced Hessian ZᵀWZ (Z = Vc[nc:]ᵀ, an
                    orthonormal basis of C's null space) shifted to be positive definite by
                    δ ZZᵀ, which leaves the QP's multipliers those of the unshifted system."""
                    Uc, Sc, Vc = jnp.linalg.svd(C, full_matrices=True)
                    lam_ls = -Uc @ ((Vc[:nc] @ (grad + G.T @ s.mu)) / Sc)
                    U, Xi = _unpack(problem, z_try)
                    X = _node_states(problem, x_start, x_goal, Xi)
                    B = _segments_curvature(params, problem, X[:-1], s.xp, U[:-1], U[1:], Jac,
                                            lam_ls.reshape(n, 12), opts.dynamics)
                    W = hess + _scatter_blocks(problem, B)
                    Z = Vc[nc:].T
                    lmin = jnp.linalg.eigvalsh(Z.T @ W @ Z)[0]
                    return W + jnp.maximum(0.0, 1e-6 * h_scale - lmin) * (Z @ Z.T)

                # Newton once the violation is small; Gauss–Newton (the cost's Hessian) before
                near = viol_t <= opts.exact_below
                hess = jax.lax.cond(near, newton_hessian, lambda: hess)
            damp = jnp.where(s.damp <= lm_first * 1.0001, 0.0, s.damp / 10)  # trust again
            dz_new, lam_new, nu_new = kkt_step(hess, damp, C, grad, c_t, act, g)
            stat = stationarity(grad, C, s.lam, s.mu)
            small = jnp.max(jnp.abs(dz_new)) <= opts.tol_step * (1.0 + jnp.max(jnp.abs(z_try)))
            return (C, nu_new, dz_new, lam_new, f_t, grad @ dz_new, viol_t, stat,
                    small, hess, damp, g, act)

        def at_rejected():
            """The accepted point's numbers again, and a shorter step from it: the KKT
            system re-solved with the primal block damped ten times more."""
            _, grad, _, _ = cost_terms(s.z)
            stat = stationarity(grad, s.C, s.lam, s.mu)
            damp = jnp.maximum(s.damp * 10, lm_first)
            dz_new, lam_new, nu_new = kkt_step(s.W, damp, s.C, grad, s.c, s.act, s.g)
            return (s.C, nu_new, dz_new, lam_new, s.f, grad @ dz_new, violation(s.c, s.g),
                    stat, jnp.array(False), s.W, damp, s.g, s.act)

        C, mu, dz, lam, f, gdz, viol, stat, small, W, damp, g, act = jax.lax.cond(
            accept, at_accepted, at_rejected)
        done = (viol <= opts.tol_violation) & ok & ((stat <= opts.tol_stationarity) | small)
        done = done & ~first & accept
        # full steps while the damping can still grow; past that, halve the step length
        alpha = jnp.where(accept | (damp < lm_max), 1.0, s.alpha * 0.5)
        i = s.k
        h = s.hist
        cost = z[:nU] @ Hm @ z[:nU]
        if opts.progress:
            jax.debug.print(
                "trial {i:3d}  cost {c:.10e}  violation {v:.2e}  |grad L| {g:.2e}  "
                "step {st:.2e}  alpha {a:.1e}", i=i, c=cost, v=viol, g=stat, st=step, a=s.alpha)
        hist = History(h.cost.at[i].set(cost), h.violation.at[i].set(viol),
                       h.grad_norm.at[i].set(stat), h.step.at[i].set(step),
                       h.alpha.at[i].set(s.alpha), h.merit.at[i].set(f))
        return _State(z, xp, c, C, ok, dz, f, gdz, filt, lam, mu, alpha,
                      s.k + 1, s.n_acc + (accept & ~first), done, hist, W, damp, g, act)

    s = jax.lax.while_loop(cond, body, st)
    U, Xi = _unpack(problem, s.z)
    viol = violation(s.c, G @ s.z - hv)
    return TrajOptResult(
        U, _node_states(problem, x_start, x_goal, Xi), effort_cost(problem, U), viol,
        s.c.reshape(n, 12), s.n_acc, s.k, s.done, s.ok, s.lam.reshape(n, 12), s.hist)


_solve_jit = jax.jit(_solve_core, static_argnums=(1, 2))
_solve_batch_jit = jax.jit(jax.vmap(_solve_core, in_axes=(None, None, None, 0, 0)),
                           static_argnums=(1, 2))
_initial_guess_jit = jax.jit(initial_guess, static_argnums=(1, 3))


def solve(params: Params, problem: TrajOptProblem = TrajOptProblem(),
          opts: SolverOptions = SolverOptions(), xa_goal: jax.Array | None = None,
          init=None) -> TrajOptResult:
    """Solve the minimum-effort problem for one goal (jit-compiled end to end).

    ``xa_goal`` (6,) the goal actuators (default: :func:`check_goal` of the problem's
    goal pose, which raises :class:`TrajOptError` for an unreachable goal); ``init``
    the start point ``(efforts, nodes, xp_nodes)`` (default :func:`initial_guess`).  Check
    ``result.converged``; an infeasible problem returns its best point with
    ``converged == False`` and its ``violation``.
    """
    ensure_x64()
    if xa_goal is None:
        xa_goal = check_goal(params, problem)
    xa_goal = jnp.asarray(xa_goal, jnp.float64)
    init = _initial_guess_jit(params, problem, xa_goal) if init is None else init
    return _solve_jit(params, problem, opts, xa_goal, init)


def solve_batch(params: Params, problem: TrajOptProblem, xa_goals: jax.Array,
                opts: SolverOptions = SolverOptions(), init=None) -> TrajOptResult:
    """Solve for a batch of goals ``xa_goals`` (B, 6) at once (``vmap`` of :func:`solve`);
    every field of the result has a leading batch axis.  One goal's failure does not
    spoil the others (check ``converged`` per item)."""
    ensure_x64()
    xa_goals = jnp.asarray(xa_goals, jnp.float64)
    if init is None:  # per goal, with the unbatched (already compiled) guess
        inits = [_initial_guess_jit(params, problem, g) for g in xa_goals]
        init = tuple(jnp.stack([i[j] for i in inits]) for j in range(3))
    return _solve_batch_jit(params, problem, opts, xa_goals, init)


# ------------------------------------------------------------------- outputs, checks
@jax.jit
def _fk_path(params, xa, guess):
    def step(g, a):
        sol = forward_kinematics(params, a, g)
        return jnp.where(sol.converged, sol.xp, g), sol.q

    return jax.lax.scan(step, guess, xa)[1]


def _segments_dense(params, problem, efforts, nodes, xp_nodes):
    m = problem.steps_per_interval

    def one(x, xp, a, b):
        def step(c, j):
            x, xp = c
            x, xp, _ = rk4_step(params, x, xp, *_substep_efforts(a, b, j, m), problem.dt)
            return (x, xp), x

        return jax.lax.scan(step, (x, xp), jnp.arange(m))[1]

    return jax.vmap(one)(nodes[:-1], xp_nodes, efforts[:-1], efforts[1:])


_segments_dense_jit = jax.jit(_segments_dense, static_argnums=1)


def segment_trajectory(params: Params, problem: TrajOptProblem, efforts, nodes):
    """The motion the optimiser sees: each segment integrated from its node state.

    Returns numpy ``(t (N·m + 1,), X (N·m + 1, 12), q (N·m + 1, 24))`` at every RK4
    step (``q`` by forward kinematics along the path)."""
    nodes = jnp.asarray(nodes)
    home = home_configuration(params, problem.b_start, check=False)[:18]
    xp_nodes = _fk_path(params, nodes[:, :6], home)[:, :18]
    seg = _segments_dense_jit(params, problem, jnp.asarray(efforts), nodes, xp_nodes[:-1])
    X = np.concatenate([np.asarray(nodes[:1]), np.asarray(seg).reshape(-1, 12)])
    q = np.asarray(_fk_path(params, jnp.asarray(X[:, :6]), home))
    t = np.linspace(0.0, problem.T, X.shape[0])
    return t, X, q


def verify(params: Params, problem: TrajOptProblem, efforts, xa_goal, pose_goal,
           rtol: float = 1e-10, atol: float = 1e-12) -> dict:
    """Re-simulate the efforts from the start (single shooting) with the simulator's
    adaptive Dormand–Prince 5(4) integrator (:func:`ctjax.simulation.rollout_adaptive`,
    tolerances ``rtol``, ``atol``), independent of the optimiser's fixed-step RK4, and
    report the final errors: ``pose_error`` (max-norm of Q's pose minus the goal, m and
    rad), ``velocity_error`` (max-norm of the final Ẋa), ``actuator_error``,
    ``max_limit_excess`` along the motion (m or rad, ≤ 0 inside the limits), sampled at
    every RK4 step time (the output grid also keeps steps off the efforts' kinks).

    The open-loop motion is unstable (growth ≈ 12 1/s, the simulator issue), so this
    amplifies the RK4 model's discretisation error over the horizon; the errors say how
    far the optimiser's discrete model is from the continuous dynamics.
    """
    x0 = start_state(params, problem)
    xp0 = home_configuration(params, problem.b_start, check=False)[:18]
    t_nodes = jnp.linspace(0.0, problem.T, problem.n_intervals + 1)
    t_out = jnp.linspace(0.0, problem.T, problem.n_intervals * problem.steps_per_interval + 1)
    res = _adaptive_jit(params, x0, xp0, t_nodes, jnp.asarray(efforts, jnp.float64), t_out, rtol, atol)
    X = np.asarray(res.x)
    xf = X[-1]
    q_end = np.concatenate([np.asarray(res.xp[-1]), xf[:6]])  # the integrator's closed loop at T
    b_min, b_max, beta_max = (float(v) for v in problem.limits(params))
    excess = max(np.abs(X[:, :3]).max() - beta_max, X[:, 3:6].max() - b_max,
                 b_min - X[:, 3:6].min())
    return {"integrator": f"Dormand-Prince 5(4), rtol {rtol:g}, atol {atol:g} (adaptive, single shooting)",
            "steps": int(res.n_steps), "status": STATUS_NAMES[int(res.status)],
            "pose_error": float(np.abs(q_end[:6] - np.asarray(pose_goal)).max()),
            "actuator_error": float(np.abs(xf[:6] - np.asarray(xa_goal)).max()),
            "velocity_error": float(np.abs(xf[6:]).max()),
            "max_limit_excess": float(excess), "kinematics_ok": bool(res.ok)}


_adaptive_jit = jax.jit(lambda p, x0, xp0, tt, tu, to, rtol, atol: rollout_adaptive(
    p, x0, xp0, tt, tu, to, rtol=rtol, atol=atol, cond_max=None), static_argnums=(6, 7))
