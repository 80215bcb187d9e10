"""Reproduce ctjax's results (the paper's and ctjax's own) into one folder.

Runs every experiment in turn, each into a sub-folder of ``--output``:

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
import subprocess
import sys
import time
from pathlib import Path

# (module in experiments/, sub-folder of the results, extra arguments)
EXPERIMENTS: list[tuple[str, str, tuple[str, ...]]] = [
    ("paper_inverse_dynamics", "inverse_dynamics", ()),
    ("workspace_map", "workspace", ()),
    ("paper_forward", "paper_forward", ()),
    ("engine_validation", "engine_validation", ()),
    ("min_effort", "min_effort", ("--no-ipopt",)),
    ("sweep_mass", "sweep_mass", ()),
]


def _run_one(module: str, argv: list[str], timeout_s: float) -> int:
    """Run one experiment in its own process (so one engine's threads never share a process
    with another experiment's JAX runtime), with a time limit and one retry on a time-out, in
    case a jitted call hangs (docs/known-issues.md: the jaxlib LAPACK deadlock ctjax avoids)."""
    cmd = [sys.executable, str(Path(__file__).resolve().parent / f"{module}.py"), *argv]
    for attempt in (1, 2):
        try:
            return subprocess.run(cmd, timeout=timeout_s).returncode
        except subprocess.TimeoutExpired:
            print(f"   {module}: no result after {timeout_s:.0f} s (attempt {attempt}); "
                  + ("retrying" if attempt == 1 else "giving up"), flush=True)
    return 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--output", type=Path, default=Path("results"), help="results folder (default ./results)")
    ap.add_argument("--quick", action="store_true", help="quick versions of every experiment")
    ap.add_argument("--only", nargs="*", default=None, metavar="NAME",
                    help="run only these experiments (module names)")
    ap.add_argument("--timeout", type=float, default=1800.0,
                    help="seconds one experiment may take before it is retried once (default 1800)")
    args = ap.parse_args(argv)
    failed = []
    start = time.perf_counter()
    for module, folder, extra in EXPERIMENTS:
        if args.only and module not in args.only:
            continue
        print(f"== {module} -> {args.output / folder}", flush=True)
        t0 = time.perf_counter()
        sub = ["--output", str(args.output / folder), *extra] + (["--quick"] if args.quick else [])
        rc = _run_one(module, sub, args.timeout)
        if rc:
            print(f"   FAILED (exit {rc})", flush=True)
            failed.append(module)
        print(f"   ({time.perf_counter() - t0:.0f} s)", flush=True)
    total = time.perf_counter() - start
    took = f"{total // 60:.0f} min {total % 60:.0f} s"
    if failed:
        print(f"failed: {', '.join(failed)} (results of the others in {args.output}/; {took} in all)")
        return 1
    print(f"all results in {args.output}/ ({took} in all)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
