"""Stability matrix (docs/stability.md): one parametrised test per stiff or extreme case.

Every route must be finite and agree with the exact-LTI route within the row's
stated tolerance, or raise the row's stated error (a RouteError pointing to
``--route exact``), never NaN or a hang. The adaptive reference integrator is
checked on the first few milliseconds (its costliest part, the ring-down); on
most rows that check is marked slow, and the cheap refusal rows always run.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from brushmap.forward.cantilever import clamped_free_roots, natural_frequencies
from brushmap.scene import Cantilever
from brushmap.studies.stability import CASES, dqm_conditioning, run_case

FAST_ROUTES = ("exact", "steady", "auto", "reference-fixed", "closed-form")


def _ids(c):
    return c.name


def _assert_ok(res):
    bad = {r: x.detail for r, x in res.items() if not x.ok}
    assert not bad, bad
    for x in res.values():
        assert all(math.isfinite(v) for v in x.features.values()), x


@pytest.mark.parametrize("case", CASES, ids=_ids)
def test_matrix_row(case):
    """Exact, steady, fixed-step Radau and the closed form on the full record."""
    routes = FAST_ROUTES
    if isinstance(case.tolerance("reference"), tuple):
        routes = routes + ("reference",)  # a refusal is cheap: always check it
    _assert_ok(run_case(case, routes))


@pytest.mark.slow
@pytest.mark.parametrize(
    "case", [c for c in CASES if not isinstance(c.tolerance("reference"), tuple)], ids=_ids
)
def test_matrix_row_adaptive_reference(case):
    """Adaptive Radau (scipy) against exact on the first milliseconds of the record."""
    _assert_ok(run_case(case, ("exact", "reference")))


def test_adaptive_reference_baseline():
    """One adaptive-reference row in the fast suite (the baseline cell)."""
    _assert_ok(run_case(CASES[0], ("exact", "reference")))


@pytest.mark.parametrize(("n", "bound"), [(5, None), (9, None), (21, 1e-7), (41, 1e-8)])
def test_dqm_conditioning_and_frequencies(n, bound):
    """Condition numbers are reported; N = 41 keeps 4 natural frequencies to 1e-8."""
    (row,) = dqm_conditioning((n,))
    assert np.isfinite(row["cond_boundary"]) and np.isfinite(row["cond_K"])
    assert np.isfinite(row["max_rel_error_f"])
    if bound is not None:
        assert row["max_rel_error_f"] < bound
        ref = clamped_free_roots(4) ** 2
        f = natural_frequencies(Cantilever(), 4, n)["beta_l"] ** 2
        assert np.all(np.abs(f / ref - 1) < bound)
