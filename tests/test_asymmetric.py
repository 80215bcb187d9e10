"""Every engine against the reference on a robot without the paper's symmetries.

At ``Params.paper()`` ``l_u = l_d``, ``r_Q = r_o``, ``h_r = h_s``, ``m_u = m_d`` and
``I_Lu = I_Ld``, so an engine that swapped one of those pairs would still agree.  Here every
pair differs (and the COM offsets, the inertias of the actuators, carriages and links are
distinct and non-diagonal), and the fast path, the CasADi model and the Pinocchio and
MuJoCo bridges are compared with the reference (``ctjax.kinematics``, ``ctjax.virtual_work``,
``ctjax.inverse_dynamics``, ``ctjax.dynamics``): values, and derivatives with respect to
the parameters (autodiff of the fast path against central differences of the reference
or of the engine, along one random direction through every parameter at once; forward mode,
and ``jax.grad`` for forward kinematics and forward dynamics).
"""

from __future__ import annotations

import importlib
import warnings

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import random_states

import ctjax
from ctjax import fast, robot, virtual_work
from ctjax.bridges import mujoco_bridge as mjb
from ctjax.bridges import pinocchio_bridge as pnb
from ctjax.casadi_model import CasadiModel

reference_id = importlib.import_module("ctjax.inverse_dynamics")

# Tolerances, with the reason for each (as tests/test_fast.py and tests/test_bridges.py).
TOL_Q = 1e-10        # m, rad: two Newton solves stop at |f| < 1e-13 m, cond(J_p) ~ 10-100
RTOL_DYN = 1e-9      # relative: the same dynamics summed in another order, cond(M̃) ~ 1e3
GEOM_TOL = 1e-12     # m: Pinocchio composes the same transforms; round-off of ~0.3 m
MATRIX_RTOL = 1e-12  # relative to the largest entry: the same kinetic energy, same coordinates
FD_RTOL = 1e-9       # relative: Pinocchio's KKT solve vs ctjax's null-space reduction
MT_RTOL = 1e-10      # relative: M̃ = NᵀMN from MuJoCo's M (equal to 1e-12) and two solves with J_p
# Central differences along a parameter direction, step h relative to each parameter:
# truncation ~h² ≈ 1e-10 and round-off ~ε/h ≈ 1e-11 relative; where a Newton solve is inside,
# its stopping noise (|f| < 1e-13 m, times cond(J_p)) over h adds ~1e-7.  A swapped or
# missing parameter is an O(1) error.
FD_STEP = 1e-5
RTOL_CENTRAL = 1e-5

N_STATES = 3


def _asymmetric() -> ctjax.Params:
    """Every symmetric pair of the paper broken; inertias valid for MuJoCo (positive
    principal moments that satisfy the triangle inequality), so its model is not adjusted."""
    sym = lambda a: 0.5 * (np.asarray(a) + np.asarray(a).T)  # noqa: E731
    return ctjax.Params.paper(
        l_u=0.34, l_d=0.32, r_Q=0.23, r_o=0.25, h_r=0.027, h_s=0.034, r_p=0.09,
        d_CQ=0.021, d_CRA=0.013, d_CLu=0.16, d_CLd=0.145,
        m_Q=2.1, m_BA=0.2, m_RA=0.15, m_SA=0.7, m_u=0.95, m_d=0.8, g=9.81,
        I_Q=sym([[0.035, 0.001, 0.0], [0.001, 0.05, 0.002], [0.0, 0.002, 0.03]]),
        I_BA=np.diag([0.0012, 0.0018, 0.0011]),
        I_RA=sym([[0.001, 0.0001, 0.0], [0.0001, 0.0012, 0.0], [0.0, 0.0, 0.0004]]),
        I_SA=sym([[0.005, 0.0002, 0.0], [0.0002, 0.006, 0.0], [0.0, 0.0, 0.002]]),
        I_Lu=sym([[0.012, 0.0003, 0.0], [0.0003, 0.0004, 0.0], [0.0, 0.0, 0.0121]]),
        I_Ld=sym([[0.009, 0.0, 0.0001], [0.0, 0.0008, 0.0], [0.0001, 0.0, 0.0087]]),
    )


@pytest.fixture(scope="module")
def params():
    with warnings.catch_warnings():
        warnings.simplefilter("error", ctjax.ParamsWarning)  # a plausible robot: no warning
        p = _asymmetric()
    for a, b in (("l_u", "l_d"), ("r_Q", "r_o"), ("h_r", "h_s"), ("m_u", "m_d"), ("I_Lu", "I_Ld"),
                 ("m_RA", "m_SA"), ("I_RA", "I_SA"), ("d_CLu", "d_CLd")):
        assert not np.allclose(getattr(p, a), getattr(p, b)), (a, b)
    return p


@pytest.fixture(scope="module")
def states(params):
    """Closed states q (N, 24), actuator rates, accelerations and efforts (N, 6)."""
    q, xad, xadd = random_states(params, N_STATES, seed=11)
    eff = jnp.asarray(np.random.default_rng(12).normal(0.0, 5.0, (N_STATES, 6)))
    return {"q": q, "xa": q[:, 18:], "xp": q[:, :18], "xad": xad, "xadd": xadd, "eff": eff}


@pytest.fixture(scope="module")
def direction(params):
    """A random direction through every parameter (relative to its size; inertias along
    symmetric matrices), as a Params-shaped pytree (not validated)."""
    rng = np.random.default_rng(21)

    def one(a):
        a = np.asarray(a)
        if a.ndim == 0:
            return jnp.asarray(rng.normal() * (abs(float(a)) or 0.01))
        A = rng.normal(size=a.shape)
        return jnp.asarray(0.5 * (A + A.T) * np.abs(a).max())

    return jax.tree.map(one, params)


def _at(params, d, t):
    return jax.tree.map(lambda a, b: a + t * b, params, d)


def _grad_along(loss, params, d) -> float:
    """``jax.grad(loss)(params) · d`` (reverse mode)."""
    g = jax.jit(jax.grad(loss))(params)
    return float(sum(jnp.vdot(a, b) for a, b in zip(jax.tree.leaves(g), jax.tree.leaves(d), strict=True)))


def _jvp_along(loss, params, d) -> float:
    """``d loss(params + t d) / dt`` at 0 by forward mode (``jax.jvp``): the same derivative
    rules as :func:`_grad_along` without their transposition, at a fraction of the compile."""
    return float(jax.jit(lambda p, d_: jax.jvp(loss, (p,), (d_,))[1])(params, d))


def _central(value, params, d, h=FD_STEP) -> float:
    """``(value(p + h d) − value(p − h d)) / 2h`` for a float-valued ``value(p)``."""
    return (float(value(_at(params, d, h))) - float(value(_at(params, d, -h)))) / (2 * h)


def _close(a, b, rtol, what):
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = max(1.0, float(np.max(np.abs(b))))
    err = float(np.max(np.abs(a - b)))
    assert err <= rtol * scale, f"{what}: max |engine − reference| = {err:.3e} (scale {scale:.3g})"


_W6, _W18, _W24 = (jnp.asarray(np.random.default_rng(k).normal(size=n)) for k, n in
                   ((1, 6), (2, 18), (3, 24)))
_ref_fk = jax.jit(lambda p, xa, g: ctjax.forward_kinematics(p, xa, g))
_ref_fd = jax.jit(virtual_work.forward_dynamics_virtual_work)
_ref_id = jax.jit(lambda p, q, v, a: reference_id.inverse_dynamics(p, q, v, a, "virtual-work"))
_ref_reduced = jax.jit(virtual_work.reduced_model_virtual_work)


def _ref_xdot(p, x, u, guess):
    """The reference state derivative: reference FK, then virtual-work forward dynamics."""
    sol = _ref_fk(p, x[:6], guess)
    return jnp.concatenate([x[6:], _ref_fd(p, sol.q, x[6:], u)]), sol.xp


def _ref_rk4(p, x, guess, u0, u1, dt):
    """Classical RK4 of :func:`_ref_xdot` (efforts u0, mid, mid, u1), then the projection
    warm-started from the last stage, as ``ctjax.integrators.rk4`` defines the step."""
    um = 0.5 * (u0 + u1)
    k1, p1 = _ref_xdot(p, x, u0, guess)
    k2, p2 = _ref_xdot(p, x + 0.5 * dt * k1, um, p1)
    k3, p3 = _ref_xdot(p, x + 0.5 * dt * k2, um, p2)
    k4, p4 = _ref_xdot(p, x + dt * k3, u1, p3)
    xn = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return xn, _ref_fk(p, xn[:6], p4).xp


# ------------------------------------------------------------- fast vs reference
def test_fast_matches_reference(params, states):
    q, xa, xp, xad, xadd, eff = (states[k] for k in ("q", "xa", "xp", "xad", "xadd", "eff"))
    home = jnp.tile(ctjax.home_configuration(params, 0.35)[:18], (N_STATES, 1))
    sol = jax.jit(fast.forward_kinematics_batch)(params, xa, home)
    assert bool(np.all(sol.converged))
    _close(sol.q, q, TOL_Q, "FK q")
    fd = jax.jit(fast.forward_dynamics_batch)(params, q, xad, eff)
    e, lam = jax.jit(fast.inverse_dynamics_batch)(params, q, xad, xadd)
    for k in range(N_STATES):  # the unbatched reference programs, also used below
        _close(fd[k], _ref_fd(params, q[k], xad[k], eff[k]), RTOL_DYN, "Ẍa")
        e_ref, lam_ref = _ref_id(params, q[k], xad[k], xadd[k])
        _close(e[k], e_ref, RTOL_DYN, "efforts")
        _close(lam[k], lam_ref, RTOL_DYN, "λ")
    for got, ref, name in zip(fast.reduced_model(params, q[0], xad[0]), _ref_reduced(params, q[0], xad[0]),
                              ("M_tilde", "bias", "G_tilde"), strict=True):
        _close(got, ref, RTOL_DYN, name)
    # the Lagrange model too (ctjax.dynamics), another formulation of the same M̃
    _close(fast.reduced_model(params, q[1], xad[1]).M_tilde,
           ctjax.reduced_model(params, q[1], xad[1]).M_tilde, RTOL_DYN, "M_tilde (Lagrange)")
    x = jnp.concatenate([xa[2], xad[2]])
    xn, xpn, ok = jax.jit(fast.rk4_step)(params, x, xp[2], eff[2], 1.2 * eff[2], 2e-3)
    xn_ref, xpn_ref = _ref_rk4(params, x, xp[2], eff[2], 1.2 * eff[2], 2e-3)
    assert bool(ok)
    _close(xn, xn_ref, RTOL_DYN, "RK4 x_next")
    _close(xpn, xpn_ref, TOL_Q, "RK4 xp_next")


def _fast_and_reference_losses(states):
    """Scalar losses of the parameters, fast path and reference, by name: FK (q depends on
    the lengths), forward and inverse dynamics and the reduced model at the configuration the
    actuators give, and an RK4 step."""
    xa, xp, xad, xadd, eff = (states[k][0] for k in ("xa", "xp", "xad", "xadd", "eff"))
    x = jnp.concatenate([xa, xad])
    w12 = jnp.concatenate([_W6, _W6])

    def fk_fast(p):
        return fast.forward_kinematics(p, xa, xp).q

    def fk_ref(p):
        return _ref_fk(p, xa, xp).q

    def id_loss(out):
        return jnp.dot(_W6, out[0]) + jnp.dot(_W18, out[1])

    def rm_loss(out):
        return jnp.sum(jnp.sin(out.M_tilde)) + jnp.dot(_W6, out.bias)

    return {
        "FK q": (lambda p: jnp.dot(_W24, fk_fast(p)), lambda p: jnp.dot(_W24, fk_ref(p))),
        "forward dynamics": (lambda p: jnp.dot(_W6, fast.forward_dynamics(p, fk_fast(p), xad, eff)),
                             lambda p: jnp.dot(_W6, _ref_fd(p, fk_ref(p), xad, eff))),
        "inverse dynamics": (lambda p: id_loss(fast.inverse_dynamics(p, fk_fast(p), xad, xadd)),
                             lambda p: id_loss(_ref_id(p, fk_ref(p), xad, xadd))),
        "reduced model": (lambda p: rm_loss(fast.reduced_model(p, fk_fast(p), xad)),
                          lambda p: rm_loss(_ref_reduced(p, fk_ref(p), xad))),
        "RK4 step": (lambda p: jnp.dot(w12, fast.rk4_step(p, x, xp, eff, 1.2 * eff, 2e-3)[0]),
                     lambda p: jnp.dot(w12, _ref_rk4(p, x, xp, eff, 1.2 * eff, 2e-3)[0])),
    }


@pytest.mark.parametrize("name", ["FK q", "forward dynamics", "inverse dynamics", "reduced model",
                                  "RK4 step"])
def test_fast_parameter_derivatives(params, states, direction, name):
    """The fast path's derivative in the parameters (forward mode), against central
    differences of the reference along ``direction``, where every parameter moves at once."""
    loss_fast, loss_ref = _fast_and_reference_losses(states)[name]
    g = _jvp_along(loss_fast, params, direction)
    c = _central(loss_ref, params, direction)
    assert abs(g - c) <= RTOL_CENTRAL * max(1.0, abs(c)), f"{name}: d/dt {g:.10g}, central {c:.10g}"


@pytest.mark.parametrize("name", ["FK q", pytest.param("forward dynamics", marks=pytest.mark.slow)])
def test_fast_parameter_gradients(params, states, direction, name):
    """``jax.grad`` (reverse mode) of the fast path, dotted with ``direction``, against the
    same central differences of the reference."""
    loss_fast, loss_ref = _fast_and_reference_losses(states)[name]
    g = _grad_along(loss_fast, params, direction)
    c = _central(loss_ref, params, direction)
    assert abs(g - c) <= RTOL_CENTRAL * max(1.0, abs(c)), f"{name}: grad·d {g:.10g}, central {c:.10g}"


# -------------------------------------------------------------- CasADi model
def test_casadi_model_matches_reference(params, states, direction):
    cm = CasadiModel(params)
    for k in range(2):
        q, xa, xad, xadd, u = (np.asarray(states[n][k]) for n in ("q", "xa", "xad", "xadd", "eff"))
        xp_c = np.asarray(cm.fk(ctjax.home_configuration(params, 0.35)[:18], xa)).ravel()
        _close(xp_c, q[:18], TOL_Q, "CasADi FK")
        qd = np.asarray(ctjax.null_space(params, q) @ xad)
        M, Cqd, G, _ = (np.asarray(v) for v in cm.lagrange(q, qd))
        _close(M, ctjax.mass_matrix(params, q), RTOL_DYN, "M")
        _close(G.ravel(), ctjax.gravity_vector(params, q), RTOL_DYN, "G")
        _close(Cqd.ravel(), ctjax.coriolis_vector(params, q, qd), RTOL_DYN, "C q̇")
        Mt, bias, _ = (np.asarray(v) for v in cm.reduced(q, xad))
        red = _ref_reduced(params, q, xad)
        _close(Mt, red.M_tilde, RTOL_DYN, "M_tilde")
        _close(bias.ravel(), red.bias, RTOL_DYN, "bias")
        _close(Mt @ xadd + bias.ravel(), _ref_id(params, q, xad, xadd)[0], RTOL_DYN, "efforts")
        x = np.concatenate([xa, xad])
        xn_c = np.asarray(cm.rk4(x, q[:18], u, 2 * u, 0.01)[0]).ravel()
        _close(xn_c, _ref_rk4(params, x, q[:18], u, 2 * u, 0.01)[0], RTOL_DYN, "RK4 step")
    # d(state derivative)/d(params): central differences of two CasADi models against
    # the fast path's forward-mode derivative
    x = jnp.concatenate([states["xa"][0], states["xad"][0]])
    u, xp = states["eff"][0], states["xp"][0]
    w = jnp.concatenate([_W6, _W6])

    def casadi_loss(p):
        return float(np.dot(w, np.asarray(CasadiModel(p).xdot(x, u, xp)[0]).ravel()))

    g = _jvp_along(lambda p: jnp.dot(w, fast.state_derivative(p, x, u, xp)[0]), params, direction)
    c = _central(casadi_loss, params, direction)
    assert abs(g - c) <= RTOL_CENTRAL * max(1.0, abs(c)), (g, c)


# ------------------------------------------------------------ Pinocchio, MuJoCo
def test_pinocchio_matches_reference(params, states):
    rb = pnb.build_model(params)
    poses_fn, points_fn = jax.jit(ctjax.body_poses), jax.jit(ctjax.joint_points)
    for k in range(N_STATES):
        q, xad = np.asarray(states["q"][k]), np.asarray(states["xad"][k])
        poses, pts = poses_fn(params, q), points_fn(params, q)
        for b, pl in enumerate(pnb.body_placements(rb, q)):
            assert np.abs(pl.rotation - np.asarray(poses.R[b])).max() < GEOM_TOL, ctjax.BODY_NAMES[b]
        tips, points = pnb.point_positions(rb, q)
        for got, ref in ((tips[:3], pts.tip_d), (tips[3:], pts.tip_u), (points[:3], pts.A), (points[3:], pts.C)):
            assert np.abs(got - np.asarray(ref)).max() < GEOM_TOL
        import pinocchio as pin

        pin.forwardKinematics(rb.model, rb.data, pnb.to_pinocchio_q(rb, q))
        masses = np.asarray(ctjax.body_masses(params))
        for b, name in enumerate(ctjax.BODY_NAMES):
            jid = rb.model.frames[rb.body_frames[b]].parentJoint
            c = rb.data.oMi[jid].act(rb.model.inertias[jid].lever)
            assert np.abs(c - np.asarray(poses.com[b])).max() < GEOM_TOL, name
            assert abs(rb.model.inertias[jid].mass - masses[b]) < 1e-15, name
        M, Mp = np.asarray(ctjax.mass_matrix(params, q)), pnb.mass_matrix(rb, q)
        assert np.abs(M - Mp).max() < MATRIX_RTOL * np.abs(M).max()
        G, Gp = np.asarray(ctjax.gravity_vector(params, q)), pnb.gravity_vector(rb, q)
        assert np.abs(G - Gp).max() < MATRIX_RTOL * np.abs(G).max()
        A, Ap = np.asarray(ctjax.constraint_jacobian(params, q)), pnb.constraint_jacobian(rb, q)
        assert np.abs(A - Ap).max() < MATRIX_RTOL * np.abs(A).max()
        efforts = np.asarray(states["eff"][k])
        xadd = np.asarray(_ref_fd(params, q, xad, efforts))
        qd, _ = pnb.closed_motion(rb, q, xad, xadd)
        qdd_pin = pnb.forward_dynamics(rb, q, qd, efforts)
        assert np.abs(qdd_pin[18:] - xadd).max() < FD_RTOL * max(1.0, np.abs(xadd).max())


def test_pinocchio_parameter_derivative(params, states, direction):
    """d Ẍa / d params: central differences of Pinocchio's constraintDynamics (two models,
    the closed configuration of each from the reference FK) against the fast path's
    forward-mode derivative."""
    xa, xp, xad, eff = (states[k][1] for k in ("xa", "xp", "xad", "eff"))

    def pin_loss(p):
        rb = pnb.build_model(p)
        q = np.asarray(_ref_fk(p, xa, xp).q)
        qd, _ = pnb.closed_motion(rb, q, np.asarray(xad), np.zeros(6))
        return float(np.dot(_W6, pnb.forward_dynamics(rb, q, qd, np.asarray(eff))[18:]))

    g = _jvp_along(lambda p: jnp.dot(_W6, fast.forward_dynamics(
        p, fast.forward_kinematics(p, xa, xp).q, xad, eff)), params, direction)
    c = _central(pin_loss, params, direction)
    assert abs(g - c) <= RTOL_CENTRAL * max(1.0, abs(c)), (g, c)


def _mujoco_reduced_inertia(p, q) -> np.ndarray:
    m = mjb.load_model(p)
    d = mujoco.MjData(m)
    d.qpos[:] = mjb.to_mujoco_qpos(m, q)
    return mjb.closed_loop_inertia(m, d)


def test_mujoco_matches_reference(params, states, direction):
    """MuJoCo's model (no inertia adjusted here) closes at home, and its M̃ = NᵀMN and
    that matrix's parameter derivative equal the fast path's."""
    for name in mjb._INERTIA_NAMES:  # valid inertias: the MJCF carries them unchanged
        I = np.asarray(getattr(params, name))
        assert np.abs(mjb.adjust_inertia(I)[0] - I).max() < 1e-15, name
    m = mjb.load_model(params)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    mujoco.mj_forward(m, d)
    assert np.abs(mjb.closure_residual(m, d)).max() < GEOM_TOL
    q, xad = np.asarray(states["q"][2]), np.asarray(states["xad"][2])
    Mt = np.asarray(_ref_reduced(params, q, xad).M_tilde)
    assert np.abs(_mujoco_reduced_inertia(params, q) - Mt).max() < MT_RTOL * np.abs(Mt).max()
    xa, xp = states["xa"][2], states["xp"][2]
    Wm = jnp.asarray(np.random.default_rng(5).normal(size=(6, 6)))

    def mj_loss(p):
        return float(np.sum(Wm * _mujoco_reduced_inertia(p, np.asarray(_ref_fk(p, xa, xp).q))))

    g = _jvp_along(lambda p: jnp.sum(Wm * fast.reduced_model(
        p, fast.forward_kinematics(p, xa, xp).q, jnp.zeros(6)).M_tilde), params, direction)
    c = _central(mj_loss, params, direction)
    assert abs(g - c) <= RTOL_CENTRAL * max(1.0, abs(c)), (g, c)


def test_the_table_reaches_every_engine(params):
    """Each engine has all the bodies of ctjax.robot.BODIES (names, masses) and no other."""
    names = ctjax.BODY_NAMES
    assert len(names) == sum(3 if b.per_leg else 1 for b in robot.BODIES)
    rb = pnb.build_model(params)
    assert [rb.model.frames[f].name for f in rb.body_frames] == list(names)
    m = mjb.load_model(params)
    bodies = [m.body(k).name for k in range(1, m.nbody) if m.body(k).name != mjb.ROOT_BODY]  # the z-up frame
    assert sorted(bodies) == sorted(names)
    masses = np.asarray(ctjax.body_masses(params))
    assert np.allclose([m.body(n).mass[0] for n in names], masses, rtol=0, atol=1e-15)
    import casadi as ca

    cm = CasadiModel(params)
    _, _, cm_masses, cm_inertias, _ = CasadiModel._bodies(cm.P, {n: np.asarray(getattr(params, n)) for n in
                                                          mjb._INERTIA_NAMES}, ca.SX.sym("q", 24))
    assert np.array_equal(cm_masses, masses)
    assert np.array_equal(np.stack(cm_inertias), np.asarray(ctjax.body_inertias(params)))
