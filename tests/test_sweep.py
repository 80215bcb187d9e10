"""Sweeps (ctjax.sweep, `ctjax sweep`): spec errors, sampling, and one small spec run three ways
(one process; two processes with jax.distributed on localhost; killed by SIGKILL after its first
chunk, then resumed) giving equal stores, which also match ctjax.simulate of the same batch."""

from __future__ import annotations

import itertools
import os
import signal
import socket
import subprocess
import sys
import tempfile
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

import ctjax
from ctjax.io import write_table
from ctjax.sweep import SpecError, load_spec, run_sweep
from ctjax.sweep.sampling import draw_chunk

ROOT = Path(__file__).resolve().parents[1]
DT, STEPS = 0.005, 20  # 0.1 s: 20 RK4 steps keep the compiled program and the runs small
EFFORTS = ("T1", "T2", "T3", "F1", "F2", "F3")
STATES = ("beta1", "beta2", "beta3", "b1", "b2", "b3")

SPEC = """\
n = 6
seed = 11
dt = 0.005
horizon = 0.1
save_every = 2
chunk = 2

[sample.params.m_Q]
uniform = [1.2, 2.4]

[sample.initial.beta1]
normal = [0.0, 0.003]

[motion]
efforts = "E.csv"
desired = "X.csv"
omega = 30
zeta = 1
"""


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    """A spec along the paper's Eq. 42 path: PD tracking with no feed-forward (efforts zero),
    the desired table on the RK4 grid (so the desired path at the steps is its rows)."""
    d = tmp_path_factory.mktemp("sweep")
    t = np.arange(STEPS + 1) * DT
    s = ctjax.trajectories.sample("eq42", t)
    xa, xad = np.asarray(s.xa), np.asarray(s.xad)
    write_table(d / "X.csv", {"t": t} | {n: xa[:, i] for i, n in enumerate(STATES)}
                | {"d" + n: xad[:, i] for i, n in enumerate(STATES)})
    write_table(d / "E.csv", {"t": t[[0, -1]]} | {n: np.zeros(2) for n in EFFORTS})
    (d / "spec.toml").write_text(SPEC)
    (d / "robot.toml").write_text("l_d = 0.01\n")  # too short to reach the base joints
    return d


def _spec(folder: Path, name: str, text: str) -> Path:
    p = folder / name
    p.write_text(text)
    return p


# ------------------------------------------------------------------------- spec errors
BAD_SPECS = [
    # (what is changed, the TOML, the key the error must name)
    ("missing n", SPEC.replace("n = 6\n", ""), "'n'"),
    ("n not positive", SPEC.replace("n = 6", "n = 0"), "'n'"),
    ("n not an integer", SPEC.replace("n = 6", "n = 6.5"), "'n'"),
    ("negative dt", SPEC.replace("dt = 0.005", "dt = -0.005"), "'dt'"),
    ("horizon off the step grid", SPEC.replace("horizon = 0.1", "horizon = 0.1013"), "'horizon'"),
    ("save_every beyond the horizon", SPEC.replace("save_every = 2", "save_every = 50"), "'save_every'"),
    ("unknown top-level key", SPEC.replace("chunk = 2", "chunks = 2"), "'chunks'"),
    ("unknown parameter", SPEC.replace("sample.params.m_Q", "sample.params.m_X"), "'sample.params.m_X'"),
    ("not a scalar parameter", SPEC.replace("sample.params.m_Q", "sample.params.I_Q"), "'sample.params.I_Q'"),
    ("two distributions", SPEC.replace("uniform = [1.2, 2.4]", "uniform = [1.2, 2.4]\nnormal = [1, 0.1]"),
     "'sample.params.m_Q'"),
    ("lo > hi", SPEC.replace("uniform = [1.2, 2.4]", "uniform = [2.4, 1.2]"), "'sample.params.m_Q.uniform'"),
    ("draws of a mass below zero", SPEC.replace("uniform = [1.2, 2.4]", "normal = [0.2, 1.0]"),
     "'sample.params.m_Q'"),
    ("unknown initial state", SPEC.replace("sample.initial.beta1", "sample.initial.gamma1"),
     "'sample.initial.gamma1'"),
    ("efforts file missing", SPEC.replace('"E.csv"', '"nowhere.csv"'), "'motion.efforts'"),
    ("desired file without the rates", SPEC.replace('"X.csv"', '"E.csv"'), "'motion.desired'"),
    ("gains without a desired path", SPEC.replace('desired = "X.csv"\n', ""), "'motion.omega'"),
    ("kp without kd", SPEC.replace("omega = 30\nzeta = 1", "kp = [1, 1, 1, 1, 1, 1]"), "'motion.kp'"),
    ("kp of the wrong length", SPEC.replace("omega = 30\nzeta = 1", "kp = [1, 1]\nkd = [1, 1, 1, 1, 1, 1]"),
     "'motion.kp'"),
    ("unknown robot parameter", SPEC + "\n[params]\nm_X = 1.0\n", "'params.m_X'"),
    ("impossible robot", SPEC + "\n[params]\ng = 9.8\nm_u = -1.0\n", "'params.m_u'"),
    ("impossible robot in a file", SPEC + '\n[params]\nfile = "robot.toml"\n', "robot.toml: l_d"),
    ("grid of another size than n", SPEC.replace("uniform = [1.2, 2.4]", "values = [1.2, 2.4, 3.0, 3.5]")
     + "\n[sample]\ngrid = true\n", "'n'"),
    ("unknown initial key", SPEC + "\n[initial]\nbeta7 = 0.1\n", "'initial.beta7'"),
]


@pytest.mark.parametrize("what,text,key", BAD_SPECS, ids=[b[0] for b in BAD_SPECS])
def test_bad_spec_names_key_and_file(folder, what, text, key):
    path = _spec(folder, "bad.toml", text)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ctjax.ParamsWarning)
        with pytest.raises(SpecError) as info:
            load_spec(path)
    msg = str(info.value)
    assert key in msg and "bad.toml" in msg, msg


def test_params_option_is_the_robot_file(folder):
    """--params sets the robot as [params] file = ... would; the spec's keys override it; both
    naming a file is refused."""
    robot = folder / "heavier.toml"
    robot.write_text("m_Q = 2.25\nm_BA = 0.75\n")
    spec = load_spec(_spec(folder, "with_params.toml", SPEC.replace("[motion]", "[params]\nm_BA = 0.5\n\n[motion]")),
                     params_file=robot)
    assert float(spec.params.m_Q) == 2.25 and float(spec.params.m_BA) == 0.5
    both = _spec(folder, "both.toml", SPEC.replace("[motion]", '[params]\nfile = "robot.toml"\n\n[motion]'))
    with pytest.raises(SpecError, match="give it once"):
        load_spec(both, params_file=robot)


def test_not_toml(folder):
    with pytest.raises(SpecError, match="not valid TOML"):
        load_spec(_spec(folder, "broken.toml", "n = = 1\n"))


def test_cli_bad_spec_one_line_exit_2(folder, capsys):
    from ctjax.cli import main

    path = _spec(folder, "bad_cli.toml", SPEC.replace("dt = 0.005", "dt = 0"))
    out = folder / "never.zarr"
    assert main(["sweep", "--spec", str(path), "--output", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'dt'" in err[0] and "bad_cli.toml" in err[0], err
    assert not out.exists()


def test_grid_enumerates_the_product():
    """Under grid = true trajectory i takes point i mod G of the product of the `values` lists
    (first list slowest), itertools.product's order; a drawn distribution beside it stays random."""
    from ctjax.sweep.spec import Distribution

    samples = (Distribution("params", "m_Q", "values", (1.0, 2.0, 3.0)),
               Distribution("initial", "beta1", "uniform", (-0.1, 0.1)),
               Distribution("params", "l_u", "values", (0.3, 0.33)))
    n, chunk = 12, 5
    rows = [draw_chunk(samples, True, (3, 2), n, chunk, 4, k) for k in range(3)]
    got = np.concatenate([np.stack([r["m_Q"], r["l_u"]], 1) for r in rows])[:n]
    want = np.array(list(itertools.product((1.0, 2.0, 3.0), (0.3, 0.33))) * 2)
    np.testing.assert_array_equal(got, want)
    beta = np.concatenate([r["initial_beta1"] for r in rows])[:n]
    assert np.all(np.abs(beta) <= 0.1) and len(np.unique(beta)) == n
    # The same chunk drawn again (another process, a resume) gives the same values.
    np.testing.assert_array_equal(draw_chunk(samples, True, (3, 2), n, chunk, 4, 1)["initial_beta1"],
                                  rows[1]["initial_beta1"])


# ----------------------------------------------------------------- one spec, three ways
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _start(cmd: list[str]) -> subprocess.Popen:
    """A process with its output in files: a pipe that nobody reads while the test waits for
    another process could fill, block this one, and so the other at a barrier."""
    out, err = tempfile.TemporaryFile("w+"), tempfile.TemporaryFile("w+")
    p = subprocess.Popen(cmd, env=_env(), stdout=out, stderr=err, text=True)
    p.files = (out, err)
    return p


def _wait(p: subprocess.Popen) -> tuple[str, str]:
    p.wait(timeout=600)
    for f in p.files:
        f.seek(0)
    return tuple(f.read() for f in p.files)


_KILLER = textwrap.dedent("""
    import os, signal, sys
    import ctjax
    ctjax.configure()
    from ctjax.sweep import run_sweep
    # SIGKILL right after the first chunk is in the store (the next one is already computing).
    run_sweep(sys.argv[1], sys.argv[2], progress=False, on_chunk=lambda k: os.kill(os.getpid(), signal.SIGKILL))
""")


def _arrays(path: Path) -> tuple[dict, dict]:
    import zarr

    g = zarr.open_group(str(path), mode="r", use_consolidated=False)
    return {name: g[name][...] for name in g.array_keys()}, dict(g.attrs)


def _assert_same_store(a: Path, b: Path) -> None:
    arrays_a, attrs_a = _arrays(a)
    arrays_b, attrs_b = _arrays(b)
    assert attrs_a == attrs_b
    assert sorted(arrays_a) == sorted(arrays_b)
    for name, va in arrays_a.items():
        vb = arrays_b[name]
        assert va.dtype == vb.dtype and va.shape == vb.shape, name
        # Value for value: the same program on the same inputs, so no tolerance.
        eq = np.array_equal(va, vb, equal_nan=True) if va.dtype.kind == "f" else np.array_equal(va, vb)
        assert eq, f"{name} differs between {a.name} and {b.name}"


@pytest.fixture(scope="module")
def stores(folder):
    """The spec run in one process (A), in two processes with jax.distributed (B), and killed
    by SIGKILL after its first chunk then resumed (C), with what the killed run left."""
    import zarr

    spec = folder / "spec.toml"
    a, b, c = folder / "one.zarr", folder / "two.zarr", folder / "resumed.zarr"
    port = _free_port()
    # All at once: the processes' time is mostly tracing and loading compiled programs.
    procs = [_start([sys.executable, "-m", "ctjax", "sweep", "--spec", str(spec), "--output", str(b),
                     "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", str(i)])
             for i in range(2)]
    killer = _start([sys.executable, "-c", _KILLER, str(spec), str(c)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ctjax.ParamsWarning)
        report_a = run_sweep(spec, a, progress=False)
    outs = [_wait(p) for p in procs]
    killed_out = _wait(killer)
    killed = subprocess.CompletedProcess(killer.args, killer.returncode, *killed_out)
    left = {}
    if killed.returncode == -signal.SIGKILL:
        g = zarr.open_group(str(c), mode="r+", use_consolidated=False)
        left = {"done": g["chunk_done"][:], "complete": g.attrs["complete"]}
        # A chunk whose arrays were partly written when the process died: garbage, unmarked.
        g["x"][2:4] = 123.0
        g["status"][2:4] = 3
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ctjax.ParamsWarning)
            left["report"] = run_sweep(spec, c, resume=True, progress=False)
    return {"a": a, "b": b, "c": c, "report_a": report_a, "spec": spec, "two": (procs, outs),
            "killed": killed, "left": left}


def test_one_process(stores):
    report = stores["report_a"]
    assert report.state == "new" and report.computed == (0, 1, 2) and report.complete
    assert report.status_counts == {"ok": 6}


def test_two_processes_equal_one(stores):
    procs, outs = stores["two"]
    for p, (_out, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err[-3000:]
    assert "over 2 processes" in outs[0][0] and "this process 2 chunks" in outs[0][0], outs[0][0]
    _assert_same_store(stores["a"], stores["b"])


def test_killed_and_resumed_equals_one(stores):
    killed, left = stores["killed"], stores["left"]
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-3000:]
    np.testing.assert_array_equal(left["done"], [1, 0, 0])
    assert left["complete"] is False
    report = left["report"]
    # No chunk computed twice, none skipped; the garbage of the unmarked chunk is overwritten.
    assert report.state == "resume" and report.computed == (1, 2) and report.done_before == 1
    assert report.complete
    _assert_same_store(stores["a"], stores["c"])


def test_resume_refusals(stores, folder):
    a = stores["a"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ctjax.ParamsWarning)
        again = run_sweep(stores["spec"], a, resume=True, progress=False)
        assert again.state == "complete" and again.computed == ()
        with pytest.raises(ValueError, match="exists"):
            run_sweep(stores["spec"], a, progress=False)
        other = _spec(folder, "other_seed.toml", SPEC.replace("seed = 11", "seed = 12"))
        with pytest.raises(ValueError, match="another spec.*seed"):
            run_sweep(other, a, resume=True, progress=False)


def test_store_reads_with_xarray_and_matches_simulate(stores, folder):
    """The store by xarray's names and dimensions; its values against ctjax.simulate of the same
    batch in memory (its own Params per trajectory, all rows), and its metrics against numpy."""
    xr = pytest.importorskip("xarray")
    ds = xr.open_zarr(stores["a"])
    assert ds.attrs["complete"] is True and ds.attrs["seed"] == 11
    assert ds.attrs["jax_version"] and ds.attrs["ctjax_version"] == ctjax.__version__
    assert ds["x"].dims == ("trajectory", "time", "state")
    assert ds["m_Q"].dims == ("trajectory",) and ds["initial_beta1"].dims == ("trajectory",)
    assert ds["peak_effort"].dims == ("trajectory", "effort")
    assert ds["max_tracking_error"].dims == ("trajectory", "actuator")
    assert list(ds["state"].values[:6]) == list(STATES)
    np.testing.assert_allclose(ds["time"].values, np.arange(0, STEPS + 1, 2) * DT, rtol=0, atol=1e-15)
    names = ds["status"].attrs["flag_meanings"].split()
    assert [names[s] for s in ds["status"].values] == ["ok"] * 6

    m_Q = ds["m_Q"].values
    assert np.all((1.2 <= m_Q) & (m_Q <= 2.4))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ctjax.ParamsWarning)
        params = ctjax.stack_params([ctjax.Params.paper(m_Q=float(m)) for m in m_Q])
    Kp, Kd = ds["Kp"].values, ds["Kd"].values
    spec = load_spec(stores["spec"])
    from ctjax.sweep.motion import hermite_path

    law = ctjax.pd_feedback(hermite_path(*spec.desired))
    x0 = ds["x0"].values
    # x0: the desired path's start plus the sampled deviation of beta1.
    xd0 = np.concatenate([spec.desired[1][0], spec.desired[2][0]])
    np.testing.assert_array_equal(x0[:, 1:], np.broadcast_to(xd0[1:], (6, 11)))
    np.testing.assert_allclose(x0[:, 0], ds["initial_beta1"].values, rtol=0, atol=1e-15)
    ref = ctjax.simulate(params, spec.efforts, dt=DT, n_steps=STEPS, x0=x0, feedback=law,
                         feedback_args=(Kp, Kd), chunk_size=6)
    X = np.asarray(ref.x)
    # One batch of 6 against chunks of 2: the same arithmetic per row up to XLA's vector layout.
    tol = 1e-12
    np.testing.assert_allclose(ds["x"].values, X[:, ::2], rtol=0, atol=tol)
    np.testing.assert_allclose(ds["x_final"].values, X[:, -1], rtol=0, atol=tol)
    np.testing.assert_allclose(ds["t_stop"].values, np.full(6, STEPS * DT), rtol=0, atol=1e-15)
    # Metrics over every step, in numpy: the desired path at the steps is the table's rows.
    xa_d, xad_d = spec.desired[1], spec.desired[2]
    err = np.abs(X[:, :, :6] - xa_d[None]).max(axis=1)
    np.testing.assert_allclose(ds["max_tracking_error"].values, err, rtol=0, atol=tol)
    u = Kp * (xa_d[None] - X[:, :, :6]) + Kd * (xad_d[None] - X[:, :, 6:])  # zero feed-forward
    np.testing.assert_allclose(ds["peak_effort"].values, np.abs(u).max(axis=1), rtol=1e-10, atol=1e-10)
