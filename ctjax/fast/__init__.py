"""Fast path: structured, closed-form kinematics and dynamics of the CT-3RPRS.

Drop-in replacements, with the same signatures and meaning, for

* :func:`ctjax.kinematics.forward_kinematics` → :func:`forward_kinematics`,
* :func:`ctjax.virtual_work.forward_dynamics` / :func:`ctjax.dynamics.reduced_model` →
  :func:`forward_dynamics` / :func:`reduced_model`,
* :func:`ctjax.simulation.state_derivative` / ``rk4_step`` → :func:`state_derivative` /
  :func:`rk4_step`,
* :func:`ctjax.inverse_dynamics.inverse_dynamics` → :func:`inverse_dynamics`,

plus ``*_batch`` versions over rows that run with the batch as the last axis internally.
The readable modules stay the reference (the paper's equations as written);
``tests/test_fast.py`` and ``tests/test_asymmetric.py`` check that this package agrees with
them to round-off, values and gradients.  The robot is the one of :mod:`ctjax.robot`;
conventions: ``docs/conventions.md``; design reasons: ``docs/performance.md``.

Modules, in the order data flows:

* :mod:`ctjax.fast._algebra` — vectors as tuples of arrays, small unrolled solves, fusion
  barriers, the batch layout (columns, chunks);
* :mod:`ctjax.fast.kinematics` — closed-form frames, loop residuals, the loop-closure
  velocity map in twist coordinates, forward kinematics;
* :mod:`ctjax.fast.dynamics` — body velocities, the reduced model, forward and inverse
  dynamics;
* :mod:`ctjax.fast.integrate` — the state derivative and RK4 steps.

Every unbatched function is ``jax.vmap``-able; float64 throughout.
"""

from ctjax.fast._algebra import (
    CHUNK,
    PACK_BYTES,
)
from ctjax.fast._algebra import _factor_small as _factor_small
from ctjax.fast._algebra import _pack as _pack
from ctjax.fast._algebra import _solve as _solve
from ctjax.fast._algebra import _solve_t as _solve_t
from ctjax.fast.dynamics import (
    forward_dynamics,
    forward_dynamics_batch,
    inverse_dynamics,
    inverse_dynamics_batch,
    reduced_model,
    reduced_model_fast,
)
from ctjax.fast.integrate import (
    rk4_carried_rows,
    rk4_interval_batch,
    rk4_interval_jacobian_batch,
    rk4_law_batch,
    rk4_step,
    rk4_step_batch,
    rk_stages_rows,
    state_derivative,
    state_jacobian_rows,
    warm_rows,
    warm_xp,
)
from ctjax.fast.kinematics import _cfg as _cfg
from ctjax.fast.kinematics import _geometry as _geometry
from ctjax.fast.kinematics import _wrench_rows as _wrench_rows
from ctjax.fast.kinematics import (
    forward_kinematics,
    forward_kinematics_batch,
    loop_residual,
    passive_constraint_jacobian,
    singularity_measure,
)

__all__ = [
    "forward_kinematics", "forward_dynamics", "reduced_model", "reduced_model_fast",
    "state_derivative", "rk4_step", "rk4_law_batch", "inverse_dynamics", "loop_residual",
    "singularity_measure", "passive_constraint_jacobian",
    "forward_kinematics_batch", "forward_dynamics_batch", "rk4_step_batch", "rk4_interval_batch",
    "rk4_interval_jacobian_batch", "state_jacobian_rows",
    "inverse_dynamics_batch", "rk_stages_rows", "rk4_carried_rows", "warm_rows", "warm_xp", "CHUNK", "PACK_BYTES",
]
# Internals that tests read: _cfg, _geometry, _wrench_rows, _factor_small, _solve, _solve_t, _pack.
