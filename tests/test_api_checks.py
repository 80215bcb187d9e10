"""The public entry points of dynamics, virtual work, inverse dynamics, the backend and the
simulators check their inputs (``ctjax._api.public``): a wrong shape is a ``ValueError``
naming the function and the argument, before anything is traced; 64-bit mode switched off
is a ``PrecisionError``, also inside the user's own ``jax.jit``.  Inverse dynamics along a
path reports a row with non-finite rates instead of returning NaN efforts silently.

Cheap: every failing call raises before XLA compiles anything; the one computing test
compiles the path's inverse dynamics once, for 4 rows.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ctjax
from ctjax import simulation as S

Q = jnp.zeros(24)
V6 = jnp.zeros(6)
X12 = jnp.zeros(12)
XP = jnp.zeros(18)
ROWS = jnp.zeros((4, 6))
TABLE_T = jnp.linspace(0.0, 1.0, 4)


def _cases():
    """``(name, call(args), args, index of the argument made wrong, its name)``."""
    return [
        ("inverse_dynamics", ctjax.inverse_dynamics, [Q, V6, V6], 0, "q"),
        ("inverse_dynamics", ctjax.inverse_dynamics, [Q, V6, V6], 2, "xadd"),
        ("kinematic_state", ctjax.kinematic_state, [Q, V6, V6], 1, "xad"),
        ("forward_dynamics", ctjax.forward_dynamics, [Q, V6, V6], 2, "efforts"),
        ("forward_dynamics_virtual_work", ctjax.forward_dynamics_virtual_work, [Q, V6, V6], 0, "q"),
        ("forward_dynamics_lagrange", ctjax.forward_dynamics_lagrange, [Q, V6, V6], 1, "xad"),
        ("reduced_model", ctjax.reduced_model, [Q, V6], 1, "xad"),
        ("reduced_model_virtual_work", ctjax.reduced_model_virtual_work, [Q, V6], 0, "q"),
        ("reduced_matrices", ctjax.reduced_matrices, [Q, V6], 0, "q"),
        ("mass_matrix", ctjax.mass_matrix, [Q], 0, "q"),
        ("mass_matrix_dot", ctjax.mass_matrix_dot, [Q, Q], 1, "qd"),
        ("coriolis_vector", ctjax.coriolis_vector, [Q, Q], 1, "qd"),
        ("coriolis_matrix", ctjax.coriolis_matrix, [Q, Q], 0, "q"),
        ("gravity_vector", ctjax.gravity_vector, [Q], 0, "q"),
        ("kinetic_energy", ctjax.kinetic_energy, [Q, Q], 1, "qd"),
        ("potential_energy", ctjax.potential_energy, [Q], 0, "q"),
        ("multipliers", ctjax.multipliers, [Q, Q], 1, "h"),
        ("body_velocities", ctjax.body_velocities, [Q, Q], 1, "qd"),
        ("body_accelerations", ctjax.body_accelerations, [Q, Q, Q], 2, "qdd"),
        ("body_wrenches", ctjax.body_wrenches, [Q, Q, Q], 0, "q"),
        ("generalized_inertial_forces", ctjax.generalized_inertial_forces, [Q, Q, Q], 1, "qd"),
        ("state_derivative", ctjax.state_derivative, [X12, V6, XP], 0, "x"),
        ("rk4_step", ctjax.rk4_step, [X12, XP, V6, V6, 0.01], 1, "xp_guess"),
        ("follow_path", ctjax.follow_path, [ROWS], 0, "xa"),
        ("inverse_dynamics_path", ctjax.inverse_dynamics_path, [ROWS, ROWS, ROWS], 1, "xad"),
    ]


def _wrong(a):
    """``a`` with one element too many along its last axis (a 2-D table: a 7th column)."""
    a = jnp.asarray(a)
    return jnp.zeros(a.shape[:-1] + (a.shape[-1] + 1,))


@pytest.mark.parametrize("case", _cases(), ids=lambda c: f"{c[0]}-{c[4]}")
def test_wrong_shape_names_the_argument(params, case):
    name, fn, args, i, arg = case
    args = list(args)
    args[i] = _wrong(args[i])
    with pytest.raises(ValueError, match=rf"ctjax\.{name}: {arg} must have shape"):
        fn(params, *args)


def test_simulators_check_their_arguments(params):
    """rollout / rollout_adaptive: the state, the passive guess and the effort table."""
    u = jnp.zeros((4, 6))
    with pytest.raises(ValueError, match=r"ctjax\.rollout: x0 must have shape \(12,\)"):
        S.rollout(params, jnp.zeros(11), XP, TABLE_T, u, 0.01, 4, max_steps=4)
    with pytest.raises(ValueError, match=r"ctjax\.rollout: table_u must have shape \(n, 6\)"):
        S.rollout(params, X12, XP, TABLE_T, jnp.zeros((4, 5)), 0.01, 4, max_steps=4)
    with pytest.raises(ValueError, match=r"ctjax\.rollout_adaptive: xp0 must have shape \(18,\)"):
        S.rollout_adaptive(params, X12, jnp.zeros(17), TABLE_T, u, TABLE_T)
    with pytest.raises(TypeError, match=r"ctjax\.rollout: params must be a ctjax\.Params"):
        S.rollout({"m_Q": 1.0}, X12, XP, TABLE_T, u, 0.01, 4, max_steps=4)
    with pytest.raises(TypeError, match=r"ctjax\.simulate: params must be a ctjax\.Params"):
        ctjax.simulate({"m_Q": 1.0}, (TABLE_T, u), dt=0.01)
    # simulate's integrator options, refused before anything compiles
    for kw, match in (({"method": "euler"}, r"method must be one of \('rk4', 'adaptive'\)"),
                      ({"method": "adaptive", "rtol": -1e-6}, r"rtol must be a positive number"),
                      ({"method": "adaptive", "atol": float("nan")}, r"atol must be a positive number"),
                      ({"method": "adaptive", "step_budget": 0}, r"step_budget must be a positive"),
                      ({"method": "adaptive", "max_steps": 8}, r"max_steps sets the length of RK4")):
        with pytest.raises(ValueError, match=match):
            ctjax.simulate(params, (TABLE_T, u), dt=0.01, **kw)


def _one_case_per_function():
    seen = {}
    for c in _cases() + [
        ("rollout", lambda p, *a: S.rollout(p, *a, 0.01, 4, max_steps=4), [X12, XP, TABLE_T, ROWS], 0, "x0"),
        ("rollout_adaptive", S.rollout_adaptive, [X12, XP, TABLE_T, ROWS, TABLE_T], 0, "x0"),
    ]:
        seen.setdefault(c[0], c)
    return list(seen.values())


@pytest.mark.parametrize("case", _one_case_per_function(), ids=lambda c: c[0])
def test_float32_refused_inside_jit(params, case):
    """With ``jax_enable_x64`` switched off after importing ctjax, a call traced inside the
    user's ``jax.jit`` raises at trace time instead of computing in float32."""
    name, fn, args, _, _ = case
    jax.config.update("jax_enable_x64", False)
    try:
        with pytest.raises(ctjax.PrecisionError, match="float64"):
            jax.jit(lambda: fn(params, *args))()
    finally:
        jax.config.update("jax_enable_x64", True)
    assert jnp.zeros(1).dtype == jnp.float64


def test_backend_names_the_choices():
    """One switch: every ``dynamics=`` option resolves through ``ctjax.backend.backend``."""
    from ctjax.backend import BACKENDS, backend

    assert BACKENDS == ("fast", "reference")
    assert [backend(n).name for n in BACKENDS] == list(BACKENDS)
    with pytest.raises(ValueError, match=r"dynamics must be one of \('fast', 'reference'\), got 'quick'"):
        backend("quick")
    with pytest.raises(ValueError, match=r"SolverOptions\.dynamics must be one of"):
        ctjax.SolverOptions(dynamics="quick")


def test_old_names_warn_and_keep_their_meaning(params):
    """The renamed functions' old names still work for one release, warning with the new one."""
    import ctjax.virtual_work as vw

    # the warning comes first, then the new function's own checks
    with pytest.warns(DeprecationWarning, match="forward_dynamics_virtual_work"), \
            pytest.raises(ValueError, match=r"forward_dynamics_virtual_work: q must have shape"):
        vw.forward_dynamics(params, jnp.zeros(23), V6, V6)
    with pytest.warns(DeprecationWarning, match="reduced_model_virtual_work"), \
            pytest.raises(ValueError, match=r"reduced_model_virtual_work: xad must have shape"):
        vw.reduced_model_fast(params, Q, jnp.zeros(5))
    with pytest.warns(DeprecationWarning, match="reduced_model_virtual_work"):
        assert ctjax.reduced_model_fast is ctjax.reduced_model_virtual_work
    with pytest.warns(DeprecationWarning, match="SINGULAR_COND"):
        assert S.COND_MAX == S.SINGULAR_COND == 1e5
    with pytest.warns(DeprecationWarning, match="BACKENDS"):
        assert S.DYNAMICS == ("fast", "reference")
    assert ctjax.workspace.WORKSPACE_COND == 1000.0


def test_nan_rates_are_reported_not_silent(params):
    """A NaN rate in one row of the path gives ``finite == False`` (and ``ok == False``) for
    that row; the other rows are computed as without it.  (Independent check: the rows'
    efforts equal the single-state inverse dynamics at the same configurations.)"""
    t = np.linspace(0.0, 0.3, 4)
    s = ctjax.trajectories.sample("eq42", t)
    xad = np.asarray(s.xad).copy()
    xad[2, 4] = np.nan
    res = ctjax.inverse_dynamics_path(params, s.xa, xad, s.xadd)
    assert np.asarray(res.converged).all()
    assert np.asarray(res.finite).tolist() == [True, True, False, True]
    assert np.asarray(res.ok).tolist() == [True, True, False, True]
    for k in (0, 3):
        eff, _ = ctjax.inverse_dynamics(params, res.q[k], jnp.asarray(xad[k]), s.xadd[k])
        np.testing.assert_allclose(res.efforts[k], eff, rtol=1e-12, atol=1e-12)


def test_a_plain_call_passes_the_robot_packed_and_means_the_same(params, params_other):
    """Outside any trace a public function takes ``params`` as two packed arrays, kept on
    the ``Params``; the answer is the unpacked program's (the same operations: round-off at
    most, ROUNDOFF), for each robot its own (a packed robot kept on the wrong object would
    give another robot's energy), by keyword too, and a ``Params`` whose leaves cannot be
    kept (NumPy arrays, which could be changed in place) runs unpacked."""
    from ctjax.params import pack
    ROUNDOFF = 1e-14  # relative; energies of ~10 J
    q = ctjax.home_configuration(params, 0.35)
    unpacked = jax.jit(ctjax.potential_energy.__wrapped__)
    other = params.replace(m_Q=2.0 * float(params.m_Q))
    for p in (params, params_other, other):
        got, want = float(ctjax.potential_energy(p, q)), float(unpacked(p, q))
        assert abs(got - want) <= ROUNDOFF * abs(want), (got, want)
        assert pack(p) is pack(p)  # packed once, then kept
    assert float(ctjax.potential_energy(other, q)) != float(ctjax.potential_energy(params, q))
    assert float(ctjax.potential_energy(q=q, params=other)) == float(ctjax.potential_energy(other, q))
    loose = jax.tree.map(np.asarray, params)  # a pytree rebuilt by the user: not validated
    assert pack(loose) is None
    assert float(ctjax.potential_energy(loose, q)) == float(ctjax.potential_energy(params, q))
    # inside a trace the Params' leaves are tracers: the unpacked program, gradients included
    g = jax.grad(lambda p: ctjax.potential_energy(p, q))(params)
    slope = float(unpacked(params.replace(m_Q=2.0), q) - unpacked(params.replace(m_Q=1.0), q))
    assert abs(float(g.m_Q) - slope) <= 1e-12 * abs(slope)  # the energy is linear in a mass
