"""ctjax against two independent multibody engines: Pinocchio and MuJoCo.

Both bridges are built from the same ``Params``; every check runs for the paper's
robot and for a non-default one (l_u != l_d, r_Q != r_o, other masses and offsets).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import ctjax
from ctjax.bridges import agreement, percent_of_peak
from ctjax.bridges import mujoco_bridge as mjb
from ctjax.bridges import pinocchio_bridge as pnb
from ctjax.trajectories import PATHS, sample

ROOT = Path(__file__).resolve().parents[1]

# Tolerances, with the reason for each.
GEOM_TOL = 1e-12      # m: both engines compose the same transforms; round-off of ~0.3 m
MATRIX_RTOL = 1e-12   # relative to the largest entry: same kinetic energy, same coordinates
ID_TOL = 1e-9         # of each effort's peak: round-off: two exact formulations of one model
FD_RTOL = 1e-9        # relative: KKT solve vs ctjax's null-space reduction (cond ~1e3)
# MuJoCo servo run along Eq. 41 (dt = 1e-4 s, omega = 5000 rad/s) against ctjax on the
# same (adjusted) inertias, after 10 ms of start-up: measured max 2.7e-4 % of each
# effort's peak (F2, worst) over 0.2 s and over 1 s, started from zero effort as here
# (experiments/engine_validation.py starts held, hold_start: 1.5e-4 %, docs/validation.md); the
# bound is 4x that, and 10x tighter than 0.01 %, the agreement the paper reports against Simscape.
MUJOCO_PCT = 1e-3
# The same run started at MuJoCo's own effort for the path's acceleration (hold_start): at
# t = 0 its closures are soft (solimp 0.9999 carries 1 - 1e-4 of the constraint force until
# they deflect), measured 0.013 % of the 10 s peaks, 0.048 % of the 0.2 s ones at the first
# record; the bound is 2x that, against 100 % (zero effort) without hold_start.
MUJOCO_START_PCT = 0.1


def _other_params() -> ctjax.Params:
    I_Q = np.array([[0.035, 0.001, 0.0], [0.001, 0.05, 0.002], [0.0, 0.002, 0.03]])
    return ctjax.Params.paper(
        l_u=0.34, l_d=0.32, r_Q=0.23, r_o=0.25, h_r=0.028, h_s=0.032, r_p=0.09,
        d_CQ=0.02, d_CRA=0.015, d_CLu=0.16, d_CLd=0.15, m_Q=2.1, m_BA=0.2, m_RA=0.15,
        m_SA=0.7, m_u=0.95, m_d=0.8, g=9.81, I_Q=I_Q,
        I_Lu=np.diag([0.012, 0.0001, 0.012]), I_Ld=np.diag([0.009, 0.0, 0.0085]))


PARAMS = {"paper": ctjax.Params.paper(), "other": _other_params()}


@pytest.fixture(scope="module", params=sorted(PARAMS))
def case(request):
    params = PARAMS[request.param]
    return request.param, params, pnb.build_model(params)


_fk = jax.jit(lambda p, xa: ctjax.forward_kinematics(p, xa))
_M = jax.jit(ctjax.mass_matrix)
_G = jax.jit(ctjax.gravity_vector)
_A = jax.jit(ctjax.constraint_jacobian)
_poses = jax.jit(ctjax.body_poses)
_points = jax.jit(ctjax.joint_points)
_state = jax.jit(ctjax.kinematic_state)
_id = jax.jit(ctjax.inverse_dynamics)
_fd = jax.jit(ctjax.forward_dynamics)


def _random_configurations(params, n, seed=0):
    """Closed configurations at random actuators within the stroke / tilt limits."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        xa = np.concatenate([rng.uniform(-0.3, 0.3, 3), rng.uniform(0.30, 0.42, 3)])
        sol = _fk(params, jnp.asarray(xa))
        if bool(sol.converged):
            out.append(np.asarray(sol.q))
    return out


def test_coordinate_map_round_trip(case):
    _, _, robot = case
    q = np.arange(24.0)
    assert np.array_equal(pnb.from_pinocchio_q(robot, pnb.to_pinocchio_q(robot, q)), q)
    # Joint names are ctjax's coordinate names: the map is found, not typed.
    for k, name in enumerate(ctjax.COORD_NAMES):
        jid = robot.model.getJointId(name)
        assert robot.model.joints[jid].idx_q == int(np.argwhere(robot.perm == k)[0, 0])


def test_pinocchio_geometry_matches(case):
    """Frames, joint points and closure residuals of the tree equal ctjax's."""
    _, params, robot = case
    for q in _random_configurations(params, 4):
        poses, pts = _poses(params, q), _points(params, q)
        placements = pnb.body_placements(robot, q)
        for b, pl in enumerate(placements):
            assert np.abs(pl.rotation - np.asarray(poses.R[b])).max() < GEOM_TOL
        tips, points = pnb.point_positions(robot, q)
        assert np.abs(tips[:3] - np.asarray(pts.tip_d)).max() < GEOM_TOL
        assert np.abs(tips[3:] - np.asarray(pts.tip_u)).max() < GEOM_TOL
        assert np.abs(points[:3] - np.asarray(pts.A)).max() < GEOM_TOL
        assert np.abs(points[3:] - np.asarray(pts.C)).max() < GEOM_TOL
        f_ct = np.asarray(ctjax.constraint_residual(params, q))
        assert np.abs(pnb.closure_residual(robot, q) - f_ct).max() < GEOM_TOL
        # Off the constraint manifold too: perturb the passive coordinates.
        q_off = q + np.concatenate([0.01 * np.sin(np.arange(18.0)), np.zeros(6)])
        f_off = np.asarray(ctjax.constraint_residual(params, q_off))
        assert np.abs(f_off).max() > 1e-3
        assert np.abs(pnb.closure_residual(robot, q_off) - f_off).max() < GEOM_TOL


def test_pinocchio_com_positions_match(case):
    """Body COMs: Pinocchio's (joint placement · inertia lever) against ctjax's."""
    _, params, robot = case
    m, d = robot.model, robot.data
    q = _random_configurations(params, 1, seed=3)[0]
    import pinocchio as pin

    pin.forwardKinematics(m, d, pnb.to_pinocchio_q(robot, q))
    com = np.asarray(_poses(params, q).com)
    # Each body is the only one on its joint, so the joint's inertia lever is its COM.
    for b, name in enumerate(ctjax.BODY_NAMES):
        jid = m.frames[robot.body_frames[b]].parentJoint
        c = d.oMi[jid].act(m.inertias[jid].lever)
        assert np.abs(c - com[b]).max() < GEOM_TOL, name
        assert abs(m.inertias[jid].mass - float(ctjax.body_masses(params)[b])) < 1e-15, name


def test_mass_matrix_gravity_and_jacobian_match(case):
    _, params, robot = case
    for q in _random_configurations(params, 3, seed=1):
        M, Mp = np.asarray(_M(params, q)), pnb.mass_matrix(robot, q)
        assert np.abs(M - Mp).max() < MATRIX_RTOL * np.abs(M).max()
        G, Gp = np.asarray(_G(params, q)), pnb.gravity_vector(robot, q)
        assert np.abs(G - Gp).max() < MATRIX_RTOL * np.abs(G).max()
        A, Ap = np.asarray(_A(params, q)), pnb.constraint_jacobian(robot, q)
        assert np.abs(A - Ap).max() < MATRIX_RTOL * np.abs(A).max()


def test_forward_dynamics_matches_constraint_dynamics(case):
    """ctjax's reduced forward dynamics (Eq. 36) = Pinocchio's constraintDynamics."""
    _, params, robot = case
    rng = np.random.default_rng(2)
    for q in _random_configurations(params, 3, seed=2):
        xad = rng.normal(scale=0.5, size=6)
        efforts = rng.normal(scale=20.0, size=6)
        xadd = np.asarray(_fd(params, q, xad, efforts))
        qd, qdd = (np.asarray(a) for a in _state(params, q, xad, xadd))
        qdd_pin, lam_pin = pnb.forward_dynamics(robot, q, qd, efforts, return_lambda=True)
        assert np.abs(qdd_pin - qdd).max() < FD_RTOL * max(1.0, np.abs(qdd).max())
        # The reactions of the same motion, from ctjax's inverse dynamics.
        eff, lam = (np.asarray(a) for a in _id(params, q, xad, xadd))
        assert np.abs(eff - efforts).max() < FD_RTOL * np.abs(efforts).max()
        assert np.abs(lam_pin - lam).max() < FD_RTOL * np.abs(lam).max()


def test_closed_motion_matches_null_space(case):
    _, params, robot = case
    rng = np.random.default_rng(4)
    q = _random_configurations(params, 1, seed=4)[0]
    xad, xadd = rng.normal(size=6), rng.normal(size=6)
    qd, qdd = (np.asarray(a) for a in _state(params, q, xad, xadd))
    qd_p, qdd_p = pnb.closed_motion(robot, q, xad, xadd)
    assert np.abs(qd_p - qd).max() < FD_RTOL * np.abs(qd).max()
    assert np.abs(qdd_p - qdd).max() < FD_RTOL * np.abs(qdd).max()


@pytest.mark.parametrize("path", ["eq41", "eq42"])
def test_inverse_dynamics_along_paper_paths(case, path):
    """Efforts and reactions along Eq. 41 / Eq. 42 (41 samples over 10 s) to 1e-9 of peak."""
    _, params, robot = case
    s = sample(path, np.linspace(0.0, 10.0, 41))
    ref = ctjax.inverse_dynamics_path(params, s.xa, s.xad, s.xadd)
    assert bool(np.all(ref.converged))
    eff, lam = pnb.inverse_dynamics_path(robot, np.asarray(ref.q), s.xad, s.xadd)
    mx, _ = agreement(np.asarray(ref.efforts), eff)
    assert mx.max() < 100 * ID_TOL, mx
    lam_ref = np.asarray(ref.lam)
    assert np.abs(lam - lam_ref).max() < ID_TOL * np.abs(lam_ref).max()


# ------------------------------------------------------------------ MuJoCo
def test_adjust_inertia_is_minimal():
    # A valid inertia comes back unchanged.
    I = np.array([[0.03, 0.001, 0.0], [0.001, 0.04, 0.0], [0.0, 0.0, 0.05]])
    assert np.abs(mjb.adjust_inertia(I)[0] - I).max() < 1e-15
    # The paper's I_Q: only the largest moment moves, onto A + B.
    I_Q = np.asarray(PARAMS["paper"].I_Q)
    w0 = np.linalg.eigvalsh(I_Q)
    I_new, w, V = mjb.adjust_inertia(I_Q)
    assert np.allclose(w[:2], w0[:2], rtol=0, atol=1e-15) and w[2] == w[0] + w[1]
    assert np.abs(V @ np.diag(w) @ V.T - I_new).max() < 1e-15 and np.linalg.det(V) > 0
    # Zero moments are raised to the floor.
    assert np.allclose(mjb.adjust_inertia(np.diag([0.01, 0.0, 0.01]))[1], [1e-9, 0.01, 0.01])


def test_mjcf_loads_and_closes_at_home(case):
    """The MJCF compiles, and its closure residual is zero at the home keyframe."""
    _, params, _ = case
    m = mjb.load_model(params)
    d = mujoco.MjData(m)
    assert m.nq == m.nv == 24 and m.neq == 6 and m.nu == 6
    assert [m.actuator(k).name for k in range(6)] == ["T1", "T2", "T3", "F1", "F2", "F3"]
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    mujoco.mj_forward(m, d)
    assert np.abs(mjb.closure_residual(m, d)).max() < GEOM_TOL
    q_home = np.asarray(ctjax.home_configuration(params, 0.35))
    assert np.abs(mjb.from_mujoco_qpos(m, d.qpos) - q_home).max() == 0.0
    # MuJoCo's own equality residual (efc_pos) agrees.
    assert np.abs(d.efc_pos[:18]).max() < GEOM_TOL


def test_mjcf_world_is_z_up_at_home(case):
    """At ``home`` MuJoCo's world is z up: gravity along -z, the platform above the base (at
    ctjax's height yQ), the loops closed, a fresh MjData already there, the floor below every
    part, and both the fixed camera and the default free camera see every body."""
    _, params, _ = case
    m = mjb.load_model(params)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    mujoco.mj_forward(m, d)
    g = float(params.g)
    assert np.array_equal(m.opt.gravity, [0.0, 0.0, -g])
    q_home = np.asarray(ctjax.home_configuration(params, 0.35))
    y_Q = q_home[ctjax.COORD_NAMES.index("yQ")]
    base = d.geom_xpos[m.geom("base").id]
    Q = d.xpos[m.body("Q").id]
    assert y_Q > 0.1 and Q[2] - base[2] > 0.1
    # ctjax's +y is MuJoCo's +z, so Q sits at world z = yQ over the base's centre (the origin).
    assert np.abs(Q - [0.0, 0.0, y_Q]).max() < GEOM_TOL and np.abs(base).max() == 0.0
    xyz_Q = q_home[[ctjax.COORD_NAMES.index(n) for n in ("xQ", "yQ", "zQ")]]
    assert np.abs(mjb.to_ctjax_frame(m, d, Q) - xyz_Q).max() < GEOM_TOL
    # The platform's own up axis (ctjax's +y in Q's frame: its second column) is world +z.
    assert np.abs(d.xmat[m.body("Q").id].reshape(3, 3)[:, 1] - [0.0, 0.0, 1.0]).max() < GEOM_TOL
    assert np.abs(mjb.closure_residual(m, d)).max() < GEOM_TOL
    # A fresh MjData (what the viewer opens) starts at home: qpos0, the joints' ref.
    assert np.abs(mjb.from_mujoco_qpos(m, mujoco.MjData(m).qpos) - q_home).max() < GEOM_TOL
    # Floor below every part: the lowest corner of each geom's bounding box (geom_aabb, in the
    # geom's frame), and every site.
    floor = m.geom("floor").id
    parts = [k for k in range(m.ngeom) if k != floor]
    R = d.geom_xmat[parts].reshape(-1, 3, 3)
    centre_z = d.geom_xpos[parts, 2] + np.einsum("kj,kj->k", R[:, 2], m.geom_aabb[parts, :3])
    lowest = centre_z - np.einsum("kj,kj->k", np.abs(R[:, 2]), m.geom_aabb[parts, 3:])
    assert d.geom_xpos[floor, 2] < min(lowest.min(), d.site_xpos[:, 2].min())
    # Every body in front of each camera and inside its vertical field of view (the narrower one).
    opt, scn, cam = mujoco.MjvOption(), mujoco.MjvScene(m, 1000), mujoco.MjvCamera()
    mujoco.mjv_defaultFreeCamera(m, cam)
    for fixed in (False, True):
        if fixed:
            cam.type, cam.fixedcamid = mujoco.mjtCamera.mjCAMERA_FIXED, m.camera(mjb.CAMERA).id
        mujoco.mjv_updateScene(m, d, opt, None, cam, mujoco.mjtCatBit.mjCAT_ALL, scn)
        c = scn.camera[0]
        fwd, up = np.asarray(c.forward), np.asarray(c.up)
        right = np.cross(fwd, up)
        rel = d.xpos[1:] - np.asarray(c.pos)
        depth = rel @ fwd
        half = c.frustum_top / c.frustum_near  # tan of the half field of view
        assert (depth > 0).all() and (np.abs(rel @ up) < half * depth).all(), fixed
        assert (np.abs(rel @ right) < half * depth).all(), fixed


def test_mjcf_mass_matrix_matches_adjusted_ctjax(case):
    """MuJoCo's tree mass matrix equals ctjax's on the adjusted inertias."""
    _, params, _ = case
    adjusted = mjb.adjusted_params(params)
    m = mjb.load_model(params)
    d = mujoco.MjData(m)
    q = _random_configurations(params, 1, seed=5)[0]
    d.qpos[:] = mjb.to_mujoco_qpos(m, q)
    mujoco.mj_forward(m, d)
    assert np.abs(mjb.closure_residual(m, d)).max() < GEOM_TOL
    M = np.zeros((24, 24))
    mujoco.mj_fullM(m, d, M)
    idx = np.array([m.jnt_dofadr[m.joint(n).id] for n in ctjax.COORD_NAMES])
    M_ct = np.asarray(_M(adjusted, q))
    assert np.abs(M[np.ix_(idx, idx)] - M_ct).max() < MATRIX_RTOL * np.abs(M_ct).max()


def test_mujoco_servo_efforts_along_eq41():
    """Simulated efforts along Eq. 41 (0.2 s) within the measured bound of ctjax's."""
    params = PARAMS["paper"]
    adjusted = mjb.adjusted_params(params)
    # 41 records (as in the path test above), so ctjax's jitted path is compiled once.
    run = mjb.track_path(params, PATHS["eq41"], 0.205, timestep=1e-4, omega=5000.0,
                         record_every=50)
    s = sample("eq41", run.t)
    ref = np.asarray(ctjax.inverse_dynamics_path(adjusted, s.xa, s.xad, s.xadd).efforts)
    settled = run.t >= 0.01  # the servo starts from zero effort: 50 time constants
    mx, _ = agreement(ref[settled], run.efforts[settled])
    assert mx.max() < MUJOCO_PCT, mx
    assert run.closure[settled].max() < 1e-8


def test_mujoco_servo_started_at_its_own_effort_has_no_start_up_jump():
    """hold_start: from the first step the recorded efforts are ctjax's (same inertias)
    within MUJOCO_START_PCT, and after 10 ms within the settled bound MUJOCO_PCT."""
    params = PARAMS["paper"]
    adjusted = mjb.adjusted_params(params)
    run = mjb.track_path(params, PATHS["eq41"], 0.205, timestep=1e-4, omega=5000.0,
                         record_every=50, hold_start=True)
    s = sample("eq41", run.t)
    ref = np.asarray(ctjax.inverse_dynamics_path(adjusted, s.xa, s.xad, s.xadd).efforts)
    pe = percent_of_peak(ref, run.efforts)
    assert pe[0].max() < MUJOCO_START_PCT, pe[0]
    assert pe.max() < MUJOCO_START_PCT, pe.max(axis=0)
    settled = run.t >= 0.01
    assert pe[settled].max() < MUJOCO_PCT, pe[settled].max(axis=0)
    assert run.closure.max() < 1e-8


def test_track_path_refuses_unstable_gains():
    with pytest.raises(ValueError, match="omega"):
        mjb.track_path(PARAMS["paper"], PATHS["eq41"], 0.01, timestep=1e-4, omega=2e4)


def test_export_mjcf_command(tmp_path):
    out = tmp_path / "robot.xml"
    cmd = [sys.executable, "-m", "ctjax", "export-mjcf", "--output", str(out)]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=_env())
    assert r.returncode == 0, r.stderr
    m = mujoco.MjModel.from_xml_path(str(out))
    assert m.key("home").name == "home"
    bad = tmp_path / "bad.json"
    bad.write_text('{"m_Q": -1}')
    out2 = tmp_path / "none.xml"
    r = subprocess.run(cmd[:-1] + [str(out2), "--params", str(bad)], cwd=ROOT,
                       capture_output=True, text=True, env=_env())
    assert r.returncode == 2 and "m_Q" in r.stderr and not out2.exists()


def _env():
    import os

    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env
