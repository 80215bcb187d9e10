"""Figures of efforts along a motion (the paper's Fig. 7 style) and of the agreement
between the two inverse-dynamics formulations."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from ctjax.io import atomic_path

EFFORT_LABELS = ("T1 (N m)", "T2 (N m)", "T3 (N m)", "F1 (N)", "F2 (N)", "F3 (N)")


def plot_efforts(
    path: str | Path,
    t: np.ndarray,
    series: dict[str, np.ndarray],
    title: str,
) -> Path:
    """Six panels, one per effort; ``series`` maps a label to an array (T, 6)."""
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5), sharex=True)
    styles = ["-", "--", ":", "-."]
    for k, ax in enumerate(axes.flat):
        for j, (label, eff) in enumerate(series.items()):
            ax.plot(t, np.asarray(eff)[:, k], styles[j % len(styles)], lw=1.4, label=label)
        ax.set_ylabel(EFFORT_LABELS[k])
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("t (s)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_relative_error(
    path: str | Path, t: np.ndarray, errors: dict[str, np.ndarray], title: str
) -> Path:
    """|difference| / peak of each effort over time (log scale); ``errors`` label -> (T, 6)."""
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for label, err in errors.items():
        err = np.asarray(err)
        for k in range(6):
            ax.semilogy(t, np.maximum(err[:, k], 1e-18), lw=1.0, label=f"{label} {EFFORT_LABELS[k].split()[0]}")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("|difference| / peak |effort|")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, ncol=3)
    ax.set_title(title)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return Path(path)
