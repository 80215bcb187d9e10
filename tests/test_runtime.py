"""Runtime policy (``ctjax/runtime.py``): importing ctjax changes nothing but float64;
``ctjax.configure()`` sets one XLA CPU intra-op thread, so that jaxlib's batched LAPACK kernels
cannot deadlock, and keeps compiled programs in an on-disk cache that a corrupt entry cannot
break.

These tests run fresh interpreters, because the thread count is fixed when JAX creates its
CPU client, once per process."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

# Two independent batched 18x18 solves per call, 200 calls.  Without PJRT_NPROC=1 this program
# never finished within 40 s in 6 runs out of 6 on the 2-core development machine with jaxlib
# 0.10 (it takes under 1 s when it does finish), so the limit below separates a deadlock from
# slowness.
DEADLOCK_PROGRAM = textwrap.dedent("""
    import ctjax
    ctjax.configure(cache=False)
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


def _clean_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PJRT_NPROC", "NPROC", "XLA_FLAGS", "CTJAX_CACHE_DIR")}
    return env | extra


def _python(code: str, *args: str, **env: str) -> str:
    out = subprocess.run([sys.executable, "-c", code, *args], env=_clean_env(**env), capture_output=True,
                         text=True, timeout=LIMIT_S)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout.strip()


def test_import_leaves_the_runtime_alone_and_configure_sets_it_unless_the_user_chose():
    code = "import os, ctjax; print(os.environ.get('PJRT_NPROC'), os.environ.get('XLA_FLAGS'))"
    assert _python(code) == "None None"  # import: nothing but float64
    code = "import os, ctjax; ctjax.configure(cache=False); print(os.environ['PJRT_NPROC'])"
    assert _python(code) == "1"
    assert _python(code, PJRT_NPROC="3") == "3"


def test_import_enables_float64():
    assert _python("import ctjax, jax.numpy as jnp; print(jnp.zeros(2).dtype)") == "float64"


def test_batched_lapack_solves_do_not_deadlock():
    assert _python(DEADLOCK_PROGRAM) == "done"


# The reference inverse dynamics along Eq. 42 (2001 rows) in a process with two CPU devices, where
# a sweep or a ``mesh=`` simulation starts; its vmapped solves (batched LAPACK) hung there in 2
# runs of 2 before it solved one row per loop step.  (The hang was in running the program, so
# its compiled form may come from the cache.)
TWO_DEVICE_PATH = textwrap.dedent("""
    import ctjax
    ctjax.configure()
    import jax, numpy as np
    jax.config.update("jax_num_cpu_devices", 2)
    from ctjax.trajectories import sample
    s = sample("eq42", np.linspace(0.0, 1.0, 2001))
    r = ctjax.inverse_dynamics_path(ctjax.Params.paper(), s.xa, s.xad, s.xadd)
    print(bool(r.ok.all()), len(jax.devices()))
""")


def test_inverse_dynamics_along_a_path_finishes_on_two_devices():
    assert _python(TWO_DEVICE_PATH) == "True 2"


# One small ctjax program run twice in fresh processes with the cache in ``tmp_path``.
CACHED_PROGRAM = textwrap.dedent("""
    import ctjax, jax, jax.numpy as jnp
    folder = ctjax.configure()
    p = ctjax.Params.paper()
    xa = jnp.array([0.1, -0.05, 0.0, 0.36, 0.38, 0.34])
    sol = jax.jit(ctjax.forward_kinematics)(p, xa)
    print(folder, repr(float(sol.q[1])), bool(sol.converged))
""")


def test_cache_location_follows_the_environment(tmp_path):
    code = "import ctjax; print(ctjax.configure())"
    assert _python(code, CTJAX_CACHE_DIR=str(tmp_path / "c")) == str(tmp_path / "c")
    assert _python(code, CTJAX_CACHE_DIR="off") == "None"
    assert _python(code, XDG_CACHE_HOME=str(tmp_path / "x")) == str(tmp_path / "x" / "ctjax")


def test_a_corrupt_cache_entry_is_recompiled_not_trusted(tmp_path):
    cache = tmp_path / "cache"
    first = _python(CACHED_PROGRAM, CTJAX_CACHE_DIR=str(cache), PYTHONWARNINGS="ignore")
    entries = [p for p in Path(cache).rglob("*") if p.is_file()]
    assert entries, "the first run wrote no cache entry"
    for p in entries:  # every entry: truncated garbage of the same name
        p.write_bytes(b"\x00corrupt" * 3)
    second = _python(CACHED_PROGRAM, CTJAX_CACHE_DIR=str(cache), PYTHONWARNINGS="ignore")
    assert second == first  # same folder, bit-identical answer, converged
    third = _python(CACHED_PROGRAM, CTJAX_CACHE_DIR=str(cache), PYTHONWARNINGS="ignore")
    assert third == first


NOTICED_PROGRAM = textwrap.dedent("""
    import ctjax
    ctjax.configure()
    import jax, jax.numpy as jnp
    from ctjax.console import compile_notices
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)  # cache even this one
    with compile_notices("prog"):
        print(float(jax.jit(lambda x: jnp.sin(x) * 2.0)(1.0)))
""")


def test_a_command_that_loads_from_the_cache_prints_no_log_lines(tmp_path):
    """Inside ``compile_notices`` (every command), JAX's compile log is for the notices alone: a
    second run, whose program comes from the cache, leaves stderr empty (JAX logs each cache hit
    at WARNING level while ``jax_log_compiles`` is on)."""
    env = _clean_env(CTJAX_CACHE_DIR=str(tmp_path / "cache"), PYTHONWARNINGS="ignore")
    runs = [subprocess.run([sys.executable, "-c", NOTICED_PROGRAM], env=env, capture_output=True, text=True,
                           timeout=LIMIT_S) for _ in range(2)]
    assert all(r.returncode == 0 for r in runs), runs[-1].stderr[-3000:]
    assert runs[0].stdout == runs[1].stdout
    assert any(p.is_file() for p in (tmp_path / "cache").rglob("*")), "nothing was cached"
    assert runs[1].stderr == "", runs[1].stderr


def test_configure_warns_only_when_its_settings_came_too_late():
    """After JAX's backend started, ``configure()`` warns that its thread setting cannot apply,
    unless an earlier call set it before the start: the command line run inside a configured
    process (as the tests run it) has nothing to warn about."""
    code = textwrap.dedent("""
        import warnings, sys
        import jax.numpy as jnp
        import ctjax
        from ctjax.runtime import RuntimeThreadsWarning
        def warned():
            with warnings.catch_warnings(record=True) as w:
                warnings.simplefilter("always")
                ctjax.configure(cache=False)
            return any(issubclass(x.category, RuntimeThreadsWarning) for x in w)
        if sys.argv[1] == "late":
            jnp.ones(2).block_until_ready()      # the backend starts first
            print(warned())
        else:
            first = warned()                     # before the start: applied
            jnp.ones(2).block_until_ready()
            print(first, warned())
    """)
    assert _python(code, "late") == "True"
    assert _python(code, "early") == "False False"

