"""Figures of efforts along a motion (the paper's Fig. 7 style) and of the agreement
between the two inverse-dynamics formulations (in % of each effort's peak, Fig. 8's unit)."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from ctjax.io import atomic_path

__all__ = ["EFFORT_LABELS", "ROUND_OFF_PCT", "plot_efforts", "agreement_envelope", "plot_agreement"]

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


ROUND_OFF_PCT = 100.0 * float(np.finfo(float).eps) / 2.0  # % : unit round-off of float64


def agreement_envelope(reference: np.ndarray, other: np.ndarray) -> np.ndarray:
    """``max_k 100 |other_k − reference_k| / peak_k`` (T,), in % of each effort's peak
    ``peak_k = max_t |reference_k|`` (the unit of Fig. 8, ``ctjax.bridges.percent_of_peak``):
    the worst of the six efforts at each time."""
    reference, other = np.asarray(reference, float), np.asarray(other, float)
    peak = np.abs(reference).max(axis=0)
    return (100.0 * np.abs(other - reference) / peak).max(axis=1)


def plot_agreement(
    path: str | Path, t: np.ndarray, reference: np.ndarray, others: dict[str, np.ndarray],
    title: str,
) -> Path:
    """One envelope per formulation: :func:`agreement_envelope` of each ``others`` (label ->
    efforts (T, 6)) against ``reference`` (T, 6) over time ``t`` (T,) s, in % of each
    effort's peak, log scale.  Values below the float64 unit round-off
    (:data:`ROUND_OFF_PCT`, exact agreement included) are drawn at it, as the legend says."""
    fig, ax = plt.subplots(figsize=(9, 4.5))
    top = ROUND_OFF_PCT
    for label, eff in others.items():
        env = agreement_envelope(reference, eff)
        below = env < ROUND_OFF_PCT
        ax.semilogy(t, np.maximum(env, ROUND_OFF_PCT), lw=1.1,
                    label=f"{label}: max over T1..F3 (max {env.max():.2g} %; "
                          f"{int(below.sum())} of {len(env)} samples below the floor)")
        top = max(top, float(env.max()))
    ax.axhline(ROUND_OFF_PCT, color="0.4", ls=":", lw=1,
               label=f"floor: float64 unit round-off, {ROUND_OFF_PCT:.2g} %")
    ax.set_ylim(ROUND_OFF_PCT / 3, max(top * 3, ROUND_OFF_PCT * 300))
    ax.set_xlabel("t (s)")
    ax.set_ylabel("|difference| (% of each effort's peak)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return Path(path)
