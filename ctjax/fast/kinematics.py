"""Fast-path kinematics: closed-form frames, loop residuals, loop-closure velocities, FK.

Every frame of :data:`ctjax.robot.FRAMES` is written in closed form (products of sines and
cosines, no 4×4 matmuls), with the three legs as one computation along an axis of size 3
and the batch last.  Velocities are twists ``u = (v_Q, ω_Q, v_P, ω_P, ȧu, ȧd, β̇, ḃ)``
(world axes), where the loop-closure Jacobian is explicit: projecting each leg's three
tip equations on its hinge axis ``z`` and link axis ``y`` (both orthogonal to the
link-angle column ``−l x``) leaves one 6×6 system per half (rows: the constraint wrenches
``[h, r × h]``), solved by :func:`ctjax.fast._algebra._solve`; the link rates follow leg by
leg.  Forward kinematics is Newton's method with the reference's iterates (the Jacobian in
Euler coordinates is the twist Jacobian times the Euler-rate map), solved by this
elimination, and differentiated by the implicit function theorem (:mod:`ctjax.newton`).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ctjax import newton, robot
from ctjax._api import public
from ctjax.fast._algebra import (
    _add,
    _barrier,
    _col,
    _cross,
    _dot,
    _expand,
    _f64,
    _factor_small,
    _in_chunks,
    _mul,
    _rot,
    _rows_to_cols,
    _sincos,
    _solve,
    _sub,
    _v3,
)
from ctjax.geometry import _home_configuration as home_configuration
from ctjax.kinematics import _MAX_ITER, KinematicsSolution
from ctjax.params import Params
from ctjax.robot import LEG_ANGLES

# Leg angle cosines / sines (docs/conventions.md), shaped (3 legs, 1) to broadcast over the batch.
_CG = np.cos(np.array(LEG_ANGLES))[:, None]
_SG = np.sin(np.array(LEG_ANGLES))[:, None]


def _euler_columns(cs_psi, cs_theta, cs_phi):
    """Columns of ``Rz(phi) Ry(theta) Rx(psi)`` (Eq. 2), in closed form, from the angles'
    ``(cos, sin)`` pairs (:func:`_sincos`)."""
    (cp, sp), (ct, st), (cf, sf) = cs_psi, cs_theta, cs_phi
    return ((cf * ct, sf * ct, -st),
            (cf * st * sp - sf * cp, sf * st * sp + cf * cp, ct * sp),
            (cf * st * cp + sf * sp, sf * st * cp - cf * sp, ct * cp))


def _euler_rates(angles, w):
    """Euler-angle rates ``[ψ̇, θ̇, φ̇]`` from the world angular velocity ``w`` (V3).

    ``ω = φ̇ e_z + θ̇ Rz(φ) e_y + ψ̇ Rz(φ) Ry(θ) e_x`` inverted in closed form
    (singular only at ``θ = ±π/2``, far outside this robot's workspace).
    """
    _, theta, phi = angles
    cf, sf, ct, st = jnp.cos(phi), jnp.sin(phi), jnp.cos(theta), jnp.sin(theta)
    psi_d = (cf * w[0] + sf * w[1]) / ct
    return jnp.stack([psi_d, -sf * w[0] + cf * w[1], w[2] + st * psi_d])


# ------------------------------------------------------------------ geometry
class _Cfg(NamedTuple):
    """A configuration with rotations as matrices and the leg angles as ``(cos, sin)``
    pairs (so twists can be its tangents, and no consumer recomputes a sine)."""

    pQ: tuple
    RQ: tuple
    pP: tuple
    RP: tuple
    au: tuple    # (cos, sin) of the upper link angles, (3, ...) each
    ad: tuple    # (cos, sin) of the lower link angles
    beta: tuple  # (cos, sin) of the actuator angles
    b: jax.Array


def _cfg(q: jax.Array) -> _Cfg:
    t = _sincos(q[3], q[4], q[5], q[9], q[10], q[11], q[12:15], q[15:18], q[18:21])
    return _Cfg(_v3(q[0:3]), _euler_columns(*t[0:3]), _v3(q[6:9]), _euler_columns(*t[3:6]),
                t[6], t[7], t[8], q[21:24])


def _turn(cs, rate):
    """Tangent of a ``(cos, sin)`` pair at angle rate ``rate``."""
    c, s = cs
    return (-s * rate, c * rate)


def _cfg_dot(cfg: _Cfg, u) -> _Cfg:
    """Tangent of the configuration along the twist ``u`` (Ṙ = [ω]× R, column-wise)."""
    vQ, wQ, vP, wP, dau, dad, dbeta, db = u
    return _Cfg(vQ, tuple(_cross(wQ, c) for c in cfg.RQ), vP,
                tuple(_cross(wP, c) for c in cfg.RP), _turn(cfg.au, dau), _turn(cfg.ad, dad),
                _turn(cfg.beta, dbeta), db)


class _Leg(NamedTuple):
    """One link of each leg (upper or lower), world frame, arrays over the 3 legs."""

    o: tuple    # hinge position relative to P's origin
    x: tuple    # link axes (columns of its rotation): x, y = along the link, z = hinge
    y: tuple
    z: tuple
    r: tuple    # tip relative to P's origin


class _Geo(NamedTuple):
    pQ: tuple
    RQ: tuple
    pP: tuple
    RP: tuple
    ex: tuple   # leg frames Ry(gamma_i) in the world: x, z (the rail) axes
    ez: tuple
    cb: jax.Array
    sb: jax.Array
    up: _Leg
    lo: _Leg
    s: tuple    # platform joints C_i relative to Q's origin


def _length(params: Params, link: str):
    """Length (m) of the link frame ``link``'s closure, from :data:`ctjax.robot.CLOSURES`."""
    return getattr(params, _LENGTH[link])


_LENGTH = {cl.link: cl.length for cl in robot.CLOSURES}


def _leg_point(params: Params, name: str):
    """``Ry(γ_i) p`` (V3 over legs, (3, 1) arrays or scalars) for a point of
    :data:`ctjax.robot.POINTS`; zero components of ``p`` build nothing."""
    x, y, z = robot.vector(robot.POINTS[name][1], params, None)
    cg, sg = jnp.asarray(_CG), jnp.asarray(_SG)

    def comb(a, ca, b, cb):  # a * ca + b * cb, skipping absent terms
        terms = [t * c for t, c in ((a, ca), (b, cb)) if t is not None]
        return sum(terms[1:], terms[0]) if terms else jnp.zeros((3, 1))

    return (comb(x, cg, z, sg), jnp.zeros((3, 1)) if y is None else y, comb(x, -sg, z, cg))


def _link(params, ex, ey, ez, cb, sb, b, cs_angle, length, sign):
    """Link frame ``H_P Ry(γ) DH(β ± π/2, b, −h_r, −π/2) Rz(angle)`` in closed form.

    In the leg frame (``sign`` = +1 lower, −1 upper), with ``β`` the actuator angle:
    hinge ``[s h_r sβ, −s h_r cβ, b]``, link axes ``x = [−s ca sβ, s ca cβ, −sa]``,
    ``y = [s sa sβ, −s sa cβ, −ca]``, ``z = [−s cβ, −s sβ, 0]`` (Eq. 4, 6).
    """
    ca, sa = cs_angle

    def world(v):
        return _add(_mul(v[0], ex), _mul(v[1], ey), _mul(v[2], ez))

    h = params.h_r
    o = world((sign * h * sb, -sign * h * cb, b))
    x = world((-sign * ca * sb, sign * ca * cb, -sa))
    y = world((sign * sa * sb, -sign * sa * cb, -ca))
    z = world((-sign * cb, -sign * sb, 0.0))
    return _Leg(o, x, y, z, _add(o, _mul(length, y)))


def _geometry(params: Params, c: _Cfg) -> _Geo:
    cg, sg = jnp.asarray(_CG), jnp.asarray(_SG)
    RP = c.RP
    ex = _sub(_mul(cg, RP[0]), _mul(sg, RP[2]))  # R_P Ry(γ) e_x
    ey = tuple(jnp.broadcast_to(a, (3,) + jnp.shape(a)) for a in RP[1])
    ez = _add(_mul(sg, RP[0]), _mul(cg, RP[2]))  # rail axis
    cb, sb = c.beta
    up = _link(params, ex, ey, ez, cb, sb, c.b, c.au, _length(params, "Lu"), -1.0)
    lo = _link(params, ex, ey, ez, cb, sb, c.b, c.ad, _length(params, "Ld"), 1.0)
    # C_i − Q = R_Q Ry(γ) [0, −h_s, r_Q] (Eq. 3)
    s = _rot(c.RQ, _leg_point(params, "C"))
    return _Geo(c.pQ, c.RQ, c.pP, RP, ex, ez, cb, sb, up, lo, s)


def _base_points(params: Params):
    """``A_i = Ry(γ_i) [0, h_s, r_o]`` (Eq. 1), V3 over legs."""
    x, y, z = _leg_point(params, "A")
    # (3, 1) for one robot, (3, B) for one robot per column (y (B,))
    return (x, jnp.broadcast_to(y, (3,) + jnp.shape(y) if jnp.ndim(y) == 1 else (3, 1)), z)


def _residuals(params: Params, g: _Geo):
    """Loop constraints (Eq. 9): ``tip(Ld_i) − A_i`` and ``tip(Lu_i) − C_i`` (V3 over legs)."""
    lo = _sub(_add(g.pP, g.lo.r), _base_points(params))
    up = _sub(_add(g.pP, g.up.r), _add(g.pQ, g.s))
    return lo, up


def _stack18(lo, up):
    """Residual V3s → (18, batch) in docs/conventions.md order (legs 1–3 lower, then upper)."""
    n = jnp.shape(lo[0])[1:]
    return jnp.concatenate([jnp.stack(lo, 1).reshape((9,) + n), jnp.stack(up, 1).reshape((9,) + n)])


def _loop_residual(params: Params, q: jax.Array) -> jax.Array:
    return _stack18(*_residuals(params, _geometry(params, _cfg(q))))


@public(shapes={"q": (24,)})
def loop_residual(params: Params, q: jax.Array) -> jax.Array:
    """The 18 loop-closure constraints ``f(q)`` (m) at ``q`` (24,), closed form; equals
    :func:`ctjax.geometry.constraint_residual` to round-off."""
    return _loop_residual(params, jnp.asarray(q, dtype=jnp.float64)[:, None])[:, 0]


def _euler_axes(R, phi):
    """World axes ``(R e_x, Rz(φ) e_y, e_z)`` of the Euler-angle rates ``(ψ̇, θ̇, φ̇)``
    (:func:`_euler_rates`), so that ``∂(R v)/∂angle_k = axis_k × (R v)``."""
    cf, sf = jnp.cos(phi), jnp.sin(phi)
    zero = jnp.zeros_like(cf)
    return (R[0], (-sf, cf, zero), (zero, zero, zero + 1.0))


def _passive_jacobian(params: Params, q: jax.Array) -> jax.Array:
    """``J_p`` (18, 18, batch) at ``q`` (24, batch), in closed form from the residuals of
    :func:`_residuals`: a tip rides rigidly on P (columns of ``p_P``: ``I``; of P's angles:
    ``axis_k × r``), each link angle turns its tip by ``−l x`` (its own leg only), and an
    upper tip is measured from Q's joint (``−I``, ``−axis_k × s``)."""
    g = _geometry(params, _cfg(q))
    eP, eQ = _euler_axes(g.RP, q[11]), _euler_axes(g.RQ, q[5])
    zero = jnp.zeros((3, 3) + jnp.shape(q)[1:])
    unit = [zero.at[:, k].set(1.0) for k in range(3)]
    leg = [jnp.asarray(np.eye(3)[:, j][:, None, None]) for j in range(3)]

    def legs(v):  # V3 over legs → (3 legs, 3 components, batch)
        return jnp.stack(jnp.broadcast_arrays(*v), 1)

    def half(link, length, q_cols=None):
        """The 9 rows of one half; ``q_cols``: its columns of Q's pose (the upper half's)."""
        turn_P = [legs(_cross(_expand(e), link.r)) for e in eP]
        tip = legs(_mul(-length, link.x))
        turn = [tip * leg[j] for j in range(3)]
        angles = [zero] * 3 + turn if q_cols is None else turn + [zero] * 3  # a_u, then a_d
        cols = ([zero] * 6 if q_cols is None else q_cols) + unit + turn_P + angles
        return jnp.stack(cols, 2).reshape((9, 18) + jnp.shape(q)[1:])

    lo = half(g.lo, _length(params, "Ld"))
    up = half(g.up, _length(params, "Lu"), [-u for u in unit] + [-legs(_cross(_expand(e), g.s)) for e in eQ])
    return jnp.concatenate([lo, up])


@public(shapes={"q": (24,)})
def passive_constraint_jacobian(params: Params, q: jax.Array) -> jax.Array:
    """``J_p = ∂f/∂q_p`` (18, 18) at ``q`` (24,): the first block of
    :func:`ctjax.kinematics.split_jacobian`, in closed form (:func:`_passive_jacobian`):
    the forward-mode derivative of :func:`loop_residual` (which equals the reference's
    ``f``) to round-off, without its 18 tangents; the simulator's singularity screen reads
    it every step."""
    return _passive_jacobian(params, jnp.asarray(q, dtype=jnp.float64)[:, None])[..., 0]


@public(shapes={"q": (24,)})
def singularity_measure(params: Params, q: jax.Array) -> jax.Array:
    """``cond(J_p)`` (2-norm) at ``q`` (24,), as :func:`ctjax.kinematics.singularity_measure`
    (the same matrix, :func:`passive_constraint_jacobian`).  No derivative: a status."""
    params, q = lax.stop_gradient((params, jnp.asarray(q, dtype=jnp.float64)))
    s = jnp.linalg.svd(passive_constraint_jacobian(params, q), compute_uv=False)
    return s[0] / s[-1]


# ----------------------------------------------------- loop-closure velocity
def _wrench_rows(leg: _Leg, arm):
    """Rows ``[h, arm × h]`` for ``h`` = hinge axis z and link axis y of each leg.

    ``h · (v + ω × arm) = [h, arm × h] · [v, ω]``; both ``h`` are orthogonal to the
    link-angle column ``−l x`` of the leg's 3 equations, so these 6 rows (2 per leg)
    carry the whole constraint on the twist.  Row order: leg 1 z, leg 1 y, leg 2 z, …
    """
    rows = []
    for i in range(3):
        for h in (leg.z, leg.y):
            hi = tuple(c[i] for c in h)
            ai = tuple(c[i] for c in arm)
            rows.append(list(hi) + list(_cross(ai, hi)))
    return rows


def _project(leg: _Leg, w):
    """``[z_1·w_1, y_1·w_1, z_2·w_2, …]``: the right-hand side matching :func:`_wrench_rows`."""
    pz, py = _dot(leg.z, w), _dot(leg.y, w)
    out = []
    for i in range(3):
        out += [pz[i], py[i]]
    return out


def _twist(sol):
    return (tuple(sol[0:3]), tuple(sol[3:6]))


class _Factors(NamedTuple):
    lo: tuple
    up: tuple


def _factor_lower(lo: _Leg):
    """The lower half's 6×6 system: tips held on the base, arms ``r`` from P."""
    return _factor_small(_wrench_rows(lo, lo.r))


def _factor_upper(up: _Leg, s):
    """The upper half's 6×6 system: tips on Q's joints, arms ``s`` from Q."""
    return _factor_small(_wrench_rows(up, s))


def _factor(g: _Geo) -> _Factors:
    return _Factors(_factor_lower(g.lo), _factor_upper(g.up, g.s))


def _lower_twist(fac, lo: _Leg, k):
    """``v_P, ω_P`` with ``k + v_P + ω_P × r`` along each lower link's angle column ``x``."""
    return _twist(_solve(fac, [-c for c in _project(lo, k)]))


def _lower_rate(params: Params, lo: _Leg, k, vP, wP):
    """``ȧd``: each lower tip moves by ``−l_d x ȧd``."""
    return _dot(lo.x, _add(k, _expand(vP), _cross(_expand(wP), lo.r))) / _length(params, "Ld")


def _upper_twist(fac, up: _Leg, k):
    """``v_Q, ω_Q`` with ``k − (v_Q + ω_Q × s)`` along each upper link's angle column ``x``."""
    return _twist(_solve(fac, _project(up, k)))


def _upper_rate(params: Params, up: _Leg, s, k, vQ, wQ):
    """``ȧu``: each upper tip moves by ``−l_u x ȧu`` relative to Q's joint."""
    return _dot(up.x, _sub(k, _add(_expand(vQ), _cross(_expand(wQ), s)))) / _length(params, "Lu")


def _passive_rates(params: Params, g: _Geo, fac: _Factors, dbeta, db, e_lo, e_up):
    """Passive twist making the loop-closure rate zero: ``C_p u_p = −(C_a Ẋa + e)``.

    ``dbeta, db`` (3,) actuator rates, ``e_lo, e_up`` extra constraint rates (V3 over
    legs: a residual for a Newton step, a parameter tangent, or the velocity-product
    term for accelerations).  Returns ``u = (vQ, wQ, vP, wP, dau, dad, dbeta, db)``.
    """
    # lower half: tip(Ld) − A, unknowns v_P, ω_P, ȧd
    k_lo = _add(_mul(dbeta, _cross(g.ez, g.lo.r)), _mul(db, g.ez), e_lo)
    # barriers after each solve: otherwise XLA recomputes the whole substitution in each of
    # its consumers
    vP, wP = _barrier(_lower_twist(fac.lo, g.lo, k_lo), g.lo.r[0])
    dad = _lower_rate(params, g.lo, k_lo, vP, wP)
    # upper half: tip(Lu) − C, unknowns v_Q, ω_Q, ȧu (P's twist now known)
    k_up = _add(_expand(vP), _cross(_expand(wP), g.up.r), _mul(dbeta, _cross(g.ez, g.up.r)),
                _mul(db, g.ez), e_up)
    vQ, wQ = _barrier(_upper_twist(fac.up, g.up, k_up), g.up.r[0])
    dau = _upper_rate(params, g.up, g.s, k_up, vQ, wQ)
    return (vQ, wQ, vP, wP, dau, dad, dbeta, db)


def _constraint_rate(params: Params, g: _Geo, u):
    """``ḟ = C(q) u`` (V3 over legs, lower and upper) for a twist ``u``."""
    vQ, wQ, vP, wP, dau, dad, dbeta, db = u
    vP, wP, vQ, wQ = _expand(vP), _expand(wP), _expand(vQ), _expand(wQ)

    def tip(leg, da, length):  # the tip turns by −l x per unit link-angle rate
        return _add(vP, _cross(wP, leg.r), _mul(dbeta, _cross(g.ez, leg.r)), _mul(db, g.ez),
                    _mul(-length * da, leg.x))

    return (tip(g.lo, dad, _length(params, "Ld")),
            _sub(tip(g.up, dau, _length(params, "Lu")), _add(vQ, _cross(wQ, g.s))))


# ------------------------------------------------------- an evaluated state
class _State(NamedTuple):
    """A configuration, its geometry and the factors of its two 6×6 systems."""

    cfg: _Cfg
    geo: _Geo
    fac: _Factors


def _state(params: Params, q: jax.Array) -> _State:
    """:class:`_State` at ``q`` (24, B), geometry and factors behind fusion barriers."""
    cfg = _cfg(q)
    geo = _barrier(_geometry(params, cfg))
    return _State(cfg, geo, _barrier_factors(_factor(geo)))


def _barrier_factors(fac: _Factors) -> _Factors:
    return _Factors(_barrier(fac.lo), _barrier(fac.up))


def _zero_legs():
    z = jnp.zeros((3, 1))
    return (z, z, z)


def _rates(params, st: _State, xad, e_lo=None, e_up=None):
    e_lo = _zero_legs() if e_lo is None else e_lo
    e_up = _zero_legs() if e_up is None else e_up
    return _passive_rates(params, st.geo, st.fac, xad[0:3], xad[3:6], e_lo, e_up)


# ------------------------------------------------------- forward kinematics
def _split_pose(z):
    return _v3(z[0:3]), (z[3], z[4], z[5])


def _newton_lower(params: Params, xa, z):
    """The lower links and loop residual (V3 over legs) at ``z = [P pose (6), ad (3)]``."""
    pP, eP = _split_pose(z)
    t = _sincos(*eP, z[6:9], xa[0:3])
    RP = _euler_columns(*t[0:3])
    cfg = _Cfg(pP, RP, pP, RP, t[3], t[3], t[4], xa[3:6])
    g = _geometry(params, cfg)
    return g.lo, _residuals(params, g)[0]


def _newton_upper(params: Params, c_lo: _Cfg, z):
    """The upper links, platform joints ``s`` and residual at ``z = [Q pose (6), au (3)]``,
    with P, ad and the actuators fixed in ``c_lo``."""
    pQ, eQ = _split_pose(z)
    t = _sincos(*eQ, z[6:9])
    cfg = c_lo._replace(pQ=pQ, RQ=_euler_columns(*t[0:3]), au=t[3])
    g = _geometry(params, cfg)
    return (g.up, g.s), _residuals(params, g)[1]


def _solve_lower(params, lo: _Leg, k):
    """``v_P, ω_P, ȧd`` with ``k + v_P + ω_P × r − l_d x ȧd = 0`` on every leg."""
    vP, wP = _lower_twist(_factor_lower(lo), lo, k)
    return vP, wP, _lower_rate(params, lo, k, vP, wP)


def _solve_upper(params, up_s, k):
    """``v_Q, ω_Q, ȧu`` with ``k − l_u x ȧu − (v_Q + ω_Q × s) = 0`` on every leg."""
    up, s = up_s
    vQ, wQ = _upper_twist(_factor_upper(up, s), up, k)
    return vQ, wQ, _upper_rate(params, up, s, k, vQ, wQ)


def _update(z, v, w, da):
    e = z[3:6]
    return jnp.concatenate([z[0:3] + jnp.stack(v), e + _euler_rates(e, w), z[6:9] + da])


def _fk_solve(params: Params, xa, guess):
    q0 = jnp.concatenate([guess, xa])

    def lo_step(z, lo, r):
        return _update(z, *_solve_lower(params, lo, r))

    z_lo0 = jnp.concatenate([q0[6:12], q0[15:18]])
    z_lo, r_lo, k_lo = newton.iterate(partial(_newton_lower, params, xa), lo_step, z_lo0,
                                      max_iter=_MAX_ITER, batched=True, with_residual=True)
    q1 = jnp.concatenate([q0[0:6], z_lo[0:6], q0[12:15], z_lo[6:9], xa])

    def up_step(z, up_s, r):
        # residual as the known rate: r − l_u x ȧu − (v_Q + ω_Q × s) = 0 drives r to zero
        return _update(z, *_solve_upper(params, up_s, r))

    z_up0 = jnp.concatenate([q1[0:6], q1[12:15]])
    z_up, r_up, k_up = newton.iterate(partial(_newton_upper, params, _cfg(q1)), up_step, z_up0,
                                      max_iter=_MAX_ITER, batched=True, with_residual=True)
    q = jnp.concatenate([z_up[0:6], q1[6:12], z_up[6:9], q1[15:24]])
    return (q, _stack18(r_lo, r_up)), jnp.maximum(k_lo, k_up)


def _dq_from_twist(q, u, dxa):
    vQ, wQ, vP, wP, dau, dad, _, _ = u
    return jnp.concatenate([jnp.stack(vQ), _euler_rates((q[3], q[4], q[5]), wQ), jnp.stack(vP),
                            _euler_rates((q[9], q[10], q[11]), wP), dau, dad, dxa])


def _fk_tangent(theta, root, dtheta):
    """Implicit function theorem: ``C_p u_p + C_a Ẋa + ∂f/∂params · dparams = 0``, solved by
    the structured elimination; ``dq`` (24, B) from the passive twist ``u_p``.  The
    residual's tangent is zero (it stays zero along the solution)."""
    (params, _), (dparams, dxa) = theta, dtheta
    q, res = root
    st = _state(params, q)
    _, (e_lo, e_up) = jax.jvp(lambda p_: _residuals(p_, _geometry(p_, st.cfg)),
                              (params,), (dparams,))
    u = _passive_rates(params, st.geo, st.fac, dxa[0:3], dxa[3:6], e_lo, e_up)
    return _dq_from_twist(q, u, dxa), jnp.zeros_like(res)


_fk_root = newton.implicit(lambda theta, guess: _fk_solve(*theta, guess)[0], _fk_tangent)


def _forward_kinematics(params: Params, xa, guess) -> KinematicsSolution:
    """``q`` (24, B) from ``xa`` (6, B), Newton from ``guess`` (18, B); the status from the
    loop residual (18, B) of the Newton solves' last evaluation, at the returned ``q``."""
    q, res = _fk_root((params, xa), guess)
    return KinematicsSolution(q, *newton.status(res))


@public(shapes={"xa": (6,), "guess": (18,)})
def forward_kinematics(params: Params, xa: jax.Array, guess: jax.Array | None = None
                       ) -> KinematicsSolution:
    """Passive coordinates from the actuators (two Newton solves: lower, then upper half).

    Same signature and meaning as :func:`ctjax.kinematics.forward_kinematics`:
    ``xa`` (6,) ``[beta1..3 (rad), b1..3 (m)]``, ``guess`` (18,) passive coordinates to
    start from (the docs/conventions.md home pose at the mean ``b`` if omitted).  Returns a
    :class:`~ctjax.kinematics.KinematicsSolution`, differentiable in ``params`` and
    ``xa`` by the implicit function theorem.
    """
    (xa,) = _f64(xa)
    if guess is None:
        guess = home_configuration(params, jnp.mean(xa[3:]), check=False)[:18]
    sol = _forward_kinematics(params, *_col(xa, guess))
    return KinematicsSolution(sol.q[:, 0], sol.residual[0], sol.converged[0])


@public(shapes={"xa": (None, 6), "guess": (None, 18)})
def forward_kinematics_batch(params: Params, xa: jax.Array, guess: jax.Array
                             ) -> KinematicsSolution:
    """:func:`forward_kinematics` over rows: ``xa`` (B, 6), ``guess`` (B, 18).

    Returns ``q`` (B, 24), ``residual`` (B,), ``converged`` (B,).  The Newton loop runs
    until every row of a chunk (:data:`CHUNK`) has converged (or the iteration limit);
    each row is reported.
    """
    sol = _in_chunks(partial(_forward_kinematics, params), *_rows_to_cols(xa, guess))
    return KinematicsSolution(sol.q.T, sol.residual, sol.converged)
