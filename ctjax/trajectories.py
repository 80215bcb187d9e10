"""The paper's actuator paths (Eq. 41, Eq. 42) with exact derivatives.

Each path maps time ``t`` (s) to ``Xa = [beta1, beta2, beta3, b1, b2, b3]`` (rad, m);
:func:`sample` returns positions, rates and accelerations, the derivatives by
forward-mode autodiff of the closed-form expressions (exact, not finite differences).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = ["eq41", "eq42", "PATHS", "PathSamples", "sample"]


def _paper_path(b0: float, scale: float) -> Callable[[jax.Array], jax.Array]:
    def path(t: jax.Array) -> jax.Array:
        beta = (jnp.pi / 10) * jnp.sin(2 * t) * jnp.ones(3)
        b = b0 + scale * jnp.stack(
            [-4 * jnp.sin(0.5 * t), -5 * jnp.sin(t), 4.5 * jnp.sin(2 * t)])
        return jnp.concatenate([beta, b])

    return path


eq41 = _paper_path(0.35, 0.01)
eq41.__doc__ = "Eq. 41 (Fig. 7–8): beta_i = (π/10) sin 2t; b = 0.35 + 0.01[-4 sin t/2, -5 sin t, 4.5 sin 2t]."
eq42 = _paper_path(0.39132, 0.02)
eq42.__doc__ = "Eq. 42 (Fig. 9–12): beta_i = (π/10) sin 2t; b = 0.39132 + 0.02[-4 sin t/2, -5 sin t, 4.5 sin 2t]."
PATHS: dict[str, Callable[[jax.Array], jax.Array]] = {"eq41": eq41, "eq42": eq42}


class PathSamples(NamedTuple):
    """``t`` (T,) s; ``xa``, ``xad``, ``xadd`` (T, 6)."""

    t: jax.Array
    xa: jax.Array
    xad: jax.Array
    xadd: jax.Array


def sample(path: Callable[[jax.Array], jax.Array] | str, t: jax.Array) -> PathSamples:
    """Positions, rates and accelerations of ``path`` at times ``t`` (T,)."""
    if isinstance(path, str):
        try:
            path = PATHS[path]
        except KeyError:
            raise ValueError(f"unknown path {path!r}; choose from {sorted(PATHS)}") from None
    t = jnp.asarray(t, dtype=jnp.float64)

    def one(ti):
        vel = lambda s: jax.jvp(path, (s,), (jnp.ones_like(s),))[1]
        x, v = jax.jvp(path, (ti,), (jnp.ones_like(ti),))
        _, a = jax.jvp(vel, (ti,), (jnp.ones_like(ti),))
        return x, v, a

    xa, xad, xadd = jax.vmap(one)(t)
    return PathSamples(t, xa, xad, xadd)
