"""Runtime policy of ``ctjax._config``: one XLA CPU intra-op thread, so that jaxlib 0.10's
batched LAPACK kernels cannot deadlock (see the module docstring of ``ctjax/_config.py``).

Both tests run a fresh interpreter, because the thread count is fixed when JAX creates its
CPU client, once per process."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

# Two independent batched 18x18 solves per call, 200 calls.  Without PJRT_NPROC=1 this program
# never finished within 40 s in 6 runs out of 6 on the 2-core development machine (it takes
# under 1 s when it does finish), so the limit below separates a deadlock from slowness.
DEADLOCK_PROGRAM = textwrap.dedent("""
    import ctjax  # noqa: F401  (must come first: it sets PJRT_NPROC)
    import jax, jax.numpy as jnp

    @jax.jit
    def f(A, B, b):
        return jax.vmap(lambda a, bb, v: jnp.linalg.solve(a, v) + jnp.linalg.solve(bb, v))(A, B, b)

    k = jax.random.split(jax.random.PRNGKey(0), 3)
    A = jax.random.normal(k[0], (256, 18, 18)) + 5 * jnp.eye(18)
    B = jax.random.normal(k[1], (256, 18, 18)) + 5 * jnp.eye(18)
    b = jax.random.normal(k[2], (256, 18))
    for i in range(200):
        f(A + i, B, b).block_until_ready()
    print("done")
""")
LIMIT_S = 120  # compile ~1 s, run < 1 s; 120 s allows for a loaded CI machine


def _clean_env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in ("PJRT_NPROC", "NPROC")}


def test_import_sets_one_intra_op_thread_unless_the_user_chose():
    code = "import ctjax, os; print(os.environ['PJRT_NPROC'])"
    out = subprocess.run([sys.executable, "-c", code], env=_clean_env(), capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "1"
    mine = subprocess.run([sys.executable, "-c", code], env=_clean_env() | {"PJRT_NPROC": "3"},
                          capture_output=True, text=True, check=True)
    assert mine.stdout.strip() == "3"


def test_batched_lapack_solves_do_not_deadlock():
    out = subprocess.run([sys.executable, "-c", DEADLOCK_PROGRAM], env=_clean_env(), capture_output=True,
                         text=True, timeout=LIMIT_S)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "done"
