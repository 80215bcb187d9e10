"""The minimum-effort problem: its description (:class:`TrajOptProblem`), the solver's
options (:class:`SolverOptions`), its results (:class:`TrajOptResult`, :class:`History`),
the goal (:func:`check_goal`), and the exact cost (:func:`effort_cost`).

Units: SI throughout (rad, m, s, N·m, N).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ctjax.backend import BACKENDS
from ctjax.geometry import home_configuration
from ctjax.kinematics import ACCEPT_TOL, inverse_kinematics
from ctjax.params import Params
from ctjax.program_store import stored
from ctjax.runtime import ensure_x64

__all__ = [
    "EFFORT_WEIGHTS", "HESSIANS", "TrajOptError", "TrajOptProblem", "SolverOptions", "History",
    "TrajOptResult", "goal_pose", "start_state", "goal_actuators", "check_goal",
    "limit_violations", "effort_hessian", "effort_cost",
]

EFFORT_WEIGHTS = (1.0, 1.0, 1.0, 0.01, 0.01, 0.01)  # T1..3 (N m)^2, F1..3 N^2
HESSIANS = ("exact", "gauss-newton")  # SolverOptions.hessian


class TrajOptError(ValueError):
    """A goal that cannot be reached (outside the workspace, or outside the limits)."""


@dataclasses.dataclass(frozen=True)
class TrajOptProblem:
    """The minimum-effort problem (defaults: the benchmark problem).  Frozen and hashable: a static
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

    def structure(self) -> TrajOptProblem:
        """This problem with its goal left out (``goal_shift``, ``goal_angles`` zeroed): the
        static key of the compiled solver, start point and re-simulation.  The goal enters
        those programs only as the traced goal actuators, so problems that differ in their
        goal alone run one compiled program."""
        return dataclasses.replace(self, goal_shift=(0.0, 0.0, 0.0), goal_angles=(0.0, 0.0, 0.0))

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
    ``progress``: print one line per trial as it runs (host callbacks: neither the program
    store nor XLA's disk cache keeps such a program, so each process compiles it again; the
    returned ``history`` has the same rows); ``dynamics``: ``"fast"`` (:mod:`ctjax.fast`,
    the default) or ``"reference"`` (the paper's formulation) for every model evaluation
    of the solver: the start point, the rollouts and their Jacobians, the dense motion
    (:func:`ctjax.backend.backend`) — the same RK4 model to round-off
    (``tests/test_fast.py``); the fast one linearises the full benchmark problem about 15×
    sooner.  ``hessian``: ``"gauss-newton"`` (the default: the cost's Hessian only;
    linear convergence, cheap steps, a compile half as long; the full benchmark problem
    in 15 trial points, the small test problem in about 55) or ``"exact"`` (Gauss–Newton
    while the violation is above ``exact_below``, then the Lagrangian's exact Hessian
    with an inertia correction: the test problem in 14–16 trial points, but each Newton
    step costs a reverse-mode pass through the rollouts, 30–100 s on the full problem,
    whose inverse-dynamics start is already below ``exact_below``, so that Newton starts
    with poor multipliers and takes a long detour).  ``exact_after``: with ``"exact"``,
    the number of trial points that use Gauss–Newton before Newton may start.  In
    :func:`solve_batch` the exact Hessian is computed for the whole batch or not at all (a
    branch per goal would compute both under ``vmap``): it is computed once some goal's
    violation is below ``exact_below`` and the trial count has reached ``exact_after``, so a
    batch pays for Newton steps only after its ``exact_after`` cheap ones.  ``devices``:
    split every trial's segment linearisation (and the curvature) over the first
    ``devices`` JAX devices, each taking a share of the segments (the rest of the step is
    replicated); it needs that many devices in the process (``jax_num_cpu_devices``,
    ``docs/optimisation.md``), and :func:`solve_batch` takes only 1.
    """

    max_iter: int = 150
    tol_violation: float = 1e-9
    tol_stationarity: float = 1e-8
    tol_step: float = 1e-9
    damping0: float = 1e-10
    progress: bool = False  # print one line per trial (jax.debug.print)
    dynamics: str = "fast"
    hessian: str = "gauss-newton"
    exact_below: float = 1e-3
    exact_after: int = 0
    devices: int = 1

    def __post_init__(self):
        if self.dynamics not in BACKENDS:
            raise ValueError(f"SolverOptions.dynamics must be one of {BACKENDS}, got {self.dynamics!r}")
        if self.hessian not in HESSIANS:
            raise ValueError(f"SolverOptions.hessian must be one of {HESSIANS}, got {self.hessian!r}")
        if not self.exact_below >= 0:
            raise ValueError(f"SolverOptions.exact_below must be >= 0, got {self.exact_below}")
        if not (isinstance(self.exact_after, int) and not isinstance(self.exact_after, bool)
                and self.exact_after >= 0):
            raise ValueError(f"SolverOptions.exact_after must be an int >= 0, got {self.exact_after!r}")
        if not (isinstance(self.devices, int) and not isinstance(self.devices, bool) and self.devices >= 1):
            raise ValueError(f"SolverOptions.devices must be an int >= 1, got {self.devices!r}")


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
    home = home_configuration(params, problem.b_start, check=False)
    xp = jnp if isinstance(home, jax.core.Tracer) else np  # on the host when concrete
    home = xp.asarray(home)
    return jnp.asarray(xp.concatenate([home[:3] + xp.asarray(problem.goal_shift),
                                       xp.asarray(problem.goal_angles, dtype=xp.float64)]))


def start_state(params: Params, problem: TrajOptProblem) -> jax.Array:
    """Start state ``[Xa, Ẋa]`` (12,): ``beta = 0``, ``b = b_start``, at rest."""
    return jnp.asarray(np.concatenate([np.zeros(3), np.full(3, problem.b_start), np.zeros(6)]))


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


_goal_actuators_jit = stored(goal_actuators, name="goal_actuators", static_argnums=(2,))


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
