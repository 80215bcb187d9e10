"""Checks and outputs of a solution: the dense motion the optimiser sees
(:func:`segment_trajectory`) and an independent re-simulation (:func:`verify`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ctjax.backend import backend
from ctjax.geometry import home_configuration
from ctjax.optimize.problem import TrajOptProblem, start_state
from ctjax.optimize.transcription import substep_efforts
from ctjax.params import Params
from ctjax.program_store import stored
from ctjax.simulation import STATUS_NAMES, STATUS_OK, rollout_adaptive

__all__ = ["segment_trajectory", "verify", "prepare_checks"]

# The re-simulation's default tolerances (relative, absolute) of :func:`verify`.
RTOL, ATOL = 1e-10, 1e-12


def _segments_dense(params, problem, efforts, nodes, home, dynamics):
    """The loop closure at every node (warm-started node to node from ``home`` (18,); a failed
    node keeps the last good guess) and every RK4 state of each segment integrated from its
    node: ``(xp of node 0 (18,), X (N, m, 12), XP (N, m, 18))``, ``XP`` each step's projection.

    The segments are the rows of one batch, stepped ``m`` times by the backend's
    ``rk4_interval_batch`` of one step (a loop of slope evaluations: one copy of the dynamics
    in the program, the states of ``rk4_step`` to round-off)."""
    be = backend(dynamics)
    m = problem.steps_per_interval

    def close(g, a):
        sol = be.forward_kinematics(params, a, g)
        return jnp.where(sol.converged, sol.xp, g), sol.xp

    _, xp_nodes = jax.lax.scan(close, home, nodes[:, :6])

    def step(c, j):
        ua, ub = substep_efforts(efforts[:-1], efforts[1:], j, m)
        x, xp, _ = be.rk4_interval_batch(params, *c, ua, ub, problem.dt, 1)
        return (x, xp), (x, xp)

    X, XP = jax.lax.scan(step, (nodes[:-1], xp_nodes[:-1]), jnp.arange(m))[1]
    return xp_nodes[0], jnp.swapaxes(X, 0, 1), jnp.swapaxes(XP, 0, 1)


_segments_dense_jit = stored(_segments_dense, name="segments_dense", static_argnums=(1, 5))


def segment_trajectory(params: Params, problem: TrajOptProblem, efforts, nodes, dynamics: str = "fast"):
    """The motion the optimiser sees: each segment integrated from its node state by the
    backend ``dynamics`` (:func:`ctjax.backend.backend`, as ``SolverOptions.dynamics``).

    ``efforts`` (N+1, 6), ``nodes`` (N+1, 12).  Returns numpy ``(t (N·m + 1,),
    X (N·m + 1, 12), q (N·m + 1, 24))`` at every RK4 step (``q``: each step's loop closure)."""
    xp0, X, XP = _segments_dense_jit(*_dense_args(params, problem, efforts, nodes, dynamics))
    X = np.concatenate([np.asarray(nodes, float)[:1], np.asarray(X).reshape(-1, 12)])
    XP = np.concatenate([np.asarray(xp0)[None], np.asarray(XP).reshape(-1, 18)])
    t = np.linspace(0.0, problem.T, X.shape[0])
    return t, X, np.concatenate([XP, X[:, :6]], axis=1)


def verify(params: Params, problem: TrajOptProblem, efforts, xa_goal, pose_goal,
           rtol: float = RTOL, atol: float = ATOL) -> dict:
    """Re-simulate the efforts from the start (single shooting) with the simulator's
    adaptive Dormand–Prince 5(4) integrator (:func:`ctjax.simulation.rollout_adaptive`,
    tolerances ``rtol``, ``atol``), independent of the optimiser's fixed-step RK4, and
    report the final errors: ``pose_error`` (max-norm of Q's pose minus the goal, m and
    rad), ``velocity_error`` (max-norm of the final Ẋa), ``actuator_error``,
    ``max_limit_excess`` along the motion (m or rad, ≤ 0 inside the limits), sampled at
    every RK4 step time (the output grid also keeps steps off the efforts' kinks).

    The open-loop motion is unstable (growth ≈ 12 1/s, measured by the paper check), so this
    amplifies the RK4 model's discretisation error over the horizon; the errors say how
    far the optimiser's discrete model is from the continuous dynamics.
    """
    res = _adaptive_jit(*_verify_args(params, problem, efforts, rtol, atol))
    X = np.asarray(res.x)
    xf = X[-1]
    q_end = np.concatenate([np.asarray(res.xp)[-1], xf[:6]])  # the integrator's closed loop at T
    b_min, b_max, beta_max = (float(v) for v in problem.limits(params))
    excess = max(np.abs(X[:, :3]).max() - beta_max, X[:, 3:6].max() - b_max,
                 b_min - X[:, 3:6].min())
    return {"integrator": f"Dormand-Prince 5(4), rtol {rtol:g}, atol {atol:g} (adaptive, single shooting)",
            "steps": int(res.n_steps), "status": STATUS_NAMES[int(res.status)],
            "pose_error": float(np.abs(q_end[:6] - np.asarray(pose_goal)).max()),
            "actuator_error": float(np.abs(xf[:6] - np.asarray(xa_goal)).max()),
            "velocity_error": float(np.abs(xf[6:]).max()),
            "max_limit_excess": float(excess), "kinematics_ok": int(res.status) == STATUS_OK}


_adaptive_jit = stored(lambda p, x0, xp0, tt, tu, to, rtol, atol: rollout_adaptive(
    p, x0, xp0, tt, tu, to, rtol=rtol, atol=atol, cond_max=None), name="verify_adaptive", static_argnums=(6, 7))


# The programs' arguments, built on the host (eager jax.numpy would compile a program per
# operation), the same way for a call and for :func:`prepare_checks`.
def _home_xp(params, problem):
    """The passive coordinates (18,) of the home pose at the start stroke: the warm start of both."""
    return np.asarray(home_configuration(params, problem.b_start, check=False))[:18]


def _dense_args(params, problem, efforts, nodes, dynamics):
    return (params, problem.structure(), np.asarray(efforts, np.float64), np.asarray(nodes, np.float64),
            _home_xp(params, problem), dynamics)


def _verify_args(params, problem, efforts, rtol, atol):
    x0 = start_state(params, problem)
    xp0 = _home_xp(params, problem)
    t_nodes = np.linspace(0.0, problem.T, problem.n_intervals + 1)
    t_out = np.linspace(0.0, problem.T, problem.n_intervals * problem.steps_per_interval + 1)
    return (params, x0, xp0, t_nodes, np.asarray(efforts, np.float64), t_out, rtol, atol)


def prepare_checks(params: Params, problem: TrajOptProblem, dynamics: str = "fast") -> None:
    """Compile (or load) the programs of :func:`segment_trajectory` and :func:`verify` (default
    tolerances) for ``problem`` without running them, so that both answer at once after a
    solve; meant for a background thread while the solver compiles and runs."""
    n = problem.n_intervals + 1
    _segments_dense_jit.prepare(*_dense_args(params, problem, np.zeros((n, 6)), np.zeros((n, 12)), dynamics))
    _adaptive_jit.prepare(*_verify_args(params, problem, np.zeros((n, 6)), RTOL, ATOL))
