"""NUTS on the default scene: diagnostics, HDI coverage, SBC, and the nutpie cross-check.

The log density is compiled once per process (module-level cache of
:mod:`brushmap.inference.batched`) and shared by the tests here.

Measured (this machine, 2 cores; batched NUTS, defaults 4 × 1000 + 200): a
~15 s compile, then ~40–60 µs per cell and iteration on one core; on a 4096-cell
map 2 cells end at R-hat 1.0106 and 6 have one divergence each (flagged in
``diagnostics_ok``), so the 200-cell test below can fail by chance with
probability of order 5 %.
"""

from __future__ import annotations

import numpy as np
import pytest

from brushmap.inference.calibration import calibrate, rank_uniformity_pvalues, sbc_ranks
from brushmap.scene import load_scene


@pytest.fixture(scope="module")
def small():
    return calibrate(load_scene("cervical"), "population", 30, seed=5)


def test_diagnostics_default_scene(small):
    summary, _, _ = small
    assert (summary["divergences"] == 0).all()
    assert summary["r_hat_max"].max() <= 1.01, summary["r_hat_max"].max()
    assert summary["ess_bulk_min"].min() >= 400
    assert summary["diagnostics_ok"].all()


@pytest.fixture(scope="module")
def calibration():
    return calibrate(load_scene("cervical"), "population", 200, seed=3)


@pytest.mark.slow
def test_hdi_coverage_population_prior(calibration):
    _, cov, _ = calibration
    for q, c in cov.items():
        assert 0.85 <= c <= 0.95, (q, c)


@pytest.mark.slow
def test_diagnostics_200_cells(calibration):
    # the figure's settings (4 × 1000 + 300): every cell converged, no divergence
    summary, _, _ = calibration
    assert (summary["divergences"] == 0).all()
    assert (summary["r_hat_max"] <= 1.01).all(), summary["r_hat_max"].max()


@pytest.mark.slow
def test_sbc_ranks_are_uniform():
    ranks, _ = sbc_ranks(load_scene("cervical"), "population", 400, seed=11)
    p = rank_uniformity_pvalues(ranks)
    # 13 quantities, χ² on 10 bins: a correct sampler fails p < 1e-3 somewhere with ~1 %
    assert min(p.values()) > 1e-3, p


@pytest.mark.slow
def test_batched_nuts_agrees_with_nutpie():
    """Two samplers (this package's batched NUTS, nutpie's per-cell NUTS) on the
    same cells: posterior means of the sampler coordinates agree within their
    Monte Carlo error."""
    from brushmap.inference.calibration import synthetic_cells
    from brushmap.inference.diagnostics import ess_bulk
    from brushmap.inference.model import likelihood_features
    from brushmap.inference.priors import make_prior
    from brushmap.inference.sampling import SamplerSettings, fit_cells

    scene = load_scene("cervical")
    prior = make_prior(scene, "population")
    ch = list(likelihood_features(scene))
    df = synthetic_cells(scene, "population", 6, seed=2)[ch]
    kw = {"draws": 1000, "seed": 1, "retries": 0}
    a = fit_cells(scene, prior, df, ch, SamplerSettings.make(method="nuts", **kw))
    b = fit_cells(scene, prior, df, ch, SamplerSettings.make(method="nutpie", **kw))
    for fa, fb in ((a, b),):
        for j in range(4):
            xa, xb = fa.psi[..., j], fb.psi[..., j]
            se = np.sqrt(xa.var(axis=(1, 2)) / ess_bulk(xa) + xb.var(axis=(1, 2)) / ess_bulk(xb))
            z = (xa.mean(axis=(1, 2)) - xb.mean(axis=(1, 2))) / se
            assert np.abs(z).max() < 4.5, (j, z)
            ratio = xa.std(axis=(1, 2)) / xb.std(axis=(1, 2))
            assert np.all(np.abs(ratio - 1) < 0.12), (j, ratio)
