"""The one registry of laws (brushmap.forward.laws; issue 22 §3): cell laws and the
relaxation models of measured curves, with units, bounds and defaults."""

from __future__ import annotations

import numpy as np
import pytest

from brushmap.data.afm import relaxation_models as rm
from brushmap.data.afm import spectrum_models as sm
from brushmap.fields import FIELDS, lookup
from brushmap.forward import cell, laws
from brushmap.forward import power_law as pl
from brushmap.forward.laws import Law, Parameter
from brushmap.scene import CellDefaults

#: Parameters of the laws without a default cell (the power law: E0 = 500 Pa, beta = 0.14
#: as the shared microrheology map's E' rise, MODEL.md §12; mu = 1 Pa s).
EXAMPLES = {
    "power_law": (500.0, 0.14, 1.0),
    "brush_power_law": (*laws.BRUSH_SLS.defaults()[:5], 500.0, 0.14, 1.0),
}
W = np.geomspace(1e-2, 1e3, 31)


def test_families_and_names():
    assert list(laws.laws("cell")) == ["sls", "power_law", "brush_sls", "brush_power_law"]
    assert list(laws.laws("column")) == list(rm.MODELS) == list(rm.COLUMN_MODELS)
    assert (
        list(laws.laws("contact"))
        == list(rm.CONTACT_MODELS)
        == [
            "ting_sls",
            "ting_power_law",
            "ting_two_times",
            "ting_two_stage_brush",
        ]
    )
    # the relaxation comparison's registries are views of the one registry
    for name, m in rm.ALL_MODELS.items():
        assert laws.get_law(name, m.family) is m
    assert list(rm.ALL_MODELS) == [*laws.laws("column"), *laws.laws("contact")]


@pytest.mark.parametrize("key", list(laws.laws()))
def test_every_law_passes_the_shared_checks(key):
    law = laws.laws()[key]
    if law.family != "cell":  # the fitted models' relaxation is in N/m or Pa per model
        assert law.relaxation is not None and law.n_parameters >= 3
        return
    laws.check_law(law, EXAMPLES.get(law.name))


@pytest.mark.parametrize("key", list(laws.laws()))
def test_units_agree_with_the_field_registry(key):
    law = laws.laws()[key]
    names = set(FIELDS)
    for p in law.parameters:
        assert p.unit, (key, p.name)
        if p.name in names:
            assert p.unit == lookup(p.name).unit, (key, p.name)
    if law.family == "cell":  # the cell laws take units and ranges from the registry
        for p in law.parameters:
            f = lookup(p.name)
            assert (p.unit, p.bounds) == (f.unit, (f.lo, f.hi))


def test_defaults_are_the_default_cell():
    d = CellDefaults()
    assert laws.SLS.defaults() == (d.e0_Pa, d.e1_Pa, d.alpha_per_s)
    with pytest.raises(ValueError, match="no default for power_law_modulus_Pa"):
        laws.POWER_LAW.defaults()


def test_sls_against_the_operator_form():
    """E', E'' of the relaxation-function form against Eq. 12b with the SLS operators
    (p1 = 1/alpha, q0 = e0, q1 = (e0 + e1)/alpha), and G(t) at 0 and infinity."""
    e0, e1, a = laws.SLS.defaults()
    s1, s2 = laws.SLS.storage_loss(W, (e0, e1, a))
    o1, o2 = cell.storage_loss_modulus_Pa(W, 1.0 / a, e0, (e0 + e1) / a)
    np.testing.assert_allclose(s1, o1, rtol=1e-13)
    np.testing.assert_allclose(s2, o2, rtol=1e-13)
    g = laws.SLS.relaxation(np.array([0.0, 1e6]), (e0, e1, a))
    assert g[0] == e0 + e1 and g[1] == pytest.approx(e0, rel=1e-15)


def test_brush_sls_against_the_series_form():
    """Eq. 12 with the operators of Eq. 8 against the brush in series with the SLS by
    the complex moduli (r K E_v*/(K + E_v*), forward/power_law), and the relaxation
    function's ends against E'(omega -> infinity) and E'(0)."""
    p = laws.BRUSH_SLS.defaults()
    C, kb, lb, lam, lv, e0, e1, a = p
    s1, s2 = laws.BRUSH_SLS.storage_loss(W, p)
    K = lam * cell.brush_modulus_Pa(C, kb, lb)
    E = pl.series_complex_modulus_Pa(pl.sls_complex_modulus_Pa(W, e0, e1, a), K, lb, lv)
    np.testing.assert_allclose(s1, E.real, rtol=1e-12)
    np.testing.assert_allclose(s2, E.imag, rtol=1e-12)
    g0, ginf = laws.BRUSH_SLS.relaxation(np.array([0.0, 1e9]), p)
    w_ends = np.array([1e-9, 1e9])
    e_low, e_high = laws.BRUSH_SLS.storage_loss(w_ends, p)[0]
    assert g0 == pytest.approx(e_high, rel=1e-9) and ginf == pytest.approx(e_low, rel=1e-9)


def test_brush_power_law_against_the_real_arithmetic_route():
    p = EXAMPLES["brush_power_law"]
    C, kb, lb, lam, lv, E0, beta, mu = p
    K = lam * cell.brush_modulus_Pa(C, kb, lb)
    s1, s2 = laws.BRUSH_POWER_LAW.storage_loss(W, p)
    r1, r2 = pl.series_storage_loss_modulus_Pa(W, E0, beta, mu, K, lb, lv)
    np.testing.assert_allclose(s1, r1, rtol=1e-12)
    np.testing.assert_allclose(s2, r2, rtol=1e-12)


def test_no_brush_is_the_intracellular_law():
    """MODEL.md §3: a cell without brush (C = 0) is the SLS alone, strain over l_v."""
    d = laws.BRUSH_SLS.defaults()
    p = (0.0, *d[1:3], d[3], d[4], *d[5:])
    s = laws.BRUSH_SLS.storage_loss(W, p)
    r = laws.SLS.storage_loss(W, d[5:])
    # r = (l_b + l_v)/l_v with l_b > 0: the no-brush limit of Eq. 8 keeps the strain
    # normalisation; with l_b = 0 it is the SLS exactly
    p0 = (0.0, d[1], 0.0, d[3], d[4], *d[5:])
    s0 = laws.BRUSH_SLS.storage_loss(W, p0)
    np.testing.assert_allclose(s0, r, rtol=1e-13)
    assert np.all(s[0] > r[0])


def test_the_spectrum_comparison_fits_the_registry_laws():
    assert sm.SPECTRUM_MODELS == {n: laws.get_law(n).parameter_names for n in ("sls", "power_law")}


def test_register_refuses_bad_entries():
    ok = Parameter("x_Pa", "Pa", "x")
    with pytest.raises(ValueError, match="family 'nope'"):
        laws.register(Law("x", "nope", (ok,), "x"))
    with pytest.raises(ValueError, match="already registered"):
        laws.register(laws.SLS)
    with pytest.raises(ValueError, match="repeated parameter names"):
        laws.register(Law("x", "cell", (ok, ok), "x"))
    with pytest.raises(ValueError, match="has no unit"):
        laws.register(Law("x", "cell", (Parameter("x", "", "x"),), "x"))
    with pytest.raises(ValueError, match="expected lo < hi"):
        laws.register(Law("x", "cell", (Parameter("x", "1", "x", (1.0, 0.0)),), "x"))
    with pytest.raises(ValueError, match="outside its bounds"):
        laws.register(Law("x", "cell", (Parameter("x", "1", "x", (0.0, 1.0), 2.0),), "x"))
    with pytest.raises(
        ValueError, match=r"law 'x' is not registered in family 'cell' \(registered: sls"
    ):
        laws.get_law("x")
    assert "x" not in laws.laws("cell")


def test_check_law_catches_an_active_or_growing_law():
    grow = Law(
        "grow",
        "cell",
        (Parameter("a_Pa", "Pa", "a", default=1.0),),
        "a modulus that grows in time",
        relaxation=lambda t, p: p[0] * (1 + np.asarray(t)),
    )
    with pytest.raises(ValueError, match="relaxation function increases"):
        laws.check_law(grow)
    active = Law(
        "active",
        "cell",
        (Parameter("a_Pa", "Pa", "a", default=1.0),),
        "negative loss",
        storage_loss=lambda w, p: (p[0] + 0 * np.asarray(w), -p[0] * np.asarray(w)),
    )
    with pytest.raises(ValueError, match="negative loss modulus"):
        laws.check_law(active)
