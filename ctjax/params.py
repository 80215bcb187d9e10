"""Robot parameters: a frozen dataclass that is a JAX pytree.

Names, units and defaults follow ``docs/conventions.md`` (Table 3 of the paper plus the
documented ctjax defaults).  Every field is an array leaf, so ``jax.grad`` with respect
to a mass or a length just works, and ``jax.vmap`` over a batch of parameters (see
:func:`stack_params`) runs a parameter sweep as one call.

Construction validates: a bad value raises :class:`ParamsError` naming the field; a
physically implausible but usable value (an inertia that violates the triangle
inequality of its principal moments) warns with :class:`ParamsWarning`, except the
paper's own ``I_Q``, which violates it and is documented in ``docs/conventions.md``.
Pytrees rebuilt by JAX transformations (tracers, gradients) bypass validation, since a
gradient of a mass may well be negative.
"""

from __future__ import annotations

import dataclasses
import json
import math
import operator
import tomllib
import warnings
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ctjax.runtime import ensure_x64

__all__ = [
    "Params",
    "ParamsError",
    "ParamsWarning",
    "SCALAR_FIELDS",
    "INERTIA_FIELDS",
    "stack_params",
]


class ParamsError(ValueError):
    """A parameter value that cannot describe a robot (names the field)."""


class ParamsWarning(UserWarning):
    """A parameter value that is physically implausible but mathematically usable."""


# name -> (unit, description); the order is the order of the dataclass fields.
SCALAR_FIELDS: dict[str, tuple[str, str]] = {
    "r_Q": ("m", "platform Q radius (centre to spherical joint C_i)"),
    "r_o": ("m", "base radius (centre to spherical joint A_i)"),
    "l_u": ("m", "upper link length"),
    "l_d": ("m", "lower link length"),
    "h_r": ("m", "offset of each link hinge from its rail (either side of P)"),
    "h_s": ("m", "offset of the spherical joints from the base / platform plane"),
    "r_p": ("m", "radius of the revolute actuators on plate BA"),
    "d_CQ": ("m", "platform COM below the platform frame origin"),
    "d_CRA": ("m", "revolute actuator COM along the rail axis"),
    "d_CLu": ("m", "upper link COM distance from its hinge"),
    "d_CLd": ("m", "lower link COM distance from its hinge"),
    "m_Q": ("kg", "platform mass (with its three spherical joints)"),
    "m_BA": ("kg", "actuator plate mass"),
    "m_RA": ("kg", "revolute actuator mass (each of 3)"),
    "m_SA": ("kg", "prismatic carriage mass (each of 3)"),
    "m_u": ("kg", "upper link mass (each of 3)"),
    "m_d": ("kg", "lower link mass (each of 3)"),
    "g": ("m/s^2", "gravity acceleration, acting along -y"),
    "b_min": ("m", "lower stroke limit of the prismatic actuators (planning only)"),
    "b_max": ("m", "upper stroke limit of the prismatic actuators (planning only)"),
    "beta_max": ("rad", "|beta| limit of the revolute actuators (planning only)"),
}
INERTIA_FIELDS: dict[str, str] = {
    "I_Q": "platform Q, about its COM, in H_Q axes",
    "I_BA": "actuator plate BA, about its COM, in H_P axes",
    "I_RA": "revolute actuator RA_i, about its COM, in its own frame",
    "I_SA": "prismatic carriage SA_i, about its COM, in its own frame",
    "I_Lu": "upper link Lu_i, about its COM, in the link frame",
    "I_Ld": "lower link Ld_i, about its COM, in the link frame",
}

_LENGTHS_POSITIVE = ("r_Q", "r_o", "l_u", "l_d", "h_r", "h_s", "r_p")
_OFFSETS = ("d_CQ", "d_CRA", "d_CLu", "d_CLd")  # any finite value (0 allowed)
_MASSES = ("m_Q", "m_BA", "m_RA", "m_SA", "m_u", "m_d")

_PAPER_SCALARS: dict[str, float] = {
    # Table 3 of the paper
    "r_Q": 0.24, "r_o": 0.24, "l_u": 0.33, "l_d": 0.33, "h_r": 0.03, "h_s": 0.03,
    "m_Q": 1.63, "m_BA": 0.09, "m_RA": 0.12, "m_SA": 0.56, "m_u": 0.88, "m_d": 0.88,
    "g": 9.8,
    # ctjax defaults the paper does not give (docs/conventions.md); d_CLu/d_CLd follow l_u/l_d.
    "r_p": 0.10, "d_CRA": 0.0, "d_CQ": 0.01,
    "b_min": 0.28, "b_max": 0.50, "beta_max": 0.6,
}
_PAPER_INERTIA: dict[str, list[list[float]]] = {
    # Eq. 14, 15, 17 of the paper
    "I_Q": [[0.03, 0, 0], [0, 0.06, 0.001], [0, 0.001, 0.03]],
    "I_BA": [[0.001, 0, 0], [0, 0.001, 0], [0, 0, 0.001]],
    "I_RA": [[0.001, 0, 0], [0, 0.001, 0], [0, 0, 0]],
    "I_SA": [[0.005, 0, 0], [0, 0.005, 0], [0, 0, 0]],
    "I_Lu": [[0.01, 0, 0], [0, 0, 0], [0, 0, 0.01]],
    "I_Ld": [[0.01, 0, 0], [0, 0, 0], [0, 0, 0.01]],
}

ALL_FIELDS = tuple(SCALAR_FIELDS) + tuple(INERTIA_FIELDS)


@dataclasses.dataclass(frozen=True, eq=False)
class Params:
    """CT-3RPRS parameters (SI units; see ``SCALAR_FIELDS`` / ``INERTIA_FIELDS``).

    Build the paper's robot with :meth:`Params.paper`, override any subset with
    keyword arguments (``Params.paper(m_Q=2.0)``), or load a JSON/TOML file with
    :meth:`Params.from_file`.  Scalars are float64 arrays of shape ``()``, inertias of
    shape ``(3, 3)``; a batched ``Params`` (leading axis on every leaf) comes from
    :func:`stack_params`.
    """

    r_Q: jax.Array
    r_o: jax.Array
    l_u: jax.Array
    l_d: jax.Array
    h_r: jax.Array
    h_s: jax.Array
    r_p: jax.Array
    d_CQ: jax.Array
    d_CRA: jax.Array
    d_CLu: jax.Array
    d_CLd: jax.Array
    m_Q: jax.Array
    m_BA: jax.Array
    m_RA: jax.Array
    m_SA: jax.Array
    m_u: jax.Array
    m_d: jax.Array
    g: jax.Array
    b_min: jax.Array
    b_max: jax.Array
    beta_max: jax.Array
    I_Q: jax.Array
    I_BA: jax.Array
    I_RA: jax.Array
    I_SA: jax.Array
    I_Lu: jax.Array
    I_Ld: jax.Array

    def __post_init__(self) -> None:
        # Only user construction reaches here: JAX rebuilds pytrees via _unflatten.
        ensure_x64()
        values = {name: getattr(self, name) for name in ALL_FIELDS}
        checked = _validate(values)
        for name, value in checked.items():
            object.__setattr__(self, name, jnp.asarray(value, dtype=jnp.float64))

    # ----------------------------------------------------------------- builders
    @classmethod
    def paper(cls, **overrides: Any) -> Params:
        """The paper's robot (Table 3 + the defaults of docs/conventions.md), with optional overrides.

        ``d_CLu`` and ``d_CLd`` default to half of the (possibly overridden) link
        lengths.  Unknown names raise :class:`ParamsError`.
        """
        unknown = sorted(set(overrides) - set(ALL_FIELDS))
        if unknown:
            raise ParamsError(
                f"unknown parameter name(s) {unknown}; valid names are {list(ALL_FIELDS)}"
            )
        values: dict[str, Any] = dict(_PAPER_SCALARS)
        values.update({k: np.array(v, dtype=float) for k, v in _PAPER_INERTIA.items()})
        values.update(overrides)
        values.setdefault("d_CLu", _half(values["l_u"]))
        values.setdefault("d_CLd", _half(values["l_d"]))
        return cls(**values)

    @classmethod
    def from_file(cls, path: str | Path) -> Params:
        """Load overrides of :meth:`paper` from a ``.json`` or ``.toml`` file.

        The file holds a flat table of any subset of the parameter names; inertias
        are 3×3 nested lists.  Errors name the file and the key at fault.
        """
        path = Path(path)
        if not path.is_file():
            raise ParamsError(f"parameter file {str(path)!r} does not exist")
        text = path.read_text()
        try:
            if path.suffix.lower() == ".toml":
                data = tomllib.loads(text)
            elif path.suffix.lower() == ".json":
                data = json.loads(text)
            else:
                raise ParamsError(
                    f"parameter file {str(path)!r}: unknown format {path.suffix!r} "
                    "(use .json or .toml)"
                )
        except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
            raise ParamsError(f"parameter file {str(path)!r} is not valid: {exc}") from exc
        if not isinstance(data, dict):
            raise ParamsError(f"parameter file {str(path)!r} must hold a table of names")
        try:
            return cls.paper(**data)
        except ParamsError as exc:
            raise ParamsError(f"parameter file {str(path)!r}: {exc}") from exc

    def replace(self, **changes: Any) -> Params:
        """A validated copy with some fields changed."""
        values = {name: getattr(self, name) for name in ALL_FIELDS}
        unknown = sorted(set(changes) - set(ALL_FIELDS))
        if unknown:
            raise ParamsError(f"unknown parameter name(s) {unknown}")
        values.update(changes)
        return Params(**values)

    def to_dict(self) -> dict[str, Any]:
        """Plain Python values (floats, nested lists), e.g. for JSON."""
        return {name: np.asarray(getattr(self, name)).tolist() for name in ALL_FIELDS}

    # ---------------------------------------------------------- derived arrays
    @property
    def gravity(self) -> jax.Array:
        """Gravity vector in world axes, shape (3,), m/s² (y is up)."""
        g = jnp.asarray(self.g)
        return jnp.stack([jnp.zeros_like(g), -g, jnp.zeros_like(g)], axis=-1)


def _half(x: Any) -> Any:
    return np.asarray(x, dtype=float) / 2.0


def _flatten_with_keys(p: Params):
    children = tuple((jax.tree_util.GetAttrKey(n), getattr(p, n)) for n in ALL_FIELDS)
    return children, None


def _unflatten(_aux: None, children) -> Params:
    # Bypass __init__ (and validation): JAX passes tracers, cotangents, None, ...
    obj = object.__new__(Params)
    for name, value in zip(ALL_FIELDS, children, strict=True):
        object.__setattr__(obj, name, value)
    return obj


# One C-level getter for the plain flatten, which every jitted call with a Params runs
# (a generator of 27 getattr calls is about four times slower).
_get_fields = operator.attrgetter(*ALL_FIELDS)

jax.tree_util.register_pytree_with_keys(
    Params, _flatten_with_keys, _unflatten, flatten_func=lambda p: (_get_fields(p), None)
)


class PackedParams(NamedTuple):
    """A ``Params`` as two arrays: what a plain call of a public function passes to its
    compiled program.  A jitted call costs dispatch per array argument, and a ``Params`` is
    27 of them; packed, it is two (:func:`pack`, :func:`unpack`)."""

    scalars: jax.Array   # (..., 21): SCALAR_FIELDS in order
    inertias: jax.Array  # (..., 6, 3, 3): INERTIA_FIELDS in order


def pack(p: Params) -> PackedParams | None:
    """``p`` as a :class:`PackedParams`, kept on ``p`` after the first call; None where
    ``p`` cannot be packed: a leaf that is traced, not a JAX array (mutable, so not to be
    kept), not float64, or batched unlike the others."""
    cached = p.__dict__.get("_packed")
    if cached is not None:
        return cached
    leaves = _get_fields(p)
    if not all(isinstance(x, jax.Array) and not isinstance(x, jax.core.Tracer) and x.dtype == jnp.float64
               for x in leaves):
        return None
    n = len(SCALAR_FIELDS)
    batch = leaves[0].shape
    if any(x.shape != batch for x in leaves[:n]) or any(x.shape != (*batch, 3, 3) for x in leaves[n:]):
        return None
    # on the host: no small XLA programs compiled to stack 27 arrays
    host = [np.asarray(x) for x in leaves]
    packed = PackedParams(jnp.asarray(np.stack(host[:n], axis=-1)), jnp.asarray(np.stack(host[n:], axis=-3)))
    object.__setattr__(p, "_packed", packed)
    return packed


def unpack(packed: PackedParams) -> Params:
    """The ``Params`` that :func:`pack` packed (inside a traced program: 27 slices)."""
    n = len(SCALAR_FIELDS)
    scalars = [packed.scalars[..., i] for i in range(n)]
    inertias = [packed.inertias[..., k, :, :] for k in range(len(INERTIA_FIELDS))]
    return _unflatten(None, scalars + inertias)


def stack_params(params: list[Params]) -> Params:
    """Stack validated ``Params`` along a new leading axis, for ``jax.vmap`` sweeps."""
    if not params:
        raise ParamsError("stack_params needs at least one Params")
    return jax.tree.map(lambda *xs: jnp.stack(xs), *params)


# ---------------------------------------------------------------- validation
def _as_array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    if isinstance(value, bool) or isinstance(value, str):
        raise ParamsError(f"{name} must be a number, got {value!r}")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ParamsError(f"{name} must be numeric, got {value!r}") from exc
    if arr.shape != shape:
        what = "a scalar" if shape == () else f"an array of shape {shape}"
        raise ParamsError(f"{name} must be {what}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ParamsError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def _validate(values: dict[str, Any]) -> dict[str, np.ndarray]:
    for name, value in values.items():
        if isinstance(value, jax.core.Tracer):
            raise ParamsError(
                f"{name} is a traced value: build Params outside jit/vmap and pass it in "
                "(JAX transformations of an existing Params are fine)"
            )
    out: dict[str, np.ndarray] = {}
    for name in SCALAR_FIELDS:
        out[name] = _as_array(name, values[name], ())
    for name in INERTIA_FIELDS:
        out[name] = _as_array(name, values[name], (3, 3))

    for name in _LENGTHS_POSITIVE:
        if out[name] <= 0:
            raise ParamsError(f"{name} must be a positive length in m, got {float(out[name])}")
    for name in _MASSES:
        if out[name] <= 0:
            raise ParamsError(f"{name} must be a positive mass in kg, got {float(out[name])}")
    if out["g"] < 0:
        raise ParamsError(f"g is the magnitude of gravity (along -y), must be >= 0, got {out['g']}")
    if out["b_min"] <= 0 or out["b_max"] <= out["b_min"]:
        raise ParamsError(
            f"actuator stroke must satisfy 0 < b_min < b_max, got b_min = {float(out['b_min'])},"
            f" b_max = {float(out['b_max'])} m"
        )
    if not 0 < out["beta_max"] < math.pi:
        raise ParamsError(f"beta_max must lie in (0, pi) rad, got {float(out['beta_max'])}")
    for link, d in (("l_u", "d_CLu"), ("l_d", "d_CLd")):
        if not 0 <= out[d] <= out[link]:
            warnings.warn(
                f"{d} = {float(out[d])} m puts the link COM outside the link (0..{link} = "
                f"{float(out[link])} m)",
                ParamsWarning,
                stacklevel=4,
            )

    for name in INERTIA_FIELDS:
        I = out[name]
        scale = max(float(np.max(np.abs(I))), 1e-300)
        if np.max(np.abs(I - I.T)) > 1e-12 * scale:
            raise ParamsError(f"{name} must be symmetric, got {I.tolist()}")
        eig = np.linalg.eigvalsh(0.5 * (I + I.T))
        if eig[0] < -1e-12 * scale:
            raise ParamsError(
                f"{name} must be positive semidefinite, its principal moments are {eig.tolist()}"
            )
        # Triangle inequality of principal moments: A + B >= C for a real body.  The paper's own
        # tensor (I_Q) is known to violate it and documented (docs/conventions.md): no warning
        # for it, so that the default robot does not warn on every construction.
        paper_value = np.array_equal(I, np.asarray(_PAPER_INERTIA[name], dtype=float))
        if eig[0] + eig[1] < eig[2] - 1e-12 * scale and not paper_value:
            warnings.warn(
                f"{name} violates the triangle inequality of principal moments "
                f"({eig[0]:.6g} + {eig[1]:.6g} < {eig[2]:.6g} kg m^2): no real body has it; "
                "kept as given (M stays positive definite)",
                ParamsWarning,
                stacklevel=4,
            )

    # Assembly within the stroke: a link must bridge |b - r| for some b in [b_min, b_max].
    b_lo, b_hi = float(out["b_min"]), float(out["b_max"])
    for link, radius, where in (("l_d", "r_o", "base"), ("l_u", "r_Q", "platform")):
        r = float(out[radius])
        gap = 0.0 if b_lo <= r <= b_hi else min(abs(b_lo - r), abs(b_hi - r))
        if float(out[link]) < gap:
            raise ParamsError(
                f"{link} = {float(out[link])} m is too short: the {where} joints at "
                f"{radius} = {r} m are at least {gap:.6g} m from any rail position b in "
                f"[{b_lo}, {b_hi}] m, so the robot cannot assemble anywhere in its stroke"
            )
    return out
