"""Figures of the inverse-then-forward check (the paper's Fig. 10–12) and of error growth.

Each function takes a :class:`ctjax.simulation.PaperCheck` and a folder, writes a PNG
atomically and returns its path.  Desired motion dashed, the closed-loop simulation
(feed-forward plus PD tracking) solid, the open-loop replay dotted while it agrees.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from ctjax.geometry import PASSIVE_NAMES
from ctjax.io import atomic_path

__all__ = ["plot_link_angles", "plot_planes", "plot_efforts", "plot_error_growth",
           "plot_paper_check"]

_IDX = {n: i for i, n in enumerate(PASSIVE_NAMES)}


def _save(fig, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return path


def _series(ax, check, name, unit_scale=1.0):
    i = _IDX[name]
    t = np.asarray(check.t)
    ol = np.asarray(check.open_loop.xp)[:, i] * unit_scale
    horizon = t <= check.summary["agreement_horizon_s"]
    ax.plot(t, np.asarray(check.desired_q)[:, i] * unit_scale, "k--", lw=1.2, label="desired")
    ax.plot(t, np.asarray(check.closed_loop.xp)[:, i] * unit_scale, "C0", lw=1.0,
            label="simulated (feed-forward + PD)")
    ax.plot(t[horizon], ol[horizon], "C3:", lw=1.5, label="simulated open-loop")
    ax.set_title(name, fontsize=9)
    ax.grid(alpha=0.3)


def plot_link_angles(check, folder: str | Path) -> Path:
    """Fig. 10: desired vs simulated upper and lower link angles au1..3, ad1..3 (rad)."""
    fig, axes = plt.subplots(2, 3, figsize=(11, 5.5), sharex=True)
    for k, name in enumerate(["au1", "au2", "au3", "ad1", "ad2", "ad3"]):
        _series(axes.flat[k], check, name)
    for ax in axes[1]:
        ax.set_xlabel("t (s)")
    axes[0, 0].set_ylabel("upper link angle (rad)")
    axes[1, 0].set_ylabel("lower link angle (rad)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Fig. 10 (ctjax): link angles along Eq. 42, desired vs forward simulation")
    fig.tight_layout()
    return _save(fig, Path(folder) / "fig10_link_angles.png")


def plot_planes(check, folder: str | Path) -> Path:
    """Fig. 11: pose of the platform Q and of the middle plane P (m, rad)."""
    fig, axes = plt.subplots(2, 6, figsize=(16, 5.5), sharex=True)
    for row, body in enumerate("QP"):
        for k, c in enumerate(["x", "y", "z", "psi", "theta", "phi"]):
            _series(axes[row, k], check, f"{c}{body}")
        axes[row, 0].set_ylabel(f"plane {body}: m / rad")
    for ax in axes[1]:
        ax.set_xlabel("t (s)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Fig. 11 (ctjax): planes Q (top) and P (bottom), desired vs forward simulation")
    fig.tight_layout()
    return _save(fig, Path(folder) / "fig11_planes.png")


def plot_efforts(check, folder: str | Path) -> Path:
    """Fig. 12: virtual-work efforts along the path, and the closed-loop applied efforts."""
    t = np.asarray(check.t)
    ff = np.asarray(check.efforts)
    cl = np.asarray(check.closed_loop_efforts)
    fig, axes = plt.subplots(2, 3, figsize=(11, 5.5), sharex=True)
    names = ["T1 (N m)", "T2 (N m)", "T3 (N m)", "F1 (N)", "F2 (N)", "F3 (N)"]
    for k, ax in enumerate(axes.flat):
        ax.plot(t, ff[:, k], "k-", lw=1.2, label="virtual work (feed-forward)")
        ax.plot(t, cl[:, k], "C0--", lw=0.9, label="applied, closed loop")
        ax.set_title(names[k], fontsize=9)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("t (s)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Fig. 12 (ctjax): actuator efforts along Eq. 42")
    fig.tight_layout()
    return _save(fig, Path(folder) / "fig12_efforts.png")


def plot_error_growth(check, folder: str | Path) -> Path:
    """Open-loop replay error (max over the actuators) vs time, log scale, with the fit."""
    t = np.asarray(check.t)
    s = check.summary
    e_ol = np.asarray(check.open_loop_error)
    e_cl = np.asarray(check.closed_loop_error)
    fig, ax = plt.subplots(figsize=(7, 4.2))
    ok = np.asarray(check.open_loop.valid)
    ax.semilogy(t[ok], np.maximum(e_ol[ok], 1e-17), "C3", lw=1, label="open loop")
    ax.semilogy(t, np.maximum(e_cl, 1e-17), "C0", lw=1, label="feed-forward + PD")
    lo, hi = s["fit_window_s"]
    tf = np.linspace(lo, hi, 50)
    ax.semilogy(tf, np.exp(s["fit_intercept"] + s["growth_rate_per_s"] * tf), "k--", lw=1,
                label=f"fit: rate {s['growth_rate_per_s']:.3g} 1/s")
    ax.axhline(s["agreement_tol"], color="grey", lw=0.8, ls=":")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("max |Xa_sim − Xa_desired| (rad or m)")
    ax.set_title("Open-loop replay along Eq. 42: small errors grow exponentially")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, Path(folder) / "error_growth.png")


def plot_paper_check(check, folder: str | Path) -> list[Path]:
    """All four figures; returns their paths."""
    return [plot_link_angles(check, folder), plot_planes(check, folder),
            plot_efforts(check, folder), plot_error_growth(check, folder)]
