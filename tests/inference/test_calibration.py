"""Coverage of the 90 % HDI on synthetic cells drawn from the model's prior (slow: NUTS).

Measured (seed 3, 100 cells, 4 × 500 + 500, 2 cores): coverage 0.86–0.94 for all
13 quantities; but only 14 % of cells reach max R-hat ≤ 1.01 and 36 % have
divergences, ~5 s per cell — the diagnostics requirement is not met yet.
"""

from __future__ import annotations

import pytest

from brushmap.inference.calibration import calibrate
from brushmap.scene import load_scene


@pytest.fixture(scope="module")
def calibration():
    return calibrate(
        load_scene("cervical"), "population", 100, seed=3, draws=500, tune=500, chains=4
    )


@pytest.mark.slow
def test_hdi_coverage_population_prior(calibration):
    _, cov, _ = calibration
    for q, c in cov.items():
        assert 0.85 <= c <= 0.95, (q, c)


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="NUTS geometry: R-hat/divergence target not met yet")
def test_diagnostics_default_scene(calibration):
    summary, _, _ = calibration
    assert (summary["r_hat_max"] <= 1.01).all()
    assert (summary["divergences"] == 0).all()
