"""Reproduce ctjax's results (the paper's and ctjax's own) into one folder.

Runs every experiment, each in its own process and into a sub-folder of ``--output``, two at a
time by default (``--jobs``; the machine's cores are the limit), the longest first:

* ``inverse_dynamics/``: efforts along Eq. 41 and Eq. 42 by virtual work and by
  Euler-Lagrange, their agreement (``paper_inverse_dynamics.py``);
* ``workspace/``: workspace slices, point cloud, volume convergence (``workspace_map.py``);
* ``paper_forward/``: Fig. 9-12, inverse then forward dynamics along Eq. 42, open-loop
  error growth and closed-loop tracking (``paper_forward.py``);
* ``engine_validation/``: Fig. 7-8, ctjax against Pinocchio and MuJoCo along Eq. 41 and
  Eq. 42 (``engine_validation.py``);
* ``min_effort/``: the minimum-effort motion to a goal pose solved by ctjax's optimiser through
  the differentiable simulator: efforts, motion, convergence, cost against the known optimum
  (``min_effort.py``, without its IPOPT baseline);
* ``sweep_mass/``: a batch study streamed to a Zarr store, payload mass and initial error around
  the Eq. 42 closed-loop run, tracking error and peak efforts against the mass, failures marked
  (``sweep_mass.py``).

``--quick`` passes ``--quick`` to each (coarser sampling, shorter runs, the small optimisation
problem).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import os
import subprocess
import sys
import time
from pathlib import Path

# (module in experiments/, sub-folder of the results, extra arguments), the longest first: with
# several jobs the next free worker takes the next one, so the long ones overlap
EXPERIMENTS: list[tuple[str, str, tuple[str, ...]]] = [
    ("workspace_map", "workspace", ()),
    ("engine_validation", "engine_validation", ()),
    ("paper_forward", "paper_forward", ()),
    ("min_effort", "min_effort", ("--no-ipopt",)),
    ("sweep_mass", "sweep_mass", ()),
    ("paper_inverse_dynamics", "inverse_dynamics", ()),
]


def _run_one(module: str, argv: list[str], timeout_s: float, log: Path) -> int:
    """Run one experiment in its own process (so one engine's threads never share a process
    with another experiment's JAX runtime), its output into ``log``, with a time limit and one
    retry on a time-out, in case a jitted call hangs (docs/known-issues.md: the jaxlib LAPACK
    deadlock ctjax avoids)."""
    cmd = [sys.executable, str(Path(__file__).resolve().parent / f"{module}.py"), *argv]
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "w") as out:  # both attempts, and the time-out between them
        for attempt in (1, 2):
            try:
                return subprocess.run(cmd, timeout=timeout_s, stdout=out, stderr=subprocess.STDOUT).returncode
            except subprocess.TimeoutExpired:
                out.write(f"   {module}: no result after {timeout_s:.0f} s (attempt {attempt}); "
                          + ("retrying\n" if attempt == 1 else "giving up\n"))
                out.flush()
    return 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--output", type=Path, default=Path("results"), help="results folder (default ./results)")
    ap.add_argument("--quick", action="store_true", help="quick versions of every experiment")
    ap.add_argument("--only", nargs="*", default=None, metavar="NAME",
                    help="run only these experiments (module names)")
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                    help="experiments run at once, each in its own process (default: 2, or 1 on one core); "
                         "each is mostly one thread of XLA compile or engine stepping")
    ap.add_argument("--timeout", type=float, default=1800.0,
                    help="seconds one experiment may take before it is retried once (default 1800)")
    args = ap.parse_args(argv)
    if args.jobs < 1:
        ap.error(f"--jobs must be at least 1, got {args.jobs}")
    chosen = [e for e in EXPERIMENTS if not args.only or e[0] in args.only]
    unknown = sorted(set(args.only or ()) - {e[0] for e in EXPERIMENTS})
    if unknown:
        ap.error(f"unknown experiment(s) {', '.join(unknown)}; choose from {', '.join(e[0] for e in EXPERIMENTS)}")
    print(f"{len(chosen)} experiments, {args.jobs} at a time; each one's output is printed when it "
          f"finishes and kept in {args.output}/<folder>/log.txt", flush=True)
    failed = []
    start = time.perf_counter()

    def run(exp):
        module, folder, extra = exp
        t0 = time.perf_counter()
        sub = ["--output", str(args.output / folder), *extra] + (["--quick"] if args.quick else [])
        log = args.output / folder / "log.txt"
        rc = _run_one(module, sub, args.timeout, log)
        return module, folder, rc, time.perf_counter() - t0, log

    with concurrent.futures.ThreadPoolExecutor(max_workers=args.jobs) as pool:
        for fut in concurrent.futures.as_completed([pool.submit(run, e) for e in chosen]):
            module, folder, rc, sec, log = fut.result()
            print(f"== {module} -> {args.output / folder}", flush=True)
            print(log.read_text(errors="replace").rstrip("\n"), flush=True)
            if rc:
                print(f"   FAILED (exit {rc})", flush=True)
                failed.append(module)
            print(f"   ({sec:.0f} s)", flush=True)
    total = time.perf_counter() - start
    took = f"{total // 60:.0f} min {total % 60:.0f} s"
    if failed:
        print(f"failed: {', '.join(failed)} (results of the others in {args.output}/; {took} in all)")
        return 1
    print(f"all results in {args.output}/ ({took} in all)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
