"""``benchmarks/work_precision.py``: its log-log interpolation on synthetic curves whose answer
is known exactly, and a smoke run of its pieces on a tiny batch (MuJoCo at two steps, ctjax at
one, slow-marked for its compile; Pinocchio as the independent check).  No timing is asserted."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import work_precision as wpm  # noqa: E402

EXACT = 1e-12  # relative: log-log interpolation of power laws is exact up to round-off


def _power(c, a, errors):
    """Points ``[error, c error^-a]`` (a straight line in log-log)."""
    return [[e, c * e ** -a] for e in errors]


def test_min_ratio_of_two_power_laws_sits_at_the_coarse_end():
    """cost_fast = 2 e^-1/4, cost_slow = 50 e^-1/2: the ratio 25 e^-1/4 grows as e falls, so its
    minimum over the common range [1e-6, 1e-3] (1e-3 the upper level) is 25 (1e-3)^-1/4."""
    fast = _power(2.0, 0.25, np.logspace(-10, -1, 4))
    slow = _power(50.0, 0.5, np.logspace(-6, 0, 3))
    got = wpm.min_cost_ratio(fast, slow)
    assert got["range"] == pytest.approx([1e-6, 1e-3], rel=EXACT)
    assert got["at_error"] == pytest.approx(1e-3, rel=EXACT)
    assert got["ratio"] == pytest.approx(25.0 * 1e-3 ** -0.25, rel=EXACT)


def test_min_ratio_at_an_inner_breakpoint_and_dominated_points_dropped():
    """slow = fast · r with log r linear in log e between r(1e-2) = 20, r(1e-5) = 6, r(1e-8) = 30:
    both curves are then exact under log-log interpolation and the minimum is 6 at 1e-5, whatever
    the points a Pareto front drops (a slower and less accurate one) or the scatter of the
    accurate method's own points along its line, or a diverged run."""
    def fast_cost(e):
        return 3.0 * e ** -0.2

    fast = [[e, fast_cost(e)] for e in (1e-1, 3e-4, 2e-7, 1e-9)]
    slow = [[e, fast_cost(e) * r] for e, r in ((1e-2, 20.0), (1e-5, 6.0), (1e-8, 30.0))]
    slow.append([2e-2, 10 * fast_cost(1e-8) * 30.0])  # dominated: worse in both
    slow.append([4e23, 1.0])  # diverged: the cheapest, and no point of the front
    got = wpm.min_cost_ratio(fast, slow)
    assert got["ratio"] == pytest.approx(6.0, rel=EXACT)
    assert got["at_error"] == pytest.approx(1e-5, rel=EXACT)
    assert got["range"] == pytest.approx([1e-8, 1e-3], rel=EXACT)
    # between breakpoints the ratio follows log r linearly: at 1e-6.5, halfway from 6 to 30
    assert wpm.cost_at(wpm.pareto_front(slow), 10**-6.5) / fast_cost(10**-6.5) == pytest.approx(
        np.sqrt(6.0 * 30.0), rel=EXACT)


def test_levels_above_the_fast_methods_cheapest_point_cost_that_point():
    """fast reaches only [1e-9, 1e-6], slow [1e-7, 1e-2]: above 1e-6 fast costs what its
    cheapest point costs, so the ratio there is slow(e) / fast(1e-6), smallest at 1e-3:
    50 (1e-3)^-1/2 / (2 (1e-6)^-1/4) = 25."""
    fast = _power(2.0, 0.25, [1e-9, 1e-8, 1e-6])
    slow = _power(50.0, 0.5, [1e-7, 1e-5, 1e-2])
    got = wpm.min_cost_ratio(fast, slow)
    assert got["range"] == pytest.approx([1e-7, 1e-3], rel=EXACT)
    assert got["at_error"] == pytest.approx(1e-3, rel=EXACT)
    assert got["ratio"] == pytest.approx(25.0, rel=EXACT)
    # ... and not the other way round: the slow method counts only where it has points
    assert wpm.min_cost_ratio(slow, fast)["range"] == pytest.approx([1e-7, 1e-6], rel=EXACT)


def test_no_common_level_and_unreachable_levels():
    fast = _power(1.0, 0.25, [1e-4, 1e-3])
    slow = _power(1.0, 0.5, [1e-7, 1e-6, np.inf])  # a diverged point counts for nothing
    assert wpm.min_cost_ratio(fast, slow) == {"ratio": None, "at_error": None, "range": None}
    assert wpm.unreachable(slow) == [1e-8]
    assert wpm.unreachable(fast) == [1e-5, 1e-6, 1e-7, 1e-8]
    assert np.isnan(wpm.cost_at(wpm.pareto_front(slow), 1e-8))
    assert np.isnan(wpm.cost_at(wpm.pareto_front(slow), 1e-5))


def test_feedforward_spline_matches_scipy():
    """The spline evaluation (JAX and NumPy) against SciPy's own, at and between knots."""
    import jax.numpy as jnp
    from scipy.interpolate import CubicSpline

    t = np.linspace(0.0, 0.05, 51)
    u = np.stack([np.sin(7 * t + k) for k in range(6)], 1)
    sp = CubicSpline(t, u, axis=0)
    ff = (t[1] - t[0], np.asarray(sp.c))
    tt = np.concatenate([t, np.random.default_rng(0).uniform(0, 0.05, 40)])
    np.testing.assert_allclose(wpm.feedforward(tt, ff), sp(tt), atol=1e-14)
    got = np.stack([np.asarray(wpm.feedforward(jnp.float64(x), tuple(map(jnp.asarray, ff)))) for x in tt[:8]])
    np.testing.assert_allclose(got, sp(tt[:8]), atol=1e-14)


@pytest.fixture(scope="module")
def tiny():
    """Two trajectories over 40 ms and Pinocchio's RK4 at 0.25 ms on them (independent of
    ctjax's dynamics: its own tree, closures and KKT solve)."""
    pr = wpm.make_problem(2, seed=1, horizon=0.04, sample_dt=0.01)
    return pr, np.stack([wpm.pinocchio_rk4(pr, r, 2.5e-4) for r in range(pr.batch)])


@pytest.mark.timeout(600)
def test_mujoco_pieces_on_a_tiny_batch(tiny):
    """MuJoCo RK4 at two steps against Pinocchio: its error falls with the step and stays
    below 1e-4 (rad, m; measured 1e-6 to 1e-7 on the full problem at 1 ms)."""
    pr, pin = tiny
    assert pr.ff_error < 1e-6  # the spline is the virtual-work feed-forward to well below the errors here
    assert pin.shape == (2, pr.n_samples, 9)
    s = wpm.MujocoSetting("RK4", 2.0, 0.9999)
    err = [wpm.errors(wpm.mujoco_run(pr, wpm.mujoco_models(pr, s, dt), dt)["samples"], pin)[0]
           for dt in (2e-3, 1e-3)]
    assert err[1] < err[0] < 1e-4


@pytest.mark.slow  # a simulate compile: about a minute on a loaded 2-core machine
@pytest.mark.timeout(600)
def test_ctjax_rk4_piece_on_a_tiny_batch(tiny):
    """ctjax RK4 at 2 ms on the batched Params against Pinocchio: within 1e-6 (the start-up
    transient's RK4 error at 2 ms, measured 1e-7 on the full problem)."""
    pr, pin = tiny
    fixed = wpm.ctjax_fixed(pr, 2e-3)
    assert fixed["ok"] == pr.batch and fixed["seconds"] > 0
    e, e_end = wpm.errors(fixed["samples"], pin)
    assert e_end <= e < 1e-6
