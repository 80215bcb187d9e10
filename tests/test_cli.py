"""Command line: paper-path -> inverse-dynamics chain, and malformed inputs."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import ctjax
from ctjax.cli import main
from ctjax.trajectories import sample

ROOT = Path(__file__).resolve().parents[1]


def _read(path: Path) -> dict[str, np.ndarray]:
    with path.open() as fh:
        rows = list(csv.reader(fh))
    return {h: np.array([float(r[i]) for r in rows[1:]]) for i, h in enumerate(rows[0])}


@pytest.fixture(scope="module")
def eq41_csv(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("cli") / "eq41.csv"
    assert main(["paper-path", "eq41", "--duration", "1.0", "--dt", "0.05", "--output", str(path)]) == 0
    return path


def test_paper_path_then_inverse_dynamics_matches_the_library(eq41_csv, tmp_path, params):
    out = tmp_path / "id.csv"
    assert main(["inverse-dynamics", "--input", str(eq41_csv), "--output", str(out)]) == 0
    got = _read(out)
    header = list(got)
    assert header[:7] == ["t", "T1", "T2", "T3", "F1", "F2", "F3"]
    assert header[7:25] == list(ctjax.PASSIVE_NAMES)
    assert header[25:43] == [f"lam{k}" for k in range(1, 19)]
    # Independent route: the closed-form path sampled directly, through the library.
    s = sample("eq41", got["t"])
    # (same method as the CLI's default: EL vs VW is checked in test_dynamics; this checks
    # the CSV parsing, the column order and the %.17g round trip)
    ref = ctjax.inverse_dynamics_path(params, s.xa, s.xad, s.xadd, "virtual-work")
    eff = np.column_stack([got[n] for n in ("T1", "T2", "T3", "F1", "F2", "F3")])
    peak = np.abs(np.asarray(ref.efforts)).max(axis=0)
    # The CSV round trip is exact (%.17g); allow round-off of recomputing the sampled path.
    assert (np.abs(eff - np.asarray(ref.efforts)).max(axis=0) / peak).max() < 1e-12


def _write(path: Path, header: list[str], rows: list[list[str]]) -> Path:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
    return path


def _rows(eq41_csv: Path) -> tuple[list[str], list[list[str]]]:
    with eq41_csv.open() as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda h, r: ([c for c in h if c != "db2"], [x[:h.index("db2")] + x[h.index("db2") + 1:] for x in r]),
         r"missing column\(s\) \['db2'\]"),
        (lambda h, r: (h, [x if i != 3 else x[:4] + ["abc"] + x[5:] for i, x in enumerate(r)]),
         r"line 5, column 'b1': 'abc' is not a number"),
        (lambda h, r: (h, [x if i != 4 else ["0.1"] + x[1:] for i, x in enumerate(r)]),
         r"line 6, column 't': 0.1 does not increase"),
        (lambda h, r: (h, [x if i != 6 else x[:4] + ["0.95", "0.95", "0.95"] + x[7:] for i, x in enumerate(r)]),
         r"line 8: the robot does not assemble"),
        (lambda h, r: (h, []), "no data rows"),
    ],
)
def test_malformed_input_names_row_and_column_and_leaves_no_output(eq41_csv, tmp_path, capsys, mutate, message):
    header, rows = _rows(eq41_csv)
    h2, r2 = mutate(header, rows)
    bad = _write(tmp_path / "bad.csv", h2, r2)
    out = tmp_path / "out.csv"
    assert main(["inverse-dynamics", "--input", str(bad), "--output", str(out)]) == 2
    err = capsys.readouterr().err
    assert "error" in err
    import re

    assert re.search(message, err), err
    assert not out.exists()
    assert list(tmp_path.glob(".out.*")) == []  # no temporary left behind either


def test_failed_run_keeps_an_existing_output(eq41_csv, tmp_path):
    out = tmp_path / "out.csv"
    out.write_text("precious\n")
    assert main(["inverse-dynamics", "--input", str(tmp_path / "nope.csv"), "--output", str(out)]) == 2
    assert out.read_text() == "precious\n"


def test_bad_params_file_is_reported(eq41_csv, tmp_path, capsys):
    p = tmp_path / "p.toml"
    p.write_text("m_Q = -1.0\n")
    assert main(["inverse-dynamics", "--input", str(eq41_csv), "--params", str(p),
                 "--output", str(tmp_path / "o.csv")]) == 2
    assert "m_Q must be a positive mass" in capsys.readouterr().err


def test_simulate_refuses_tolerances_without_the_adaptive_method(tmp_path, capsys):
    """``--rtol``/``--atol`` belong to ``--method adaptive``, which the ``--paper`` pipeline
    does not run: an error naming the option, and nothing written."""
    e = tmp_path / "E.csv"
    e.write_text("t,T1,T2,T3,F1,F2,F3\n0,0,0,0,0,0,0\n0.01,0,0,0,0,0,0\n")
    out = tmp_path / "S.csv"
    for argv, what in ((["--input", str(e), "--rtol", "1e-6"], "--rtol and --atol apply to"),
                       (["--paper", "eq42", "--method", "adaptive"], "--method adaptive applies to")):
        assert main(["simulate", *argv, "--output", str(out)]) == 2
        assert what in capsys.readouterr().err
        assert not out.exists()


def test_float32_cannot_sneak_in():
    code = ("import jax, ctjax; jax.config.update('jax_enable_x64', False)\n"
            "try:\n    ctjax.Params.paper()\nexcept ctjax.PrecisionError as e:\n    print('refused')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                         env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert "refused" in out.stdout, out.stderr


def test_help_lists_the_commands(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    assert "inverse-dynamics" in text and "paper-path" in text
