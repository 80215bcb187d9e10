"""Shared fixtures: the paper's robot, a non-default robot, random reachable states."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ctjax

# The suite compiles some 400 distinct programs and runs most of them a few times: LLVM at
# optimisation level 0 compiles them with much less CPU time while they run slower (the small
# solver's solve 2.3x, the workspace grid 4x), a trade that pays here and nowhere else (the
# command line keeps XLA's default).  Whole suite, 2-core machine: 11 min 52 s with an empty
# cache at level 0 against 17 min 54 s at XLA's default, and 4 min 54 s against 6 min 1 s
# with a warm one.  Set before JAX starts its backend, inherited by the commands the tests
# start; a level the user set is kept.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()

# The test run uses ctjax's runtime policy, as the command line does: compiled programs shared
# through the on-disk cache (across test files, workers and runs), one XLA intra-op thread.
ctjax.configure()

ROOT = Path(__file__).resolve().parents[1]


def start_script(script: str, **env: str) -> subprocess.Popen:
    """``python -c script`` in a process of its own, from the repository root, with this
    process's environment plus ``env`` (ctjax importable, JAX on the CPU), its output piped:
    for settings that must precede JAX's start (device counts).  :func:`finish_script` waits."""
    return subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, text=True,
                            env=dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu", **env),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def finish_script(proc: subprocess.Popen, timeout: float = 900) -> None:
    """Wait for a :func:`start_script` process; fail with the end of its stderr unless it exited 0."""
    _, err = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, err[-3000:]


# Heaviest files first (measured on the 2-core machine: the solver's tests ~9 min, the
# benchmark smoke run ~1 min (was ~3.5 with --tiny), the optimiser's derivatives ~3 min, ...), so that
# pytest-xdist (``--dist loadfile``, one file per worker at a time) starts them at once and
# the light files fill in beside them; in collection (alphabetical) order the solver's file
# started last and ran alone for its last ~6 min.
_HEAVY_FIRST = ("test_optimize.py", "test_asymmetric.py", "test_sweep.py", "test_benchmark_smoke.py",
                "test_optimize_derivatives.py", "test_simulation.py", "test_dynamics.py", "test_fast.py",
                "test_casadi_model.py")


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(_HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable within a file


# Random actuator values are drawn inside a margin of the planning limits, where the
# default robot assembles and stays well away from singularities.
_BETA_RANGE = 0.15  # rad
_B_RANGE = (0.32, 0.42)  # m


@pytest.fixture(scope="session")
def params() -> ctjax.Params:
    return ctjax.Params.paper()


@pytest.fixture(scope="session")
def params_other() -> ctjax.Params:
    """A deliberately asymmetric robot: l_u != l_d, r_Q != r_o, other masses and COMs."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ctjax.ParamsWarning)
        return ctjax.Params.paper(
            l_u=0.30, l_d=0.36, r_Q=0.20, r_o=0.26, m_Q=2.1, m_u=0.7, m_d=1.1, m_SA=0.4,
            d_CQ=0.02, d_CRA=0.01, r_p=0.08,
        )


def random_actuators(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    beta = rng.uniform(-_BETA_RANGE, _BETA_RANGE, (n, 3))
    b = rng.uniform(*_B_RANGE, (n, 3))
    return np.concatenate([beta, b], axis=1)


_POOL = 48  # one batch size for every draw, so the batched FK compiles once


@jax.jit
def _batched_fk(p: ctjax.Params, xa: jax.Array) -> ctjax.KinematicsSolution:
    return jax.vmap(lambda a: ctjax.forward_kinematics(p, a))(xa)


def random_states(p: ctjax.Params, n: int, seed: int = 0):
    """``n`` closed configurations q (n, 24) with random actuator rates and accelerations."""
    assert n <= _POOL // 3
    sol = _batched_fk(p, jnp.asarray(random_actuators(_POOL, seed)))
    keep = np.nonzero(np.asarray(sol.converged))[0][:n]  # reachable ones only
    assert keep.size == n, "too few random actuator values assemble"
    q = sol.q[keep]
    rng = np.random.default_rng(seed + 1)
    xad = rng.normal(0.0, 0.5, (n, 6)) * np.array([1, 1, 1, 0.2, 0.2, 0.2])
    xadd = rng.normal(0.0, 2.0, (n, 6)) * np.array([1, 1, 1, 0.2, 0.2, 0.2])
    return q, jnp.asarray(xad), jnp.asarray(xadd)


# ---------------------------------------------- the small trajectory-optimisation problem
@pytest.fixture(scope="session")
def small_goal(params):
    """Goal actuators (6,) of ``trajopt_small.SMALL`` (inverse kinematics, limits checked)."""
    from trajopt_small import SMALL

    from ctjax.optimize import check_goal
    return check_goal(params, SMALL)


@pytest.fixture(scope="session")
def small_init(params, small_goal):
    """Zero-efforts start point ``(efforts, nodes, xp_nodes)`` of ``SMALL``: it saves
    compiling the inverse dynamics (the solver finds the gravity load)."""
    from trajopt_small import SMALL

    from ctjax.optimize import initial_guess
    return initial_guess(params, SMALL, small_goal, "zero")
