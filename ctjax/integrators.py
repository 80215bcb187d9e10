"""Fixed-step integrators shared by every dynamics implementation (reference and fast path).

The state is ``x = [Xa, Ẋa]`` (12, ...) with any trailing batch axes; the passive
coordinates ``xp`` (18, ...) ride along as the warm start of each kinematics solve.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

# Classical RK4 as a loop over its four stages: stage offsets (of dt, times the previous stage's
# slope), weights, and where in [u0, u1] each stage samples the efforts.
_RK4_OFFSET = (0.0, 0.5, 0.5, 1.0)
_RK4_WEIGHT = (1 / 6, 1 / 3, 1 / 3, 1 / 6)
_RK4_INPUT = (0.0, 0.5, 0.5, 1.0)


def rk4_stages(derivative, project, x, xp_guess, u0, u1, dt):
    """RK4 with a loop-closure projection, written once for every dynamics implementation.

    ``derivative(x, u, xp_guess) -> (xdot, xp, converged)`` and ``project(xa, xp_guess)
    -> (xp, converged)``.  The four stages run as one ``lax.scan``, so XLA compiles the
    dynamics once, not four times (compile of the step about halves; results equal the
    unrolled form to round-off).  The projection at ``x_next`` is warm-started from the
    last stage's passive coordinates (at ``x + dt k3``, the closest to ``x_next``).
    """
    x = jnp.asarray(x, dtype=jnp.float64)
    coeffs = tuple(jnp.asarray(c, dtype=x.dtype) for c in (_RK4_OFFSET, _RK4_WEIGHT, _RK4_INPUT))

    def stage(carry, c):
        k_prev, xp, acc, ok = carry
        offset, weight, s = c
        k, xp_new, ok_k = derivative(x + (offset * dt) * k_prev, u0 + s * (u1 - u0), xp)
        return (k, xp_new, acc + weight * k, ok & ok_k), xp_new

    zero = jnp.zeros_like(x)
    (_, _, acc, ok), xps = jax.lax.scan(stage, (zero, xp_guess, zero, jnp.ones(x.shape[1:], bool)), coeffs)
    x_next = x + dt * acc
    xp_next, ok_p = project(x_next[:6], xps[-1])
    return x_next, xp_next, ok & ok_p
