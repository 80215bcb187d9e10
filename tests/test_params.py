"""Parameters: defaults, file loading, and every bad input gets its error."""

from __future__ import annotations

import json
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ctjax
from ctjax import Params, ParamsError, ParamsWarning


def test_paper_defaults_match_table3_and_model_md(params):
    # Table 3 of the paper and the defaults of docs/conventions.md.
    expected = dict(r_Q=0.24, r_o=0.24, l_u=0.33, l_d=0.33, h_r=0.03, h_s=0.03, m_Q=1.63,
                    m_u=0.88, m_d=0.88, m_BA=0.09, m_RA=0.12, m_SA=0.56, g=9.8, r_p=0.10,
                    d_CRA=0.0, d_CQ=0.01, d_CLu=0.165, d_CLd=0.165, b_min=0.28, b_max=0.50,
                    beta_max=0.6)
    for name, value in expected.items():
        assert float(getattr(params, name)) == pytest.approx(value, abs=1e-15), name
    assert np.array_equal(np.asarray(params.I_Q), [[0.03, 0, 0], [0, 0.06, 0.001], [0, 0.001, 0.03]])
    assert params.m_Q.dtype == jnp.float64


def test_paper_I_Q_is_kept_without_a_warning_and_any_other_implausible_inertia_warns():
    """The paper's I_Q violates the triangle inequality (principal moments 0.0300 + 0.02997 <
    0.06003 kg m²; docs/conventions.md): kept as the default, and the default robot, or a copy
    with other fields changed, constructs silently; the same defect in a user's tensor warns."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", ParamsWarning)
        p = Params.paper()
        p.replace(b_min=0.29)
    assert float(p.I_Q[1, 1]) == 0.06
    eig = np.linalg.eigvalsh(np.asarray(p.I_Q))
    assert eig[0] + eig[1] < eig[2]  # the defect is real: the exemption is what keeps it quiet
    with pytest.warns(ParamsWarning, match="I_Q violates the triangle inequality"):
        Params.paper(I_Q=[[0.03, 0, 0], [0, 0.061, 0.001], [0, 0.001, 0.03]])


def test_link_com_defaults_follow_overridden_lengths():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParamsWarning)
        p = Params.paper(l_u=0.4)
    assert float(p.d_CLu) == pytest.approx(0.2)


@pytest.mark.parametrize(
    "overrides, match",
    [
        (dict(l_u=0.0), "l_u must be a positive length"),
        (dict(h_r=-0.01), "h_r must be a positive length"),
        (dict(m_SA=0.0), "m_SA must be a positive mass"),
        (dict(m_Q=-1.0), "m_Q must be a positive mass"),
        (dict(wheel=1.0), r"unknown parameter name\(s\) \['wheel'\]"),
        (dict(r_Q=[0.2, 0.3]), r"r_Q must be a scalar, got shape \(2,\)"),
        (dict(I_Lu=np.eye(2)), r"I_Lu must be an array of shape \(3, 3\)"),
        (dict(I_BA=[[1e-3, 1e-4, 0], [0, 1e-3, 0], [0, 0, 1e-3]]), "I_BA must be symmetric"),
        (dict(I_SA=np.diag([0.005, 0.005, -0.001])), "I_SA must be positive semidefinite"),
        (dict(l_d=0.02), "l_d = 0.02 m is too short"),
        (dict(l_u=0.03, d_CLu=0.015), "l_u = 0.03 m is too short"),
        (dict(b_min=0.5, b_max=0.4), "b_min < b_max"),
        (dict(g=float("nan")), "g must be finite"),
        (dict(m_u="heavy"), "m_u must be a number"),
    ],
)
def test_bad_parameters_raise_naming_the_field(overrides, match):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParamsWarning)
        with pytest.raises(ParamsError, match=match):
            Params.paper(**overrides)


def test_from_json_and_toml(tmp_path):
    (tmp_path / "p.json").write_text(json.dumps({"m_Q": 2.0, "I_Lu": np.diag([0.02, 0, 0.02]).tolist()}))
    (tmp_path / "p.toml").write_text("m_Q = 2.5\nl_d = 0.35\n")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParamsWarning)
        pj = Params.from_file(tmp_path / "p.json")
        pt = Params.from_file(tmp_path / "p.toml")
    assert float(pj.m_Q) == 2.0 and float(pj.I_Lu[0, 0]) == 0.02
    assert float(pt.m_Q) == 2.5 and float(pt.d_CLd) == pytest.approx(0.175)


def test_file_errors_name_the_file_and_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("m_Q = 2.0\nmass = 3\n")
    with pytest.raises(ParamsError, match=r"bad.toml.*unknown parameter name\(s\) \['mass'\]"):
        Params.from_file(bad)
    with pytest.raises(ParamsError, match="does not exist"):
        Params.from_file(tmp_path / "missing.json")
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    with pytest.raises(ParamsError, match="broken.json' is not valid"):
        Params.from_file(broken)
    yaml = tmp_path / "p.yaml"
    yaml.write_text("m_Q: 1")
    with pytest.raises(ParamsError, match="unknown format"):
        Params.from_file(yaml)


def test_params_is_a_pytree_whose_gradients_bypass_validation(params):
    # A gradient pytree has negative and zero entries; it must not be "validated".
    g = jax.grad(lambda p: -p.m_Q * p.l_u)(params)
    assert isinstance(g, Params)
    assert float(g.m_Q) == pytest.approx(-0.33) and float(g.m_d) == 0.0
    doubled = jax.jit(lambda p: jax.tree.map(lambda x: 2 * x, p))(params)
    assert float(doubled.m_Q) == pytest.approx(3.26)


def test_stack_params_for_vmap(params):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParamsWarning)
        batch = ctjax.stack_params([params, params.replace(m_Q=3.0)])
    assert batch.m_Q.shape == (2,)
    total = jax.vmap(lambda p: jnp.sum(ctjax.body_masses(p)))(batch)
    assert float(total[1] - total[0]) == pytest.approx(3.0 - 1.63)
