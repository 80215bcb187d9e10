"""The CasADi model of the robot (``ctjax.casadi_model``, the IPOPT baseline's dynamics)
against ctjax at random closed states: a third, independent implementation of the
autodiff products (M, G, Cq̇, the reduced model, the efforts, an RK4 step)."""

from __future__ import annotations

import numpy as np
import pytest

import ctjax
from ctjax.casadi_model import CasadiModel

ROUND_OFF = 1e-9  # relative: two float64 formulations of the same dynamics


@pytest.fixture(scope="module")
def params():
    return ctjax.Params.paper()


def test_casadi_model_matches_ctjax(params):
    """M, G, C q̇, the reduced model, the efforts and an RK4 step agree to round-off."""
    cm = CasadiModel(params)
    rng = np.random.default_rng(3)
    for _ in range(2):
        xa = np.concatenate([rng.uniform(-0.3, 0.3, 3), rng.uniform(0.30, 0.42, 3)])
        sol = ctjax.forward_kinematics(params, xa)
        assert bool(sol.converged)
        q = np.asarray(sol.q)
        xad, xadd, u = rng.normal(size=6) * 0.5, rng.normal(size=6), rng.normal(size=6)
        xp_c = np.asarray(cm.fk(ctjax.home_configuration(params, 0.35)[:18], xa)).ravel()
        np.testing.assert_allclose(xp_c, q[:18], atol=1e-11)
        qd = np.asarray(ctjax.null_space(params, q) @ xad)
        M, Cqd, G, _ = (np.asarray(v) for v in cm.lagrange(q, qd))
        for mine, ref in ((M, ctjax.mass_matrix(params, q)), (G.ravel(), ctjax.gravity_vector(
                params, q)), (Cqd.ravel(), ctjax.coriolis_vector(params, q, qd))):
            ref = np.asarray(ref)
            assert np.abs(mine - ref).max() <= ROUND_OFF * (1 + np.abs(ref).max())
        Mt, bias, _ = (np.asarray(v) for v in cm.reduced(q, xad))
        red = ctjax.reduced_model_virtual_work(params, q, xad)  # virtual work: another formulation
        assert np.abs(Mt - red.M_tilde).max() <= ROUND_OFF * np.abs(Mt).max()
        assert np.abs(bias.ravel() - red.bias).max() <= ROUND_OFF * (1 + np.abs(bias).max())
        eff_c = Mt @ xadd + bias.ravel()
        eff_j = np.asarray(ctjax.inverse_dynamics(params, q, xad, xadd)[0])
        assert np.abs(eff_c - eff_j).max() <= ROUND_OFF * (1 + np.abs(eff_j).max())
        x = np.concatenate([xa, xad])
        xn_c = np.asarray(cm.rk4(x, q[:18], u, 2 * u, 0.01)[0]).ravel()
        xn_j = np.asarray(ctjax.simulation.rk4_step(params, x, q[:18], u, 2 * u, 0.01)[0])
        assert np.abs(xn_c - xn_j).max() <= ROUND_OFF * (1 + np.abs(xn_j).max())


def test_newton_euler_residuals_match_ctjax(params):
    """``newton_euler`` (Newton–Euler projected by Kane's method, no mass matrix) gives
    ``M q̈ + C q̇ + G`` and the constraint terms of ctjax's Euler–Lagrange model at a random,
    not closed, state: two formulations of the same equations of motion."""
    from ctjax.casadi_model import newton_euler

    ne = newton_euler(params)
    rng = np.random.default_rng(5)
    q = np.asarray(ctjax.home_configuration(params, 0.35)) + 0.05 * rng.normal(size=24)
    qd, qdd, lam = rng.normal(size=24), rng.normal(size=24), rng.normal(size=18)
    f, Aqd, Atl, Aqdd, Adq, tau = (np.asarray(v).ravel() for v in ne(q, qd, qdd, lam))
    A = np.asarray(ctjax.constraint_jacobian(params, q))
    ref_tau = (np.asarray(ctjax.mass_matrix(params, q)) @ qdd
               + np.asarray(ctjax.coriolis_vector(params, q, qd))
               + np.asarray(ctjax.gravity_vector(params, q)))
    for mine, ref in ((f, ctjax.constraint_residual(params, q)), (Aqd, A @ qd), (Atl, A.T @ lam),
                      (Aqdd, A @ qdd), (Adq, ctjax.constraint_drift(params, q, qd)),
                      (tau, ref_tau)):
        ref = np.asarray(ref)
        assert np.abs(mine - ref).max() <= ROUND_OFF * (1 + np.abs(ref).max())
