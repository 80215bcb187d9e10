"""Kinematics: constraint Jacobians (Eq. 10–13), forward and inverse kinematics.

All functions take ``params`` first and are unbatched; ``jax.vmap`` them.  Newton
solves run a fixed maximum number of iterations (usable under ``jit``/``vmap``) and
report their residual and a converged flag; their derivatives come from the implicit
function theorem (``jax.custom_jvp``), never from differentiating the iterations.
High-level callers use :meth:`KinematicsSolution.check` to turn a failed solve into a
:class:`KinematicsError` naming the pose and the residual.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ctjax import newton
from ctjax._api import public
from ctjax.geometry import _constraint_residual, constraint_lower, constraint_upper
from ctjax.geometry import _home_configuration as home_configuration
from ctjax.newton import ACCEPT_TOL, MAX_ITER, NEWTON_TOL
from ctjax.params import Params
from ctjax.robot import IDX_LOWER, IDX_UPPER

__all__ = [
    "KinematicsError", "KinematicsSolution",
    "constraint_jacobian", "split_jacobian", "passive_jacobian", "end_effector_jacobian",
    "null_space", "constraint_drift", "null_space_drift", "null_space_dot",
    "singularity_measure", "forward_kinematics", "inverse_kinematics",
    "NEWTON_TOL", "ACCEPT_TOL",
]

_MAX_ITER = MAX_ITER


class KinematicsError(RuntimeError):
    """A pose that cannot be reached, or a Newton solve that did not converge."""


class KinematicsSolution(NamedTuple):
    """Result of a kinematics solve.

    ``q`` (24,) the full configuration; ``residual`` the max-norm of ``f(q)`` (m);
    ``converged`` a boolean array (finite and ``residual < ACCEPT_TOL``).
    """

    q: jax.Array
    residual: jax.Array
    converged: jax.Array

    @property
    def xp(self) -> jax.Array:
        """Passive coordinates (18,)."""
        return self.q[..., :18]

    @property
    def xa(self) -> jax.Array:
        """Active coordinates (6,)."""
        return self.q[..., 18:]

    def check(self, what: str = "kinematics") -> KinematicsSolution:
        """Raise :class:`KinematicsError` if (any element of) the solve failed."""
        ok = np.asarray(self.converged)
        if not ok.all():
            bad = np.argwhere(~ok.reshape(-1))[:, 0]
            res = np.asarray(self.residual).reshape(-1)
            xa = np.asarray(self.xa).reshape(-1, 6)
            k = int(bad[0])
            raise KinematicsError(
                f"{what}: no assembly found for {len(bad)} of {ok.size} pose(s); first at "
                f"index {k}: actuators [beta1..3, b1..3] = {np.round(xa[k], 6).tolist()}, "
                f"constraint residual {res[k]:.3e} m (needs < {ACCEPT_TOL:g} m)"
            )
        return self


# ------------------------------------------------------------------ Jacobians
@public(shapes={"q": (24,)})
def constraint_jacobian(params: Params, q: jax.Array) -> jax.Array:
    """``A = ∂f/∂q`` (18, 24) (Eq. 10), by forward-mode autodiff."""
    return jax.jacfwd(_constraint_residual, argnums=1)(params, q)


@public(shapes={"q": (24,)})
def split_jacobian(params: Params, q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(J_p, J_a) = (A[:, :18], A[:, 18:])`` (Eq. 11)."""
    A = constraint_jacobian(params, q)
    return A[:, :18], A[:, 18:]


@public(shapes={"q": (24,)})
def passive_jacobian(params: Params, q: jax.Array) -> jax.Array:
    """``J = −J_p⁻¹ J_a`` (18, 6) (Eq. 12): ``Ẋp = J Ẋa``."""
    Jp, Ja = split_jacobian(params, q)
    return -jnp.linalg.solve(Jp, Ja)


@public(shapes={"q": (24,)})
def end_effector_jacobian(params: Params, q: jax.Array) -> jax.Array:
    """``J[0:6, :]`` (6, 6) (Eq. 13): rates of Q's pose (m/s, Euler-angle rates) from Ẋa."""
    return passive_jacobian(params, q)[:6]


@public(shapes={"q": (24,)})
def null_space(params: Params, q: jax.Array) -> jax.Array:
    """``N = [J; I6]`` (24, 6) (Eq. 31), with ``A N = 0`` and ``q̇ = N Ẋa``."""
    return jnp.concatenate([passive_jacobian(params, q), jnp.eye(6)], axis=0)


@public(shapes={"q": (24,), "qd": (24,)})
def constraint_drift(params: Params, q: jax.Array, qd: jax.Array) -> jax.Array:
    """``Ȧ q̇`` (18,): second directional derivative of ``f`` along ``q̇`` (m/s²)."""
    f = lambda s: _constraint_residual(params, q + s * qd)
    first = lambda s: jax.jvp(f, (s,), (jnp.ones_like(s),))[1]
    return jax.jvp(first, (jnp.zeros(()),), (jnp.ones(()),))[1]


@public(shapes={"q": (24,), "qd": (24,)})
def null_space_drift(params: Params, q: jax.Array, qd: jax.Array) -> jax.Array:
    """``Ṅ Ẋa = [−J_p⁻¹ (Ȧ q̇); 0]`` (24,), for ``q̇ = N Ẋa`` (Eq. 31–32)."""
    Jp, _ = split_jacobian(params, q)
    top = -jnp.linalg.solve(Jp, constraint_drift(params, q, qd))
    return jnp.concatenate([top, jnp.zeros(6)])


@public(shapes={"q": (24,), "qd": (24,)})
def null_space_dot(params: Params, q: jax.Array, qd: jax.Array) -> jax.Array:
    """``Ṅ = dN/dt`` (24, 6) along ``q̇`` (24,), by a JVP of :func:`null_space`."""
    return jax.jvp(lambda q_: null_space(params, q_), (q,), (qd,))[1]


@public(shapes={"q": (24,)})
def singularity_measure(params: Params, q: jax.Array) -> jax.Array:
    """Condition number of ``J_p`` (2-norm) at ``q`` (24,); large near a singular
    configuration.  :func:`ctjax.fast.singularity_measure` is the same quantity (without a
    derivative)."""
    Jp, _ = split_jacobian(params, q)
    s = jnp.linalg.svd(Jp, compute_uv=False)
    return s[0] / s[-1]


# ----------------------------------------------------------- forward kinematics
def _f_of_xp(xp, theta):
    params, xa = theta
    return _constraint_residual(params, jnp.concatenate([xp, xa]))


def _fk_solve(theta, guess):
    """Two 9×9 Newton solves (lower half, then upper half, docs/conventions.md): ``Xp`` (18,)."""
    params, xa = theta
    q0 = jnp.concatenate([guess, xa])
    z_lo, _ = newton.iterate(*newton.dense_step(
        lambda z: constraint_lower(params, q0.at[IDX_LOWER].set(z))), q0[IDX_LOWER], max_iter=_MAX_ITER)
    q1 = q0.at[IDX_LOWER].set(z_lo)
    z_up, _ = newton.iterate(*newton.dense_step(
        lambda z: constraint_upper(params, q1.at[IDX_UPPER].set(z))), q1[IDX_UPPER], max_iter=_MAX_ITER)
    return q1.at[IDX_UPPER].set(z_up)[:18]


_fk_xp = newton.implicit(_fk_solve, newton.dense_tangent(_f_of_xp))


def _fk_q(params: Params, xa: jax.Array, guess: jax.Array) -> jax.Array:
    """``q`` (24,) from the actuators ``xa`` (6,), Newton from ``guess`` (18,); differentiable
    in ``params`` and ``xa`` by the implicit function theorem."""
    return jnp.concatenate([_fk_xp((params, xa), guess), xa])


@public(shapes={"xa": (6,), "guess": (18,)})
def forward_kinematics(
    params: Params, xa: jax.Array, guess: jax.Array | None = None
) -> KinematicsSolution:
    """Passive coordinates from the actuators: two 9×9 Newton solves (lower, then upper).

    Args:
      params: robot parameters.
      xa: actuators ``[beta1, beta2, beta3, b1, b2, b3]`` (6,), rad and m.
      guess: passive coordinates (18,) to start from (e.g. the previous step); the
        docs/conventions.md home pose at the mean of ``b`` when omitted.

    Returns:
      :class:`KinematicsSolution`; differentiable in ``params`` and ``xa``.
    """
    xa = jnp.asarray(xa, dtype=jnp.float64)
    if guess is None:
        guess = home_configuration(params, jnp.mean(xa[3:]), check=False)[:18]
    return _solution(params, _fk_q(params, xa, guess))


def _solution(params: Params, q: jax.Array) -> KinematicsSolution:
    return KinematicsSolution(q, *newton.status(_constraint_residual(params, q)))


# ------------------------------------------------------------ inverse kinematics
def _f_of_z(z, theta):
    params, pose_Q = theta
    return _constraint_residual(params, jnp.concatenate([pose_Q, z]))


def _ik_solve(theta, guess):
    """One 18×18 Newton solve for ``q[6:]`` (P pose, au, ad, Xa) at Q's pose."""
    z, _ = newton.iterate(*newton.dense_step(lambda z: _f_of_z(z, theta)), guess, max_iter=_MAX_ITER)
    return z


_ik_z = newton.implicit(_ik_solve, newton.dense_tangent(_f_of_z))


def _ik_q(params: Params, pose_Q: jax.Array, guess: jax.Array) -> jax.Array:
    """``q`` (24,) with ``q[:6] == pose_Q`` (6,), Newton on ``q[6:]`` from ``guess`` (18,)."""
    return jnp.concatenate([pose_Q, _ik_z((params, pose_Q), guess)])


@public(shapes={"pose_Q": (6,), "guess": (18,)})
def inverse_kinematics(
    params: Params, pose_Q: jax.Array, guess: jax.Array | None = None
) -> KinematicsSolution:
    """Actuators (and the other passive coordinates) from the end-effector pose.

    Args:
      params: robot parameters.
      pose_Q: ``[xQ, yQ, zQ, psiQ, thetaQ, phiQ]`` (6,), m and rad, world frame.
      guess: ``q[6:24]`` (18,) to start from; the home pose (b = 0.35 m) if omitted.

    Returns:
      :class:`KinematicsSolution` (``q`` (24,), with ``q[:6] == pose_Q``); one 18×18
      Newton solve, differentiable in ``params`` and ``pose_Q``.
    """
    pose_Q = jnp.asarray(pose_Q, dtype=jnp.float64)
    if guess is None:
        guess = home_configuration(params, 0.35, check=False)[6:]
    return _solution(params, _ik_q(params, pose_Q, guess))

