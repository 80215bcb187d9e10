"""The benchmark's ``--quick`` mode runs end to end in CI, every key of its JSON
present (null where quick skips it).  No timing is asserted (speed is measured by the
benchmark, not by tests); accuracy is: the fast path's forward dynamics equals the reference at
the benchmark's state, and the timed rollout of the full run stays in the workspace.

Its own file so that pytest-xdist (``--dist loadfile``) runs it beside the heavy test files:
about 1 min on a 2-core machine (``--tiny``, which also compiles the rollout gradient, took
2 min).  ``CTJAX_BENCH_SMOKE=0`` skips it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FD_AGREE = 1e-9  # the fast path against the reference, m/s² and rad/s² of order 1-100
smoke = pytest.mark.skipif(os.environ.get("CTJAX_BENCH_SMOKE") == "0",
                           reason="CTJAX_BENCH_SMOKE=0")


def _bench_module():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import run as bench

    return bench


@smoke
@pytest.mark.timeout(600)  # the subprocess's own limit governs: ~45 s idle, >2 min under load
def test_benchmark_quick_smoke(tmp_path):
    out = tmp_path / "bench.json"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    run = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "run.py"), "--quick",
                          "--cache", "--json", str(out)], capture_output=True, text=True, env=env,
                         timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    data = json.loads(out.read_text())
    for key in ("ctjax_single", "ctjax_b64", "ctjax_b1024", "ctjax_b4096", "mujoco_forward",
                "pinocchio"):
        assert key in data["fd_eval_us"], key
    for key in ("ctjax_b1024", "mujoco_rk4", "mujoco_rollout"):
        assert key in data["rk4_step_us"], key
    assert data["fd_eval_us"]["ctjax_b1024"] > 0 and data["rk4_step_us"]["ctjax_b1024"] > 0
    assert "grad_over_forward" in data and data["rollout"]["steps"] is None
    assert data["compile_s"] and "machine" in data and data["disk_cache"] is True
    # each split compile: its parts are the stages of the total, timed back to back
    for name, part in data["compile_split_s"].items():
        total = data["compile_s"][name]
        assert min(part.values()) >= 0 and abs(sum(part.values()) - total) <= 1e-6 + 1e-6 * total, name
    assert data["fd_max_abs_diff_vs_reference"] < FD_AGREE
    assert "| quantity |" in run.stdout


@smoke
def test_timed_rollout_stays_in_the_workspace():
    """The full run's rollout (1000 RK4 steps under PD feedback) converges at every step: a
    rollout that fell out of the workspace would be NaN, and NaN steps are cheap, so its
    gradient ratio would mean nothing (as once happened: NaN from step 296 of 1000)."""
    import jax
    import jax.numpy as jnp

    import ctjax

    bench = _bench_module()
    params = ctjax.Params.paper()
    cfg = bench.CONFIGS["full"]
    # the full run's first state (the states' random draws depend on how many there are)
    Q, XAD, _ = bench._states(params, bench._n_states(cfg))
    x0 = jnp.concatenate([Q[0, 18:], XAD[0]])
    T = cfg["rollout_steps"]
    trajectory, U = bench._rollout_problem(params, T, x0, Q[0, :18], Q[0], 1e-3)
    xs, ok = jax.jit(trajectory)(U)
    assert bench._valid_steps(xs, ok) == T


def test_quick_table_names_what_it_skips():
    """``--quick`` leaves out the rollout gradient (its compile alone is ~40 s): the keys stay,
    null, and the table says the row was not measured instead of printing "None-step"."""
    bench = _bench_module()
    assert bench.CONFIGS["quick"]["gradient"] is False
    assert bench.CONFIGS["tiny"]["gradient"] and bench.CONFIGS["full"]["gradient"]
    out = {"fd_eval_us": {"ctjax_single": 100.0, "ctjax_single_fixed_params": None},
           "rk4_step_us": {"ctjax_b1024": 30.0, "ctjax_single": None}, "id_us": {},
           "peers": {}, "compile_s": {"fd_single": 4.0},
           "rollout": {"steps": None, "forward_s": None, "grad_s": None, "valid_steps": None},
           "grad_over_forward": None}
    text = bench.table(out)
    assert "not measured in this mode" in text
    assert "None" not in text


def test_machine_names_the_vector_extensions(tmp_path):
    """``machine()["vector_extensions"]``: the avx flags of /proc/cpuinfo (here a written one),
    and the platform's name where there is no such file."""
    import platform

    bench = _bench_module()
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx fma avx2 avx512f avx512_vnni avx512bw\n")
    assert bench.vector_extensions(str(cpuinfo)) == ["avx", "avx2", "avx512_vnni", "avx512bw", "avx512f"]
    assert bench.vector_extensions(str(tmp_path / "absent")) == [platform.machine() or platform.processor()
                                                                 or "unknown"]
    assert isinstance(bench.machine()["vector_extensions"], list)
