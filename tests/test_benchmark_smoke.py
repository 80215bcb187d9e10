"""Issue 6: the benchmark runs end to end in CI (``benchmarks/run.py --tiny``), every key of
its JSON present.  No timing is asserted (speed is measured by the benchmark, not by tests);
accuracy is: the fast path's forward dynamics equals the reference at the benchmark's state.

Its own file so that pytest-xdist (``--dist loadfile``) runs it beside the heavy test files:
the run is compile-bound, about 3 min on a 2-core machine.  ``CTJAX_BENCH_SMOKE=0`` skips it.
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


@pytest.mark.skipif(os.environ.get("CTJAX_BENCH_SMOKE") == "0", reason="CTJAX_BENCH_SMOKE=0")
@pytest.mark.timeout(900)  # the subprocess's own limit governs: ~3 min idle, >6 min under load
def test_benchmark_smoke(tmp_path):
    out = tmp_path / "bench.json"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    run = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "run.py"), "--tiny",
                          "--json", str(out)], capture_output=True, text=True, env=env,
                         timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    data = json.loads(out.read_text())
    for key in ("ctjax_single", "ctjax_b64", "ctjax_b1024", "ctjax_b4096", "mujoco_forward",
                "pinocchio"):
        assert key in data["fd_eval_us"], key
    for key in ("ctjax_b1024", "mujoco_rk4", "mujoco_rollout"):
        assert key in data["rk4_step_us"], key
    assert data["grad_over_forward"] > 0
    # the timed rollout stays in the workspace (a failed one turns NaN, and NaN steps are cheap)
    assert data["rollout"]["valid_steps"] == data["rollout"]["steps"]
    assert data["compile_s"] and "machine" in data
    assert data["fd_max_abs_diff_vs_reference"] < FD_AGREE
    assert "| quantity |" in run.stdout


def test_quick_table_names_what_it_skips():
    """``--quick`` leaves out the rollout gradient (its compile alone is ~40 s): the keys stay,
    null, and the table says the row was not measured instead of printing "None-step"."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import run as bench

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
