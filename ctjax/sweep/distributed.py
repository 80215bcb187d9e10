"""Several processes, one sweep: ``jax.distributed`` set up from flags or the cluster's own variables.

Each process computes the chunks ``k`` with ``k % process_count == process_index`` on its own
devices and writes them itself; process 0 creates (or checks) the store first and tells the
others whether to go on (:func:`broadcast_verdict`), and marks the store complete at the end.
"""

from __future__ import annotations

import os
import re

import jax
import numpy as np

__all__ = ["initialize_distributed", "cluster_detected", "broadcast_verdict"]

# A launcher that started several tasks of one job step: jax.distributed.initialize() with no
# arguments reads the coordinator, task count and task id from these (its cluster detection).
_CLUSTER_TASKS = ("SLURM_STEP_NUM_TASKS", "OMPI_COMM_WORLD_SIZE")


def cluster_detected() -> bool:
    """True inside a multi-task SLURM job step (``srun``) or an Open MPI launch (``mpirun``)."""
    for var in _CLUSTER_TASKS:
        try:
            if int(os.environ.get(var, "1")) > 1:
                return True
        except ValueError:
            continue
    return False


def initialize_distributed(coordinator: str | None = None, num_processes: int | None = None,
                           process_id: int | None = None) -> bool:
    """Start ``jax.distributed`` when asked, or when a cluster launch is detected.

    ``coordinator`` ``"HOST:PORT"`` (process 0 listens there), ``num_processes`` N and
    ``process_id`` I (0 <= I < N) go together; with none of them,
    ``jax.distributed.initialize()`` detects them itself under SLURM or Open MPI
    (:func:`cluster_detected`) and a single process runs otherwise.  Call it before any JAX
    computation.  On CPU the processes' collectives go through gloo.  Returns whether
    ``jax.distributed`` was started.
    """
    given = [a is not None for a in (coordinator, num_processes, process_id)]
    if any(given) and not all(given):
        raise ValueError("--coordinator HOST:PORT, --num-processes N and --process-id I go together "
                         "(or give none of them: a SLURM or Open MPI launch is detected)")
    if not any(given) and not cluster_detected():
        return False
    if all(given):
        if not re.fullmatch(r"\[?[\w.:-]+\]?:\d+", coordinator or ""):
            raise ValueError(f"--coordinator must be HOST:PORT, got {coordinator!r}")
        if num_processes < 1:
            raise ValueError(f"--num-processes must be at least 1, got {num_processes}")
        if not 0 <= process_id < num_processes:
            raise ValueError(f"--process-id must lie in 0..{num_processes - 1}, got {process_id}")
    # Read by the CPU client only, which JAX creates after this: GPUs keep their own collectives.
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    if all(given):
        jax.distributed.initialize(coordinator, num_processes, process_id)
    else:
        jax.distributed.initialize()
    return True


def broadcast_verdict(code: int) -> int:
    """Process 0's ``code`` on every process (a collective: every process must call it)."""
    if jax.process_count() == 1:
        return int(code)
    from jax.experimental import multihost_utils

    return int(multihost_utils.broadcast_one_to_all(np.int32(code)))
