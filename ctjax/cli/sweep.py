"""Many-trajectory studies streamed to a chunked Zarr store, resumable, across processes.

  ctjax sweep --spec SPEC.toml --output OUT.zarr [--resume]

SPEC.toml says how many trajectories (n), their seed, step (dt), horizon, the stride of the
saved steps (save_every) and the trajectories per chunk (chunk); the robot ([params], or
file = "robot.toml"); what is sampled per trajectory ([sample.params.NAME] for any scalar
parameter, [sample.initial.NAME] for a deviation of the initial actuator state beta1..db3,
each uniform = [lo, hi], normal = [mean, sd] or values = [...]; grid = true in [sample]
for the full grid of the values lists); and the motion ([motion]: efforts = "E.csv" with
columns t, T1..F3; optionally desired = "X.csv" with t, beta1..b3, dbeta1..db3, as ctjax
paper-path writes, tracked by PD feedback with gains from omega, zeta (rad/s, 1) and the
reduced inertia at the start, or kp, kd).  Paths are relative to the spec's folder.
docs/sweeps.md is the reference, with an example.

OUT.zarr (Zarr v3; xarray.open_zarr reads it) holds the sampled inputs, status, t_stop,
the states at the saved steps, the peak efforts, the max tracking error and the final
state of every trajectory, and the spec.  Each chunk of trajectories is written whole or
not at all: --resume completes a killed run (same spec and input files) and gives the
store an uninterrupted run gives, value for value; an existing OUT without --resume is
refused.

  ctjax sweep ... --coordinator HOST:PORT --num-processes N --process-id I

runs it as process I of N (jax.distributed; under srun or mpirun without these flags the
cluster's own variables are used): each process computes its share of the chunks on its
own devices and writes them itself; process 0 shows the progress and marks the store
complete.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

COMMAND = "sweep"
HELP = "many-trajectory study from a TOML spec, streamed to a Zarr store (resumable, multi-process)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--spec", required=True, type=Path, metavar="SPEC.toml", help="the sweep specification")
    p.add_argument("--output", required=True, type=Path, metavar="OUT.zarr", help="the store (a folder)")
    p.add_argument("--resume", action="store_true",
                   help="complete the store a killed run left (the same spec); does nothing on a complete store")
    p.add_argument("--coordinator", metavar="HOST:PORT", default=None,
                   help="address of process 0 for a multi-process run (jax.distributed)")
    p.add_argument("--num-processes", type=int, metavar="N", default=None, help="processes in the run")
    p.add_argument("--process-id", type=int, metavar="I", default=None, help="this process, 0..N-1")
    p.add_argument("--params", metavar="P", type=Path, default=None,
                   help="JSON or TOML file of robot parameters, as [params] file = ... in the spec "
                   "(the spec's other [params] keys override it)")
    p.add_argument("--quiet", action="store_true", help="nothing on stdout, no progress bar or compile notices")


def run(args: argparse.Namespace) -> int:
    from ctjax.sweep import initialize_distributed, load_spec, run_sweep

    # Before anything starts JAX: loading the spec builds the robot's arrays.
    initialize_distributed(args.coordinator, args.num_processes, args.process_id)
    import jax

    spec = load_spec(args.spec, params_file=args.params)
    report = run_sweep(spec, args.output, resume=args.resume, progress=not args.quiet)
    if jax.process_index() != 0:
        return 0
    if report.state == "complete":
        print(f"{args.output} is complete already ({spec.n} trajectories in {spec.n_chunks} chunks); "
              "nothing to do")
        return 0
    counts = ", ".join(f"{name} {k}" for name, k in report.status_counts.items())
    resumed = f", {report.done_before} of them there before" if report.done_before else ""
    procs = f" over {jax.process_count()} processes" if jax.process_count() > 1 else ""
    print(f"wrote {args.output}: {spec.n} trajectories in {spec.n_chunks} chunks{resumed}{procs}; "
          f"this process {len(report.computed)} chunks, {report.rate:.3g} trajectory-steps/s (compile included); "
          f"status: {counts}", file=sys.stdout)
    return 0
