"""Figures of a trajectory optimisation: efforts, motion of Q and P, convergence.

Each function writes one PNG through :func:`ctjax.io.atomic_path` and returns its path.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from ctjax.io import atomic_path

__all__ = ["plot_efforts", "plot_motion", "plot_convergence"]

_EFFORTS = ("T1", "T2", "T3", "F1", "F2", "F3")


def _save(fig, path):
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
    return path


def plot_efforts(path, t_nodes, efforts, label="ctjax", others=()):
    """Node efforts (N+1, 6) over time (s): torques (N m) and forces (N), piecewise linear.

    ``others``: extra ``(label, efforts)`` pairs drawn dashed (e.g. IPOPT's answer)."""
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for j in range(6):
        a = ax[0] if j < 3 else ax[1]
        line, = a.plot(t_nodes, efforts[:, j], label=f"{_EFFORTS[j]} ({label})")
        for lab, e in others:
            a.plot(t_nodes, e[:, j], "--", color=line.get_color(), label=f"{_EFFORTS[j]} ({lab})")
    ax[0].set(xlabel="t (s)", ylabel="torque (N m)", title="revolute actuators")
    ax[1].set(xlabel="t (s)", ylabel="force (N)", title="prismatic actuators")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    return _save(fig, path)


def plot_motion(path, t, q):
    """Pose of Q and of P over time from configurations ``q`` (T, 24) at times ``t`` (s)."""
    fig, ax = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    for body, off, row in (("Q", 0, 0), ("P", 6, 1)):
        for j, n in enumerate("xyz"):
            ax[row, 0].plot(t, q[:, off + j], label=f"{n}{body}")
        for j, n in enumerate(("psi", "theta", "phi")):
            ax[row, 1].plot(t, q[:, off + 3 + j], label=f"{n}{body}")
        ax[row, 0].set(ylabel=f"{body} position (m)")
        ax[row, 1].set(ylabel=f"{body} angles (rad)")
    for a in ax.ravel():
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    ax[1, 0].set_xlabel("t (s)")
    ax[1, 1].set_xlabel("t (s)")
    fig.tight_layout()
    return _save(fig, path)


def plot_convergence(path, histories, optimum: float | None = None):
    """Cost and constraint violation per iteration; ``histories`` maps a label to a dict
    with ``cost`` and ``violation`` lists; ``optimum``: a known optimal cost, drawn as a line."""
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    if optimum is not None:
        ax[0].axhline(optimum, color="0.4", ls="--", lw=1, label=f"known optimum {optimum:.11g}")
    for lab, h in histories.items():
        c = np.asarray(h["cost"], dtype=float)
        v = np.asarray(h["violation"], dtype=float)
        ax[0].plot(np.arange(len(c)), c, ".-", label=lab)
        ax[1].semilogy(np.arange(len(v)), np.maximum(v, 1e-16), ".-", label=lab)
    ax[0].set(xlabel="iteration", ylabel="effort cost (N² m² s)", title="cost")
    ax[1].set(xlabel="iteration", ylabel="max constraint violation", title="violation")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend()
    fig.tight_layout()
    return _save(fig, path)
