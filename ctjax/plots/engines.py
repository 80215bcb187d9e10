"""Figures of the engine cross-validation: the paper's Fig. 7 (efforts) and Fig. 8 (error).

Each function takes arrays, writes one PNG atomically and returns its path.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import NullFormatter

from ctjax.io import atomic_path

__all__ = ["plot_efforts", "plot_effort_errors", "plot_convergence"]

EFFORT_LABELS = ("T1 (N m)", "T2 (N m)", "T3 (N m)", "F1 (N)", "F2 (N)", "F3 (N)")


def plot_efforts(path: str | Path, t, reference, engines: dict, title: str = "") -> Path:
    """Fig. 7: the six efforts over time, ctjax (line) against each engine.

    ``t`` (T,) s; ``reference`` (T, 6) ctjax's efforts; ``engines`` maps a label to
    ``(t_e (T_e,), efforts (T_e, 6))``.
    """
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5), sharex=True)
    styles = [dict(ls="none", marker="o", ms=3, mfc="none"), dict(ls="--", lw=1.2)]
    for j, ax in enumerate(axes.ravel()):
        ax.plot(t, reference[:, j], "k-", lw=2.2, alpha=0.35, label="ctjax (virtual work)")
        for (label, (te, e)), st in zip(engines.items(), styles, strict=False):
            stride = max(1, len(te) // 60) if st.get("marker") else 1
            ax.plot(te[::stride], e[::stride, j], label=label, **st)
        ax.set_ylabel(EFFORT_LABELS[j])
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("t (s)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def plot_effort_errors(path: str | Path, errors: dict, title: str = "") -> Path:
    """Fig. 8: |engine − ctjax| as a percentage of each effort's peak, log scale.

    ``errors`` maps a label to ``(t (T,), percent (T, 6))``.
    """
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5), sharex=True)
    for j, ax in enumerate(axes.ravel()):
        for label, (te, pe) in errors.items():
            ax.semilogy(te, np.maximum(np.abs(pe[:, j]), 1e-16), lw=0.9, label=label)
        ax.axhline(1.0, color="r", ls=":", lw=1, label="paper vs Simscape (~1 %)")
        ax.axhline(0.01, color="m", ls=":", lw=1, label="target 0.01 %")
        ax.set_ylabel(f"error of {EFFORT_LABELS[j].split()[0]} (% of peak)")
        ax.grid(alpha=0.3, which="both")
    for ax in axes[1]:
        ax.set_xlabel("t (s)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def plot_convergence(path: str | Path, rows: list[dict]) -> Path:
    """Max error (% of peak, worst effort) of the MuJoCo run against servo bandwidth
    and time step.  ``rows``: dicts with ``omega``, ``timestep``, ``max_pct``."""
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    for ax, key, other in ((a1, "omega", "timestep"), (a2, "timestep", "omega")):
        groups: dict[float, list[dict]] = {}
        for r in rows:
            groups.setdefault(r[other], []).append(r)
        for val, rs in groups.items():
            if len(rs) < 2:
                continue
            rs = sorted(rs, key=lambda r: r[key])
            ys = [r["max_pct"] for r in rs]
            ax.loglog([r[key] for r in rs], ys, "o-", label=f"{other} = {val:g}")
            # At least a decade of y range, so that a flat line looks flat.
            lo, hi = min(ys), max(ys)
            if hi / lo < 10:
                mid = (lo * hi) ** 0.5
                ax.set_ylim(mid / 10**0.5 / 1.5, mid * 10**0.5 * 1.5)
        # ticks at the runs' own values: the minor labels of a short log axis collide
        xs = sorted({r[key] for r in rows})
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xticks(xs, [f"{x:g}" for x in xs])
        ax.set_xlabel("servo bandwidth ω (rad/s)" if key == "omega" else "time step (s)")
        ax.set_ylabel("max error, worst effort (% of peak)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.suptitle("MuJoCo vs ctjax along Eq. 41: convergence")
    fig.tight_layout()
    return _save(fig, path)


def _save(fig, path) -> Path:
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return path
