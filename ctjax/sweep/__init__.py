"""Sweeps: many closed-loop trajectories streamed to a chunked store, resumable, across processes.

A sweep is a TOML specification (:func:`load_spec`; ``docs/sweeps.md`` is its reference):
``n`` trajectories of ``horizon`` seconds at steps of ``dt`` of the same motion (a
feed-forward effort table, optionally PD tracking of a desired path), with robot parameters
and initial states sampled per trajectory.  :func:`run_sweep` (the ``ctjax sweep`` command)
runs it in chunks of ``chunk`` trajectories through :func:`ctjax.simulate` and writes every
chunk, whole, into a Zarr (v3) store that ``xarray.open_zarr`` reads (:mod:`ctjax.sweep.store`);
a killed sweep resumes where it stopped, and several processes (``jax.distributed``,
:func:`initialize_distributed`) share the chunks, with results equal value for value to one
process's.

Modules: :mod:`~ctjax.sweep.spec` (the specification), :mod:`~ctjax.sweep.sampling` (inputs
per chunk from the seed), :mod:`~ctjax.sweep.motion` (desired path, gains, metrics),
:mod:`~ctjax.sweep.store` (the Zarr layout), :mod:`~ctjax.sweep.distributed` (processes),
:mod:`~ctjax.sweep.runner` (the loop).
"""

from ctjax.sweep.distributed import cluster_detected, initialize_distributed
from ctjax.sweep.runner import SweepReport, run_sweep
from ctjax.sweep.spec import Distribution, SpecError, SweepSpec, load_spec

__all__ = ["SpecError", "Distribution", "SweepSpec", "load_spec", "SweepReport", "run_sweep",
           "initialize_distributed", "cluster_detected"]
