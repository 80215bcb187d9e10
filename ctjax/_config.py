"""Runtime policy, applied when ctjax is imported: float64 always, one XLA CPU intra-op thread.

Precision.  Closed-loop dynamics needs float64 (Newton tolerances of 1e-12, round-off
agreement between two formulations).  Importing ctjax enables ``jax_enable_x64``; every
public entry point calls :func:`ensure_x64`, so a user who turns it off again gets an error,
never silent float32 results.

Threads.  jaxlib 0.10's CPU LAPACK kernels (the LU behind ``jnp.linalg.solve``, the SVD)
split a large enough batch across XLA's intra-op thread pool and then block the calling pool
thread until the pieces finish.  When every pool thread is blocked that way at once (two
independent solves in one program on a 2-thread pool suffice) nobody runs the pieces: the
jitted call never returns, with all threads idle.  ctjax's vmapped paths hit this on a 2-core
machine in 6 runs out of 6 (``inverse_dynamics_path`` along Eq. 41).  With one intra-op thread
the kernels run the batch inline, so ctjax sets ``PJRT_NPROC=1`` before JAX creates its CPU
client, unless the user has set ``PJRT_NPROC`` already (their choice is kept, at their risk).
Batch parallelism across cores is still available through several CPU devices
(``jax_num_cpu_devices`` and ``ctjax.simulate(..., mesh=...)``).

Compile time.  ctjax's kernels are long chains of scalar element-wise code over the batch
(unrolled 6×6 eliminations, closed-form frames), thousands of fusions per program.  XLA:CPU's
MLIR fusion emitters take about twice as long to compile them as the classic LLVM IR emitters,
for the same run time (measured: forward-dynamics gradient 9.8 → 5.0 s, one RK4 step's
gradient 83 → 56 s; ``benchmarks/README.md``).  So ctjax adds
``--xla_cpu_use_fusion_emitters=false`` to ``XLA_FLAGS`` before JAX starts, unless the user
has set that flag already (their choice is kept).
"""

import os
import warnings

_SET_BY_CTJAX = "PJRT_NPROC" not in os.environ
os.environ.setdefault("PJRT_NPROC", "1")
_FUSION_FLAG = "--xla_cpu_use_fusion_emitters"
if _FUSION_FLAG not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + f" {_FUSION_FLAG}=false").strip()

import jax  # noqa: E402  (after PJRT_NPROC, which JAX reads when it creates the CPU client)

jax.config.update("jax_enable_x64", True)


class PrecisionError(RuntimeError):
    """Raised when JAX's 64-bit mode has been switched off after importing ctjax."""


class RuntimeThreadsWarning(RuntimeWarning):
    """JAX's CPU client was created before ctjax could limit it to one intra-op thread."""


def backend_started() -> bool:
    """Whether JAX has created its backends (after which thread and device counts are fixed)."""
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except Exception:  # a JAX without this private helper: nothing to check
        return False


if _SET_BY_CTJAX and backend_started():
    warnings.warn(
        "JAX's CPU backend was started before ctjax was imported, so ctjax could not limit it to one "
        "intra-op thread (PJRT_NPROC=1); jaxlib 0.10's batched LAPACK kernels can then deadlock (a "
        "jitted call that never returns). Import ctjax before running any JAX computation, or set "
        "PJRT_NPROC=1 in the environment.",
        RuntimeThreadsWarning,
        stacklevel=2,
    )


def ensure_x64() -> None:
    """Raise :class:`PrecisionError` unless ``jax_enable_x64`` is on."""
    if not jax.config.jax_enable_x64:
        raise PrecisionError(
            "ctjax needs float64: jax_enable_x64 was switched off after importing ctjax. "
            "Remove the jax.config.update('jax_enable_x64', False) call (or the "
            "JAX_ENABLE_X64=0 setting)."
        )
