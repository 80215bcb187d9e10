"""Sampled inputs of a sweep, chunk by chunk, deterministic from the seed.

Chunk ``k`` draws from ``numpy.random.default_rng([seed, k])``, always ``chunk`` rows (the
last chunk's extra rows are padding), the distributions in the order of the spec.  Any
process that computes chunk ``k`` therefore draws the same inputs, whatever else it
computed before: a resumed or multi-process sweep equals a one-process run value for value.
Under ``grid = true`` trajectory ``i`` takes grid point ``i mod G`` of the cartesian product
of the ``values`` lists (the first list varies slowest); the other distributions are drawn.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ctjax import Params

__all__ = ["draw_chunk", "param_leaves", "chunk_params", "chunk_initial_states"]


def draw_chunk(samples: Sequence, grid: bool, grid_shape: tuple[int, ...], n: int, chunk: int,
               seed: int, k: int) -> dict[str, np.ndarray]:
    """The sampled values (``chunk``,) of chunk ``k``, by store variable name
    (:attr:`ctjax.sweep.spec.Distribution.variable`); rows past ``n`` repeat the last
    trajectory's index into the grid (padding, discarded)."""
    rng = np.random.default_rng([seed, k])
    rows = np.minimum(np.arange(k * chunk, (k + 1) * chunk), n - 1)
    out: dict[str, np.ndarray] = {}
    if grid:
        point = np.unravel_index(rows % int(np.prod(grid_shape)), grid_shape)
    axis = 0
    for s in samples:
        if s.dist == "values" and grid:
            out[s.variable] = np.asarray(s.args, dtype=float)[point[axis]]
            axis += 1
        elif s.dist == "uniform":
            out[s.variable] = rng.uniform(s.args[0], s.args[1], chunk)
        elif s.dist == "normal":
            out[s.variable] = rng.normal(s.args[0], s.args[1], chunk)
        else:  # values, drawn with replacement
            out[s.variable] = np.asarray(s.args, dtype=float)[rng.integers(0, len(s.args), chunk)]
    return out


def param_leaves(params: Params) -> tuple[dict[str, jax.Array], object]:
    """The leaves of ``params`` by field name, and its tree structure."""
    flat, treedef = jax.tree_util.tree_flatten_with_path(params)
    return {path[-1].name: leaf for path, leaf in flat}, treedef


def chunk_params(params: Params, overrides: dict, draws: dict[str, np.ndarray], samples: Sequence,
                 chunk: int) -> Params:
    """Batched ``Params`` (leading axis ``chunk``): the nominal robot with the sampled
    parameters per row.  As in :meth:`ctjax.Params.paper`, ``d_CLu`` (``d_CLd``) follows
    half a sampled ``l_u`` (``l_d``) unless the spec sets or samples it.  The values were
    checked when the spec was loaded (:func:`ctjax.sweep.load_spec`), so the batch is
    assembled from its leaves without validating each row again."""
    leaves, treedef = param_leaves(params)
    cols = {s.name: draws[s.variable] for s in samples if s.kind == "params"}
    for link, com in (("l_u", "d_CLu"), ("l_d", "d_CLd")):
        if link in cols and com not in cols and com not in overrides:
            cols[com] = cols[link] / 2.0
    batch = []
    for name, leaf in leaves.items():
        a = np.asarray(leaf, dtype=float)
        batch.append(jnp.asarray(cols[name] if name in cols else np.broadcast_to(a, (chunk, *a.shape))))
    return jax.tree_util.tree_unflatten(treedef, batch)


def chunk_initial_states(x0: np.ndarray, draws: dict[str, np.ndarray], samples: Sequence,
                         state_names: Sequence[str], chunk: int) -> np.ndarray:
    """Initial states (``chunk``, 12): the nominal ``x0`` (12,) plus the sampled deviations."""
    X0 = np.broadcast_to(np.asarray(x0, dtype=float), (chunk, len(state_names))).copy()
    for s in samples:
        if s.kind == "initial":
            X0[:, list(state_names).index(s.name)] += draws[s.variable]
    return X0
