"""Dynamics: exact properties of M, S and the reduced model; Euler–Lagrange versus
virtual work; power balance; inverse then forward dynamics; reactions; gradients."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import random_states

import ctjax
from ctjax import trajectories

# Round-off of 24x24 / 18x18 products and solves on quantities of order 1-10 (SI).
ROUND_OFF = 1e-11
AGREE_REL = 1e-10  # EL vs virtual work, relative to each effort's peak
FD_STEP = 1e-6

def _everything(p, q, xad, xadd):
    """All per-state quantities the tests check, in one function (one compile per robot)."""
    qd, qdd = ctjax.kinematic_state(p, q, xad, xadd)
    F_el, lam_el = ctjax.inverse_dynamics(p, q, xad, xadd, "lagrange")
    F_vw, lam_vw = ctjax.inverse_dynamics(p, q, xad, xadd, "virtual-work")
    return dict(
        M=ctjax.mass_matrix(p, q),
        M_hess=ctjax.mass_matrix_hessian(p, q),
        reduced=ctjax.reduced_model(p, q, xad),
        reduced_vw=ctjax.reduced_model_virtual_work(p, q, xad),
        F_el=F_el, lam_el=lam_el, F_vw=F_vw, lam_vw=lam_vw,
        xadd_vw=ctjax.forward_dynamics_virtual_work(p, q, xad, F_el),
        xadd_fast=ctjax.forward_dynamics(p, q, xad, F_el),
        xadd_ref=ctjax.forward_dynamics_lagrange(p, q, xad, F_el),
        acc=ctjax.body_accelerations(p, q, qd, qdd)[2],
    )


_everything_batch = jax.jit(jax.vmap(_everything, in_axes=(None, 0, 0, 0)))


@pytest.fixture(scope="module", params=["params", "params_other"])
def robot(request):
    """(params, states, quantities) for the paper's robot and an asymmetric one."""
    p = request.getfixturevalue(request.param)
    q, xad, xadd = random_states(p, 6, seed=21)
    out = jax.tree.map(np.asarray, _everything_batch(p, q, xad, xadd))
    return p, (np.asarray(q), np.asarray(xad), np.asarray(xadd)), out


def test_mass_matrix_symmetric_positive_definite_and_equal_to_hessian(robot):
    _, _, out = robot
    M = out["M"]
    np.testing.assert_allclose(M, np.swapaxes(M, 1, 2), atol=1e-14)
    assert np.linalg.eigvalsh(M).min() > 0
    # Body-Jacobian M against the literal Eq. 28 (Hessian of T in q-dot).
    np.testing.assert_allclose(M, out["M_hess"], atol=ROUND_OFF)


def test_mdot_minus_2s_is_skew_and_s_gives_the_coriolis_vector(params):
    q, xad, _ = random_states(params, 2, seed=23)

    @jax.jit
    def parts(qi, xadi):
        qd = ctjax.null_space(params, qi) @ xadi
        S = ctjax.coriolis_matrix(params, qi, qd)
        return ctjax.mass_matrix_dot(params, qi, qd), S, S @ qd, ctjax.coriolis_vector(params, qi, qd)

    for qi, xadi in zip(q, xad, strict=True):
        Md, S, Sqd, Cqd = (np.asarray(a) for a in parts(qi, xadi))
        K = Md - 2 * S
        np.testing.assert_allclose(K, -K.T, atol=ROUND_OFF)  # Eq. 35
        np.testing.assert_allclose(Sqd, Cqd, atol=ROUND_OFF)  # Christoffel vs Eq. 27


def test_reduced_model_spd_and_virtual_work_equals_lagrange(robot):
    _, _, out = robot
    Mt = out["reduced"].M_tilde
    np.testing.assert_allclose(Mt, np.swapaxes(Mt, 1, 2), atol=1e-13)
    assert np.linalg.eigvalsh(Mt).min() > 0
    for a, b in zip(out["reduced"], out["reduced_vw"], strict=True):
        np.testing.assert_allclose(a, b, atol=ROUND_OFF)


def test_reduced_mdot_minus_2s_tilde_is_skew(params):
    q, xad, _ = random_states(params, 1, seed=27)
    qi, xadi = q[0], xad[0]

    @jax.jit
    def parts(qi, xadi):
        Mt, St, _ = ctjax.reduced_matrices(params, qi, xadi)
        # dM~/dt along the motion with q-dot = N Xa-dot (FK differentiated by the IFT).
        def Mt_of(a):
            qa = ctjax.forward_kinematics(params, a, qi[:18]).q
            N = ctjax.null_space(params, qa)
            return N.T @ ctjax.mass_matrix(params, qa) @ N

        return jax.jvp(Mt_of, (qi[18:],), (xadi,))[1], St

    Mt_dot, St = parts(qi, xadi)
    K = np.asarray(Mt_dot - 2 * St)
    np.testing.assert_allclose(K, -K.T, atol=ROUND_OFF)


@pytest.fixture(scope="module")
def paper_runs(params):
    t = np.linspace(0.0, 10.0, 201)
    out = {}
    for name in ("eq41", "eq42"):
        s = trajectories.sample(name, t)
        out[name] = (s, {m: ctjax.inverse_dynamics_path(params, s.xa, s.xad, s.xadd, m)
                         for m in ctjax.METHODS})
    return out


@pytest.mark.parametrize("path", ["eq41", "eq42"])
def test_lagrange_and_virtual_work_agree_to_round_off(paper_runs, path):
    _, runs = paper_runs[path]
    vw, el = runs["virtual-work"], runs["lagrange"]
    assert bool(vw.converged.all()) and float(vw.residual.max()) < 1e-12
    peak = np.abs(np.asarray(vw.efforts)).max(axis=0)
    err = np.abs(np.asarray(vw.efforts - el.efforts)).max(axis=0) / peak
    assert err.max() < AGREE_REL, err
    lam_err = np.abs(np.asarray(vw.lam - el.lam)).max() / np.abs(np.asarray(vw.lam)).max()
    assert lam_err < AGREE_REL


def test_power_balance_along_eq42(params, paper_runs):
    """d(T + U)/dt = F̄ · Ẋa, with the time derivative taken by autodiff through FK."""
    s, runs = paper_runs["eq42"]
    idx = np.arange(5, 201, 20)
    guesses = runs["virtual-work"].q[idx, :18]

    def energy(t, guess):
        xa, xad = jax.jvp(trajectories.eq42, (t,), (jnp.ones_like(t),))
        q = ctjax.forward_kinematics(params, xa, guess).q
        qd = ctjax.null_space(params, q) @ xad
        return ctjax.kinetic_energy(params, q, qd) + ctjax.potential_energy(params, q)

    dE = jax.jit(jax.vmap(lambda t, g: jax.jvp(lambda tt: energy(tt, g), (t,), (jnp.ones_like(t),))[1]))(
        s.t[idx], guesses)
    power = np.sum(np.asarray(runs["virtual-work"].efforts[idx] * s.xad[idx]), axis=1)
    scale = np.abs(power).max()
    np.testing.assert_allclose(np.asarray(dE), power, atol=1e-10 * scale)


def test_forward_dynamics_inverts_inverse_dynamics(robot):
    _, (_, _, xadd), out = robot
    np.testing.assert_allclose(out["xadd_vw"], xadd, atol=1e-10)
    np.testing.assert_allclose(out["xadd_fast"], xadd, atol=1e-10)  # ctjax.forward_dynamics (fast)
    np.testing.assert_allclose(out["xadd_ref"], xadd, atol=1e-10)
    # and the two inverse dynamics agree at random states too
    np.testing.assert_allclose(out["F_vw"], out["F_el"], atol=ROUND_OFF)


def test_reactions_balance_the_whole_robot_and_the_platform(robot):
    """Newton's law for the whole robot and for Q alone fixes Σλ (sign of docs/conventions.md)."""
    p, _, out = robot
    m = np.asarray(ctjax.body_masses(p))
    g = np.asarray(p.gravity)
    for lam, acc in zip(out["lam_el"], out["acc"], strict=True):
        lam = lam.reshape(6, 3)
        # The link tips push on the base with Σ m (g − a) (rows 1–9) ...
        np.testing.assert_allclose(lam[:3].sum(0), (m[:, None] * (g - acc)).sum(0), atol=1e-10)
        # ... and the platform is carried by the upper tips: Σ λ_C = m_Q (a_Q − g).
        np.testing.assert_allclose(lam[3:].sum(0), m[0] * (acc[0] - g), atol=1e-10)


def test_jit_and_vmap_equal_the_plain_call(robot):
    p, (q, xad, xadd), out = robot
    f = lambda qi, v, a: ctjax.inverse_dynamics(p, qi, v, a, "virtual-work")[0]
    plain = np.asarray(f(q[0], xad[0], xadd[0]))  # op by op: slow, so one state
    np.testing.assert_allclose(np.asarray(jax.jit(f)(q[0], xad[0], xadd[0])), plain, rtol=1e-13, atol=1e-13)
    # the vmapped, jitted values of the fixture
    np.testing.assert_allclose(out["F_vw"][0], plain, rtol=1e-13, atol=1e-13)


def test_gradient_of_an_effort_with_respect_to_a_mass(params, paper_runs):
    s, runs = paper_runs["eq41"]
    k = 26  # t = 1.3 s
    q, xad, xadd = runs["virtual-work"].q[k], s.xad[k], s.xadd[k]
    # Masses do not move the kinematics, so q stays fixed and this is the total derivative.
    F1 = jax.jit(lambda p: ctjax.inverse_dynamics(p, q, xad, xadd, "virtual-work")[0][3])
    g = jax.grad(F1)(params)
    for name in ("m_Q", "m_u"):
        v = float(getattr(params, name))
        fd = (float(F1(params.replace(**{name: v + FD_STEP})))
              - float(F1(params.replace(**{name: v - FD_STEP})))) / (2 * FD_STEP)
        # F1 is affine in each mass: central differences are exact up to round-off / h.
        assert float(getattr(g, name)) == pytest.approx(fd, rel=1e-7, abs=1e-8), name
