"""Fast path: structured, closed-form kinematics and dynamics of the CT-3RPRS.

Drop-in replacements, with the same signatures and meaning, for

* :func:`ctjax.kinematics.forward_kinematics` → :func:`forward_kinematics`,
* :func:`ctjax.virtual_work.forward_dynamics` / ``reduced_model_fast`` →
  :func:`forward_dynamics` / :func:`reduced_model_fast`,
* :func:`ctjax.simulation.state_derivative` / ``rk4_step`` → :func:`state_derivative` /
  :func:`rk4_step`,
* :func:`ctjax.inverse_dynamics.inverse_dynamics` → :func:`inverse_dynamics`.

The readable modules stay the reference (the paper's Eq. 30–36 and 40 as written);
``tests/test_fast.py`` checks that this module agrees with them to round-off, values
and gradients.  Conventions are ``shared/MODEL.md``'s.

Why it is fast (what the profile of the reference showed, and what this does instead):

* The reference builds every frame from 4×4 matmul chains and forms ``A = ∂f/∂q`` and
  the body Jacobians by ``vmap``-ed JVPs through them: ~150 tiny ``dot`` ops and ~330
  fusions per evaluation, plus LAPACK ``getrf``/``trsm`` on 18×18 matrices.  Under a
  batch ``vmap`` each tiny ``dot`` becomes a slow batched matmul.  Here every frame is
  written in closed form (products of sines and cosines, no matmuls), vectors are
  tuples of three arrays, and the three legs are one computation along a trailing
  axis of size 3, so XLA sees long chains of element-wise ops that fuse into a few
  loops vectorised over the batch.  The sines and cosines of a configuration are
  computed once and materialised (:func:`_sincos`): XLA:CPU otherwise recomputes them
  in every consumer, one scalar ``libm`` call per element.
* Velocities are handled in twist coordinates (``v, ω`` of P and Q, link-angle rates,
  actuator rates), where the loop-closure Jacobian is explicit: per leg, the tip
  moves with ``v + ω × r`` and turns about its hinge axis.  Projecting each leg's three
  equations on the hinge axis ``z`` and the link axis ``y`` (both orthogonal to the
  link-angle column ``−l x``) removes the link angles, leaving one 6×6 system per half
  (rows: the Plücker lines ``[h, r × h]``, i.e. the constraint wrenches); the link
  rates then follow leg by leg.  ``J_p`` is block-triangular (lower half, then upper),
  so the 18×18 LU becomes two 6×6 solves, unrolled.  They go through the normal
  equations (Cholesky of ``KᵀK``), not a pivoted LU: the pivots' data-dependent row
  swaps were a third of a single call's kernels, and ``K`` (unit lines, its columns
  scaled to unit length) is well conditioned over the workspace (at most 55), so
  ``cond²·ε`` stays near 1e-12.
* ``M̃`` and the bias come from the body velocities along the six columns of ``N``
  (closed-form linear maps of the twist), and one JVP in time of those maps (the
  velocity-product terms ``Ṅ Ẋa``); the 24×24 ``M`` is never formed.  The 6×6 solve
  with ``M̃`` is an unrolled Cholesky factorisation (``M̃`` is symmetric positive
  definite).
* Reverse mode: every small solve has a JVP rule in terms of its own factor
  (``d(K⁻¹b) = K⁻¹(db − dK K⁻¹b)``, ``dM̃ x`` assembled without ``dM̃``), so autodiff
  never linearises a factorisation; the forward dynamics is differentiated through
  the inverse dynamics it solves (``dẌa = M̃⁻¹(dF̄ − dID)``, no derivative of the six
  columns of ``N``); and each RK stage is a ``jax.checkpoint``: the
  backward pass recomputes a stage from its inputs instead of storing some 1500 tiny
  residual arrays per stage (each one a stack-write kernel).
* Forward kinematics is Newton's method exactly as in the reference (the same
  iterates: the Jacobian in Euler coordinates is the twist Jacobian times the
  Euler-rate map, inverted in closed form), solved by the structured elimination.
  Derivatives still come from the implicit function theorem (``jax.custom_jvp``).

Layout: every function is unbatched; ``jax.vmap`` it.  float64 throughout.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ctjax import robot
from ctjax.dynamics import ReducedModel
from ctjax.geometry import _home_configuration as home_configuration
from ctjax.integrators import linear_inputs, rk4
from ctjax.kinematics import _MAX_ITER, ACCEPT_TOL, NEWTON_TOL, KinematicsSolution
from ctjax.params import Params
from ctjax.robot import LEG_ANGLES

__all__ = [
    "forward_kinematics", "forward_dynamics", "reduced_model_fast", "state_derivative",
    "rk4_step", "rk4_law_batch", "inverse_dynamics", "loop_residual", "singularity_measure",
    "passive_constraint_jacobian",
    "forward_kinematics_batch", "forward_dynamics_batch", "rk4_step_batch",
    "inverse_dynamics_batch",
]

# Leg angle cosines / sines (MODEL.md), shaped (3 legs, 1) to broadcast over the batch.
_CG = np.cos(np.array(LEG_ANGLES))[:, None]
_SG = np.sin(np.array(LEG_ANGLES))[:, None]


# ------------------------------------------------------- tuple-vector algebra
# A vector is a tuple (x, y, z) of arrays of one broadcastable shape (e.g. () for a
# body, (3,) for the three legs); a rotation is the tuple of its three columns.
def _add(*vs):
    return tuple(sum(c) for c in zip(*vs, strict=True))


def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _mul(s, v):
    return (s * v[0], s * v[1], s * v[2])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _rot(R, v):
    """``R v`` for R given by its columns."""
    return _add(_mul(v[0], R[0]), _mul(v[1], R[1]), _mul(v[2], R[2]))


def _rot_t(R, v):
    """``Rᵀ v``: the components of world ``v`` in R's axes."""
    return (_dot(R[0], v), _dot(R[1], v), _dot(R[2], v))


def _v3(x):
    return (x[0], x[1], x[2])


def _sincos(*angles):
    """``(cos a, sin a)`` of each angle array, computed once, behind one fusion barrier.

    XLA:CPU fuses a cheap producer into every consumer and recomputes it there, and it
    counts ``sin``/``cos`` as cheap: a batched forward dynamics evaluated 117 sines and 85
    cosines (one scalar ``libm`` call per element, 28 % of its time in ``perf``) for the
    15 of each that it needs.  Materialised once (A/B in one process, batch 2048, one
    core): forward dynamics 12.9 → 9.9 µs per state, RK4 step 96 → 53.5, inverse dynamics
    7.4 → 4.75; single calls unchanged.
    """
    return _barrier(tuple((jnp.cos(a), jnp.sin(a)) for a in angles))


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
    return (x, jnp.broadcast_to(y, (3, 1)), z)


def _residuals(params: Params, g: _Geo):
    """Loop constraints (Eq. 9): ``tip(Ld_i) − A_i`` and ``tip(Lu_i) − C_i`` (V3 over legs)."""
    lo = _sub(_add(g.pP, g.lo.r), _base_points(params))
    up = _sub(_add(g.pP, g.up.r), _add(g.pQ, g.s))
    return lo, up


def _stack18(lo, up):
    """Residual V3s → (18, batch) in MODEL.md order (legs 1–3 lower, then upper)."""
    n = jnp.shape(lo[0])[1:]
    return jnp.concatenate([jnp.stack(lo, 1).reshape((9,) + n), jnp.stack(up, 1).reshape((9,) + n)])


def _loop_residual(params: Params, q: jax.Array) -> jax.Array:
    return _stack18(*_residuals(params, _geometry(params, _cfg(q))))


def loop_residual(params: Params, q: jax.Array) -> jax.Array:
    """The 18 loop-closure constraints ``f(q)`` (m) at ``q`` (24,), closed form; equals
    :func:`ctjax.geometry.constraint_residual` to round-off."""
    return _loop_residual(params, jnp.asarray(q, dtype=jnp.float64)[:, None])[:, 0]


def passive_constraint_jacobian(params: Params, q: jax.Array) -> jax.Array:
    """``J_p = ∂f/∂q_p`` (18, 18) at ``q`` (24,): the first block of
    :func:`ctjax.kinematics.split_jacobian`, by forward mode through the closed-form
    residuals (:func:`loop_residual`, equal to the reference's ``f``)."""
    q = jnp.asarray(q, dtype=jnp.float64)
    return jax.jacfwd(lambda xp: loop_residual(params, jnp.concatenate([xp, q[18:]])))(q[:18])


def singularity_measure(params: Params, q: jax.Array) -> jax.Array:
    """``cond(J_p)`` (2-norm) at ``q`` (24,), as :func:`ctjax.kinematics.singularity_measure`
    (the same matrix, :func:`passive_constraint_jacobian`).  No derivative: a status."""
    params, q = lax.stop_gradient((params, jnp.asarray(q, dtype=jnp.float64)))
    s = jnp.linalg.svd(passive_constraint_jacobian(params, q), compute_uv=False)
    return s[0] / s[-1]


# ---------------------------------------------------------- small dense solves
def _factor_small(K):
    """Factor a small square matrix ``K`` (a list of rows of arrays) for solves with ``K``
    and ``Kᵀ``: ``(K, d, L)`` with ``L Lᵀ = D Kᵀ K D``, ``D = diag(d)`` scaling every column
    of ``K`` to unit length (Cholesky of the equilibrated normal matrix).

    No pivoting, so no data-dependent row swaps: the unrolled LU with partial pivoting
    that this replaces was a masked swap per candidate row, a third of a single call's
    kernels and a quarter of an RK4 step's compile time.  The price is accuracy
    ``cond(K D)²·ε`` instead of ``cond(K)·ε``.  For the constraint wrenches here (unit
    lines: the angular columns are 0.2–0.3 m lever arms), the column scaling takes the
    largest condition number over 4096 random workspace states (``Params.paper()``)
    from 78 / 138 (lower / upper half) to 55 / 33, i.e. about 1e-12 relative; only
    near a singular pose (where every solve is ill-conditioned) does the difference
    show.  Everything stays element-wise over the batch (no LAPACK call).

    ``d`` and ``L`` carry no derivatives: :func:`_solve` and :func:`_solve_t`
    differentiate through ``K`` alone (``d(K⁻¹b) = K⁻¹(db − dK K⁻¹b)``), so autodiff
    never linearises the factorisation (it was a fifth of a gradient's kernels).
    """
    n = len(K)
    Ks = lax.stop_gradient(K)
    G = [[None] * n for _ in range(n)]
    for i in range(n):
        for j in range(i, n):
            G[i][j] = G[j][i] = sum(Ks[r][i] * Ks[r][j] for r in range(n))
    d = [lax.rsqrt(G[i][i]) for i in range(n)]
    return K, d, _cholesky([[d[i] * G[i][j] * d[j] for j in range(n)] for i in range(n)])


def _solve_raw(fac, b):
    K, d, L = fac
    n = len(K)
    y = _cholesky_apply(L, [d[i] * sum(K[r][i] * b[r] for r in range(n)) for i in range(n)])
    return [d[i] * y[i] for i in range(n)]


def _solve_t_raw(fac, b):
    K, d, L = fac
    n = len(K)
    y = _cholesky_apply(L, [d[i] * b[i] for i in range(n)])
    return [sum(K[r][j] * (d[j] * y[j]) for j in range(n)) for r in range(n)]


@partial(jax.custom_jvp, nondiff_argnums=(0,))
def _lin_solve(transpose, fac, b):
    return (_solve_t_raw if transpose else _solve_raw)(fac, b)


@_lin_solve.defjvp
def _lin_solve_jvp(transpose, primals, tangents):
    # d(K⁻¹b) = K⁻¹(db − dK x), d(K⁻ᵀb) = K⁻ᵀ(db − dKᵀ x): the same factor, none linearised
    (fac, b), (dfac, db) = primals, tangents
    raw = _solve_t_raw if transpose else _solve_raw
    x = raw(fac, b)
    n, dK = len(b), dfac[0]
    dKx = [sum((dK[c][r] if transpose else dK[r][c]) * x[c] for c in range(n)) for r in range(n)]
    return x, raw(fac, [db[r] - dKx[r] for r in range(n)])


def _solve(fac, b):
    """Solve ``K x = b`` (b a list of arrays, any broadcastable shapes): ``KᵀK x = Kᵀ b``."""
    return _lin_solve(False, fac, b)


def _solve_t(fac, b):
    """Solve ``Kᵀ x = b``: ``x = K (KᵀK)⁻¹ b``."""
    return _lin_solve(True, fac, b)


def _cholesky(M):
    """Lower Cholesky factor (list of rows) of a small symmetric positive definite M."""
    n = len(M)
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        d = M[j][j] - sum(L[j][k] * L[j][k] for k in range(j))
        L[j][j] = jnp.sqrt(d)
        inv = 1.0 / L[j][j]
        for i in range(j + 1, n):
            L[i][j] = (M[i][j] - sum(L[i][k] * L[j][k] for k in range(j))) * inv
    return L


def _cholesky_apply(L, b):
    """Solve ``L Lᵀ x = b``."""
    n = len(L)
    y = list(b)
    for i in range(n):
        y[i] = (y[i] - sum(L[i][k] * y[k] for k in range(i))) / L[i][i]
    for i in reversed(range(n)):
        y[i] = (y[i] - sum(L[k][i] * y[k] for k in range(i + 1, n))) / L[i][i]
    return y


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


def _expand(v):
    """A body V3 (shape (batch,)) against leg arrays (3, batch): add the leg axis."""
    return tuple(c[None] for c in v)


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
    return _dot(lo.x, _add(k, _expand(vP), _cross(_expand(wP), lo.r))) / params.l_d


def _upper_twist(fac, up: _Leg, k):
    """``v_Q, ω_Q`` with ``k − (v_Q + ω_Q × s)`` along each upper link's angle column ``x``."""
    return _twist(_solve(fac, _project(up, k)))


def _upper_rate(params: Params, up: _Leg, s, k, vQ, wQ):
    """``ȧu``: each upper tip moves by ``−l_u x ȧu`` relative to Q's joint."""
    return _dot(up.x, _sub(k, _add(_expand(vQ), _cross(_expand(wQ), s)))) / params.l_u


def _passive_rates(params: Params, g: _Geo, fac: _Factors, dbeta, db, e_lo, e_up):
    """Passive twist making the loop-closure rate zero: ``C_p u_p = −(C_a Ẋa + e)``.

    ``dbeta, db`` (3,) actuator rates, ``e_lo, e_up`` extra constraint rates (V3 over
    legs: a residual for a Newton step, a parameter tangent, or the velocity-product
    term for accelerations).  Returns ``u = (vQ, wQ, vP, wP, dau, dad, dbeta, db)``.
    """
    # lower half: tip(Ld) − A, unknowns v_P, ω_P, ȧd
    k_lo = _add(_mul(dbeta, _cross(g.ez, g.lo.r)), _mul(db, g.ez), e_lo)
    # barriers after each solve: otherwise XLA recomputes the whole substitution in each of
    # its consumers (the profile: the six columns of N cost half of the forward dynamics)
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

    return (tip(g.lo, dad, params.l_d),
            _sub(tip(g.up, dau, params.l_u), _add(vQ, _cross(wQ, g.s))))


# ---------------------------------------------------------- body kinematics
# The bodies of ctjax.robot.BODIES, by name; every per-body dict below is keyed by these.
_BODIES = tuple(b.name for b in robot.BODIES)
_PER_LEG = {b.name: b.per_leg for b in robot.BODIES}


def _frame_rotations(g: _Geo):
    """Columns of the rotation of every frame of :data:`ctjax.robot.FRAMES`; legs along the
    second to last axis."""
    ey = tuple(jnp.broadcast_to(c, (3,) + jnp.shape(c)) for c in g.RP[1])
    xs = _add(_mul(g.cb, g.ex), _mul(g.sb, ey))     # (L Rz(β)) columns
    ys = _sub(_mul(g.cb, ey), _mul(g.sb, g.ex))
    R_act = (xs, ys, g.ez)
    return {"Q": g.RQ, "P": g.RP, "RA": R_act, "SA": R_act,
            "Lu": (g.up.x, g.up.y, g.up.z), "Ld": (g.lo.x, g.lo.y, g.lo.z)}


def _body_rotations(g: _Geo):
    """Columns of each body's rotation (the rotation of its frame), by body name."""
    R = _frame_rotations(g)
    return {b.name: R[b.frame] for b in robot.BODIES}


def _frame_velocities(params: Params, g: _Geo, b, u):
    """World velocity of the origin and angular velocity ``(v, ω)`` of every frame of
    :data:`ctjax.robot.FRAMES` for the twist ``u``; per-leg frames have a leg axis."""
    vQ, wQ, vP, wP, dau, dad, dbeta, db = u
    xvP, xwP = _expand(vP), _expand(wP)
    w_act = _add(xwP, _mul(dbeta, g.ez))          # RA, SA and the hinges turn with β
    v_SA = _add(xvP, _cross(xwP, _mul(b, g.ez)), _mul(db, g.ez))

    def link(leg, da):  # the hinge rides on the carriage; the link turns about its z
        return (_add(xvP, _cross(w_act, leg.o), _mul(db, g.ez)), _add(w_act, _mul(da, leg.z)))

    return {
        "Q": (vQ, wQ),
        "P": (vP, wP),
        "RA": (_add(xvP, _cross(xwP, _mul(params.r_p, g.ez))), w_act),
        "SA": (v_SA, w_act),
        "Lu": link(g.up, dau),
        "Ld": link(g.lo, dad),
    }


def _all_body_velocities(params: Params, g: _Geo, b, u):
    """World COM velocity and angular velocity of every body for the twist ``u``.

    A dict over ``_BODIES`` of ``(v, ω)`` V3s; the per-leg bodies have a leg axis.
    ``v = v_frame + ω × (R c)`` with ``c`` the COM in the body's frame.
    """
    F = _frame_velocities(params, g, b, u)
    R = _frame_rotations(g)
    out = {}
    for body in robot.BODIES:
        v, w = F[body.frame]
        terms = [_mul(c, R[body.frame][i]) for i, c in enumerate(robot.vector(body.com, params, None))
                 if c is not None]
        if terms:
            v = _add(v, _cross(w, terms[0] if len(terms) == 1 else _add(*terms)))
        out[body.name] = (v, w)
    return out


def _masses_inertias(params: Params):
    """Mass and the symmetric part of the local inertia of each body, by body name.

    Only the symmetric part: so that derivatives with respect to an inertia are
    symmetric (the symmetric part of the reference's, which is all a symmetric inertia
    can see), and the same in every formula (the mass matrix, the bias, inverse
    dynamics), which the forward dynamics' derivative rule relies on.
    """
    def sym(I):
        return 0.5 * (I + jnp.swapaxes(I, -1, -2))

    return {b.name: (getattr(params, b.mass), sym(getattr(params, b.inertia))) for b in robot.BODIES}


def _imul(I, w):
    """Local inertia (3, 3) times a body-frame V3."""
    return tuple(I[i, 0] * w[0] + I[i, 1] * w[1] + I[i, 2] * w[2] for i in range(3))


def _total(x, per_leg):
    """Sum over the leg axis (second to last; the batch is last) of a per-leg body."""
    return jnp.sum(x, axis=-2) if per_leg else x


# ------------------------------------------------------------- the dynamics
class _State(NamedTuple):
    cfg: _Cfg
    geo: _Geo
    fac: _Factors


@jax.custom_batching.custom_vmap
def _all_finite(a):
    return jnp.all(jnp.isfinite(a))


@_all_finite.def_vmap
def _all_finite_vmap(axis_size, in_batched, a):
    # over the whole batch: the predicate stays unbatched, so the barrier's cond stays a
    # cond under a user's vmap (a batched predicate would turn it into a select)
    return jnp.all(jnp.isfinite(a)), False


def _barrier(x, pred_of=None):
    """Materialise ``x`` (a fusion boundary); values and derivatives are ``x``'s.

    XLA:CPU fuses cheap element-wise producers into every consumer and recomputes them
    there: the profile showed the whole passive-rate solve recomputed for each of the
    36 entries of ``M̃``, and compile times near a minute.  ``optimization_barrier`` is
    lowered to control dependencies on CPU and does not stop that; the two branches of
    a ``lax.cond`` on a runtime predicate do (its outputs are buffers).  The predicate
    is "every element of the first leaf is finite", over the whole batch, also under
    ``vmap`` (a custom batching rule; a batched predicate would make the ``cond`` a
    select, which fuses again — the vmapped trajectory optimiser then did not compile
    in 6 min).  The other branch is the identity behind an ``optimization_barrier`` (so
    XLA cannot fold the two branches into one), so one failed row does not spoil the
    others in a batch.  ``pred_of`` (default: the first leaf of ``x``) is the array the
    predicate reads; it must be a primal value where ``x`` is a tangent (in a JVP rule),
    since a ``cond`` whose predicate depends on a tangent cannot be transposed.

    It used to be an element-wise ``where(isfinite(a), a, nan)``, which XLA compiled (and
    JAX differentiated) for every leaf: the identity cut the forward dynamics' kernels
    from 713 to 489 and its gradient's compile by a third.
    """
    pred = _all_finite(lax.stop_gradient(jax.tree.leaves(x)[0] if pred_of is None else pred_of))
    leaves, tree = jax.tree.flatten(x)
    packed, unpack = _pack(leaves)
    # one barrier per array: a joint one would mark every output as varying under shard_map
    out = jax.lax.cond(pred, lambda y: y, lambda y: jax.tree.map(lax.optimization_barrier, y),
                       packed)
    return jax.tree.unflatten(tree, unpack(out))


# The most bytes in one packed array of :func:`_pack` (XLA:CPU's threshold below).
PACK_BYTES = 512


def _pack(leaves):
    """``leaves`` concatenated into a few arrays of at most :data:`PACK_BYTES` each, and the
    function that slices them apart again: ``(packed, unpack)``, ``unpack(packed) == leaves``.

    Two facts of the XLA:CPU runtime (jaxlib 0.10) make this worth it in small batches.  A
    kernel with more than 12 operands runs through a generic launcher that allocates on
    every call (``KernelThunk<-1, -1>``: with ``malloc`` and ``free``, ~40 % of the busy time
    of a one-state forward-dynamics JVP in ``perf``); a barrier's outputs are each a buffer,
    so a kernel reading many of them had dozens of operands.  And a program whose every
    buffer holds at most 512 bytes runs its kernels one after the other in the calling
    thread; one larger buffer makes it schedule them as a dataflow graph (measured: the
    one-state forward dynamics 54 → 136 µs with one extra 560-byte output).  So leaves of
    one dtype, batch size and varying axes (``shard_map``) are packed along their rows up
    to 512 bytes; from a batch of 64 on, one row is larger, and nothing is packed.
    """
    groups = {}
    for i, a in enumerate(leaves):
        t = jax.typeof(a)
        if t.ndim:
            groups.setdefault((t.dtype, t.shape[-1], getattr(t, "vma", None)), []).append(i)
    plan = [None] * len(leaves)  # leaf -> (packed index, row slice or None, shape)
    packed = []
    for i, a in enumerate(leaves):
        if not jax.typeof(a).ndim:
            plan[i] = (len(packed), None, None)
            packed.append(a)
    for (dtype, n, _), idx in groups.items():
        cap = max(1, PACK_BYTES // (n * dtype.itemsize))  # rows per packed array
        start = 0
        while start < len(idx):
            end, rows = start + 1, leaves[idx[start]].size // n
            while end < len(idx) and rows + leaves[idx[end]].size // n <= cap:
                rows += leaves[idx[end]].size // n
                end += 1
            if end - start == 1:
                plan[idx[start]] = (len(packed), None, None)
                packed.append(leaves[idx[start]])
            else:
                off = 0
                for i in idx[start:end]:
                    r = leaves[i].size // n
                    plan[i] = (len(packed), slice(off, off + r), leaves[i].shape)
                    off += r
                packed.append(jnp.concatenate([leaves[i].reshape(-1, n) for i in idx[start:end]]))
            start = end

    def unpack(arrays):
        return [arrays[k] if rows is None else arrays[k][rows].reshape(shape)
                for k, rows, shape in plan]

    return packed, unpack


def _state(params: Params, q: jax.Array) -> _State:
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


def _time_derivatives(params: Params, st: _State, u):
    """Velocity-product terms along the twist ``u``: ``(d/dt C) u`` and ``(d/dt V) u``.

    One JVP of the closed-form linear maps in the configuration, along ``q̇``.
    """

    def maps(cfg):
        g = _geometry(params, cfg)
        return _constraint_rate(params, g, u), _all_body_velocities(params, g, cfg.b, u)

    _, (dC, dV) = jax.jvp(maps, (st.cfg,), (_cfg_dot(st.cfg, u),))
    return dC, dV


def _kinematics(params: Params, st: _State, xad, xadd):
    """Body velocities ``(v, ω)`` and accelerations ``(a, α)`` (world) at ``Ẋa, Ẍa``."""
    u = _barrier(_rates(params, st, xad))
    (dC_lo, dC_up), dV = _barrier(_time_derivatives(params, st, u))
    u_dot = _barrier(_rates(params, st, xadd, dC_lo, dC_up))
    V = _all_body_velocities(params, st.geo, st.cfg.b, u)
    A = _all_body_velocities(params, st.geo, st.cfg.b, u_dot)
    acc = {k: (_add(A[k][0], dV[k][0]), _add(A[k][1], dV[k][1])) for k in _BODIES}
    return u, V, acc


def _wrench_terms(params: Params, st: _State, V, acc):
    """Per body: ``m (a − g)`` (world) and ``I α + ω × I ω`` (body axes), i.e. −(F, T)."""
    R = _body_rotations(st.geo)
    out = {}
    for k, (m, I) in _masses_inertias(params).items():
        (_, w), (a, alpha) = V[k], acc[k]
        f = (m * a[0], m * (a[1] + params.g), m * a[2])
        wb, ab = _rot_t(R[k], w), _rot_t(R[k], alpha)
        t = _add(_imul(I, ab), _cross(wb, _imul(I, wb)))
        out[k] = (f, t)
    return out


def _generalised(params: Params, st: _State, Vs, terms):
    """``Σ_b v_bᵀ f_b + ω_bᵀ t_b`` for body velocities ``Vs`` (one per direction)."""
    R = _body_rotations(st.geo)
    total = 0.0
    for k in _BODIES:
        v, w = Vs[k]
        f, t = terms[k]
        total = total + _total(_dot(v, f) + _dot(_rot_t(R[k], w), t), _PER_LEG[k])
    return total


def _columns(params: Params, st: _State):
    """Body velocities along the six columns of ``N`` (leading axis 6)."""
    return _barrier(jax.vmap(lambda e: _all_body_velocities(
        params, st.geo, st.cfg.b, _rates(params, st, e)))(jnp.eye(6)[:, :, None]))


def _mass_terms(params: Params, st: _State, Vn):
    """What ``M̃`` is made of, per body: ``(m, I, v, ω_b)`` with ``v`` the COM velocities and
    ``ω_b`` the body-frame angular velocities along the six columns of ``N`` (leading axis
    6), and ``I`` the symmetric part of the inertia: ``M̃ = Σ m vᵀv + ω_bᵀ I ω_b``."""
    R = _body_rotations(st.geo)
    out = {}
    for k, (m, I) in _masses_inertias(params).items():
        v, w = Vn[k]
        out[k] = (m, I, v, _rot_t(R[k], w))
    return out


def _mass_matrix(terms):
    """``M̃`` (6, 6, B) from :func:`_mass_terms`: element-wise outer products, legs summed."""
    M = 0.0
    for k, (m, I, v, wb) in terms.items():
        Iw = _imul(I, wb)
        vv = sum(a[:, None] * c[None, :] for a, c in zip(v, v, strict=True))
        ww = sum(a[:, None] * c[None, :] for a, c in zip(wb, Iw, strict=True))
        M = M + _total(m * vv + ww, _PER_LEG[k])
    return M


def _combine(cols, x):
    """``Σ_j x_j cols[j]`` for a V3 ``cols`` with the column axis first; ``x`` 6 arrays (B,)."""
    return tuple(sum(x[j] * c[j] for j in range(6)) for c in cols)


def _mass_tangent_times(terms, dterms, x):
    """``dM̃ x`` (6, B) without forming ``dM̃``: ``M̃ x = Σ m v (v x) + ω_b I (ω_b x)``."""
    out = 0.0
    for k, (m, I, v, wb) in terms.items():
        dm, dI, dv, dwb = dterms[k]
        a, b = _combine(v, x), _combine(wb, x)
        da, db = _combine(dv, x), _combine(dwb, x)
        f_v = _add(_mul(dm, a), _mul(m, da))        # what multiplies v and dv
        f_w = _add(_imul(dI, b), _imul(I, db))
        # the column axis (first) of v, dv, ω_b, dω_b against per-body vectors
        out = out + _total(_dot(v, f_v) + _dot(dv, _mul(m, a)) + _dot(wb, f_w)
                           + _dot(dwb, _imul(I, b)), _PER_LEG[k])
    return out


def _mass_rows(terms):
    M = _mass_matrix(terms)
    return [[M[i, j] for j in range(6)] for i in range(6)]


@jax.custom_jvp
def _mass_solve(terms, rhs):
    """``M̃⁻¹ rhs`` (6 arrays (B,)) by Cholesky; ``terms`` from :func:`_mass_terms`.

    Differentiated as ``M̃⁻¹(d rhs − dM̃ x)`` with ``dM̃ x`` assembled from the tangents of
    the columns' body velocities (:func:`_mass_tangent_times`): autodiff neither
    linearises the factorisation nor transposes the (6, 6, 3, B) outer products (they were
    a tenth of a rollout gradient's kernel time).  A/B in one process: the forward
    dynamics' gradient 17 % faster, a rollout gradient 7 %, compile within noise.  Since
    :func:`_forward_dynamics` has its own rule (``M̃`` enters first derivatives only as
    the primal factor), this rule is exercised by second derivatives (the optimiser's
    exact Hessian).
    """
    return _cholesky_apply(_cholesky(_mass_rows(terms)), rhs)


@_mass_solve.defjvp
def _mass_solve_jvp(primals, tangents):
    (terms, rhs), (dterms, drhs) = primals, tangents
    L = _cholesky(_mass_rows(terms))
    x = _cholesky_apply(L, rhs)
    dMx = _mass_tangent_times(terms, dterms, x)
    return x, _cholesky_apply(L, [drhs[i] - dMx[i] for i in range(6)])


def _reduced(params: Params, st: _State, xad):
    """``(M̃ terms, bias, Vn)`` at state ``st`` and actuator rates ``xad`` (6, B)."""
    _, V, acc = _kinematics(params, st, xad, jnp.zeros((6, 1)))
    Vn = _columns(params, st)
    bias = _generalised(params, st, Vn, _wrench_terms(params, st, V, acc))
    return _mass_terms(params, st, Vn), bias, Vn


def _fd_solve(params: Params, st: _State, xad, efforts):
    """``(M̃ terms, Ẍa)`` with ``Ẍa = M̃⁻¹(F̄ − bias)`` (6 arrays (B,)) at state ``st``."""
    terms, bias, _ = _reduced(params, st, xad)
    return terms, _mass_solve(terms, [efforts[i] - bias[i] for i in range(6)])


@jax.custom_jvp
def _forward_dynamics(params: Params, q, xad, efforts):
    """Batch-last core of :func:`forward_dynamics`: q (24, B), xad, efforts (6, B).

    Differentiated implicitly: ``Ẍa`` solves ``ID(q, Ẋa, Ẍa) = F̄`` (the reduced inverse
    dynamics, :func:`_inverse_dynamics_at`; ``∂ID/∂Ẍa = M̃``), so
    ``dẌa = M̃⁻¹(dF̄ − ∂ID/∂(params, q, Ẋa)·d(params, q, Ẋa))`` at the fixed ``Ẍa``.
    Inverse dynamics needs one passive-rate solve per kinematic level, where
    differentiating ``M̃`` and the bias goes through the six columns of ``N``: the
    forward dynamics' gradient has a sixth fewer kernels and takes 35 % less time, a
    rollout gradient 14 % (A/B in one process, one core).  The rule holds at any ``q``
    (also off the loop-closure manifold): both sides are built from the same
    structured null-space map.
    """
    return jnp.stack(_fd_solve(params, _state(params, q), xad, efforts)[1])


@_forward_dynamics.defjvp
def _forward_dynamics_jvp(primals, tangents):
    params, q, xad, efforts = primals
    dparams, dq, dxad, deff = tangents
    st, dst = jax.jvp(_state, (params, q), (dparams, dq))
    terms, x = _fd_solve(params, st, xad, efforts)
    xs = jnp.stack(x)
    _, dtau = jax.jvp(lambda p_, st_, v_: _inverse_dynamics_at(p_, st_, v_, xs)[0],
                      (params, st, xad), (dparams, dst, dxad))
    return xs, jnp.stack(_mass_solve(terms, [deff[i] - dtau[i] for i in range(6)]))


def _f64(*arrays):
    return tuple(jnp.asarray(a, dtype=jnp.float64) for a in arrays)


def _col(*arrays):
    """Unbatched (n,) arrays → (n, 1): the internal layout has the batch last."""
    return tuple(jnp.asarray(a, dtype=jnp.float64)[:, None] for a in arrays)


def _rows_to_cols(*arrays):
    """Batched (B, n) arrays → (n, B)."""
    return tuple(jnp.asarray(a, dtype=jnp.float64).T for a in arrays)


# Columns per chunk of a large batch.  Every intermediate of the batch-last kernels is one
# (…, B) array, hundreds of them; at B = 4096 they spill out of cache and the evaluation is
# memory-bound.  A ``lax.map`` over chunks of 256 columns keeps them in cache: forward
# dynamics at batch 4096 on one core went from 26 to 13 µs per evaluation (64–512 alike).
CHUNK = 256


def _in_chunks(core, *cols):
    """``core(*cols)`` for batch-last arrays (…, B), evaluated ``CHUNK`` columns at a time.

    Chunk ``i`` holds columns ``i, i + k, i + 2k, …`` (``k`` chunks).  That layout was
    meant to keep the chunk loop local when a batch is sharded contiguously over
    devices, but XLA's sharding propagation does not keep it so (measured: batch 1024
    twice as slow); split a batch over devices with ``shard_map`` instead, as
    ``benchmarks/run.py`` does, so that each device chunks its own rows.  The last
    columns are padded by repeating the final one (a valid state), and cut off again.
    Outputs: any pytree of (…, B) arrays.
    """
    B = cols[0].shape[-1]
    if B < 2 * CHUNK:
        return core(*cols)
    k = -(-B // CHUNK)
    pad = k * CHUNK - B

    def split(a):
        if pad:
            a = jnp.concatenate([a, jnp.repeat(a[..., -1:], pad, axis=-1)], axis=-1)
        return jnp.moveaxis(a.reshape(a.shape[:-1] + (CHUNK, k)), -1, 0)

    def merge(o):
        return jnp.moveaxis(o, 0, -1).reshape(o.shape[1:-1] + (CHUNK * k,))[..., :B]

    out = lax.map(lambda xs: core(*xs), tuple(split(a) for a in cols))
    return jax.tree.map(merge, out)


def reduced_model_fast(params: Params, q: jax.Array, xad: jax.Array) -> ReducedModel:
    """The reduced model (Eq. 34) ``M̃ Ẍa + bias = F̄`` at a closed ``q`` (24,).

    Same meaning as :func:`ctjax.virtual_work.reduced_model_fast`: ``M_tilde`` (6, 6),
    ``bias = S̃Ẋa + G̃`` (6,), ``G_tilde`` (6,), for actuator rates ``xad`` (6,).
    """
    q, xad = _col(q, xad)
    terms, bias, Vn = _reduced(params, _state(params, q), xad)
    M = _mass_matrix(terms)
    # G̃: the effort at rest (a = 0, ω = α = 0): Σ m v · (0, g, 0)
    G = sum(_total(m * params.g * Vn[k][0][1], _PER_LEG[k])
            for k, (m, _) in _masses_inertias(params).items())
    return ReducedModel(M[:, :, 0], bias[:, 0], G[:, 0])


def forward_dynamics(params: Params, q: jax.Array, xad: jax.Array, efforts: jax.Array) -> jax.Array:
    """Actuator accelerations ``Ẍa`` (6,) from a closed ``q`` (24,), ``Ẋa`` (6,) and efforts.

    ``efforts = [T1, T2, T3, F1, F2, F3]`` (N·m, N).  Same as
    :func:`ctjax.virtual_work.forward_dynamics` (Eq. 36), to round-off.  For many
    states use :func:`forward_dynamics_batch` (faster than ``vmap`` of this).
    """
    return _forward_dynamics(params, *_col(q, xad, efforts))[:, 0]


def forward_dynamics_batch(params: Params, q: jax.Array, xad: jax.Array,
                           efforts: jax.Array) -> jax.Array:
    """:func:`forward_dynamics` over rows: ``q`` (B, 24), ``xad``, ``efforts`` (B, 6) → (B, 6).

    Works with the batch as the last (contiguous) axis internally, so every quantity
    is one vector over the batch and XLA vectorises the whole evaluation; batches of
    ``2 * CHUNK`` rows or more run ``CHUNK`` columns at a time (see :data:`CHUNK`).
    """
    return _in_chunks(partial(_forward_dynamics, params), *_rows_to_cols(q, xad, efforts)).T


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


def _newton(half, step, z0):
    """Newton with the reference's stopping rule (``ctjax.kinematics._newton``).

    ``half(z) -> (links, residual V3)`` and ``step(z, links, residual) -> z``.  The loop
    carries the links at the current iterate, so each iteration builds the geometry
    once (it used to be built twice: for the residual test, and again for the step).
    """

    def cond(state):
        # per column (the batch is last): iterate while a finite column is unconverged,
        # so a failed (non-finite) row does not stop the others
        _, _, r, k = state
        r = jnp.stack(r)
        r = r.reshape(-1, r.shape[-1])
        active = (jnp.max(jnp.abs(r), axis=0) > NEWTON_TOL) & jnp.all(jnp.isfinite(r), axis=0)
        return (k < _MAX_ITER) & jnp.any(active)

    def body(state):
        z, g, r, k = state
        z = step(z, g, r)
        return (z, *half(z), k + 1)

    z, _, _, k = jax.lax.while_loop(cond, body, (z0, *half(z0), jnp.array(0)))
    return z, k


def _update(z, v, w, da):
    e = z[3:6]
    return jnp.concatenate([z[0:3] + jnp.stack(v), e + _euler_rates(e, w), z[6:9] + da])


def _fk_solve(params: Params, xa, guess):
    q0 = jnp.concatenate([guess, xa])

    def lo_step(z, lo, r):
        return _update(z, *_solve_lower(params, lo, r))

    z_lo0 = jnp.concatenate([q0[6:12], q0[15:18]])
    z_lo, k_lo = _newton(partial(_newton_lower, params, xa), lo_step, z_lo0)
    q1 = jnp.concatenate([q0[0:6], z_lo[0:6], q0[12:15], z_lo[6:9], xa])

    def up_step(z, up_s, r):
        # residual as the known rate: r − l_u x ȧu − (v_Q + ω_Q × s) = 0 drives r to zero
        return _update(z, *_solve_upper(params, up_s, r))

    z_up0 = jnp.concatenate([q1[0:6], q1[12:15]])
    z_up, k_up = _newton(partial(_newton_upper, params, _cfg(q1)), up_step, z_up0)
    q = jnp.concatenate([z_up[0:6], q1[6:12], z_up[6:9], q1[15:24]])
    return q, jnp.maximum(k_lo, k_up)


@jax.custom_jvp
def _fk_q(params: Params, xa, guess):
    return _fk_solve(params, xa, guess)[0]


def _dq_from_twist(q, u, dxa):
    vQ, wQ, vP, wP, dau, dad, _, _ = u
    return jnp.concatenate([jnp.stack(vQ), _euler_rates((q[3], q[4], q[5]), wQ), jnp.stack(vP),
                            _euler_rates((q[9], q[10], q[11]), wP), dau, dad, dxa])


@_fk_q.defjvp
def _fk_q_jvp(primals, tangents):
    params, xa, guess = primals
    dparams, dxa, _ = tangents  # the guess does not move the solution
    q = _fk_q(params, xa, guess)
    st = _state(params, q)
    # Implicit function theorem: C_p u_p + C_a Ẋa + ∂f/∂params · dparams = 0.
    _, (e_lo, e_up) = jax.jvp(lambda p_: _residuals(p_, _geometry(p_, st.cfg)),
                              (params,), (dparams,))
    u = _passive_rates(params, st.geo, st.fac, dxa[0:3], dxa[3:6], e_lo, e_up)
    return q, _dq_from_twist(q, u, dxa)


def _forward_kinematics(params: Params, xa, guess) -> KinematicsSolution:
    q = _fk_q(params, xa, guess)
    res = jnp.max(jnp.abs(_loop_residual(params, q)), axis=0)
    return KinematicsSolution(q, res, jnp.isfinite(res) & (res < ACCEPT_TOL))


def forward_kinematics(params: Params, xa: jax.Array, guess: jax.Array | None = None
                       ) -> KinematicsSolution:
    """Passive coordinates from the actuators (two Newton solves: lower, then upper half).

    Same signature and meaning as :func:`ctjax.kinematics.forward_kinematics`:
    ``xa`` (6,) ``[beta1..3 (rad), b1..3 (m)]``, ``guess`` (18,) passive coordinates to
    start from (the MODEL.md home pose at the mean ``b`` if omitted).  Returns a
    :class:`~ctjax.kinematics.KinematicsSolution`, differentiable in ``params`` and
    ``xa`` by the implicit function theorem.
    """
    (xa,) = _f64(xa)
    if guess is None:
        guess = home_configuration(params, jnp.mean(xa[3:]), check=False)[:18]
    sol = _forward_kinematics(params, *_col(xa, guess))
    return KinematicsSolution(sol.q[:, 0], sol.residual[0], sol.converged[0])


def forward_kinematics_batch(params: Params, xa: jax.Array, guess: jax.Array
                             ) -> KinematicsSolution:
    """:func:`forward_kinematics` over rows: ``xa`` (B, 6), ``guess`` (B, 18).

    Returns ``q`` (B, 24), ``residual`` (B,), ``converged`` (B,).  The Newton loop runs
    until every row of a chunk (:data:`CHUNK`) has converged (or the iteration limit);
    each row is reported.
    """
    sol = _in_chunks(partial(_forward_kinematics, params), *_rows_to_cols(xa, guess))
    return KinematicsSolution(sol.q.T, sol.residual, sol.converged)


# --------------------------------------------------------------- simulation
def _state_derivative_core(params: Params, x, efforts, xp_guess):
    sol = _forward_kinematics(params, x[:6], _join(xp_guess))
    xadd = _forward_dynamics(params, sol.q, x[6:], efforts)
    return jnp.concatenate([x[6:], xadd]), _split(sol.q[:18]), sol.converged


# The state derivative takes and returns the passive coordinates as two halves (9, B), so
# they travel through an RK step that way.  Reverse mode keeps each stage's warm start for
# the recomputation, stacked over the 4 stages: one (4, 18, 1) array is 576 bytes, two
# (4, 9, 1) ones are 288 each, and XLA:CPU runs a loop body's kernels in sequence only
# while its every buffer holds at most 512 bytes (see _pack); otherwise the whole stage
# body, most of a rollout gradient, runs as a dataflow graph.
def _split(xp):
    return xp[:9], xp[9:]


def _join(xp):
    return jnp.concatenate(xp)


# Reverse mode stores nothing of a stage but its inputs, and recomputes the stage (its
# kinematics solve included) in the backward pass.  Stored, the linearised forward
# dynamics is about 1500 small residual arrays per stage, each written into the
# stage loop's and the rollout's stacks (a dynamic-update-slice kernel apiece: half of
# a rollout gradient's kernels).  Measured on a 100-step rollout (one core, same
# process): gradient 8.2 -> 3.7 ms per step, its compile 117 -> 45 s.  Unaffected:
# plain evaluation (the same kernels) and forward mode (the optimiser's 24-tangent step
# Jacobian, within noise).  (Saving the solved q instead of recomputing the Newton
# solve, or also checkpointing the final projection, was no faster.)
_state_derivative = jax.checkpoint(_state_derivative_core)


def _rk4_cols(params: Params, x, xp_guess, inputs, dt, deps):
    """One RK4 step on columns: ``x`` (12, B), ``xp_guess`` (18, B), ``inputs(c, xs) -> (6, B)``;
    ``deps`` as in :func:`ctjax.integrators.rk4` (``params`` added here)."""
    def project(xa, xp):
        sol = _forward_kinematics(params, xa, _join(xp))
        return sol.q[:18], sol.converged

    return rk4(lambda xs, u, xp: _state_derivative(params, xs, u, xp), project, inputs,
               x, _split(xp_guess), dt, deps=(params, deps))


def _rk4_step(params: Params, x, xp_guess, u0, u1, dt):
    return _rk4_cols(params, x, xp_guess, linear_inputs(u0, u1), dt, (u0, u1))


def state_derivative(params: Params, x: jax.Array, efforts: jax.Array, xp_guess: jax.Array):
    """``ẋ = [Ẋa, Ẍa]`` (12,) (Eq. 36); same as :func:`ctjax.simulation.state_derivative`.

    ``x`` (12,) ``[Xa, Ẋa]``, ``efforts`` (6,), ``xp_guess`` (18,).  Returns
    ``(xdot (12,), xp (18,), converged ())``.
    """
    x, efforts, xp_guess = _col(x, efforts, xp_guess)
    xdot, xp, ok = _state_derivative(params, x, efforts, _split(xp_guess))
    return xdot[:, 0], _join(xp)[:, 0], ok[0]


def rk4_step(params: Params, x: jax.Array, xp_guess: jax.Array, u0: jax.Array, u1: jax.Array,
             dt: float | jax.Array):
    """One RK4 step (efforts linear from ``u0`` to ``u1``), as :func:`ctjax.simulation.rk4_step`.

    Returns ``(x_next (12,), xp_next (18,), converged ())``.  The loop-closure
    projection at ``x_next`` is warm-started from the last stage's passive coordinates
    (closest to ``x_next``); the result is the same root to round-off.
    """
    xn, xp, ok = _rk4_step(params, *_col(x, xp_guess, u0, u1), dt)
    return xn[:, 0], xp[:, 0], ok[0]


def rk4_step_batch(params: Params, x: jax.Array, xp_guess: jax.Array, u0: jax.Array,
                   u1: jax.Array, dt: float | jax.Array):
    """:func:`rk4_step` over rows: ``x`` (B, 12), ``xp_guess`` (B, 18), ``u0, u1`` (B, 6).

    Returns ``(x_next (B, 12), xp_next (B, 18), converged (B,))``.
    """
    xn, xp, ok = _in_chunks(lambda *a: _rk4_step(params, *a, dt),
                            *_rows_to_cols(x, xp_guess, u0, u1))
    return xn.T, xp.T, ok


def rk4_law_batch(params: Params, x: jax.Array, xp_guess: jax.Array,
                  inputs, dt: float | jax.Array, deps=()):
    """One RK4 step of every row under a control law: ``x`` (B, 12), ``xp_guess`` (B, 18),
    ``inputs(c, xs) -> (B, 6)`` the efforts at fraction ``c`` of the step at stage states
    ``xs`` (B, 12) (a table, feedback, per row).  ``deps``: what ``inputs`` reads (as in
    :func:`ctjax.integrators.rk4`).  Returns ``(x_next (B, 12), xp_next (B, 18),
    converged (B,))``, the rows of :func:`rk4_step`; no chunking (see :data:`CHUNK`).
    """
    x, xp_guess = _f64(x, xp_guess)
    xn, xp, ok = _rk4_cols(params, x.T, xp_guess.T, lambda c, xs: inputs(c, xs.T).T, dt, deps)
    return xn.T, xp.T, ok


# --------------------------------------------------------- inverse dynamics
_METHODS = ("lagrange", "virtual-work")


def _check_method(method):
    if method not in _METHODS:
        raise ValueError(f"unknown inverse-dynamics method {method!r}; use one of {_METHODS}")


def inverse_dynamics(params: Params, q: jax.Array, xad: jax.Array, xadd: jax.Array,
                     method: str = "virtual-work") -> tuple[jax.Array, jax.Array]:
    """Efforts ``[T1..3, F1..3]`` (6,) and multipliers ``λ`` (18,) (N), as
    :func:`ctjax.inverse_dynamics.inverse_dynamics`.

    The two reference methods agree to round-off, so the fast path has one
    formulation for both names: Newton–Euler wrenches per body (Eq. 37), their
    generalised forces ``h`` in twist coordinates, ``λ`` from the passive rows
    ``h_p + C_pᵀλ = 0`` by the transposed structured solves (upper half first), and
    ``F̄ = h_a + C_aᵀλ`` (Eq. 30/40).  ``λ`` is coordinate-free (the joint reaction
    forces, MODEL.md sign), so it equals the reference's.
    """
    _check_method(method)
    eff, lam = _inverse_dynamics(params, *_col(q, xad, xadd))
    return eff[:, 0], lam[:, 0]


def inverse_dynamics_batch(params: Params, q: jax.Array, xad: jax.Array, xadd: jax.Array,
                           method: str = "virtual-work") -> tuple[jax.Array, jax.Array]:
    """:func:`inverse_dynamics` over rows: ``q`` (B, 24), ``xad, xadd`` (B, 6).

    Returns ``(efforts (B, 6), lam (B, 18))``.
    """
    _check_method(method)
    eff, lam = _in_chunks(partial(_inverse_dynamics, params), *_rows_to_cols(q, xad, xadd))
    return eff.T, lam.T


def _inverse_dynamics(params: Params, q, xad, xadd):
    return _inverse_dynamics_at(params, _state(params, q), xad, xadd)


def _inverse_dynamics_at(params: Params, st: _State, xad, xadd):
    g = st.geo
    _, V, acc = _kinematics(params, st, xad, xadd)
    terms = _wrench_terms(params, st, V, acc)
    u0 = _rates(params, st, jnp.zeros_like(xad))  # a zero twist with the right structure
    # h = ∂/∂u Σ_b (v_b·f_b + ω_b·t_b): the generalised forces in twist coordinates
    h = jax.grad(lambda u: jnp.sum(_generalised(params, st, _all_body_velocities(
        params, g, st.cfg.b, u), terms)))(u0)
    hQv, hQw, hPv, hPw, h_au, h_ad, h_beta, h_b = h

    def mu_nu(fac, leg, rhs):
        sol = _solve_t(fac, list(rhs[0]) + list(rhs[1]))
        mu, nu = jnp.stack(sol[0::2]), jnp.stack(sol[1::2])  # per leg: along z, along y
        return _add(_mul(mu, leg.z), _mul(nu, leg.y))

    def legsum(v):
        return tuple(jnp.sum(c, axis=-2) for c in v)

    # upper half: Σ λ_up = h_vQ, Σ s × λ_up = h_ωQ, l_u x·λ_up = h_au
    ax = _mul(h_au / params.l_u, g.up.x)
    lam_up = _add(ax, mu_nu(st.fac.up, g.up, (_sub(hQv, legsum(ax)),
                                              _sub(hQw, legsum(_cross(g.s, ax))))))
    # lower half: Σ λ_lo = −h_vP − Σ λ_up, Σ r × λ_lo = −h_ωP − Σ r_u × λ_up, l_d x·λ_lo = h_ad
    axd = _mul(h_ad / params.l_d, g.lo.x)
    f_v = _mul(-1.0, _add(hPv, legsum(lam_up), legsum(axd)))
    f_w = _mul(-1.0, _add(hPw, legsum(_cross(g.up.r, lam_up)), legsum(_cross(g.lo.r, axd))))
    lam_lo = _add(axd, mu_nu(st.fac.lo, g.lo, (f_v, f_w)))
    torque = h_beta + _dot(g.ez, _add(_cross(g.lo.r, lam_lo), _cross(g.up.r, lam_up)))
    force = h_b + _dot(g.ez, _add(lam_lo, lam_up))
    return jnp.concatenate([torque, force]), _stack18(lam_lo, lam_up)
