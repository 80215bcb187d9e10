"""What a simulation returns: :class:`SimulationResult` and its status codes.

Every trajectory carries a status (:data:`STATUS_NAMES`): when a step fails (non-finite
state, kinematics not converged, ``cond(J_p)`` above the threshold) the trajectory is
frozen at its last good state, its status and stop time are recorded, and every row up
to the failure is kept (``valid`` marks them).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np

__all__ = [
    "STATUS_OK", "STATUS_SINGULAR", "STATUS_KINEMATICS", "STATUS_NONFINITE",
    "STATUS_STEP_BUDGET", "STATUS_NAMES", "SINGULAR_COND", "SimulationResult", "status_name",
]

STATUS_OK = 0
STATUS_SINGULAR = 1      # cond(J_p) above cond_max: too close to a singular configuration
STATUS_KINEMATICS = 2    # forward kinematics did not converge (the loop cannot close)
STATUS_NONFINITE = 3     # the state or the accelerations became inf/NaN
STATUS_STEP_BUDGET = 4   # adaptive integrator: step budget exhausted / step size underflow
STATUS_NAMES: tuple[str, ...] = (
    "ok", "singular", "kinematics_not_converged", "non_finite", "step_budget_exhausted",
)

#: Default ``cond_max`` of the simulators: ``cond(J_p)`` at or above which a state stops a
#: trajectory with ``STATUS_SINGULAR``.  About 20 at home, about 150 within 5 mm of the
#: stretched-lower-link boundary (``b → r_o + l_d``); 1e5 flags only a true singularity.
#: (The workspace map's stricter "too close to singular" threshold is
#: :data:`ctjax.workspace.WORKSPACE_COND`, 1000.)
SINGULAR_COND = 1e5


def status_name(code: int) -> str:
    """Name of a status code (see :data:`STATUS_NAMES`)."""
    return STATUS_NAMES[int(code)]


class SimulationResult(NamedTuple):
    """Output of a simulation (leading batch axes ``...`` for :func:`ctjax.simulate`).

    ``t`` (T,) s, the output times; ``x`` (..., T, 12) states ``[Xa, Ẋa]``;
    ``xp`` (..., T, 18) passive coordinates (``docs/conventions.md`` order); ``residual``
    (..., T) loop-closure max-norm (m); ``valid`` (..., T) rows reached before any
    failure; ``status`` (...,) int code (:data:`STATUS_NAMES`); ``t_stop`` (...,) s, the
    time of the last good row (the end time when ``status == 0``); ``n_steps`` (...,)
    accepted integration steps.  Rows after a failure repeat the last good state.
    """

    t: jax.Array
    x: jax.Array
    xp: jax.Array
    residual: jax.Array
    valid: jax.Array
    status: jax.Array
    t_stop: jax.Array
    n_steps: jax.Array

    @property
    def ok(self) -> jax.Array:
        return self.status == STATUS_OK

    def status_names(self) -> list[str] | str:
        s = np.asarray(self.status)
        names = [STATUS_NAMES[int(c)] for c in s.reshape(-1)]
        return names[0] if s.ndim == 0 else names
