"""The CT-3RPRS as a MuJoCo model (MJCF), and a stiff-servo tracking simulation.

:func:`build_mjcf` writes the robot of a ctjax :class:`~ctjax.params.Params` as MJCF
text: the same kinematic tree as the Pinocchio bridge (Q and P each a body with slide
x, y, z and hinge z, y, x joints, which MuJoCo composes in order, so
``R = Rz(phi) Ry(theta) Rx(psi)``, Eq. 2; per leg the hinge ``beta_i``, the slide
``b_i`` and the two link hinges ``au_i``, ``ad_i``), six site-to-site ``connect``
equalities for the spherical joints (Eq. 9), a motor on each active joint (order
``[T1, T2, T3, F1, F2, F3]``, N m about the beta axes and N along the rails) and a
keyframe ``home`` at the docs/conventions.md home pose (b = 0.35 m, beta = 0).  Joint names are
ctjax's coordinate names (``xQ`` … ``b3``), so ``qpos`` maps to ctjax's ``q`` by name
(:func:`to_mujoco_qpos` / :func:`from_mujoco_qpos`).

The MuJoCo world is z up, as its viewer and renderer assume: the whole robot hangs from one
jointless body, :data:`ROOT_BODY`, that is ctjax's y-up world frame turned +90° about x
(ctjax's +y is MuJoCo's +z, gravity ``0 0 −g``).  Every joint is expressed in that frame, so
``qpos`` is ctjax's ``q`` and joint-space quantities (efforts, mass matrix, constraint
Jacobians in joint coordinates) need no change; world positions come back through
:func:`to_ctjax_frame`.  The XML poses are those at ``home`` (joint ``ref``), so a fresh ``MjData``
(and MuJoCo's viewer) starts there.  For viewing only, the model has a floor just below the base (no
contacts), two lights, a camera :data:`CAMERA` framing the robot at ``home``, a
``<statistic>`` that centres the free camera on it, and a material per body kind
(:data:`MATERIALS`).

MuJoCo refuses, at compile time, inertias that violate the triangle inequality of
principal moments or have a zero principal moment.  The paper's ``I_Q`` does the
former and the links, revolute actuators and carriages the latter, so
:func:`adjust_inertia` applies docs/conventions.md's minimal adjustment: zero (or tiny) moments
raised to ``min_moment`` (1e-9 kg m²), then the largest moment lowered onto the
limit ``A + B``.  :func:`adjusted_params` gives the same change as a ``Params``, so
that its effect on the efforts can be measured with ctjax itself.
"""

from __future__ import annotations

import math
from typing import NamedTuple
from xml.sax.saxutils import quoteattr

import numpy as np

from ctjax import robot
from ctjax.bridges import rotation
from ctjax.geometry import home_configuration
from ctjax.params import Params
from ctjax.robot import ACTIVE_NAMES, COORD_NAMES, LEG_ANGLES

__all__ = [
    "MIN_MOMENT", "adjust_inertia", "adjusted_params", "build_mjcf", "load_model",
    "to_mujoco_qpos", "from_mujoco_qpos", "closure_residual", "TrackingResult",
    "track_path", "start_effort", "closed_loop_inertia", "to_ctjax_frame", "ROOT_BODY", "CAMERA",
]

_MAX_OMEGA_DT = 0.6  # measured: omega dt = 0.5 is stable, 0.8 diverges (RK4, held efforts)
MIN_MOMENT = 1e-9  # kg m²: zero principal moments are raised to this (MuJoCo needs > 0)
_INERTIA_NAMES = tuple(dict.fromkeys(b.inertia for b in robot.BODIES))
# The exported world is z up (MuJoCo's viewer, renderer and free camera assume it).  The jointless
# body ROOT_BODY is ctjax's world frame (docs/conventions.md, y up) turned +90 deg about x: a
# ctjax vector (x, y, z) is MuJoCo's (x, -z, y), ctjax's +y is MuJoCo's +z.  All 24 joints are
# expressed in it, so qpos is ctjax's q; world positions come back through to_ctjax_frame alone.
ROOT_BODY = "ctjax_world"
ROOT_QUAT = np.array([math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0])
CAMERA = "front"
MATERIALS = {  # rgba per body kind
    "base": (0.25, 0.25, 0.28, 1.0),
    "plane": (0.55, 0.6, 0.7, 1.0),        # middle plane P (plate BA)
    "actuator": (0.85, 0.4, 0.1, 1.0),     # revolute actuators RA (beta_i)
    "carriage": (0.95, 0.7, 0.15, 1.0),    # prismatic actuators SA (b_i)
    "link": (0.72, 0.74, 0.78, 1.0),       # links Lu, Ld
    "platform": (0.15, 0.4, 0.8, 0.9),     # moving platform Q
    "site": (0.85, 0.15, 0.15, 1.0),       # spherical-joint points
}


# ------------------------------------------------------------------ inertias
def adjust_inertia(I, min_moment: float = MIN_MOMENT) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """docs/conventions.md's minimal change that makes an inertia acceptable to MuJoCo.

    ``I`` (3, 3) kg m², symmetric.  Returns ``(I_new (3, 3), moments (3,), axes (3, 3))``:
    the principal moments (ascending) after raising any below ``min_moment`` to it and
    then lowering the largest onto ``A + B`` if ``A + B < C``; ``axes`` is a proper
    rotation whose columns are the principal axes (``I_new = axes diag(moments) axesᵀ``).
    An inertia that already qualifies comes back with its own moments (to round-off).
    """
    I = np.asarray(I, dtype=float)
    w, V = np.linalg.eigh(0.5 * (I + I.T))
    if np.linalg.det(V) < 0:
        V[:, 2] = -V[:, 2]
    w = np.maximum(w, min_moment)
    if w[0] + w[1] < w[2]:
        w[2] = w[0] + w[1]
    return V @ np.diag(w) @ V.T, w, V


def adjusted_params(params: Params, min_moment: float = MIN_MOMENT) -> Params:
    """``params`` with every inertia replaced by :func:`adjust_inertia`'s (the MJCF's)."""
    changes = {n: adjust_inertia(getattr(params, n), min_moment)[0] for n in _INERTIA_NAMES}
    return params.replace(**changes)


def _quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``[w, x, y, z]`` of a rotation matrix (MuJoCo's order)."""
    t = np.trace(R)
    if t > 0:
        s = 2.0 * math.sqrt(1.0 + t)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    else:
        k = int(np.argmax(np.diag(R)))
        i, j = (k + 1) % 3, (k + 2) % 3
        s = 2.0 * math.sqrt(1.0 + R[k, k] - R[i, i] - R[j, j])
        q = [0.0] * 4
        q[0] = (R[j, i] - R[i, j]) / s
        q[1 + k] = 0.25 * s
        q[1 + i] = (R[i, k] + R[k, i]) / s
        q[1 + j] = (R[j, k] + R[k, j]) / s
    q = np.array(q)
    return q / np.linalg.norm(q)


def _v(x) -> str:
    # repr round-trips a float64 exactly, so MuJoCo reads the very numbers we mean.
    return " ".join(repr(float(v) + 0.0) for v in np.ravel(x))  # + 0.0: no "-0.0"


# ---------------------------------------------------------------------- MJCF
def build_mjcf(
    params: Params,
    *,
    timestep: float = 1e-4,
    integrator: str = "RK4",
    solref: tuple[float, float] | None = None,
    solimp: tuple[float, ...] = (0.9999, 0.9999, 0.001, 0.5, 2.0),
    tolerance: float = 1e-12,
    iterations: int = 200,
    min_moment: float = MIN_MOMENT,
    home_b: float = 0.35,
) -> str:
    """MJCF text (a string) of the robot described by ``params``.

    Args:
      params: robot parameters (SI units).
      timestep: simulation step, s.
      integrator: MuJoCo integrator (``"RK4"``, ``"Euler"``, ``"implicit"``, ``"implicitfast"``).
      solref: ``(timeconst, dampratio)`` of the six closures; default
        ``(2 timestep, 1)``, the stiffest MuJoCo accepts (its ``refsafe`` floor).
      solimp: impedance of the closures (default 0.9999, MuJoCo's hardest).
      tolerance, iterations: constraint solver (Newton) settings.
      min_moment: floor of principal moments, kg m² (see :func:`adjust_inertia`).
      home_b: rail position ``b`` of the ``home`` keyframe, m (beta = 0).
    """
    p = {k: np.asarray(v, float) for k, v in params.to_dict().items()}
    if solref is None:
        solref = (2.0 * timestep, 1.0)
    h_r = float(p["h_r"])
    q_home = np.asarray(home_configuration(params, home_b), float)
    home = dict(zip(COORD_NAMES, q_home.tolist(), strict=True))
    # MuJoCo starts a fresh MjData (and its viewer) at qpos0 = each joint's ``ref``, the
    # configuration the XML poses describe.  So the XML poses are those at home: each
    # one-joint body's pose is its pose at q = ref (its joint displacement is q − ref), and Q
    # and P stand at their home positions.  MuJoCo composes Q's and P's hinges as
    # R_xml Rz(Δphi) Ry(Δtheta) Rx(Δpsi), which is Eq. 2 only with R_xml = I and ref = 0, so
    # their angles start at 0 (the home angles of a robot with three equal legs).

    def free_joints(suffix: str) -> str:
        # Slides first, then hinges z, y, x: MuJoCo applies a body's joints in order.
        return "".join([
            f'<joint name="x{suffix}" type="slide" axis="1 0 0" ref="{_v(home["x" + suffix])}"/>',
            f'<joint name="y{suffix}" type="slide" axis="0 1 0" ref="{_v(home["y" + suffix])}"/>',
            f'<joint name="z{suffix}" type="slide" axis="0 0 1" ref="{_v(home["z" + suffix])}"/>',
            f'<joint name="phi{suffix}" type="hinge" axis="0 0 1"/>',
            f'<joint name="theta{suffix}" type="hinge" axis="0 1 0"/>',
            f'<joint name="psi{suffix}" type="hinge" axis="1 0 0"/>',
        ])

    def home_pos(suffix: str) -> str:
        return _v([home[c + suffix] for c in ("x", "y", "z")])

    scene = _scene(params, home_b)
    lines = [
        '<mujoco model="ct3rprs">',
        '  <!-- CT-3RPRS parallel robot, written by ctjax. MuJoCo world z up; the body '
        f'"{ROOT_BODY}" is ctjax\'s world frame (docs/conventions.md: y up, SI units), rotated '
        '+90 deg about x, and carries the whole robot, so joints (xQ .. b3) are ctjax\'s coordinates. '
        'Inertias adjusted for MuJoCo: see ctjax.bridges.mujoco_bridge. -->',
        '  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>',
        f'  <option timestep="{_v(timestep)}" gravity="0 0 {_v(-p["g"])}" '
        f'integrator={quoteattr(integrator)} solver="Newton" tolerance="{_v(tolerance)}" '
        f'iterations="{int(iterations)}" ls_tolerance="1e-12"/>',
        '  <visual><global azimuth="150" elevation="-20" offwidth="1280" offheight="960"/>'
        '<headlight ambient="0.3 0.3 0.3" diffuse="0.4 0.4 0.4" specular="0.1 0.1 0.1"/>'
        '<quality shadowsize="4096"/></visual>',
        f'  <statistic center="{_v(scene.center)}" extent="{_v(scene.extent)}" '
        f'meansize="0.02"/>',
        '  <asset>',
        '    <texture name="grid" type="2d" builtin="checker" width="512" height="512" '
        'rgb1="0.85 0.86 0.88" rgb2="0.75 0.76 0.79" mark="edge" markrgb="0.6 0.6 0.65"/>',
        '    <texture name="sky" type="skybox" builtin="gradient" width="512" height="512" '
        'rgb1="0.95 0.96 0.98" rgb2="0.7 0.75 0.82"/>',
        '    <material name="floor" texture="grid" texrepeat="8 8"/>',
    ]
    lines += [f'    <material name="{k}" rgba="{_v(c)}"/>' for k, c in MATERIALS.items()]
    lines += [
        '  </asset>',
        '  <default><joint damping="0" armature="0" limited="false"/>'
        '<geom contype="0" conaffinity="0" density="0" material="link"/>'
        '<site size="0.008" material="site"/></default>',
        '  <worldbody>',
        # No contacts (contype = conaffinity = 0): the floor, lights and camera change nothing
        # of the dynamics.
        f'    <geom name="floor" type="plane" pos="0 0 {_v(scene.floor)}" '
        f'size="{_v(2 * scene.extent)} {_v(2 * scene.extent)} 0.05" material="floor"/>',
        f'    <light name="key" pos="{_v(scene.center + [0.5, -0.8, 2.5])}" '
        f'dir="{_v(-np.array([0.5, -0.8, 2.5]))}" directional="true" castshadow="true" '
        'diffuse="0.6 0.6 0.6"/>',
        f'    <light name="fill" pos="{_v(scene.center + [-1.5, 1.0, 1.5])}" '
        f'dir="{_v(-np.array([-1.5, 1.0, 1.5]))}" directional="true" castshadow="false" '
        'diffuse="0.3 0.3 0.3"/>',
        f'    <camera name="{CAMERA}" pos="{_v(scene.camera_pos)}" xyaxes="{_v(scene.camera_xyaxes)}" '
        'fovy="40"/>',
        f'    <body name="{ROOT_BODY}" quat="{_v(ROOT_QUAT)}">',
    ]
    root = len(lines)
    lines += [
        f'    <geom name="base" type="cylinder" size="{_v(p["r_o"] + 0.03)} 0.005" '
        'zaxis="0 1 0" material="base"/>',
    ]
    for i, gamma in enumerate(LEG_ANGLES, start=1):
        A = rotation("y", gamma) @ _point(p, "A")
        lines.append(f'    <site name="A{i}" pos="{_v(A)}"/>')
    # Platform Q.
    lines += [
        f'    <body name="{_body_name("Q")}" pos="{home_pos("Q")}">',
        '      ' + free_joints("Q"),
        '      ' + _inertials(p, "Q", None, min_moment),
        f'      <geom type="cylinder" size="{_v(p["r_Q"])} 0.005" zaxis="0 1 0" '
        'material="platform"/>',
    ]
    for i, gamma in enumerate(LEG_ANGLES, start=1):
        C = rotation("y", gamma) @ _point(p, "C")
        lines.append(f'      <site name="C{i}" pos="{_v(C)}"/>')
    lines.append('    </body>')
    # Middle plane P with plate BA and the three legs.
    lines += [
        f'    <body name="{_body_name("P")}" pos="{home_pos("P")}">',
        '      ' + free_joints("P"),
        '      ' + _inertials(p, "P", None, min_moment),
        f'      <geom type="cylinder" size="{_v(p["r_p"])} 0.005" zaxis="0 1 0" material="plane"/>',
    ]
    for i, gamma in enumerate(LEG_ANGLES, start=1):
        Ry = rotation("y", gamma)
        Ru, Rd = rotation("z", -math.pi / 2), rotation("z", math.pi / 2)
        Rx = rotation("x", -math.pi / 2)
        mm = min_moment
        beta, b, au, ad = (home[f"{c}{i}"] for c in ("beta", "b", "au", "ad"))
        pos_u, quat_u = _v(Ru @ [-h_r, 0, 0]), _v(_quat(Ru @ Rx @ rotation("z", au)))
        pos_d, quat_d = _v(Rd @ [-h_r, 0, 0]), _v(_quat(Rd @ Rx @ rotation("z", ad)))
        lines += [
            f'      <body name="{_body_name("RA", i)}" pos="{_v(Ry @ [0, 0, p["r_p"]])}" '
            f'quat="{_v(_quat(Ry @ rotation("z", beta)))}">',
            f'        <joint name="beta{i}" type="hinge" axis="0 0 1" ref="{_v(beta)}"/>',
            '        ' + _inertials(p, "RA", i, mm),
            '        <geom type="cylinder" size="0.012 0.01" material="actuator"/>',
            f'        <body name="{_body_name("SA", i)}" pos="0 0 {_v(b - p["r_p"])}">',
            f'          <joint name="b{i}" type="slide" axis="0 0 1" ref="{_v(b)}"/>',
            '          ' + _inertials(p, "SA", i, mm),
            f'          <geom type="box" size="0.015 {_v(h_r)} 0.015" material="carriage"/>',
            # Upper hinge Rz(-π/2) Tx(-h_r) Rx(-π/2), lower Rz(+π/2) Tx(-h_r) Rx(-π/2) (Eq. 4).
            f'          <body name="{_body_name("Lu", i)}" pos="{pos_u}" quat="{quat_u}">',
            f'            <joint name="au{i}" type="hinge" axis="0 0 1" ref="{_v(au)}"/>',
            '            ' + _inertials(p, "Lu", i, mm),
            f'            <geom type="capsule" fromto="0 0 0 0 {_v(p["l_u"])} 0" size="0.008"/>',
            f'            <site name="tip_u{i}" pos="0 {_v(p["l_u"])} 0"/>',
            '          </body>',
            f'          <body name="{_body_name("Ld", i)}" pos="{pos_d}" quat="{quat_d}">',
            f'            <joint name="ad{i}" type="hinge" axis="0 0 1" ref="{_v(ad)}"/>',
            '            ' + _inertials(p, "Ld", i, mm),
            f'            <geom type="capsule" fromto="0 0 0 0 {_v(p["l_d"])} 0" size="0.008"/>',
            f'            <site name="tip_d{i}" pos="0 {_v(p["l_d"])} 0"/>',
            '          </body>',
            '        </body>',
            '      </body>',
        ]
    lines += ['    </body>']
    lines[root:] = ['  ' + line for line in lines[root:]]  # the robot inside the root body
    lines += ['    </body>', '  </worldbody>', '  <equality>']
    sr, si = _v(solref), _v(solimp)
    for k, other in _CLOSURE_SITES:  # the order of ctjax.robot.CLOSURES (Eq. 9)
        lines.append(f'    <connect name="closure_{k}" site1="tip_{k}" site2="{other}" '
                     f'solref="{sr}" solimp="{si}"/>')
    lines += ['  </equality>', '  <actuator>']
    for name, joint in zip(("T1", "T2", "T3", "F1", "F2", "F3"), ACTIVE_NAMES, strict=True):
        lines.append(f'    <motor name="{name}" joint="{joint}" gear="1"/>')
    lines += ['  </actuator>', '  <keyframe>']
    lines.append(f'    <key name="home" qpos="{_v(q_home[_mj_perm()])}"/>')
    lines += ['  </keyframe>', '</mujoco>', '']
    return "\n".join(lines)


class _Scene(NamedTuple):
    center: np.ndarray         # (3,) MuJoCo world, m: middle of the robot at home
    extent: float              # m: MuJoCo's <statistic extent>, 1/1.5 of the free camera's distance
    floor: float               # m: world z of the floor, just below the base
    camera_pos: np.ndarray     # (3,) m
    camera_xyaxes: np.ndarray  # (6,) the camera's x and y axes (it looks along its -z)


def _scene(params: Params, home_b: float) -> _Scene:
    """Where the floor, the free camera's centre and the fixed camera go (MuJoCo world, z up)."""
    q = np.asarray(home_configuration(params, home_b), float)
    height = q[COORD_NAMES.index("yQ")]
    radius = max(float(params.r_o) + 0.03, float(params.r_p) + home_b + float(params.h_r))
    center = np.array([0.0, 0.0, 0.5 * height])
    half = 0.5 * math.hypot(height, 2.0 * radius)
    azimuth, elevation, fovy = math.radians(-30.0), math.radians(20.0), math.radians(40.0)
    back = np.array([math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth),
                     math.sin(elevation)])
    distance = 1.15 * half / math.tan(0.5 * fovy)  # the robot's bounding sphere fills 87 % of the view
    x = np.cross(-back, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(x, -back)
    # MuJoCo's default free camera looks at <statistic center> from 1.5 extent (<visual global>
    # sets the same azimuth and elevation as the fixed camera: looking along azimuth 150 deg,
    # between legs 1 and 2, leg 3 behind).
    return _Scene(center, distance / 1.5, -0.01, center + back * distance, np.concatenate([x, y]))


# (closure key, point site) of the six closures, order of ctjax.robot.CLOSURES: ("d1", "A1"), …
_CLOSURE_SITES = [(("d" if cl.link == "Ld" else "u") + str(i), f"{cl.point}{i}")
                  for cl in robot.CLOSURES for i in range(1, len(LEG_ANGLES) + 1)]


def _point(p, name: str) -> np.ndarray:
    """A spherical-joint point of :data:`ctjax.robot.POINTS` in its frame before ``Ry(gamma_i)``."""
    return np.array(robot.vector(robot.POINTS[name][1], p), dtype=float)


def _frame_bodies(frame: str) -> list:
    """The bodies of :data:`ctjax.robot.BODIES` riding on ``frame``."""
    return [b for b in robot.BODIES if b.frame == frame]


def _body_name(frame: str, leg: int | None = None) -> str:
    """The MJCF body of a frame: named after the first body of the table riding on it."""
    name = _frame_bodies(frame)[0].name
    return name if leg is None else f"{name}{leg}"


def _inertials(p, frame: str, leg: int | None, min_moment: float) -> str:
    """The ``<inertial>`` of the frame's MJCF body (its first table body); any further body
    on the same frame becomes a jointless (welded) child body with its own inertial."""
    lines = []
    for k, b in enumerate(_frame_bodies(frame)):
        line = _inertial_line(p[b.mass], list(robot.vector(b.com, p)), p[b.inertia], min_moment)
        name = b.name if leg is None else f"{b.name}{leg}"
        lines.append(line if k == 0 else f'<body name="{name}">{line}</body>')
    return "".join(lines)


def _inertial_line(mass, com, I, min_moment: float) -> str:
    _, w, V = adjust_inertia(I, min_moment)
    return (f'<inertial pos="{_v(com)}" quat="{_v(_quat(V))}" mass="{_v(mass)}" '
            f'diaginertia="{_v(w)}"/>')


def _mj_perm() -> np.ndarray:
    """``qpos = q[perm]`` for the joint order :func:`build_mjcf` declares."""
    names = [f"{c}Q" for c in ("x", "y", "z", "phi", "theta", "psi")]
    names += [f"{c}P" for c in ("x", "y", "z", "phi", "theta", "psi")]
    for i in (1, 2, 3):
        names += [f"beta{i}", f"b{i}", f"au{i}", f"ad{i}"]
    return np.array([COORD_NAMES.index(n) for n in names])


def load_model(params: Params, **options):
    """``mujoco.MjModel`` compiled from :func:`build_mjcf` (same keyword options)."""
    import mujoco

    return mujoco.MjModel.from_xml_string(build_mjcf(params, **options))


# ------------------------------------------------------------ coordinate map
def _qpos_index(model) -> np.ndarray:
    """``qpos[idx] = q`` : ctjax coordinate k sits at ``qpos[idx[k]]`` (by joint name)."""
    return np.array([model.joint(n).qposadr[0] for n in COORD_NAMES])


def to_mujoco_qpos(model, q24) -> np.ndarray:
    """ctjax ``q`` (24,) → MuJoCo ``qpos`` (nq,) (also for rates: every joint is 1-dof)."""
    out = np.zeros(model.nq)
    out[_qpos_index(model)] = np.asarray(q24, float)
    return out


def from_mujoco_qpos(model, qpos) -> np.ndarray:
    """MuJoCo ``qpos`` (or ``qvel``) → ctjax order (24,)."""
    return np.asarray(qpos, float)[_qpos_index(model)]


def to_ctjax_frame(model, data, x, *, point: bool = True) -> np.ndarray:
    """MuJoCo world coordinates ``x`` (..., 3) → ctjax's world frame (docs/conventions.md, y up).

    ``point=False`` for a difference of points (or any free vector): rotated, not shifted.
    Needs ``data``'s kinematics to be current (``mj_kinematics`` or a step).
    """
    b = model.body(ROOT_BODY).id
    R = data.xmat[b].reshape(3, 3)  # columns: ctjax's axes in MuJoCo's world
    x = np.asarray(x, float)
    return (x - data.xpos[b] if point else x) @ R


def closure_residual(model, data) -> np.ndarray:
    """``tip − point`` of the six closures (18,), m, ctjax's world frame, docs/conventions.md
    order; needs the site positions of ``data`` to be current (``mj_kinematics`` or a step)."""
    tips = [model.site(f"tip_{k}").id for k, _ in _CLOSURE_SITES]
    pts = [model.site(n).id for _, n in _CLOSURE_SITES]
    diff = data.site_xpos[tips] - data.site_xpos[pts]
    return to_ctjax_frame(model, data, diff, point=False).ravel()


# ------------------------------------------------------------- simulation
class TrackingResult(NamedTuple):
    """A MuJoCo run along a prescribed actuator path.

    ``t`` (T,) s, the mid-times of the steps, at which ``efforts`` (T, 6)
    ``[T1..3, F1..3]`` (N m, N), each held over its step, are best compared with a
    smooth effort; ``tracking_error`` (T, 6) ``Xa − Xa_ref`` at the start of each step
    (rad, m); ``closure`` (T,) max-norm of the loop residual, m.
    """

    t: np.ndarray
    efforts: np.ndarray
    tracking_error: np.ndarray
    closure: np.ndarray


def track_path(
    params: Params,
    path,
    t_end: float,
    *,
    timestep: float = 1e-4,
    omega: float = 2000.0,
    zeta: float = 1.0,
    effective_inertia=None,
    feedforward=None,
    q0=None,
    record_every: int = 1,
    hold_start: bool = False,
    **options,
) -> TrackingResult:
    """Drive the active joints along ``path`` with stiff PD servos, as Simscape's
    motion input does, and record the efforts the servos apply.

    The efforts over a step are ``u = u_ff + K (x_ref − x) + C (ẋ_ref − ẋ)`` (6,),
    evaluated at the start of the step and held (MuJoCo motors), with ``K = M̃ ω²``,
    ``C = 2 ζ M̃ ω``: a critically damped servo of bandwidth ``omega`` rad/s in every
    mode of the closed-loop inertia ``M̃`` (6, 6), refreshed along the run.  The servo error, and
    with it the effort error, falls as ``1/ω²``.

    Args:
      path: ``t -> Xa`` (6,), e.g. ``ctjax.trajectories.eq41``; its rates and
        accelerations come from :func:`ctjax.trajectories.sample`.
      t_end: duration, s.
      effective_inertia: a fixed ``M̃₀`` (6, 6) or diagonal (6,) for the gains; by
        default :func:`closed_loop_inertia` (from MuJoCo alone) at every step.  Gains
        only shape the servo error, they are no input of the recorded efforts.
      feedforward: optional ``t -> u_ff`` (6,); ``None`` for a pure servo (the result
        then owes nothing to ctjax's dynamics).
      q0: closed start configuration (24,), ctjax order, on the path at t = 0; by
        default the ``home`` keyframe (both paper paths start there when b(0) = 0.35).
      record_every: keep one step in this many.
      hold_start: add to the efforts, over the whole run, the constant ``u₀`` (6,) with which
        MuJoCo's own model follows the path's acceleration at ``t = 0``
        (:func:`start_effort`, from MuJoCo alone).  The first step then already carries the
        robot's weight and inertia; without it the servo starts from zero effort, the
        robot sags, and the efforts rise to the path's within about ``10/omega`` s (the
        start-up transient, ``F`` jumping from 0 to its ~−12 N at ``t = 0`` along Eq. 41).
      options: passed to :func:`build_mjcf`.
    """
    import mujoco

    from ctjax.trajectories import sample

    if omega * timestep > _MAX_OMEGA_DT:
        raise ValueError(
            f"servo bandwidth omega = {omega:g} rad/s is unstable at timestep = {timestep:g} s "
            f"(needs omega * timestep <= {_MAX_OMEGA_DT}); lower omega or the time step")
    m = load_model(params, timestep=timestep, **options)
    d = mujoco.MjData(m)
    if q0 is None:
        mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    else:
        d.qpos[:] = to_mujoco_qpos(m, q0)
    n_steps = int(round(t_end / timestep))
    t_grid = np.arange(n_steps) * timestep
    ref = sample(path, t_grid)
    xa_ref, xad_ref = np.asarray(ref.xa), np.asarray(ref.xad)
    # Start on the path with its velocity: q̇(0) from MuJoCo's closure Jacobian at q0
    # (A q̇ = 0 with the active rates given).
    idx_q = _qpos_index(m)
    dof = np.array([m.jnt_dofadr[m.joint(n).id] for n in COORD_NAMES])
    d.qvel[:] = 0.0
    d.qvel[dof] = _closed_velocity(m, d, dof, xad_ref[0])
    mujoco.mj_forward(m, d)
    act_q, act_v = idx_q[18:], dof[18:]
    fixed = effective_inertia is not None
    ff = np.zeros((n_steps, 6)) if feedforward is None else np.asarray(
        [feedforward(tk + 0.5 * timestep) for tk in t_grid])
    if hold_start:
        ff = ff + (start_effort(m, d, np.asarray(ref.xadd)[0]) - ff[0])  # u(0) = u₀ exactly

    def gains():
        # Matrix gains on the closed-loop inertia place every mode of the servo error at
        # omega, critically damped; diagonal gains on the coupled M̃ leave slow,
        # underdamped modes (measured: a start-up transient decaying at ~100 1/s with
        # omega = 1e4 rad/s); M̃ frozen at the start lets a mode drift past the
        # stability limit along the path (measured: Eq. 42 diverged at 0.47 s); and M̃
        # refreshed in jumps (every 5 ms) jolts the servo (~1 % effort spikes).  So M̃
        # follows the run step by step, from the last step's own qM and efc_J.
        M_t = np.asarray(effective_inertia if fixed else
                         closed_loop_inertia(m, d, forward=False, dof=dof), float)
        M_t = np.diag(M_t) if M_t.ndim == 1 else M_t
        return M_t * omega**2, 2.0 * zeta * M_t * omega

    n_rec = (n_steps + record_every - 1) // record_every
    eff = np.zeros((n_rec, 6))
    err = np.zeros((n_rec, 6))
    clo = np.zeros(n_rec)
    qpos, qvel, ctrl = d.qpos, d.qvel, d.ctrl
    tip_ids = [m.site(f"tip_{k}").id for k, _ in _CLOSURE_SITES]
    pt_ids = [m.site(n).id for _, n in _CLOSURE_SITES]
    bad = [int(w) for w in (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                            mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADCTRL)]
    for k in range(n_steps):
        kp, kv = gains()
        x, xd = qpos[act_q], qvel[act_v]
        u = kp @ (xa_ref[k] - x) + kv @ (xad_ref[k] - xd) + ff[k]
        ctrl[:] = u
        if k % record_every == 0:
            r = k // record_every
            eff[r], err[r] = u, x - xa_ref[k]
            clo[r] = np.abs(to_ctjax_frame(m, d, d.site_xpos[tip_ids] - d.site_xpos[pt_ids],
                                           point=False)).max()
            if not np.isfinite(u).all() or any(d.warning[w].number for w in bad):
                raise RuntimeError(f"MuJoCo run diverged at t = {t_grid[k]:.6g} s")
        mujoco.mj_step(m, d)
    return TrackingResult(t_grid[::record_every] + 0.5 * timestep, eff, err, clo)


def _active_acceleration(m, d, u) -> np.ndarray:
    """Accelerations (6,) of the active joints, ctjax order, under motor controls ``u`` (6,)
    at ``d``'s state (``mj_forward``; ``d.ctrl`` is left at ``u``)."""
    import mujoco

    d.ctrl[:] = u
    mujoco.mj_forward(m, d)
    dof = np.array([m.jnt_dofadr[m.joint(n).id] for n in ACTIVE_NAMES])
    return np.array(d.qacc[dof])


def start_effort(m, d, xadd) -> np.ndarray:
    """Motor controls ``u`` (6,) (N m, N; order ``[T1..F3]``) that give the active joints the
    accelerations ``xadd`` (6,) at ``d``'s state, by MuJoCo's forward dynamics alone: the
    accelerations are affine in the controls (motors and equality constraints only), so
    six unit probes give the map and one solve the controls; one refinement step absorbs
    the constraint solver's tolerance.  ``d.ctrl`` is left as it was."""
    u_before = np.array(d.ctrl)
    a0 = _active_acceleration(m, d, np.zeros(6))
    B = np.stack([_active_acceleration(m, d, e) - a0 for e in np.eye(6)], axis=1)
    u = np.linalg.solve(B, xadd - a0)
    u += np.linalg.solve(B, xadd - _active_acceleration(m, d, u))
    _active_acceleration(m, d, u_before)
    return u


def closed_loop_inertia(m, d, *, forward: bool = True, dof=None) -> np.ndarray:
    """``M̃ = Nᵀ M N`` (6, 6) at ``d``'s configuration from MuJoCo's own mass matrix and
    closure Jacobian (``N = [−J_p⁻¹ J_a; I]``, Eq. 31–33), actuator order, kg m² / kg.

    With ``forward=False`` it uses ``d``'s current ``qM`` and ``efc_J`` as they are
    (after a step: those of its last stage), without running ``mj_forward``.  ``dof``: the
    degrees of freedom of ``COORD_NAMES`` in ``m`` (24,), looked up when not given (a loop
    that calls this every step passes them: the lookup by name costs as much as the rest).
    """
    import mujoco

    if forward:
        mujoco.mj_forward(m, d)
    if dof is None:
        dof = np.array([m.jnt_dofadr[m.joint(n).id] for n in COORD_NAMES])
    J = np.asarray(d.efc_J).reshape(d.nefc, m.nv)[:18][:, dof]
    N = np.concatenate([-np.linalg.solve(J[:, :18], J[:, 18:]), np.eye(6)])
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    M = M[np.ix_(dof, dof)]
    return N.T @ M @ N


def _closed_velocity(m, d, dof, xad) -> np.ndarray:
    """ctjax-ordered ``q̇`` (24,) with the given active rates that keeps the loops
    closed, from MuJoCo's own equality-constraint Jacobian (``efc_J``)."""
    import mujoco

    mujoco.mj_forward(m, d)
    J = np.asarray(d.efc_J).reshape(d.nefc, m.nv)[:18][:, dof]  # (18, 24), ctjax columns
    Jp, Ja = J[:, :18], J[:, 18:]
    return np.concatenate([-np.linalg.solve(Jp, Ja @ xad), xad])
