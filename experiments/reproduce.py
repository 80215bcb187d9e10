"""ctjax's main job: reproduce the paper's results and write them to one folder.

Runs every experiment in turn, each into a sub-folder of ``--output``:

* ``inverse_dynamics/``: efforts along Eq. 41 and Eq. 42 by virtual work and by
  Euler-Lagrange, their agreement (``paper_inverse_dynamics.py``);
* ``workspace/``: workspace slices, point cloud, volume convergence (``workspace_map.py``);
* ``paper_forward/``: Fig. 9-12, inverse then forward dynamics along Eq. 42, open-loop
  error growth and closed-loop tracking (``paper_forward.py``);
* ``engine_validation/``: Fig. 7-8, ctjax against Pinocchio and MuJoCo along Eq. 41 and
  Eq. 42 (``engine_validation.py``);

and the others listed in ``EXPERIMENTS`` below as they exist.  ``--quick`` passes
``--quick`` to each (coarser sampling, shorter runs).
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

# (module in experiments/, sub-folder of the results)
EXPERIMENTS: list[tuple[str, str]] = [
    ("paper_inverse_dynamics", "inverse_dynamics"),
    ("workspace_map", "workspace"),
    ("paper_forward", "paper_forward"),
    ("engine_validation", "engine_validation"),
]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--output", type=Path, default=Path("results"), help="results folder (default ./results)")
    ap.add_argument("--quick", action="store_true", help="quick versions of every experiment")
    ap.add_argument("--only", nargs="*", default=None, metavar="NAME",
                    help="run only these experiments (module names)")
    args = ap.parse_args(argv)
    failed = []
    for module, folder in EXPERIMENTS:
        if args.only and module not in args.only:
            continue
        print(f"== {module} -> {args.output / folder}", flush=True)
        t0 = time.perf_counter()
        mod = importlib.import_module(module)
        sub = ["--output", str(args.output / folder)] + (["--quick"] if args.quick else [])
        try:
            rc = mod.main(sub)
        except Exception as exc:  # report and go on: one broken experiment keeps the others
            print(f"   FAILED: {type(exc).__name__}: {exc}", flush=True)
            rc = 1
        if rc:
            failed.append(module)
        print(f"   ({time.perf_counter() - t0:.0f} s)", flush=True)
    if failed:
        print(f"failed: {failed}")
        return 1
    print(f"all results in {args.output}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
