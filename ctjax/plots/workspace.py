"""Workspace figures: three orthogonal slices and a 3D point cloud of a WorkspaceMap.

Reachable nodes are coloured by log10 cond(J_p); unreachable nodes by their reason
(``ctjax.workspace.REASONS``).  World frame, m, y up (drawn vertical in the cloud,
as in :mod:`ctjax.plots.robot`).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import ListedColormap
from matplotlib.patches import Patch

from ctjax.io import atomic_path
from ctjax.plots.robot import set_equal_limits, to_plot
from ctjax.workspace import REACHABLE, REASONS, WorkspaceMap

__all__ = ["plot_workspace_slices", "plot_workspace_cloud", "REASON_COLOURS"]

REASON_COLOURS = {  # unreachable reasons (reachable nodes use the cond colour map)
    "no_assembly": "0.92",
    "other_mode": "0.75",
    "limits": "#f4c7a1",
    "singular": "#c00000",
}


def _worst_log_cond(wmap: WorkspaceMap) -> np.ndarray:
    """log10 of the largest cond(J_p) over the orientations, (nx, ny, nz); NaN where
    no orientation assembles (the all-NaN case is expected, not an error)."""
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.log10(np.nanmax(wmap.cond, axis=0))


def _nearest(axis: np.ndarray, value: float) -> int:
    return int(np.argmin(np.abs(axis - value)))


def plot_workspace_slices(
    wmap: WorkspaceMap, path: str | Path, *, at: tuple[float, float, float] | None = None,
    title: str | None = None, dpi: int = 120,
) -> Path:
    """Three slices through the node nearest ``at`` (default: the centroid of the
    reachable nodes): horizontal y = const (x-z), vertical z = const (x-y) and
    vertical x = const (z-y).  Returns the path of the PNG written."""
    pts = wmap.points()
    reach = wmap.reachable
    if at is None:
        at = pts[reach].mean(axis=0) if reach.any() else pts.reshape(-1, 3).mean(axis=0)
    i, j, k = (_nearest(wmap.x, at[0]), _nearest(wmap.y, at[1]), _nearest(wmap.z, at[2]))
    logc = _worst_log_cond(wmap)
    reach_c = logc[reach]
    vmin, vmax = ((np.nanmin(reach_c), np.nanmax(reach_c)) if reach.any() else (1.0, 3.0))
    reason_cmap = ListedColormap([REASON_COLOURS.get(r, "w") for r in REASONS])

    slices = [  # (title, horizontal axis, vertical axis, status 2D, logc 2D, labels)
        (f"horizontal slice y = {wmap.y[j]:.3f} m", wmap.x, wmap.z,
         wmap.combined[:, j, :], logc[:, j, :], ("x (m)", "z (m)")),
        (f"vertical slice z = {wmap.z[k]:.3f} m", wmap.x, wmap.y,
         wmap.combined[:, :, k], logc[:, :, k], ("x (m)", "y (m), up")),
        (f"vertical slice x = {wmap.x[i]:.3f} m", wmap.z, wmap.y,
         wmap.combined[i, :, :].T, logc[i, :, :].T, ("z (m)", "y (m), up")),
    ]
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.2))
    try:
        im = None
        for ax, (name, h, v, st, lc, (lh, lv)) in zip(axes, slices, strict=True):
            ext = _extent(h, v)
            ax.imshow(st.T, origin="lower", extent=ext, cmap=reason_cmap, vmin=-0.5,
                      vmax=len(REASONS) - 0.5, interpolation="nearest", aspect="equal")
            shown = np.where(st == REACHABLE, lc, np.nan)
            im = ax.imshow(shown.T, origin="lower", extent=ext, cmap="viridis", vmin=vmin,
                           vmax=vmax, interpolation="nearest", aspect="equal")
            ax.set_title(name, fontsize=10)
            ax.set_xlabel(lh)
            ax.set_ylabel(lv)
        cb = fig.colorbar(im, cax=fig.add_axes((0.915, 0.2, 0.012, 0.62)))
        cb.set_label("reachable: log10 cond(J_p)")
        handles = [Patch(color=REASON_COLOURS[r], label=r.replace("_", " "))
                   for r in REASONS[1:]]
        fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=9, frameon=False)
        o = wmap.orientations
        head = title or "constant-orientation workspace"
        fig.suptitle(f"{head}: volume {wmap.volume * 1e3:.4g} L "
                     f"({int(reach.sum())} of {reach.size} nodes, "
                     f"{len(o)} orientation(s), combine = {wmap.combine}); "
                     f"cond_max = {wmap.cond_max:g}", fontsize=11)
        fig.subplots_adjust(left=0.05, right=0.9, bottom=0.16, top=0.88, wspace=0.28)
        path = Path(path)
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi)
    finally:
        plt.close(fig)
    return path


def _extent(h: np.ndarray, v: np.ndarray) -> list[float]:
    dh = h[1] - h[0] if len(h) > 1 else 1.0
    dv = v[1] - v[0] if len(v) > 1 else 1.0
    return [h[0] - dh / 2, h[-1] + dh / 2, v[0] - dv / 2, v[-1] + dv / 2]


def plot_workspace_cloud(
    wmap: WorkspaceMap, path: str | Path, *, title: str | None = None, dpi: int = 120,
    max_points: int = 20000,
) -> Path:
    """3D scatter of the reachable nodes coloured by log10 cond(J_p); y drawn up."""
    pts = wmap.points()[wmap.reachable]
    logc = _worst_log_cond(wmap)[wmap.reachable]
    if len(pts) > max_points:  # keep the PNG light: an even subsample
        keep = np.linspace(0, len(pts) - 1, max_points).astype(int)
        pts, logc = pts[keep], logc[keep]
    fig = plt.figure(figsize=(7.5, 6.5))
    try:
        ax = fig.add_subplot(projection="3d")
        if len(pts):
            u = to_plot(pts)
            sc = ax.scatter(u[:, 0], u[:, 1], u[:, 2], c=logc, cmap="viridis", s=6,
                            alpha=0.6, depthshade=False)
            fig.colorbar(sc, ax=ax, shrink=0.7, pad=0.1, label="log10 cond(J_p)")
            set_equal_limits(ax, pts, margin=0.02)
        ax.view_init(elev=18.0, azim=-60.0)
        ax.set_title(title or f"reachable nodes: volume {wmap.volume * 1e3:.4g} L", fontsize=10)
        path = Path(path)
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi)
    finally:
        plt.close(fig)
    return path
