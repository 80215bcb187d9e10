"""The paper's inverse-then-forward validation (Fig. 9–12, path Eq. 42), at the edge of the
library: efforts by virtual work along a paper path, their open-loop replay, the
closed-loop replay with PD feedback, and the CSV/JSON writers of the figures' data.

Used by ``experiments/paper_forward.py`` and ``ctjax simulate --paper``; the names are also
importable from :mod:`ctjax.simulation`.  Every function that runs the model takes the
``dynamics="fast" | "reference"`` option (:func:`ctjax.backend.backend`).
"""

from __future__ import annotations

import functools
import math
import sys
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ctjax.backend import backend
from ctjax.params import Params
from ctjax.program_store import stored
from ctjax.simulation import SimulationResult, initial_state, pd_feedback, simulate, status_name

__all__ = ["PaperCheck", "paper_forward_check", "paper_pd_gains", "growth_rate_fit",
           "linearised_growth_rates", "write_paper_check"]

class PaperCheck(NamedTuple):
    """Inverse-then-forward check along a paper path (Fig. 9–12).

    ``t`` (T,) s; ``desired_q`` (T, 24) the desired configuration (forward kinematics
    along the path); ``efforts`` (T, 6) virtual-work efforts (Eq. 40) along it;
    ``open_loop`` and ``closed_loop`` :class:`SimulationResult` of the replay without
    and with PD feedback; ``closed_loop_efforts`` (T, 6) the efforts applied in closed
    loop; ``open_loop_error``/``closed_loop_error`` (T,) max-norm actuator error
    ``|Xa_sim − Xa_d|`` (rad or m); ``summary`` a dict of the measured numbers.
    """

    t: jax.Array
    desired_q: jax.Array
    efforts: jax.Array
    open_loop: SimulationResult
    closed_loop: SimulationResult
    closed_loop_efforts: jax.Array
    open_loop_error: jax.Array
    closed_loop_error: jax.Array
    summary: dict


def growth_rate_fit(t, err, lo: float = 1e-10, hi: float = 1e-4):
    """Least-squares fit ``log err ≈ a + λ t`` over the samples with ``lo < err < hi``
    before ``err`` first reaches ``hi`` (below ``lo`` the error is the integrator's
    floor, above ``hi`` the motion is no longer near the desired one).

    Returns ``(λ (1/s), a, (t_first, t_last))``; NaNs when fewer than 3 samples fit.
    """
    t = np.asarray(t)
    err = np.asarray(err)
    above = np.nonzero(~(err < hi))[0]
    end = above[0] if above.size else len(err)
    m = np.zeros(len(err), bool)
    m[:end] = (err[:end] > lo) & (err[:end] < hi)
    if m.sum() < 3:
        return math.nan, math.nan, (math.nan, math.nan)
    lam, a = np.polyfit(t[m], np.log(err[m]), 1)
    return float(lam), float(a), (float(t[m].min()), float(t[m].max()))


def linearised_growth_rates(params: Params, x: jax.Array, xp: jax.Array, u: jax.Array,
                            dynamics: str = "fast"):
    """Largest real part of the eigenvalues of ``∂ẋ/∂x`` (12×12) at states ``x`` (n, 12)
    with closed ``xp`` (n, 18) and efforts ``u`` (n, 6) held fixed (1/s): the local
    exponential growth rate of open-loop deviations (Eq. 36 linearised).  ``dynamics``:
    whose state derivative (:func:`ctjax.backend.backend`)."""
    J = np.asarray(_state_jacobians(dynamics)(params, x, u, xp))
    return np.array([np.max(np.linalg.eigvals(Ji).real) for Ji in J])


@functools.cache
def _state_jacobians(dynamics: str):
    # kept on disk once traced (tracing the Jacobian of the whole model costs seconds)
    return stored(backend(dynamics).state_jacobian_rows, name="state_jacobians", key=dynamics)


def paper_pd_gains(params: Params, omega: float = 30.0, zeta: float = 1.0,
                   q: jax.Array | None = None, dynamics: str = "fast"):
    """PD gains from the reduced inertia, ``Kp = M̃_ii ω²``, ``Kd = 2ζω M̃_ii`` (6,) each:
    a critically damped ``ω`` rad/s loop per actuator, well above the open-loop growth
    rate.  ``M̃`` (Eq. 34) at the closed configuration ``q`` (24,), by default the home pose
    of :func:`ctjax.simulation.initial_state`; ``dynamics``: whose reduced model
    (:func:`ctjax.backend.backend`; the two agree to round-off)."""
    if q is None:
        x0, xp0 = initial_state(params, dynamics=dynamics)
        q = jnp.concatenate([xp0, x0[:6]])
    m = jnp.diag(_reduced_model_jit(dynamics)(params, q, jnp.zeros(6)).M_tilde)
    return m * omega**2, 2.0 * zeta * omega * m


@functools.cache
def _reduced_model_jit(dynamics: str):
    # kept on disk once traced, as the state Jacobians (a sweep's every process needs its gains)
    return stored(backend(dynamics).reduced_model, name="reduced_model", key=dynamics)


def paper_forward_check(
    params: Params,
    path: str = "eq42",
    *,
    duration: float = 10.0,
    dt: float = 0.002,
    omega: float = 30.0,
    zeta: float = 1.0,
    agreement_tol: float = 1e-3,
    linearised: bool = True,
    progress: bool = False,
    dynamics: str = "fast",
) -> PaperCheck:
    """The paper's inverse-then-forward validation (Fig. 9–12), honestly done.

    1. Efforts by virtual work (Eq. 40) along ``path`` (``ctjax.trajectories``),
       tabulated every ``dt/2`` so that RK4's stage times fall on table rows (the
       linear interpolation then adds no error of its own);
    2. open-loop RK4 replay from the path's initial state: under gravity the mechanism
       is unstable, so round-off grows exponentially; its rate is fitted
       (:func:`growth_rate_fit`) and, with ``linearised``, compared with the largest
       eigenvalue of the linearised dynamics along the path;
    3. closed loop: the same feed-forward plus :func:`pd_feedback` with
       :func:`paper_pd_gains` over the full horizon; the tracking error is reported.

    ``agreement_tol`` (rad or m) defines the open-loop agreement horizon; ``dynamics``
    chooses the implementation of the model (:func:`ctjax.backend.backend`) for every step: the
    replays, the gains and the linearisation.
    """
    backend(dynamics)  # a bad name fails here, before any compilation
    from ctjax.inverse_dynamics import inverse_dynamics_path
    from ctjax.trajectories import PATHS, sample

    n = int(round(duration / dt))
    t_fine = np.linspace(0.0, n * dt, 2 * n + 1)
    s = sample(path, t_fine)
    idr = inverse_dynamics_path(params, s.xa, s.xad, s.xadd)
    if not bool(jnp.all(idr.converged)):
        k = int(np.argmin(np.asarray(idr.converged)))
        raise ValueError(f"{path}: the robot does not assemble at t = {t_fine[k]:.4g} s")
    table = (jnp.asarray(t_fine), idr.efforts)
    x0 = jnp.concatenate([s.xa[0], s.xad[0]])
    xp0 = idr.q[0, :18]
    rows = slice(None, None, 2)  # the RK4 grid: every other row of the fine table
    desired_q = idr.q[rows]
    xa_d = s.xa[rows]

    def say(msg):
        if progress:
            print(f"paper check: {msg}", file=sys.stderr, flush=True)

    say(f"open-loop replay, {n} RK4 steps of {dt} s")
    ol = simulate(params, table, dt=dt, n_steps=n, x0=x0, xp0=xp0, dynamics=dynamics)
    e_ol = np.max(np.abs(np.asarray(ol.x[:, :6]) - np.asarray(xa_d)), axis=1)
    e_ol = np.where(np.asarray(ol.valid), e_ol, np.inf)
    Kp, Kd = paper_pd_gains(params, omega, zeta, dynamics=dynamics)
    law = pd_feedback(PATHS[path])
    say(f"closed-loop run, omega = {omega} rad/s, zeta = {zeta}")
    cl = simulate(params, table, dt=dt, n_steps=n, x0=x0, xp0=xp0, feedback=law,
                  feedback_args=(Kp, Kd), dynamics=dynamics)
    e_cl_vec = np.abs(np.asarray(cl.x[:, :6]) - np.asarray(xa_d))
    e_cl = e_cl_vec.max(axis=1)
    tt = np.asarray(ol.t)
    u_cl = np.asarray(idr.efforts[rows]) + np.asarray(
        jax.vmap(lambda ti, xi: law(ti, xi, (Kp, Kd)))(cl.t, cl.x))
    lam, a, window = growth_rate_fit(tt, e_ol)
    beyond = np.nonzero(~(e_ol < agreement_tol))[0]
    horizon = float(tt[max(beyond[0] - 1, 0)]) if beyond.size else float(tt[-1])
    summary = {
        "path": path, "duration_s": float(n * dt), "dt_s": dt,
        "growth_rate_per_s": lam, "fit_intercept": a, "fit_window_s": list(window),
        "doubling_time_s": math.log(2) / lam if lam > 0 else math.inf,
        "agreement_tol": agreement_tol, "agreement_horizon_s": horizon,
        "open_loop_status": status_name(ol.status), "open_loop_stop_s": float(ol.t_stop),
        "closed_loop_status": status_name(cl.status),
        "omega_rad_s": omega, "zeta": zeta,
        "Kp": np.asarray(Kp).tolist(), "Kd": np.asarray(Kd).tolist(),
        "gain_units": "Kp: N m/rad (beta), N/m (b); Kd: N m s/rad, N s/m",
        "closed_loop_max_error_rad": float(e_cl_vec[:, :3].max()),
        "closed_loop_max_error_m": float(e_cl_vec[:, 3:].max()),
        "closed_loop_rms_error_rad": float(np.sqrt(np.mean(e_cl_vec[:, :3] ** 2))),
        "closed_loop_rms_error_m": float(np.sqrt(np.mean(e_cl_vec[:, 3:] ** 2))),
        "closed_loop_peak_feedback_effort": np.abs(u_cl - np.asarray(idr.efforts[rows]))
        .max(axis=0).tolist(),
        "max_loop_residual_m": float(max(np.max(np.where(ol.valid, ol.residual, 0)),
                                         np.max(cl.residual))),
    }
    if linearised:
        say("linearised growth rates along the path")
        k = np.arange(0, n + 1, max(1, n // 100))
        rates = linearised_growth_rates(params, jnp.concatenate([xa_d, s.xad[rows]], 1)[k],
                                        desired_q[k, :18], idr.efforts[rows][k], dynamics)
        summary["linearised_rate_max_per_s"] = float(rates.max())
        summary["linearised_rate_mean_per_s"] = float(rates.mean())
    return PaperCheck(jnp.asarray(tt), desired_q, idr.efforts[rows], ol, cl,
                      jnp.asarray(u_cl), jnp.asarray(e_ol), jnp.asarray(e_cl), summary)


def write_paper_check(check: PaperCheck, folder) -> list:
    """CSV files of Fig. 10 (link angles), 11 (planes Q, P), 12 (efforts) and
    ``summary.json``, written atomically into ``folder``; returns their paths."""
    import json
    from pathlib import Path

    from ctjax.geometry import PASSIVE_NAMES
    from ctjax.io import atomic_path, write_table

    folder = Path(folder)
    t = np.asarray(check.t)
    idx = {name: i for i, name in enumerate(PASSIVE_NAMES)}
    ok = np.asarray(check.open_loop.valid)

    def cols(names):
        out = {"t": t}
        for nme in names:
            i = idx[nme]
            out[f"{nme}_desired"] = np.asarray(check.desired_q)[:, i]
            out[f"{nme}_closed_loop"] = np.asarray(check.closed_loop.xp)[:, i]
            out[f"{nme}_open_loop"] = np.where(ok, np.asarray(check.open_loop.xp)[:, i], np.nan)
        return out

    files = []
    f10 = folder / "fig10_link_angles.csv"
    write_table(f10, cols(["au1", "au2", "au3", "ad1", "ad2", "ad3"]))
    f11 = folder / "fig11_planes.csv"
    write_table(f11, cols(list(PASSIVE_NAMES[:12])))
    eff = {"t": t}
    names = ("T1", "T2", "T3", "F1", "F2", "F3")
    for k, nme in enumerate(names):
        eff[f"{nme}_virtual_work"] = np.asarray(check.efforts)[:, k]
    for k, nme in enumerate(names):
        eff[f"{nme}_closed_loop"] = np.asarray(check.closed_loop_efforts)[:, k]
    eff["open_loop_error"] = np.asarray(check.open_loop_error)
    eff["closed_loop_error"] = np.asarray(check.closed_loop_error)
    f12 = folder / "fig12_efforts.csv"
    write_table(f12, eff)
    fs = folder / "summary.json"
    with atomic_path(fs) as tmp:
        tmp.write_text(json.dumps(check.summary, indent=2) + "\n")
    files += [f10, f11, f12, fs]
    return files
