"""The solver's start point: a rest-to-rest quintic in actuator space (:func:`initial_guess`)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from ctjax._api import public
from ctjax.backend import backend
from ctjax.geometry import home_configuration
from ctjax.optimize.problem import TrajOptProblem, start_state
from ctjax.params import Params
from ctjax.program_store import stored

__all__ = ["initial_guess"]


def _quintic(tau):
    s = tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)
    ds = 30 * tau ** 2 * (1 - tau) ** 2
    dds = 60 * tau * (1 - tau) * (1 - 2 * tau)
    return s, ds, dds


@public(shapes={"xa_goal": (6,)}, static_argnames=("problem", "efforts", "dynamics"), jit=False)
def initial_guess(params: Params, problem: TrajOptProblem, xa_goal: jax.Array,
                  efforts: str = "inverse-dynamics", dynamics: str = "fast"):
    """Rest-to-rest quintic in actuator space (node states) and node efforts (jit-compiled).

    ``xa_goal`` (6,) the goal actuators (rad, m).  ``efforts``: ``"inverse-dynamics"`` (the
    efforts that drive the quintic, a start close to feasible) or ``"zero"`` (cheaper to
    compile; the first Gauss–Newton step finds the gravity load).  ``dynamics``: whose
    forward kinematics and inverse dynamics (:func:`ctjax.backend.backend`).  Returns
    ``(efforts (N+1, 6), nodes (N+1, 12), xp_nodes (N+1, 18))``.
    """
    if efforts not in ("inverse-dynamics", "zero"):
        raise ValueError(f"initial_guess: efforts must be 'inverse-dynamics' or 'zero', "
                         f"got {efforts!r}")
    # one compiled program per problem structure: the goal is traced (TrajOptProblem.structure)
    return _initial_guess(params, problem.structure(), jnp.asarray(xa_goal, jnp.float64), efforts, dynamics)


@functools.partial(stored, name="initial_guess", static_argnums=(1, 3, 4))
def _initial_guess(params, problem, xa_goal, efforts, dynamics):
    be = backend(dynamics)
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
        sol = be.forward_kinematics(params, a, g)
        return sol.xp, sol

    _, sols = jax.lax.scan(fk, guess, xa)
    if efforts == "inverse-dynamics":
        eff = jax.vmap(lambda q, v, a: be.inverse_dynamics(params, q, v, a)[0])(sols.q, xad, xadd)
    else:
        eff = jnp.zeros((n + 1, 6))
    return eff, jnp.concatenate([xa, xad], axis=1), sols.xp
