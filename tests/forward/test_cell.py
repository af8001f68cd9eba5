"""Cell constitutive model (Eqs. 1–12) against the printed formulas and closed forms."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from brushmap.forward.cell import (
    brush_modulus_Pa,
    complex_modulus_Pa,
    double_brush,
    operators,
    relaxation_function_Pa,
    relaxation_parameters,
    sls_from_spring_dashpot,
    spring_dashpot_from_sls,
    storage_loss_modulus_Pa,
)
from tests.conftest import NORMAL, cancer_params, make_cells


def eq8_printed(K, E1, E2, eta1, lb, lv):
    """Eq. 8 exactly as printed, in E₁, E₂, η₁ (an independent route to the operators)."""
    den = K * (E1 + E2) + E1 * E2
    p1 = (K + E2) * eta1 / den
    q0 = K * E1 * E2 * (lv + lb) / (den * lv)
    q1 = K * E2 * eta1 * (lv + lb) / (den * lv)
    return p1, q0, q1


def test_sls_conversions_round_trip_and_text_formulas():
    E1, E2, eta1 = np.array([100.0, 5e3]), np.array([440.0, 20.0]), np.array([3e3, 0.7])
    e0, e1, a = sls_from_spring_dashpot(E1, E2, eta1)
    np.testing.assert_allclose(e0, E1 * E2 / (E1 + E2), rtol=1e-15)
    np.testing.assert_allclose(e1, E2**2 / (E1 + E2), rtol=1e-15)
    np.testing.assert_allclose(a, (E1 + E2) / eta1, rtol=1e-15)
    back = spring_dashpot_from_sls(e0, e1, a)
    np.testing.assert_allclose(np.stack(back), np.stack([E1, E2, eta1]), rtol=1e-13)
    # JJ012 defaults: E2 = e0 + e1 = 440 Pa (the glassy modulus)
    _, E2_j, _ = spring_dashpot_from_sls(230.0, 210.0, 0.125)
    assert E2_j == pytest.approx(440.0)


def test_operators_equal_eq8_as_printed():
    rng = np.random.default_rng(0)
    K = 10 ** rng.uniform(-2, 5, 200)
    e0, e1, a = 10 ** rng.uniform(0, 4, (3, 200))
    lb, lv = 10 ** rng.uniform(-8, -5, 200), 10 ** rng.uniform(-6, -4, 200)
    E1, E2, eta1 = spring_dashpot_from_sls(e0, e1, a)
    ref = eq8_printed(K, E1, E2, eta1, lb, lv)
    got = operators(K, e0, e1, a, lb, lv)
    for r, g in zip(ref, got, strict=True):
        np.testing.assert_allclose(g, r, rtol=1e-12)


def test_no_brush_is_the_sls():
    p1, q0, q1 = operators(np.inf, 230.0, 210.0, 0.125, 0.0, 8e-6)
    assert p1 == pytest.approx(1 / 0.125)
    assert q0 == pytest.approx(230.0)
    assert q1 == pytest.approx(440.0 / 0.125)
    e0i, e1i, ai = relaxation_parameters(p1, q0, q1)
    np.testing.assert_allclose([e0i, e1i, ai], [230.0, 210.0, 0.125], rtol=1e-14)
    # the limit λE_b → ∞, l_b → 0 of Eq. 8 (Decision, MODEL.md §3)
    near = operators(1e14, 230.0, 210.0, 0.125, 1e-18, 8e-6)
    np.testing.assert_allclose(near, (p1, q0, q1), rtol=1e-11)
    # and a CellParams with zero density uses exactly that limit
    cell = make_cells(dict(NORMAL, brush_density_per_m2=0.0))
    ops = cell.stage_operators()
    np.testing.assert_allclose(
        [ops.p1_s[0, 0], ops.q0_Pa[0, 0], ops.q1_Pa_s[0, 0]], [p1, q0, q1], rtol=1e-15
    )
    assert ops.total_length_m[0] == 8e-6


def test_elastic_cell_limit():
    """e₁ → 0: E₁, η₁ diverge in Eq. 8 but the e-form stays finite, and the cell is elastic."""
    p1, q0, q1 = operators(720.0, 230.0, 0.0, 0.125, 2.4e-6, 8e-6)
    e0i, e1i, ai = relaxation_parameters(p1, q0, q1)
    assert np.isfinite([p1, q0, q1]).all()
    assert e1i == pytest.approx(0.0, abs=1e-12 * e0i)
    # series springs: brush K and intracellular e0, strain over l_b + l_v (Eq. 6 form)
    assert e0i == pytest.approx((10.4 / 8) * 720 * 230 / (720 + 230), rel=1e-14)
    Es, El = storage_loss_modulus_Pa(2 * np.pi * np.array([1.0, 100.0]), p1, q0, q1)
    np.testing.assert_allclose(Es, e0i, rtol=1e-12)
    np.testing.assert_allclose(El, 0.0, atol=1e-12 * e0i)


def test_relaxation_function_and_complex_modulus_agree():
    """E*(iω) (Eq. 12) is iω times the Laplace transform of E*(t) (Eq. 10):
    e₀ᵢ + e₁ᵢ iω/(αᵢ + iω) — and Eq. 12b is its real and imaginary part."""
    cell = make_cells(NORMAL, cancer_params())
    ops = cell.stage_operators()
    p1, q0, q1 = ops.p1_s[0], ops.q0_Pa[0], ops.q1_Pa_s[0]
    e0i, e1i, ai = relaxation_parameters(p1, q0, q1)
    w = 2 * np.pi * np.logspace(-3, 3, 13)[:, None]
    E = complex_modulus_Pa(w, p1, q0, q1)
    np.testing.assert_allclose(E, e0i + e1i * 1j * w / (ai + 1j * w), rtol=1e-13)
    Es, El = storage_loss_modulus_Pa(w, p1, q0, q1)
    np.testing.assert_allclose(Es, E.real, rtol=1e-13)
    np.testing.assert_allclose(El, E.imag, rtol=1e-13)
    # relaxation function: E(0) = instantaneous = q1/p1, E(∞) = q0
    np.testing.assert_allclose(relaxation_function_Pa(0.0, e0i, e1i, ai), q1 / p1, rtol=1e-14)
    np.testing.assert_allclose(relaxation_function_Pa(1e6, e0i, e1i, ai), q0, rtol=1e-14)


def test_double_brush_mapping():
    db = double_brush(180e12, 2.6e-6, 640e12, 0.45e-6, 0.01)
    Eb1 = brush_modulus_Pa(
        db["brush_density_per_m2"], db["brush_stiffness_N_per_m"], db["brush_length_m"]
    )
    Eb2 = brush_modulus_Pa(
        db["brush_density_per_m2"], db["brush_stiffness_stage2_N_per_m"], db["brush_length_m"]
    )
    assert Eb1 == pytest.approx(180e12 * 0.01 * 2.6e-6)
    assert Eb2 == pytest.approx((180e12 + 640e12) * 0.01 * 2.6e-6)
    assert db["critical_brush_strain"] == pytest.approx(1 - 0.45 / 2.6)
    single = double_brush(300e12, 2.4e-6, 0.0, 0.0, 0.01)
    assert np.isinf(single["critical_brush_strain"])
    assert single["brush_stiffness_stage2_N_per_m"] == single["brush_stiffness_N_per_m"]


def test_two_stage_stress_is_continuous_at_critical_strain():
    """At σ = σ_c both stages give the same relaxed and the same glassy strain."""
    cell = make_cells(dict(NORMAL, brush_stiffness_stage2_N_per_m=0.04, critical_brush_strain=0.3))
    ops = cell.stage_operators()
    sc = ops.critical_stress_Pa[0]
    assert sc == pytest.approx(1e-4 * 300e12 * 0.01 * 2.4e-6 * 0.3)
    relaxed = [sc / ops.q0_Pa[i, 0] + ops.strain_shift[i, 0] for i in (0, 1)]
    glassy = [sc * ops.p1_s[i, 0] / ops.q1_Pa_s[i, 0] + ops.strain_shift[i, 0] for i in (0, 1)]
    assert relaxed[0] == pytest.approx(relaxed[1], rel=1e-13)
    assert glassy[0] == pytest.approx(glassy[1], rel=1e-13)
    # stage 2 is stiffer: smaller tangent compliance
    assert ops.q0_Pa[1, 0] > ops.q0_Pa[0, 0]


@pytest.mark.parametrize(
    "name, values",
    [
        ("brush_density_per_m2", [10e12, 100e12, 300e12, 1000e12]),
        ("brush_stiffness_N_per_m", [0.001, 0.005, 0.01, 0.05]),
        ("brush_length_m", [0.5e-6, 1e-6, 2.4e-6, 4e-6]),
    ],
)
def test_storage_modulus_rises_with_brush(name, values):
    """Paper Fig. 4a–c and §8: E′ rises with density, stiffness and length."""
    cell = make_cells(*[dict(NORMAL, **{name: v}) for v in values])
    ops = cell.stage_operators()
    for f in (1.0, 100.0):
        Es, _ = storage_loss_modulus_Pa(2 * np.pi * f, ops.p1_s[0], ops.q0_Pa[0], ops.q1_Pa_s[0])
        assert np.all(np.diff(Es) > 0)


def test_cancerous_modulus_below_normal():
    """Paper Fig. 4d: fewer brushes → lower complex modulus."""
    cell = make_cells(NORMAL, cancer_params())
    ops = cell.stage_operators()
    Es, El = storage_loss_modulus_Pa(
        2 * np.pi * np.logspace(-2, 2, 9)[:, None], ops.p1_s[0], ops.q0_Pa[0], ops.q1_Pa_s[0]
    )
    assert np.all(Es[:, 1] < Es[:, 0])


@settings(max_examples=300, deadline=None)
@given(
    K=st.floats(1e-6, 1e9),
    e0=st.floats(1e-2, 1e7),
    e1=st.floats(0.0, 1e7),
    alpha=st.floats(1e-5, 1e5),
    lb=st.floats(0.0, 1e-4),
    lv=st.floats(1e-7, 1e-3),
)
def test_moduli_finite_positive_and_storage_rising(K, e0, e1, alpha, lb, lv):
    p1, q0, q1 = operators(K, e0, e1, alpha, lb, lv)
    w = np.logspace(-6, 6, 61)
    Es, El = storage_loss_modulus_Pa(w, p1, q0, q1)
    assert np.all(np.isfinite(Es)) and np.all(np.isfinite(El))
    assert np.all(Es > 0)
    assert np.all(El >= -1e-12 * Es)
    assert np.all(np.diff(Es) >= -1e-12 * Es[1:])
    e0i, e1i, ai = relaxation_parameters(p1, q0, q1)
    assert e0i > 0 and ai > 0 and e1i >= -1e-12 * e0i
