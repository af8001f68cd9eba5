"""Admissibility under a curved tip and for measured protocols (MODEL.md §10–11,
brushmap.forward.admissible) against independent sources:

* an elastic cell under a sphere ramp: the Hertz-with-lever balance k(z − δ) = c E δ^{3/2}
  solved by brentq at the record's end;
* a viscoelastic cell under a sphere, cone and pyramid ramp: the steady route's own
  quasi-static indentation (:func:`brushmap.forward.contact_steady.ramp_indentation`,
  Runge–Kutta in √t, a second solver of the same law);
* a measured protocol under a sphere (approach to the trigger, constant-force creep, a
  constant-height modulation): scipy's Radau on the approach with a trigger event, the
  creep in closed form, Radau on the constant-height relaxation;
* a measured protocol under the column: the exact route's closed form against the
  Lee–Radok path of the column law (n = 1), both stages of a two-stage cell.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy import optimize
from scipy.integrate import solve_ivp

from brushmap.data.population import make_population
from brushmap.forward.admissible import indentation_fraction, max_indentation_m
from brushmap.forward.cantilever import beam_properties
from brushmap.forward.cell import CellParams, tip_stage_operators
from brushmap.forward.contact import contact_law, elastic_force_N
from brushmap.forward.contact_steady import contact_steady_setup, ramp_indentation
from brushmap.forward.lee_radok import PathPiece, lee_radok_path
from brushmap.forward.steady import steady_setup
from brushmap.scene import load_scene, loads_scene


def _curved(shape="sphere", **protocol):
    sc = load_scene("cervical")
    geo = {"radius_m": 5e-6} if shape == "sphere" else {"half_angle_deg": 35.0}
    sc = replace(sc, contact=replace(sc.contact, shape=shape, **geo))
    return replace(sc, protocol=replace(sc.protocol, **protocol)) if protocol else sc


def _cells(n=4, **kw):
    base = dict(
        brush_density_per_m2=np.array([300e12, 180e12, 500e12, 0.0])[:n],
        brush_stiffness_N_per_m=0.01,
        brush_length_m=np.array([2.4e-6, 2.6e-6, 1.0e-6, 2.0e-6])[:n],
        area_ratio=1e-4,
        cell_length_m=8e-6,
        e0_Pa=np.array([230.0, 400.0, 120.0, 60.0])[:n],
        e1_Pa=np.array([210.0, 50.0, 300.0, 500.0])[:n],
        alpha_per_s=np.array([0.125, 2.0, 20.0, 0.5])[:n],
    )
    base.update(kw)
    return CellParams.from_arrays(**base)


def test_elastic_cell_under_a_sphere_ramp_is_hertz_with_the_lever():
    # e₁ → 0 and no brush: F = c e₀ δ^{3/2}; δ(T) solves k(z(T) − δ) = c e₀ δ^{3/2}
    sc = _curved(step_m=200e-9)
    cell = _cells(e1_Pa=1e-9, brush_density_per_m2=0.0)
    got = max_indentation_m(sc, cell)
    k = beam_properties(sc.cantilever).spring_constant_N_per_m
    law = contact_law(sc.contact)
    p = sc.protocol
    z = p.step_m + p.velocity_m_per_s * p.record_s
    for i in range(cell.n_cells):
        d = optimize.brentq(
            lambda d, i=i: k * (z - d) - elastic_force_N(law, cell.e0_Pa[i], d),
            0.0,
            z,
            xtol=1e-30,
            rtol=1e-14,
        )
        assert got[i] == pytest.approx(d, rel=1e-7)
    total = cell.brush_length_m + cell.cell_length_m
    np.testing.assert_array_equal(indentation_fraction(sc, cell), got / total)


@pytest.mark.parametrize("shape", ["sphere", "cone", "pyramid"])
def test_viscoelastic_ramp_equals_the_steady_routes_indentation(shape):
    sc = _curved(shape, step_m=200e-9)
    cell = _cells()
    got = max_indentation_m(sc, cell)
    ops = tip_stage_operators(cell, curved=True)
    p1, q0, q1 = ops.p1_s[0], ops.q0_Pa[0], ops.q1_Pa_s[0]
    cs = contact_steady_setup(contact_law(sc.contact), steps=256)
    _, _, _, deltas = ramp_indentation(p1, q0, q1, cs, steady_setup(sc))
    # measured: ≤ 3e-7 relative (TR-BDF2, 256 steps, against RK4 in √t, 256 steps)
    np.testing.assert_allclose(got, deltas[-1], rtol=2e-6)
    assert np.all(got > 200e-9 * 0.5) and np.all(np.diff(np.stack(deltas), axis=0) > 0)


def test_relaxation_under_a_sphere_grows_at_constant_height():
    # a step then a constant height: F relaxes, δ = z₀ − F/k rises to the end of the record
    sc = _curved(kind="relaxation", step_m=500e-9, velocity_m_per_s=0.0, record_s=30.0)
    cell = _cells()
    got = max_indentation_m(sc, cell)
    law = contact_law(sc.contact)
    ops = tip_stage_operators(cell, curved=True)
    k = beam_properties(sc.cantilever).spring_constant_N_per_m
    path = lee_radok_path(
        law,
        ops,
        1 / k,
        [PathPiece("step", step_m=500e-9, samples_s=(0.0,)), PathPiece("hold_height", 30.0)],
    )
    d_step = path.pieces[0].indentation_m[:, 0]
    assert np.all(got > d_step) and np.all(got < 500e-9)
    np.testing.assert_allclose(got, path.pieces[1].end_indentation_m, rtol=1e-12)


MEASURED = """
name = "adm-measured"
base = "cervical"
channels = ["qs_force_N"]

[cantilever]
spring_constant_N_per_m = 0.0097
model = "lumped"
drag_N_s_per_m = 3e-6

[contact]
shape = "SHAPE"
GEOMETRY

[measured]
qs_indentation_m = 1.0e-7

[protocol]
kind = "segmented"

[[protocol.segment]]
type = "approach"
velocity_m_per_s = 4e-6
setpoint_N = 5e-10
sample_rate_Hz = 2000.0

[[protocol.segment]]
type = "pause"
mode = "constant-force"
duration_s = 0.5
sample_rate_Hz = 2048.0

[[protocol.segment]]
type = "modulation"
frequency_Hz = 30.0
amplitude_m = 1.0e-8
periods = 60
sample_rate_Hz = 6000.0
"""


def test_measured_protocol_under_a_sphere_against_radau():
    sc = loads_scene(
        MEASURED.replace("SHAPE", "sphere").replace("GEOMETRY", "radius_m = 5e-6"), "<test>"
    )
    cell = _cells()
    got = max_indentation_m(sc, cell)
    law = contact_law(sc.contact)
    ops = tip_stage_operators(cell, curved=True)
    k, v, Fsp, c, n = 0.0097, 4e-6, 5e-10, law.prefactor, law.exponent
    for i in range(cell.n_cells):
        p1, q0, q1 = ops.p1_s[0, i], ops.q0_Pa[0, i], ops.q1_Pa_s[0, i]

        def approach(t, y, p1=p1, q0=q0, q1=q1):
            d = max(v * t - y[0] / k, 0.0)
            g = c * q1 * n * d ** (n - 1)
            return [(c * q0 * d**n + g * v - y[0]) / (p1 + g / k)]

        def trig(t, y):
            return y[0] - Fsp

        trig.terminal = True
        r = solve_ivp(approach, (0, 100), [0.0], "Radau", rtol=1e-12, atol=1e-26, events=[trig])
        d_tr = v * r.t_events[0][0] - Fsp / k
        # creep at F = F_sp: s = δⁿ = F/(c q₀) + (s_a − F/(c q₀)) e^{−τ q₀/q₁}
        s_inf = Fsp / (c * q0)
        d0 = (s_inf + (d_tr**n - s_inf) * np.exp(-0.5 * q0 / q1)) ** (1 / n)
        H = d0 + Fsp / k

        def hold(t, y, p1=p1, q0=q0, q1=q1, H=H):
            d = H - y[0] / k
            g = c * q1 * n * d ** (n - 1)
            return [(c * q0 * d**n - y[0]) / (p1 + g / k)]

        r = solve_ivp(hold, (0, 2.0), [Fsp], "Radau", rtol=1e-12, atol=1e-26)
        want = H - r.y[0, -1] / k
        assert want > d0 > d_tr
        assert got[i] == pytest.approx(want, rel=2e-5)


def test_measured_protocol_under_the_column_closed_form_equals_lee_radok():
    # the column's area S = π(300 nm)² carries far less force: a lower trigger
    src = MEASURED.replace("SHAPE", "column").replace("GEOMETRY", "")
    sc = loads_scene(src.replace("setpoint_N = 5e-10", "setpoint_N = 1e-11"), "<test>")
    # a two-stage cell among them: the closed form switches stage at σ_c, so does the path
    cell = _cells(
        brush_stiffness_stage2_N_per_m=np.array([0.01, 0.05, 0.01, 0.01]),
        critical_brush_strain=np.array([np.inf, 0.02, np.inf, np.inf]),
    )
    got = max_indentation_m(sc, cell)
    S = beam_properties(sc.cantilever).contact_area_m2
    law = contact_law(sc.contact, contact_area_m2=S, strain_length_m=1.0)
    path = lee_radok_path(
        law,
        cell.stage_operators(),
        1 / 0.0097,
        [
            PathPiece("ramp", 5.0, 4e-6, setpoint_N=1e-11),
            PathPiece("hold_force", 0.5, setpoint_N=1e-11),
            PathPiece("hold_height", 2.0),
        ],
        steps=1024,
    )
    assert path.pieces[0].triggered.all()
    np.testing.assert_allclose(got, path.max_indentation_m, rtol=1e-5)


def test_a_sphere_population_carries_and_flags_the_indentation():
    scene = _curved(step_m=200e-9)
    pop = make_population(scene, 40, 4, noisy=False)
    assert {"indentation_fraction", "admissible"} <= set(pop.columns)
    assert (pop["admissible"] == 1).all() and (pop["indentation_fraction"] < 0.2).all()
    deep = make_population(_curved(step_m=6e-6, velocity_m_per_s=0.0, kind="relaxation",
                                   record_s=30.0), 40, 4, noisy=False)  # fmt: skip
    assert (deep["indentation_fraction"] > 0.2).all() and (deep["admissible"] == 0).all()
    assert any("max_indentation_fraction" in n for n in deep.attrs["notes"])


def test_a_map_of_a_measured_sphere_scene_carries_the_flag():
    from brushmap.data.maps import simulate_map

    src = MEASURED.replace("SHAPE", "sphere").replace("GEOMETRY", "radius_m = 5e-6")
    ds = simulate_map(loads_scene(src, "<test>"), (3, 4), 2)
    assert ds["indentation_fraction"].dims == ("y", "x")
    assert ds["indentation_fraction"].attrs["role"] == "diagnostic"
    f = ds["indentation_fraction"].values
    assert np.all(np.isfinite(f)) and np.all((f > 0) & (f < 0.2))
    assert (ds["admissible"].values == 1).all()
