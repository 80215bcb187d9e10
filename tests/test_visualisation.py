"""Drawing, animation, workspace and singularity maps.

Checks compare with something independent of the code under test: the docs/conventions.md
closed-form home pose and joint formulas, the triangle inequality on each leg's
chain (an exact reach bound), a finite-difference J_p, the frame count a given fps
implies, and the files read back (PIL) rather than just produced.
"""

from __future__ import annotations

import csv
import json
import math
import warnings

import jax
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from PIL import Image  # noqa: E402

import ctjax  # noqa: E402
from ctjax.cli import main as cli_main  # noqa: E402
from ctjax.geometry import constraint_residual  # noqa: E402
from ctjax.inverse_dynamics import follow_path  # noqa: E402
from ctjax.plots.animation import frame_indices  # noqa: E402
from ctjax.plots.robot import LEGEND, draw_robot, from_plot, robot_geometry  # noqa: E402
from ctjax.workspace import (  # noqa: E402
    NO_ASSEMBLY,
    REACHABLE,
    SingularityWarning,
    condition_numbers,
    grid_axis,
    singularity_warning,
    workspace_map,
)

GEOM_TOL = 1e-12   # m: drawn coordinates are copies of computed ones (round-off only)
CLOSE_TOL = 1e-9   # m: loop closure of a converged solve (ctjax ACCEPT_TOL)
HOME_TOL = 1e-9    # m, rad: Newton solution vs the docs/conventions.md closed form
FD_COND_TOL = 1e-5  # relative: central differences of J_p, step 1e-6 (error ~1e-10)
GAMMA = (0.0, 2 * math.pi / 3, -2 * math.pi / 3)
XA_TILTED = (0.2, -0.1, 0.15, 0.31, 0.37, 0.43)  # a pose away from home, inside the limits


def solve_fk(params, xa):
    """Closed q (24,) at actuators xa (6,), by the draw command's compiled solver."""
    sol = follow_path(params, np.asarray(xa)[None])
    assert bool(np.asarray(sol.converged)[0])
    return np.asarray(sol.q)[0]


@pytest.fixture(scope="module")
def params():
    return ctjax.Params.paper()


def ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def model_home(p, b=0.35):
    """docs/conventions.md, 'Home pose', written out independently of ctjax.geometry."""
    au = math.acos((b - float(p.r_Q)) / float(p.l_u))
    ad = math.acos((b - float(p.r_o)) / float(p.l_d))
    yP = float(p.h_s + p.h_r) + float(p.l_d) * math.sin(ad)
    yQ = yP + float(p.h_r) + float(p.l_u) * math.sin(au) + float(p.h_s)
    A = np.array([ry(g) @ [0, float(p.h_s), float(p.r_o)] for g in GAMMA])
    C = np.array([ry(g) @ [0, -float(p.h_s), float(p.r_Q)] for g in GAMMA]) + [0, yQ, 0]
    return dict(au=au, ad=ad, yP=yP, yQ=yQ, A=A, C=C)


def drawn(ax):
    """World coordinates that the axes hold: gid -> (k, 3) for lines and markers."""
    out = {}
    for ln in ax.lines:
        out[ln.get_gid()] = from_plot(np.column_stack(ln.get_data_3d()))
    for coll in ax.collections:
        if coll.get_gid():
            out[coll.get_gid()] = from_plot(np.column_stack(coll._offsets3d))
    return out


# ------------------------------------------------------------------ drawing
def test_drawing_places_joints_where_kinematics_says(params):
    xa = np.array(XA_TILTED)
    q = solve_fk(params, xa)
    fig = plt.figure()
    ax = fig.add_subplot(projection="3d")
    draw_robot(ax, params, q)
    d = drawn(ax)
    plt.close(fig)
    jp = ctjax.joint_points(params, q)
    for name in ("A", "C", "hinge_u", "hinge_d", "revolute"):
        np.testing.assert_allclose(d[name], np.asarray(getattr(jp, name)), atol=GEOM_TOL)
    for i in range(3):
        n = str(i + 1)
        up, lo, car = d["upper_link_" + n], d["lower_link_" + n], d["carriage_" + n]
        np.testing.assert_allclose(up, np.stack([jp.hinge_u[i], jp.tip_u[i]]), atol=GEOM_TOL)
        np.testing.assert_allclose(lo, np.stack([jp.hinge_d[i], jp.tip_d[i]]), atol=GEOM_TOL)
        # the drawn chain is closed: link tips on the spherical joints
        np.testing.assert_allclose(up[1], d["C"][i], atol=CLOSE_TOL)
        np.testing.assert_allclose(lo[1], d["A"][i], atol=CLOSE_TOL)
        # drawn link lengths and hinge spacing are the robot's (Table 3)
        assert abs(np.linalg.norm(up[1] - up[0]) - float(params.l_u)) < CLOSE_TOL
        assert abs(np.linalg.norm(lo[1] - lo[0]) - float(params.l_d)) < CLOSE_TOL
        assert abs(np.linalg.norm(car[2] - car[0]) - 2 * float(params.h_r)) < CLOSE_TOL
        # the carriage sits on its rail at distance b_i from P's centre
        assert abs(np.linalg.norm(car[1] - q[6:9]) - xa[3 + i]) < CLOSE_TOL


def test_drawing_at_home_matches_model_md(params):
    q = np.asarray(ctjax.home_configuration(params, 0.35))
    geo = robot_geometry(params, q)
    ref = model_home(params)
    np.testing.assert_allclose(geo.points["A"], ref["A"], atol=HOME_TOL)
    np.testing.assert_allclose(geo.points["C"], ref["C"], atol=HOME_TOL)
    # y is up: the drawing's vertical (plot z) coordinate is world y
    fig = plt.figure()
    ax = fig.add_subplot(projection="3d")
    draw_robot(ax, params, q)
    (plat,) = [c for c in ax.collections if c.get_gid() == "C"]
    np.testing.assert_allclose(np.asarray(plat._offsets3d[2]), ref["C"][:, 1], atol=HOME_TOL)
    plt.close(fig)


def test_drawing_legend_names_every_body_and_labels_the_planes(params):
    q = solve_fk(params, np.array(XA_TILTED))
    fig = plt.figure()
    ax = fig.add_subplot(projection="3d")
    art = draw_robot(ax, params, q)
    leg = ax.get_legend()
    texts = [t.get_text() for t in leg.get_texts()]
    # every body of the body table (docs/conventions.md) is named by exactly one entry
    for body in ctjax.robot.BODIES:
        tag = f"(bodies {body.name})" if body.per_leg else f"(body {body.name})"
        assert sum(tag in t for t in texts) == 1, (tag, texts)
    assert any("plane P" in t for t in texts) and any("platform Q" in t for t in texts)
    assert any("beta" in t for t in texts) and any("b_i" in t for t in texts)  # the actuators
    # each entry is drawn in the colour of the part it names
    lines = {ln.get_gid(): ln for ln in ax.lines}
    marks = {c.get_gid(): c for c in ax.collections if c.get_gid()}
    entries = {label: (part, joints) for label, part, joints, _ in LEGEND}
    for h, text in zip(leg.legend_handles, texts, strict=True):
        part, joints = entries[text]
        if part is not None:
            ln = lines.get(part + "_1", lines.get(part))
            assert matplotlib.colors.same_color(h.get_color(), ln.get_color()), text
            assert h.get_linewidth() == ln.get_linewidth(), text
        if joints is not None:
            assert matplotlib.colors.same_color(h.get_markerfacecolor(),
                                                marks[joints].get_facecolor()[0]), text
    # the labels P and Q sit at their own plane: its height, near its centre (q[6:9], q[0:3])
    for q_k in (q, np.asarray(ctjax.home_configuration(params, 0.35))):
        art.update(q_k)
        for name, centre in (("P", q_k[6:9]), ("Q", q_k[0:3])):
            (txt,) = [t for t in ax.texts if t.get_gid() == "label_" + name]
            assert txt.get_text() == name
            pos = from_plot(np.asarray(txt.get_position_3d()))
            assert abs(pos[1] - centre[1]) < GEOM_TOL
            assert np.linalg.norm(pos - centre) < 0.1  # m; P and Q are > 0.3 m apart
    plt.close(fig)


def test_draw_command_writes_a_readable_png(params, tmp_path):
    out = tmp_path / "robot.png"
    assert cli_main(["draw", "--actuators", "0.1", "0", "-0.1", "0.33", "0.36", "0.40",
                     "--output", str(out)]) == 0
    im = np.asarray(Image.open(out).convert("L"))
    assert im.shape == (768, 768)  # 6.4 in x 120 dpi
    assert im.min() < 80 and im.max() > 240  # drawn lines on a light background
    assert sorted(p.name for p in tmp_path.iterdir()) == ["robot.png"]  # no temp files


# -------------------------------------------------------------- bad arguments
def _only(tmp_path, *names):
    return sorted(p.name for p in tmp_path.iterdir()) == sorted(names)


def test_draw_rejects_a_configuration_that_does_not_assemble(tmp_path, capsys):
    out = tmp_path / "robot.png"
    # b = 0.9 m: |b - r_o| = 0.66 m > l_d = 0.33 m, the lower links cannot reach the base
    assert cli_main(["draw", "--actuators", "0", "0", "0", "0.9", "0.9", "0.9", "--output", str(out)]) == 2
    assert "does not assemble" in capsys.readouterr().err
    assert _only(tmp_path)
    assert cli_main(["draw", "--actuators", "0", "0.1", "--output", str(out)]) == 2
    assert "--actuators" in capsys.readouterr().err
    assert _only(tmp_path)


def _write_csv(path, columns):
    names = list(columns)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for row in zip(*columns.values(), strict=True):
            w.writerow([repr(float(v)) for v in row])


def test_animate_rejects_bad_input(tmp_path, capsys):
    gif = tmp_path / "m.gif"
    assert cli_main(["animate", "--input", str(tmp_path / "nope.csv"), "--output", str(gif)]) == 2
    assert "no such file" in capsys.readouterr().err
    bad = tmp_path / "bad.csv"
    _write_csv(bad, {"t": [0, 1], "beta1": [0, 0], "foo": [1, 2]})
    assert cli_main(["animate", "--input", str(bad), "--output", str(gif)]) == 2
    assert "needs a column t and either" in capsys.readouterr().err
    far = tmp_path / "far.csv"  # second row (line 3) cannot assemble (b = 0.9 m)
    b = np.full(11, 0.35)  # 11 rows: the animation test's compiled shape
    b[1] = 0.9
    cols = {"t": np.arange(11) * 0.1, **{n: np.zeros(11) for n in ("beta1", "beta2", "beta3")},
            "b1": b, "b2": b, "b3": b}
    _write_csv(far, cols)
    assert cli_main(["animate", "--input", str(far), "--output", str(gif)]) == 2
    err = capsys.readouterr().err
    assert "line 3" in err and "does not assemble" in err
    assert cli_main(["animate", "--input", str(far), "--output", str(tmp_path / "m.avi")]) == 2
    assert "unknown animation format" in capsys.readouterr().err
    assert _only(tmp_path, "bad.csv", "far.csv")


# ------------------------------------------------------------------ animation
def test_animation_has_the_expected_frames(params, tmp_path):
    t = np.linspace(0.0, 0.5, 11)  # rows every 0.05 s
    xa = np.asarray(ctjax.trajectories.sample("eq41", t).xa)
    cols = {"t": t}
    cols.update({n: xa[:, i] for i, n in enumerate(ctjax.ACTIVE_NAMES)})
    cols.update({n: np.sin(t + i) for i, n in enumerate(("T1", "T2", "T3", "F1", "F2", "F3"))})
    src = tmp_path / "motion.csv"
    _write_csv(src, cols)
    gif = tmp_path / "motion.gif"
    assert cli_main(["animate", "--input", str(src), "--output", str(gif), "--fps", "10", "--quiet"]) == 0
    # 10 fps over 0.5 s of motion: frames at 0, 0.1, ..., 0.5 s
    expected = math.floor(0.5 * 10) + 1
    with Image.open(gif) as im:
        assert im.n_frames == expected
        frames = []
        for k in range(im.n_frames):
            im.seek(k)
            frames.append(np.asarray(im.convert("L"), dtype=float))
    assert frames[0].shape == (480, 880)  # 11 x 6 in at 80 dpi
    assert all(f.min() < 80 and f.max() > 240 for f in frames)  # not blank
    assert np.abs(frames[-1] - frames[0]).mean() > 0.1  # the robot and the cursor move
    assert _only(tmp_path, "motion.csv", "motion.gif")


def test_frame_indices_subsample_and_keep_coarse_motions():
    t = np.linspace(0.0, 2.0, 201)
    idx = frame_indices(t, 20.0)
    assert len(idx) == 41
    np.testing.assert_allclose(t[idx], np.arange(41) / 20.0, atol=1e-12)
    coarse = np.array([0.0, 0.5, 1.0])  # coarser than the frame rate: every row, once
    np.testing.assert_array_equal(frame_indices(coarse, 20.0), [0, 1, 2])


# ------------------------------------------------------------------ workspace
def test_home_pose_is_reachable_and_solved_as_model_md_says(params):
    ref = model_home(params)
    wmap = workspace_map(params, [0.0], [ref["yQ"]], [0.0])
    assert wmap.combined[0, 0, 0] == REACHABLE
    q = wmap.q[0, 0, 0, 0]
    np.testing.assert_allclose(q[12:15], ref["au"], atol=HOME_TOL)
    np.testing.assert_allclose(q[15:18], ref["ad"], atol=HOME_TOL)
    np.testing.assert_allclose(q[18:21], 0.0, atol=HOME_TOL)
    np.testing.assert_allclose(q[21:24], 0.35, atol=HOME_TOL)
    np.testing.assert_allclose(q[7], ref["yP"], atol=HOME_TOL)


def _leg_gaps(p, pts, rpy):
    """|C_i - A_i| (n, 3) for platform positions pts (n, 3) at Euler angles rpy."""
    psi, theta, phi = rpy
    rz = np.array([[math.cos(phi), -math.sin(phi), 0], [math.sin(phi), math.cos(phi), 0],
                   [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, math.cos(psi), -math.sin(psi)],
                   [0, math.sin(psi), math.cos(psi)]])
    R = rz @ ry(theta) @ rx  # docs/conventions.md: Rz(phi) Ry(theta) Rx(psi)
    ref = model_home(p)
    c_local = ref["C"] - [0, ref["yQ"], 0]
    C = pts[:, None, :] + (c_local @ R.T)[None]
    return np.linalg.norm(C - ref["A"][None], axis=2)


@pytest.mark.parametrize("rpy", [(0.0, 0.0, 0.0), (0.15, 0.0, -0.1)])
def test_workspace_excludes_poses_beyond_the_links_reach(params, rpy):
    # Each leg is the chain A_i -> lower link (l_d) -> carriage (hinges 2 h_r apart)
    # -> upper link (l_u) -> C_i, so by the triangle inequality an assembly needs
    # |C_i - A_i| <= l_d + 2 h_r + l_u for every leg, whatever the actuators.
    reach = float(params.l_d + 2 * params.h_r + params.l_u)
    x = grid_axis(-0.75, 0.75, 7)
    y = grid_axis(0.0, 1.0, 7)
    wmap = workspace_map(params, x, y, x, rpy)
    gaps = _leg_gaps(params, wmap.points().reshape(-1, 3), rpy).max(axis=1)
    status = wmap.combined.reshape(-1)
    assembled = status != NO_ASSEMBLY
    assert (gaps > reach).sum() > 50  # the grid reaches well beyond the bound
    assert np.all(gaps[assembled] <= reach + CLOSE_TOL)
    assert (status == REACHABLE).sum() > 10
    # every assembled configuration closes the loops at its own pose
    q = wmap.q.reshape(-1, 24)[assembled & (status != ctjax.workspace.OTHER_MODE)]
    res = np.array([np.abs(np.asarray(constraint_residual(params, qq))).max() for qq in q[:20]])
    assert res.max() < CLOSE_TOL


def test_workspace_volume_converges_as_the_grid_refines(params):
    # A vertical section z = 0 (one node along z: the 'volume' is then its area in
    # m^2 times 1 m); the cell-count estimate has an O(h) boundary error, so the
    # change between successive halvings of h must shrink.
    areas = []
    for n in (8, 16, 32):
        wmap = workspace_map(params, grid_axis(-0.75, 0.75, n), grid_axis(0.0, 0.8, n), [0.0])
        areas.append(wmap.volume)
    d1, d2 = abs(areas[1] - areas[0]), abs(areas[2] - areas[1])
    assert d2 < d1, areas
    assert d2 < 0.05 * areas[2], areas


def test_workspace_command_outputs(params, tmp_path, capsys):
    out = tmp_path / "ws"
    assert cli_main(["workspace", "--n", "5", "--output", str(out)]) == 0
    printed = capsys.readouterr().out
    summary = json.loads((out / "workspace.json").read_text())
    with (out / "workspace_grid.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 125
    n_reach = sum(r["status"] == "reachable" for r in rows)
    assert n_reach == summary["counts"]["reachable"] > 0
    cell = (1.5 / 5) * (0.9 / 5) * (1.5 / 5)  # default box / grid
    assert summary["volume_m3"] == pytest.approx(n_reach * cell, rel=1e-12)
    assert f"{summary['volume_m3']:.6g}" in printed
    for name in ("workspace_slices.png", "workspace_cloud.png"):
        im = np.asarray(Image.open(out / name).convert("L"))
        assert im.min() < 80 and im.max() > 240


# -------------------------------------------------------------- singularities
def test_condition_number_matches_finite_differences(params):
    q = solve_fk(params, np.array(XA_TILTED))
    h = 1e-6
    steps = np.concatenate([np.eye(24)[:18], -np.eye(24)[:18]]) * h
    f = np.asarray(jax.jit(jax.vmap(lambda qq: constraint_residual(params, qq)))(q + steps))
    Jp = (f[:18] - f[18:]).T / (2 * h)
    ref = np.linalg.cond(Jp)
    got = condition_numbers(params, q[None])[0]
    assert got == pytest.approx(ref, rel=FD_COND_TOL)
    with pytest.warns(SingularityWarning, match="close to a singular"):
        singularity_warning(params, np.stack([q, q]), 0.5 * ref, t=np.array([0.0, 1.0]))
    with warnings.catch_warnings():
        warnings.simplefilter("error", SingularityWarning)
        singularity_warning(params, q[None], 2.0 * ref)


# -------------------------------------------------- Fig. 10-12 and agreement figures
def _synthetic_check(stopped: bool):
    """A PaperCheck with known errors: closed loop 1e-9 (1 + sin t) off the desired motion
    (exact at t = 0), open loop 1e-12 exp(10 t) off it up to t_stop = 1.5 s (then, as a
    failed run does, it repeats its last good row)."""
    from ctjax.paper import PaperCheck
    from ctjax.simulation import SimulationResult

    t = np.linspace(0.0, 2.0, 101)
    desired = np.sin(t[:, None] + np.arange(24)[None] / 5.0)
    e_cl = 1e-9 * (1.0 + np.sin(t))
    e_cl[0] = 0.0
    valid = t <= 1.5 if stopped else np.ones_like(t, bool)
    e_ol = 1e-12 * np.exp(10.0 * t)
    last = int(np.nonzero(valid)[0][-1])
    ol_xp = desired[:, :18] + e_ol[:, None]
    ol_xp[last + 1:] = ol_xp[last]

    def result(xp, ok):
        n = len(t)
        return SimulationResult(t, np.zeros((n, 12)), xp, np.zeros(n), ok, np.int32(0 if ok.all() else 2),
                                t[ok][-1], n - 1)

    efforts = 10.0 * np.cos(t[:, None] + np.arange(6)[None])
    summary = {"agreement_tol": 1e-3, "open_loop_status": "kinematics_not_converged" if stopped else "ok",
               "open_loop_stop_s": float(t[last])}
    check = PaperCheck(t, desired, efforts, result(ol_xp, valid),
                       result(desired[:, :18] + e_cl[:, None], np.ones_like(t, bool)),
                       efforts + 1e-4 * e_cl[:, None] / 1e-9, None, None, summary)
    return check, e_cl, np.where(valid, e_ol, np.nan)


@pytest.mark.parametrize("stopped", [True, False])
def test_tracking_error_panels_show_the_errors_on_log_axes_and_the_open_loop_stop(stopped):
    from ctjax.plots.simulation import _efforts_figure, _link_angles_figure, _planes_figure

    check, e_cl, e_ol = _synthetic_check(stopped)
    for build, names in ((_link_angles_figure, ["au1", "au2", "au3", "ad1", "ad2", "ad3"]),
                         (_planes_figure, list(ctjax.PASSIVE_NAMES[:12]))):
        fig = build(check)
        lines = {ln.get_gid(): (ax, ln) for ax in fig.axes for ln in ax.lines if ln.get_gid()}
        for name in names:
            for key, ref in (("error_closed_loop_", e_cl), ("error_open_loop_", e_ol)):
                ax, ln = lines[key + name]
                assert ax.get_yscale() == "log"
                y = np.asarray(ln.get_ydata(), float)
                shown = np.isfinite(y)
                assert np.all(y[shown] > 0)  # only positive errors reach the log axis
                np.testing.assert_array_equal(shown, np.isfinite(ref) & (ref > 0))
                # |sim - desired|: (d + e) - d carries the round-off of d (|d| <= 1): ~1e-16
                np.testing.assert_allclose(y[shown], ref[shown], rtol=1e-6, atol=1e-15)
        stops = [ln for ax in fig.axes for ln in ax.lines if ln.get_gid() == "open_loop_stop"]
        title = fig._suptitle.get_text()
        if stopped:
            assert len(stops) == len(fig.axes)  # every panel marks it
            assert all(np.allclose(ln.get_xdata(), 1.5) for ln in stops)
            assert "kinematics_not_converged" in title and "1.5 s" in title
        else:
            assert not stops and "status ok" in title
        plt.close(fig)
    fig = _efforts_figure(check)
    pd = [ln for ax in fig.axes for ln in ax.lines if (ln.get_gid() or "").startswith("pd_share_")]
    assert len(pd) == 6 and all(ln.axes.get_yscale() == "log" for ln in pd)
    np.testing.assert_allclose(pd[0].get_ydata()[1:], 1e-4 * e_cl[1:] / 1e-9, rtol=1e-6, atol=1e-14)
    plt.close(fig)


def test_agreement_envelope_is_the_worst_effort_in_percent_of_its_peak(tmp_path):
    from ctjax.bridges import percent_of_peak
    from ctjax.plots.inverse_dynamics import ROUND_OFF_PCT, agreement_envelope, plot_agreement

    t = np.linspace(0.0, 1.0, 11)
    ref = np.stack([np.sin(t + k) * (k + 1) for k in range(6)], axis=1)
    other = ref.copy()
    other[3, 4] += 1e-6 * np.abs(ref[:, 4]).max()  # 1e-4 % of F2's peak at one time
    env = agreement_envelope(ref, other)
    np.testing.assert_allclose(env, percent_of_peak(ref, other).max(axis=1))  # Fig. 8's unit
    assert env[3] == pytest.approx(1e-4, rel=1e-9) and np.all(np.delete(env, 3) == 0.0)
    assert ROUND_OFF_PCT == pytest.approx(100 * 2.0**-53)
    out = plot_agreement(tmp_path / "agreement.png", t, ref, {"a": other}, "synthetic")
    im = np.asarray(Image.open(out).convert("L"))
    assert im.min() < 80 and im.max() > 240


def test_boundary_node_count_of_a_solid_block():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "experiments" / "workspace_map.py"
    spec = importlib.util.spec_from_file_location("workspace_map_experiment", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    reach = np.zeros((9, 8, 10), bool)
    reach[2:7, 1:6, 3:8] = True  # a 5 x 5 x 5 block: its shell is 5^3 - 3^3 nodes
    assert mod.boundary_nodes(reach) == 5**3 - 3**3
    reach[:] = True  # the grid's edge counts as outside
    assert mod.boundary_nodes(reach) == reach.size - 7 * 6 * 8
