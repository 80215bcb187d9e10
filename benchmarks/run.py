"""Speed of ctjax's fast path against MuJoCo, Pinocchio and CasADi, in one process.

Usage::

    PYTHONPATH=. python benchmarks/run.py [--quick] [--json FILE]

Measures, on this machine and in this run:

(a) reduced forward dynamics (accelerations from a closed state and efforts): one
    jitted call (``Params`` as an argument, and again with the robot fixed: closed
    over), and the time per evaluation inside batches of 64, 1024 and 4096;
(b) one RK4 step including the loop-closure projection (forward kinematics), batched;
(c) inverse dynamics, batched;
(d) reverse-mode gradient of a rollout loss (1000 RK4 steps under PD feedback about the
    first state, efforts holding it against gravity with a ripple; every step checked to
    stay in the workspace) as a ratio to the rollout itself, with XLA's peak temporary
    memory for both;
(e) the compile time of every jitted function;
(f) ``ctjax.simulate``, the batched simulator a user calls (status checks, frozen failures
    and all), per trajectory-step: on ``mujoco.rollout``'s batch over all devices, and its
    fast path against ``dynamics="reference"`` (the paper's formulation); full run only;
(g) work-precision against MuJoCo (``benchmarks/work_precision.py``: error per µs of a
    closed-loop Eq. 42 batch, keys ``work_precision``, ``min_advantage``,
    ``work_precision_info``); full run only, null otherwise;

and the peers: MuJoCo (``mj_forward``, ``mj_step`` with RK4, ``mujoco.rollout`` on
all cores), Pinocchio (``constraintDynamics`` on the bridge model) and the CasADi model
(its ``Function`` evaluated by CasADi's virtual machine), each "unavailable" when its
bridge or package is missing.  Every figure is the median of repeated timings after a
warm-up, with ``block_until_ready``.  Prints a markdown table and, with ``--json``,
writes the numbers (keys ``fd_eval_us``, ``rk4_step_us``, ``id_us``, ``simulate_us``,
``grad_over_forward``, ``compile_s``, ``compile_split_s`` (each compile's tracing, lowering and
XLA seconds), ``memory_mb``, ``machine`` (with the CPU's vector extensions), ...).

``--quick`` (about 40 s here) measures the forward dynamics (one call, batch 1024), the
RK4 step and the inverse dynamics at batch 1024, and the peers; it keeps every key, with
``null`` for what it skips: batches 64 and 4096, the single calls compiled ahead (the
robot's 27 leaves as arguments), with the robot fixed and of the RK4 step, and (d), the
rollout gradient, whose compile alone takes about 40 s.
``--tiny``: tiny sizes, every section (the rollout gradient included), peers still measured;
a check that every code path runs (the CI smoke test runs ``--quick --cache``).
``--cache``: compiled programs from and to ctjax's disk cache (``ctjax.configure``), so that a
second run skips XLA; its ``compile_s`` then time tracing and cache loads, not compiles.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from functools import partial
from pathlib import Path
from typing import NamedTuple

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.sharding import Mesh, NamedSharding, PartitionSpec  # noqa: E402

import ctjax  # noqa: E402
from ctjax import fast  # noqa: E402
from ctjax.runtime import backend_started  # noqa: E402

UNAVAILABLE = "unavailable"


# ------------------------------------------------------------------ timing
def _median_time(fn, repeats: int, inner: int = 1) -> float:
    """Median wall time (s) of ``inner`` calls of ``fn``, over ``repeats`` runs."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            out = fn()
        jax.block_until_ready(out)
        times.append((time.perf_counter() - t0) / inner)
    return statistics.median(times)


class CompileTime(NamedTuple):
    """Seconds of one compile: in all, and its tracing (Python), lowering and XLA's compile."""

    total: float
    trace: float
    lower: float
    xla: float


def _compile(fn, *args):
    """Jit, trace, lower and compile ``fn`` at ``args``; return ``(compiled, CompileTime)``."""
    t0 = time.perf_counter()
    traced = jax.jit(fn).trace(*args)
    t1 = time.perf_counter()
    lowered = traced.lower()
    t2 = time.perf_counter()
    compiled = lowered.compile()
    t3 = time.perf_counter()
    name = getattr(fn, "__name__", None) or getattr(getattr(fn, "func", None), "__name__", "?")
    print(f"[bench] compiled {name} in {t3 - t0:.1f} s (trace {t1 - t0:.1f}, lower {t2 - t1:.1f}, "
          f"xla {t3 - t2:.1f})", file=sys.stderr, flush=True)
    return compiled, CompileTime(t3 - t0, t1 - t0, t2 - t1, t3 - t2)


def _record_compiles(out, comp) -> None:
    """``comp`` (name → seconds or :class:`CompileTime`) into ``out["compile_s"]`` (totals)
    and ``out["compile_split_s"]`` (trace, lower, xla where split)."""
    for k, v in comp.items():
        out["compile_s"][k] = v.total if isinstance(v, CompileTime) else v
        if isinstance(v, CompileTime):
            out.setdefault("compile_split_s", {})[k] = {"trace": v.trace, "lower": v.lower, "xla": v.xla}


def _temp_mb(compiled) -> float | None:
    try:
        m = compiled.memory_analysis()
        return (m.temp_size_in_bytes + m.output_size_in_bytes + m.argument_size_in_bytes) / 2**20
    except Exception:  # noqa: BLE001  (not every backend reports it)
        return None


def _use_cpu_devices(n: int) -> None:
    """Ask JAX for ``n`` CPU devices; impossible once its backend has started (in-process
    callers, e.g. a test), in which case the batches stay on the devices there are."""
    if n < 1:
        raise SystemExit(f"--devices must be at least 1, got {n}")
    if not backend_started():
        jax.config.update("jax_num_cpu_devices", n)
    elif len(jax.devices()) != n:
        print(f"[bench] JAX already started with {len(jax.devices())} CPU device(s); using those",
              file=sys.stderr)


def _rows(fn, *arrays):
    """``fn`` (a function of row-batched arrays (B, ...) returning row-batched outputs) and
    ``arrays``, split over all CPU devices along B (when it divides).

    ctjax runs XLA with one intra-op thread (``ctjax.configure``: it avoids a jaxlib
    LAPACK deadlock), so a batch uses several cores only as several CPU devices.  Each
    device runs ``fn`` on its own rows (``shard_map``), so ctjax's in-graph chunking of
    large batches (``ctjax.fast.CHUNK``) acts per device; under plain sharding
    propagation the partitioner does not keep the chunk loop local."""
    devs = jax.devices()
    if len(devs) == 1 or arrays[0].shape[0] % len(devs):
        return fn, arrays
    mesh = Mesh(np.array(devs), ("batch",))
    sharding = NamedSharding(mesh, PartitionSpec("batch"))
    split = jax.shard_map(fn, mesh=mesh, in_specs=PartitionSpec("batch"),
                          out_specs=PartitionSpec("batch"))
    return split, tuple(jax.device_put(a, sharding) for a in arrays)


# ------------------------------------------------------------------ states
def _states(params, n: int, seed: int = 0):
    """``n`` closed configurations near the paper's workspace, rates and efforts."""
    rng = np.random.default_rng(seed)
    xa = np.concatenate([rng.uniform(-0.2, 0.2, (n, 3)), rng.uniform(0.32, 0.40, (n, 3))], 1)
    home = np.asarray(ctjax.home_configuration(params, 0.35)[:18])
    sol = jax.jit(fast.forward_kinematics_batch)(params, jnp.asarray(xa), jnp.tile(home, (n, 1)))
    if not bool(np.all(sol.converged)):
        raise RuntimeError("benchmark states did not assemble")
    xad = rng.normal(0.0, 0.3, (n, 6))
    eff = np.concatenate([rng.normal(0, 1.0, (n, 3)), rng.normal(0, 10.0, (n, 3))], 1)
    return sol.q, jnp.asarray(xad), jnp.asarray(eff)


def _n_states(cfg) -> int:
    """How many states a run draws (its largest batch); the first one depends on it."""
    return max(cfg["fd_batches"] + [cfg["rk4_batch"], cfg["id_batch"]])


# ----------------------------------------------------------------- ctjax
def bench_ctjax(params, cfg, out):
    fd_us, rk_us, id_us, comp, mem = {}, {}, {}, {}, {}
    Q, XAD, EFF = _states(params, _n_states(cfg))
    q, xad, eff = Q[0], XAD[0], EFF[0]

    # (a) forward dynamics.  A single call as a user writes it: the public function called
    # plainly, which passes the robot packed into two arrays; beside it the same program
    # compiled ahead of time and called with the Params' 27 leaves (their dispatch)
    t0 = time.perf_counter()
    jax.block_until_ready(fast.forward_dynamics(params, q, xad, eff))
    comp["fd_single"] = time.perf_counter() - t0
    fd_us["ctjax_single"] = 1e6 * _median_time(lambda: fast.forward_dynamics(params, q, xad, eff),
                                                cfg["repeats"], cfg["inner_single"])
    fd_us["ctjax_single_unpacked"] = None
    if cfg["extras"]:
        f1, comp["fd_single_unpacked"] = _compile(fast.forward_dynamics, params, q, xad, eff)
        fd_us["ctjax_single_unpacked"] = 1e6 * _median_time(lambda: f1(params, q, xad, eff),
                                                             cfg["repeats"], cfg["inner_single"])
    # the same call with the robot fixed (params closed over, constants of the program):
    # a traced Params is 27 arguments, which the dispatch checks on every call
    fd_us["ctjax_single_fixed_params"] = None
    if cfg["extras"]:
        f1c, comp["fd_single_fixed_params"] = _compile(
            lambda q_, v_, e_: fast.forward_dynamics(params, q_, v_, e_), q, xad, eff)
        fd_us["ctjax_single_fixed_params"] = 1e6 * _median_time(
            lambda: f1c(q, xad, eff), cfg["repeats"], cfg["inner_single"])
    for label in (64, 1024, 4096):
        key = f"ctjax_b{label}"
        B = _size(cfg, label)
        if B is None:
            fd_us[key] = None
            continue
        fn, (qb, vb, eb) = _rows(partial(fast.forward_dynamics_batch, params), Q[:B], XAD[:B], EFF[:B])
        fb, comp[f"fd_b{label}"] = _compile(fn, qb, vb, eb)
        fd_us[key] = 1e6 * _median_time(lambda fb=fb, a=(qb, vb, eb): fb(*a), cfg["repeats"]) / B
    # accuracy beside the speed: the fast path against the reference at one state
    ref = jax.jit(ctjax.forward_dynamics_virtual_work)(params, q, xad, eff)
    out["fd_max_abs_diff_vs_reference"] = float(jnp.max(jnp.abs(ref - fast.forward_dynamics(params, q, xad, eff))))

    # (b) one RK4 step with the loop-closure projection, batched
    B = cfg["rk4_batch"]
    X = jnp.concatenate([Q[:B, 18:], XAD[:B]], 1)
    XP = Q[:B, :18]
    dt = 1e-3
    fn, (xs, xps, us) = _rows(lambda x, xp, u: fast.rk4_step_batch(params, x, xp, u, u, dt),
                              X, XP, EFF[:B])
    st, comp[f"rk4_b{B}"] = _compile(fn, xs, xps, us)
    rk_us[f"ctjax_b{B}"] = 1e6 * _median_time(lambda: st(xs, xps, us), cfg["repeats"]) / B
    if B != 1024:
        rk_us["ctjax_b1024"] = None
    rk_us["ctjax_single"] = None
    if cfg["extras"]:
        st1, comp["rk4_single"] = _compile(
            lambda x, xp, u: fast.rk4_step(params, x, xp, u, u, dt), X[0], XP[0], EFF[0])
        rk_us["ctjax_single"] = 1e6 * _median_time(lambda: st1(X[0], XP[0], EFF[0]),
                                                   cfg["repeats"], cfg["inner_single"])

    # (c) inverse dynamics, batched (accelerations: reuse the efforts array as Ẍa)
    B = cfg["id_batch"]
    fn, (qb, vb, ab) = _rows(partial(fast.inverse_dynamics_batch, params), Q[:B], XAD[:B],
                             EFF[:B] * 0.1)
    idb, comp[f"id_b{B}"] = _compile(fn, qb, vb, ab)
    id_us[f"ctjax_b{B}"] = 1e6 * _median_time(lambda: idb(qb, vb, ab), cfg["repeats"]) / B

    # (d) gradient of a rollout loss / the rollout
    if cfg["gradient"]:
        _bench_gradient(params, cfg, X[0], XP[0], Q[0], dt, comp, mem, out)
    else:
        out["rollout"] = {"steps": None, "forward_s": None, "grad_s": None,
                          "valid_steps": None}
        out["grad_over_forward"] = None
        mem["rollout_forward"] = mem["rollout_grad"] = None
    out["fd_eval_us"].update(fd_us)
    out["rk4_step_us"].update(rk_us)
    out["id_us"].update(id_us)
    _record_compiles(out, comp)
    out["memory_mb"].update(mem)
    return Q, XAD, EFF


def _rollout_problem(params, T, x0, xp0, q0, dt):
    """The timed rollout of (d): ``(trajectory, U)``, ``trajectory(U) -> (states (T, 12),
    converged (T,))`` from ``x0`` (12,), ``xp0`` (18,) under the efforts table ``U`` (T, 6).

    The robot is open-loop unstable (it falls under gravity), so the rollout is closed-loop:
    the table holds it against gravity at ``q0`` (inverse dynamics at rest) with a 20 %
    ripple, plus PD feedback on the actuators (critically damped at 30 rad/s, gains from M̃
    there: ctjax.simulation.paper_pd_gains).  Every step must stay in the workspace
    (``tests/test_benchmark_smoke.py``): a trajectory that fails turns NaN, and NaN steps are
    cheap."""
    hold, _ = jax.jit(fast.inverse_dynamics)(params, q0, jnp.zeros(6), jnp.zeros(6))
    kp, kd = ctjax.simulation.paper_pd_gains(params, 30.0, 1.0, q=q0)
    t_tab = jnp.arange(T) * dt
    U = hold[None] * (1.0 + 0.2 * jnp.sin(2 * jnp.pi * t_tab / 0.5))[:, None]

    def trajectory(U):
        def step(carry, u_ff):
            x, xp = carry
            u = u_ff + kp * (x0[:6] - x[:6]) - kd * x[6:]
            xn, xpn, ok = fast.rk4_step(params, x, xp, u, u, dt)
            return (xn, xpn), (xn, ok)
        return jax.lax.scan(step, (x0, xp0), U)[1]

    return trajectory, U


def _valid_steps(xs, ok) -> int:
    """Steps before the first unconverged or non-finite one."""
    return int(np.sum(np.cumprod(np.asarray(ok) & np.all(np.isfinite(np.asarray(xs)), 1))))


def _bench_gradient(params, cfg, x0, xp0, q0, dt, comp, mem, out):
    """(d) gradient of a rollout loss (the sum of squared states of
    :func:`_rollout_problem`'s trajectory) over the rollout itself."""
    T = cfg["rollout_steps"]
    trajectory, U = _rollout_problem(params, T, x0, xp0, q0, dt)

    def rollout_and_states(U):
        xs, ok = trajectory(U)
        return jnp.sum(xs * xs), (xs, ok)

    def rollout(U):
        return rollout_and_states(U)[0]

    # the forward rollout is timed with its states as outputs (12 floats a step, for the
    # workspace check): one compile instead of two
    fwd, comp[f"rollout_{T}"] = _compile(rollout_and_states, U)
    _, (xs, ok) = fwd(U)
    valid = _valid_steps(xs, ok)
    if valid < T:
        print(f"[bench] warning: the rollout left the workspace at step {valid} of {T}; "
              "its timings are not representative", file=sys.stderr, flush=True)
    grad, comp[f"rollout_{T}_grad"] = _compile(jax.grad(rollout), U)
    reps = max(3, cfg["repeats"] // 3)
    t_fwd = _median_time(lambda: fwd(U), reps)
    t_grad = _median_time(lambda: grad(U), reps)
    out["rollout"] = {"steps": T, "forward_s": t_fwd, "grad_s": t_grad, "valid_steps": valid}
    out["grad_over_forward"] = t_grad / t_fwd
    mem["rollout_forward"], mem["rollout_grad"] = _temp_mb(fwd), _temp_mb(grad)


def bench_simulate(params, cfg, out):
    """(f) ``ctjax.simulate`` on batches of open-loop trajectories near home: efforts that
    hold the home state against gravity, rising 10 % over the horizon.  The fast path on
    the RK4 row's batch (``rk4_batch`` trajectories × ``mj_rollout_steps`` steps, as
    ``mujoco.rollout``), split over all CPU devices (``mesh=``); and, with
    ``sim_reference``, the fast path against ``dynamics="reference"`` on ``sim_batch`` ×
    ``sim_steps``, only when the run has one device (``--devices 1``): with several, the
    reference's batched LAPACK calls can deadlock.  A first call (compile and run) is its
    compile time."""
    sim = out["simulate_us"] = {}
    if not cfg["sim_reference"] and cfg["sim_batch"] is None:
        return
    dt = 1e-3
    x0, xp0 = ctjax.simulation.initial_state(params)
    hold, _ = jax.jit(fast.inverse_dynamics)(params, jnp.concatenate([xp0, x0[:6]]),
                                             jnp.zeros(6), jnp.zeros(6))
    devs = jax.devices()
    mesh = Mesh(np.array(devs), ("batch",)) if len(devs) > 1 else None
    runs = [("fast", cfg["rk4_batch"], cfg["mj_rollout_steps"], mesh)]
    if cfg["sim_reference"] and len(devs) > 1:
        # in a process with several CPU devices jaxlib's batched LAPACK kernels (the
        # reference's Newton solves) can hang, even on one device (README, "Tests")
        sim["reference"] = "skipped: several CPU devices (run with --devices 1)"
    elif cfg["sim_reference"]:
        runs += [(dyn, cfg["sim_batch"], cfg["sim_steps"], None) for dyn in ("fast", "reference")]
    for dyn, B, T, m in runs:
        table = (jnp.array([0.0, T * dt]), jnp.stack([hold, 1.1 * hold]))
        X0 = jnp.tile(x0, (B, 1)).at[:, 0].add(jnp.linspace(-0.05, 0.05, B))
        key = f"{dyn}_b{B}x{T}" + (f"_{len(devs)}dev" if m is not None else "")

        def run(dyn=dyn, T=T, table=table, X0=X0, m=m):
            return ctjax.simulate(params, table, dt=dt, n_steps=T, x0=X0, dynamics=dyn, mesh=m)

        t0 = time.perf_counter()
        res = run()
        jax.block_until_ready(res.x)
        out["compile_s"][f"simulate_{key}"] = time.perf_counter() - t0
        sim[key] = 1e6 * _median_time(lambda run=run: run().x, 3) / (B * T)
        sim[f"{key}_ok"] = int(np.sum(np.asarray(res.ok)))


def _size(cfg, label):
    return label if label in cfg["fd_batches"] else None


# ----------------------------------------------------------------- peers
def bench_mujoco(params, cfg, out, q24):
    try:
        import mujoco
        from mujoco import rollout as mj_rollout

        from ctjax.bridges import mujoco_bridge
    except Exception as exc:  # noqa: BLE001
        _unavailable(out, ("mujoco_forward", "mujoco_rk4", "mujoco_rollout"), exc)
        return
    m = mujoco_bridge.load_model(params)
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    d = mujoco.MjData(m)
    d.qpos[:] = mujoco_bridge.to_mujoco_qpos(m, np.asarray(q24))
    mujoco.mj_forward(m, d)
    n = cfg["inner_peer"]

    def loop(f):
        def run():
            for _ in range(n):
                f(m, d)
        return run

    out["fd_eval_us"]["mujoco_forward"] = 1e6 * _median_time(loop(mujoco.mj_forward),
                                                             cfg["repeats"]) / n
    state0 = np.empty(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(m, d, state0, mujoco.mjtState.mjSTATE_FULLPHYSICS)

    def steps():
        mujoco.mj_setState(m, d, state0, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        for _ in range(n):
            mujoco.mj_step(m, d)

    out["rk4_step_us"]["mujoco_rk4"] = 1e6 * _median_time(steps, cfg["repeats"]) / n
    nthread = os.cpu_count() or 1
    nroll, nstep = cfg["rk4_batch"], cfg["mj_rollout_steps"]
    datas = [mujoco.MjData(m) for _ in range(nthread)]
    init = np.tile(state0, (nroll, 1))
    ctrl = np.zeros((nroll, nstep, m.nu))
    mj_rollout.rollout(m, datas, init, ctrl)  # warm-up (thread pool)
    t = _median_time(lambda: mj_rollout.rollout(m, datas, init, ctrl), max(3, cfg["repeats"] // 3))
    out["rk4_step_us"]["mujoco_rollout"] = 1e6 * t / (nroll * nstep)
    out["peers"]["mujoco"] = {"version": mujoco.__version__, "threads": nthread,
                              "timestep_s": float(m.opt.timestep), "integrator": "RK4",
                              "rollout": f"{nroll} trajectories x {nstep} steps"}


def bench_pinocchio(params, cfg, out, q24, qd24):
    try:
        import pinocchio as pin

        from ctjax.bridges import pinocchio_bridge
    except Exception as exc:  # noqa: BLE001
        _unavailable(out, ("pinocchio",), exc)
        return
    robot = pinocchio_bridge.build_model(params)
    mdl, dat = robot.model, robot.data
    qp = pinocchio_bridge.to_pinocchio_q(robot, np.asarray(q24))
    vp = pinocchio_bridge.to_pinocchio_q(robot, np.asarray(qd24))
    tau = np.zeros(mdl.nv)
    pin.initConstraintDynamics(mdl, dat, robot.constraint_models, robot.constraint_datas)
    prox = pin.ProximalSettings(1e-14, 0.0, 1)
    n = cfg["inner_peer"]

    def run():
        for _ in range(n):
            pin.constraintDynamics(mdl, dat, qp, vp, tau, robot.constraint_models,
                                   robot.constraint_datas, prox)

    out["fd_eval_us"]["pinocchio"] = 1e6 * _median_time(run, cfg["repeats"]) / n
    out["peers"]["pinocchio"] = {"version": pin.__version__}


def bench_casadi(params, cfg, out, q24, xad):
    try:
        import casadi as ca

        from ctjax.casadi_model import CasadiModel
    except Exception as exc:  # noqa: BLE001
        _unavailable(out, ("casadi",), exc)
        return
    t0 = time.perf_counter()
    cm = CasadiModel(params)
    qs, vs, us = ca.MX.sym("q", 24), ca.MX.sym("xad", 6), ca.MX.sym("u", 6)
    Mt, bias, _ = cm.reduced(qs, vs)
    fd = ca.Function("fd", [qs, vs, us], [ca.solve(Mt, us - bias)])
    out["compile_s"]["casadi_build"] = time.perf_counter() - t0
    qn, vn, un = np.asarray(q24), np.asarray(xad), np.zeros(6)
    n = max(1, cfg["inner_peer"] // 10)

    def run():
        for _ in range(n):
            fd(qn, vn, un)

    out["fd_eval_us"]["casadi"] = 1e6 * _median_time(run, cfg["repeats"]) / n
    out["peers"]["casadi"] = {"version": ca.__version__, "mode": "Function (virtual machine)"}


def _unavailable(out, keys, exc):
    for k in keys:
        for section in ("fd_eval_us", "rk4_step_us"):
            if k.startswith("mujoco_rk4") or k.startswith("mujoco_rollout"):
                out["rk4_step_us"][k] = UNAVAILABLE
                break
            if section == "fd_eval_us":
                out["fd_eval_us"][k] = UNAVAILABLE
                break
    out["peers"][keys[0].split("_")[0]] = f"{UNAVAILABLE}: {type(exc).__name__}: {exc}"


def bench_work_precision(cfg, out):
    """(g) accuracy per CPU-second against MuJoCo (``benchmarks/work_precision.py``): the keys
    ``work_precision``, ``min_advantage`` and ``work_precision_info``; full run only (null
    otherwise)."""
    out["work_precision"] = out["min_advantage"] = out["work_precision_info"] = None
    if not cfg["work_precision"]:
        return
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import work_precision

    out.update(work_precision.run(work_precision.CONFIGS["full"]))


# ----------------------------------------------------------------- report
def machine() -> dict:
    info = {"platform": platform.platform(), "python": platform.python_version(),
            "jax": jax.__version__, "cpu_count": os.cpu_count(),
            "device": str(jax.devices()[0]), "devices": len(jax.devices())}
    try:
        cpu = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=5).stdout
        for line in cpu.splitlines():
            if line.startswith("Model name"):
                info["cpu"] = line.split(":", 1)[1].strip()
    except Exception:  # noqa: BLE001
        pass
    info["vector_extensions"] = vector_extensions()
    try:
        info["load_average"] = os.getloadavg()
    except OSError:
        pass
    return info


def vector_extensions(cpuinfo: str = "/proc/cpuinfo") -> list[str]:
    """The CPU's vector extensions: the ``avx``, ``avx2`` and ``avx512*`` flags of ``cpuinfo``
    (Linux, x86), else the SIMD features ``platform`` names (e.g. ``["arm64"]``, whose NEON is
    standard), as a sorted list."""
    try:
        for line in Path(cpuinfo).read_text().splitlines():
            if line.startswith("flags"):
                flags = line.split(":", 1)[1].split()
                return sorted(f for f in flags if f in ("avx", "avx2") or f.startswith("avx512"))
    except OSError:
        pass
    return [platform.machine() or platform.processor() or "unknown"]


def _fmt(x, unit=""):
    if x is None:
        return "—"
    if isinstance(x, str):
        return x
    return f"{x:.3g}{unit}"


def table(out) -> str:
    fd, rk = out["fd_eval_us"], out["rk4_step_us"]
    rows = [
        ("forward dynamics, single call (µs)", fd.get("ctjax_single"),
         f"mj_forward {_fmt(fd.get('mujoco_forward'))}, Pinocchio {_fmt(fd.get('pinocchio'))},"
         f" CasADi {_fmt(fd.get('casadi'))}"),
        ("forward dynamics, single call, compiled ahead, Params as 27 leaves (µs)",
         fd.get("ctjax_single_unpacked"), ""),
        ("forward dynamics, single call, params fixed (closed over) (µs)",
         fd.get("ctjax_single_fixed_params"), "target ≤ 50 (single call)"),
        ("forward dynamics, per eval in batch 64 (µs)", fd.get("ctjax_b64"), ""),
        ("forward dynamics, per eval in batch 1024 (µs)", fd.get("ctjax_b1024"), ""),
        ("forward dynamics, per eval in batch 4096 (µs)", fd.get("ctjax_b4096"),
         "target ≤ 5"),
        ("RK4 step + projection, single (µs)", rk.get("ctjax_single"),
         f"mj_step RK4 {_fmt(rk.get('mujoco_rk4'))}"),
    ]
    mj = out["peers"].get("mujoco")
    threads = mj.get("threads", "?") if isinstance(mj, dict) else "?"
    for k, v in rk.items():
        if k.startswith("ctjax_b") and v is not None:
            rows.append((f"RK4 step + projection, per trajectory-step, batch {k[7:]} (µs)", v,
                         f"mujoco.rollout {_fmt(rk.get('mujoco_rollout'))} ({threads} threads)"))
    for k, v in out["id_us"].items():
        rows.append((f"inverse dynamics, per eval, batch {k[7:]} (µs)", v, ""))
    sim = out.get("simulate_us") or {}
    for k, v in sim.items():
        if not k.endswith("_ok") and k != "reference":
            rows.append((f"ctjax.simulate, per trajectory-step, {k} (µs)", v,
                         f"{sim.get(k + '_ok')} trajectories ok"))
    r = out.get("rollout", {})
    if r.get("steps") is None:
        rows.append(("gradient / forward of a rollout", None,
                     "not measured in this mode (run without --quick)"))
    else:
        rows.append((f"gradient / forward of a {r.get('steps')}-step rollout",
                     out.get("grad_over_forward"),
                     f"forward {_fmt(r.get('forward_s'), ' s')}, "
                     f"gradient {_fmt(r.get('grad_s'), ' s')}; target ≤ 4"))
    lines = ["| quantity | ctjax | peers / target |", "|---|---|---|"]
    lines += [f"| {a} | {_fmt(b)} | {c} |" for a, b, c in rows]
    split = out.get("compile_split_s", {})
    lines += ["", "| compiled function | compile (s) | trace | lower | xla |", "|---|---|---|---|---|"]
    lines += [f"| {k} | {_fmt(v)} | " + " | ".join(_fmt(split.get(k, {}).get(part)) for part in
                                                  ("trace", "lower", "xla")) + " |"
              for k, v in out["compile_s"].items()]
    return "\n".join(lines)


CONFIGS = {
    "full": {"fd_batches": [64, 1024, 4096], "rk4_batch": 1024, "id_batch": 1024,
             "rollout_steps": 1000, "repeats": 15, "inner_single": 20, "inner_peer": 2000,
             "mj_rollout_steps": 100, "sim_batch": 64, "sim_steps": 200, "sim_reference": True,
             "extras": True, "gradient": True, "work_precision": True},
    "quick": {"fd_batches": [1024], "rk4_batch": 1024, "id_batch": 1024,
              "rollout_steps": None, "repeats": 5, "inner_single": 10, "inner_peer": 500,
              "mj_rollout_steps": 20, "sim_batch": None, "sim_steps": None, "sim_reference": False,
              "extras": False, "gradient": False, "work_precision": False},
    "tiny": {"fd_batches": [64], "rk4_batch": 8, "id_batch": 8, "rollout_steps": 5,
             "repeats": 2, "inner_single": 2, "inner_peer": 20, "mj_rollout_steps": 2,
             "sim_batch": None, "sim_steps": None, "sim_reference": False,
             "extras": True, "gradient": True, "work_precision": False},
}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true",
                    help="under a minute: batch 1024 only, no rollout gradient and no single "
                         "RK4 step (what it skips is null in the JSON)")
    ap.add_argument("--tiny", action="store_true",
                    help="tiny sizes, every section: a check that every code path runs")
    ap.add_argument("--json", metavar="FILE", help="write the numbers to FILE (JSON)")
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1,
                    help="CPU devices to split ctjax's batches over (default: one per core; "
                         "mujoco.rollout uses one thread per core)")
    ap.add_argument("--cache", action="store_true",
                    help="use ctjax's disk cache of compiled programs (then compile_s times loads, "
                         "not compiles; default: no cache, compiles are measured)")
    args = ap.parse_args(argv)
    ctjax.configure(cache=args.cache)  # one XLA thread; the cache only when asked
    _use_cpu_devices(args.devices)
    mode = "tiny" if args.tiny else "quick" if args.quick else "full"
    cfg = CONFIGS[mode]
    t_start = time.perf_counter()
    params = ctjax.Params.paper()
    out = {"mode": mode, "config": cfg, "disk_cache": args.cache, "fd_eval_us": {}, "rk4_step_us": {},
           "id_us": {}, "compile_s": {}, "memory_mb": {}, "peers": {}, "machine": machine()}
    Q, XAD, _ = bench_ctjax(params, cfg, out)
    bench_simulate(params, cfg, out)
    bench_mujoco(params, cfg, out, Q[0])
    bench_pinocchio(params, cfg, out, Q[0], _qdot(params, Q[0], XAD[0]))
    bench_casadi(params, cfg, out, Q[0], XAD[0])
    bench_work_precision(cfg, out)
    for key in ("mujoco_forward", "pinocchio"):
        out["fd_eval_us"].setdefault(key, UNAVAILABLE)
    for key in ("mujoco_rk4", "mujoco_rollout"):
        out["rk4_step_us"].setdefault(key, UNAVAILABLE)
    out["machine"]["load_average_end"] = os.getloadavg()
    out["total_s"] = time.perf_counter() - t_start
    print(table(out))
    if out["work_precision"] is not None:
        import work_precision

        print("\n" + work_precision.table(out) + f"\n\nmin_advantage {out['min_advantage']}")
    print(f"\n{mode} run, {out['total_s']:.0f} s, load average "
          f"{out['machine'].get('load_average')} -> {out['machine']['load_average_end']}")
    if args.json:
        from ctjax.io import atomic_path

        with atomic_path(args.json) as tmp:
            Path(tmp).write_text(json.dumps(out, indent=2, default=_jsonable))
    return out


def _qdot(params, q, xad):
    """``q̇ = N Ẋa`` (24,) for the peers (a velocity consistent with the loops)."""
    return jax.jit(ctjax.null_space)(params, q) @ xad  # jitted: 0.6 s, eager: 3.6 s


def _jsonable(x):
    if isinstance(x, (np.generic, jax.Array)):
        return np.asarray(x).tolist()
    return str(x)


if __name__ == "__main__":
    main()
