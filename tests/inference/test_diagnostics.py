"""Vectorised R-hat and bulk ESS equal ArviZ's (the reference implementation) to 1e-10."""

from __future__ import annotations

import arviz as az
import numpy as np
import pytest

from brushmap.inference.diagnostics import ess_bulk, rhat_ess, rhat_rank


def _ar1(rng, B, m, n):
    phi = rng.uniform(-0.5, 0.95, (B, 1))
    e = rng.standard_normal((B, m, n))
    x = np.empty_like(e)
    x[..., 0] = e[..., 0]
    for t in range(1, n):
        x[..., t] = phi * x[..., t - 1] + e[..., t]
    x[: B // 4] += rng.normal(0, 0.3, (B // 4, m, 1))  # chains that disagree
    x[B // 4 : B // 4 + 5] = np.round(x[B // 4 : B // 4 + 5], 1)  # ties
    return x


@pytest.mark.parametrize(("m", "n"), [(4, 500), (4, 301), (2, 7), (3, 40)])
def test_matches_arviz(m, n):
    x = _ar1(np.random.default_rng(m * 1000 + n), 40, m, n)
    ra = np.array([float(az.rhat(x[i])) for i in range(len(x))])
    ea = np.array([float(az.ess(x[i], method="bulk")) for i in range(len(x))])
    np.testing.assert_allclose(rhat_rank(x), ra, rtol=1e-10)
    np.testing.assert_allclose(ess_bulk(x), ea, rtol=1e-10)
    r, e = rhat_ess(x, block=7)
    np.testing.assert_allclose(r, ra, rtol=1e-10)
    np.testing.assert_allclose(e, ea, rtol=1e-10)


def test_disagreeing_chains_are_caught():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((3, 4, 500))
    x[1, 0] += 0.5
    r = rhat_rank(x)
    assert r[0] < 1.01 and r[2] < 1.01 and r[1] > 1.02
