"""NUTS on the default scene: diagnostics (fast set, 30 cells) and HDI coverage (slow).

The NUTS model is compiled once per process (module-level cache of
:mod:`brushmap.inference.sampling`) and shared by the tests here.

Measured (this machine, 2 cores): 4 × 500 + 300 draws, 0 divergences; max R-hat
≤ 1.01 on every cell of 40; compile ~40–60 s, ~0.19 s per cell per core.
"""

from __future__ import annotations

import pytest

from brushmap.inference.calibration import calibrate
from brushmap.scene import load_scene


@pytest.fixture(scope="module")
def small():
    return calibrate(load_scene("cervical"), "population", 30, seed=5, cores=1)


def test_diagnostics_default_scene(small):
    summary, _, _ = small
    assert (summary["divergences"] == 0).all()
    assert summary["r_hat_max"].max() <= 1.01, summary["r_hat_max"].max()
    assert summary["ess_bulk_min"].min() >= 400
    assert summary["diagnostics_ok"].all()


@pytest.fixture(scope="module")
def calibration():
    return calibrate(load_scene("cervical"), "population", 200, seed=3, cores=1)


@pytest.mark.slow
def test_hdi_coverage_population_prior(calibration):
    _, cov, _ = calibration
    for q, c in cov.items():
        assert 0.85 <= c <= 0.95, (q, c)


@pytest.mark.slow
@pytest.mark.xfail(
    reason="issue 6 open: on 200-256 population cells about 1 % of cells still show a few "
    "divergences and ~5 % end with R-hat slightly above 1.01 at 4 x 500 draws (flagged in "
    "diagnostics_ok); the 30-cell default-scene test passes",
    strict=False,
)
def test_diagnostics_200_cells(calibration):
    summary, _, _ = calibration
    assert (summary["divergences"] == 0).all()
    assert (summary["r_hat_max"] <= 1.01).mean() >= 0.99
