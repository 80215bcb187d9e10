"""Geometry and kinematics: home pose, the paper's Eq. 4, Jacobians, FK/IK."""

from __future__ import annotations

import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import random_states

import ctjax
from ctjax import geometry

ROUND_OFF = 1e-12  # m or rad: residuals of a converged Newton solve on ~0.3 m lengths
FD_STEP = 1e-6     # central differences: truncation ~h^2 and round-off ~eps/h, both < 1e-9
FD_TOL = 1e-8


def test_home_pose_numbers_of_model_md(params):
    q = geometry.home_configuration(params, 0.35)
    # docs/conventions.md: au = ad = acos(1/3) ~ 1.2310, yP ~ 0.3711 m, yQ ~ 0.7423 m for b = 0.35.
    a = math.acos((0.35 - 0.24) / 0.33)
    assert a == pytest.approx(1.2310, abs=1e-4)
    yP = 0.03 + 0.03 + 0.33 * math.sin(a)
    yQ = yP + 0.03 + 0.33 * math.sin(a) + 0.03
    assert (yP, yQ) == pytest.approx((0.3711, 0.7423), abs=1e-4)
    expected = np.zeros(24)
    expected[1], expected[7] = yQ, yP
    expected[12:18], expected[21:24] = a, 0.35
    np.testing.assert_allclose(np.asarray(q), expected, atol=1e-15)
    assert float(jnp.max(jnp.abs(ctjax.constraint_residual(params, q)))) < ROUND_OFF


def test_leg1_hinge_frames_equal_the_papers_eq4(params):
    # Eq. 4 prints H_Bu1^P and H_Bd1^P in closed form (leg 1 is not garbled by the OCR).
    beta, b, hr = 0.37, 0.41, float(params.h_r)
    s, c = math.sin(beta), math.cos(beta)
    H_up = np.array([[s, 0, c, -hr * s], [-c, 0, s, hr * c], [0, -1, 0, b], [0, 0, 0, 1]])
    H_dn = np.array([[-s, 0, -c, hr * s], [c, 0, -s, -hr * c], [0, -1, 0, b], [0, 0, 0, 1]])
    half = math.pi / 2
    np.testing.assert_allclose(np.asarray(geometry.dh(beta - half, b, -hr, -half)), H_up, atol=1e-15)
    np.testing.assert_allclose(np.asarray(geometry.dh(beta + half, b, -hr, -half)), H_dn, atol=1e-15)


def test_joint_points_close_the_loops_at_a_random_pose(params):
    q, _, _ = random_states(params, 1, seed=3)
    pts = ctjax.joint_points(params, q[0])
    np.testing.assert_allclose(np.asarray(pts.tip_d), np.asarray(pts.A), atol=ROUND_OFF)
    np.testing.assert_allclose(np.asarray(pts.tip_u), np.asarray(pts.C), atol=ROUND_OFF)
    # Each link has its own length between hinge and tip.
    lu = np.linalg.norm(np.asarray(pts.tip_u - pts.hinge_u), axis=1)
    ld = np.linalg.norm(np.asarray(pts.tip_d - pts.hinge_d), axis=1)
    np.testing.assert_allclose(lu, 0.33, atol=1e-14)
    np.testing.assert_allclose(ld, 0.33, atol=1e-14)


def test_euler_convention_is_rz_ry_rx():
    psi, theta, phi = 0.3, -0.2, 0.5
    R = np.asarray(ctjax.euler_to_matrix(psi, theta, phi))
    cx, sx, cy, sy, cz, sz = (math.cos(psi), math.sin(psi), math.cos(theta), math.sin(theta),
                              math.cos(phi), math.sin(phi))
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    np.testing.assert_allclose(R, Rz @ Ry @ Rx, atol=1e-15)


@pytest.mark.parametrize("which", ["params", "params_other"])
def test_constraint_jacobian_against_finite_differences(which, request):
    p = request.getfixturevalue(which)
    q, _, _ = random_states(p, 2, seed=5)
    f = jax.jit(jax.vmap(ctjax.constraint_residual, in_axes=(None, 0)))
    for qi in q:
        A = np.asarray(ctjax.constraint_jacobian(p, qi))
        steps = FD_STEP * np.eye(24)
        fd = (np.asarray(f(p, qi + steps)) - np.asarray(f(p, qi - steps))).T / (2 * FD_STEP)
        np.testing.assert_allclose(A, fd, atol=FD_TOL)


def test_jp_is_block_triangular_and_A_N_vanishes(params):
    q, _, _ = random_states(params, 4, seed=7)
    for qi in q:
        A = np.asarray(ctjax.constraint_jacobian(params, qi))
        # Base constraints do not depend on Q's pose nor on au (docs/conventions.md structure).
        assert np.all(A[:9][:, list(geometry.IDX_UPPER)] == 0.0)
        N = np.asarray(ctjax.null_space(params, qi))
        assert np.abs(A @ N).max() < 1e-12  # exact identity up to round-off of a 18x18 solve


def test_forward_then_inverse_kinematics_round_trip(params):
    q, _, _ = random_states(params, 6, seed=11)
    fk = jax.vmap(lambda a: ctjax.forward_kinematics(params, a))(q[:, 18:])
    assert bool(fk.converged.all()) and float(fk.residual.max()) < ROUND_OFF
    ik = jax.vmap(lambda pose: ctjax.inverse_kinematics(params, pose))(fk.q[:, :6])
    assert bool(ik.converged.all())
    np.testing.assert_allclose(np.asarray(ik.q), np.asarray(fk.q), atol=1e-10)


def test_fk_gradient_is_the_implicit_function_theorem(params):
    xa = random_states(params, 1, seed=13)[0][0, 18:]
    fk = lambda a: ctjax.forward_kinematics(params, a).q
    J_ad = np.asarray(jax.jit(jax.jacfwd(fk))(xa))
    J_rev = np.asarray(jax.jit(jax.jacrev(fk))(xa))
    fk_batch = jax.jit(jax.vmap(fk))
    steps = FD_STEP * np.eye(6)
    J_fd = (np.asarray(fk_batch(xa + steps)) - np.asarray(fk_batch(xa - steps))).T / (2 * FD_STEP)
    np.testing.assert_allclose(J_ad, J_fd, atol=1e-7)  # FD through two Newton solves
    np.testing.assert_allclose(J_rev, J_ad, atol=1e-13)
    # and it is N = [J; I] of Eq. 12/31
    np.testing.assert_allclose(J_ad, np.asarray(ctjax.null_space(params, fk(xa))), atol=1e-12)


def test_fk_gradient_with_respect_to_a_length(params):
    xa = random_states(params, 1, seed=17)[0][0, 18:]
    yQ = jax.jit(lambda p: ctjax.forward_kinematics(p, xa).q[1])
    g = float(jax.grad(yQ)(params).l_u)  # gradient pytree: one entry per parameter
    lu = float(params.l_u)
    fd = (float(yQ(params.replace(l_u=lu + FD_STEP)))
          - float(yQ(params.replace(l_u=lu - FD_STEP)))) / (2 * FD_STEP)
    assert g == pytest.approx(fd, abs=1e-7)


def test_unreachable_pose_is_reported_not_nan(params):
    far = jnp.array([0.0, 1.5, 0.0, 0.0, 0.0, 0.0])  # 1.5 m up: beyond l_u + l_d + offsets
    sol = ctjax.inverse_kinematics(params, far)
    assert not bool(sol.converged)
    with pytest.raises(ctjax.KinematicsError, match=r"residual .* m \(needs < 1e-09 m\)"):
        sol.check("inverse kinematics of Q = [0, 1.5, 0, 0, 0, 0]")
    fk = ctjax.forward_kinematics(params, jnp.array([0, 0, 0, 0.9, 0.9, 0.9]))
    assert not bool(fk.converged)


def test_singularity_measure_is_the_condition_number(params):
    q = geometry.home_configuration(params, 0.35)
    Jp, _ = ctjax.split_jacobian(params, q)
    assert float(ctjax.singularity_measure(params, q)) == pytest.approx(np.linalg.cond(np.asarray(Jp)), rel=1e-10)
    # Links stretched straight along the rail (b - r = l) is a singular configuration.
    q_sing = geometry.home_configuration(params, 0.24 + 0.33, check=False)
    assert float(ctjax.singularity_measure(params, q_sing)) > 1e12


# ------------------------------------------------- the public entry points' checks
def _entry_points(p):
    """(name, function, good arguments after params, index of the argument to break, its name)."""
    from ctjax import fast

    q = geometry.home_configuration(p, 0.35)
    xa, xp, qd, v6 = q[18:], q[:18], jnp.zeros(24), jnp.zeros(6)
    x = jnp.concatenate([xa, v6])
    rows = lambda a: a[None]  # noqa: E731
    return [
        ("forward_kinematics", ctjax.forward_kinematics, (xa, xp), 0, "xa"),
        ("inverse_kinematics", ctjax.inverse_kinematics, (q[:6], q[6:]), 0, "pose_Q"),
        ("null_space", ctjax.null_space, (q,), 0, "q"),
        ("null_space_dot", ctjax.null_space_dot, (q, qd), 1, "qd"),
        ("constraint_jacobian", ctjax.constraint_jacobian, (q,), 0, "q"),
        ("split_jacobian", ctjax.split_jacobian, (q,), 0, "q"),
        ("passive_jacobian", ctjax.passive_jacobian, (q,), 0, "q"),
        ("end_effector_jacobian", ctjax.end_effector_jacobian, (q,), 0, "q"),
        ("singularity_measure", ctjax.singularity_measure, (q,), 0, "q"),
        ("constraint_residual", ctjax.constraint_residual, (q,), 0, "q"),
        ("body_poses", ctjax.body_poses, (q,), 0, "q"),
        ("joint_points", ctjax.joint_points, (q,), 0, "q"),
        ("home_configuration", lambda p_, b: ctjax.home_configuration(p_, b, check=False),
         (jnp.asarray(0.35),), 0, "b"),
        ("fast.forward_kinematics", fast.forward_kinematics, (xa, xp), 1, "guess"),
        ("fast.forward_kinematics_batch", fast.forward_kinematics_batch, (rows(xa), rows(xp)), 0, "xa"),
        ("fast.forward_dynamics", fast.forward_dynamics, (q, v6, v6), 2, "efforts"),
        ("fast.forward_dynamics_batch", fast.forward_dynamics_batch, (rows(q), rows(v6), rows(v6)), 0,
         "q"),
        ("fast.reduced_model", fast.reduced_model, (q, v6), 1, "xad"),
        ("fast.inverse_dynamics", fast.inverse_dynamics, (q, v6, v6), 2, "xadd"),
        ("fast.inverse_dynamics_batch", fast.inverse_dynamics_batch, (rows(q), rows(v6), rows(v6)), 1,
         "xad"),
        ("fast.state_derivative", fast.state_derivative, (x, v6, xp), 0, "x"),
        ("fast.rk4_step", fast.rk4_step, (x, xp, v6, v6, 1e-3), 3, "u1"),
        ("fast.rk4_step_batch", fast.rk4_step_batch, (rows(x), rows(xp), rows(v6), rows(v6), 1e-3), 1,
         "xp_guess"),
        ("fast.rk4_law_batch", fast.rk4_law_batch, (rows(x), rows(xp), lambda c, xs: 0 * xs[:, :6], 1e-3),
         0, "x"),
        ("fast.loop_residual", fast.loop_residual, (q,), 0, "q"),
        ("fast.singularity_measure", fast.singularity_measure, (q,), 0, "q"),
        ("fast.passive_constraint_jacobian", fast.passive_constraint_jacobian, (q,), 0, "q"),
    ]


def _broken(a):
    """``a`` with one more entry on its last axis (a scalar becomes a (2,) array)."""
    a = jnp.asarray(a)
    return jnp.zeros(a.shape[:-1] + (a.shape[-1] + 1,)) if a.ndim else jnp.zeros(2)


def _raises(exc, fn, *args, match=""):
    """Whether ``fn(*args)`` raises ``exc`` with a message matching ``match``."""
    try:
        fn(*args)
    except exc as e:
        return re.search(match, str(e)) is not None
    return False


def test_entry_points_name_a_wrong_shape(params):
    # e.g. forward_kinematics(p, zeros(7)) used to solve a 25-coordinate "robot" and say converged
    failed = []
    for name, fn, args, k, arg in _entry_points(params):
        bad = list(args)
        bad[k] = _broken(args[k])
        if not _raises(ValueError, fn, params, *bad, match=rf"\b{arg}\b must have shape"):
            failed.append(f"{name}: no ValueError naming {arg}")
        if not _raises(TypeError, fn, {"r_Q": 0.24}, *args, match="params must be a ctjax.Params"):
            failed.append(f"{name}: no TypeError naming params")
    assert not failed, failed


def test_entry_points_refuse_float32_inside_jit(params):
    entries = _entry_points(params)
    failed = []
    jax.config.update("jax_enable_x64", False)
    try:
        for name, fn, args, _, _ in entries:
            arrays = [a for a in args if not callable(a)]

            def call(*arrays_, fn=fn, args=args):
                it = iter(arrays_)
                return fn(params, *[a if callable(a) else next(it) for a in args])

            if not _raises(ctjax.PrecisionError, jax.jit(call), *arrays):
                failed.append(name)
    finally:
        jax.config.update("jax_enable_x64", True)
    assert jnp.zeros(()).dtype == jnp.float64
    assert not failed, f"no PrecisionError in float32 from {failed}"
