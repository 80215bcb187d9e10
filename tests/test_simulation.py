"""Forward simulation (Eq. 36): convergence order, accuracy control, energy, loop closure,
batching / sharding / chunking, gradients, failure reporting, the command, and the fast
simulator (the default) against the reference formulation.

Kept quick: every rollout here shares ONE static shape (``MAX_STEPS`` rows, an effort
table of ``K`` rows) so that each jitted function compiles once for the module; the
4-device run starts first, in its own process, and compiles meanwhile.
"""

from __future__ import annotations

import json
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import finish_script, start_script

import ctjax
from ctjax import simulation as S
from ctjax.backend import backend
from ctjax.cli import main as cli_main
from ctjax.simulation import screen as SC
from ctjax.simulation.batch import default_chunk

T_END = 0.32          # s: short horizons keep the open-loop instability (≈12 1/s) mild
K = 9                 # effort-table rows, every 0.04 s: knots on every step grid used here
MAX_STEPS = 128       # one scan length for all rollouts (n_steps is traced)
DT_COARSE = (0.04, 0.02, 0.01)
DT_REF = 0.0025       # 128 steps over T_END

# Order-4 slope, measured between dt = 0.04 and 0.01 against a dt/16 reference: the
# asymptotic regime is not exact at dt = 0.04, so allow ±0.5 around 4.
SLOPE_TOL = 0.5
LOOP_TOL = 1e-12      # m: Newton stops at 1e-13; a few ulps of 0.3 m lengths
ROUNDOFF = 1e-11      # batched vs sharded vs chunked vs one-at-a-time (vectorised XLA
                      # kernels may reorder sums; 12 states of order 1, 10 steps)
FD_RTOL = 1e-5        # central differences with h ~ 1e-6 relative: O(h²) + round-off/h
INV_RTOL = 1e-10      # ‖J_p⁻¹‖_F, Gauss–Jordan against LAPACK: ~cond·ε, cond(J_p) ≤ 1e3 here


def _params(**kw):
    return ctjax.Params.paper(**kw)


@pytest.fixture(scope="module")
def params():
    return _params()


@pytest.fixture(scope="module")
def table():
    """A smooth effort history near gravity compensation at home (the rails hold about
    12.3 N there), so the motion stays mild over the horizon."""
    t = np.linspace(0.0, T_END, K)
    u = np.column_stack([0.05 * np.sin(5 * t), -0.04 * np.sin(3 * t), 0.03 * np.cos(4 * t),
                         -12.32 + 0.2 * np.sin(6 * t), -12.32 + 0.1 * np.cos(5 * t),
                         -12.32 - 0.3 * t])
    return jnp.asarray(t), jnp.asarray(u)


@pytest.fixture(scope="module")
def start(params):
    x0 = jnp.array([0.0, 0.0, 0.0, 0.35, 0.35, 0.35, 0.05, -0.03, 0.04, 0.004, -0.003, 0.002])
    return S.initial_state(params, x0)


def _run(params, x0, xp0, table, dt, t_end=T_END, **kw):
    n = int(round(t_end / dt))
    return S.rollout(params, x0, xp0, table[0], table[1], dt, n, max_steps=MAX_STEPS, **kw), n


MASSES = (1.63, 1.9, 2.4, 1.2)


def _batch_inputs(start, table):
    """Four trajectories differing in platform mass, initial velocity and efforts."""
    x0 = jnp.stack([start[0].at[6 + i].add(0.1 * i) for i in range(4)])
    U = jnp.stack([table[1] * (1.0 + 0.05 * i) for i in range(4)])
    return x0, U


@pytest.fixture(scope="module")
def sharded_subprocess(tmp_path_factory, params, table, start):
    """The batch of ``batch4`` split over 4 host devices, in its own process (the device count
    is read when JAX starts; ``JAX_NUM_CPU_DEVICES`` leaves the suite's XLA flags as they are,
    and ``configure()`` shares the compiled programs through the cache); started early so that
    it compiles meanwhile."""
    folder = tmp_path_factory.mktemp("sharded")
    x0, U = _batch_inputs(start, table)
    np.savez(folder / "inputs.npz", x0=x0, U=U, xp0=start[1], t=table[0])
    script = textwrap.dedent(f"""
        import warnings
        import ctjax
        ctjax.configure()
        import jax, numpy as np
        from ctjax import simulation as S
        warnings.simplefilter("ignore")
        assert len(jax.devices()) == 4, jax.devices()
        d = np.load({str(folder / "inputs.npz")!r})
        P = ctjax.stack_params([ctjax.Params.paper(m_Q=m) for m in {MASSES}])
        mesh = jax.sharding.Mesh(np.array(jax.devices()), ("batch",))
        r = S.simulate(P, (d["t"], d["U"]), x0=d["x0"], xp0=d["xp0"], dt={DT_COARSE[0]},
                       n_steps=8, max_steps={MAX_STEPS}, mesh=mesh)
        # the adaptive integrator's rows split the same way: each device's rows alone
        ad = [S.simulate(P, (d["t"], d["U"]), x0=d["x0"], xp0=d["xp0"], dt={DT_COARSE[0]}, n_steps=8,
                         method="adaptive", mesh=m) for m in (mesh, None)]
        adaptive_diff = float(np.max(np.abs(np.asarray(ad[0].x) - np.asarray(ad[1].x))))
        adaptive_steps = (np.asarray(ad[0].n_steps) == np.asarray(ad[1].n_steps)).all()
        # the fast batched RK4 step under shard_map, with its default (varying-axis) checks
        from ctjax import fast
        p = ctjax.Params.paper()
        x, xp = np.tile(d["x0"][:1], (4, 1)), np.tile(d["xp0"], (4, 1))
        u = d["U"][:, 0]
        step = lambda x_, xp_, u_: fast.rk4_step_batch(p, x_, xp_, u_, u_, {DT_COARSE[0]})
        spec = jax.sharding.PartitionSpec("batch")
        split = jax.jit(jax.shard_map(step, mesh=mesh, in_specs=spec, out_specs=spec))
        one = jax.jit(step)
        step_diff = max(float(np.max(np.abs(np.asarray(a) - np.asarray(b))))
                        for a, b in zip(split(x, xp, u)[:2], one(x, xp, u)[:2]))
        # the singularity screen on 4 devices with 256 rows each, 20 times (jaxlib's batched
        # LAPACK kernels deadlock on several devices; the screen must not call them)
        qs = np.tile(np.concatenate([d["xp0"], d["x0"][0, :6]]), (1024, 1))
        qs = jax.device_put(qs, jax.sharding.NamedSharding(mesh, spec))
        from ctjax.backend import backend
        from ctjax.simulation import screen as SC
        screen = jax.jit(lambda q_, c: SC.singular(p, backend("fast"), q_, c))
        flags = [bool(np.all(screen(qs, c))) for c in (10.0, 1e5) * 10]
        np.savez({str(folder / "out.npz")!r}, x=np.asarray(r.x), status=np.asarray(r.status),
                 devices=len(r.x.sharding.device_set), step_diff=step_diff,
                 adaptive_diff=adaptive_diff, adaptive_steps=adaptive_steps,
                 flags=np.array(flags))
    """)
    proc = start_script(script, JAX_NUM_CPU_DEVICES="4")
    yield proc, folder / "out.npz"
    if proc.poll() is None:
        proc.kill()


# ------------------------------------------------------------- accuracy
def test_rk4_global_error_is_order_four(params, table, start, sharded_subprocess):
    ref, n_ref = _run(params, *start, table, DT_REF)
    errs = []
    for dt in DT_COARSE:
        res, n = _run(params, *start, table, dt)
        assert float(jnp.max(res.residual[: n + 1])) < LOOP_TOL
        errs.append(float(jnp.max(jnp.abs(res.x[n] - ref.x[n_ref]))))
    slope = np.polyfit(np.log(DT_COARSE), np.log(errs), 1)[0]
    assert abs(slope - 4.0) < SLOPE_TOL, (slope, errs)
    assert float(jnp.max(ref.residual[: n_ref + 1])) < LOOP_TOL
    assert int(res.status) == S.STATUS_OK and bool(res.valid[: n + 1].all())
    assert not bool(res.valid[n + 1:].any())  # rows past the horizon are marked unused


def test_adaptive_meets_tolerance(params, table, start):
    t_out = table[0]  # output on the table's rows: no step straddles an input kink
    tight = S.rollout_adaptive(params, *start, *table, t_out, 1e-12, 1e-14)
    ref, n_ref = _run(params, *start, table, DT_REF)
    # Two independent integrators agree (RK4 at dt/16 has an error of ~1e-10 here).
    np.testing.assert_allclose(tight.x[-1], ref.x[n_ref], rtol=0, atol=1e-8)
    for rtol, atol in ((1e-5, 1e-7), (1e-8, 1e-10)):
        sol = S.rollout_adaptive(params, *start, *table, t_out, rtol, atol)
        assert int(sol.status) == S.STATUS_OK and bool(sol.valid.all())
        scaled = jnp.abs(sol.x - tight.x) / (atol + rtol * jnp.abs(tight.x))
        # Global error vs a local tolerance: amplified by the number of steps and the
        # open-loop growth (≈ e^{12·0.32}); a factor of 50 still fails a broken controller.
        assert float(jnp.max(scaled)) < 50.0, float(jnp.max(scaled))
        assert float(jnp.max(sol.residual)) < LOOP_TOL
    assert int(tight.n_steps) > int(sol.n_steps)  # tighter tolerance, more steps


def test_adaptive_rows_equal_each_row_alone(params_other, table, start, batch4):
    """``simulate(method="adaptive")`` of a batch (all rows in one loop, each with its own
    step, two different robots as columns) takes each row's steps as the one-trajectory
    call does: the same number of accepted steps and the same states to ROUNDOFF, at the
    output grid ``t0 + k dt``."""
    _, x0, U, _ = batch4
    robots = (params_other, _params())
    t_out = table[0]
    xp0 = jnp.stack([start[1], start[1]])
    dt = float(t_out[1] - t_out[0])
    rows = ctjax.simulate(ctjax.stack_params(list(robots)), (table[0], U[:2]), dt=dt, x0=x0[:2],
                          xp0=xp0, method="adaptive", rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(rows.t, t_out, rtol=0, atol=1e-15)
    for i, p in enumerate(robots):
        alone = S.rollout_adaptive(p, x0[i], start[1], table[0], U[i], t_out, 1e-8, 1e-10)
        assert int(rows.n_steps[i]) == int(alone.n_steps) and int(rows.status[i]) == S.STATUS_OK
        np.testing.assert_allclose(rows.x[i], alone.x, rtol=0, atol=ROUNDOFF)
        np.testing.assert_allclose(rows.xp[i], alone.xp, rtol=0, atol=ROUNDOFF)
    assert int(rows.n_steps[0]) != int(rows.n_steps[1])  # the rows did step apart


def test_energy_conserved_without_input(params, table, start):
    """No efforts, no dissipation: T + U is constant; its drift shrinks like dt⁴.

    Unpowered, the robot falls (b grows at about 2.6 m/s²); half the horizon keeps it
    far from the stretched-link singularity at b = r_o + l_d."""
    zero = (table[0], jnp.zeros_like(table[1]))
    energy = jax.jit(jax.vmap(lambda x, xp: _energy(params, x, xp)))
    drifts = []
    for dt in DT_COARSE[1:]:
        res, n = _run(params, *start, zero, dt, t_end=T_END / 2)
        assert int(res.status) == S.STATUS_OK
        E = energy(res.x[: n + 1], res.xp[: n + 1])
        drifts.append(float(jnp.max(jnp.abs(E - E[0])) / jnp.abs(E[0])))
        assert float(jnp.max(res.residual[: n + 1])) < LOOP_TOL
    assert drifts[1] < 1e-6, drifts
    assert drifts[1] < drifts[0] / 8, drifts  # order 4 predicts 16


def _energy(params, x, xp):
    q = jnp.concatenate([xp, x[:6]])
    qd = ctjax.null_space(params, q) @ x[6:]
    return ctjax.kinetic_energy(params, q, qd) + ctjax.potential_energy(params, q)


# ------------------------------------------------------------ batches and failures
@pytest.fixture(scope="module")
def batch4(params, table, start):
    """Four trajectories differing in mass, initial velocity and efforts, one at a time."""
    P = [_params(m_Q=m) for m in MASSES]
    x0, U = _batch_inputs(start, table)
    one = [S.rollout(P[i], x0[i], start[1], table[0], U[i], DT_COARSE[0], 8,
                     max_steps=MAX_STEPS) for i in range(4)]
    return ctjax.stack_params(P), x0, U, one


def test_batched_and_chunked_equal_one_at_a_time(table, start, batch4):
    P, x0, U, one = batch4
    kw = dict(dt=DT_COARSE[0], n_steps=8, max_steps=MAX_STEPS, xp0=start[1])
    sub = jax.tree.map(lambda a: a[:2], P)
    full = S.simulate(sub, (table[0], U[:2]), x0=x0[:2], **kw)          # one batch
    chunked = S.simulate(P, (table[0], U), x0=x0, chunk_size=2, progress=True, **kw)
    for i in range(4):
        np.testing.assert_allclose(chunked.x[i], one[i].x, rtol=0, atol=ROUNDOFF)
        np.testing.assert_allclose(chunked.xp[i], one[i].xp, rtol=0, atol=ROUNDOFF)
        if i < 2:
            np.testing.assert_allclose(full.x[i], one[i].x, rtol=0, atol=ROUNDOFF)
    assert chunked.x.shape == (4, MAX_STEPS + 1, 12)
    assert np.asarray(chunked.status).tolist() == [S.STATUS_OK] * 4


def test_different_robots_in_one_batch_equal_each_alone(params_other, table, start, batch4):
    """Stacked ``Params`` that differ in every number (lengths, radii, masses, COMs, inertias)
    run in the batch layout with each robot's numbers along its own column: every row equals
    its robot simulated as a batch of its own (one shared robot, where the numbers are
    scalars): ROUNDOFF.  A number read from another row, or an inertia transposed, fails."""
    _, x0, U, _ = batch4
    robots = (params_other, _params())
    kw = dict(dt=DT_COARSE[0], n_steps=8, max_steps=MAX_STEPS, xp0=start[1])
    both = S.simulate(ctjax.stack_params(list(robots)), (table[0], U[:2]), x0=x0[:2], **kw)
    for i, p in enumerate(robots):
        alone = S.simulate(p, (table[0], U[:2]), x0=x0[:2], **kw)
        np.testing.assert_allclose(both.x[i], alone.x[i], rtol=0, atol=ROUNDOFF)
        np.testing.assert_allclose(both.xp[i], alone.xp[i], rtol=0, atol=ROUNDOFF)
        assert int(both.status[i]) == S.STATUS_OK
    assert float(jnp.max(jnp.abs(both.x[0] - both.x[1]))) > 1e-3  # the robots do differ


def test_nearby_input_sizes_share_one_program(params, table, start):
    """Horizons and effort tables of nearby lengths (the same size class) run one compiled
    program, padded and trimmed, and the trimmed result is the unpadded rollout's (the same
    RK4 steps, in a program of other shapes: ROUNDOFF)."""
    from ctjax.simulation.batch import _single_rollout, size_class

    dt = DT_COARSE[0]
    x0, xp0 = start
    fn = _single_rollout(None, size_class(8), 32, S.SINGULAR_COND, "fast")
    programs = lambda: len(fn._memo) + fn._jit._cache_size()  # stored or plain jit
    res8 = S.simulate(params, table, dt=dt, n_steps=8, x0=x0, xp0=xp0)
    n_programs = programs()
    # two more rows past the end (times after T_END): the same size class of table
    t11 = jnp.concatenate([table[0], T_END + jnp.array([0.05, 0.1])])
    u11 = jnp.concatenate([table[1], table[1][-1:] + jnp.zeros((2, 6))])
    res7 = S.simulate(params, (t11, u11), dt=dt, n_steps=7, x0=x0, xp0=xp0)
    assert programs() == n_programs, "a nearby size compiled another program"
    assert res8.x.shape == (9, 12) and res7.x.shape == (8, 12) and res7.t.shape == (8,)
    ref, _ = _run(params, x0, xp0, table, dt)  # unpadded, MAX_STEPS rows
    for res, n in ((res8, 8), (res7, 7)):
        np.testing.assert_allclose(np.asarray(res.x), np.asarray(ref.x[:n + 1]), rtol=ROUNDOFF, atol=ROUNDOFF)
        np.testing.assert_allclose(np.asarray(res.t), np.asarray(ref.t[:n + 1]), rtol=0, atol=1e-15)
        assert bool(np.all(res.valid)) and int(res.status) == 0


def test_default_chunks_equal_one_at_a_time(table, start, batch4, monkeypatch, capsys):
    """Without ``chunk_size`` the fast simulator runs a large batch in calls of about
    ``ROWS_PER_CALL`` rows per device (faster: the working set stays in cache); shrunk to 2
    here, the four trajectories run as two calls and still equal the one-at-a-time runs."""
    P, x0, U, one = batch4
    assert [default_chunk(B, nd, S.ROWS_PER_CALL) for B, nd in [(1024, 1), (1024, 2), (300, 1), (400, 1)]] \
        == [256, 512, 300, 200]
    monkeypatch.setitem(ctjax.backend._TABLE, "fast", backend("fast")._replace(rows_per_call=2))
    res = S.simulate(P, (table[0], U), x0=x0, dt=DT_COARSE[0], n_steps=8, max_steps=MAX_STEPS,
                     xp0=start[1], progress=True)
    assert "2/2 chunks" in capsys.readouterr().err
    for i in range(4):
        np.testing.assert_allclose(res.x[i], one[i].x, rtol=0, atol=ROUNDOFF)
        np.testing.assert_allclose(res.xp[i], one[i].xp, rtol=0, atol=ROUNDOFF)
    assert np.asarray(res.status).tolist() == [S.STATUS_OK] * 4


def test_fast_and_reference_dynamics_agree(table, start, batch4):
    """The default simulator (``dynamics="fast"``, :mod:`ctjax.fast`) runs the same model as
    the paper's formulation as written (``"reference"``): the same rows to round-off."""
    P, x0, U, one = batch4
    p0 = jax.tree.map(lambda a: a[0], P)
    ref = S.rollout(p0, x0[0], start[1], table[0], U[0], DT_COARSE[0], 8,
                    max_steps=MAX_STEPS, dynamics="reference")
    assert int(ref.status) == int(one[0].status) == S.STATUS_OK
    np.testing.assert_allclose(one[0].x, ref.x, rtol=0, atol=ROUNDOFF)
    np.testing.assert_allclose(one[0].xp, ref.xp, rtol=0, atol=ROUNDOFF)
    np.testing.assert_allclose(one[0].residual, ref.residual, rtol=0, atol=LOOP_TOL)
    with pytest.raises(ValueError, match=r"dynamics must be one of \('fast', 'reference'\)"):
        S.simulate(p0, table, dt=DT_COARSE[0], dynamics="quick")


def test_singularity_screen_equals_the_exact_test(params):
    """The simulators flag ``cond(J_p) >= cond_max`` through a cheap upper bound and an SVD
    only where the bound reaches the threshold: the same verdict as the SVD alone, for
    thresholds between every pair of states (both branches: screened out, and exact)."""
    home = ctjax.home_configuration(params, 0.35)[:18]
    b_edge = float(params.r_o + params.l_d)
    xa = [[0.1, -0.1, 0.05, 0.34, 0.36, 0.38], [0, 0, 0, 0.35, 0.35, 0.35],
          [0.0, 0.0, 0.0] + [b_edge - 5e-3] * 3,
          [0.0, 0.0, 0.0] + [b_edge - 2e-4] * 3]
    sols = [ctjax.forward_kinematics(params, jnp.asarray(a), home) for a in xa]
    assert all(bool(sol.converged) for sol in sols)
    Q = jnp.stack([sol.q for sol in sols])
    exact = np.array([float(ctjax.fast.singularity_measure(params, q)) for q in Q])
    cuts = np.sqrt(np.sort(exact)[1:] * np.sort(exact)[:-1])  # between consecutive states
    screen = jax.jit(lambda Q_, c: SC.singular(params, backend("fast"), Q_, c))
    J = np.stack([np.asarray(ctjax.fast.passive_constraint_jacobian(params, q)) for q in Q])
    np.testing.assert_allclose(SC.inverse_frobenius(jnp.asarray(J)),
                               np.linalg.norm(np.linalg.inv(J), axis=(1, 2)), rtol=INV_RTOL)
    for cond_max in [*cuts, S.SINGULAR_COND, 0.5 * exact.min()]:
        assert np.asarray(screen(Q, cond_max)).tolist() == (exact >= cond_max).tolist(), (
            cond_max, exact)


def test_singular_member_does_not_spoil_the_batch(params, table, start, batch4):
    """Rails pushed outwards at 300 N stretch the lower links flat (b → r_o + l_d):
    that trajectory stops; the other is bit-for-bit its solo run."""
    P, x0, U, one = batch4
    push = U[1].at[:, 3:].set(300.0)
    sub = jax.tree.map(lambda a: a[:2], P)
    res = S.simulate(sub, (table[0], jnp.stack([U[0], push])), x0=x0[:2], xp0=start[1],
                     dt=DT_COARSE[0], n_steps=8, max_steps=MAX_STEPS)
    status = np.asarray(res.status)
    assert status[0] == S.STATUS_OK
    np.testing.assert_allclose(res.x[0], one[0].x, rtol=0, atol=ROUNDOFF)
    assert status[1] in (S.STATUS_SINGULAR, S.STATUS_KINEMATICS, S.STATUS_NONFINITE)
    assert 0.0 <= float(res.t_stop[1]) < 8 * DT_COARSE[0]
    valid = np.asarray(res.valid[1])
    n_good = int(valid.sum())
    assert valid[:n_good].all() and not valid[n_good:].any()  # a prefix is kept
    assert np.isclose(float(res.t[n_good - 1]), float(res.t_stop[1]))
    assert np.isfinite(np.asarray(res.x[1])).all()   # frozen, not NaN
    solo = S.rollout(jax.tree.map(lambda a: a[1], P), x0[1], start[1],
                     table[0], push, DT_COARSE[0], 8, max_steps=MAX_STEPS)
    np.testing.assert_allclose(res.x[1][:n_good], solo.x[:n_good], rtol=0, atol=ROUNDOFF)
    assert int(solo.status) == status[1]
    # The stop is real: b has moved towards the stretched limit r_o + l_d = 0.57 m.
    assert float(jnp.max(res.x[1, n_good - 1, 3:6])) > 0.45


def test_sharded_equals_one_at_a_time(sharded_subprocess, batch4):
    proc, out = sharded_subprocess
    finish_script(proc)
    r = np.load(out)
    assert int(r["devices"]) == 4  # the result really is spread over 4 devices
    assert r["status"].tolist() == [S.STATUS_OK] * 4
    for i, one in enumerate(batch4[3]):
        np.testing.assert_allclose(r["x"][i], one.x, rtol=0, atol=ROUNDOFF)
    # fast.rk4_step_batch compiles under shard_map's checks and splitting rows changes nothing
    assert float(r["step_diff"]) <= ROUNDOFF
    # nor for the adaptive integrator: the same accepted steps and states on 4 devices as on 1
    assert bool(r["adaptive_steps"]) and float(r["adaptive_diff"]) <= ROUNDOFF
    # the screen returned (no deadlock), flagging all rows at cond_max = 10 (cond ≈ 20 at
    # home) and none at 1e5
    assert r["flags"].tolist() == [True, False] * 10


# -------------------------------------------------------------------- gradients
def test_gradients_match_finite_differences(params, table, start):
    n = 6

    def loss(p, x0, u, block=4):
        # block=4 < n: the gradient crosses jax.checkpoint block boundaries.
        res = S.rollout(p, x0, start[1], table[0], u, DT_COARSE[0], n, max_steps=MAX_STEPS,
                        block=block)
        xf = res.x[n]
        return jnp.sum(xf[:6] ** 2) + 0.1 * jnp.sum(xf[6:] ** 2)

    g_p, g_x, g_u = jax.jit(jax.grad(loss, argnums=(0, 1, 2)))(params, start[0], table[1])
    f = lambda p, x0, u: loss(p, x0, u, block=32)  # the module's compiled rollout
    rng = np.random.default_rng(0)
    vx = jnp.asarray(rng.normal(size=12)) * 1e-3
    vu = jnp.asarray(rng.normal(size=table[1].shape))
    for analytic, plus, minus, h in [
        (g_x @ vx, (params, start[0] + vx * 1e-3, table[1]),
         (params, start[0] - vx * 1e-3, table[1]), 1e-3),
        (jnp.sum(g_u * vu), (params, start[0], table[1] + 1e-4 * vu),
         (params, start[0], table[1] - 1e-4 * vu), 1e-4),
        (g_p.m_Q, (params.replace(m_Q=1.63 + 1e-5), start[0], table[1]),
         (params.replace(m_Q=1.63 - 1e-5), start[0], table[1]), 1e-5),
    ]:
        fd = (f(*plus) - f(*minus)) / (2 * h)
        assert abs(float(analytic) - float(fd)) <= FD_RTOL * abs(float(fd)) + 1e-12, (
            float(analytic), float(fd))


# ----------------------------------------------------------------------- command
def _write_efforts(path, t, u):
    names = ("T1", "T2", "T3", "F1", "F2", "F3")
    ctjax.io.write_table(path, {"t": np.asarray(t), **{n: np.asarray(u)[:, i]
                                                        for i, n in enumerate(names)}})


def test_cli_simulate_writes_states_and_status(tmp_path, params, table, start, capsys):
    e = tmp_path / "E.csv"
    _write_efforts(e, *table)
    s0 = tmp_path / "S0.json"
    names = ("beta1", "beta2", "beta3", "b1", "b2", "b3",
             "dbeta1", "dbeta2", "dbeta3", "db1", "db2", "db3")
    s0.write_text(json.dumps(dict(zip(names, np.asarray(start[0]).tolist(), strict=True))))
    out = tmp_path / "S.csv"
    rc = cli_main(["simulate", "--efforts", str(e), "--initial", str(s0), "--dt", str(DT_REF),
                   "--output", str(out)])
    assert rc == 0
    data = ctjax.io.read_table(out, ["t", *names, *ctjax.PASSIVE_NAMES])
    header = out.read_text().splitlines()[0].split(",")
    assert header[0] == "t" and header[-1] == "status"
    assert set(out.read_text().splitlines()[1].split(",")[-1:]) == {"ok"}
    ref, n_ref = _run(params, *start, table, DT_REF)
    assert len(data["t"]) == n_ref + 1
    np.testing.assert_allclose(data["b2"], ref.x[: n_ref + 1, 4], rtol=0, atol=1e-15)
    np.testing.assert_allclose(data["ad3"], ref.xp[: n_ref + 1, 17], rtol=0, atol=1e-15)

    # A failing run keeps its rows up to the failure, names the reason, exits 1.
    push = np.asarray(table[1]).copy()
    push[:, 3:] = 300.0
    _write_efforts(e, table[0], push)
    rc = cli_main(["simulate", "--efforts", str(e), "--initial", str(s0), "--dt", str(DT_REF),
                   "--output", str(out)])
    assert rc == 1
    lines = out.read_text().splitlines()
    last = lines[-1].split(",")[-1]
    assert last in ("singular", "kinematics_not_converged", "non_finite")
    assert all(line.split(",")[-1] == "ok" for line in lines[1:-1])
    assert 2 < len(lines) - 1 < n_ref + 1
    assert "stopped at t =" in capsys.readouterr().err


def test_cli_simulate_bad_input_leaves_no_file(tmp_path, capsys):
    e = tmp_path / "E.csv"
    e.write_text("t,T1,T2,T3,F1,F2\n0,0,0,0,0,0\n1,0,0,0,0,0\n")
    out = tmp_path / "S.csv"
    assert cli_main(["simulate", "--efforts", str(e), "--output", str(out)]) == 2
    assert "F3" in capsys.readouterr().err and not out.exists()
    e.write_text("t,T1,T2,T3,F1,F2,F3\n0,0,0,0,0,0,0\n1,0,0,0,0,0,0\n")
    s0 = tmp_path / "S0.json"
    s0.write_text('{"b1": 0.35, "bogus": 1}')
    assert cli_main(["simulate", "--efforts", str(e), "--initial", str(s0),
                     "--output", str(out)]) == 2
    assert "bogus" in capsys.readouterr().err and not out.exists()
    assert cli_main(["simulate", "--efforts", str(e), "--dt", "-1", "--output", str(out)]) == 2
    assert not out.exists()
