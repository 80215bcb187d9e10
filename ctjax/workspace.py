"""Workspace and singularity maps: batched inverse kinematics over a grid of poses.

The *constant-orientation workspace* is the set of platform positions ``Q = (xQ, yQ,
zQ)`` (m, world frame, y up) that the robot reaches at a given orientation
``(psiQ, thetaQ, phiQ)`` (rad, Euler angles of docs/conventions.md) **in its home working mode**
(every upper link above its hinge, every lower link below, ``sin(au_i) > 0`` and
``sin(ad_i) > 0``), with the actuators inside their limits
(``|beta_i| <= beta_max``, ``b_min <= b_i <= b_max``, from :class:`~ctjax.Params`)
and not too close to a singular configuration (condition number of ``J_p``,
:func:`ctjax.singularity_measure`, at most ``cond_max``).

Every grid node gets one status (``REASONS``), checked in this order:

* ``no_assembly``: no inverse-kinematics solve converged (loop residual stays above
  ``ctjax.kinematics.ACCEPT_TOL``) from any guess tried;
* ``other_mode``: a solve converged, but only in another working mode (a link
  flipped through its hinge);
* ``limits``: assembled in the home mode, an actuator outside its limits;
* ``singular``: assembled, inside the limits, ``cond(J_p) > cond_max``;
* ``reachable``: everything holds.

Guesses (for robustness): every node is first solved from the home pose; then a
continuation along grid lines (a breadth-first flood from the node nearest the home
position) re-solves each neighbour of a solved node warm-started from that node's
solution, so the map follows one continuous branch of solutions rather than
whatever branch Newton's method falls into from a distant guess.  Only nodes the
flood cannot reach keep their home-guess solution (and seed a flood of their own).

Nodes are cell centres of a regular grid, so the reachable volume is the number of
reachable nodes times the cell volume; it converges as the grid is refined.

The condition number of ``J_p`` depends on the units of ``q`` (m and rad mixed); the
default threshold :data:`WORKSPACE_COND` = 1000 marks poses where a unit actuator motion
error is amplified 50 times more than at the home pose (cond 20.6 there), well before
the solves themselves degrade (Newton still converges to 1e-13 m at cond ~1e6).  (The
simulators stop a trajectory only at a true singularity,
:data:`ctjax.simulation.SINGULAR_COND` = 1e5.)
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ctjax.geometry import home_configuration
from ctjax.kinematics import inverse_kinematics, singularity_measure
from ctjax.params import Params
from ctjax.program_store import stored

__all__ = [
    "REASONS", "REACHABLE", "NO_ASSEMBLY", "OTHER_MODE", "LIMITS", "SINGULAR",
    "WORKSPACE_COND", "COND_MAX", "WorkspaceMap", "SingularityWarning", "grid_axis", "workspace_map",
    "condition_numbers", "singularity_warning", "within_limits", "home_mode",
]

REASONS: tuple[str, ...] = ("reachable", "no_assembly", "other_mode", "limits", "singular")
REACHABLE, NO_ASSEMBLY, OTHER_MODE, LIMITS, SINGULAR = range(5)
WORKSPACE_COND = 1000.0  # default cond(J_p) above which a pose counts as too close to singular
COND_MAX = WORKSPACE_COND  # its old name (deprecated; removed in the next release)
_BATCH = 256       # one compiled batch size for every grid (padded), so no recompiles
_SMALL_BATCH = 32  # a second compiled size for the small fronts of the flood
_LIMIT_EPS = 1e-12  # rad / m: round-off allowance on the actuator limits
# Max-norm distance (m, rad) under which a home-guess solution at a node counts as the
# continuation of its neighbour's solution (grid steps move q by a few 0.01).
_SAME_BRANCH = 0.2
_MAX_TRIES = 2  # warm starts from two different solved neighbours before giving up


class SingularityWarning(UserWarning):
    """A motion passes close to a singular configuration (large cond(J_p))."""


class WorkspaceMap(NamedTuple):
    """Result of :func:`workspace_map`.

    ``x`` (nx,), ``y`` (ny,), ``z`` (nz,): grid node coordinates of Q, m (cell
    centres); ``orientations`` (K, 3): ``[psiQ, thetaQ, phiQ]`` rad; ``status``
    (K, nx, ny, nz) int codes into ``REASONS`` per orientation; ``combined`` (nx, ny,
    nz) the status over all orientations (``combine``); ``cond`` (K, nx, ny, nz)
    cond(J_p) where assembled in the home mode, NaN elsewhere; ``q`` (K, nx, ny, nz,
    24) configurations (NaN where not assembled in the home mode); ``cell_volume`` m³;
    ``cond_max`` the threshold used; ``combine`` ``"all"`` or ``"any"``.
    """

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    orientations: np.ndarray
    status: np.ndarray
    combined: np.ndarray
    cond: np.ndarray
    q: np.ndarray
    cell_volume: float
    cond_max: float
    combine: str

    @property
    def reachable(self) -> np.ndarray:
        """(nx, ny, nz) bool: reachable (over the orientations, per ``combine``)."""
        return self.combined == REACHABLE

    @property
    def volume(self) -> float:
        """Reachable volume, m³ (reachable nodes × cell volume)."""
        return float(self.reachable.sum()) * self.cell_volume

    def counts(self) -> dict[str, int]:
        """Number of grid nodes per status of ``combined``."""
        return {r: int((self.combined == k).sum()) for k, r in enumerate(REASONS)}

    def points(self) -> np.ndarray:
        """(nx, ny, nz, 3) node positions of Q, m."""
        return np.stack(np.meshgrid(self.x, self.y, self.z, indexing="ij"), axis=-1)


def grid_axis(lo: float, hi: float, n: int) -> np.ndarray:
    """``n`` cell centres of ``[lo, hi]`` split into ``n`` equal cells, (n,)."""
    if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
        raise ValueError(f"grid range must satisfy lo < hi, got [{lo}, {hi}]")
    if int(n) < 1:
        raise ValueError(f"grid size must be at least 1, got {n}")
    h = (hi - lo) / int(n)
    return lo + h * (np.arange(int(n)) + 0.5)


# ------------------------------------------------------------- batched kernels
@stored(name="workspace_ik")
def _ik_batch(params: Params, poses: jax.Array, guesses: jax.Array):
    sol = jax.vmap(lambda p, g: inverse_kinematics(params, p, g))(poses, guesses)
    return sol.q, sol.converged


@stored(name="workspace_cond")
def _cond_batch(params: Params, q: jax.Array) -> jax.Array:
    return jax.vmap(lambda qq: singularity_measure(params, qq))(q)


def _chunked(fn, params, *arrays, batch=_BATCH, small=None):
    """Apply a jitted batch kernel in fixed-size chunks of ``batch`` rows (the last one padded).

    With ``small`` (a second compiled size), a remainder of at most ``batch // 2`` rows runs in
    chunks of ``small`` rows instead of one padded chunk of ``batch``: a solve costs about the
    same per row at either size, so padding is the waste (a front of 40 rows: 2 calls of 32
    instead of one of 256)."""
    n = arrays[0].shape[0]
    arrays = [np.asarray(a) for a in arrays]
    sizes = [batch] * (n // batch)
    rest = n - batch * len(sizes)
    if rest:
        sizes += [small] * -(-rest // small) if small and rest <= batch // 2 else [batch]
    outs, start = [], 0
    for size in sizes:
        parts = [a[start:start + size] for a in arrays]
        start += size
        m = parts[0].shape[0]
        if m < size:
            parts = [np.concatenate([p, np.repeat(p[:1], size - m, axis=0)]) for p in parts]
        res = fn(params, *[jnp.asarray(p) for p in parts])
        res = res if isinstance(res, tuple) else (res,)
        outs.append([np.asarray(r)[:m] for r in res])
    if not outs:
        return None
    cat = [np.concatenate([o[k] for o in outs]) for k in range(len(outs[0]))]
    return cat if len(cat) > 1 else cat[0]


def home_mode(q: np.ndarray) -> np.ndarray:
    """True where ``q`` (..., 24) is in the home working mode (links not flipped)."""
    q = np.asarray(q)
    return np.all(np.sin(q[..., 12:18]) > 0, axis=-1) & np.all(np.isfinite(q), axis=-1)


def within_limits(params: Params, xa: np.ndarray) -> np.ndarray:
    """True where actuators ``xa`` (..., 6) are inside the limits of ``params``.

    ``beta`` is wrapped to (-π, π] first (a solve may land on ``beta + 2π``).
    """
    xa = np.asarray(xa)
    beta = np.mod(xa[..., :3] + np.pi, 2 * np.pi) - np.pi
    b = xa[..., 3:]
    bmax, bmin, betamax = (float(params.b_max), float(params.b_min), float(params.beta_max))
    return (np.all(np.abs(beta) <= betamax + _LIMIT_EPS, axis=-1)
            & np.all((b >= bmin - _LIMIT_EPS) & (b <= bmax + _LIMIT_EPS), axis=-1))


def _home_guess(params: Params) -> np.ndarray:
    b = float(np.clip(0.35, float(params.b_min), float(params.b_max)))
    return np.asarray(home_configuration(params, b, check=False))


def _one_orientation(params, x, y, z, rpy, cond_max, seed_xyz, batch):
    shape = (len(x), len(y), len(z))
    pts = np.stack(np.meshgrid(x, y, z, indexing="ij"), axis=-1).reshape(-1, 3)
    n = pts.shape[0]
    poses = np.concatenate([pts, np.tile(np.asarray(rpy, float), (n, 1))], axis=1)
    home = _home_guess(params)

    # 1. every node from the home pose
    q0, ok0 = _chunked(_ik_batch, params, poses, np.tile(home[6:], (n, 1)), batch=batch,
                       small=_SMALL_BATCH)
    good0 = ok0 & home_mode(q0)
    assembled = ok0.copy()

    # 2. continuation: breadth-first flood along grid lines, warm-started
    q = np.full((n, 24), np.nan)
    good = np.zeros(n, bool)
    tries = np.zeros(n, int)  # warm-started re-solves per node (bounded: cost)
    idx = np.arange(n).reshape(shape)
    seed_d = np.sum((pts - np.asarray(seed_xyz)) ** 2, axis=1)
    neighbours = []
    for axis in range(3):
        for step in (-1, 1):
            nb = np.roll(idx, -step, axis=axis)
            edge = [slice(None)] * 3
            edge[axis] = -1 if step == 1 else 0
            nb[tuple(edge)] = -1  # no wrap-around
            neighbours.append(nb.reshape(-1))
    neighbours = np.stack(neighbours, axis=1)  # (n, 6), -1 where off the grid

    while True:
        cand_seeds = np.nonzero(good0 & ~good)[0]
        if cand_seeds.size == 0:
            break
        if not good.any():
            # first flood: from the solvable node nearest the home position only
            cand_seeds = cand_seeds[[int(np.argmin(seed_d[cand_seeds]))]]
        q[cand_seeds] = q0[cand_seeds]
        good[cand_seeds] = True
        frontier = cand_seeds
        while frontier.size:
            src = np.repeat(frontier, 6)
            dst = neighbours[frontier].reshape(-1)
            keep = (dst >= 0) & ~good[np.maximum(dst, 0)]
            keep &= tries[np.maximum(dst, 0)] < _MAX_TRIES
            src, dst = src[keep], dst[keep]
            dst, first = np.unique(dst, return_index=True)
            src = src[first]
            if dst.size == 0:
                break
            # A home-guess solution next to the neighbour's (same branch) needs no
            # re-solve; only the others are warm-started from the neighbour.
            near = good0[dst] & (np.max(np.abs(q0[dst] - q[src]), axis=1) < _SAME_BRANCH)
            qn, okn = q0[dst].copy(), near.copy()
            redo = np.nonzero(~near)[0]
            tries[dst[redo]] += 1
            if redo.size:
                qn[redo], okn[redo] = _chunked(
                    _ik_batch, params, poses[dst[redo]], q[src[redo], 6:], batch=batch,
                    small=_SMALL_BATCH)
            assembled[dst] |= okn
            fine = okn & home_mode(qn)
            q[dst[fine]] = qn[fine]
            good[dst[fine]] = True
            frontier = dst[fine]

    # 3. classify
    status = np.where(assembled, OTHER_MODE, NO_ASSEMBLY)
    cond = np.full(n, np.nan)
    g = np.nonzero(good)[0]
    if g.size:
        cond[g] = _chunked(_cond_batch, params, q[g], batch=batch)
        inside = within_limits(params, q[g, 18:])
        status[g] = np.where(~inside, LIMITS, np.where(cond[g] > cond_max, SINGULAR, REACHABLE))
    return status.reshape(shape), cond.reshape(shape), q.reshape(shape + (24,))


def workspace_map(
    params: Params,
    x: Sequence[float] | np.ndarray,
    y: Sequence[float] | np.ndarray,
    z: Sequence[float] | np.ndarray,
    orientations: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
    *,
    cond_max: float = WORKSPACE_COND,
    combine: str = "all",
    batch: int = _BATCH,
) -> WorkspaceMap:
    """Reachable positions of Q over the grid ``x × y × z`` (m, world frame).

    Args:
      params: robot parameters; its ``b_min``, ``b_max``, ``beta_max`` are the limits.
      x, y, z: grid node coordinates (1-D, increasing, equally spaced; see
        :func:`grid_axis`).  The cell volume is the product of the spacings.
      orientations: ``[psiQ, thetaQ, phiQ]`` (3,) or a set of them (K, 3), rad.
      cond_max: largest admissible cond(J_p) (see the module docstring).
      combine: with several orientations, a node is reachable if it is reachable at
        ``"all"`` of them (the total-orientation workspace) or at ``"any"`` of them;
        its combined status is otherwise the first failing orientation's reason
        (``"all"``) or the mildest reason over the orientations (``"any"``).
      batch: inverse-kinematics batch size (one compile per size).

    Returns:
      :class:`WorkspaceMap`.
    """
    axes = []
    for name, a in (("x", x), ("y", y), ("z", z)):
        a = np.asarray(a, dtype=float).reshape(-1)
        if a.size == 0 or not np.all(np.isfinite(a)):
            raise ValueError(f"grid axis {name} must be a non-empty finite array")
        if a.size > 1:
            d = np.diff(a)
            if np.any(d <= 0) or np.ptp(d) > 1e-9 * max(abs(d[0]), 1e-300):
                raise ValueError(f"grid axis {name} must be increasing and equally spaced")
        axes.append(a)
    rpy = np.asarray(orientations, dtype=float)
    if rpy.ndim == 1:
        rpy = rpy[None]
    if rpy.ndim != 2 or rpy.shape[1] != 3 or rpy.shape[0] == 0 or not np.isfinite(rpy).all():
        raise ValueError(
            f"orientations must be [psiQ, thetaQ, phiQ] (3,) or (K, 3) finite, got {rpy.shape}")
    if combine not in ("all", "any"):
        raise ValueError(f"combine must be 'all' or 'any', got {combine!r}")
    if not cond_max > 1:
        raise ValueError(f"cond_max must exceed 1 (cond(J_p) >= 1), got {cond_max}")
    spacing = [float(a[1] - a[0]) if a.size > 1 else 1.0 for a in axes]
    home_xyz = _home_guess(params)[0:3]
    res = [_one_orientation(params, *axes, o, cond_max, home_xyz, batch) for o in rpy]
    status = np.stack([r[0] for r in res])
    if combine == "all":
        bad = status != REACHABLE
        first = np.argmax(bad, axis=0)
        combined = np.where(bad.any(axis=0),
                            np.take_along_axis(status, first[None], 0)[0], REACHABLE)
    else:
        # mildest reason: reachable < singular < limits < other_mode < no_assembly
        order = np.array([0, 4, 3, 2, 1])  # rank of each code
        rank = order[status].min(axis=0)
        combined = np.argsort(order)[rank]
    return WorkspaceMap(
        axes[0], axes[1], axes[2], rpy, status, combined,
        np.stack([r[1] for r in res]), np.stack([r[2] for r in res]),
        float(np.prod(spacing)), float(cond_max), combine)


# ------------------------------------------------------- singularity along paths
def condition_numbers(params: Params, q_rows: np.ndarray) -> np.ndarray:
    """cond(J_p) along configurations ``q_rows`` (T, 24); (T,), NaN where not finite."""
    q_rows = np.asarray(q_rows, dtype=float)
    if q_rows.ndim != 2 or q_rows.shape[1] != 24:
        raise ValueError(f"q_rows must have shape (T, 24), got {q_rows.shape}")
    c = _chunked(_cond_batch, params, q_rows)
    return np.where(np.isfinite(c), c, np.nan)


def singularity_warning(
    params: Params,
    q_rows: np.ndarray,
    threshold: float = WORKSPACE_COND,
    *,
    t: np.ndarray | None = None,
    what: str = "motion",
) -> np.ndarray:
    """Warn (:class:`SingularityWarning`) if a motion comes close to a singularity.

    Args:
      q_rows: configurations along the motion (T, 24).
      threshold: cond(J_p) above which a row counts as close to singular.
      t: times of the rows (T,), s, used to name the first offending row.
      what: the motion's name in the message (e.g. a file name).

    Returns:
      cond(J_p) per row (T,), for plotting.
    """
    cond = condition_numbers(params, q_rows)
    bad = ~(cond <= threshold)  # NaN counts as bad
    if bad.any():
        k = int(np.argmax(bad))
        worst = int(np.nanargmax(np.where(np.isfinite(cond), cond, np.inf)))
        when = (lambda i: f"t = {float(t[i]):.4g} s" if t is not None else f"row {i}")
        warnings.warn(
            f"{what}: passes close to a singular configuration: cond(J_p) exceeds "
            f"{threshold:g} on {int(bad.sum())} of {len(cond)} rows, first at {when(k)}; "
            f"largest {cond[worst]:.4g} at {when(worst)}",
            SingularityWarning, stacklevel=2)
    return cond

