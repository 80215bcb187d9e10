"""Derivatives the trajectory optimiser relies on, on the small problem of
``trajopt_small``: the effort cost, the continuity Jacobian, the constraints' curvature.

Its own file so that pytest-xdist (``--dist loadfile``) runs it beside the solver's tests
in ``test_optimize.py``: each file compiles its own programs, minutes each.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from trajopt_small import SMALL

from ctjax.optimize import effort_cost, effort_hessian, start_state
from ctjax.optimize.curvature import scatter_blocks as _scatter_blocks
from ctjax.optimize.curvature import segments_curvature as _segments_curvature
from ctjax.optimize.transcription import index as _index
from ctjax.optimize.transcription import linearize as _linearize
from ctjax.optimize.transcription import node_states as _node_states
from ctjax.optimize.transcription import unpack as _unpack

FD_REL = 1e-5           # central differences with h = 1e-6: O(h^2) + round-off/h, relative
CURVATURE_REL = 1e-4    # one-sided steps of 1e-6 relative (O(h |∇³|)) vs central ones of 1e-5


def test_effort_cost_is_exact_integral():
    """uᵀHu equals a fine trapezoid quadrature of the weighted piecewise-linear square."""
    rng = np.random.default_rng(1)
    U = rng.normal(size=(SMALL.n_intervals + 1, 6))
    t_nodes = np.linspace(0, SMALL.T, SMALL.n_intervals + 1)
    t = np.linspace(0, SMALL.T, 40001)
    u = np.column_stack([np.interp(t, t_nodes, U[:, j]) for j in range(6)])
    ref = np.trapezoid((u ** 2) @ np.asarray(SMALL.weights), t)
    H = effort_hessian(SMALL)
    assert abs(U.ravel() @ H @ U.ravel() - ref) < 1e-7 * ref  # trapezoid error O(dt^2)
    assert abs(float(effort_cost(SMALL, jnp.asarray(U))) - ref) < 1e-7 * ref


def test_cost_gradient_matches_finite_differences(small_init):
    """The solver's cost gradient in the controls, ``2Hu``, vs central differences of
    :func:`effort_cost` (the cost is the exact integral)."""
    eff = small_init[0]
    nu = _index(SMALL).nu
    u = eff.reshape(-1) + 1.0  # away from zero, where the gradient would vanish
    H = jnp.asarray(effort_hessian(SMALL))
    rng = np.random.default_rng(4)
    h = 1e-6
    for _ in range(3):
        du = jnp.asarray(rng.normal(size=nu))
        fd = (effort_cost(SMALL, (u + h * du).reshape(-1, 6))
              - effort_cost(SMALL, (u - h * du).reshape(-1, 6))) / (2 * h)
        assert abs(float(2 * H @ u @ du) - float(fd)) <= FD_REL * (1 + abs(float(fd)))


@pytest.fixture(scope="module")
def linearized(params, small_goal, small_init):
    """The small problem's linearisation, jitted once: ``z ↦ (c, C, ok, xp, Jac)``."""
    _, _, xp = small_init
    x0 = start_state(params, SMALL)
    xg = jnp.concatenate([small_goal, jnp.zeros(6)])
    return jax.jit(lambda z_: _linearize(params, SMALL, x0, xg, z_, xp[:-1]))


def _start_z(small_init):
    eff, nodes, _ = small_init
    return jnp.concatenate([eff.reshape(-1), nodes[1:-1].reshape(-1)])


def test_continuity_jacobian_matches_finite_differences(small_init, linearized):
    """The continuity Jacobian ``C = ∂c/∂z`` in the controls and node states (forward-mode
    autodiff through the RK4 rollout and the implicit-function derivatives of forward
    kinematics), times random directions, vs central differences of the rollout's
    residuals ``c``.  Every step's gradient ``∇E + Cᵀλ`` is built from it."""
    z = _start_z(small_init)
    c, C, ok, _, _ = linearized(z)
    assert bool(ok)
    rng = np.random.default_rng(2)
    h = 1e-6
    for _ in range(3):
        d = jnp.asarray(rng.normal(size=_index(SMALL).nz))
        fd = np.asarray(linearized(z + h * d)[0] - linearized(z - h * d)[0]) / (2 * h)
        err = np.abs(np.asarray(C @ d) - fd).max()
        assert err <= FD_REL * (1 + np.abs(fd).max()), (err, np.abs(fd).max())


def test_segment_curvature_matches_differences_of_the_jacobian(params, small_goal, small_init,
                                                               linearized):
    """The exact Hessian's constraint part, ``Σ_k P_kᵀ ∇²(λ_kᵀΦ_k) P_k`` (one-sided
    differences of reverse-mode gradients), times random directions, vs central
    differences of ``Cᵀλ`` with ``C`` from forward mode: two AD modes, two difference
    schemes."""
    z = _start_z(small_init)
    xp = small_init[2]
    n = SMALL.n_intervals
    rng = np.random.default_rng(3)
    lam = jnp.asarray(rng.normal(size=12 * n))
    x0 = start_state(params, SMALL)
    xg = jnp.concatenate([small_goal, jnp.zeros(6)])
    _, _, _, _, Jac = linearized(z)

    @jax.jit
    def curvature(z_, Jac_):
        U, Xi = _unpack(SMALL, z_)
        X = _node_states(SMALL, x0, xg, Xi)
        B = _segments_curvature(params, SMALL, X[:-1], xp[:-1], U[:-1], U[1:], Jac_,
                                lam.reshape(n, 12), "fast")
        return _scatter_blocks(SMALL, B)

    Hc = np.asarray(curvature(z, Jac))
    np.testing.assert_allclose(Hc, Hc.T, atol=1e-12 * np.abs(Hc).max())
    h = 1e-5
    for _ in range(3):
        d = jnp.asarray(rng.normal(size=_index(SMALL).nz))
        fd = (linearized(z + h * d)[1].T @ lam - linearized(z - h * d)[1].T @ lam) / (2 * h)
        err = np.abs(Hc @ np.asarray(d) - np.asarray(fd)).max()
        assert err <= CURVATURE_REL * np.abs(fd).max(), (err, np.abs(fd).max())
