"""infer says when the data cannot inform the parameters (issue 21 §5), and the
posterior-predictive p-value beside the prior-predictive check (issue 21 §3)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from brushmap.cli import main
from brushmap.data.output.io import write_table
from brushmap.data.synthetic.population import make_population
from brushmap.inference.posterior import INFORMED_CONTRACTION
from brushmap.inference.ppc import ppc_columns
from brushmap.inference.run import informed_columns
from brushmap.scene import load_scene


def test_informed_is_the_largest_identifiable_contraction():
    s = pd.DataFrame(
        {
            "relaxed_series_modulus_Pa_contraction": [0.1, 0.6, np.nan, 0.2],
            "glassy_series_modulus_Pa_contraction": [0.2, 0.1, np.nan, np.nan],
            "alphai_per_s_contraction": [0.3, 0.0, np.nan, 0.55],
            "e0_Pa_contraction": [0.99, 0.0, 0.9, 0.0],  # not identifiable: ignored
        }
    )
    d = informed_columns(s)
    np.testing.assert_allclose(d["contraction_max"], [0.3, 0.6, np.nan, 0.55])
    assert list(d["informed"]) == [False, True, False, True]
    assert INFORMED_CONTRACTION == 0.5


def test_posterior_predictive_p_value_is_the_two_sided_normal_tail():
    """Predictive draws N(0, 1): p = 2 Φ(−|x|) (closed form), for values on either side."""
    rng = np.random.default_rng(1)
    n = 200_000
    x = np.array([0.0, 1.0, -2.0, 3.0, np.nan])
    draws = rng.standard_normal((x.size, n))
    cols = ppc_columns({"qs_force_N": draws}, pd.DataFrame({"qs_force_N": x}))
    p = cols["ppc_qs_force_N_p"]
    np.testing.assert_allclose(p[:4], 2 * stats.norm.sf(np.abs(x[:4])), rtol=0.03, atol=2e-3)
    assert np.isnan(p[4])
    # the cell's minimum over channels; a phase on the circle (draws about π, x = −π + 0.1)
    ph = np.pi + 0.1 * rng.standard_normal((x.size, n))
    obs = pd.DataFrame({"qs_force_N": x, "hf_phase_rad": np.full(x.size, -np.pi + 0.1)})
    both = ppc_columns({"qs_force_N": draws, "hf_phase_rad": ph}, obs)
    np.testing.assert_allclose(both["ppc_hf_phase_rad_p"], 2 * stats.norm.sf(1.0), rtol=0.03)
    np.testing.assert_allclose(
        both["ppc_p_min"][:4], np.minimum(p[:4], both["ppc_hf_phase_rad_p"][:4])
    )
    assert both["ppc_p_min"][4] == pytest.approx(both["ppc_hf_phase_rad_p"][4])


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    path = tmp_path_factory.mktemp("inf") / "pop.csv"
    write_table(make_population(load_scene("cervical"), 12, 5), path)
    return path


def _infer(table, tmp_path, *extra):
    out, summ = tmp_path / "p.nc", tmp_path / "s.csv"
    argv = ["infer", str(table), "--scene", "cervical", "--out", str(out), "--summary", str(summ)]
    argv += ["--method", "laplace", "--draws", "200", "--chains", "2", "--quiet", *extra]
    return main(argv), out, summ


def test_a_channel_that_informs_nothing_ends_in_exit_2_and_writes_nothing(table, tmp_path, capsys):
    """The LF amplitude (A ≪ σ_A, MODEL.md §7) under the population prior: contraction ≈ 0."""
    rc, out, summ = _infer(table, tmp_path, "--prior", "population", "--channels", "lf_amplitude_m")
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.count("\n") == 0, err
    assert "no cell is informed" in err and "lf_amplitude_m" in err
    assert not out.exists() and not summ.exists()


def test_the_last_line_counts_informed_cells(table, tmp_path, capsys):
    rc, out, summ = _infer(table, tmp_path)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 0
    s = pd.read_csv(summ)
    assert s["informed"].all() and (s["contraction_max"] >= INFORMED_CONTRACTION).all()
    assert err[-1].startswith("brushmap infer: 12 cells: 12 informed, 0 identify nothing")
    assert {"ppc_qs_force_N_p", "ppc_p_min"} <= set(s.columns)
    assert s["ppc_p_min"].between(0, 1).all()
