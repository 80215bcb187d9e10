"""The sweep specification: a TOML file, parsed and checked before any work starts.

Every error names the file and the key at fault (:class:`SpecError`).  Paths in the file
are relative to the file's folder.  The keys (``docs/sweeps.md`` has the reference)::

    n = 1000            # trajectories
    seed = 7            # sampling seed (integer >= 0)
    dt = 0.001          # RK4 step, s
    horizon = 1.0       # s, a whole number of steps
    save_every = 10     # stride of the saved steps (default 1)
    chunk = 256         # trajectories per chunk: one compiled call, one unit of the store
    save_passive = false  # also keep the 18 passive coordinates at the saved steps
    dynamics = "fast"   # or "reference"

    [params]            # overrides of the paper's robot, or file = "robot.toml" (and overrides)
    [initial]           # nominal initial state, keys beta1..b3, dbeta1..db3
    [sample]            # grid = true: the cartesian product of every `values` list
    [sample.params.m_Q]       # uniform = [lo, hi] | normal = [mean, sd] | values = [...]
    [sample.initial.beta1]    # a deviation added to the nominal initial state
    [motion]            # efforts = "E.csv", desired = "X.csv", omega/zeta or kp/kd, feedback
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import tomllib
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ctjax import ACTIVE_NAMES, Params, ParamsError, ParamsWarning
from ctjax.io import InputError, read_table
from ctjax.robot import EFFORT_NAMES

__all__ = ["SpecError", "Distribution", "SweepSpec", "load_spec", "EFFORT_NAMES", "STATE_NAMES",
           "DESIRED_COLUMNS", "DISTRIBUTIONS"]

RATE_NAMES = tuple("d" + n for n in ACTIVE_NAMES)
STATE_NAMES = (*ACTIVE_NAMES, *RATE_NAMES)
DESIRED_COLUMNS = ("t", *ACTIVE_NAMES, *RATE_NAMES)
DISTRIBUTIONS = ("uniform", "normal", "values")
HOME_B = 0.35  # m: the home pose of docs/conventions.md, at rest

_TOP_KEYS = {"n", "seed", "dt", "horizon", "save_every", "chunk", "save_passive", "dynamics",
             "params", "initial", "sample", "motion"}
_MOTION_KEYS = {"efforts", "desired", "feedback", "omega", "zeta", "kp", "kd"}
_DEFAULT_OMEGA, _DEFAULT_ZETA = 30.0, 1.0  # rad/s, 1: the paper pipeline's PD loop


class SpecError(InputError):
    """A sweep specification that cannot run; the message names the file and the key."""


@dataclass(frozen=True)
class Distribution:
    """One sampled input: ``kind`` ``"params"`` or ``"initial"``, the parameter or state
    ``name``, the distribution ``dist`` (:data:`DISTRIBUTIONS`) and its ``args``
    (``(lo, hi)``, ``(mean, sd)`` or the values)."""

    kind: str
    name: str
    dist: str
    args: tuple[float, ...]

    @property
    def key(self) -> str:
        return f"sample.{self.kind}.{self.name}"

    @property
    def variable(self) -> str:
        """Its name in the store: the parameter's name, or ``initial_<state name>``."""
        return self.name if self.kind == "params" else f"initial_{self.name}"


@dataclass(frozen=True, eq=False)
class SweepSpec:
    """A checked sweep specification (:func:`load_spec`).

    ``raw``: the parsed TOML (what the store records and a resume compares);
    ``inputs``: sha256 of every file the spec reads, by its key; ``n_steps``: RK4 steps
    (``horizon / dt``); ``n_chunks``: chunks of ``chunk`` trajectories (the last padded);
    ``params``: the nominal robot; ``overrides``: the parameter values set by the spec
    (file and table), for the ``d_CLu = l_u / 2`` default when ``l_u`` is sampled;
    ``efforts``: ``(t (K,), u (K, 6))``, s and N m / N; ``desired``: ``(t (K,), Xa (K, 6),
    Ẋa (K, 6))`` or None; ``x0``: nominal initial state (12,); ``gains``: ``(Kp, Kd)``
    (6,) each or None (open loop); ``grid_shape``: lengths of the ``values`` lists under
    ``grid = true`` (empty otherwise).
    """

    path: Path
    raw: dict
    inputs: dict
    n: int
    seed: int
    dt: float
    horizon: float
    n_steps: int
    save_every: int
    chunk: int
    save_passive: bool
    dynamics: str
    params: Params
    overrides: dict
    samples: tuple[Distribution, ...]
    grid: bool
    grid_shape: tuple[int, ...]
    efforts: tuple[np.ndarray, np.ndarray]
    desired: tuple[np.ndarray, np.ndarray, np.ndarray] | None
    feedback: bool
    omega: float | None
    zeta: float | None
    kp: np.ndarray | None
    kd: np.ndarray | None
    x0: np.ndarray

    @property
    def n_chunks(self) -> int:
        return -(-self.n // self.chunk)

    @property
    def t0(self) -> float:
        return float(self.efforts[0][0])

    @property
    def saved_steps(self) -> np.ndarray:
        """Step indices kept in the store: ``0, save_every, 2 save_every, ... <= n_steps``."""
        return np.arange(0, self.n_steps + 1, self.save_every)

    def chunk_rows(self, k: int) -> tuple[int, int]:
        """Trajectory rows ``[lo, hi)`` of chunk ``k``."""
        return k * self.chunk, min((k + 1) * self.chunk, self.n)

    def fingerprint(self) -> str:
        """What a resume must match: the parsed spec and the digests of its input files."""
        return json.dumps({"spec": self.raw, "inputs": self.inputs}, sort_keys=True)


# ------------------------------------------------------------------------ parsing
def load_spec(path: str | Path, params_file: str | Path | None = None) -> SweepSpec:
    """Read and check a sweep specification (module docstring); raises :class:`SpecError`.

    ``params_file`` (the command's ``--params``) is the robot file, as ``[params] file = ...``
    in the spec would be (the spec's other ``[params]`` keys override it); a spec that names
    a file of its own as well is refused.

    Builds the nominal :class:`ctjax.Params` (which starts JAX: in a multi-process run,
    call :func:`ctjax.sweep.initialize_distributed` first).  Sampled parameters are
    checked at the extremes of all their draws, the other parameters at their nominal
    values, so that no trajectory meets an impossible robot mid-sweep.
    """
    path = Path(path)
    if not path.is_file():
        raise SpecError(f"{path}: no such file")
    try:
        raw = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise SpecError(f"{path}: not valid TOML: {exc}") from None
    r = _Reader(path)
    if params_file is not None:
        table = raw.get("params", {})
        if isinstance(table, dict) and "file" in table:
            r.fail("params.file", "names a robot file and so does --params: give it once")
        raw["params"] = {**(table if isinstance(table, dict) else {}), "file": str(Path(params_file).resolve())}
    r.keys(raw, _TOP_KEYS, "")
    n = r.integer(raw, "n", lo=1)
    seed = r.integer(raw, "seed", lo=0)
    dt = r.number(raw, "dt", positive=True)
    horizon = r.number(raw, "horizon", positive=True)
    n_steps = int(round(horizon / dt))
    if n_steps < 1 or abs(n_steps * dt - horizon) > 1e-9 * max(horizon, dt):
        r.fail("horizon", f"{horizon} s is not a whole number of steps of dt = {dt} s")
    save_every = r.integer(raw, "save_every", lo=1, default=1)
    if save_every > n_steps:
        r.fail("save_every", f"{save_every} is more than the {n_steps} steps of the horizon")
    chunk = min(r.integer(raw, "chunk", lo=1, default=256), n)
    save_passive = r.boolean(raw, "save_passive", default=False)
    dynamics = raw.get("dynamics", "fast")
    if dynamics not in ("fast", "reference"):
        r.fail("dynamics", f"{dynamics!r} is not one of 'fast', 'reference'")

    files: dict[str, Path] = {}
    overrides, where = _params_overrides(r, raw.get("params", {}), files)
    params = _nominal_params(r, overrides, where)
    motion = r.table(raw, "motion", required=True)
    r.keys(motion, _MOTION_KEYS, "motion")
    efforts, desired = _motion_tables(r, motion, files)
    feedback, omega, zeta, kp, kd = _feedback(r, motion, desired is not None)
    x0 = _initial(r, raw.get("initial", {}), desired, float(efforts[0][0]))
    samples, grid, grid_shape = _samples(r, raw.get("sample", {}), n, params)
    _check_draws(r, samples, grid, grid_shape, n, chunk, seed, overrides)
    inputs = {key: hashlib.sha256(p.read_bytes()).hexdigest() for key, p in files.items()}
    return SweepSpec(path=path, raw=raw, inputs=inputs, n=n, seed=seed, dt=dt, horizon=horizon,
                     n_steps=n_steps, save_every=save_every, chunk=chunk, save_passive=save_passive,
                     dynamics=dynamics, params=params, overrides=overrides, samples=samples, grid=grid,
                     grid_shape=grid_shape, efforts=efforts, desired=desired, feedback=feedback,
                     omega=omega, zeta=zeta, kp=kp, kd=kd, x0=x0)


class _Reader:
    """Typed reads from the parsed TOML, each failure naming the file and the dotted key."""

    def __init__(self, path: Path):
        self.path = path

    def fail(self, key: str, msg: str):
        raise SpecError(f"{self.path}: key {key!r}: {msg}")

    def keys(self, table: dict, allowed: set[str], where: str) -> None:
        unknown = sorted(set(table) - allowed)
        if unknown:
            name = f"{where}.{unknown[0]}" if where else unknown[0]
            self.fail(name, f"unknown key; valid keys{' of [' + where + ']' if where else ''} are "
                      f"{sorted(allowed)}")

    def table(self, raw: dict, key: str, *, required: bool = False, where: str = "") -> dict:
        full = f"{where}.{key}" if where else key
        if key not in raw:
            if required:
                raise SpecError(f"{self.path}: missing table [{full}]")
            return {}
        if not isinstance(raw[key], dict):
            self.fail(full, f"must be a table, got {raw[key]!r}")
        return raw[key]

    def number(self, raw: dict, key: str, *, where: str = "", positive: bool = False,
               default: float | None = None, nonnegative: bool = False) -> float:
        full = f"{where}.{key}" if where else key
        if key not in raw:
            if default is None:
                raise SpecError(f"{self.path}: missing key {full!r}")
            return default
        v = raw[key]
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            self.fail(full, f"{v!r} is not a finite number")
        if positive and not v > 0:
            self.fail(full, f"must be positive, got {v}")
        if nonnegative and v < 0:
            self.fail(full, f"must be >= 0, got {v}")
        return float(v)

    def integer(self, raw: dict, key: str, *, lo: int, default: int | None = None) -> int:
        if key not in raw:
            if default is None:
                raise SpecError(f"{self.path}: missing key {key!r}")
            return default
        v = raw[key]
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(key, f"{v!r} is not an integer")
        if v < lo:
            self.fail(key, f"must be at least {lo}, got {v}")
        return int(v)

    def boolean(self, raw: dict, key: str, *, default: bool, where: str = "") -> bool:
        v = raw.get(key, default)
        if not isinstance(v, bool):
            self.fail(f"{where}.{key}" if where else key, f"{v!r} is not true or false")
        return v

    def numbers(self, v: Any, key: str, length: int | None = None) -> tuple[float, ...]:
        if not isinstance(v, list) or not v:
            self.fail(key, f"must be a non-empty list of numbers, got {v!r}")
        for x in v:
            if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
                self.fail(key, f"{x!r} is not a finite number")
        if length is not None and len(v) != length:
            self.fail(key, f"needs {length} numbers, got {len(v)}")
        return tuple(float(x) for x in v)

    def file(self, raw: dict, key: str, where: str, files: dict) -> Path | None:
        full = f"{where}.{key}"
        if key not in raw:
            return None
        v = raw[key]
        if not isinstance(v, str) or not v:
            self.fail(full, f"must be a file name (a string), got {v!r}")
        p = Path(v) if Path(v).is_absolute() else self.path.parent / v
        if not p.is_file():
            self.fail(full, f"{p}: no such file")
        files[full] = p
        return p


def _params_overrides(r: _Reader, table: Any, files: dict) -> tuple[dict, dict]:
    """The parameter overrides (file first, then the table), and the key that set each one."""
    if not isinstance(table, dict):
        r.fail("params", f"must be a table, got {table!r}")
    values: dict[str, Any] = {}
    where: dict[str, str] = {}
    p = r.file(table, "file", "params", files)
    if p is not None:
        try:
            text = p.read_text()
            data = tomllib.loads(text) if p.suffix.lower() == ".toml" else json.loads(text)
        except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
            r.fail("params.file", f"{p} is not valid {p.suffix.lstrip('.').upper() or 'JSON'}: {exc}")
        if not isinstance(data, dict):
            r.fail("params.file", f"{p} must hold a table of parameter names")
        values.update(data)
        where.update({k: f"params.file ({p.name}: {k})" for k in data})
    values.update({k: v for k, v in table.items() if k != "file"})
    where.update({k: f"params.{k}" for k in table if k != "file"})
    return values, where


def _nominal_params(r: _Reader, overrides: dict, where: dict) -> Params:
    from ctjax.sweep.sampling import param_leaves

    known = param_leaves(Params.paper())[0]
    for k in overrides:
        if k not in known:
            r.fail(where[k], f"unknown parameter; valid names are {list(known)}")
    try:
        return Params.paper(**overrides)
    except ParamsError as exc:
        # The message starts with the parameter at fault (or names it first).
        named = sorted((m.start(), k) for k in overrides
                       if (m := re.search(rf"(?<![\w.]){re.escape(k)}(?![\w])", str(exc))))
        key = where[named[0][1]] if named else "params"
        raise SpecError(f"{r.path}: key {key!r}: {exc}") from None


def _motion_tables(r: _Reader, motion: dict, files: dict):
    p = r.file(motion, "efforts", "motion", files)
    if p is None:
        raise SpecError(f"{r.path}: missing key 'motion.efforts' (a CSV with columns t, "
                        f"{', '.join(EFFORT_NAMES)})")
    table = _read(r, "motion.efforts", p, ("t", *EFFORT_NAMES))
    if len(table["t"]) < 2:
        r.fail("motion.efforts", f"{p}: needs at least two rows (a start and an end time)")
    efforts = (table["t"], np.column_stack([table[c] for c in EFFORT_NAMES]))
    desired = None
    q = r.file(motion, "desired", "motion", files)
    if q is not None:
        d = _read(r, "motion.desired", q, DESIRED_COLUMNS)
        if len(d["t"]) < 2:
            r.fail("motion.desired", f"{q}: needs at least two rows")
        desired = (d["t"], np.column_stack([d[c] for c in ACTIVE_NAMES]),
                   np.column_stack([d[c] for c in RATE_NAMES]))
    return efforts, desired


def _read(r: _Reader, key: str, path: Path, columns) -> dict:
    try:
        return read_table(path, columns)
    except InputError as exc:
        raise SpecError(f"{r.path}: key {key!r}: {exc}") from None


def _feedback(r: _Reader, motion: dict, has_desired: bool):
    gains_keys = [k for k in ("omega", "zeta", "kp", "kd") if k in motion]
    feedback = r.boolean(motion, "feedback", default=has_desired, where="motion")
    if feedback and not has_desired:
        r.fail("motion.feedback", "PD feedback tracks motion.desired, which is not given")
    if not feedback:
        if gains_keys:
            r.fail(f"motion.{gains_keys[0]}", "gains need PD feedback (motion.desired given and "
                   "motion.feedback not false)")
        return False, None, None, None, None
    explicit = [k for k in ("kp", "kd") if k in motion]
    if explicit:
        if len(explicit) == 1:
            r.fail(f"motion.{explicit[0]}", "give both motion.kp and motion.kd")
        if "omega" in motion or "zeta" in motion:
            r.fail("motion.omega" if "omega" in motion else "motion.zeta",
                   "give the gains either as motion.kp, motion.kd or by motion.omega, motion.zeta")
        kp = np.array(r.numbers(motion["kp"], "motion.kp", 6))
        kd = np.array(r.numbers(motion["kd"], "motion.kd", 6))
        return True, None, None, kp, kd
    omega = r.number(motion, "omega", where="motion", positive=True, default=_DEFAULT_OMEGA)
    zeta = r.number(motion, "zeta", where="motion", nonnegative=True, default=_DEFAULT_ZETA)
    return True, omega, zeta, None, None


def _initial(r: _Reader, table: Any, desired, t0: float) -> np.ndarray:
    """Nominal initial state: ``[initial]`` over the desired path's state at ``t0`` (when
    given) over rest at home."""
    if not isinstance(table, dict):
        r.fail("initial", f"must be a table, got {table!r}")
    r.keys(table, set(STATE_NAMES), "initial")
    if desired is not None:
        t, xa, xad = desired
        x0 = np.array([np.interp(t0, t, c) for c in np.concatenate([xa, xad], 1).T])
    else:
        x0 = np.concatenate([np.zeros(3), np.full(3, HOME_B), np.zeros(6)])
    for i, name in enumerate(STATE_NAMES):
        if name in table:
            x0[i] = r.number(table, name, where="initial")
    return x0


def _samples(r: _Reader, table: Any, n: int, params: Params):
    if not isinstance(table, dict):
        r.fail("sample", f"must be a table, got {table!r}")
    r.keys(table, {"grid", "params", "initial"}, "sample")
    grid = r.boolean(table, "grid", default=False, where="sample")
    out: list[Distribution] = []
    from ctjax.sweep.sampling import param_leaves

    scalars = {name for name, leaf in param_leaves(params)[0].items() if np.ndim(leaf) == 0}
    allowed = {"params": scalars, "initial": set(STATE_NAMES)}
    for kind in ("params", "initial"):
        sub = r.table(table, kind, where="sample")
        for name, dist in sub.items():
            key = f"sample.{kind}.{name}"
            if name not in allowed[kind]:
                what = ("a scalar parameter" if kind == "params" else "an actuator state")
                r.fail(key, f"{name!r} is not {what}; choose from {sorted(allowed[kind])}")
            if not isinstance(dist, dict):
                r.fail(key, f"must be a table with one of {list(DISTRIBUTIONS)}, got {dist!r}")
            given = [k for k in dist if k in DISTRIBUTIONS]
            r.keys(dist, set(DISTRIBUTIONS), key)
            if len(given) != 1:
                r.fail(key, f"needs exactly one of {list(DISTRIBUTIONS)}, got {given or 'none'}")
            d = given[0]
            args = r.numbers(dist[d], f"{key}.{d}", None if d == "values" else 2)
            if d == "uniform" and not args[0] <= args[1]:
                r.fail(f"{key}.uniform", f"needs lo <= hi, got {list(args)}")
            if d == "normal" and args[1] < 0:
                r.fail(f"{key}.normal", f"the standard deviation must be >= 0, got {args[1]}")
            out.append(Distribution(kind, name, d, args))
    shape: tuple[int, ...] = ()
    if grid:
        shape = tuple(len(s.args) for s in out if s.dist == "values")
        if not shape:
            r.fail("sample.grid", "a grid needs at least one `values = [...]` distribution")
        size = math.prod(shape)
        if n % size:
            r.fail("n", f"{n} is not a multiple of the grid's {size} points "
                   f"({' x '.join(map(str, shape))})")
    return tuple(out), grid, shape


def _check_draws(r: _Reader, samples, grid, grid_shape, n, chunk, seed, overrides) -> None:
    """Every sampled parameter at the extremes of its draws makes a valid robot."""
    from ctjax.sweep.sampling import draw_chunk

    ps = [s for s in samples if s.kind == "params"]
    if not ps:
        return
    lo = {s.name: math.inf for s in ps}
    hi = {s.name: -math.inf for s in ps}
    n_chunks = -(-n // chunk)
    for k in range(n_chunks):
        rows = min(chunk, n - k * chunk)
        draws = draw_chunk(samples, grid, grid_shape, n, chunk, seed, k)
        for s in ps:
            v = draws[s.variable][:rows]
            lo[s.name] = min(lo[s.name], float(v.min()))
            hi[s.name] = max(hi[s.name], float(v.max()))
    for s in ps:
        for v in {lo[s.name], hi[s.name]}:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", ParamsWarning)  # said once for the nominal robot
                    Params.paper(**(overrides | {s.name: v}))
            except ParamsError as exc:
                r.fail(s.key, f"the draws reach {s.name} = {v:.6g}, where {exc}")
