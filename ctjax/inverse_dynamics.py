"""Inverse dynamics: actuator efforts and joint reactions along a motion.

Two independent formulations, which agree to round-off (tested):

* ``"lagrange"``: Eq. 30, ``F̄ = (M q̈ + C q̇ + G)_a + J_aᵀ λ`` with
  ``λ = −J_p⁻ᵀ (M q̈ + C q̇ + G)_p`` (energies → autodiff, ``ctjax.dynamics``);
* ``"virtual-work"``: Eq. 40, ``F̄ = −Σ_b J̃_bᵀ W_b`` (per-body Newton–Euler wrenches,
  ``ctjax.virtual_work``); ``λ`` from the same passive-row balance.

A motion is given by the actuators ``Xa(t)`` and their first two derivatives; the
passive coordinates come from forward kinematics, warm-started row by row.
Conventions: ``docs/conventions.md``.
"""

from __future__ import annotations

from functools import partial
from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp

from ctjax._api import public
from ctjax.dynamics import coriolis_vector, gravity_vector, mass_matrix, multipliers
from ctjax.kinematics import (
    KinematicsSolution,
    forward_kinematics,
    null_space,
    null_space_drift,
    split_jacobian,
)
from ctjax.params import Params
from ctjax.program_store import stored
from ctjax.virtual_work import generalized_inertial_forces

__all__ = [
    "Method", "METHODS", "kinematic_state", "inverse_dynamics", "follow_path",
    "InverseDynamicsResult", "inverse_dynamics_path",
]

Method = Literal["lagrange", "virtual-work"]
METHODS: tuple[str, ...] = ("lagrange", "virtual-work")
_CONTINUATION_STEPS = 32


@public(shapes={"q": (24,), "xad": (6,), "xadd": (6,)})
def kinematic_state(params: Params, q: jax.Array, xad: jax.Array, xadd: jax.Array):
    """``(q̇, q̈)`` (24,) each from a closed ``q`` and the actuator rates (Eq. 31).

    ``q̇ = N Ẋa``, ``q̈ = N Ẍa + Ṅ Ẋa``.
    """
    N = null_space(params, q)
    qd = N @ xad
    return qd, N @ xadd + null_space_drift(params, q, qd)


@public(shapes={"q": (24,), "xad": (6,), "xadd": (6,)}, static_argnames=("method",))
def inverse_dynamics(
    params: Params, q: jax.Array, xad: jax.Array, xadd: jax.Array, method: Method = "virtual-work"
) -> tuple[jax.Array, jax.Array]:
    """Efforts ``F̄ = [T1..3, F1..3]`` (6,) (N·m, N) and multipliers ``λ`` (18,) (N).

    ``q`` (24,) a closed configuration, ``xad``/``xadd`` (6,) actuator rates and
    accelerations.  ``method`` is ``"lagrange"`` (Eq. 30) or ``"virtual-work"`` (Eq. 40).
    """
    qd, qdd = kinematic_state(params, q, xad, xadd)
    if method == "lagrange":
        h = mass_matrix(params, q) @ qdd + coriolis_vector(params, q, qd) + gravity_vector(params, q)
    elif method == "virtual-work":
        h = generalized_inertial_forces(params, q, qd, qdd)
    else:
        raise ValueError(f"unknown inverse-dynamics method {method!r}; use one of {METHODS}")
    lam = multipliers(params, q, h)
    _, Ja = split_jacobian(params, q)
    return h[18:] + Ja.T @ lam, lam


@public(shapes={"xa": (None, 6), "guess": (18,)}, jit=False)
def follow_path(params: Params, xa: jax.Array, guess: jax.Array | None = None) -> KinematicsSolution:
    """Forward kinematics along rows of actuator values ``xa`` (T, 6), warm-started (jitted).

    Starts from ``guess`` (18,) or, by default, from the home pose (docs/conventions.md) at the mean
    of the first row's ``b`` and walks a straight line in actuator space to the first
    row (continuation), so that a first row far from home still assembles.  Compiled once
    per number of rows, the traced program kept in the program store.
    """
    xa = jnp.asarray(xa, dtype=jnp.float64)
    if guess is None:
        return _follow_path_from_home(params, xa)
    return _follow_path_from(params, xa, jnp.asarray(guess, dtype=jnp.float64))


@partial(stored, name="follow_path_from_home")
def _follow_path_from_home(params: Params, xa: jax.Array) -> KinematicsSolution:
    home = forward_kinematics(params, jnp.concatenate([jnp.zeros(3), jnp.full(3, jnp.mean(xa[0, 3:]))]))
    s = jnp.linspace(0.0, 1.0, _CONTINUATION_STEPS)[:, None]
    ramp = home.xa[None] * (1 - s) + xa[0][None] * s
    return _scan_fk(params, xa, _scan_fk(params, ramp, home.xp).xp[-1])


@partial(stored, name="follow_path")
def _follow_path_from(params: Params, xa: jax.Array, guess: jax.Array) -> KinematicsSolution:
    return _scan_fk(params, xa, guess)


def _scan_fk(params: Params, xa: jax.Array, guess: jax.Array) -> KinematicsSolution:
    def step(xp, a):
        sol = forward_kinematics(params, a, xp)
        # Keep the last good guess so that one failed row does not poison the rest.
        return jnp.where(sol.converged, sol.xp, xp), sol

    _, sols = jax.lax.scan(step, guess, xa)
    return sols


class InverseDynamicsResult(NamedTuple):
    """Inverse dynamics along a motion of ``T`` rows.

    ``efforts`` (T, 6) ``[T1, T2, T3, F1, F2, F3]`` (N·m, N); ``q`` (T, 24);
    ``lam`` (T, 18) (N); ``residual`` (T,) loop-closure max-norm (m); ``converged`` (T,)
    the row's kinematics converged; ``finite`` (T,) the row's inputs (``xa``, ``xad``,
    ``xadd``) and its efforts and reactions are finite (a NaN rate gives ``False``, not a
    silent NaN effort).  ``ok`` (T,): both.
    """

    efforts: jax.Array
    q: jax.Array
    lam: jax.Array
    residual: jax.Array
    converged: jax.Array
    finite: jax.Array

    @property
    def ok(self) -> jax.Array:
        return self.converged & self.finite


@partial(stored, name="inverse_dynamics_path", static_argnums=(4,))
def _inverse_dynamics_path(params, xa, xad, xadd, method):
    sols = follow_path(params, xa)
    # One row per loop step, not vmap: the reference's vmapped solves are batched LAPACK calls,
    # which can hang in a process with several CPU devices (docs/known-issues.md); on one
    # device the loop costs about 16 % more (2001 rows of Eq. 42: 893 against 767 ms).
    eff, lam = jax.lax.map(lambda r: inverse_dynamics(params, *r, method), (sols.q, xad, xadd))
    rows = jnp.concatenate([xa, xad, xadd, eff, lam], axis=1)
    finite = jnp.all(jnp.isfinite(rows), axis=1)
    return InverseDynamicsResult(eff, sols.q, lam, sols.residual, sols.converged, finite)


@public(shapes={"xa": (None, 6), "xad": (None, 6), "xadd": (None, 6)}, static_argnames=("method",),
        jit=False)
def inverse_dynamics_path(
    params: Params, xa: jax.Array, xad: jax.Array, xadd: jax.Array, method: Method = "virtual-work"
) -> InverseDynamicsResult:
    """Efforts and reactions along a motion (jit-compiled).

    Args:
      xa, xad, xadd: actuator positions, rates, accelerations, (T, 6) each, rows in
        time order (rad, m and their derivatives).
      method: ``"virtual-work"`` (default, Eq. 40) or ``"lagrange"`` (Eq. 30).

    Rows whose kinematics did not converge have ``converged == False``, rows with a
    non-finite input or result ``finite == False``; check ``result.ok`` (``ctjax.cli``
    turns a failed row into an error naming it).
    """
    if method not in METHODS:
        raise ValueError(f"unknown inverse-dynamics method {method!r}; use one of {METHODS}")
    arrays = [jnp.asarray(a, dtype=jnp.float64) for a in (xa, xad, xadd)]
    if len({a.shape[0] for a in arrays}) > 1:
        raise ValueError("ctjax.inverse_dynamics_path: xa, xad and xadd must have the same number of rows, "
                         f"got {[a.shape[0] for a in arrays]}")
    return _inverse_dynamics_path(params, *arrays, method)
