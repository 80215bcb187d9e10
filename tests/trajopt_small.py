"""The small version of the trajectory-optimisation benchmark that the tests solve.

T = 0.15 s, 3 control intervals, RK4 with dt = 50 ms (1 step per interval), a small goal:
the same structure as the full problem (multiple shooting, limits, goal at rest), small
enough that every jitted function compiles once and solves in seconds.  Its fixtures
(``small_goal``, ``small_init``) are in ``conftest.py``.
"""

from ctjax.optimize import SolverOptions, TrajOptProblem

SMALL = TrajOptProblem(T=0.15, n_intervals=3, dt=0.05, goal_shift=(0.01, 0.005, -0.005),
                       goal_angles=(0.0, 0.05, 0.0))
# Gauss–Newton (the default): the zero start takes ≈ 54 trial points, the ID start ≈ 58;
# with the exact Hessian near the solution, ≈ 14 and ≈ 16
OPTS = SolverOptions(max_iter=100)
# Newton from trial EXACT_AFTER on (the first steps Gauss–Newton's, as in a batch)
EXACT_AFTER = 16
OPTS_EXACT = SolverOptions(max_iter=60, hessian="exact", exact_after=EXACT_AFTER)

SAME_OPTIMUM = 1e-3     # relative cost difference accepted as the same optimum (both feasible)
FEASIBLE = 1e-6         # goal pose / final velocity / continuity tolerance of a feasible answer
# |cost − ctjax's| / ctjax's accepted for a baseline on the same discretised NLP (IPOPT's tol
# 1e-10 and ctjax's 1e-9 feasibility leave the costs within about 1e-12 of each other)
BASELINE_SAME_COST = 1e-8
