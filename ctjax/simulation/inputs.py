"""What drives a simulation: effort tables, feedback laws, the initial state.

Inputs are actuator efforts ``[T1, T2, T3, F1, F2, F3]`` (N·m about the beta axes, N
along the rails) tabulated over time (linear interpolation, held constant beyond the
table), plus an optional feedback law ``feedback(t, x, args) -> (6,)`` added to them and
evaluated at every RK stage (continuous-time control), e.g. :func:`pd_feedback`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ctjax.backend import backend
from ctjax.geometry import home_configuration
from ctjax.params import Params
from ctjax.program_store import stored

__all__ = ["Feedback", "interpolate_efforts", "pd_feedback", "initial_state", "default_x0", "close_loops"]

Feedback = Callable[..., jax.Array]

DEFAULT_B = 0.35  # m: the default initial state rests at home with every b_i at this value


def default_x0() -> jax.Array:
    """Rest at the ``docs/conventions.md`` home pose with ``b = 0.35`` m (12,)."""
    return jnp.asarray(np.concatenate([np.zeros(3), np.full(3, DEFAULT_B), np.zeros(6)]))


def interpolate_efforts(table_t: jax.Array, table_u: jax.Array, t: jax.Array) -> jax.Array:
    """Efforts (6,) at time ``t`` (s), linear between rows of ``table_u`` (K, 6) at
    ``table_t`` (K,) (strictly increasing), held at the end values outside the table."""
    return jax.vmap(lambda col: jnp.interp(t, table_t, col), in_axes=1)(table_u)


@functools.cache
def pd_feedback(path: Callable[[jax.Array], jax.Array]) -> Feedback:
    """PD tracking law around a desired actuator path ``Xa_d(t)`` (6,):

    ``u_fb = Kp (Xa_d − Xa) + Kd (Ẋa_d − Ẋa)`` with ``args = (Kp (6,), Kd (6,))``
    (N·m/rad, N·m·s/rad for the revolute axes; N/m, N·s/m for the rails).  Added to
    a feed-forward table (e.g. inverse dynamics along the same path) it is the
    "feed-forward plus tracking feedback" of the Fig. 9–12 pipeline.  Cached, so the
    same ``path`` gives the same function object (and jit reuses its compilation).
    """

    def law(t, x, args):
        Kp, Kd = args
        xa_d, xad_d = jax.jvp(path, (t,), (jnp.ones_like(t),))
        return Kp * (xa_d - x[:6]) + Kd * (xad_d - x[6:])

    law.__name__ = f"pd_feedback({getattr(path, '__name__', 'path')})"
    return law


def efforts_row(table_t, feedback):
    """``efforts(t, x, (table_u, fb_args)) -> (6,)``: the table plus the feedback law."""
    def fn(t, x, data):
        table_u, fb_args = data
        u = interpolate_efforts(table_t, table_u, t)
        if feedback is not None:
            u = u + (feedback(t, x) if fb_args is None else feedback(t, x, fb_args))
        return u

    return fn


def efforts_fn(table_t, table_u, feedback, fb_args):
    """``efforts(t, x) -> (6,)`` of one trajectory (:func:`efforts_row` with its data)."""
    fn = efforts_row(table_t, feedback)
    return lambda t, x: fn(t, x, (table_u, fb_args))


def initial_state(
    params: Params, x0: jax.Array | None = None, xp_guess: jax.Array | None = None,
    dynamics: str = "fast",
) -> tuple[jax.Array, jax.Array]:
    """Initial state (12,) and its closed passive configuration (18,).

    ``x0`` defaults to rest at the ``docs/conventions.md`` home pose with ``b = 0.35`` m.
    The passive coordinates come from forward kinematics started at ``xp_guess`` or at
    the home pose at the mean of ``b``; the result is not checked here (see
    ``SimulationResult``).  ``dynamics``: whose forward kinematics (``"fast"`` or
    ``"reference"``, :func:`ctjax.backend.backend`; the same root to round-off).
    """
    if x0 is None:
        x0 = default_x0()
    x0 = jnp.asarray(x0, dtype=jnp.float64)
    return x0, _head(close_loops(params, _head(x0, 6), xp_guess, dynamics).q, 18)


def _head(a, n):
    """``a[:n]``, cut on the host when ``a`` is concrete (a device slice compiles a program)."""
    return a[:n] if isinstance(a, jax.core.Tracer) else jnp.asarray(np.asarray(a)[:n])


def close_loops(params: Params, xa, guess=None, dynamics: str = "fast"):
    """Forward kinematics at actuators ``xa`` (6,) (rad, m) from ``guess`` (18,) (None: the home
    pose at the mean of ``b``): the :class:`~ctjax.KinematicsSolution` of the backend
    ``dynamics``, compiled once per process and kept in the program store (one program with
    and without a guess).  Check ``converged`` (it does not raise)."""
    home = guess is None
    guess = np.zeros(18) if home else guess
    return _fk_jit(dynamics)(params, jnp.asarray(xa, jnp.float64), jnp.asarray(guess, jnp.float64),
                             home)


# Jitted once (eager forward kinematics would retrace its Newton loops on every call), the traced
# program kept on disk (ctjax/program_store.py).
@functools.cache
def _fk_jit(dynamics: str):
    fk = backend(dynamics).forward_kinematics

    def close(params, xa, guess, home):
        start = jnp.where(home, home_configuration(params, jnp.mean(xa[3:]), check=False)[:18], guess)
        return fk(params, xa, start)

    return stored(close, name="close_loops", key=dynamics)
