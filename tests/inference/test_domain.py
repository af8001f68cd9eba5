"""The domain check of ``infer`` (:mod:`brushmap.inference.domain`)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from brushmap.cli import main
from brushmap.data.output.io import write_table
from brushmap.data.synthetic.population import make_population
from brushmap.inference.domain import check_domain, prior_predictive_reference
from brushmap.inference.model import likelihood_features
from brushmap.inference.priors import make_prior
from brushmap.scene import load_scene

FORCE_MAP = Path("/work/shared/data/afm/fmt-jpk-fd_map2x2_extracted.jpk-force-map")
ROOT = Path(__file__).resolve().parents[2]


def test_tail_probabilities_match_closed_forms():
    """Per channel: the two-sided tail of a log-normal reference at a known quantile
    (2·Φ(−z)); jointly: the χ²₂ tail of the Mahalanobis distance of a correlated
    Gaussian pair, including a point whose channels are each plausible."""
    rng = np.random.default_rng(0)
    n = 200_000
    a, b = rng.multivariate_normal([0.0, 0.0], [[1.0, 0.9], [0.9, 1.0]], n).T
    ref = {"qs_force_N": np.exp(a), "lf_amplitude_m": np.exp(b)}
    z = np.array([1.0, 2.0, 3.0])
    one = check_domain(pd.DataFrame({"qs_force_N": np.exp(z)}), ref)
    np.testing.assert_allclose(one.tail_prob, 2 * stats.norm.sf(z), rtol=0.08)
    assert list(one.worst) == ["qs_force_N"] * 3

    # (0.7, −0.3) against ρ = 0.9: marginal p 0.48 and 0.76, jointly d² = 5.04 (p 0.08)
    def joint(x, y):
        return check_domain(
            pd.DataFrame({"qs_force_N": [np.exp(x)], "lf_amplitude_m": [np.exp(y)]}), ref
        )

    two = joint(0.7, -0.3)
    assert two.worst[0] == "joint" and two.in_domain[0]
    d2 = (0.7**2 + 0.3**2 + 1.8 * 0.7 * 0.3) / 0.19
    np.testing.assert_allclose(two.tail_prob[0], stats.chi2.sf(d2, 2), rtol=0.05)
    # (1, −1): marginals 0.32 each, jointly d² = 20 (p 4.5e-5): flagged
    far = joint(1.0, -1.0)
    assert far.worst[0] == "joint" and not far.in_domain[0]
    assert far.tail_prob[0] < 3 * stats.chi2.sf(20.0, 2)
    # a missing channel leaves the other; none at all gives NaN and out of domain
    part = check_domain(
        pd.DataFrame({"qs_force_N": [1.0, np.nan], "lf_amplitude_m": [np.nan] * 2}), ref
    )
    assert part.in_domain[0] and np.isnan(part.tail_prob[1]) and not part.in_domain[1]
    # a non-positive value of a log-scale channel is outside
    assert check_domain(pd.DataFrame({"qs_force_N": [0.0]}), ref).tail_prob[0] == 0.0


@pytest.mark.parametrize("prior_kind", ["broad", "population"])
def test_synthetic_cells_of_the_scene_stay_in_domain(prior_kind):
    """Cells of the training scene (its populations, its noise) are ≥ 99 % in domain,
    with either prior; the same cells with a force 30× too large are all flagged."""
    scene = load_scene("cervical")
    prior = make_prior(scene, prior_kind)
    ch = list(likelihood_features(scene))
    df = make_population(scene, 5000, 21)[ch]
    ref = prior_predictive_reference(scene, prior, ch, seed=4)
    dom = check_domain(df, ref)
    assert dom.in_domain.mean() >= 0.99, dom.in_domain.mean()
    bad = df.assign(qs_force_N=df["qs_force_N"] * 30)
    assert not check_domain(bad, ref).in_domain.any()


def test_out_of_domain_cells_are_sampled_flagged_and_reported(tmp_path, capsys):
    """One cell with a 100× force among in-domain cells: flagged in the summary and on
    the posterior file's cell coordinate, counted on stderr, named at the top of the
    report; still sampled (finite summary)."""
    import arviz as az

    df = make_population(load_scene("cervical"), 12, 5)
    df.loc[3, "qs_force_N"] *= 100
    src = tmp_path / "pop.csv"
    write_table(df, src)
    out = tmp_path / "p.nc"
    rc = main(
        ["infer", str(src), "--scene", "cervical", "--out", str(out), "--summary",
         str(tmp_path / "s.csv"), "--method", "laplace", "--draws", "50", "--chains", "2",
         "--report", str(tmp_path / "rep"), "--quiet"]
    )  # fmt: skip
    assert rc == 0
    err = capsys.readouterr().err
    assert "1 of 12 cells lie outside the prior predictive" in err
    s = pd.read_csv(tmp_path / "s.csv")
    np.testing.assert_array_equal(s["in_domain"], np.arange(12) != 3)
    assert s.loc[3, "domain_tail_prob"] < 1e-3 <= s["domain_tail_prob"].drop(3).min()
    assert np.isfinite(s.loc[3, "e0_Pa_mean"])
    idata = az.from_netcdf(out)
    np.testing.assert_array_equal(idata.posterior["in_domain"].values, np.arange(12) != 3)
    page = (tmp_path / "rep" / "index.html").read_text()
    top = page[: page.index("<h2>")]
    assert "1 of 12 cells lie outside" in top and "OUT OF DOMAIN" in page
    # a Laplace run has no chain: the overview says so instead of "12 cells failing"
    assert "no Markov chain, so no R-hat" in page and "Cells failing diagnostics" not in page


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "brushmap", *args], capture_output=True, text=True, cwd=ROOT
    )


@pytest.mark.skipif(not FORCE_MAP.is_file(), reason="shared AFM data not present")
def test_measured_force_map_is_refused_not_inferred(tmp_path):
    """The shared 2×2 force map read as a lab would: without an indentation it has no
    channel; at 100 nm its forces (≈ 0.3–0.7 nN, a stiff cantilever on cells) lie far
    outside the cervical scene's prior predictive (pN). Both end in one line and
    exit 2, with no posterior written."""
    m = tmp_path / "m.nc"
    assert _cli("read", str(FORCE_MAP), "--out", str(m), "--quiet").returncode == 0
    out = tmp_path / "p.nc"
    common = ["--scene", "cervical", "--out", str(out), "--summary", str(tmp_path / "s.csv")]
    r = _cli("infer", str(m), *common, "--quiet")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    m100 = tmp_path / "m100.nc"
    r = _cli("read", str(FORCE_MAP), "--qs-indentation-m", "1e-7", "--out", str(m100), "--quiet")
    assert r.returncode == 0, r.stderr
    r = _cli("infer", str(m100), *common, "--quiet")
    assert r.returncode == 2, r.stderr
    line = r.stderr.strip().splitlines()
    assert len(line) == 1 and "outside the domain of scene 'cervical'" in line[0], r.stderr
    assert "qs_force_N" in line[0] and str(m100) in line[0]
    assert not out.exists()
