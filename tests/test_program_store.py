"""The on-disk store of traced programs (ctjax/program_store.py): a stored program gives the plain
jit's answer, a later process loads it instead of tracing, and a damaged, stale or unstorable
entry falls back to tracing, never to a wrong answer or a crash."""

import os
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ctjax
from ctjax import program_store
from ctjax.optimize.problem import _goal_actuators_jit, goal_actuators

# The stored program is the plain jit's StableHLO, compiled by the same XLA: equal to round-off
# (in practice bit for bit; the bound leaves room for a different fusion order).
SAME_PROGRAM = 1e-14

POSE = jnp.array([0.01, 0.33, 0.005, 0.0, 0.05, 0.0])  # a reachable pose of Q (m, rad)


@pytest.fixture
def store(tmp_path):
    """A store folder of its own, and the in-process memo emptied (as in a new process)."""
    old = program_store.store_dir()
    program_store.set_store_dir(tmp_path)
    _goal_actuators_jit._memo.clear()
    yield tmp_path
    _goal_actuators_jit._memo.clear()
    program_store.set_store_dir(old)


@pytest.fixture
def traces(monkeypatch):
    """How often the stored function's Python body runs (it is traced) from here on."""
    count = {"n": 0}
    body = _goal_actuators_jit._fn

    def counting(*args):
        count["n"] += 1
        return body(*args)

    monkeypatch.setattr(_goal_actuators_jit, "_fn", counting)
    return count


def _expected(params):
    return jax.jit(goal_actuators, static_argnums=2)(params, POSE, 0.35)


def _close(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=SAME_PROGRAM, atol=SAME_PROGRAM)


def test_stored_program_is_loaded_not_traced(store, params, traces):
    want = _expected(params)
    got = _goal_actuators_jit(params, POSE, 0.35)  # traced, exported, written
    files = list(store.glob("goal_actuators-*.jaxexport"))
    assert len(files) == 1
    _close(got, want)
    assert type(got[1]) is type(want[1])  # the output's named tuple is rebuilt
    assert traces["n"] == 1
    _goal_actuators_jit._memo.clear()  # a new process: only the file is left
    again = _goal_actuators_jit(params, POSE, 0.35)
    assert traces["n"] == 1, "the stored program was traced again"
    _close(again, want)


def test_damaged_or_stale_entry_is_traced_again(store, params, traces):
    want = _expected(params)
    _goal_actuators_jit(params, POSE, 0.35)
    (path,) = store.glob("goal_actuators-*.jaxexport")
    good = path.read_bytes()
    for damage in (good[: len(good) // 2], b"garbage", good.replace(b'"jax":', b'"jax_":', 1)):
        path.write_bytes(damage)
        _goal_actuators_jit._memo.clear()
        before = traces["n"]
        got = _goal_actuators_jit(params, POSE, 0.35)
        assert traces["n"] == before + 1  # not loaded: traced again
        _close(got, want)
        assert path.read_bytes() != damage  # and written anew


def test_transformed_or_unstable_keys_run_the_plain_jit(store, params):
    """Under ``jax.vmap`` (tracer arguments) and with a static key printed with an address, no
    program is stored, and the answers are the plain jit's."""
    poses = jnp.stack([POSE, POSE.at[0].set(-0.01)])
    batched = jax.vmap(lambda q: _goal_actuators_jit(params, q, 0.35)[0])(poses)
    for q, xa in zip(poses, batched, strict=True):
        _close(xa, jax.jit(goal_actuators, static_argnums=2)(params, q, 0.35)[0])
    odd = program_store.stored(lambda p, q, f: goal_actuators(p, q)[0], name="odd", static_argnums=(2,))
    _close(odd(params, POSE, object()), _expected(params)[0])
    assert list(store.glob("*.jaxexport")) == []


def test_read_only_store_still_answers(store, params, monkeypatch):
    """A store that cannot be written (a read-only cache) leaves the program in memory."""
    def refuse(*a, **k):
        raise PermissionError("read-only")

    monkeypatch.setattr(program_store, "_write", refuse)
    _close(_goal_actuators_jit(params, POSE, 0.35), _expected(params))
    assert list(store.glob("*.jaxexport")) == []


def test_configure_puts_the_store_beside_the_cache(tmp_path, monkeypatch):
    old_store, old_cache = program_store.store_dir(), jax.config.jax_compilation_cache_dir
    monkeypatch.setenv("CTJAX_CACHE_DIR", str(tmp_path / "cache"))
    try:
        assert ctjax.runtime.enable_compilation_cache() == tmp_path / "cache"
        assert program_store.store_dir() == tmp_path / "cache" / "programs"
    finally:  # the suite's own cache again
        program_store.set_store_dir(old_store)
        jax.config.update("jax_compilation_cache_dir", old_cache)


def test_store_keeps_its_recently_used_programs_within_its_size(store, params, monkeypatch):
    """A load marks its file as used; a new file removes the least recently used others beyond
    the store's size (here: room for the new program and one old file of 1 kB)."""
    old = []
    for i in range(3):  # files of earlier sources, oldest first
        f = store / f"solver-{i:032x}.jaxexport"
        f.write_bytes(b"x" * 1000)
        os.utime(f, (1e9 + i, 1e9 + i))
        old.append(f)
    monkeypatch.setattr(program_store, "MAX_BYTES", 0)
    _goal_actuators_jit(params, POSE, 0.35)  # written: every other file is over a size of 0
    (new,) = store.glob("goal_actuators-*.jaxexport")
    assert [f.exists() for f in old] == [False, False, False] and new.exists()
    size = new.stat().st_size
    for f in old:
        f.write_bytes(b"x" * 1000)
    now = time.time()
    os.utime(old[0], (now - 3000, now - 3000))  # old[0] least recently used; old[1], old[2] newer
    os.utime(old[1], (now - 200, now - 200))
    os.utime(old[2], (now - 100, now - 100))
    os.utime(new, (now - 1000, now - 1000))  # older than old[1] and old[2] ...
    _goal_actuators_jit._memo.clear()
    _goal_actuators_jit(params, POSE, 0.35)  # ... until this load marks it as used
    assert new.stat().st_mtime > now - 100
    removed = program_store.prune(store, max_bytes=size + 1000)
    assert removed == [old[0], old[1]] and old[2].exists() and new.exists()


def test_a_prepared_program_runs_later_without_compiling_again(store, params, monkeypatch):
    """``prepare`` with host arrays compiles the program a later call runs, also when that
    call's inputs are arrays another program returned (their device placement would otherwise
    lower to a second program), and the call gives the plain jit's answer."""
    pose_from_a_program = jax.device_put(POSE, jax.devices()[0])  # committed, as a stored program's output
    _goal_actuators_jit.prepare(params, np.zeros(6), 0.35)
    from jax._src import compiler

    seen = []
    real = compiler.compile_or_get_cached
    monkeypatch.setattr(compiler, "compile_or_get_cached", lambda *a, **k: seen.append(1) or real(*a, **k))
    got = _goal_actuators_jit(params, pose_from_a_program, 0.35)
    assert seen == [], "the call compiled (or loaded) its program again"
    _close(got, _expected(params))
