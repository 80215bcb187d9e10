"""Figures of the inverse-then-forward check (the paper's Fig. 10–12) and of error growth.

Each function takes a :class:`ctjax.simulation.PaperCheck` and a folder, writes a PNG
atomically and returns its path.  Desired motion dashed, the closed-loop simulation
(feed-forward plus PD tracking) solid, the open-loop replay dotted up to where it stops.
The three lie on top of each other at plotting resolution, so under each quantity a
log-scale panel shows the tracking error ``|simulated − desired|``; a vertical line marks
where the open-loop replay stops, with its status.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D

from ctjax.geometry import PASSIVE_NAMES
from ctjax.io import atomic_path

__all__ = ["plot_link_angles", "plot_planes", "plot_efforts", "plot_error_growth",
           "plot_paper_check", "tracking_errors"]

_IDX = {n: i for i, n in enumerate(PASSIVE_NAMES)}
_STOP_STYLE = dict(color="C3", ls="-.", lw=0.9, alpha=0.8)
_EFFORTS = ("T1", "T2", "T3", "F1", "F2", "F3")


def _save(fig, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return path


def _positive(e: np.ndarray) -> np.ndarray:
    """``e`` with the non-positive entries (exact agreement) as NaN: left out of a log axis."""
    e = np.asarray(e, dtype=float)
    return np.where(e > 0, e, np.nan)


def tracking_errors(check, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``|simulated − desired|`` (T,) of passive coordinate ``name`` (rad or m), closed loop
    and open loop; the open loop's is NaN after it stops (rows not ``valid``)."""
    i = _IDX[name]
    d = np.asarray(check.desired_q)[:, i]
    cl = np.abs(np.asarray(check.closed_loop.xp)[:, i] - d)
    ol = np.abs(np.asarray(check.open_loop.xp)[:, i] - d)
    return cl, np.where(np.asarray(check.open_loop.valid), ol, np.nan)


def _open_loop_stopped(check) -> bool:
    return check.summary["open_loop_status"] != "ok"


def _stop_text(check) -> str:
    s = check.summary
    if _open_loop_stopped(check):
        return f"open loop stops at t = {s['open_loop_stop_s']:.3g} s ({s['open_loop_status']})"
    return f"open loop runs to t = {s['open_loop_stop_s']:.3g} s (status ok)"


def _mark_stop(ax, check) -> None:
    if _open_loop_stopped(check):
        ax.axvline(check.summary["open_loop_stop_s"], gid="open_loop_stop", **_STOP_STYLE)


def _series(ax, err_ax, check, name):
    """Values of ``name`` (desired, closed loop, open loop) in ``ax``, errors in ``err_ax``."""
    i = _IDX[name]
    t = np.asarray(check.t)
    ok = np.asarray(check.open_loop.valid)
    desired = np.asarray(check.desired_q)[:, i]
    closed = np.asarray(check.closed_loop.xp)[:, i]
    ax.plot(t, desired, "k--", lw=1.2)
    ax.plot(t, closed, "C0", lw=1.0)
    ax.plot(t[ok], np.asarray(check.open_loop.xp)[ok, i], "C3:", lw=1.5)
    # the limits of the desired motion: an open loop that runs away leaves the panel
    lo, hi = min(desired.min(), closed.min()), max(desired.max(), closed.max())
    pad = 0.08 * (hi - lo) if hi > lo else 0.05 * max(abs(hi), 1.0)
    ax.set_ylim(lo - pad, hi + pad)
    ax.set_title(name, fontsize=9)
    ax.grid(alpha=0.3)
    _mark_stop(ax, check)
    e_cl, e_ol = tracking_errors(check, name)
    err_ax.semilogy(t, _positive(e_cl), "C0", lw=1.0, gid="error_closed_loop_" + name)
    err_ax.semilogy(t, _positive(e_ol), "C3:", lw=1.5, gid="error_open_loop_" + name)
    err_ax.axhline(check.summary["agreement_tol"], color="0.5", ls=":", lw=0.9)
    err_ax.grid(alpha=0.3, which="major")
    _mark_stop(err_ax, check)


def _legend_handles(check) -> list:
    tol = check.summary["agreement_tol"]
    h = [Line2D([], [], color="k", ls="--", lw=1.2, label="desired"),
         Line2D([], [], color="C0", lw=1.0, label="simulated, feed-forward + PD (closed loop)"),
         Line2D([], [], color="C3", ls=":", lw=1.5, label="simulated, open loop")]
    h.append(Line2D([], [], color="0.5", ls=":", lw=0.9,
                    label=f"open-loop agreement tolerance {tol:g} (rad or m)"))
    if _open_loop_stopped(check):
        h.append(Line2D([], [], label=_stop_text(check), **_STOP_STYLE))
    return h


def _grid(n_rows: int, n_cols: int, width: float):
    """Figure with ``n_rows`` value rows, each followed by a shorter log-error row."""
    fig, axes = plt.subplots(2 * n_rows, n_cols, figsize=(width, 3.6 * n_rows + 0.9), sharex=True,
                             gridspec_kw=dict(height_ratios=[2.0, 1.25] * n_rows))
    return fig, axes[0::2], axes[1::2]


def _finish(fig, axes_bottom, check, title: str) -> None:
    for ax in axes_bottom:
        ax.set_xlabel("t (s)")
    fig.suptitle(f"{title}\n{_stop_text(check)}", fontsize=11)
    fig.legend(handles=_legend_handles(check), loc="lower center", ncol=3, fontsize=8,
               frameon=False)
    fig.tight_layout(rect=(0, 0.06, 1, 1))


def plot_link_angles(check, folder: str | Path) -> Path:
    """Fig. 10: upper and lower link angles au1..3, ad1..3 (rad), desired vs simulated, with
    the tracking error |simulated − desired| (rad, log scale) under each."""
    return _save(_link_angles_figure(check), Path(folder) / "fig10_link_angles.png")


def _link_angles_figure(check):
    fig, vals, errs = _grid(2, 3, 11)
    for k, name in enumerate(["au1", "au2", "au3", "ad1", "ad2", "ad3"]):
        _series(vals[k // 3, k % 3], errs[k // 3, k % 3], check, name)
    vals[0, 0].set_ylabel("upper link angle (rad)")
    vals[1, 0].set_ylabel("lower link angle (rad)")
    for row in errs:
        row[0].set_ylabel("|sim − desired| (rad)")
    _finish(fig, errs[-1], check, "Fig. 10 (ctjax): link angles along Eq. 42, desired vs "
            "forward simulation; under each, the tracking error")
    return fig


def plot_planes(check, folder: str | Path) -> Path:
    """Fig. 11: pose of the platform Q and of the middle plane P (m, rad), desired vs
    simulated, with the tracking error (log scale) under each."""
    return _save(_planes_figure(check), Path(folder) / "fig11_planes.png")


def _planes_figure(check):
    fig, vals, errs = _grid(2, 6, 16)
    for row, body in enumerate("QP"):
        for k, c in enumerate(["x", "y", "z", "psi", "theta", "phi"]):
            _series(vals[row, k], errs[row, k], check, f"{c}{body}")
        vals[row, 0].set_ylabel(f"plane {body}: m / rad")
        errs[row, 0].set_ylabel("|sim − desired| (m / rad)")
    _finish(fig, errs[-1], check, "Fig. 11 (ctjax): planes Q (top) and P (bottom), desired vs "
            "forward simulation; under each, the tracking error")
    return fig


def plot_efforts(check, folder: str | Path) -> Path:
    """Fig. 12: virtual-work efforts along the path (the open loop applies exactly these)
    and the closed-loop applied efforts, with the PD share |applied − virtual work|
    (N m or N, log scale) under each."""
    return _save(_efforts_figure(check), Path(folder) / "fig12_efforts.png")


def _efforts_figure(check):
    t = np.asarray(check.t)
    ff = np.asarray(check.efforts)
    cl = np.asarray(check.closed_loop_efforts)
    fig, vals, errs = _grid(2, 3, 11)
    units = ["N m"] * 3 + ["N"] * 3
    for k in range(6):
        ax, eax = vals[k // 3, k % 3], errs[k // 3, k % 3]
        ax.plot(t, ff[:, k], "k-", lw=1.2)
        ax.plot(t, cl[:, k], "C0--", lw=0.9)
        ax.set_title(f"{_EFFORTS[k]} ({units[k]})", fontsize=9)
        ax.grid(alpha=0.3)
        _mark_stop(ax, check)
        eax.semilogy(t, _positive(np.abs(cl[:, k] - ff[:, k])), "C0", lw=1.0,
                     gid="pd_share_" + _EFFORTS[k])
        eax.grid(alpha=0.3, which="major")
        _mark_stop(eax, check)
    for row, unit in zip(errs, ("N m", "N"), strict=True):
        row[0].set_ylabel(f"|applied − VW| ({unit})")
    vals[0, 0].set_ylabel("torque (N m)")
    vals[1, 0].set_ylabel("force (N)")
    for ax in errs[-1]:
        ax.set_xlabel("t (s)")
    handles = [Line2D([], [], color="k", lw=1.2, label="virtual work, feed-forward (= open loop)"),
               Line2D([], [], color="C0", ls="--", lw=0.9, label="applied, closed loop"),
               Line2D([], [], color="C0", lw=1.0, label="PD share |applied − virtual work| (log)")]
    if _open_loop_stopped(check):
        handles.append(Line2D([], [], label=_stop_text(check), **_STOP_STYLE))
    fig.suptitle(f"Fig. 12 (ctjax): actuator efforts along Eq. 42\n{_stop_text(check)}", fontsize=11)
    fig.legend(handles=handles, loc="lower center", ncol=2, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    return fig


def plot_error_growth(check, folder: str | Path) -> Path:
    """Open-loop replay error (max over the actuators) vs time, log scale, with the fit."""
    t = np.asarray(check.t)
    s = check.summary
    e_ol = np.asarray(check.open_loop_error)
    e_cl = np.asarray(check.closed_loop_error)
    fig, ax = plt.subplots(figsize=(7, 4.2))
    ok = np.asarray(check.open_loop.valid)
    ax.semilogy(t[ok], _positive(e_ol[ok]), "C3", lw=1, label="open loop")
    ax.semilogy(t, _positive(e_cl), "C0", lw=1, label="feed-forward + PD")
    lo, hi = s["fit_window_s"]
    tf = np.linspace(lo, hi, 50)
    ax.semilogy(tf, np.exp(s["fit_intercept"] + s["growth_rate_per_s"] * tf), "k--", lw=1,
                label=f"fit: rate {s['growth_rate_per_s']:.3g} 1/s")
    ax.axhline(s["agreement_tol"], color="grey", lw=0.8, ls=":")
    if _open_loop_stopped(check):
        ax.axvline(s["open_loop_stop_s"], label=_stop_text(check), **_STOP_STYLE)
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
