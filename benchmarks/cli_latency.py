"""How long each ``ctjax`` command makes its user wait: cold (empty compilation cache) and warm.

Usage::

    python benchmarks/cli_latency.py [--json FILE] [--only NAME ...] [--repeats 3]

Runs every command of the README's examples twice in a row, in fresh processes with a fresh
cache folder (``CTJAX_CACHE_DIR`` in a temporary directory): the first run compiles and fills
the cache, the second loads from it.  The floor is a bare JAX process that jit-compiles
``x + 1`` (the least any JAX program costs: interpreter, imports, one tiny compile), measured
in the same run; the table gives each command's times and their ratios to the floor, and, from
``CTJAX_TIMINGS=1``, how much of the warm run JAX still spends tracing and lowering.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FLOOR = [sys.executable, "-c", "import jax; jax.jit(lambda x: x + 1)(1.0).block_until_ready()"]

# (name, arguments after ``ctjax``); run in this order in one working folder, so later
# commands read the files earlier ones wrote.
COMMANDS: list[tuple[str, list[str]]] = [
    ("version", ["--version"]),
    ("paper-path", ["paper-path", "eq41", "--output", "eq41.csv"]),
    ("inverse-dynamics", ["inverse-dynamics", "--input", "eq41.csv", "--output", "id41.csv"]),
    ("paper-path (short)", ["paper-path", "eq42", "--duration", "0.1", "--dt", "0.001", "--output", "x.csv"]),
    ("inverse-dynamics (short)", ["inverse-dynamics", "--input", "x.csv", "--output", "eff.csv"]),
    ("simulate", ["simulate", "--input", "eff.csv", "--dt", "0.001", "--output", "sim.csv"]),
    ("draw", ["draw", "--output", "robot.png"]),
    ("animate", ["animate", "--input", "eff.csv", "--output", "motion.gif", "--fps", "10", "--quiet"]),
    ("workspace", ["workspace", "--n", "8", "--output", "ws"]),
    ("export-mjcf", ["export-mjcf", "--output", "robot.xml"]),
    ("optimize (small)", ["optimize", "--goal", "0.01", "0.005", "-0.005", "--orientation", "0", "0.05", "0",
                          "--horizon", "0.2", "--intervals", "4", "--dt", "0.025", "--output", "opt_small"]),
]
_TIMINGS = re.compile(r"timings: trace ([\d.]+) s, lower ([\d.]+) s, xla ([\d.]+) s \((\d+) compiles\), "
                      r"cache loads ([\d.]+) s \((\d+) hits\)")


def _run(cmd: list[str], cwd: Path, env: dict[str, str]) -> tuple[float, int, dict]:
    t0 = time.perf_counter()
    out = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    m = _TIMINGS.search(out.stderr)
    jax_s = {}
    if m:
        jax_s = {"trace_s": float(m[1]), "lower_s": float(m[2]), "xla_s": float(m[3]), "compiles": int(m[4]),
                 "cache_load_s": float(m[5]), "cache_hits": int(m[6])}
    if out.returncode:
        sys.stderr.write(f"[cli_latency] {' '.join(cmd[-6:])}: exit {out.returncode}\n{out.stderr[-1500:]}\n")
    return dt, out.returncode, jax_s


def _floor(repeats: int, env: dict[str, str]) -> float:
    return statistics.median(_run(FLOOR, ROOT, env)[0] for _ in range(repeats))


def _cpu_flags() -> list[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return []
    flags = next((line.split(":", 1)[1].split() for line in text.splitlines() if line.startswith("flags")), [])
    return sorted(f for f in flags if f.startswith(("avx", "fma", "sse4")))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", type=Path, default=None, help="write the numbers here")
    ap.add_argument("--only", nargs="*", default=None, metavar="NAME", help="only these commands (names above)")
    ap.add_argument("--repeats", type=int, default=3, help="runs of the floor (median; default 3)")
    args = ap.parse_args(argv)
    ctjax_cmd = [sys.executable, "-m", "ctjax"]
    work = Path(tempfile.mkdtemp(prefix="ctjax-cli-"))
    env = {k: v for k, v in os.environ.items() if k not in ("CTJAX_CACHE_DIR",)}
    env |= {"CTJAX_CACHE_DIR": str(work / "cache"), "CTJAX_TIMINGS": "1", "PYTHONPATH": str(ROOT)}
    rows = []
    try:
        floor = _floor(args.repeats, env)
        for name, cmd in COMMANDS:
            if args.only and name not in args.only:
                continue
            cold, rc1, _ = _run(ctjax_cmd + cmd, work, env)
            warm, rc2, jax_warm = _run(ctjax_cmd + cmd, work, env)
            rows.append({"command": "ctjax " + " ".join(cmd), "name": name, "cold_s": cold, "warm_s": warm,
                         "cold_over_floor": cold / floor, "warm_over_floor": warm / floor,
                         "exit": [rc1, rc2], "warm_jax": jax_warm})
            print(f"{name:28s} cold {cold:6.1f} s  warm {warm:6.1f} s  ({cold / floor:4.1f}x / "
                  f"{warm / floor:4.1f}x floor)", flush=True)
        floor_after = _floor(args.repeats, env)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    result = {"floor_s": floor, "floor_after_s": floor_after, "commands": rows,
              "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                          "vector_extensions": _cpu_flags(), "python": platform.python_version()},
              "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    print(f"\nfloor (python -c 'jax.jit(lambda x: x + 1)(1.0)'): {floor:.2f} s before, {floor_after:.2f} s after\n")
    print("| command | cold s | warm s | floor s | cold / floor | warm / floor | warm: trace + lower s |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        j = r["warm_jax"]
        tl = f"{j['trace_s'] + j['lower_s']:.1f}" if j else "–"
        print(f"| `{r['name']}` | {r['cold_s']:.1f} | {r['warm_s']:.1f} | {floor:.1f} | {r['cold_over_floor']:.1f} | "
              f"{r['warm_over_floor']:.1f} | {tl} |")
    if args.json:
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    return result


if __name__ == "__main__":
    main()
