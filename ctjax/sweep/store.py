"""The sweep's store: a Zarr (v3) folder, one Zarr chunk per chunk of trajectories.

Variables (dimensions in brackets; ``xarray.open_zarr(OUT)`` reads them by name):

* coordinates ``trajectory`` [trajectory], ``time`` [time] (s, the saved steps), ``state``
  [state] (``beta1..b3, dbeta1..db3``), ``effort`` [effort] (``T1..F3``), ``actuator``
  [actuator] (``beta1..b3``, with a desired path), ``passive`` [passive] (with
  ``save_passive``);
* the sampled inputs, by parameter name (``m_Q`` ...) or ``initial_<state>`` (a deviation
  from the nominal initial state) [trajectory];
* ``status`` [trajectory] int8 (``flag_values``/``flag_meanings``; -1: not computed yet),
  ``t_stop`` (s), ``steps`` (RK4 steps taken), ``x0`` and ``x_final`` [trajectory, state],
  ``x`` [trajectory, time, state] (NaN after a failure), ``xp`` [trajectory, time, passive],
  ``peak_effort`` [trajectory, effort] (N m, N), ``max_tracking_error`` [trajectory,
  actuator] (rad, m), ``Kp``, ``Kd`` [effort];
* ``chunk_done`` [chunk]: 1 once chunk ``k``'s arrays are all written.

A chunk is written array by array (each Zarr chunk file by an atomic rename) and marked in
``chunk_done`` last, so a chunk is either marked and whole, or unmarked and recomputed (its
partial files overwritten) by a resume.  Attributes: ``spec`` (the parsed TOML), ``inputs``
(sha256 of its files), ``seed``, ``ctjax_version``, ``jax_version``, ``complete`` and the
sizes.  Every trajectory array is chunked by the sweep's chunk, so processes writing
different chunks never write the same file.
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np

from ctjax import PASSIVE_NAMES, STATUS_NAMES, __version__
from ctjax.sweep.spec import EFFORT_NAMES, STATE_NAMES, SweepSpec

__all__ = ["LAYOUT", "Variable", "variables", "prepare", "open_store", "write_chunk",
           "done_chunks", "mark_complete"]

LAYOUT = 1  # the store layout's version, in the attribute ``ctjax_sweep``
_ACTUATORS = STATE_NAMES[:6]


@dataclass(frozen=True)
class Variable:
    name: str
    dims: tuple[str, ...]
    shape: tuple[int, ...]
    dtype: str
    fill: object
    attrs: dict
    by_chunk: bool = True  # chunked along `trajectory` by the sweep's chunk


def variables(spec: SweepSpec) -> list[Variable]:
    """Every array of the store for ``spec`` (module docstring)."""
    n, T = spec.n, len(spec.saved_steps)
    nan = float("nan")
    v = [
        Variable("trajectory", ("trajectory",), (n,), "int64", -1, {"long_name": "trajectory index"}, False),
        Variable("time", ("time",), (T,), "float64", nan, {"units": "s", "long_name": "saved step times"}, False),
        Variable("state", ("state",), (12,), "str", "", {"long_name": "actuator state [Xa, dXa]"}, False),
        Variable("effort", ("effort",), (6,), "str", "", {"long_name": "actuator efforts (N m, N)"}, False),
        Variable("chunk_done", ("chunk",), (spec.n_chunks,), "uint8", 0,
                 {"long_name": "1 once every array of this chunk of trajectories is written"}, False),
        Variable("status", ("trajectory",), (n,), "int8", -1, {
            "long_name": "simulation status", "flag_values": list(range(len(STATUS_NAMES))),
            "flag_meanings": " ".join(STATUS_NAMES),
            "legend": {str(i): name for i, name in enumerate(STATUS_NAMES)} | {"-1": "not computed"},
        }),
        Variable("t_stop", ("trajectory",), (n,), "float64", nan,
                 {"units": "s", "long_name": "time of the last good step"}),
        Variable("steps", ("trajectory",), (n,), "int32", -1, {"long_name": "RK4 steps taken"}),
        Variable("x0", ("trajectory", "state"), (n, 12), "float64", nan,
                 {"units": "rad, m, rad/s, m/s", "long_name": "initial state"}),
        Variable("x", ("trajectory", "time", "state"), (n, T, 12), "float64", nan,
                 {"units": "rad, m, rad/s, m/s", "long_name": "saved states (NaN after a failure)"}),
        Variable("x_final", ("trajectory", "state"), (n, 12), "float64", nan,
                 {"units": "rad, m, rad/s, m/s", "long_name": "state at t_stop"}),
        Variable("peak_effort", ("trajectory", "effort"), (n, 6), "float64", nan,
                 {"units": "N m, N", "long_name": "peak |effort| over the run (feed-forward + feedback)"}),
    ]
    if spec.save_passive:
        v += [Variable("passive", ("passive",), (18,), "str", "", {"long_name": "passive coordinates"}, False),
              Variable("xp", ("trajectory", "time", "passive"), (n, T, 18), "float64", nan,
                       {"units": "m, rad", "long_name": "passive coordinates at the saved steps"})]
    if spec.desired is not None:
        v += [Variable("actuator", ("actuator",), (6,), "str", "", {"long_name": "actuator coordinates"}, False),
              Variable("max_tracking_error", ("trajectory", "actuator"), (n, 6), "float64", nan,
                       {"units": "rad, m", "long_name": "max |Xa - Xa_desired| over the run"})]
    if spec.feedback:
        v += [Variable("Kp", ("effort",), (6,), "float64", nan, {"units": "N m/rad, N/m"}, False),
              Variable("Kd", ("effort",), (6,), "float64", nan, {"units": "N m s/rad, N s/m"}, False)]
    for s in spec.samples:
        what = (f"sampled parameter {s.name}" if s.kind == "params"
                else f"sampled deviation of the initial {s.name} from its nominal value")
        v.append(Variable(s.variable, ("trajectory",), (n,), "float64", nan,
                          {"long_name": what, "distribution": {s.dist: list(s.args)}}))
    return v


def _attributes(spec: SweepSpec) -> dict:
    return {
        "ctjax_sweep": LAYOUT, "spec": spec.raw, "spec_file": spec.path.name, "inputs": spec.inputs,
        "seed": spec.seed, "n": spec.n, "chunk": spec.chunk, "n_chunks": spec.n_chunks,
        "dt": spec.dt, "horizon": spec.horizon, "n_steps": spec.n_steps, "save_every": spec.save_every,
        "t0": spec.t0, "ctjax_version": __version__, "jax_version": jax.__version__, "complete": False,
    }


def _zarr():
    import zarr

    return zarr


def _create_arrays(group, spec: SweepSpec, gains) -> None:
    """Create the arrays that ``group`` lacks (all of them for a new store) and write the
    fixed ones (coordinates, gains)."""
    present = set(group.array_keys())
    fixed = {
        "trajectory": np.arange(spec.n), "time": spec.t0 + spec.saved_steps * spec.dt,
        "state": np.array(STATE_NAMES), "effort": np.array(EFFORT_NAMES),
        "actuator": np.array(_ACTUATORS), "passive": np.array(PASSIVE_NAMES),
    }
    if gains is not None:
        fixed["Kp"], fixed["Kd"] = gains
    for var in variables(spec):
        if var.name in present:
            continue
        if var.name == "chunk_done":
            chunks = (1,)
        elif var.by_chunk:
            chunks = (spec.chunk, *var.shape[1:])
        else:
            chunks = var.shape
        kw = {"compressors": None} if var.name == "chunk_done" else {}
        arr = group.create_array(var.name, shape=var.shape, chunks=chunks, dtype=var.dtype,
                                 fill_value=var.fill, dimension_names=list(var.dims),
                                 attributes=var.attrs, **kw)
        if var.name in fixed:
            arr[...] = fixed[var.name]


def _consolidate(output: Path) -> None:
    with warnings.catch_warnings():
        # Consolidated metadata is zarr-python's extension to the v3 format; xarray reads it.
        warnings.simplefilter("ignore")
        _zarr().consolidate_metadata(str(output))


def prepare(output: str | Path, spec: SweepSpec, resume: bool, gains) -> str:
    """Create the store, or check it for a resume; returns ``"new"``, ``"resume"`` or
    ``"complete"`` (a finished store: nothing to do).

    Raises ValueError (naming the store) when ``output`` exists and ``resume`` is False (a
    store is never overwritten), when it is not a ctjax sweep store, or when its spec, input
    files or ctjax/jax versions differ from this run's (its values would not be this run's).
    A ``resume`` of a store that does not exist yet starts it.
    """
    zarr = _zarr()
    output = Path(output)
    if output.exists():
        if not resume:
            raise ValueError(f"{output} exists: give --resume to complete it, or another output "
                             "(a store is never overwritten)")
        group = open_store(output)
        attrs = dict(group.attrs)
        want = _attributes(spec)
        for key in ("spec", "inputs"):
            if json.dumps(attrs.get(key), sort_keys=True) != json.dumps(want[key], sort_keys=True):
                raise ValueError(f"{output} was made from another spec: {_difference(attrs.get(key), want[key], key)}; "
                                 "resume it with the spec that made it, or write a new store")
        for key in ("ctjax_version", "jax_version"):
            if attrs.get(key) != want[key]:
                raise ValueError(f"{output} was made with {key.split('_')[0]} {attrs.get(key)}, this is "
                                 f"{want[key]}: the resumed chunks would not match the others value for value")
        _create_arrays(group, spec, gains)  # a run killed while creating the store
        return "complete" if attrs.get("complete") else "resume"
    group = zarr.open_group(str(output), mode="w-", zarr_format=3, attributes=_attributes(spec))
    _create_arrays(group, spec, gains)
    _consolidate(output)
    return "new"


def _difference(have, want, where: str) -> str:
    """The first key at which two parsed specs differ, as a phrase."""
    if isinstance(have, dict) and isinstance(want, dict):
        for k in sorted(set(have) | set(want)):
            if k not in have:
                return f"{where}.{k} is new"
            if k not in want:
                return f"{where}.{k} was given, now absent"
            if json.dumps(have[k], sort_keys=True) != json.dumps(want[k], sort_keys=True):
                return _difference(have[k], want[k], f"{where}.{k}")
    return f"{where} was {json.dumps(have)}, now {json.dumps(want)}"


def open_store(output: str | Path):
    """The store's Zarr group (read-write); ValueError when ``output`` is not a sweep store."""
    zarr = _zarr()
    try:
        group = zarr.open_group(str(output), mode="r+", use_consolidated=False)
    except Exception as exc:  # zarr raises several types for "not a group here"
        raise ValueError(f"{output} is not a Zarr store ({type(exc).__name__}: {exc})") from None
    if group.attrs.get("ctjax_sweep") != LAYOUT:
        raise ValueError(f"{output} is not a ctjax sweep store (layout {LAYOUT})")
    return group


class ChunkWriter:
    """Writes chunks of trajectories into an open store, each array then ``chunk_done``."""

    def __init__(self, group, spec: SweepSpec):
        self.spec = spec
        self.arrays = {name: group[name] for name in group.array_keys()}

    def done(self) -> np.ndarray:
        return np.asarray(self.arrays["chunk_done"][:], dtype=bool)

    def write(self, k: int, data: dict[str, np.ndarray]) -> None:
        lo, hi = self.spec.chunk_rows(k)
        for name, value in data.items():
            self.arrays[name][lo:hi] = value
        self.arrays["chunk_done"][k] = 1


def write_chunk(group, spec: SweepSpec, k: int, data: dict[str, np.ndarray]) -> None:
    """Write chunk ``k``'s arrays (rows of ``spec.chunk_rows(k)``), then mark it done."""
    ChunkWriter(group, spec).write(k, data)


def done_chunks(output: str | Path) -> set[int]:
    """Chunks marked done, from the listing of ``chunk_done``'s chunk files (cheap enough to
    call while a sweep runs: one folder listing)."""
    folder = Path(output) / "chunk_done" / "c"
    try:
        return {int(e.name) for e in os.scandir(folder) if e.name.isdigit()}
    except FileNotFoundError:
        return set()


def mark_complete(output: str | Path) -> None:
    """Set ``complete = True`` (every chunk is done) and consolidate the metadata again."""
    group = open_store(output)
    group.attrs["complete"] = True
    _consolidate(Path(output))
