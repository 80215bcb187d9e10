"""The motion of a sweep: the desired path from its table, the PD gains, the per-trajectory metrics.

The desired path ``Xa_d(t)`` is the cubic Hermite interpolant of the tabulated positions and
rates (columns ``t, beta1..b3, dbeta1..db3``, as ``ctjax paper-path`` writes them), so its
derivative, which :func:`ctjax.pd_feedback` takes by forward-mode autodiff, is continuous and
equals the tabulated rates at the rows; it is held at the end values outside the table.
"""

from __future__ import annotations

import functools
import hashlib

import jax
import jax.numpy as jnp
import numpy as np

import ctjax
from ctjax.simulation import paper_pd_gains
from ctjax.sweep.spec import DESIRED_COLUMNS, EFFORT_NAMES

__all__ = ["hermite_path", "pd_gains", "MotionModel", "write_path_tables"]


def write_path_tables(folder, t, path: str = "eq42", params=None) -> None:
    """A sweep's ``[motion]`` inputs for tracking one of the paper's paths, in ``folder``:
    ``X.csv``, the path ``path`` (:func:`ctjax.trajectories.sample`) at the times ``t`` (s),
    positions and rates as ``ctjax paper-path`` writes them, and ``E.csv``, its virtual-work
    feed-forward (Eq. 40) for ``params`` (default the paper's robot) as ``t, T1..F3``."""
    from pathlib import Path

    from ctjax.io import write_table
    from ctjax.trajectories import sample

    folder = Path(folder)
    t = np.asarray(t, dtype=np.float64)
    s = sample(path, t)
    u = np.asarray(ctjax.inverse_dynamics_path(ctjax.Params.paper() if params is None else params,
                                               s.xa, s.xad, s.xadd).efforts)
    x = np.concatenate([np.asarray(s.xa), np.asarray(s.xad)], axis=1)
    write_table(folder / "X.csv", {"t": t} | {n: x[:, i] for i, n in enumerate(DESIRED_COLUMNS[1:])})
    write_table(folder / "E.csv", {"t": t} | {n: u[:, i] for i, n in enumerate(EFFORT_NAMES)})


def hermite_path(t_tab: np.ndarray, xa: np.ndarray, xad: np.ndarray):
    """``path(t) -> Xa_d (6,)``: cubic Hermite through ``xa`` (K, 6) with slopes ``xad``
    (K, 6) at the strictly increasing times ``t_tab`` (K,), s; clamped outside the table."""
    t_tab, xa, xad = (jnp.asarray(a, jnp.float64) for a in (t_tab, xa, xad))
    last = t_tab.shape[0] - 2

    def path(t):
        # where, not clip: clip's derivative is 1/2 at the end points (t = t_tab[0] included).
        tc = jnp.where(t < t_tab[0], t_tab[0], jnp.where(t > t_tab[-1], t_tab[-1], t))
        i = jnp.clip(jnp.searchsorted(t_tab, tc, side="right") - 1, 0, last)
        h = t_tab[i + 1] - t_tab[i]
        s = (tc - t_tab[i]) / h
        s2, s3 = s * s, s * s * s
        return ((2 * s3 - 3 * s2 + 1) * xa[i] + (s3 - 2 * s2 + s) * h * xad[i]
                + (-2 * s3 + 3 * s2) * xa[i + 1] + (s3 - s2) * h * xad[i + 1])

    path.__name__ = "desired_path"
    return path


def pd_gains(spec) -> tuple[np.ndarray, np.ndarray] | None:
    """``(Kp, Kd)`` (6,) each for the spec's PD loop, or None in open loop.

    From ``motion.kp``/``kd`` as given, or by :func:`ctjax.simulation.paper_pd_gains` from
    ``omega``, ``zeta`` and the reduced inertia M̃ of the nominal robot at the nominal initial
    state: the controller is designed for the nominal robot, whatever the sampled one is.
    Raises ValueError when the nominal robot does not assemble there.
    """
    if not spec.feedback:
        return None
    if spec.kp is not None:
        return spec.kp, spec.kd
    xa0 = jnp.asarray(spec.x0[:6])
    sol = jax.jit(ctjax.forward_kinematics)(spec.params, xa0)
    if not bool(sol.converged):
        raise ValueError(f"{spec.path}: the nominal robot does not assemble at the nominal initial "
                         f"state (loop-closure residual {float(sol.residual):.3e} m); check "
                         f"[initial], motion.desired and [params]")
    Kp, Kd = paper_pd_gains(spec.params, spec.omega, spec.zeta, jnp.concatenate([sol.xp, xa0]))
    return np.asarray(Kp), np.asarray(Kd)


class MotionModel:
    """What one sweep simulates and measures, built once so every chunk reuses one program.

    ``feedback``: the :func:`ctjax.pd_feedback` law (None in open loop); ``gains``: its
    ``(Kp, Kd)``; ``metrics(x (B, T, 12), valid (B, T), t (T,))`` -> ``(peak |effort| (B, 6),
    max |Xa − Xa_d| (B, 6) or None)`` over the valid rows (NaN where none is valid).
    """

    def __init__(self, spec):
        gains = pd_gains(spec)
        self.gains = None if gains is None else tuple(jnp.asarray(g) for g in gains)
        self.table, self.path, self.feedback, self._metrics = _functions(
            _key(spec.efforts), None if spec.desired is None else _key(spec.desired), gains is not None)

    def metrics(self, x, valid, t):
        return self._metrics(x, valid, t, self.gains)


_TABLES: dict[bytes, tuple[np.ndarray, ...]] = {}


def _key(arrays) -> bytes:
    """A hashable stand-in for a tuple of tables (kept in ``_TABLES``): their digest."""
    h = hashlib.sha256()
    for a in arrays:
        h.update(str(np.shape(a)).encode() + np.ascontiguousarray(a, dtype=np.float64).tobytes())
    key = h.digest()
    _TABLES[key] = tuple(np.asarray(a, dtype=np.float64) for a in arrays)
    return key


@functools.lru_cache(maxsize=16)
def _functions(efforts_key: bytes, desired_key: bytes | None, feedback: bool):
    """The table, path, feedback law and jitted metrics of one motion: the same function
    objects for the same tables, so a second sweep in a process reuses the compiled programs."""
    table = tuple(jnp.asarray(a) for a in _TABLES[efforts_key])
    path = None if desired_key is None else hermite_path(*_TABLES[desired_key])
    law = _NamedLaw(ctjax.pd_feedback(path), f"pd_feedback(hermite_path {desired_key.hex()})") if feedback else None
    return table, path, law, jax.jit(functools.partial(_metrics, table, path, law))


class _NamedLaw:
    """A feedback law whose ``repr`` is its content (the desired table's SHA-256), not its
    address: the simulation's programs, which close over the table, are then kept on disk by
    :mod:`ctjax.program_store` under that name, and the next process loads them."""

    def __init__(self, law, name: str):
        self._law, self._name = law, name

    def __call__(self, t, x, args):
        return self._law(t, x, args)

    def __repr__(self) -> str:
        return self._name


def _metrics(table, path, feedback, x, valid, t, gains):
    table_t, table_u = table

    def effort(ti, xi):
        u = ctjax.interpolate_efforts(table_t, table_u, ti)
        return u if feedback is None else u + feedback(ti, xi, gains)

    u = jax.vmap(jax.vmap(effort, in_axes=(0, 0)), in_axes=(None, 0))(t, x)
    mask = valid[..., None]
    any_valid = jnp.any(valid, axis=1)[:, None]
    peak = jnp.where(any_valid, jnp.max(jnp.where(mask, jnp.abs(u), -jnp.inf), axis=1), jnp.nan)
    if path is None:
        return peak, None
    err = jnp.abs(x[..., :6] - jax.vmap(path)(t)[None])
    track = jnp.where(any_valid, jnp.max(jnp.where(mask, err, -jnp.inf), axis=1), jnp.nan)
    return peak, track
