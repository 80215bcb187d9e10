"""Minimum-effort trajectory optimisation through the differentiable simulator.

The problem (:class:`TrajOptProblem`, defaults = the benchmark problem): start at rest
at the ``docs/conventions.md`` home pose (``b = 0.35`` m, ``beta = 0``), reach at ``T`` and at rest the
platform pose ``Q`` shifted by ``goal_shift`` (m) from home with Euler angles
``goal_angles`` (rad, ``[psiQ, thetaQ, phiQ]``), minimising::

    E = ∫₀ᵀ (T1² + T2² + T3² + 0.01 (F1² + F2² + F3²)) dt       (N² m² s, N² s)

with the efforts ``u = [T1, T2, T3, F1, F2, F3]`` piecewise linear on ``n_intervals``
equal intervals (``u`` at the ``n_intervals + 1`` nodes are the controls), the limits
``b_min ≤ b_i ≤ b_max`` and ``|beta_i| ≤ beta_max`` at every node, and the dynamics the
reduced model (Eq. 36) integrated by RK4 with the loop-closure projection (step ``dt``;
``SolverOptions.dynamics`` picks the implementation, :func:`ctjax.backend.backend`: the fast
path by default, the paper's formulation with ``"reference"``).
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

The solver (a filtered SQP with a Gauss–Newton or exact Hessian) is described in
:mod:`ctjax.optimize.solver`.

Modules, one concern each:

* :mod:`~ctjax.optimize.problem`: :class:`TrajOptProblem`, :class:`SolverOptions`, the
  results, the goal and the cost;
* :mod:`~ctjax.optimize.transcription`: the decision vector, the segments ``Φ`` and their
  Jacobians, continuity and limits;
* :mod:`~ctjax.optimize.guess`: the start point (:func:`initial_guess`);
* :mod:`~ctjax.optimize.curvature`: the constraints' curvature (exact-Hessian steps);
* :mod:`~ctjax.optimize.solver`: the SQP (:func:`solve`, :func:`solve_batch`,
  :func:`compile_solver`, :func:`prepare_solver`);
* :mod:`~ctjax.optimize.verify`: the dense motion and an independent re-simulation.

Units: SI throughout (rad, m, s, N·m, N).
"""

from __future__ import annotations

from ctjax._deprecation import deprecated_alias
from ctjax.optimize.guess import initial_guess
from ctjax.optimize.problem import (
    EFFORT_WEIGHTS,
    HESSIANS,
    History,
    SolverOptions,
    TrajOptError,
    TrajOptProblem,
    TrajOptResult,
    check_goal,
    effort_cost,
    effort_hessian,
    goal_actuators,
    goal_pose,
    limit_violations,
    start_state,
)
from ctjax.optimize.solver import CompiledSolver, compile_solver, prepare_solver, solve, solve_batch
from ctjax.optimize.transcription import continuity, segment_rollout, single_shooting_rollout
from ctjax.optimize.verify import prepare_checks, segment_trajectory, verify

__all__ = [
    "TrajOptProblem", "SolverOptions", "TrajOptResult", "History", "TrajOptError",
    "EFFORT_WEIGHTS", "HESSIANS", "goal_pose", "goal_actuators", "start_state", "effort_hessian",
    "effort_cost", "initial_guess", "segment_rollout", "continuity", "single_shooting_rollout",
    "solve", "solve_batch", "compile_solver", "CompiledSolver", "prepare_solver", "check_goal", "limit_violations",
    "segment_trajectory", "verify", "prepare_checks",
]

# Old name (one release): ``ctjax.rollout`` is the simulator's fixed-step rollout.
rollout = deprecated_alias(single_shooting_rollout, "ctjax.optimize.rollout",
                           "ctjax.optimize.single_shooting_rollout")
