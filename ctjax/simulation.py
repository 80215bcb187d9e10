"""Forward simulation of the reduced model (Eq. 36): state ``x = [Xa, Ẋa]`` (12,).

The passive coordinates are recovered from the loop constraints at every evaluation
(forward kinematics warm-started from the last one), so the loop never drifts open.

Core step API (stable; other modules build on it):

* :func:`state_derivative` — ``ẋ = [Ẋa, Ẍa]`` from ``x`` and the efforts;
* :func:`rk4_step` — one classical RK4 step with efforts linear over the step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ctjax.kinematics import forward_kinematics
from ctjax.params import Params
from ctjax.virtual_work import forward_dynamics

__all__ = ["state_derivative", "rk4_step"]


def state_derivative(params: Params, x: jax.Array, efforts: jax.Array, xp_guess: jax.Array):
    """``ẋ = [Ẋa, M̃⁻¹(F̄ − S̃Ẋa − G̃)]`` (12,) (Eq. 36).

    Args:
      x: state ``[beta1..3, b1..3, dbeta1..3, db1..3]`` (12,), rad, m, rad/s, m/s.
      efforts: ``[T1, T2, T3, F1, F2, F3]`` (6,), N·m and N.
      xp_guess: passive coordinates (18,) to warm-start forward kinematics.

    Returns:
      ``(xdot (12,), xp (18,), converged ())``.
    """
    sol = forward_kinematics(params, x[:6], xp_guess)
    xadd = forward_dynamics(params, sol.q, x[6:], efforts)
    return jnp.concatenate([x[6:], xadd]), sol.xp, sol.converged


def rk4_step(
    params: Params,
    x: jax.Array,
    xp_guess: jax.Array,
    u0: jax.Array,
    u1: jax.Array,
    dt: float | jax.Array,
):
    """One RK4 step of length ``dt`` (s) with efforts linear from ``u0`` to ``u1`` (6,).

    Returns ``(x_next (12,), xp_next (18,), converged ())``; ``xp_next`` is the passive
    configuration at ``x_next`` (the warm start of the next step), ``converged`` is
    True when every kinematics solve of the step converged.
    """
    u_mid = 0.5 * (u0 + u1)
    k1, xp1, ok1 = state_derivative(params, x, u0, xp_guess)
    k2, xp2, ok2 = state_derivative(params, x + 0.5 * dt * k1, u_mid, xp1)
    k3, xp3, ok3 = state_derivative(params, x + 0.5 * dt * k2, u_mid, xp2)
    k4, _, ok4 = state_derivative(params, x + dt * k3, u1, xp3)
    x_next = x + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    sol = forward_kinematics(params, x_next[:6], xp1)
    return x_next, sol.xp, ok1 & ok2 & ok3 & ok4 & sol.converged
