"""Running a sweep: chunk by chunk through :func:`ctjax.simulate`, each chunk straight to the store.

Every chunk has the same number of rows (the last one padded), so the whole sweep runs one
compiled program.  While chunk ``k`` is written, chunk ``k + 1`` is already dispatched.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

import ctjax
from ctjax import console
from ctjax.sweep import store
from ctjax.sweep.distributed import broadcast_verdict
from ctjax.sweep.motion import MotionModel
from ctjax.sweep.sampling import chunk_initial_states, chunk_params, draw_chunk
from ctjax.sweep.spec import STATE_NAMES, SweepSpec, load_spec

__all__ = ["SweepReport", "run_sweep"]

_VERDICTS = ("new", "resume", "complete")
_FAILED = len(_VERDICTS)
_POLL_S = 0.5  # process 0 looks for the other processes' chunks this often at the end


class SweepReport(NamedTuple):
    """What one process did: ``state`` ``"new"``, ``"resume"`` or ``"complete"`` (the store
    was finished already: nothing done); ``computed``: the chunks this process computed;
    ``done_before``: chunks already in the store when it started; ``complete``: the store
    holds every chunk (known on process 0; False elsewhere); ``seconds`` and
    ``trajectory_steps``: this process's time in its chunks and the RK4 steps of their
    trajectories; ``status_counts``: trajectories per status name (process 0 of a complete
    store; empty otherwise)."""

    output: Path
    state: str
    n_chunks: int
    computed: tuple[int, ...]
    done_before: int
    complete: bool
    seconds: float
    trajectory_steps: int
    status_counts: dict

    @property
    def rate(self) -> float:
        """Trajectory-steps per second of this process."""
        return self.trajectory_steps / self.seconds if self.seconds > 0 else float("nan")


def run_sweep(
    spec: SweepSpec | str | Path,
    output: str | Path,
    *,
    resume: bool = False,
    progress: bool = True,
    on_chunk: Callable[[int], None] | None = None,
) -> SweepReport:
    """Run the sweep ``spec`` (a :class:`SweepSpec` or its TOML file) into the Zarr store
    ``output`` (``ctjax.sweep.store``: the layout), as this process's share of it.

    ``resume``: complete the store that a killed run left (the same spec and input files;
    chunks marked done are kept, the others computed); without it an existing ``output`` is
    refused.  In a multi-process run (:func:`ctjax.sweep.initialize_distributed` first) every
    process calls this: process ``i`` of ``N`` computes the chunks ``k % N == i`` on its own
    devices (split over them when it has several) and writes them; process 0 creates or
    checks the store before the others start, shows the progress of all, and marks the store
    complete when every chunk is in.  ``progress``: the bar on process 0 (stderr).
    ``on_chunk(k)``: called after chunk ``k`` is in the store.
    """
    spec = spec if isinstance(spec, SweepSpec) else load_spec(spec)
    output = Path(output)
    pid, nproc = jax.process_index(), jax.process_count()
    motion = MotionModel(spec)
    code, error = 0, None
    if pid == 0:
        try:
            code = _VERDICTS.index(store.prepare(output, spec, resume, motion.gains))
        except Exception as exc:  # every process must learn of it, or the others would wait
            code, error = _FAILED, exc
    code = broadcast_verdict(code)
    if error is not None:
        raise error
    if code == _FAILED:
        raise ValueError(f"process 0 could not start {output} (its messages say why)")
    state = _VERDICTS[code]
    if state == "complete":
        return SweepReport(output, state, spec.n_chunks, (), spec.n_chunks, pid == 0, 0.0, 0,
                           _status_counts(output) if pid == 0 else {})

    writer = store.ChunkWriter(store.open_store(output), spec)
    done = writer.done()
    mine = [k for k in range(spec.n_chunks) if k % nproc == pid and not done[k]]
    steps_of = {k: (spec.chunk_rows(k)[1] - spec.chunk_rows(k)[0]) * spec.n_steps
                for k in range(spec.n_chunks)}
    counted = set(np.nonzero(done)[0].tolist())
    todo = sum(steps_of[k] for k in range(spec.n_chunks) if k not in counted)
    bar = console.progress(todo, f"sweep {output.name}", "traj-steps", enabled=progress and pid == 0)

    def advance():
        if pid != 0:
            return
        new = store.done_chunks(output) - counted
        counted.update(new)
        if new:
            bar.desc = f"sweep {output.name} ({len(counted)}/{spec.n_chunks} chunks)"
            bar.update(sum(steps_of[k] for k in new))

    mesh = _local_mesh()
    t_start = time.perf_counter()
    pending = None
    with bar:
        for k in mine:
            launched = _launch(spec, motion, k, mesh)
            if pending is not None:
                _finish(spec, writer, pending, on_chunk)
                advance()
            pending = launched
        if pending is not None:
            _finish(spec, writer, pending, on_chunk)
            advance()
        seconds = time.perf_counter() - t_start
        complete = False
        if pid == 0:
            while len(counted) < spec.n_chunks:
                time.sleep(_POLL_S)
                advance()
            store.mark_complete(output)
            complete = True
    return SweepReport(output, state, spec.n_chunks, tuple(mine), int(done.sum()), complete, seconds,
                       sum(steps_of[k] for k in mine), _status_counts(output) if complete else {})


def _local_mesh():
    """A 1-D mesh over this process's devices when it has several (None: its one device)."""
    devices = jax.local_devices()
    if len(devices) == 1:
        return None
    return jax.sharding.Mesh(np.array(devices), ("batch",))


class _Launched(NamedTuple):
    k: int
    draws: dict
    x0: np.ndarray
    result: ctjax.SimulationResult
    peak: jax.Array
    track: jax.Array | None


def _launch(spec: SweepSpec, motion: MotionModel, k: int, mesh) -> _Launched:
    """Dispatch chunk ``k`` (``spec.chunk`` rows, the padding included); returns at once."""
    draws = draw_chunk(spec.samples, spec.grid, spec.grid_shape, spec.n, spec.chunk, spec.seed, k)
    x0 = chunk_initial_states(spec.x0, draws, spec.samples, STATE_NAMES, spec.chunk)
    sampled_params = any(s.kind == "params" for s in spec.samples)
    params = chunk_params(spec.params, spec.overrides, draws, spec.samples, spec.chunk) \
        if sampled_params else spec.params
    res = ctjax.simulate(params, motion.table, dt=spec.dt, n_steps=spec.n_steps, x0=x0,
                         feedback=motion.feedback, feedback_args=motion.gains, chunk_size=spec.chunk,
                         mesh=mesh, dynamics=spec.dynamics)
    peak, track = motion.metrics(res.x, res.valid, res.t)
    return _Launched(k, draws, x0, res, peak, track)


def _finish(spec: SweepSpec, writer: store.ChunkWriter, c: _Launched, on_chunk) -> None:
    """Wait for chunk ``c.k``, write its rows and mark it done."""
    lo, hi = spec.chunk_rows(c.k)
    m = hi - lo
    res = c.result
    rows = spec.saved_steps
    valid = np.asarray(res.valid)[:m]
    x = np.asarray(res.x)[:m]
    data = {
        "status": np.asarray(res.status)[:m].astype(np.int8),
        "t_stop": np.asarray(res.t_stop)[:m],
        "steps": np.asarray(res.n_steps)[:m].astype(np.int32),
        "x0": c.x0[:m],
        "x": np.where(valid[:, rows, None], x[:, rows], np.nan),
        "x_final": x[:, -1],
        "peak_effort": np.asarray(c.peak)[:m],
    }
    if spec.save_passive:
        data["xp"] = np.where(valid[:, rows, None], np.asarray(res.xp)[:m][:, rows], np.nan)
    if c.track is not None:
        data["max_tracking_error"] = np.asarray(c.track)[:m]
    for s in spec.samples:
        data[s.variable] = c.draws[s.variable][:m]
    writer.write(c.k, data)
    if on_chunk is not None:
        on_chunk(c.k)


def _status_counts(output: Path) -> dict:
    status = np.asarray(store.open_store(output)["status"][:])
    names = {i: n for i, n in enumerate(ctjax.STATUS_NAMES)} | {-1: "not computed"}
    codes, counts = np.unique(status, return_counts=True)
    return {names.get(int(c), str(int(c))): int(n) for c, n in zip(codes, counts, strict=True)}
