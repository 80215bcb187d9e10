"""Animation of a motion: the robot in 3D, a time stamp, the six efforts and cond(J_p).

A motion is given as rows ``t`` (T,) s and closed configurations ``q`` (T, 24); it is
subsampled to ``fps`` frames per second of motion time (:func:`frame_indices`).
GIF through matplotlib's ``PillowWriter`` (Pillow ships with matplotlib); MP4 only
where ``ffmpeg`` is installed.  The file is written atomically: a failed or
interrupted render leaves no partial animation.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib import animation as mpl_animation

from ctjax.console import progress as progress_bar
from ctjax.io import atomic_path
from ctjax.params import Params
from ctjax.plots.robot import RobotArtists, robot_geometry, set_equal_limits
from ctjax.robot import EFFORT_NAMES

__all__ = ["frame_indices", "animate_motion", "writer_for", "print_progress"]



def frame_indices(t: np.ndarray, fps: float) -> np.ndarray:
    """Rows to show: the row nearest each frame time ``t0 + k/fps``, ``k = 0, 1, ...``.

    ``t`` (T,) strictly increasing, s.  Frame times run up to ``t[-1]``; a row is shown
    at most once (a motion sampled more coarsely than ``fps`` shows every row).
    Returns increasing row indices, starting at 0.
    """
    t = np.asarray(t, dtype=float)
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    n = int(np.floor((t[-1] - t[0]) * fps + 1e-9)) + 1
    times = t[0] + np.arange(n) / fps
    right = np.clip(np.searchsorted(t, times), 1, len(t) - 1) if len(t) > 1 else np.zeros(n, int)
    if len(t) > 1:
        left = right - 1
        idx = np.where(np.abs(t[left] - times) <= np.abs(t[right] - times), left, right)
    else:
        idx = right
    return np.unique(idx)


def writer_for(path: Path, fps: float):
    """A matplotlib writer for ``path``'s suffix (.gif: Pillow; .mp4: ffmpeg)."""
    suffix = path.suffix.lower()
    if suffix == ".gif":
        return mpl_animation.PillowWriter(fps=fps)
    if suffix == ".mp4":
        if not mpl_animation.writers.is_available("ffmpeg"):
            raise ValueError(f"{path}: MP4 needs ffmpeg, which is not installed here; "
                             "install ffmpeg or write a .gif")
        return mpl_animation.FFMpegWriter(fps=fps)
    raise ValueError(f"{path}: unknown animation format {suffix!r} (use .gif or .mp4)")


_BAR = None


def print_progress(k: int, n: int) -> None:
    """Default progress report: a bar on stderr (:mod:`ctjax.console`) over the ``n`` frames."""
    global _BAR
    if _BAR is None or k <= 1:
        _BAR = progress_bar(n, "rendering", "frame")
    _BAR.update(1)
    if k >= n:
        _BAR.close()
        _BAR = None


def animate_motion(
    params: Params,
    t: np.ndarray,
    q: np.ndarray,
    path: str | Path,
    *,
    efforts: np.ndarray | None = None,
    cond: np.ndarray | None = None,
    cond_max: float | None = None,
    fps: float = 20.0,
    dpi: int = 80,
    title: str | None = None,
    progress: Callable[[int, int], None] | None = print_progress,
) -> int:
    """Render the motion to ``path`` (.gif or .mp4); return the number of frames.

    Args:
      t: times (T,), s, strictly increasing.
      q: closed configurations (T, 24), world frame (order of docs/conventions.md).
      efforts: optional (T, 6) ``[T1, T2, T3, F1, F2, F3]`` (N m, N), drawn as strip
        charts with a cursor at the frame time.
      cond: optional cond(J_p) (T,), drawn on a log scale (the singularity map along
        the motion), with ``cond_max`` as a dashed line.
      fps: frames per second of motion time (the motion is subsampled to it).
      progress: called as ``progress(k, n)`` after each frame (None: silent).
    """
    path = Path(path)
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != 24 or len(t) != len(q) or len(t) == 0:
        raise ValueError(f"need t (T,) and q (T, 24), got {t.shape} and {q.shape}")
    writer = writer_for(path, fps)  # fail on the format before any work
    rows = frame_indices(t, fps)
    charts = [c for c in (efforts is not None and "T", efforts is not None and "F",
                          cond is not None and "cond") if c]

    fig = plt.figure(figsize=(11.0, 6.0) if charts else (6.4, 6.4))
    try:
        if charts:
            # room between the 3D axes' y label and the charts' labels
            grid = fig.add_gridspec(len(charts), 2, width_ratios=[1.2, 1], left=0.0,
                                    right=0.98, top=0.95, bottom=0.09, wspace=0.32,
                                    hspace=0.3)
        else:
            grid = fig.add_gridspec(1, 1)
        ax3 = fig.add_subplot(grid[:, 0], projection="3d")
        # Fixed limits: the cube around the robot over every shown frame.
        extent = np.vstack([np.vstack(list(robot_geometry(params, q[k]).lines.values()))
                            for k in rows[:: max(1, len(rows) // 25)]])
        robot = RobotArtists(ax3, params, q[rows[0]])
        set_equal_limits(ax3, np.vstack([extent, np.vstack(list(robot.geometry.lines.values()))]))
        ax3.view_init(elev=18.0, azim=-60.0)
        stamp = ax3.text2D(0.02, 0.97, "", transform=ax3.transAxes, fontsize=10)
        if title:
            ax3.set_title(title, fontsize=9)
        cursors = []
        for row, kind in enumerate(charts):
            ax = fig.add_subplot(grid[row, 1])
            if kind == "T":
                for j in range(3):
                    ax.plot(t, efforts[:, j], lw=1, label=EFFORT_NAMES[j])
                ax.set_ylabel("torque (N m)")
            elif kind == "F":
                for j in range(3, 6):
                    ax.plot(t, efforts[:, j], lw=1, label=EFFORT_NAMES[j])
                ax.set_ylabel("force (N)")
            else:
                ax.semilogy(t, cond, color="k", lw=1, label="cond(J_p)")
                if cond_max is not None:
                    ax.axhline(cond_max, color="r", ls="--", lw=0.8, label="threshold")
                ax.set_ylabel("cond(J_p)")
            ax.legend(fontsize=7, loc="upper right", ncol=3)
            ax.grid(alpha=0.3)
            ax.set_xlim(t[0], t[-1] if t[-1] > t[0] else t[0] + 1)
            if row == len(charts) - 1:
                ax.set_xlabel("t (s)")
            cursors.append(ax.axvline(t[0], color="0.3", lw=1))

        with atomic_path(path) as tmp:
            with writer.saving(fig, str(tmp), dpi):
                for n, k in enumerate(rows, start=1):
                    robot.update(q[k])
                    stamp.set_text(f"t = {t[k]:.2f} s")
                    for c in cursors:
                        c.set_xdata([t[k], t[k]])
                    writer.grab_frame()
                    if progress is not None:
                        progress(n, len(rows))
    finally:
        plt.close(fig)
    return len(rows)
