"""Forward simulation of the reduced model (Eq. 36): state ``x = [Xa, Ẋa]`` (12,).

The passive coordinates are recovered from the loop constraints at every evaluation
(forward kinematics warm-started from the last one), so the loop never drifts open.
Which implementation of the model runs is one option, ``dynamics="fast" | "reference"``,
resolved by :func:`ctjax.backend.backend` (the same model to round-off).

Modules, one concern each:

* :mod:`~ctjax.simulation.inputs`: effort tables, feedback laws (:func:`pd_feedback`),
  the initial state;
* :mod:`~ctjax.simulation.result`: :class:`SimulationResult` and the status codes;
* :mod:`~ctjax.simulation.screen`: the per-step failure screen (singularity, kinematics,
  non-finite);
* :mod:`~ctjax.simulation.fixed`: fixed-step RK4, :func:`rollout` (unbatched,
  jit/vmap/grad-able, checkpointed per block of steps);
* :mod:`~ctjax.simulation.adaptive`: Dormand–Prince 5(4), :func:`rollout_adaptive` and its
  batch form ``rollout_adaptive_rows``;
* :mod:`~ctjax.simulation.batch`: the batched front end :func:`simulate` (one rollout of B
  rows over states, inputs and ``Params``, chunks, device meshes).

The step API, :func:`state_derivative` and :func:`rk4_step` (the reference formulation),
comes from :mod:`ctjax.backend`.  The paper's Fig. 9–12 pipeline (``paper_forward_check``
and its helpers) lives in :mod:`ctjax.paper`; its names stay importable from here.

Every trajectory carries a status (:data:`STATUS_NAMES`): when a step fails the
trajectory is frozen at its last good state with ``jnp.where`` (so no NaN reaches later
steps or other members of a batch), its status and stop time are recorded, and every row
up to the failure is kept (``valid`` marks them).
"""

from __future__ import annotations

from ctjax._deprecation import deprecated_attribute as _deprecated_attribute
from ctjax.backend import BACKENDS, ROWS_PER_CALL, rk4_step, state_derivative
from ctjax.simulation.adaptive import rollout_adaptive
from ctjax.simulation.batch import simulate
from ctjax.simulation.fixed import rollout
from ctjax.simulation.inputs import Feedback, initial_state, interpolate_efforts, pd_feedback
from ctjax.simulation.result import (
    SINGULAR_COND,
    STATUS_KINEMATICS,
    STATUS_NAMES,
    STATUS_NONFINITE,
    STATUS_OK,
    STATUS_SINGULAR,
    STATUS_STEP_BUDGET,
    SimulationResult,
    status_name,
)

__all__ = [
    "state_derivative", "rk4_step",
    "STATUS_OK", "STATUS_SINGULAR", "STATUS_KINEMATICS", "STATUS_NONFINITE",
    "STATUS_STEP_BUDGET", "STATUS_NAMES", "SINGULAR_COND", "BACKENDS", "ROWS_PER_CALL",
    "Feedback", "SimulationResult", "interpolate_efforts", "pd_feedback", "initial_state",
    "rollout", "rollout_adaptive", "simulate", "status_name",
    # the paper's pipeline, from ctjax.paper (loaded on first use)
    "PaperCheck", "paper_forward_check", "paper_pd_gains", "growth_rate_fit",
    "linearised_growth_rates", "write_paper_check",
]

_PAPER = ("PaperCheck", "paper_forward_check", "paper_pd_gains", "growth_rate_fit",
          "linearised_growth_rates", "write_paper_check")

_old = _deprecated_attribute("ctjax.simulation", {
    "COND_MAX": ("ctjax.simulation.SINGULAR_COND", lambda: SINGULAR_COND),
    "DYNAMICS": ("ctjax.backend.BACKENDS", lambda: BACKENDS),
}, stacklevel=4)


def __getattr__(name: str):
    if name in _PAPER:  # an edge module: imported when first asked for
        import ctjax.paper

        return getattr(ctjax.paper, name)
    return _old(name)
