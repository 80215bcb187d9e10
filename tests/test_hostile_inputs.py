"""Hostile command lines: outputs that must not be harmed, ambiguous inputs, sizes that
would hang or exhaust memory, and the command-line convention (docs/inputs.md).

Most cases fail while the command line or the files are read, before anything is
compiled, so they are cheap; each checks the exit status 2, the single error line
``ctjax CMD: error: ...`` naming the option or the path, and that nothing was written.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import ctjax
import ctjax.cli.inverse_dynamics as cli_id
import ctjax.cli.paper_path
from ctjax.cli import build_parser, main
from ctjax.io import format_number, read_table, write_table

ROOT = Path(__file__).resolve().parents[1]
IN_COLS = ["t", "beta1", "beta2", "beta3", "b1", "b2", "b3", "dbeta1", "dbeta2", "dbeta3",
           "db1", "db2", "db3", "ddbeta1", "ddbeta2", "ddbeta3", "ddb1", "ddb2", "ddb3"]


def _error_line(err: str, cmd: str) -> str:
    """The last stderr line, which must be the one error line of ``cmd``."""
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert lines, "no message on stderr"
    assert lines[-1].startswith(f"ctjax {cmd}: error: "), err
    assert "Traceback" not in err, err
    return lines[-1]


def _motion(path: Path, n: int = 3) -> Path:
    """A small valid inverse-dynamics input (rest at home, b = 0.35 m)."""
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(IN_COLS)
        for k in range(n):
            w.writerow([f"{0.1 * k:g}", 0, 0, 0, 0.35, 0.35, 0.35] + [0] * 12)
    return path


@pytest.fixture
def never_compute(monkeypatch):
    """Fail the test if a command gets as far as computing."""
    def boom(*_a, **_k):
        raise AssertionError("the command computed before refusing its output")
    monkeypatch.setattr(cli_id, "_block", boom)
    monkeypatch.setattr(ctjax.cli.paper_path, "sample", boom)
    return boom


# ============================================================ A. outputs that harm
def test_output_equal_to_input_is_refused_also_through_links(tmp_path, capsys, never_compute):
    src = _motion(tmp_path / "x.csv")
    before = src.read_bytes()
    (tmp_path / "link.csv").symlink_to(src)
    os.link(src, tmp_path / "hard.csv")
    for out in (src, tmp_path / "link.csv", tmp_path / "hard.csv", Path(str(tmp_path) + "/./x.csv")):
        assert main(["inverse-dynamics", "--input", str(src), "--output", str(out)]) == 2
        line = _error_line(capsys.readouterr().err, "inverse-dynamics")
        assert str(out) in line and "same file as the input" in line
    assert src.read_bytes() == before
    assert (tmp_path / "link.csv").is_symlink()


def test_output_equal_to_the_params_file_is_refused(tmp_path, capsys):
    p = tmp_path / "p.json"
    p.write_text('{"m_Q": 2.0}')
    assert main(["export-mjcf", "--params", str(p), "--output", str(p)]) == 2
    assert "same file as the input --params" in _error_line(capsys.readouterr().err, "export-mjcf")
    assert p.read_text() == '{"m_Q": 2.0}'


def test_fifo_output_is_refused_and_stays_a_fifo(tmp_path, capsys, never_compute):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    assert main(["paper-path", "eq41", "--output", str(fifo)]) == 2
    assert "FIFO" in _error_line(capsys.readouterr().err, "paper-path")
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)


def test_a_link_to_a_device_is_written_through_not_replaced(tmp_path, capsys):
    """A link to /dev/null discards the output; the link (and /dev/null) stay what they are."""
    link = tmp_path / "sink.csv"
    link.symlink_to("/dev/null")
    assert main(["paper-path", "eq41", "--duration", "0.1", "--dt", "0.05", "--output", str(link)]) == 0
    assert link.is_symlink() and stat.S_ISCHR(os.stat(link).st_mode)
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sink.csv"]  # no temporary left


def test_overwrite_keeps_the_mode_and_a_symlink(tmp_path):
    out = tmp_path / "x.csv"
    assert main(["paper-path", "eq41", "--duration", "0.1", "--dt", "0.05", "--output", str(out)]) == 0
    os.chmod(out, 0o600)
    link = tmp_path / "link.csv"
    link.symlink_to(out)
    assert main(["paper-path", "eq41", "--duration", "0.2", "--dt", "0.05", "--output", str(link)]) == 0
    assert link.is_symlink()
    assert stat.S_IMODE(os.stat(out).st_mode) == 0o600
    assert len(out.read_text().splitlines()) == 1 + 5  # the target got the new table


@pytest.mark.parametrize("case", ["folder", "under-a-file", "folder-for-a-folder-command",
                                  "file-in-folder-is-a-folder"])
def test_unusable_outputs_are_refused_before_computing(tmp_path, capsys, never_compute, case):
    src = _motion(tmp_path / "x.csv")
    if case == "folder":
        argv, cmd = ["inverse-dynamics", "--input", str(src), "--output", str(tmp_path)], "inverse-dynamics"
    elif case == "under-a-file":
        argv, cmd = ["paper-path", "eq41", "--output", str(src / "y.csv")], "paper-path"
    elif case == "folder-for-a-folder-command":
        argv, cmd = ["workspace", "--n", "2", "--output", str(src)], "workspace"
    else:
        (tmp_path / "ws" / "workspace.json").mkdir(parents=True)
        argv, cmd = ["workspace", "--n", "2", "--output", str(tmp_path / "ws")], "workspace"
    t0 = time.perf_counter()
    assert main(argv) == 2
    assert time.perf_counter() - t0 < 5.0  # refused up front, nothing compiled
    line = _error_line(capsys.readouterr().err, cmd)
    assert argv[-1] in line
    assert src.read_bytes() == _motion(tmp_path / "again.csv").read_bytes()


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_unwritable_folder_is_refused_before_computing(tmp_path, capsys, never_compute):
    ro = tmp_path / "ro"
    ro.mkdir()
    os.chmod(ro, 0o500)
    try:
        assert main(["paper-path", "eq41", "--output", str(ro / "x.csv")]) == 2
        assert "permission denied" in _error_line(capsys.readouterr().err, "paper-path")
    finally:
        os.chmod(ro, 0o700)


def test_sigterm_during_the_write_leaves_no_temporary(tmp_path):
    out = tmp_path / "big.csv"
    code = ("import sys; from ctjax.cli import main; "
            "sys.exit(main(['paper-path', 'eq41', '--duration', '2000', '--dt', '0.002', "
            f"'--output', {str(out)!r}]))")
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    deadline = time.time() + 120
    while not list(tmp_path.glob(".big.*")) and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, proc.stderr.read()
    time.sleep(0.2)  # mid-write
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "terminated" in err
    assert list(tmp_path.iterdir()) == []  # neither a partial output nor a temporary


# ========================================================= B. ambiguous inputs
def _id_err(tmp_path, capsys, text: str | bytes, name: str = "bad.csv") -> str:
    bad = tmp_path / name
    bad.write_bytes(text if isinstance(text, bytes) else text.encode())
    out = tmp_path / "out.csv"
    assert main(["inverse-dynamics", "--input", str(bad), "--output", str(out)]) == 2
    line = _error_line(capsys.readouterr().err, "inverse-dynamics")
    assert str(bad) in line
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]  # no output, no temporary
    return line


HEADER = ",".join(IN_COLS)
ROW = "0,0,0,0,0.35,0.35,0.35" + ",0" * 12


@pytest.mark.parametrize("text, message", [
    (HEADER + ",t\n" + ROW + ",5\n", r"['t'] appear more than once"),
    (HEADER + "\n" + ROW + ",7\n", "line 2: 20 cells, but the header has 19"),
    (HEADER + ",note\n" + ROW + "\n", "line 2: 19 cells, but the header has 20"),
    (HEADER + "\n" + ROW.replace("0.35", "0.3_5", 1) + "\n", "line 2, column 'b1': '0.3_5' is not a number"),
    (HEADER + "\n" + ROW.replace("0.35", "0.\u0663\u0665", 1) + "\n", "column 'b1'"),
    (HEADER + "\n" + ROW.replace("0.35", "\uff10.35", 1) + "\n", "column 'b1'"),
    (HEADER + "\n" + ROW.replace("0.35", "Infinity", 1) + "\n", "'Infinity' is not finite"),
    (HEADER + "\n" + ROW.replace("0.35", "1e999", 1) + "\n", "not finite"),
    ((HEADER + "\n" + ROW + "\n").encode().replace(b"0.35", b"0.3\xe95", 1), "line 2, byte"),
    (HEADER + "\n" + ROW.replace("0.35", "9" * 200_000, 1) + "\n", "line 2"),
    (HEADER + "\n" + ROW.replace("0.35", "0.3\x005", 1) + "\n", "line 2"),
])
def test_ambiguous_or_broken_csv_is_refused_naming_file_and_line(tmp_path, capsys, text, message):
    line = _id_err(tmp_path, capsys, text)
    assert message in line, line


def test_a_bom_and_crlf_are_fine(tmp_path):
    p = tmp_path / "x.csv"
    p.write_bytes(("\ufeff" + HEADER + "\r\n" + ROW + "\r\n").encode())
    assert read_table(p, IN_COLS)["b1"].tolist() == [0.35]


def _params_err(tmp_path, capsys, name: str, content: bytes) -> str:
    p = tmp_path / name
    p.write_bytes(content)
    out = tmp_path / "robot.xml"
    assert main(["export-mjcf", "--params", str(p), "--output", str(out)]) == 2
    line = _error_line(capsys.readouterr().err, "export-mjcf")
    assert str(p) in line
    assert not out.exists()
    return line


@pytest.mark.parametrize("name, content, message", [
    ("deep.json", b"[" * 100_000 + b"]" * 100_000, "nested more than"),
    ("latin1.json", '{"m_Q": 2.0, "note": "caf\u00e9"}'.encode("latin-1"), "line 1, column 26: not UTF-8"),
    ("dup.json", b'{"m_Q": 2.0, "m_Q": 3.0}', "'m_Q' appears more than once"),
    ("nan.json", b'{"m_Q": NaN}', "NaN is not a number JSON allows"),
    ("big.json", b'{"m_Q": 1e999}', "overflows"),
    ("huge.json", b'{"m_Q": 1' + b"0" * 400 + b"}", ""),
    ("syntax.json", b'{"m_Q": 2.0,\n "m_u" 1}', "line 2, column 8"),
    ("deep.toml", b"a = " + b"[" * 5000 + b"]" * 5000, "nested"),
    ("nan.toml", b"m_Q = nan\n", "nan is not a finite number"),
    ("latin1.toml", 'm_Q = 2.0 # caf\u00e9\n'.encode("latin-1"), "not UTF-8"),
    ("p.yaml", b"m_Q: 2\n", "unknown format"),
])
def test_bad_parameter_files_name_the_file(tmp_path, capsys, name, content, message):
    assert message in _params_err(tmp_path, capsys, name, content)


@pytest.mark.parametrize("content, message", [
    (b"[" * 100_000, "nested more than"),
    (b'{"b1": 0.35, "b1": 0.36}', "'b1' appears more than once"),
    (b'{"b1": Infinity}', "Infinity is not a number JSON allows"),
    (b'{"b1": 0.35\xff}', "not UTF-8"),
])
def test_bad_initial_state_files_name_the_file(tmp_path, capsys, content, message):
    e = tmp_path / "E.csv"
    e.write_text("t,T1,T2,T3,F1,F2,F3\n0,0,0,0,0,0,0\n1,0,0,0,0,0,0\n")
    s0 = tmp_path / "S0.json"
    s0.write_bytes(content)
    assert main(["simulate", "--input", str(e), "--initial", str(s0), "--output",
                 str(tmp_path / "S.csv")]) == 2
    line = _error_line(capsys.readouterr().err, "simulate")
    assert str(s0) in line and message in line, line
    assert not (tmp_path / "S.csv").exists()


# ===================================================== C. numbers, hangs, sizes
EFF = "t,T1,T2,T3,F1,F2,F3\n0,0,0,0,0,0,0\n1,0,0,0,0,0,0\n"

BAD_NUMBERS = [
    (["simulate", "--input", "{E}", "--dt", v, "--output", "{O}"], "--dt") for v in ("nan", "inf", "0", "-1")
] + [
    (["paper-path", "eq41", "--dt", v, "--output", "{O}"], "--dt") for v in ("nan", "inf", "-inf", "0", "-0.01")
] + [
    (["paper-path", "eq41", "--duration", v, "--output", "{O}"], "--duration") for v in ("nan", "inf", "0", "-5")
] + [
    (["export-mjcf", "--timestep", v, "--output", "{O}"], "--timestep") for v in ("nan", "inf", "0", "-1e-4")
] + [
    (["export-mjcf", "--min-moment", v, "--output", "{O}"], "--min-moment") for v in ("nan", "0", "-1")
] + [
    (["optimize", "--b-start=-1", "--output", "{O}"], "--b-start"),
    (["optimize", "--b-start", "0.9", "--output", "{O}"], "--b-start"),
    (["optimize", "--b-start", "nan", "--output", "{O}"], "--b-start"),
    (["optimize", "--horizon", "inf", "--output", "{O}"], "--horizon"),
    (["optimize", "--horizon", "-1", "--output", "{O}"], "--horizon"),
    (["optimize", "--dt", "0", "--output", "{O}"], "--dt"),
    (["optimize", "--dt", "1e-12", "--output", "{O}"], "--dt"),
    (["optimize", "--method", "ipopt", "--dt", "1e-4", "--output", "{O}"], "GiB"),
    (["optimize", "--intervals", "0", "--output", "{O}"], "--intervals"),
    (["optimize", "--intervals", "100000", "--horizon", "100", "--output", "{O}"], "--intervals"),
    (["optimize", "--intervals", "7", "--output", "{O}"], "--intervals"),
    (["optimize", "--max-iter", "-3", "--output", "{O}"], "--max-iter"),
    (["optimize", "--goal", "0", "nan", "0", "--output", "{O}"], "--goal"),
    (["optimize", "--orientation", "0", "0", "inf", "--output", "{O}"], "--orientation"),
    (["workspace", "--n", "0", "--output", "{O}"], "--n"),
    (["workspace", "--nx", "-2", "--output", "{O}"], "--nx"),
    (["workspace", "--n", "1000", "--output", "{O}"], "nodes"),
    (["workspace", "--x", "0.3", "-0.3", "--output", "{O}"], "--x"),
    (["workspace", "--y", "nan", "1", "--output", "{O}"], "--y"),
    (["workspace", "--cond-max", "nan", "--output", "{O}"], "--cond-max"),
    (["workspace", "--b-max", "-1", "--output", "{O}"], "--b-max"),
    (["workspace", "--b-min", "0.5", "--b-max", "0.4", "--output", "{O}"], "--b-min"),
    (["workspace", "--orientation-range", "0.1", "-0.1", "0", "--output", "{O}"], "--orientation-range"),
    (["workspace", "--orientation-steps", "1", "--orientation-range", "0.1", "0", "0", "--output", "{O}"],
     "--orientation-steps"),
    (["draw", "--elev", "inf", "--output", "{O}.png"], "--elev"),
    (["draw", "--cond-max", "0", "--output", "{O}.png"], "--cond-max"),
    (["draw", "--actuators", "0", "0", "0", "0.35", "0.35", "nan", "--output", "{O}.png"], "--actuators"),
    (["animate", "--input", "{E}", "--fps", "0", "--output", "{O}.gif"], "--fps"),
    (["animate", "--input", "{E}", "--fps", "inf", "--output", "{O}.gif"], "--fps"),
    (["animate", "--input", "{E}", "--dpi", "100000", "--output", "{O}.gif"], "--dpi"),
]


@pytest.mark.parametrize("argv, option", BAD_NUMBERS,
                         ids=[f"{a[0]}{o}-{i}" for i, (a, o) in enumerate(BAD_NUMBERS)])
def test_every_numeric_option_is_checked_and_named(tmp_path, capsys, argv, option):
    e = tmp_path / "E.csv"
    e.write_text(EFF)
    out = tmp_path / "out"
    argv = [a.replace("{E}", str(e)).replace("{O}", str(out)) for a in argv]
    t0 = time.perf_counter()
    assert main(argv) == 2
    assert time.perf_counter() - t0 < 20.0  # refused up front, nothing compiled
    line = _error_line(capsys.readouterr().err, argv[0])
    assert option in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["E.csv"]


def test_a_simulation_that_would_never_end_is_refused_with_its_step_count(tmp_path, capsys):
    e = tmp_path / "E.csv"
    e.write_text(EFF)
    t0 = time.perf_counter()
    assert main(["simulate", "--input", str(e), "--dt", "1e-9", "--output", str(tmp_path / "S.csv")]) == 2
    assert time.perf_counter() - t0 < 20.0
    line = _error_line(capsys.readouterr().err, "simulate")
    assert "1e+09 steps" in line and "--dt" in line


def test_paper_path_of_a_billion_seconds_is_refused(tmp_path, capsys):
    assert main(["paper-path", "eq42", "--duration", "1e9", "--output", str(tmp_path / "x.csv")]) == 2
    assert "1e+11 rows" in _error_line(capsys.readouterr().err, "paper-path")


def test_an_animation_of_too_many_frames_is_refused(tmp_path, capsys):
    m = tmp_path / "m.csv"
    m.write_text("t,beta1,beta2,beta3,b1,b2,b3\n0,0,0,0,0.35,0.35,0.35\n1e9,0,0,0,0.35,0.35,0.35\n")
    assert main(["animate", "--input", str(m), "--output", str(tmp_path / "m.gif")]) == 2
    line = _error_line(capsys.readouterr().err, "animate")
    assert "--fps" in line and "frames" in line
    assert not (tmp_path / "m.gif").exists()


# ================================================== D. long inputs stream in blocks
def test_inverse_dynamics_in_blocks_equals_the_one_shot_library_call(tmp_path, monkeypatch, params):
    """2.5 blocks of 8 rows against ``ctjax.inverse_dynamics_path`` over the whole motion;
    a 17- and a 19-row file then run the same two compiled programs (first / later block)."""
    monkeypatch.setattr(cli_id, "BLOCK_ROWS", 8)
    src = tmp_path / "x.csv"
    assert main(["paper-path", "eq42", "--duration", "1.9", "--dt", "0.1", "--output", str(src)]) == 0
    out = tmp_path / "y.csv"
    assert main(["inverse-dynamics", "--input", str(src), "--output", str(out)]) == 0
    with src.open() as fh:
        x = np.array([[float(v) for v in r] for r in list(csv.reader(fh))[1:]])
    with out.open() as fh:
        rows = list(csv.reader(fh))
    got = np.array([[float(v) for v in r] for r in rows[1:]])
    assert len(x) == 20 and len(got) == 20  # 8 + 8 + 4 (padded to 8)
    ref = ctjax.inverse_dynamics_path(params, x[:, 1:7], x[:, 7:13], x[:, 13:19])
    eff = np.asarray(ref.efforts)
    # Round-off: the same per-row computations, compiled in programs of another length.
    assert np.abs(got[:, 1:7] - eff).max() <= 1e-12 * np.abs(eff).max()
    assert np.abs(got[:, 7:25] - np.asarray(ref.q)[:, :18]).max() <= 1e-12
    lam = np.asarray(ref.lam)
    assert np.abs(got[:, 25:43] - lam).max() <= 1e-12 * np.abs(lam).max()
    compiled = cli_id._block._cache_size()
    for n in (17, 19):
        with (tmp_path / f"x{n}.csv").open("w") as fh:
            fh.write("\n".join(",".join(r) for r in list(csv.reader(src.open()))[:n + 1]) + "\n")
        assert main(["inverse-dynamics", "--input", str(tmp_path / f"x{n}.csv"),
                     "--output", str(tmp_path / f"y{n}.csv")]) == 0
    assert cli_id._block._cache_size() == compiled


def test_a_failure_in_a_late_block_writes_nothing(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(cli_id, "BLOCK_ROWS", 4)
    src = _motion(tmp_path / "x.csv", n=10)
    lines = src.read_text().splitlines()
    lines[10] = lines[10].replace("0.35", "0.95")  # line 11, in the third block, does not assemble
    src.write_text("\n".join(lines) + "\n")
    out = tmp_path / "y.csv"
    assert main(["inverse-dynamics", "--input", str(src), "--output", str(out)]) == 2
    assert "line 11: the robot does not assemble" in _error_line(capsys.readouterr().err, "inverse-dynamics")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.csv"]


# ===================================================== E. one command-line convention
@pytest.mark.parametrize("argv, dest, value", [
    (["draw", "--actuators", "-0.1", "0", "0.1", "0.33", "0.36", "0.40"], "actuators",
     [-0.1, 0, 0.1, 0.33, 0.36, 0.40]),
    (["optimize", "--goal", "-0.03", "-0.02", "-1e-2"], "goal", [-0.03, -0.02, -0.01]),
    (["optimize", "--orientation", "-0.1", "0.2", "-0.3"], "orientation", [-0.1, 0.2, -0.3]),
    (["optimize", "--horizon", "0.5"], "horizon", 0.5),
    (["workspace", "--x", "-0.3", "0.3"], "x", [-0.3, 0.3]),
    (["workspace", "--orientation", "-0.1", "0", "0"], "orientation", [-0.1, 0, 0]),
    (["simulate", "--input", "E.csv"], "efforts", Path("E.csv")),
    (["animate", "--input", "m.csv"], "input", Path("m.csv")),
])
def test_vectors_are_space_separated_and_negative_values_need_no_equals(argv, dest, value):
    args = build_parser().parse_args([*argv, "--output", "o"])
    assert getattr(args, dest) == value


@pytest.mark.parametrize("old, new_dest, value, warning", [
    (["optimize", "--T", "0.5"], "horizon", 0.5, "--T is deprecated; use --horizon"),
    (["optimize", "--angles", "0", "-0.3", "0"], "orientation", [0, -0.3, 0],
     "--angles is deprecated; use --orientation"),
    (["simulate", "--efforts", "E.csv"], "efforts", Path("E.csv"), "--efforts is deprecated; use --input"),
    (["draw", "--actuators", "0.1,0,-0.1,0.33,0.36,0.40"], "actuators", [0.1, 0, -0.1, 0.33, 0.36, 0.40],
     "comma-separated --actuators is deprecated"),
    (["draw", "--actuators=-0.1,0,0.1,0.33,0.36,0.40"], "actuators", [-0.1, 0, 0.1, 0.33, 0.36, 0.40],
     "comma-separated --actuators is deprecated"),
    (["workspace", "--x=-0.3,0.3"], "x", [-0.3, 0.3], "comma-separated --x is deprecated"),
    (["workspace", "--orientation=-0.1,0,0"], "orientation", [-0.1, 0, 0],
     "comma-separated --orientation is deprecated"),
    (["workspace", "--orientation-range", "0.1,0.1,0"], "orientation_range", [0.1, 0.1, 0],
     "comma-separated --orientation-range is deprecated"),
])
def test_old_spellings_work_with_a_deprecation_warning(tmp_path, capsys, monkeypatch, old, new_dest, value,
                                                      warning):
    seen = {}

    def fake_run(args):
        seen["value"] = getattr(args, new_dest)
        return 0

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command").choices[old[0]]
    sub.set_defaults(_run=fake_run)
    monkeypatch.setattr(ctjax.cli, "build_parser", lambda: parser)
    assert main([*old, "--output", str(tmp_path / "o")]) == 0
    assert seen["value"] == value
    err = capsys.readouterr().err
    assert f"ctjax {old[0]}: warning: {warning}" in err, err


def test_animate_positional_input_still_works_with_a_warning(tmp_path, capsys):
    m = tmp_path / "m.csv"
    m.write_text("t,beta1,beta2,beta3,b1,b2,b3\n0,0,0,0,0.35,0.35,0.35\n")
    assert main(["animate", str(m), "--output", str(tmp_path / "m.avi")]) == 2  # unknown format
    err = capsys.readouterr().err
    assert "positional argument is deprecated; use --input" in err
    assert main(["animate", str(m), "--input", str(m), "--output", str(tmp_path / "m.gif")]) == 2


def test_every_command_has_quiet_params_and_output(capsys):
    parser = build_parser()
    subs = next(a for a in parser._actions if a.dest == "command").choices
    assert set(subs) >= {"animate", "draw", "export-mjcf", "inverse-dynamics", "optimize", "paper-path",
                         "simulate", "workspace"}
    for name, sub in subs.items():
        opts = sub._option_string_actions
        assert {"--quiet", "--params", "--output"} <= set(opts), name
        # no option looks like a negative number, so "-0.1" is always a value
        assert not sub._has_negative_number_optionals, name
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"ctjax {ctjax.__version__}"


def test_quiet_prints_nothing_on_stdout(tmp_path, capsys):
    assert main(["paper-path", "eq41", "--duration", "0.1", "--output", str(tmp_path / "x.csv"), "--quiet"]) == 0
    assert capsys.readouterr().out == ""
    assert (tmp_path / "x.csv").exists()


# ============================================================ F. numbers written
def test_numbers_are_written_as_the_shortest_round_trip_without_negative_zero(tmp_path):
    rng = np.random.default_rng(0)
    values = np.concatenate([rng.normal(size=200) * 10.0 ** rng.integers(-30, 30, 200),
                             [0.1, 1 / 3, -6.9e-18, 1e300, 5e-324, 2.0**53 + 2]])
    out = tmp_path / "n.csv"
    write_table(out, {"v": values, "z": np.full(len(values), -0.0), "k": np.arange(len(values))})
    with out.open() as fh:
        rows = list(csv.reader(fh))[1:]
    for (text, zero, _k), v in zip(rows, values, strict=True):
        assert float(text) == v
        # shortest: no decimal with fewer significant digits reads back to v
        digits = len(text.lstrip("-").split("e")[0].replace(".", "").strip("0"))
        assert digits <= 1 or float(f"{v:.{digits - 2}e}") != v, text
        assert zero == "0.0"
    assert [r[2] for r in rows] == [str(i) for i in range(len(values))]
    assert format_number(-0.0) == "0.0" and format_number(True) == "1"


def test_written_tables_and_json_hold_no_negative_zero(tmp_path):
    out = tmp_path / "x.csv"
    assert main(["paper-path", "eq41", "--duration", "0.3", "--dt", "0.1", "--output", str(out)]) == 0
    cells = [c for r in csv.reader(out.open()) for c in r]
    assert not [c for c in cells if c.startswith("-") and float(c) == 0.0]
    from ctjax.io import write_json
    write_json(tmp_path / "s.json", {"a": -0.0, "b": [np.float64(-0.0), 1.5], "c": np.arange(2)})
    assert json.loads((tmp_path / "s.json").read_text()) == {"a": 0.0, "b": [0.0, 1.5], "c": [0, 1]}
    assert "-0" not in (tmp_path / "s.json").read_text()
