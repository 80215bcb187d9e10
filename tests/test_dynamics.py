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
AGREE_REL = 1e-10  # issue 2: EL vs virtual work, relative to each effort's peak
FD_STEP = 1e-6

_M = jax.jit(jax.vmap(ctjax.mass_matrix, in_axes=(None, 0)))
_M_hess = jax.jit(jax.vmap(ctjax.mass_matrix_hessian, in_axes=(None, 0)))


def _pair(p, q, xad):
    red = ctjax.reduced_model(p, q, xad)
    fast = ctjax.reduced_model_fast(p, q, xad)
    return red, fast


_reduced_pair = jax.jit(jax.vmap(_pair, in_axes=(None, 0, 0)))


@pytest.mark.parametrize("which", ["params", "params_other"])
def test_mass_matrix_symmetric_positive_definite_and_equal_to_hessian(which, request):
    p = request.getfixturevalue(which)
    q, _, _ = random_states(p, 8, seed=21)
    M = np.asarray(_M(p, q))
    np.testing.assert_allclose(M, np.swapaxes(M, 1, 2), atol=1e-14)
    assert np.linalg.eigvalsh(M).min() > 0
    # Body-Jacobian M against the literal Eq. 28 (Hessian of T in q-dot).
    np.testing.assert_allclose(M, np.asarray(_M_hess(p, q)), atol=ROUND_OFF)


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


@pytest.mark.parametrize("which", ["params", "params_other"])
def test_reduced_model_spd_and_fast_path_equals_reference(which, request):
    p = request.getfixturevalue(which)
    q, xad, _ = random_states(p, 8, seed=25)
    red, fast = _reduced_pair(p, q, xad)
    Mt = np.asarray(red.M_tilde)
    np.testing.assert_allclose(Mt, np.swapaxes(Mt, 1, 2), atol=1e-13)
    assert np.linalg.eigvalsh(Mt).min() > 0
    for a, b in zip(red, fast, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=ROUND_OFF)


def test_reduced_mdot_minus_2s_tilde_is_skew(params):
    q, xad, _ = random_states(params, 1, seed=27)
    qi, xadi = q[0], xad[0]
    Mt, St, _ = ctjax.reduced_matrices(params, qi, xadi)
    # dM~/dt along the motion q(t) with q-dot = N Xa-dot and constant Xa-dot.
    fk = lambda a: ctjax.forward_kinematics(params, a, qi[:18]).q
    Mt_of = lambda a: (lambda N: N.T @ ctjax.mass_matrix(params, fk(a)) @ N)(ctjax.null_space(params, fk(a)))
    _, Mt_dot = jax.jvp(Mt_of, (qi[18:],), (xadi,))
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


@pytest.mark.parametrize("which", ["params", "params_other"])
def test_forward_dynamics_inverts_inverse_dynamics(which, request):
    p = request.getfixturevalue(which)
    q, xad, xadd = random_states(p, 4, seed=29)

    @jax.jit
    def roundtrip(qi, v, a):
        F, _ = ctjax.inverse_dynamics(p, qi, v, a, "lagrange")
        return ctjax.forward_dynamics(p, qi, v, F), ctjax.forward_dynamics_lagrange(p, qi, v, F)

    for qi, v, a in zip(q, xad, xadd, strict=True):
        fast, ref = roundtrip(qi, v, a)
        np.testing.assert_allclose(np.asarray(fast), np.asarray(a), atol=1e-10)
        np.testing.assert_allclose(np.asarray(ref), np.asarray(a), atol=1e-10)


def test_reactions_balance_the_whole_robot_and_the_platform(params):
    """Newton's law for the whole robot and for Q alone fixes Σλ (sign of MODEL.md)."""
    q, xad, xadd = random_states(params, 3, seed=31)
    m = np.asarray(ctjax.body_masses(params))
    g = np.asarray(params.gravity)
    for qi, v, a in zip(q, xad, xadd, strict=True):
        _, lam = ctjax.inverse_dynamics(params, qi, v, a, "lagrange")
        qd, qdd = ctjax.kinematic_state(params, qi, v, a)
        acc = np.asarray(ctjax.body_accelerations(params, qi, qd, qdd)[2])
        lam = np.asarray(lam).reshape(6, 3)
        # The link tips push on the base with Σ m (g − a) (rows 1–9) ...
        np.testing.assert_allclose(lam[:3].sum(0), (m[:, None] * (g - acc)).sum(0), atol=1e-10)
        # ... and the platform is carried by the upper tips: Σ λ_C = m_Q (a_Q − g).
        np.testing.assert_allclose(lam[3:].sum(0), m[0] * (acc[0] - g), atol=1e-10)


def test_jit_and_vmap_equal_the_plain_call(params):
    q, xad, xadd = random_states(params, 3, seed=33)
    f = lambda qi, v, a: ctjax.inverse_dynamics(params, qi, v, a, "virtual-work")[0]
    plain = np.stack([np.asarray(f(*args)) for args in zip(q, xad, xadd, strict=True)])
    np.testing.assert_allclose(np.asarray(jax.jit(f)(q[0], xad[0], xadd[0])), plain[0], rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(np.asarray(jax.jit(jax.vmap(f))(q, xad, xadd)), plain, rtol=1e-13, atol=1e-13)


def test_gradient_of_an_effort_with_respect_to_mass_and_length(params):
    s = trajectories.sample("eq41", jnp.array([1.3]))
    xa, xad, xadd = s.xa[0], s.xad[0], s.xadd[0]

    @jax.jit
    def F1(p):
        q = ctjax.forward_kinematics(p, xa).q
        return ctjax.inverse_dynamics(p, q, xad, xadd, "virtual-work")[0][3]

    g = jax.grad(F1)(params)
    for name in ("m_Q", "l_u"):
        v = float(getattr(params, name))
        fd = (float(F1(params.replace(**{name: v + FD_STEP})))
              - float(F1(params.replace(**{name: v - FD_STEP})))) / (2 * FD_STEP)
        # F1 is linear in the masses (FD exact up to round-off/h); through FK for l_u.
        assert float(getattr(g, name)) == pytest.approx(fd, rel=1e-6, abs=1e-7), name
