"""Throughput of ``ctjax sweep``: streaming to the store against the same batch in memory, and
two processes (``jax.distributed``, one core each) against one process on one core.

Usage::

    PYTHONPATH=. python benchmarks/sweep_throughput.py [--n 512] [--chunk 64] [--horizon 0.2]
        [--repeats 2] [--json FILE]

The sweep: the paper's Eq. 42 closed-loop run (virtual-work feed-forward plus PD tracking,
``omega = 30`` rad/s), ``dt = 1`` ms, the payload mass ``m_Q`` uniform in [1.2, 2.4] kg and the
initial ``beta1`` off by a normal 3 mrad, every step saved.  Each measurement runs in a fresh
process pinned to its core(s) (``os.sched_setaffinity``) after a warm-up sweep of the same chunk
shape, so compiles are not timed:

* **memory vs stream** (one process, core 0): ``ctjax.simulate`` of the whole batch in memory with
  the sweep's chunk size and inputs, against ``run_sweep`` streaming the same batch to a store
  (metrics and writes included); best of ``--repeats`` each, alternating;
* **processes** (1 process on core 0; then 2 processes on cores 0 and 1, ``jax.distributed`` on
  127.0.0.1): trajectory-steps per second of the whole sweep (steps over the slowest process's
  time in its chunks).

The machine's load average is printed before and after: other work on the cores distorts both.
The store's size per trajectory is printed too.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SPEC = """\
n = {n}
seed = 5
dt = 0.001
horizon = {horizon}
save_every = 1
chunk = {chunk}

[sample.params.m_Q]
uniform = [1.2, 2.4]

[sample.initial.beta1]
normal = [0.0, 0.003]

[motion]
efforts = "E.csv"
desired = "X.csv"
omega = 30
zeta = 1
"""


def _tables(folder: Path, horizon: float) -> None:
    """X.csv (Eq. 42 on the 1 ms grid, positions and rates) and E.csv (virtual-work efforts)."""
    import numpy as np

    from ctjax.sweep.motion import write_path_tables

    write_path_tables(folder, np.linspace(0.0, horizon, int(round(horizon / 0.001)) + 1))


def _spec(folder: Path, name: str, n: int, chunk: int, horizon: float) -> Path:
    p = folder / name
    p.write_text(SPEC.format(n=n, chunk=chunk, horizon=horizon))
    return p


# ------------------------------------------------------------------------ workers
def _worker_memory(args) -> dict:
    os.sched_setaffinity(0, {0})
    import ctjax

    ctjax.configure()
    import jax
    import jax.numpy as jnp
    import numpy as np

    from ctjax.sweep import load_spec, run_sweep
    from ctjax.sweep.motion import MotionModel
    from ctjax.sweep.sampling import chunk_initial_states, chunk_params, draw_chunk
    from ctjax.sweep.spec import STATE_NAMES

    folder = Path(args.folder)
    run_sweep(_spec(folder, "warm.toml", args.chunk, args.chunk, args.horizon), folder / "warm_mem.zarr",
              progress=False)
    spec = load_spec(_spec(folder, "sweep.toml", args.n, args.chunk, args.horizon))
    motion = MotionModel(spec)
    parts = []
    for k in range(spec.n_chunks):
        d = draw_chunk(spec.samples, spec.grid, spec.grid_shape, spec.n, spec.chunk, spec.seed, k)
        parts.append((chunk_params(spec.params, spec.overrides, d, spec.samples, spec.chunk),
                      chunk_initial_states(spec.x0, d, spec.samples, STATE_NAMES, spec.chunk)))
    params = jax.tree.map(lambda *a: jnp.concatenate(a)[: spec.n], *[p for p, _ in parts])
    x0 = np.concatenate([x for _, x in parts])[: spec.n]

    def memory():
        t = time.perf_counter()
        res = ctjax.simulate(params, motion.table, dt=spec.dt, n_steps=spec.n_steps, x0=x0,
                             feedback=motion.feedback, feedback_args=motion.gains, chunk_size=spec.chunk)
        jax.block_until_ready(res)
        return time.perf_counter() - t

    def stream(i):
        out = folder / f"stream{i}.zarr"
        t = time.perf_counter()
        run_sweep(spec, out, progress=False)
        return time.perf_counter() - t, out

    memory()  # untimed: simulate's forward kinematics of the whole batch's x0 compiles for its size
    t_mem, t_stream, store = [], [], None
    for i in range(args.repeats):
        t_mem.append(memory())
        dt_, store = stream(i)
        t_stream.append(dt_)
    size = sum(f.stat().st_size for f in store.rglob("*") if f.is_file())
    steps = spec.n * spec.n_steps
    return {"memory_s": min(t_mem), "stream_s": min(t_stream), "memory_all_s": t_mem, "stream_all_s": t_stream,
            "trajectory_steps": steps, "store_bytes": size, "bytes_per_trajectory": size / spec.n,
            "saved_steps_per_trajectory": len(spec.saved_steps)}


def _worker_procs(args) -> dict:
    os.sched_setaffinity(0, {args.pid})
    import ctjax

    ctjax.configure()
    from ctjax.sweep import initialize_distributed, load_spec, run_sweep

    if args.nproc > 1:
        initialize_distributed(args.coordinator, args.nproc, args.pid)
    folder = Path(args.folder)
    warm = _spec(folder, f"warm{args.nproc}.toml", args.nproc * args.chunk, args.chunk, args.horizon)
    run_sweep(warm, folder / f"warm{args.nproc}.zarr", progress=False)
    spec = load_spec(folder / "sweep.toml")
    report = run_sweep(spec, folder / f"procs{args.nproc}.zarr", progress=False)
    return {"seconds": report.seconds, "trajectory_steps": report.trajectory_steps, "chunks": len(report.computed)}


# --------------------------------------------------------------------------- driver
def _run(cmd: list[str]) -> subprocess.Popen:
    """A worker, its output in files (pipes read one process at a time could fill and block
    the other process of a pair, which then waits for it at a barrier)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out, err = tempfile.TemporaryFile("w+"), tempfile.TemporaryFile("w+")
    p = subprocess.Popen(cmd, env=env, stdout=out, stderr=err, text=True)
    p.files = (out, err)
    return p


def _result(p: subprocess.Popen) -> dict:
    p.wait()
    out, err = p.files
    out.seek(0)
    err.seek(0)
    if p.returncode != 0:
        raise SystemExit(f"worker failed ({p.returncode}):\n{err.read()[-4000:]}")
    return json.loads(out.read().strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=512, help="trajectories (default 512)")
    ap.add_argument("--chunk", type=int, default=64, help="trajectories per chunk (default 64)")
    ap.add_argument("--horizon", type=float, default=0.2, help="seconds at dt = 1 ms (default 0.2)")
    ap.add_argument("--repeats", type=int, default=2, help="memory/stream runs, best taken (default 2)")
    ap.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    ap.add_argument("--worker", choices=("memory", "procs"), help=argparse.SUPPRESS)
    ap.add_argument("--folder", help=argparse.SUPPRESS)
    ap.add_argument("--nproc", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--pid", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--coordinator", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker == "memory":
        print(json.dumps(_worker_memory(args)))
        return 0
    if args.worker == "procs":
        print(json.dumps(_worker_procs(args)))
        return 0

    if len(os.sched_getaffinity(0)) < 2:
        raise SystemExit("needs two cores")
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="ctjax-sweep-bench-") as tmp:
        folder = Path(tmp)
        import ctjax

        ctjax.configure()
        _tables(folder, args.horizon)
        _spec(folder, "sweep.toml", args.n, args.chunk, args.horizon)
        me = [sys.executable, __file__, "--n", str(args.n), "--chunk", str(args.chunk), "--horizon",
              str(args.horizon), "--repeats", str(args.repeats), "--folder", tmp]
        mem = _result(_run([*me, "--worker", "memory"]))
        one = _result(_run([*me, "--worker", "procs", "--nproc", "1", "--pid", "0"]))
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        two = [_run([*me, "--worker", "procs", "--nproc", "2", "--pid", str(i), "--coordinator",
                     f"127.0.0.1:{port}"]) for i in range(2)]
        two = [_result(p) for p in two]
    load_after = os.getloadavg()
    steps = args.n * int(round(args.horizon / 0.001))
    rate_one = one["trajectory_steps"] / one["seconds"]
    rate_two = sum(r["trajectory_steps"] for r in two) / max(r["seconds"] for r in two)
    res = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "load_average_before": load_before, "load_average_after": load_after,
        "n": args.n, "chunk": args.chunk, "horizon_s": args.horizon, "dt_s": 0.001, "trajectory_steps": steps,
        "memory_s": mem["memory_s"], "stream_s": mem["stream_s"],
        "stream_overhead": mem["stream_s"] / mem["memory_s"] - 1.0,
        "memory_runs_s": mem["memory_all_s"], "stream_runs_s": mem["stream_all_s"],
        "one_process_steps_per_s": rate_one, "two_processes_steps_per_s": rate_two,
        "two_over_one": rate_two / rate_one,
        "store_bytes_per_trajectory": mem["bytes_per_trajectory"],
        "saved_steps_per_trajectory": mem["saved_steps_per_trajectory"],
    }
    print(f"sweep of {args.n} trajectories x {steps // args.n} steps (dt 1 ms), chunks of {args.chunk}; "
          f"load average {load_before[0]:.2f} before, {load_after[0]:.2f} after")
    print(f"  in memory (ctjax.simulate)  {res['memory_s']:8.2f} s  {steps / res['memory_s']:10.4g} traj-steps/s")
    print(f"  streamed (run_sweep)        {res['stream_s']:8.2f} s  {steps / res['stream_s']:10.4g} traj-steps/s"
          f"  overhead {100 * res['stream_overhead']:+.1f} %")
    print(f"  1 process, 1 core           {rate_one:10.4g} traj-steps/s")
    print(f"  2 processes, 2 cores        {rate_two:10.4g} traj-steps/s  ({res['two_over_one']:.2f}x)")
    print(f"  store: {res['store_bytes_per_trajectory'] / 1e3:.1f} kB per trajectory of "
          f"{res['saved_steps_per_trajectory']} saved steps")
    if args.json:
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
