"""Fast-path dynamics: body velocities, the reduced model, forward and inverse dynamics.

``M̃`` and the bias come from the body velocities (one per row of :data:`ctjax.robot.BODIES`)
along the six columns of ``N`` (closed-form linear maps of the twist) and one JVP in time
of those maps (the velocity-product terms ``Ṅ Ẋa``); the 24×24 ``M`` is never formed, and
``M̃`` (symmetric positive definite) is factored by an unrolled Cholesky.  Inverse dynamics
is Newton–Euler per body (Eq. 37) with the multipliers from the transposed structured
solves.  Reverse mode never linearises a factorisation: the small solves have JVP rules in
terms of their own factors, and the forward dynamics is differentiated through the inverse
dynamics it solves.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jax import lax

from ctjax import robot
from ctjax._api import public
from ctjax.dynamics import ReducedModel
from ctjax.fast._algebra import (
    _add,
    _barrier,
    _cholesky,
    _cholesky_apply,
    _col,
    _cross,
    _dot,
    _expand,
    _in_chunks,
    _mul,
    _rot_t,
    _rows_to_cols,
    _solve_t,
    _sub,
)
from ctjax.fast.kinematics import (
    _cfg_dot,
    _constraint_rate,
    _dq_from_twist,
    _Geo,
    _geometry,
    _length,
    _rates,
    _stack18,
    _State,
    _state,
)
from ctjax.params import Params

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
        return 0.5 * (I + jnp.swapaxes(I, 0, 1))  # (3, 3), or (3, 3, B) for per-column params

    return {b.name: (getattr(params, b.mass), sym(getattr(params, b.inertia))) for b in robot.BODIES}


def _imul(I, w):
    """Local inertia (3, 3) times a body-frame V3."""
    return tuple(I[i, 0] * w[0] + I[i, 1] * w[1] + I[i, 2] * w[2] for i in range(3))


def _total(x, per_leg):
    """Sum over the leg axis (second to last; the batch is last) of a per-leg body."""
    return jnp.sum(x, axis=-2) if per_leg else x


def _time_derivatives(params: Params, st: _State, u):
    """Velocity-product terms along the twist ``u``: ``(d/dt C) u`` and ``(d/dt V) u``.

    One JVP of the closed-form linear maps in the configuration, along ``q̇``.
    """

    def maps(cfg):
        g = _geometry(params, cfg)
        return _constraint_rate(params, g, u), _all_body_velocities(params, g, cfg.b, u)

    _, (dC, dV) = jax.jvp(maps, (st.cfg,), (_cfg_dot(st.cfg, u),))
    return dC, dV


def _kinematics(params: Params, st: _State, xad, xadd, u=None):
    """Body velocities ``(v, ω)`` and accelerations ``(a, α)`` (world) at ``Ẋa, Ẍa``;
    ``u`` the twist at ``Ẋa`` where the caller has it (:func:`_twist_along`)."""
    u = _barrier(_rates(params, st, xad)) if u is None else u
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
    """Twists and body velocities along the six columns of ``N`` (leading axis 6)."""
    Un = jax.vmap(lambda e: _rates(params, st, e))(jnp.eye(6)[:, :, None])
    return Un, _barrier(jax.vmap(lambda u: _all_body_velocities(params, st.geo, st.cfg.b, u))(Un))


def _twist_along(Un, xad):
    """The twist ``N Ẋa`` from the columns' twists ``Un`` (leading axis 6), ``xad`` (6, B):
    six multiply-adds per entry instead of two more structured solves."""
    passive = tuple(tuple(sum(xad[j] * c[j] for j in range(6)) for c in part) if isinstance(part, tuple)
                    else sum(xad[j] * part[j] for j in range(6)) for part in Un[:6])
    return _barrier(passive + (xad[0:3], xad[3:6]))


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
    linearises the factorisation nor transposes the (6, 6, 3, B) outer products.  Since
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
    """``(M̃ terms, bias, Vn, u)`` at state ``st`` and actuator rates ``xad`` (6, B); ``u``
    the twist at ``xad``."""
    Un, Vn = _columns(params, st)
    u, V, acc = _kinematics(params, st, xad, jnp.zeros((6, 1)), _twist_along(Un, xad))
    bias = _generalised(params, st, Vn, _wrench_terms(params, st, V, acc))
    return _mass_terms(params, st, Vn), bias, Vn, u


def _fd_solve(params: Params, st: _State, xad, efforts):
    """``(M̃ terms, Ẍa, u)`` with ``Ẍa = M̃⁻¹(F̄ − bias)`` (6 arrays (B,)) at state ``st``,
    ``u`` the twist at ``xad``."""
    terms, bias, _, u = _reduced(params, st, xad)
    return terms, _mass_solve(terms, [efforts[i] - bias[i] for i in range(6)]), u


@jax.custom_jvp
def _forward_dynamics(params: Params, q, xad, efforts):
    """Batch-last core of :func:`forward_dynamics`: q (24, B), xad, efforts (6, B).

    Differentiated implicitly: ``Ẍa`` solves ``ID(q, Ẋa, Ẍa) = F̄`` (the reduced inverse
    dynamics, :func:`_inverse_dynamics_at`; ``∂ID/∂Ẍa = M̃``), so
    ``dẌa = M̃⁻¹(dF̄ − ∂ID/∂(params, q, Ẋa)·d(params, q, Ẋa))`` at the fixed ``Ẍa``.
    Inverse dynamics needs one passive-rate solve per kinematic level, where
    differentiating ``M̃`` and the bias goes through the six columns of ``N``.  The rule
    holds at any ``q``
    (also off the loop-closure manifold): both sides are built from the same
    structured null-space map.
    """
    return jnp.stack(_fd_solve(params, _state(params, q), xad, efforts)[1])


def _fd_tangent(primals, tangents):
    """``(Ẍa, u, dẌa)``: the rule of :func:`_forward_dynamics` and the twist ``u`` at ``Ẋa``."""
    params, q, xad, efforts = primals
    dparams, dq, dxad, deff = tangents
    st, dst = jax.jvp(_state, (params, q), (dparams, dq))
    terms, x, u = _fd_solve(params, st, xad, efforts)
    xs = jnp.stack(x)
    _, dtau = jax.jvp(lambda p_, st_, v_: _inverse_dynamics_at(p_, st_, v_, xs)[0],
                      (params, st, xad), (dparams, dst, dxad))
    return xs, u, jnp.stack(_mass_solve(terms, [deff[i] - dtau[i] for i in range(6)]))


@_forward_dynamics.defjvp
def _forward_dynamics_jvp(primals, tangents):
    xs, _, dxs = _fd_tangent(primals, tangents)
    return xs, dxs


def _forward_dynamics_jacobian(params: Params, q, xad, efforts):
    """:func:`_forward_dynamics_rates` and the Jacobian ``∂Ẍa/∂(Xa, Ẋa, F̄)`` (6, 18, B) along
    the loop-closure manifold, at a closed ``q`` (24, B).

    The rule of :func:`_forward_dynamics`, ``dẌa = M̃⁻¹(dF̄ − dID)``, for 18 unit directions
    at once: an actuator position moves ``q`` by the passive rates at a unit actuator rate
    (the implicit-function tangent of forward kinematics, no Newton solve), an actuator rate
    only ``Ẋa``; both go through the inverse dynamics' tangent as one batch of 12.  An effort
    enters linearly, its column is ``M̃⁻¹ e_j`` with no tangent at all.  All 18 right-hand
    sides share one solve with ``M̃``'s factor.  The variational equations of
    :func:`ctjax.integrators.rk4_steps_jacobian` chain these.
    """
    st = _state(params, q)
    terms, x, u = _fd_solve(params, st, xad, efforts)
    xs = jnp.stack(x)
    eye = jnp.eye(6, dtype=xad.dtype)

    def unit(e):
        return jnp.broadcast_to(e[:, None], xad.shape)

    def id_at(st_, v_):
        return _inverse_dynamics_at(params, st_, v_, xs)[0]

    def along(e):  # e (12,): a direction of (Xa, Ẋa)
        dq = _dq_from_twist(q, _rates(params, st, unit(e[:6])), unit(e[:6]))
        _, dst = jax.jvp(lambda q_: _state(params, q_), (q,), (dq,))
        return jax.jvp(id_at, (st, xad), (dst, unit(e[6:])))[1]

    dtau = jax.vmap(along)(jnp.eye(12, dtype=xad.dtype))  # (12, 6, B)
    rhs = [jnp.concatenate([-dtau[:, i], jnp.broadcast_to(eye[i][:, None], (6,) + xad.shape[1:])])
           for i in range(6)]
    J = jnp.stack(_mass_solve(terms, rhs))
    return xs, lax.stop_gradient(_dq_from_twist(q, u, xad)[:18]), J


@jax.custom_jvp
def _forward_dynamics_rates(params: Params, q, xad, efforts):
    """:func:`_forward_dynamics` and the passive coordinates' rates ``q̇_p`` (18, B) at
    ``Ẋa``, which carry no derivative (a warm start for the next kinematics solve)."""
    st = _state(params, q)
    _, x, u = _fd_solve(params, st, xad, efforts)
    return jnp.stack(x), lax.stop_gradient(_dq_from_twist(q, u, xad)[:18])


@_forward_dynamics_rates.defjvp
def _forward_dynamics_rates_jvp(primals, tangents):
    xs, u, dxs = _fd_tangent(primals, tangents)
    qp_dot = lax.stop_gradient(_dq_from_twist(primals[1], u, primals[2])[:18])
    return (xs, qp_dot), (dxs, jnp.zeros_like(qp_dot))


@public(shapes={"q": (24,), "xad": (6,)})
def reduced_model(params: Params, q: jax.Array, xad: jax.Array) -> ReducedModel:
    """The reduced model (Eq. 34) ``M̃ Ẍa + bias = F̄`` at a closed ``q`` (24,).

    Same meaning as :func:`ctjax.dynamics.reduced_model` (and
    :func:`ctjax.virtual_work.reduced_model_virtual_work`): ``M_tilde`` (6, 6),
    ``bias = S̃Ẋa + G̃`` (6,), ``G_tilde`` (6,), for actuator rates ``xad`` (6,).
    """
    q, xad = _col(q, xad)
    terms, bias, Vn, _ = _reduced(params, _state(params, q), xad)
    M = _mass_matrix(terms)
    # G̃: the effort at rest (a = 0, ω = α = 0): Σ m v · (0, g, 0)
    G = sum(_total(m * params.g * Vn[k][0][1], _PER_LEG[k])
            for k, (m, _) in _masses_inertias(params).items())
    return ReducedModel(M[:, :, 0], bias[:, 0], G[:, 0])


# The former name, kept as an alias for one release (CHANGELOG).
reduced_model_fast = reduced_model


@public(shapes={"q": (24,), "xad": (6,), "efforts": (6,)})
def forward_dynamics(params: Params, q: jax.Array, xad: jax.Array, efforts: jax.Array) -> jax.Array:
    """Actuator accelerations ``Ẍa`` (6,) from a closed ``q`` (24,), ``Ẋa`` (6,) and efforts.

    ``efforts = [T1, T2, T3, F1, F2, F3]`` (N·m, N).  Same as
    :func:`ctjax.virtual_work.forward_dynamics` (Eq. 36), to round-off.  For many
    states use :func:`forward_dynamics_batch` (faster than ``vmap`` of this).
    """
    return _forward_dynamics(params, *_col(q, xad, efforts))[:, 0]


@public(shapes={"q": (None, 24), "xad": (None, 6), "efforts": (None, 6)})
def forward_dynamics_batch(params: Params, q: jax.Array, xad: jax.Array,
                           efforts: jax.Array) -> jax.Array:
    """:func:`forward_dynamics` over rows: ``q`` (B, 24), ``xad``, ``efforts`` (B, 6) → (B, 6).

    Works with the batch as the last (contiguous) axis internally, so every quantity
    is one vector over the batch and XLA vectorises the whole evaluation; batches of
    ``2 * CHUNK`` rows or more run ``CHUNK`` columns at a time (see :data:`CHUNK`).
    """
    return _in_chunks(partial(_forward_dynamics, params), *_rows_to_cols(q, xad, efforts)).T


# --------------------------------------------------------- inverse dynamics
_METHODS = ("lagrange", "virtual-work")


def _check_method(method):
    if method not in _METHODS:
        raise ValueError(f"unknown inverse-dynamics method {method!r}; use one of {_METHODS}")


@public(shapes={"q": (24,), "xad": (6,), "xadd": (6,)}, static_argnames=('method',))
def inverse_dynamics(params: Params, q: jax.Array, xad: jax.Array, xadd: jax.Array,
                     method: str = "virtual-work") -> tuple[jax.Array, jax.Array]:
    """Efforts ``[T1..3, F1..3]`` (6,) and multipliers ``λ`` (18,) (N), as
    :func:`ctjax.inverse_dynamics.inverse_dynamics`.

    The two reference methods agree to round-off, so the fast path has one
    formulation for both names: Newton–Euler wrenches per body (Eq. 37), their
    generalised forces ``h`` in twist coordinates, ``λ`` from the passive rows
    ``h_p + C_pᵀλ = 0`` by the transposed structured solves (upper half first), and
    ``F̄ = h_a + C_aᵀλ`` (Eq. 30/40).  ``λ`` is coordinate-free (the joint reaction
    forces, docs/conventions.md sign), so it equals the reference's.
    """
    _check_method(method)
    eff, lam = _inverse_dynamics(params, *_col(q, xad, xadd))
    return eff[:, 0], lam[:, 0]


@public(shapes={"q": (None, 24), "xad": (None, 6), "xadd": (None, 6)}, static_argnames=('method',))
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
    ax = _mul(h_au / _length(params, "Lu"), g.up.x)
    lam_up = _add(ax, mu_nu(st.fac.up, g.up, (_sub(hQv, legsum(ax)),
                                              _sub(hQw, legsum(_cross(g.s, ax))))))
    # lower half: Σ λ_lo = −h_vP − Σ λ_up, Σ r × λ_lo = −h_ωP − Σ r_u × λ_up, l_d x·λ_lo = h_ad
    axd = _mul(h_ad / _length(params, "Ld"), g.lo.x)
    f_v = _mul(-1.0, _add(hPv, legsum(lam_up), legsum(axd)))
    f_w = _mul(-1.0, _add(hPw, legsum(_cross(g.up.r, lam_up)), legsum(_cross(g.lo.r, axd))))
    lam_lo = _add(axd, mu_nu(st.fac.lo, g.lo, (f_v, f_w)))
    torque = h_beta + _dot(g.ez, _add(_cross(g.lo.r, lam_lo), _cross(g.up.r, lam_up)))
    force = h_b + _dot(g.ez, _add(lam_lo, lam_up))
    return jnp.concatenate([torque, force]), _stack18(lam_lo, lam_up)
