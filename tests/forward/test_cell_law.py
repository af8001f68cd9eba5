"""The cell law's two scene choices (MODEL.md §3; issue 14 §3): the Eq. 5 → 6 series strain
(``printed`` | ``consistent``) and the symmetric tensile/compressive two-stage brush.

Independent source: a plain mechanical network derived here, not from ``forward.cell``:
a brush layer in series with the SLS (spring E₂ in series with a Kelvin element E₁ ∥ η₁,
MODEL.md §3: E₂ = e₀ + e₁, E₁ = e₀E₂/e₁, η₁ = (E₁ + E₂)/α), loaded through the massless
cantilever spring k_c. The brush's own law is σ = λ C k_b l_b ε_b (Eq. 1, Eq. 4),
piecewise linear and continuous at ±ε_c; its deformation is ℓ·ε_b with ℓ = l_b
(Eq. 5 carried through: the brush is a spring of stiffness λ C k_b per unit area) or
ℓ = l_v (the printed Eq. 6, which subtracts ε_b itself from the SLS strain). So

    z(t) − Sσ/k_c = ℓ ε_b(σ) + l_v (σ/E₂ + ε_k),   η₁ ε̇_k = σ − E₁ ε_k,

solved by ``scipy.integrate.solve_ivp`` (σ from the monotone piecewise-linear balance),
and in the frequency domain E*(s) = σ/ε = L / (ℓ/(λ C k_b l_b) + l_v/E₂ + l_v/(E₁ + η₁s))
by sympy.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from brushmap.forward.cantilever import beam_properties
from brushmap.forward.cell import CellLaw, complex_modulus_Pa, stage_operators
from brushmap.forward.exact import exact_lti
from brushmap.forward.features import scene_features, scene_features_routed
from brushmap.forward.quasistatic import quasistatic_response
from brushmap.forward.reference import reference
from brushmap.forward.system import Drive, RouteError
from brushmap.scene import load_scene
from tests.conftest import NORMAL, cancer_params, make_cells

FC = load_scene("force-clamp")
BP = beam_properties(FC.cantilever)
S, KC = BP.contact_area_m2, BP.spring_constant_N_per_m


# --------------------------------------------------------------------------- the network
def _sls(d):
    E2 = d["e0_Pa"] + d["e1_Pa"]
    E1 = d["e0_Pa"] * E2 / d["e1_Pa"]
    return E1, E2, (E1 + E2) / d["alpha_per_s"]


def _brush(d):
    """(K1, K2, σ_c, σ_ct) of the brush's own law σ(ε_b)."""
    K1 = d["area_ratio"] * d["brush_density_per_m2"] * d["brush_stiffness_N_per_m"]
    K1 *= d["brush_length_m"]
    K2 = K1 * d.get("brush_stiffness_stage2_N_per_m", d["brush_stiffness_N_per_m"])
    K2 /= d["brush_stiffness_N_per_m"]
    eps_c = d.get("critical_brush_strain", math.inf)
    eps_t = d.get("tensile", eps_c)
    return K1, K2, K1 * eps_c, K1 * eps_t


def _ell(d, series_strain):
    return d["brush_length_m"] if series_strain == "consistent" else d["cell_length_m"]


def network_modulus(d, series_strain, s, stage2=False):
    """E*(s) of the series network (sympy, exact rational arithmetic in s)."""
    E1, E2, eta1 = (sp.nsimplify(x, rational=True) for x in _sls(d))
    K1, K2, _, _ = _brush(d)
    K = sp.nsimplify(K2 if stage2 else K1, rational=True)
    ell = sp.nsimplify(_ell(d, series_strain), rational=True)
    lv = sp.nsimplify(d["cell_length_m"], rational=True)
    L = sp.nsimplify(d["brush_length_m"] + d["cell_length_m"], rational=True)
    return sp.simplify(L / (ell / K + lv / E2 + lv / (E1 + eta1 * s)))


def network_force(d, series_strain, t, z0, v):
    """F(t) = Sσ(t) of the network under z = z₀ + vt from rest (massless cantilever)."""
    E1, E2, eta1 = _sls(d)
    K1, K2, sc, st = _brush(d)
    ell, lv = _ell(d, series_strain), d["cell_length_m"]
    c = lv / E2 + S / KC  # σ-proportional part of the balance besides the brush

    def sigma(rhs):
        # ℓ ε_b(σ) + cσ = rhs, ε_b piecewise linear in σ with slopes 1/K1, 1/K2
        s1 = rhs / (ell / K1 + c)
        if s1 > sc:
            return (rhs - ell * (sc / K1 - sc / K2)) / (ell / K2 + c)
        if s1 < -st:
            return (rhs + ell * (st / K1 - st / K2)) / (ell / K2 + c)
        return s1

    def rhs_of(tt, ek):
        return z0 + v * tt - lv * ek

    def f(tt, y):
        return [(sigma(rhs_of(tt, y[0])) - E1 * y[0]) / eta1]

    sol = solve_ivp(f, (0.0, t[-1]), [0.0], t_eval=t, rtol=1e-12, atol=1e-22, max_step=2e-3)
    return S * np.array([sigma(rhs_of(tt, ek)) for tt, ek in zip(sol.t, sol.y[0], strict=True)])


# --------------------------------------------------------------------------- series strain
@pytest.mark.parametrize("series_strain", ["printed", "consistent"])
@pytest.mark.parametrize(
    "cell",
    [NORMAL, dict(NORMAL, brush_length_m=0.5e-6, e1_Pa=50.0), dict(NORMAL, area_ratio=1e-3)],
)
def test_operators_are_the_series_network(series_strain, cell):
    """p₁, q₀, q₁ of both stages equal the coefficients of the network's E*(s) (sympy)."""
    s = sp.symbols("s")
    d = dict(cell, brush_stiffness_stage2_N_per_m=0.03, critical_brush_strain=0.01)
    ops = stage_operators(make_cells(d), CellLaw(series_strain=series_strain))
    for stage, row in ((False, 0), (True, 1)):
        num, den = sp.fraction(sp.together(network_modulus(d, series_strain, s, stage)))
        num, den = sp.Poly(num, s), sp.Poly(den, s)
        b0, b1 = (float(x) for x in reversed(den.all_coeffs()))
        a0, a1 = (float(x) for x in reversed(num.all_coeffs()))
        np.testing.assert_allclose(ops.p1_s[row, 0], b1 / b0, rtol=1e-12)
        np.testing.assert_allclose(ops.q0_Pa[row, 0], a0 / b0, rtol=1e-12)
        np.testing.assert_allclose(ops.q1_Pa_s[row, 0], a1 / b0, rtol=1e-12)
    # and E*(iω) at the dithering frequency
    w = 2 * np.pi * 100.0
    e_net = complex(network_modulus(d, series_strain, s).subs(s, sp.I * w).evalf(30))
    e_mod = complex_modulus_Pa(w, ops.p1_s[0, 0], ops.q0_Pa[0, 0], ops.q1_Pa_s[0, 0])
    assert abs(e_mod / e_net - 1) < 1e-12


def test_consistent_brush_length_acts_only_through_the_strain_length():
    """Eq. 5 carried through: at fixed C, k_b the single-stage features do not depend on l_b
    (compliance 1/(λ C k_b l_v)); printed, a longer brush makes the cell stiffer (paper)."""
    cells = make_cells(*[dict(NORMAL, brush_length_m=lb) for lb in (0.5e-6, 1e-6, 2.4e-6, 4e-6)])
    import dataclasses

    cons = dataclasses.replace(FC, cell=dataclasses.replace(FC.cell, series_strain="consistent"))
    fc = scene_features(cons, cells, "steady")
    fp = scene_features(FC, cells, "steady")
    for k in ("qs_force_N", "hf_amplitude_m"):
        np.testing.assert_allclose(fc[k], fc[k][0], rtol=1e-12)
        assert np.all(np.diff(fp[k]) > 0)
    np.testing.assert_allclose(fc["hf_phase_rad"], fc["hf_phase_rad"][0], atol=1e-12)


@pytest.mark.parametrize("series_strain", ["printed", "consistent"])
def test_ramp_closed_form_and_exact_equal_the_network(series_strain):
    """Two-stage compressive ramp: closed form, exact LTI (A = 0) and the network ODE."""
    d = dict(NORMAL, brush_stiffness_stage2_N_per_m=0.03, critical_brush_strain=0.004)
    law = CellLaw(series_strain=series_strain)
    dr = Drive(0.0, 25e-9, 0.0, 100.0, 8.0, 2000.0)
    t = dr.t_s[::50]
    F_net = network_force(d, series_strain, t, 0.0, 25e-9)
    q = quasistatic_response(make_cells(d), BP, t, velocity_m_per_s=25e-9, law=law)
    assert int(q.n_switches[0]) == 1
    np.testing.assert_allclose(q.force_N[0], F_net, rtol=1e-8, atol=1e-8 * np.abs(F_net).max())
    e = exact_lti(make_cells(d), FC.cantilever, dr, dynamic=False, law=law)
    late = t > 0.02
    np.testing.assert_allclose(e.force_quasistatic_N[0, ::50][late], F_net[late], rtol=1e-6)


#: Feature values of the printed model computed before the series-strain and tensile-law
#: changes (float.hex), for the paper's normal, cancerous and no-brush cells.
PRINTED_BEFORE = {
    "fc|steady|qs_force_N": (
        "0x1.ddd5749db10b7p-40",
        "0x1.954ab3795b150p-40",
        "0x1.6552b045701b9p-39",
    ),
    "fc|steady|hf_amplitude_m": (
        "0x1.3b388073ee19fp-34",
        "0x1.04d29c87b825dp-34",
        "0x1.0008a703c55a6p-33",
    ),
    "fc|steady|hf_phase_rad": (
        "-0x1.7af6e5c1e5ad2p+1",
        "-0x1.7601a725900dcp+1",
        "-0x1.84037eb23e770p+1",
    ),
    "fc|steady|lf_amplitude_m": (
        "0x1.af2876daab9b3p-49",
        "0x1.308e06e520c3fp-49",
        "0x1.0112b60cbec28p-47",
    ),
    "fc|steady|peak_interval_Hz": (
        "0x1.9000000000000p+6",
        "0x1.9000000000000p+6",
        "0x1.9000000000000p+6",
    ),
    "fc|exact|qs_force_N": (
        "0x1.ddd574a442db4p-40",
        "0x1.954ab37ed9d2fp-40",
        "0x1.6552b04bf7a9bp-39",
    ),
    "fc|exact|hf_amplitude_m": (
        "0x1.3b23d607ab9adp-34",
        "0x1.04bc9be934503p-34",
        "0x1.00008cd344c09p-33",
    ),
    "fc|exact|hf_phase_rad": (
        "-0x1.7af9ed59c44a0p+1",
        "-0x1.76052b8a646c4p+1",
        "-0x1.8405372b90a76p+1",
    ),
    "sweep|steady|hf_amplitude_40Hz_m": (
        "0x1.46e75a691e928p-34",
        "0x1.0f94c33b1048dp-34",
        "0x1.06aeecc84b266p-33",
    ),
    "sweep|steady|hf_phase_240Hz_rad": (
        "-0x1.4ace57e2eeeb6p+1",
        "-0x1.38e78ecce3dbcp+1",
        "-0x1.6a0fb37d4a4a2p+1",
    ),
    "relax|relax_force_initial_N": (
        "0x1.0da76643657c3p-39",
        "0x1.c06893be9ccc5p-40",
        "0x1.b076e2a296d9ap-39",
    ),
    "relax|relax_force_final_N": (
        "0x1.5929995797bdbp-40",
        "0x1.31861b7ad1628p-40",
        "0x1.c6ba1807880f4p-40",
    ),
    "relax|relax_rate_per_s": (
        "0x1.a22cd7092584bp-4",
        "0x1.88cd585a81dfbp-4",
        "0x1.fd111bcbf8551p-4",
    ),
    "relax|qs_force_N": ("0x1.623d716eedc0fp-40", "0x1.3991aa2a579d5p-40", "0x1.d0955c88b4619p-40"),
    # re-recorded when the switching cells' stepping was batched (system._rerun_switching):
    # 1.4e-14 and 1.8e-13 from the per-cell loop's, both 1.1e-10 from a 30-digit mpmath
    # stepping of the same system (the one-sample e^{Mh} of scipy limits both)
    "two|exact|final_qs": ("0x1.14d9f1ca196bep-39", "0x1.2c622a3118791p-40"),
    "two|closed|final": ("0x1.14d9f1c33cc68p-39", "0x1.2c622a306a245p-40"),
    "ref-fixed|u_dyn": (
        "0x0.0p+0",
        "-0x1.5e1f7666498ebp-35",
        "0x1.3f1163c61b8a4p-34",
        "-0x1.1a4cac44a7aa1p-35",
        "-0x1.f35610e6cab19p-36",
        "0x1.447d5e7e60154p-34",
    ),
}


def test_printed_reproduces_the_numbers_before_the_change_bit_for_bit(reference_cells):
    two = make_cells(
        dict(NORMAL, brush_stiffness_stage2_N_per_m=0.05, critical_brush_strain=0.005),
        dict(NORMAL, brush_stiffness_stage2_N_per_m=0.002, critical_brush_strain=0.003),
    )
    got = {}
    for route in ("steady", "exact"):
        for k, v in scene_features(FC, reference_cells, route).items():
            got[f"fc|{route}|{k}"] = v
    for k, v in scene_features(load_scene("sweep"), reference_cells, "steady").items():
        got[f"sweep|steady|{k}"] = v
    for k, v in scene_features(load_scene("relaxation"), reference_cells).items():
        got[f"relax|{k}"] = v
    dr = Drive(0.0, 25e-9, 0.0, 100.0, 8.0, 2000.0)
    got["two|exact|final_qs"] = exact_lti(
        two, FC.cantilever, dr, dynamic=False
    ).final_force_quasistatic_N
    got["two|closed|final"] = quasistatic_response(
        two, BP, dr.t_s, velocity_m_per_s=25e-9, end_s=8.0
    ).final_force_N
    short = Drive(0.0, 25e-9, 10e-9, 100.0, 0.04, 2000.0)
    r = reference(reference_cells.take(np.array([0])), FC.cantilever, short, method="fixed")
    got["ref-fixed|u_dyn"] = r.u_dynamic_m[0, ::7][:6]
    for k, want in PRINTED_BEFORE.items():
        assert tuple(float(x).hex() for x in np.ravel(got[k])) == want, k


# --------------------------------------------------------------------------- tensile stage
TENSILE = dict(NORMAL, brush_stiffness_stage2_N_per_m=0.03, critical_brush_strain=0.003)


@pytest.mark.parametrize("series_strain", ["printed", "consistent"])
@pytest.mark.parametrize("tensile", [None, 0.0015, math.inf])
def test_tensile_ramp_equals_the_network(series_strain, tensile):
    """A step z₀ = 20 nm then pulling at v = −25 nm/s: the stress goes through zero into
    tension and crosses −σ_ct (symmetric: the cell's ε_c; or the scene's tensile ε_c;
    ∞: tension stays in stage 1). Closed form and exact LTI against the network ODE."""
    d = dict(TENSILE) if tensile is None else dict(TENSILE, tensile=tensile)
    law = CellLaw(series_strain=series_strain, critical_brush_strain_tensile=tensile)
    cell = make_cells(TENSILE)
    dr = Drive(20e-9, -25e-9, 0.0, 100.0, 8.0, 2000.0)
    t = dr.t_s[::40]
    F_net = network_force(d, series_strain, t, 20e-9, -25e-9)
    assert F_net[-1] < 0 and F_net[0] > 0
    q = quasistatic_response(cell, BP, t, step_m=20e-9, velocity_m_per_s=-25e-9, law=law)
    np.testing.assert_allclose(q.force_N[0], F_net, rtol=1e-8, atol=1e-8 * np.abs(F_net).max())
    e = exact_lti(cell, FC.cantilever, dr, dynamic=False, law=law)
    late = t > 0.02
    np.testing.assert_allclose(
        e.force_quasistatic_N[0, ::40][late],
        F_net[late],
        rtol=1e-6,
        atol=1e-8 * np.abs(F_net).max(),
    )
    if tensile == math.inf:
        assert int(q.n_switches[0]) == 0 and int(q.stage[0]) == 1
    else:
        assert int(q.n_switches[0]) == 1 and int(q.stage[0]) == -2
        assert int(e.n_switches[0]) == 1


def test_tensile_stage_on_every_route():
    """A cell pulled into tensile stage 2 by a step and held there: the steady route serves
    it (one stage all record) and agrees with exact; a pulling ramp that crosses −σ_ct is
    refused by steady and given exact's features by auto; fixed-step Radau agrees."""
    held = FC.with_protocol(step_m=-100e-9, velocity_m_per_s=0.0)
    cell = make_cells(TENSILE)
    fs, plan = scene_features_routed(held, cell, "auto")
    assert plan.split() == {"steady": 1}
    fe = scene_features(held, cell, "exact")
    np.testing.assert_allclose(fs["hf_amplitude_m"], fe["hf_amplitude_m"], rtol=2e-3)
    np.testing.assert_allclose(fs["hf_phase_rad"], fe["hf_phase_rad"], atol=2e-3)
    np.testing.assert_allclose(fs["qs_force_N"], fe["qs_force_N"], rtol=1e-6)
    q = quasistatic_response(cell, BP, np.array([8.0]), step_m=-100e-9)
    assert int(q.stage[0]) == -2 and np.isnan(q.switch_time_s[0])
    # the stage-1 cell (tension in stage 1) differs: the tensile stage is stiffer
    single = scene_features(held, make_cells(NORMAL), "exact")
    assert abs(fe["qs_force_N"][0]) > 1.02 * abs(single["qs_force_N"][0])
    pull = FC.with_protocol(velocity_m_per_s=-25e-9)
    with pytest.raises(RouteError, match="changes stage"):
        scene_features(pull, cell, "steady")
    fa = scene_features(pull, cell, "auto")
    fe = scene_features(pull, cell, "exact")
    for k in fe:
        assert np.array_equal(fa[k], fe[k])
    fr = scene_features(pull.with_protocol(record_s=1.0), cell, "reference")
    fx = scene_features(pull.with_protocol(record_s=1.0), cell, "exact")
    np.testing.assert_allclose(fr["hf_amplitude_m"], fx["hf_amplitude_m"], rtol=1e-4)


def test_cancer_double_brush_unchanged_by_the_symmetric_law():
    """Its critical strain (0.83) is far beyond any strain of the force-clamp record."""
    cell = make_cells(cancer_params())
    a = scene_features(FC, cell, "exact")
    import dataclasses

    asym = dataclasses.replace(
        FC, cell=dataclasses.replace(FC.cell, critical_brush_strain_tensile=math.inf)
    )
    b = scene_features(asym, cell, "exact")
    for k in a:
        assert np.array_equal(a[k], b[k]), k


@pytest.mark.parametrize("series_strain", ["printed", "consistent"])
def test_modulus_command_says_which_series_strain(tmp_path, capsys, series_strain):
    """``brushmap modulus`` reports the scene's series_strain and its storage modulus is the
    network's Re E*(iω) (stage 1)."""
    import pandas as pd

    from brushmap.cli import main

    scene = tmp_path / "s.toml"
    scene.write_text(f'[cell]\nseries_strain = "{series_strain}"\n')
    params = tmp_path / "p.csv"
    pd.DataFrame({"cell_id": ["a"], "brush_length_m": [1e-6]}).to_csv(params, index=False)
    out = tmp_path / "m.csv"
    argv = ["modulus", "--scene", str(scene), "--params", str(params), "--freq-Hz", "100"]
    assert main([*argv, "--out", str(out)]) == 0
    df = pd.read_csv(out)
    assert list(df["series_strain"]) == [series_strain]
    s = sp.symbols("s")
    d = dict(NORMAL, brush_length_m=1e-6)
    e = complex(network_modulus(d, series_strain, s).subs(s, sp.I * 2 * np.pi * 100).evalf(30))
    np.testing.assert_allclose(df["storage_modulus_Pa"].iloc[0], e.real, rtol=1e-12)
    np.testing.assert_allclose(df["loss_modulus_Pa"].iloc[0], e.imag, rtol=1e-12)
