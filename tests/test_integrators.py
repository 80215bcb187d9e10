"""The RK integrators of ctjax.integrators: the stage loop's carries start with tangents
(carry_init), and the step variants (m steps in one loop, the carried first slope) equal the
plain step.

Tracing cost is what carry_init is for, so its tests count traces of the stage body's
derivative rule (a Python side effect per JVP pass) and check that values and derivatives
are untouched (exactly: the added tangent is an exact zero).
"""

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero

from ctjax.integrators import carry_init, linear_inputs, rk4, rk4_carried, rk4_steps


def test_carry_init_is_the_identity_with_exact_derivatives():
    init = (jnp.arange(3.0), jnp.array([True, False]))
    deps = (jnp.array(2.0), jnp.ones(4))
    out = carry_init(init, deps)
    assert out[0] is init[0] or np.array_equal(out[0], init[0])
    np.testing.assert_array_equal(out[1], init[1])
    # a tangent of init passes through unchanged; one of deps gives an exact zero
    _, t_init = jax.jvp(lambda a: carry_init((a, init[1]), deps)[0], (init[0],), (jnp.ones(3),))
    np.testing.assert_array_equal(t_init, np.ones(3))
    _, t_dep = jax.jvp(lambda d: carry_init(init, (d, deps[1]))[0], (deps[0],), (jnp.array(1.0),))
    np.testing.assert_array_equal(t_dep, np.zeros(3))


def _counting_rk4(deps_of):
    """An RK4 step of ẋ = −x + u whose derivative rule counts its JVP traces."""
    calls = []

    @jax.custom_jvp
    def slope(x, u):
        return -x + u

    def _slope_jvp(primals, tangents):
        # with symbolic zeros the rule is traced once per pattern of zero tangents
        calls.append(1)
        (x, u), (dx, du) = primals, tangents
        dx = jnp.zeros_like(x) if isinstance(dx, SymbolicZero) else dx
        du = jnp.zeros_like(u) if isinstance(du, SymbolicZero) else du
        return slope(x, u), -dx + du

    slope.defjvp(_slope_jvp, symbolic_zeros=True)

    def derivative(x, u, xp):
        return slope(x, u), xp, jnp.array(True)

    def step(u0, u1, x):
        xn, _, _ = rk4(derivative, lambda xa, xp: (xp, jnp.array(True)), linear_inputs(u0, u1),
                       x, jnp.zeros(2), 0.1, deps=deps_of(u0, u1))
        return xn

    return step, calls


def test_stage_loop_is_linearised_in_one_pass():
    x0, u = jnp.array([1.0, -0.5]), jnp.array([0.3, 0.2])
    for deps_of, expect_one in ((lambda u0, u1: (u0, u1), True), (lambda u0, u1: (), False)):
        step, calls = _counting_rk4(deps_of)
        # x is a constant: only the efforts carry tangents into the stage loop
        jax.jit(jax.grad(lambda u_, s=step: jnp.sum(s(u_, u_, x0)))).trace(u)
        # without deps the slopes' carry starts tangent-free and the fixpoint traces twice
        assert (len(calls) == 1) == expect_one, (deps_of, len(calls))


def test_step_values_and_gradients_unchanged_by_deps():
    x0, u = jnp.array([1.0, -0.5]), jnp.array([0.3, 0.2])
    with_deps, _ = _counting_rk4(lambda u0, u1: (u0, u1))
    without, _ = _counting_rk4(lambda u0, u1: ())
    for f in (lambda s: s(u, u, x0), lambda s: jax.jacrev(lambda u_: s(u_, u_, x0))(u),
              lambda s: jax.jacfwd(lambda u_: s(u_, u_, x0))(u)):
        np.testing.assert_array_equal(f(with_deps), f(without))


def test_steps_loop_equals_repeated_steps():
    """``rk4_steps`` (m steps as one loop of 4m + 1 slopes) against m calls of ``rk4`` on
    ẋ = A x + u(t), u linear over the interval: the same arithmetic, so the same states to
    round-off; its forward- and reverse-mode derivatives agree with the repeated steps' too.
    The projection here is the identity, so this checks the stage bookkeeping (which stage,
    which efforts, when the state advances)."""
    A = jnp.array([[0.0, 1.0], [-4.0, -0.3]])
    u0, u1 = jnp.array([0.3, -0.2]), jnp.array([-0.1, 0.5])
    m, h = 7, 0.05

    def derivative(x, u, xp):
        return A @ x + u, xp + 1.0, jnp.array(True)  # xp counts the slope evaluations

    def repeated(x, a, b):
        for j in range(m):
            ua, ub = a + (j / m) * (b - a), a + ((j + 1) / m) * (b - a)
            x, _, _ = rk4(derivative, lambda xa, xp: (xp, jnp.array(True)), linear_inputs(ua, ub),
                          x, jnp.array(0.0), h)
        return x

    def looped(x, a, b):
        xe, n, ok = rk4_steps(derivative, lambda j, c, _x: a + ((j + c) / m) * (b - a), x,
                              jnp.array(0.0), h, m, deps=(a, b))
        return xe, n, ok

    x0 = jnp.array([1.0, -0.5])
    xe, n, ok = looped(x0, u0, u1)
    assert bool(ok) and float(n) == 4 * m + 1
    np.testing.assert_allclose(xe, repeated(x0, u0, u1), rtol=0, atol=1e-14)
    for jac in (jax.jacfwd, jax.jacrev):
        np.testing.assert_allclose(jac(lambda a: looped(x0, a, u1)[0])(u0),
                                   jac(lambda a: repeated(x0, a, u1))(u0), rtol=0, atol=1e-14)


def test_carried_slope_step_equals_rk4_with_feedback():
    """``rk4_carried`` (the first slope carried in, the end point's slope handed on) against
    ``rk4`` on ẋ = A x + u(t, x), u a feedback law with a time term: the same stages, so the
    same states to round-off, over 9 steps that start from a step of length 0 (which must
    return the state unchanged and the slope at it); forward- and reverse-mode derivatives
    agree with the plain steps' too.  Four slope evaluations per step (xp counts them)."""
    A = jnp.array([[0.0, 1.0], [-4.0, -0.3]])
    h, steps = 0.05, 9

    def derivative(x, u, xp):
        return A @ x + u, xp + 1.0, jnp.array(True)

    def law(gain):
        return lambda t, x: gain * jnp.array([jnp.sin(3.0 * t), -x[0]])

    def plain(x, gain):
        for k in range(steps):
            x, _, _ = rk4(derivative, lambda xa, xp: (xp, jnp.array(True)),
                          lambda c, xs, k=k: law(gain)((k + c) * h, xs), x, jnp.array(0.0), h)
        return x

    def carried(x, gain):
        x, k1, n, ok = rk4_carried(derivative, lambda c, xs: law(gain)(0.0, xs), x, jnp.zeros(2),
                                   jnp.array(0.0), 0.0, deps=(gain,))
        x_start, n_start = x, n
        for k in range(steps):
            x, k1, n, ok_k = rk4_carried(derivative, lambda c, xs, k=k: law(gain)((k + c) * h, xs),
                                         x, k1, n, h, deps=(gain,))
            ok = ok & ok_k
        return x, x_start, n_start, n, ok

    x0, g = jnp.array([1.0, -0.5]), jnp.array(0.7)
    xe, x_start, n_start, n, ok = carried(x0, g)
    assert bool(ok) and float(n_start) == 4 and float(n) == 4 * (steps + 1)
    np.testing.assert_array_equal(x_start, x0)
    np.testing.assert_allclose(xe, plain(x0, g), rtol=0, atol=1e-14)
    for jac in (jax.jacfwd, jax.jacrev):
        np.testing.assert_allclose(jac(lambda a: carried(x0, a)[0])(g), jac(lambda a: plain(x0, a))(g),
                                   rtol=0, atol=1e-14)


# The variational equations and forward mode through the steps are the same products and sums
# in another order, on O(1) entries: round-off.  Mixing up a stage's effort weights is off by 3e-2.
TOL_VARIATIONAL = 1e-13


def test_variational_jacobian_equals_autodiff_through_the_steps():
    """``rk4_steps_jacobian`` (the steps' variational equations from each slope's
    ``∂Ẍa/∂(Xa, Ẋa, u)``) on a linear second-order system ``Ẍa = K Xa + D Ẋa + G u`` (12 states,
    efforts linear over the interval), against ``ctjax.backend.interval_jacobian_by_jvp`` (the
    reference backend's: forward mode through ``rk4_steps``) on two rows: the same derivative
    of the same discrete map, so equal to round-off; the end states equal ``rk4_steps``'."""
    from ctjax.backend import interval_jacobian_by_jvp
    from ctjax.integrators import interval_inputs, rk4_steps_jacobian

    rng = np.random.default_rng(5)
    Amat = jnp.asarray(rng.normal(size=(6, 18)))  # [K, D, G]
    m, h = 4, 0.05

    def accel(x, u):
        return Amat[:, :12] @ x + Amat[:, 12:] @ u

    def derivative(x, u, xp):
        return jnp.concatenate([x[6:], accel(x, u)]), xp, jnp.array(True)

    def interval_batch(params, X, XP, U0, U1, dt, steps):  # a backend's rk4_interval_batch
        one = lambda x, xp, a, b: rk4_steps(derivative, interval_inputs(a, b, steps), x, xp, dt, steps,  # noqa: E731
                                            deps=(a, b))
        return jax.vmap(one)(X, XP, U0, U1)

    def with_jacobian(x, u, xp):
        k, xp, ok = derivative(x, u, xp)
        return k, xp, ok, Amat

    X, U0, U1 = (jnp.asarray(rng.normal(size=(2, n))) for n in (12, 6, 6))
    XP = jnp.zeros((2, 18))
    ref = interval_jacobian_by_jvp(interval_batch)(None, X, XP, U0, U1, h, m)
    for i in range(2):
        xe, _, ok, S = rk4_steps_jacobian(with_jacobian, X[i], XP[i], U0[i], U1[i], h, m)
        assert bool(ok)
        np.testing.assert_allclose(xe, ref[0][i], rtol=0, atol=TOL_VARIATIONAL)
        np.testing.assert_allclose(S, ref[3][i], rtol=0, atol=TOL_VARIATIONAL * float(jnp.abs(ref[3][i]).max()))
