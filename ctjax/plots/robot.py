"""3D drawing of the CT-3RPRS at any configuration (matplotlib), its planes labelled P and Q
and, in :func:`plot_robot`, a legend naming the bodies of the body table (:data:`LEGEND`).

Every coordinate handed to matplotlib comes from :func:`robot_geometry`, which builds
it from :func:`ctjax.joint_points` and :func:`ctjax.body_poses` only (world frame,
m).  Tests read the artists back (``gid`` = part name) and compare.

Matplotlib's 3D axes have their third axis vertical; docs/conventions.md has **y up**.  The
world point ``(x, y, z)`` is drawn at plot coordinates ``(z, x, y)`` — a cyclic
permutation, i.e. a proper rotation, so the picture is not mirrored — with the axes
labelled by their world names and equal scaling on all three.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import MaxNLocator

from ctjax.geometry import body_poses, joint_points
from ctjax.io import atomic_path
from ctjax.params import Params
from ctjax.program_store import stored

__all__ = [
    "RobotGeometry", "robot_geometry", "to_plot", "from_plot", "RobotArtists",
    "draw_robot", "plot_robot", "set_equal_limits", "STYLE", "LEGEND", "add_legend",
]

# part name -> (colour, line width); one Line3D per part and leg (gid "name" or "name_i")
STYLE: dict[str, tuple[str, float]] = {
    "base": ("0.35", 2.5),
    "base_post": ("0.35", 1.5),
    "platform": ("tab:purple", 2.5),
    "platform_post": ("tab:purple", 1.5),
    "plate": ("tab:blue", 2.0),
    "rail": ("k", 1.2),
    "carriage": ("tab:orange", 3.0),
    "upper_link": ("tab:red", 2.2),
    "lower_link": ("tab:green", 2.2),
}
_MARKERS: dict[str, tuple[str, str, float]] = {
    # joint set -> (colour, marker, size)
    "A": ("0.2", "o", 30.0),
    "C": ("tab:purple", "o", 30.0),
    "hinge_u": ("tab:red", "s", 14.0),
    "hinge_d": ("tab:green", "s", 14.0),
    "revolute": ("tab:blue", "^", 18.0),
}
# Legend entries: (label, drawn part (a STYLE key) or None, joint set (a _MARKERS key) or
# None, the bodies of ctjax.robot.BODIES the entry stands for).  The base is fixed, so no body
# of the table; the rails are drawn as the common axis of each leg's beta_i and b_i.
LEGEND: tuple[tuple[str, str | None, str | None, tuple[str, ...]], ...] = (
    ("base (fixed), spherical joints A_i", "base", "A", ()),
    ("platform Q (body Q), spherical joints C_i", "platform", "C", ("Q",)),
    ("middle plane P (body BA)", "plate", None, ("BA",)),
    ("revolute actuators beta_i (bodies RA)", None, "revolute", ("RA",)),
    ("rails: axes of beta_i and b_i", "rail", None, ()),
    ("prismatic actuators b_i: carriages (bodies SA)", "carriage", None, ("SA",)),
    ("upper links (bodies Lu), hinges", "upper_link", "hinge_u", ("Lu",)),
    ("lower links (bodies Ld), hinges", "lower_link", "hinge_d", ("Ld",)),
)
_PLANE_LABEL_OFFSET = 0.06  # m: the labels P and Q sit this far from the plane centres, along x


class RobotGeometry(NamedTuple):
    """World coordinates (m) of what the drawing shows.

    ``lines``: part gid -> polyline (k, 3); ``points``: joint set -> (3, 3), one row
    per leg, exactly the corresponding :class:`ctjax.geometry.JointPoints` field.
    """

    lines: dict[str, np.ndarray]
    points: dict[str, np.ndarray]


@stored(name="robot_drawing")
def _kinematics(params: Params, q: jax.Array):
    # jitted once: an animation calls this per frame
    return joint_points(params, q), body_poses(params, q).R


def robot_geometry(params: Params, q: np.ndarray) -> RobotGeometry:
    """Polylines and joint markers of the robot at ``q`` (24,), world frame, m.

    Base and platform plates are drawn through the spherical-joint points moved back
    by ``h_s`` along the plate normal (Eq. 1 and Eq. 3); each rail runs along the
    carriage's z axis (``body_poses``) from the revolute actuator to ``max(b, b_max)``;
    each carriage joins its two link hinges through the rail point; links run from
    hinge to tip (Eq. 6).  At a closed configuration link tips coincide with ``A`` and
    ``C``.
    """
    q = np.asarray(q, dtype=float)
    if q.shape != (24,):
        raise ValueError(f"q must have shape (24,), got {q.shape}")
    jp_raw, R = _kinematics(params, jnp.asarray(q))
    jp = {k: np.asarray(v) for k, v in jp_raw._asdict().items()}
    R = np.asarray(R)
    h_s = float(params.h_s)
    up_world = np.array([0.0, 1.0, 0.0])  # the base is fixed and level
    up_Q = R[0][:, 1]                     # platform normal: y axis of H_Q
    base = jp["A"] - h_s * up_world
    plat = jp["C"] + h_s * up_Q
    lines: dict[str, np.ndarray] = {
        "base": np.vstack([base, base[:1]]),
        "platform": np.vstack([plat, plat[:1]]),
        "plate": np.vstack([jp["revolute"], jp["revolute"][:1]]),
    }
    centre_P = q[6:9]
    b_end = max(float(params.b_max), float(np.max(q[21:24])))
    for i in range(3):
        axis = R[5 + i][:, 2]  # SA_i frame z axis = the rail direction (body table of docs/conventions.md)
        n = str(i + 1)
        lines["base_post_" + n] = np.vstack([base[i], jp["A"][i]])
        lines["platform_post_" + n] = np.vstack([plat[i], jp["C"][i]])
        lines["rail_" + n] = np.vstack([jp["revolute"][i], centre_P + b_end * axis])
        lines["carriage_" + n] = np.vstack([jp["hinge_d"][i], jp["rail"][i], jp["hinge_u"][i]])
        lines["upper_link_" + n] = np.vstack([jp["hinge_u"][i], jp["tip_u"][i]])
        lines["lower_link_" + n] = np.vstack([jp["hinge_d"][i], jp["tip_d"][i]])
    points = {k: jp[k] for k in _MARKERS}
    return RobotGeometry(lines, points)


def to_plot(xyz: np.ndarray) -> np.ndarray:
    """World ``(..., 3)`` ``(x, y, z)`` -> plot ``(z, x, y)`` (y drawn vertical)."""
    xyz = np.asarray(xyz)
    return xyz[..., [2, 0, 1]]


def from_plot(uvw: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_plot`."""
    uvw = np.asarray(uvw)
    return uvw[..., [1, 2, 0]]


def set_equal_limits(ax, xyz: np.ndarray, margin: float = 0.05) -> None:
    """Equal scaling: a cube around world points ``xyz`` (n, 3), m, with a margin."""
    p = to_plot(np.asarray(xyz).reshape(-1, 3))
    lo, hi = p.min(axis=0), p.max(axis=0)
    centre, half = (lo + hi) / 2, (hi - lo).max() / 2 + margin
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(5))
    ax.set_xlabel("z (m)")
    ax.set_ylabel("x (m)")
    ax.set_zlabel("y (m), up")


class RobotArtists:
    """The matplotlib artists of one drawn robot; :meth:`update` moves them to a new q."""

    def __init__(self, ax, params: Params, q: np.ndarray):
        self.ax, self.params = ax, params
        geo = robot_geometry(params, q)
        self.lines = {}
        for gid, xyz in geo.lines.items():
            colour, width = STYLE[gid.rstrip("123").rstrip("_")]
            u = to_plot(xyz)
            (ln,) = ax.plot(u[:, 0], u[:, 1], u[:, 2], color=colour, lw=width, gid=gid)
            self.lines[gid] = ln
        self.points = {}
        for name, xyz in geo.points.items():
            colour, marker, size = _MARKERS[name]
            u = to_plot(xyz)
            self.points[name] = ax.scatter(u[:, 0], u[:, 1], u[:, 2], color=colour,
                                           marker=marker, s=size, gid=name, depthshade=False)
        self.labels = {}
        for name, xyz in _label_points(q).items():
            u = to_plot(xyz)
            colour = STYLE[_LABELLED[name]][0]
            self.labels[name] = ax.text(u[0], u[1], u[2], name, color=colour, fontsize=10,
                                        fontweight="bold", ha="center", va="center", zorder=10,
                                        gid="label_" + name,
                                        bbox=dict(boxstyle="round,pad=0.15", fc="white",
                                                  ec=colour, lw=0.8, alpha=0.9))
        self.geometry = geo

    def update(self, q: np.ndarray) -> RobotGeometry:
        geo = robot_geometry(self.params, q)
        for gid, xyz in geo.lines.items():
            u = to_plot(xyz)
            self.lines[gid].set_data_3d(u[:, 0], u[:, 1], u[:, 2])
        for name, xyz in geo.points.items():
            u = to_plot(xyz)
            self.points[name]._offsets3d = (u[:, 0], u[:, 1], u[:, 2])
        for name, xyz in _label_points(q).items():
            u = to_plot(xyz)
            self.labels[name].set_position_3d((u[0], u[1], u[2]))
        self.geometry = geo
        return geo


_LABELLED = {"P": "plate", "Q": "platform"}  # label -> the drawn part whose colour it takes


def _label_points(q: np.ndarray) -> dict[str, np.ndarray]:
    """World positions (m) of the labels P and Q: each plane's centre (q[6:9], q[0:3])
    moved by :data:`_PLANE_LABEL_OFFSET` along world x, off the central rail and post."""
    q = np.asarray(q, dtype=float)
    off = np.array([_PLANE_LABEL_OFFSET, 0.0, 0.0])
    return {"P": q[6:9] + off, "Q": q[0:3] + off}


def add_legend(ax, **kwargs):
    """A legend naming the drawn bodies (:data:`LEGEND`), each entry in its part's line
    and joint style; ``kwargs`` go to ``ax.legend``.  Returns the legend."""
    from matplotlib.lines import Line2D

    handles = []
    for label, part, joints, _ in LEGEND:
        style: dict = dict(ls="none")
        if part is not None:
            colour, width = STYLE[part]
            style = dict(color=colour, lw=width)
        if joints is not None:
            colour, marker, size = _MARKERS[joints]
            style.update(marker=marker, markersize=size ** 0.5 + 1.0, markerfacecolor=colour,
                         markeredgecolor=colour)
            style.setdefault("color", colour)
        h = Line2D([], [], label=label, **style)
        h.set_gid("legend_" + (part or joints))
        handles.append(h)
    opts = dict(loc="upper left", fontsize=7, framealpha=0.85)
    opts.update(kwargs)
    return ax.legend(handles=handles, **opts)


def draw_robot(ax, params: Params, q: np.ndarray, *, limits: bool = True,
               legend: bool = True) -> RobotArtists:
    """Draw the robot at ``q`` (24,) into a 3D axes, the planes labelled P and Q; equal
    scaling unless ``limits=False``; a legend of the bodies (:func:`add_legend`) unless
    ``legend=False``."""
    art = RobotArtists(ax, params, q)
    if limits:
        set_equal_limits(ax, np.vstack(list(art.geometry.lines.values())))
    if legend:
        add_legend(ax)
    return art


def plot_robot(
    params: Params, q: np.ndarray, path: str | Path, *, title: str | None = None,
    dpi: int = 120, elev: float = 18.0, azim: float = -60.0,
) -> Path:
    """Write a PNG of the robot at ``q`` (24,) to ``path`` (atomically); return the path."""
    fig = plt.figure(figsize=(6.4, 6.4))
    try:
        ax = fig.add_subplot(projection="3d")
        draw_robot(ax, params, q, legend=False)
        add_legend(ax, loc="lower center", bbox_to_anchor=(0.5, 0.01), ncol=2, fontsize=6.5,
                   bbox_transform=fig.transFigure, frameon=False)
        fig.subplots_adjust(left=0.02, right=0.92, bottom=0.12, top=0.96)
        ax.view_init(elev=elev, azim=azim)
        if title:
            ax.set_title(title, fontsize=9)
        path = Path(path)
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi)
    finally:
        plt.close(fig)
    return path
