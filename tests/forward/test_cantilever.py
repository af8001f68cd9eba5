"""DQM cantilever (Eqs. 19–21) against classical beam results."""

from __future__ import annotations

import numpy as np
import pytest

from brushmap.forward.cantilever import (
    beam_properties,
    clamped_free_roots,
    dqm_beam,
    dqm_grid,
    dqm_weights,
    natural_frequencies,
)
from brushmap.scene import Cantilever

CLASSICAL = [1.875104, 4.694091, 7.854757, 10.995541]


def test_beam_properties_match_model_md():
    p = beam_properties(Cantilever())
    assert p.spring_constant_N_per_m == pytest.approx(1.28e-3, rel=1e-3)
    assert p.f1_Hz == pytest.approx(5.92e3, rel=1e-3)
    # γ = m ω₁/Q (Decision, MODEL.md §2) and ring-down τ = 2Q/ω₁ ≈ 1 ms
    assert p.damping_N_s_per_m2 == pytest.approx(
        p.mass_per_length_kg_per_m * 2 * np.pi * p.f1_Hz / 20
    )
    assert p.ringdown_s == pytest.approx(2 * 20 / (2 * np.pi * p.f1_Hz))
    direct = beam_properties(Cantilever(damping_N_s_per_m2=1e-5))
    assert direct.damping_N_s_per_m2 == 1e-5


def test_clamped_free_roots_solve_frequency_equation():
    r = clamped_free_roots(5)
    np.testing.assert_allclose(1 + np.cos(r) * np.cosh(r), 0.0, atol=1e-9)
    np.testing.assert_allclose(r[:4], CLASSICAL, atol=1e-6)


def test_grid_is_eq21():
    for n in (5, 9, 21, 41):
        i = np.arange(1, n + 1)
        np.testing.assert_allclose(
            dqm_grid(n), 0.5 * (1 - np.cos((i - 1) * np.pi / (n - 1))), atol=1e-15
        )


@pytest.mark.parametrize("n", [7, 9, 13])
def test_weights_differentiate_polynomials_exactly_and_equal_eq20_products(n):
    x = dqm_grid(n)
    A, B, C, D = dqm_weights(x, 4)
    # Eq. 20: higher orders are products of lower ones
    np.testing.assert_allclose(B, A @ A, rtol=1e-9, atol=1e-9 * np.abs(B).max())
    np.testing.assert_allclose(C, A @ B, rtol=1e-9, atol=1e-9 * np.abs(C).max())
    np.testing.assert_allclose(D, B @ B, rtol=1e-9, atol=1e-9 * np.abs(D).max())
    # exact on polynomials of degree ≤ N − 1
    p = np.polynomial.Polynomial(np.random.default_rng(n).standard_normal(n))
    for W, k in ((A, 1), (B, 2), (C, 3), (D, 4)):
        np.testing.assert_allclose(
            W @ p(x), p.deriv(k)(x), rtol=1e-8, atol=1e-8 * np.abs(p.deriv(k)(x)).max()
        )


def test_natural_frequencies_match_classical_roots():
    r = natural_frequencies(Cantilever(), 4, 21)
    np.testing.assert_allclose(r["beta_l"], CLASSICAL, rtol=1e-5)
    np.testing.assert_allclose(r["beta_l"], clamped_free_roots(4), rtol=1e-7)
    # the formulation keeps N = 41 accurate (issue: 1e-8 on the natural frequencies)
    r41 = natural_frequencies(Cantilever(), 4, 41)
    np.testing.assert_allclose(r41["beta_l"], clamped_free_roots(4), rtol=1e-8)
    f1 = beam_properties(Cantilever()).f1_Hz
    assert r["frequency_Hz"][0] == pytest.approx(f1, rel=1e-7)


def test_static_tip_compliance_is_l3_over_3EI():
    """A tip load P gives w(l) = P l³/(3EI) (exact: the static shape is a cubic)."""
    for n in (5, 9, 21):
        b = dqm_beam(n)
        comp = b.a @ np.linalg.solve(b.K, b.gP) + b.b_per_EI
        assert comp == pytest.approx(1 / 3, rel=1e-8)
        # rigid translation of the base moves the tip with it
        assert b.a.sum() + b.c == pytest.approx(1.0, abs=1e-12)


def test_too_many_modes_is_a_clear_error(capsys):
    """The library names its parameters; `brushmap cantilever` names its flags."""
    with pytest.raises(ValueError, match="^modes = 6: .*raise dqm_points$"):
        natural_frequencies(Cantilever(), 6, 9)
    from brushmap.cli import main

    assert main(["cantilever", "--modes", "6", "--dqm-points", "9"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("brushmap cantilever: error: --modes = 6: DQM with N = 9 points")
    assert err.endswith("raise --dqm-points")
