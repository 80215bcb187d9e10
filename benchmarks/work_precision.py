"""Work-precision of ctjax against MuJoCo: accuracy per CPU-second, as ODE solvers are compared.

Usage::

    PYTHONPATH=. python benchmarks/work_precision.py [--batch 1024] [--json F] [--figure F] [--quick]

The problem: 1 s of the paper's closed-loop Eq. 42 tracking run (Fig. 9–12): the virtual-work
feed-forward (Eq. 40) of the paper's robot along Eq. 42 plus PD feedback on the actuators with
:func:`ctjax.simulation.paper_pd_gains` (``omega`` = 30 rad/s, ``zeta`` = 1), applied to a batch of
robots that differ from the design: the MJCF's robot (:func:`ctjax.bridges.mujoco_bridge.adjusted_params`,
the inertias MuJoCo accepts, so that every engine integrates the same equations) with the payload
mass ``m_Q`` drawn in 0.5–1 times the paper's and the initial actuator positions off the path
(seeded).  Heavier payloads sag out of the workspace where Eq. 42 stretches ``b3`` to its maximum
(t = π/4 s): of 16 drawn in 0.5–1.5 times, the 9 from 1.8 kg up left it there, those up to
1.7 kg did not (ctjax's adaptive runs, every tolerance from 1e-6 to 1e-12).  The feed-forward
is a cubic spline through the virtual-work efforts every millisecond (smooth, so that no
integrator meets a kink; its distance from the virtual-work efforts is reported), the same
function for every engine.

The error of a run is the largest difference, over the samples every 10 ms (the end included)
and over the first ``error_rows`` trajectories, of the actuator positions ``Xa`` (rad, m) and the
platform position ``(xQ, yQ, zQ)`` (m) from a reference computed on those rows: ctjax's adaptive
Dormand–Prince 5(4) (:func:`ctjax.rollout_adaptive`) at a tight tolerance, confirmed on a few
trajectories by Pinocchio (``constraintDynamics`` on the bridge model, 24 coordinates, fixed-step
RK4; its own step-doubling difference reported too).  The error at the end alone is reported
beside it.

The cost is wall time per trajectory of the whole batch with every core busy, compile excluded
(reported apart): ctjax over one CPU device per core (``ctjax.simulate`` with batched ``Params``
and ``mesh=``; the adaptive integrator's batch form under ``shard_map``), MuJoCo by
``mujoco.rollout`` with one thread per core and one ``MjModel`` per trajectory.

Points: ctjax fixed-step RK4 at several steps, ctjax's adaptive integrator at several tolerances;
MuJoCo (the MJCF export of :mod:`ctjax.bridges.mujoco_bridge`, the PD as the actuators' affine bias
``-Kp q - Kd q̇``, evaluated at every integrator stage, and the feed-forward plus ``Kp Xa_d + Kd
Ẋa_d`` as controls held over each step, sampled at its midpoint) with RK4 and implicitfast
at several steps, with the loop closures' ``solref``/``solimp`` chosen by a scan on a few
trajectories (MuJoCo's loop closures are soft equality constraints).

``min_advantage``: over the error levels from 1e-3 down to 1e-8 that both reach, the smallest ratio
of MuJoCo's cost to ctjax's at equal error, each interpolated on its log-log Pareto front
(:func:`min_cost_ratio`).  Levels MuJoCo cannot reach at all are listed.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import sys
import time
import warnings
from pathlib import Path
from typing import NamedTuple

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import ctjax  # noqa: E402
from ctjax.runtime import backend_started  # noqa: E402

FIGURE = Path(__file__).with_name("work_precision.png")
LEVELS = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8)  # the error levels min_advantage spans
OMEGA, ZETA = 30.0, 1.0  # the Fig. 9-12 pipeline's PD loop (ctjax.paper.paper_forward_check)
FF_DT = 1e-3  # s: knots of the feed-forward spline
INIT_SPREAD = (0.01, 0.002)  # std of the initial beta (rad) and b (m) offsets: sweep_mass.py's, on all six
MASS_RANGE = (0.5, 1.0)  # m_Q drawn uniformly in this range times the paper's (see make_problem)
DIVERGED = 1.0  # rad or m: an error this large is a run that diverged (left out of the figure)
ATOL_OVER_RTOL = 1e-2  # the adaptive integrator's atol for a given rtol (states of order 0.1-1)


# ------------------------------------------------------------------ problem
class Problem(NamedTuple):
    """The batch: ``params`` the MJCF's robot (adjusted inertias, the paper's m_Q), ``m_Q`` (B,)
    kg; ``x0`` (B, 12) initial ``[Xa, Ẋa]``; ``q0``, ``qd0`` (B, 24) the closed configuration and
    rates there (ctjax order); ``Kp``, ``Kd`` (6,) the PD gains; ``ff = (h, c)``: the feed-forward
    spline, knots every ``h`` s from 0, coefficients ``c`` (4, K, 6) (highest power first);
    ``horizon`` and ``sample_dt`` (s); ``ff_error``: the spline's largest distance from the
    virtual-work efforts at the knots' midpoints, relative to each effort's peak."""

    params: ctjax.Params
    m_Q: np.ndarray
    x0: np.ndarray
    q0: np.ndarray
    qd0: np.ndarray
    Kp: np.ndarray
    Kd: np.ndarray
    ff: tuple
    horizon: float
    sample_dt: float
    ff_error: float

    @property
    def batch(self) -> int:
        return len(self.m_Q)

    @property
    def n_samples(self) -> int:
        return int(round(self.horizon / self.sample_dt)) + 1


def make_problem(batch: int, seed: int = 0, horizon: float = 1.0, sample_dt: float = 0.01) -> Problem:
    """The seeded batch of :class:`Problem` (module docstring)."""
    from scipy.interpolate import CubicSpline

    from ctjax import fast
    from ctjax.bridges import mujoco_bridge as mjb
    from ctjax.trajectories import PATHS, sample

    paper = ctjax.Params.paper()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ctjax.ParamsWarning)
        params = mjb.adjusted_params(paper)
        n = int(round(horizon / FF_DT))
        t = np.linspace(0.0, n * FF_DT, 2 * n + 1)  # knots and their midpoints
        s = sample("eq42", t)
        idr = ctjax.inverse_dynamics_path(paper, s.xa, s.xad, s.xadd)
    if not bool(np.all(idr.converged)):
        raise RuntimeError("Eq. 42 does not assemble")
    u = np.asarray(idr.efforts)
    spline = CubicSpline(t[::2], u[::2], axis=0, bc_type="not-a-knot")
    ff_error = float(np.max(np.abs(spline(t[1::2]) - u[1::2]) / np.abs(u).max(0)))
    ff = (FF_DT, np.asarray(spline.c))
    Kp, Kd = ctjax.simulation.paper_pd_gains(paper, OMEGA, ZETA)

    rng = np.random.default_rng(seed)
    m_Q = float(paper.m_Q) * rng.uniform(*MASS_RANGE, batch)
    path0 = np.asarray(PATHS["eq42"](jnp.float64(0.0)))
    s0 = sample("eq42", jnp.zeros(1))
    xa = path0 + np.concatenate([rng.normal(0, INIT_SPREAD[0], (batch, 3)),
                                 rng.normal(0, INIT_SPREAD[1], (batch, 3))], 1)
    xad = np.tile(np.asarray(s0.xad[0]), (batch, 1))
    home = np.asarray(ctjax.home_configuration(params, float(np.mean(path0[3:])))[:18])
    sol = jax.jit(fast.forward_kinematics_batch)(params, jnp.asarray(xa), jnp.tile(home, (batch, 1)))
    if not bool(np.all(sol.converged)):
        raise RuntimeError("an initial state does not assemble")
    q0 = np.asarray(sol.q)
    # one row per call (lax.map), not vmap: vmapped reference solves are batched LAPACK calls,
    # which can hang in this multi-device process (docs/known-issues.md)
    qd0 = np.asarray(jax.jit(lambda q, v: jax.lax.map(lambda r: ctjax.null_space(params, r[0]) @ r[1], (q, v)))(
        sol.q, jnp.asarray(xad)))
    return Problem(params, m_Q, np.concatenate([xa, xad], 1), q0, qd0, np.asarray(Kp), np.asarray(Kd),
                   ff, horizon, sample_dt, ff_error)


def feedforward(t, ff):
    """The feed-forward spline at times ``t`` (s, scalar or (T,)): efforts (6,) or (T, 6)
    (N m, N); JAX inside a trace, NumPy on NumPy inputs."""
    h, c = ff
    xp = jnp if isinstance(t, jax.Array) or isinstance(c, jax.Array) else np
    i = xp.clip(xp.floor(t / h).astype(int), 0, c.shape[1] - 1)
    s = (t - i * h)[..., None]
    ci = c[:, i]
    return ((ci[0] * s + ci[1]) * s + ci[2]) * s + ci[3]


def tracking_law(t, x, args):
    """Feed-forward plus PD along Eq. 42: ``ff(t) + Kp (Xa_d − Xa) + Kd (Ẋa_d − Ẋa)`` (6,);
    ``args = (Kp, Kd, ff)``.  A module-level function, so jit reuses its compilations."""
    from ctjax.trajectories import PATHS

    Kp, Kd, ff = args
    return feedforward(t, ff) + ctjax.pd_feedback(PATHS["eq42"])(t, x, (Kp, Kd))


def desired(t):
    """``(Xa_d, Ẋa_d)`` (T, 6) each along Eq. 42 at times ``t`` (T,), NumPy."""
    from ctjax.trajectories import sample

    s = sample("eq42", jnp.asarray(t))
    return np.asarray(s.xa), np.asarray(s.xad)


def batch_params(problem: Problem) -> ctjax.Params:
    """The batch's robots as stacked ``Params`` (leading axis B, :func:`ctjax.stack_params`)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ctjax.ParamsWarning)
        return ctjax.stack_params([problem.params.replace(m_Q=float(m)) for m in problem.m_Q])


def samples_of(x, xp, every: int) -> np.ndarray:
    """``[Xa, xQ, yQ, zQ]`` (B, S, 9) from states (B, T, 12) and passive coordinates (B, T, 18)
    at every ``every``-th row."""
    x, xp = np.asarray(x)[:, ::every], np.asarray(xp)[:, ::every]
    return np.concatenate([x[..., :6], xp[..., :3]], -1)


def errors(samples: np.ndarray, ref: np.ndarray) -> tuple[float, float]:
    """``(max over the batch and the samples, max over the batch at the end)`` of
    ``|samples − ref|`` (B, S, 9), rad or m; non-finite samples count as infinite."""
    d = np.abs(samples - ref)
    d = np.where(np.isfinite(d), d, np.inf)
    return float(d.max()), float(d[:, -1].max())


# ------------------------------------------------------------------ ctjax
def _mesh():
    from jax.sharding import Mesh

    devs = jax.devices()
    return Mesh(np.array(devs), ("batch",)) if len(devs) > 1 else None


# Both ctjax integrators run with cond_max=None, no singularity screen (MuJoCo has none; the
# batch stays far from singular, and every step's kinematics is still checked).
def ctjax_fixed(problem: Problem, dt: float, pb=None) -> dict:
    """ctjax RK4 at step ``dt`` (s) over all CPU devices (``ctjax.simulate`` with batched
    ``Params``): ``{samples, seconds, ok}``, seconds the call's wall time (the first call at a
    ``dt`` and a chunk size compiles)."""
    pb = batch_params(problem) if pb is None else pb
    n = int(round(problem.horizon / dt))
    every = int(round(problem.sample_dt / dt))
    if abs(n * dt - problem.horizon) > 1e-12 or abs(every * dt - problem.sample_dt) > 1e-12:
        raise ValueError(f"dt = {dt} does not divide the horizon and the sample interval")
    table = (jnp.array([0.0, problem.horizon]), jnp.zeros((2, 6)))
    t0 = time.perf_counter()
    res = ctjax.simulate(pb, table, dt=dt, n_steps=n, x0=jnp.asarray(problem.x0),
                         xp0=jnp.asarray(problem.q0[:, :18]), feedback=tracking_law,
                         feedback_args=_law_args(problem), mesh=_mesh(), cond_max=None)
    jax.block_until_ready(res.x)
    seconds = time.perf_counter() - t0
    return {"samples": samples_of(res.x, res.xp, every), "seconds": seconds,
            "ok": int(np.sum(np.asarray(res.ok)))}


def ctjax_fixed_compiled(problem: Problem, dt: float, pb=None) -> tuple[dict, float]:
    """:func:`ctjax_fixed` after a first call on one chunk of the batch (the rows
    ``ctjax.simulate`` runs per call, the same program): ``(result, compile s)``, the compile
    being the first call's time less its share of the timed run."""
    from ctjax.simulation import ROWS_PER_CALL
    from ctjax.simulation.batch import default_chunk

    chunk = default_chunk(problem.batch, len(jax.devices()), ROWS_PER_CALL)
    chunk = -(-chunk // len(jax.devices())) * len(jax.devices())
    part = subset(problem, min(chunk, problem.batch))
    first = ctjax_fixed(part, dt, jax.tree.map(lambda a: a[:part.batch], pb) if pb is not None else None)
    r = ctjax_fixed(problem, dt, pb)
    return r, max(first["seconds"] - r["seconds"] * part.batch / problem.batch, 0.0)


def _law_args(problem: Problem):
    return (jnp.asarray(problem.Kp), jnp.asarray(problem.Kd), tuple(jnp.asarray(a) for a in problem.ff))


def _adaptive_fn(n_devices: int):
    """The batched adaptive rollout ``(params (B), x0, xp0, t_out, args, rtol, atol) -> result``,
    all rows in one loop (:func:`ctjax.simulation.adaptive.rollout_adaptive_rows`, each row
    with its own step), rows split over the devices (``shard_map``)."""
    from jax.sharding import PartitionSpec as P

    from ctjax.simulation.adaptive import rollout_adaptive_rows

    table_t, table_u = jnp.array([0.0, 1.0]), jnp.zeros((2, 6))

    def rows(pb, x0, xp0, t_out, args, rtol, atol):
        return rollout_adaptive_rows(pb, x0, xp0, table_t, (table_u, args), (None, None), t_out,
                                     rtol, atol, feedback=tracking_law, max_steps=1_000_000,
                                     cond_max=None, params_axis=0)

    if n_devices == 1:
        return jax.jit(rows)
    mesh = _mesh()
    spec = P("batch")
    out_specs = ctjax.SimulationResult(P(), spec, spec, spec, spec, spec, spec, spec)
    return jax.jit(jax.shard_map(rows, mesh=mesh, in_specs=(spec, spec, spec, P(), P(), P(), P()),
                                 out_specs=out_specs, check_vma=False))


class Adaptive(NamedTuple):
    """The adaptive rollout compiled for one batch: ``call(rtol, atol)`` and its compile time (s)."""

    call: object
    compile_s: float


def compile_adaptive(problem: Problem, pb=None) -> Adaptive:
    """:func:`_adaptive_fn` compiled ahead of time for ``problem``'s batch (padded to a multiple
    of the devices by repeating the last row; the padding is cut from the results)."""
    pb = batch_params(problem) if pb is None else pb
    B, nd = problem.batch, len(jax.devices())
    pad = (-B) % nd

    def padded(a):
        a = jnp.asarray(a)
        return jnp.concatenate([a, jnp.repeat(a[-1:], pad, 0)]) if pad else a

    inputs = (jax.tree.map(padded, pb), padded(problem.x0), padded(problem.q0[:, :18]),
              jnp.linspace(0.0, problem.horizon, problem.n_samples), _law_args(problem))
    t0 = time.perf_counter()
    compiled = _adaptive_fn(nd).lower(*inputs, jnp.float64(1e-6), jnp.float64(1e-8)).compile()
    compile_s = time.perf_counter() - t0

    def call(rtol, atol):
        t0 = time.perf_counter()
        res = compiled(*inputs, jnp.float64(rtol), jnp.float64(atol))
        jax.block_until_ready(res.x)
        seconds = time.perf_counter() - t0
        return {"samples": samples_of(res.x[:B], res.xp[:B], 1), "seconds": seconds,
                "steps": int(np.max(np.asarray(res.n_steps[:B]))),
                "ok": int(np.sum(np.asarray(res.ok[:B])))}

    return Adaptive(call, compile_s)


def subset(problem: Problem, n: int) -> Problem:
    """The first ``n`` trajectories of ``problem``."""
    return problem._replace(m_Q=problem.m_Q[:n], x0=problem.x0[:n], q0=problem.q0[:n], qd0=problem.qd0[:n])


# ------------------------------------------------------------------ Pinocchio
def pinocchio_rk4(problem: Problem, row: int, dt: float) -> np.ndarray:
    """Trajectory ``row`` by Pinocchio's ``constraintDynamics`` (24 coordinates, the six closures'
    KKT system) and fixed-step RK4 at ``dt``, the law evaluated at every stage: samples (S, 9)."""
    import pinocchio as pin

    from ctjax.bridges import pinocchio_bridge as pnb

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ctjax.ParamsWarning)
        robot = pnb.build_model(problem.params.replace(m_Q=float(problem.m_Q[row])))
    m, d = robot.model, robot.data
    cms, cds = robot.constraint_models, robot.constraint_datas
    pin.initConstraintDynamics(m, d, cms, cds)
    prox = pin.ProximalSettings(1e-14, 0.0, 1)
    n = int(round(problem.horizon / dt))
    every = int(round(problem.sample_dt / dt))
    t_stage = np.arange(2 * n + 1) * (dt / 2)
    xa_d, xad_d = desired(t_stage)
    u_ff = feedforward(t_stage, problem.ff)
    act = robot.inv_perm[18:]  # Pinocchio indices of ctjax's actuated coordinates
    Kp, Kd = problem.Kp, problem.Kd
    tau = np.zeros(24)

    def deriv(q, v, k):  # k: index of the stage time in t_stage
        u = u_ff[k] + Kp * (xa_d[k] - q[act]) + Kd * (xad_d[k] - v[act])
        tau[act] = u
        return v.copy(), pin.constraintDynamics(m, d, q, v, tau, cms, cds, prox).copy()

    q = pnb.to_pinocchio_q(robot, problem.q0[row])
    v = pnb.to_pinocchio_q(robot, problem.qd0[row])
    out = [np.concatenate([q[act], q[robot.inv_perm[:3]]])]
    for k in range(n):
        k1q, k1v = deriv(q, v, 2 * k)
        k2q, k2v = deriv(q + 0.5 * dt * k1q, v + 0.5 * dt * k1v, 2 * k + 1)
        k3q, k3v = deriv(q + 0.5 * dt * k2q, v + 0.5 * dt * k2v, 2 * k + 1)
        k4q, k4v = deriv(q + dt * k3q, v + dt * k3v, 2 * k + 2)
        q = q + dt / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
        v = v + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        if (k + 1) % every == 0:
            out.append(np.concatenate([q[act], q[robot.inv_perm[:3]]]))
    return np.array(out)


# ------------------------------------------------------------------ MuJoCo
class MujocoSetting(NamedTuple):
    """A MuJoCo configuration: ``integrator`` name, the closures' ``solref`` as a multiple of the
    step (``timeconst = ref_steps * dt``, damping ratio 1) and ``solimp``'s ``d`` (dmin = dmax)."""

    integrator: str
    ref_steps: float
    imp: float

    @property
    def label(self) -> str:
        return f"MuJoCo {self.integrator} (solref {self.ref_steps:g} dt, solimp {self.imp:g})"


def mujoco_models(problem: Problem, setting: MujocoSetting, dt: float):
    """One ``MjModel`` per trajectory (its ``m_Q``), the PD as the motors' affine bias."""
    import mujoco

    from ctjax.bridges import mujoco_bridge as mjb

    m0 = mjb.load_model(problem.params, timestep=dt, integrator=setting.integrator,
                        solref=(setting.ref_steps * dt, 1.0),
                        solimp=(setting.imp, setting.imp, 0.001, 0.5, 2.0))
    if setting.ref_steps < 2:  # MuJoCo raises timeconst to 2 dt unless refsafe is off
        m0.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_REFSAFE)
    m0.actuator_biastype[:] = int(mujoco.mjtBias.mjBIAS_AFFINE)
    m0.actuator_biasprm[:, :3] = np.stack([np.zeros(6), -problem.Kp, -problem.Kd], 1)
    q_body = m0.body("Q").id
    d = mujoco.MjData(m0)
    models = []
    for mq in problem.m_Q:
        mi = copy.copy(m0)
        mi.body_mass[q_body] = mq
        mujoco.mj_setConst(mi, d)
        models.append(mi)
    return models


def mujoco_run(problem: Problem, models, dt: float, max_state_mb: float = 64.0) -> dict:
    """``mujoco.rollout`` of the batch with one thread per core, in calls of whole sample
    intervals holding at most ``max_state_mb`` of states: ``{samples, seconds, closure}``."""
    import mujoco
    from mujoco import rollout as mj_rollout

    from ctjax.bridges import mujoco_bridge as mjb

    m0 = models[0]
    n = int(round(problem.horizon / dt))
    every = int(round(problem.sample_dt / dt))
    B = problem.batch
    nthread = os.cpu_count() or 1
    datas = [mujoco.MjData(m0) for _ in range(nthread)]
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    nstate = mujoco.mj_stateSize(m0, spec)
    iq = 1  # the state starts with the time, then qpos
    d = datas[0]
    state = np.empty((B, nstate))
    for i in range(B):
        d.time = 0.0
        d.qpos[:] = mjb.to_mujoco_qpos(m0, problem.q0[i])
        d.qvel[:] = mjb.to_mujoco_qpos(m0, problem.qd0[i])
        mujoco.mj_getState(m0, d, state[i], spec)
    t_mid = (np.arange(n) + 0.5) * dt
    xa_d, xad_d = desired(t_mid)
    u_ff = feedforward(t_mid, problem.ff)
    ctrl = (u_ff + problem.Kp * xa_d + problem.Kd * xad_d)[None]  # (1, n, 6), held over each step
    idx = mjb._qpos_index(m0)
    pick = np.concatenate([idx[18:], idx[:3]]) + iq
    per_call = max(every, int(max_state_mb * 2**20 / (8 * nstate * B)) // every * every)
    mj_rollout.rollout(models, datas, state, ctrl[:, :1], persistent_pool=True)  # thread pool
    out = [state[:, pick]]
    seconds = 0.0
    k = 0
    while k < n:
        m = min(per_call, n - k)
        t0 = time.perf_counter()
        st, _ = mj_rollout.rollout(models, datas, state, ctrl[:, k:k + m], persistent_pool=True)
        seconds += time.perf_counter() - t0
        out.append(st[:, every - 1::every][..., pick])
        state = st[:, -1]
        k += m
    samples = np.concatenate([out[0][:, None]] + out[1:], 1)
    return {"samples": samples, "seconds": seconds}


# ------------------------------------------------------------------ interpolation
def pareto_front(points) -> np.ndarray:
    """The points ``[[error, cost], ...]`` no other point beats in both, sorted by cost (error
    then falls strictly); non-finite or non-positive errors and diverged runs (error at least
    :data:`DIVERGED`) are left out.  (N, 2)."""
    p = np.array([q for q in points if 0 < q[0] < DIVERGED and np.isfinite(q[1])], float)
    if p.size == 0:
        return np.zeros((0, 2))
    p = p[np.lexsort((p[:, 0], p[:, 1]))]
    front, best = [], np.inf
    for e, c in p:
        if e < best:
            front.append((e, c))
            best = e
    return np.array(front)


def cost_at(front: np.ndarray, error, hold_above: bool = False) -> np.ndarray:
    """Cost of reaching ``error`` on a Pareto front (:func:`pareto_front`), linear in log-log
    between its points; NaN below its smallest error, and above its largest too unless
    ``hold_above`` (then the cheapest point's cost: it reaches those errors already)."""
    le, lc = np.log(front[::-1, 0]), np.log(front[::-1, 1])  # errors increasing
    x = np.log(np.asarray(error, float))
    inside = (x >= le[0] - 1e-12) & ((x <= le[-1] + 1e-12) | hold_above)
    return np.where(inside, np.exp(np.interp(x, le, lc)), np.nan)


def min_cost_ratio(fast_points, slow_points, lo: float = LEVELS[-1], hi: float = LEVELS[0]) -> dict:
    """The smallest ``cost_slow / cost_fast`` at equal error over the errors in ``[lo, hi]`` that
    both reach, each cost linear in log-log between the points of its Pareto front.

    The slow method counts only within the errors its front spans; the fast one also above its
    cheapest point's error, at that point's cost (:func:`cost_at` ``hold_above``: an upper bound
    of its cost there, so the ratio is a lower bound).  Both log-costs are then piecewise linear
    in log-error, so their difference is, and its minimum lies at a breakpoint of either front or
    an end of the common range: those are the candidates.

    Returns ``{"ratio", "at_error", "range": [low, high]}``, ``None`` each where the fronts share
    no error in ``[lo, hi]``."""
    fa, fb = pareto_front(fast_points), pareto_front(slow_points)
    none = {"ratio": None, "at_error": None, "range": None}
    if len(fa) == 0 or len(fb) == 0:
        return none
    low = max(lo, fa[:, 0].min(), fb[:, 0].min())
    high = min(hi, fb[:, 0].max())
    if low > high:
        return none
    cand = np.concatenate([[low, high], fa[:, 0], fb[:, 0]])
    cand = cand[(cand >= low) & (cand <= high)]
    r = cost_at(fb, cand) / cost_at(fa, cand, hold_above=True)
    k = int(np.nanargmin(r))
    return {"ratio": float(r[k]), "at_error": float(cand[k]), "range": [float(low), float(high)]}


def unreachable(points, levels=LEVELS) -> list:
    """The levels below every error of ``points`` (no point reaches them)."""
    best = min((p[0] for p in points if np.isfinite(p[0])), default=np.inf)
    return [lv for lv in levels if lv < best]


# ------------------------------------------------------------------ the run
CONFIGS = {
    "full": {"batch": 1024, "error_rows": 64, "rk4_dt_ms": [5, 2, 1], "rtols": [1e-3, 1e-5, 1e-7],
             "ref_rtol": 1e-11, "ref_atol": 1e-11,
             "mujoco": {"RK4": [10, 5, 2, 1, 0.5], "implicitfast": [2, 1, 0.5]},
             "scan_batch": 16, "scan_dt_ms": [1], "pin_rows": 3, "pin_dt_ms": 0.1},
    "quick": {"batch": 16, "error_rows": 8, "rk4_dt_ms": [5, 2], "rtols": [1e-3, 1e-6], "ref_rtol": 1e-10,
              "ref_atol": 1e-10, "mujoco": {"RK4": [5, 1], "implicitfast": [2, 0.5]}, "scan_batch": 4,
              "scan_dt_ms": [1], "pin_rows": 1, "pin_dt_ms": 0.5},
}
SCAN = [(r, i) for r in (2.0, 1.0, 5.0) for i in (0.9999, 0.99)]  # (solref timeconst / dt, solimp d)


def _say(msg: str) -> None:
    print(f"[work-precision] {msg}", file=sys.stderr, flush=True)


def run(cfg: dict, seed: int = 0) -> dict:
    """Measure every point of ``cfg`` (:data:`CONFIGS`); the JSON's ``work_precision``,
    ``min_advantage`` and ``work_precision_info``.

    Every method runs the whole batch (its cost); errors are measured on the first
    ``error_rows`` trajectories, where the reference is computed."""
    t_start = time.perf_counter()
    problem = make_problem(cfg["batch"], seed)
    pb = batch_params(problem)
    E = min(cfg["error_rows"], problem.batch)
    info = {"batch": problem.batch, "error_rows": E, "horizon_s": problem.horizon,
            "sample_dt_s": problem.sample_dt, "seed": seed, "devices": len(jax.devices()),
            "threads_mujoco": os.cpu_count(), "m_Q_range_kg": [float(problem.m_Q.min()), float(problem.m_Q.max())],
            "feedforward_spline_rel_error": problem.ff_error, "compile_s": {}, "points": {},
            "load_average_start": os.getloadavg()}
    _say(f"batch {problem.batch}; feed-forward spline off the virtual-work efforts by {problem.ff_error:.1e} of peak")

    # the reference on the error rows, and its confirmation by Pinocchio
    small = subset(problem, E)
    ref_prog = compile_adaptive(small)
    info["compile_s"]["ctjax_adaptive_reference_rows"] = ref_prog.compile_s
    refr = ref_prog.call(cfg["ref_rtol"], cfg["ref_atol"])
    ref = refr["samples"]
    if refr["ok"] < E:
        raise RuntimeError(f"the reference failed on {E - refr['ok']} of {E} trajectories")
    info["reference"] = {
        "method": f"ctjax rollout_adaptive (Dormand-Prince 5(4)), rtol {cfg['ref_rtol']:g}, atol {cfg['ref_atol']:g}",
        "max_accepted_steps": refr["steps"], "seconds": refr["seconds"]}
    _say(f"reference: {refr['steps']} steps, {refr['seconds']:.1f} s for {E} trajectories")
    pin_rows = list(range(min(cfg["pin_rows"], E)))
    h = cfg["pin_dt_ms"] * 1e-3
    try:
        t0 = time.perf_counter()
        pin = {r: (pinocchio_rk4(problem, r, h), pinocchio_rk4(problem, r, 2 * h)) for r in pin_rows}
        conf = max(errors(pin[r][0][None], ref[r:r + 1])[0] for r in pin_rows)
        halving = max(errors(pin[r][0][None], pin[r][1][None])[0] for r in pin_rows)
        info["reference"].update({
            "confirmation": f"Pinocchio constraintDynamics + RK4 at {h * 1e3:g} ms on {len(pin_rows)} trajectories",
            "confirmation_max_diff": conf, "confirmation_step_doubling_diff": halving,
            "confirmation_s": time.perf_counter() - t0})
        _say(f"reference vs Pinocchio RK4 {h * 1e3:g} ms: {conf:.2e} (Pinocchio {2 * h * 1e3:g} vs {h * 1e3:g} ms: "
             f"{halving:.2e})")
    except ImportError as exc:
        info["reference"]["confirmation"] = f"unavailable: {exc}"

    def point(name, r, extra=None):
        e, e_end = errors(r["samples"][:E], ref)
        us = 1e6 * r["seconds"] / problem.batch
        info["points"][name] = {"error": e, "error_end": e_end, "us": us, **(extra or {})}
        _say(f"{name}: error {e:.2e} (end {e_end:.2e}), {us:.0f} µs/trajectory")
        return [e, us]

    wp = {}
    # ctjax RK4, a compilation per step
    pts = []
    for dt_ms in cfg["rk4_dt_ms"]:
        r, info["compile_s"][f"ctjax_rk4_{dt_ms:g}ms"] = ctjax_fixed_compiled(problem, dt_ms * 1e-3, pb)
        pts.append(point(f"ctjax RK4 {dt_ms:g} ms", r, {"ok": r["ok"]}))
    wp["ctjax RK4"] = pts
    # ctjax adaptive, on the whole batch
    prog = compile_adaptive(problem, pb)
    info["compile_s"]["ctjax_adaptive"] = prog.compile_s
    pts = []
    for rtol in cfg["rtols"]:
        r = prog.call(rtol, rtol * ATOL_OVER_RTOL)
        pts.append(point(f"ctjax adaptive rtol {rtol:g}", r, {"ok": r["ok"], "max_accepted_steps": r["steps"]}))
    wp["ctjax adaptive (DP5)"] = pts

    # MuJoCo: the closures' settings by a scan on a few trajectories, then the batch
    try:
        import mujoco

        info["mujoco_version"] = mujoco.__version__
    except ImportError as exc:
        info["mujoco"] = f"unavailable: {exc}"
        return _finish(wp, info, t_start)
    S = min(cfg["scan_batch"], E)
    scan_problem, scan_ref = subset(problem, S), ref[:S]
    info["mujoco_scan"] = {}
    for integ, dts_ms in cfg["mujoco"].items():
        best, best_e = None, np.inf
        for ref_steps, imp in SCAN:
            st = MujocoSetting(integ, ref_steps, imp)
            errs = [errors(mujoco_run(scan_problem, mujoco_models(scan_problem, st, d * 1e-3), d * 1e-3)["samples"],
                           scan_ref)[0] for d in cfg["scan_dt_ms"]]
            info["mujoco_scan"][st.label] = dict(zip([f"{d:g} ms" for d in cfg["scan_dt_ms"]], errs, strict=True))
            score = float(np.exp(np.mean(np.log(np.maximum(errs, 1e-300)))))
            _say(f"scan {st.label}: errors {', '.join(f'{x:.2e}' for x in errs)} ({S} trajectories)")
            if score < best_e:
                best, best_e = st, score
        wp[best.label] = [point(f"{best.label} {d:g} ms",
                                mujoco_run(problem, mujoco_models(problem, best, d * 1e-3), d * 1e-3))
                          for d in dts_ms]
    return _finish(wp, info, t_start)


def _finish(wp: dict, info: dict, t_start: float) -> dict:
    ours = [p for k, v in wp.items() if k.startswith("ctjax") for p in v]
    theirs = [p for k, v in wp.items() if k.startswith("MuJoCo") for p in v]
    adv = min_cost_ratio(ours, theirs) if theirs else {"ratio": None, "at_error": None, "range": None}
    info["min_advantage_at_error"] = adv["at_error"]
    info["common_error_range"] = adv["range"]
    info["mujoco_unreachable_levels"] = unreachable(theirs) if theirs else None
    info["ctjax_unreachable_levels"] = unreachable(ours)
    info["total_s"] = time.perf_counter() - t_start
    info["load_average_end"] = os.getloadavg()
    return {"work_precision": wp, "min_advantage": adv["ratio"], "work_precision_info": info}


# ------------------------------------------------------------------ figure
def figure(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 5.2), constrained_layout=True)
    markers = iter("osD^v<>p*")
    for name, pts in result["work_precision"].items():
        p = np.array([q for q in pts if q[0] < DIVERGED])
        lost = len(pts) - len(p)
        if p.size:
            ax.loglog(p[:, 1], p[:, 0], marker=next(markers), ls="-" if name.startswith("ctjax") else "--",
                      label=name + (f" ({lost} diverged, not shown)" if lost else ""))
    for lv in LEVELS:
        ax.axhline(lv, color="0.85", lw=0.6, zorder=0)
    info = result["work_precision_info"]
    adv = result["min_advantage"]
    title = f"Eq. 42 closed loop, 1 s, {info['batch']} trajectories (m_Q, initial state perturbed)"
    if adv is not None:
        title += f"\nMuJoCo / ctjax cost at equal error >= {adv:.3g}x over {info['common_error_range'][0]:.1e}" \
                 f"..{info['common_error_range'][1]:.1e}"
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("wall time per trajectory, all cores (µs)")
    ax.set_ylabel("max |error| of Xa and Q's position over the run (rad, m)")
    ax.legend(fontsize=7)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def table(result: dict) -> str:
    lines = ["| method | error | error at the end | µs / trajectory |", "|---|---|---|---|"]
    for name, p in result["work_precision_info"]["points"].items():
        lines.append(f"| {name} | {p['error']:.2e} | {p['error_end']:.2e} | {p['us']:.4g} |")
    return "\n".join(lines)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=None, help="trajectories (default 1024; 16 with --quick)")
    ap.add_argument("--quick", action="store_true", help="a small batch and two points per method")
    ap.add_argument("--json", metavar="FILE", help="write the numbers to FILE (JSON)")
    ap.add_argument("--figure", metavar="FILE", default=None,
                    help=f"the log-log figure (default {FIGURE.name} beside this script; 'none' for none)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1,
                    help="CPU devices for ctjax (default: one per core, as mujoco.rollout's threads)")
    ap.add_argument("--cache", action="store_true",
                    help="use ctjax's compilation cache (compile times then mean little)")
    args = ap.parse_args(argv)
    ctjax.configure(cache=args.cache)
    if not backend_started():
        jax.config.update("jax_num_cpu_devices", args.devices)
    cfg = dict(CONFIGS["quick" if args.quick else "full"])
    if args.batch is not None:
        cfg["batch"] = args.batch
    out = run(cfg, args.seed)
    print(table(out))
    print(f"\nmin_advantage {out['min_advantage']}; MuJoCo cannot reach "
          f"{out['work_precision_info']['mujoco_unreachable_levels']}")
    fig = None if args.figure == "none" else Path(args.figure) if args.figure else FIGURE
    if fig is not None:
        figure(out, fig)
    if args.json:
        from ctjax.io import atomic_path

        with atomic_path(args.json) as tmp:
            Path(tmp).write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
