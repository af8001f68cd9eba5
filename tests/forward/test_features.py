"""Feature definitions (MODEL.md §6) and the paper's directional claims (MODEL.md §8)."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from brushmap.forward import features as features_module
from brushmap.forward.cantilever import dqm_beam
from brushmap.forward.features import scene_features, spectral_features, wrap_phase
from brushmap.scene import load_scene
from tests.conftest import NORMAL, cancer_params, make_cells

FC = load_scene("force-clamp")


@pytest.mark.parametrize("phi", [0.0, 1.0, -2.5, np.pi - 1e-9, -np.pi + 1e-9, np.pi / 2])
def test_phase_and_amplitude_convention(phi):
    """Δu = a sin(2πft + φ) gives hf_amplitude = a and hf_phase = φ ∈ (−π, π]."""
    fs, f, T = 2000.0, 100.0, 8.0
    t = np.arange(int(T * fs)) / fs
    a = 3e-11
    du = a * np.sin(2 * np.pi * f * t + phi) + 4e-13
    r = spectral_features(du[None], fs, f, 200.0)
    assert r["hf_amplitude_m"][0] == pytest.approx(a, rel=1e-10)
    assert abs(wrap_phase(r["hf_phase_rad"][0] - phi)) < 1e-9
    # a constant offset is the 0 Hz peak, |X0|/n
    assert r["lf_amplitude_m"][0] == pytest.approx(4e-13, rel=1e-6)
    assert r["peak_interval_Hz"][0] == pytest.approx(100.0)


def test_lf_peak_is_a_local_maximum():
    fs, T = 2000.0, 8.0
    t = np.arange(int(T * fs)) / fs
    du = (
        1e-11 * np.sin(2 * np.pi * 100 * t)
        + 2e-13 * np.sin(2 * np.pi * 12.5 * t)
        + 1e-14 * np.sin(2 * np.pi * 30 * t)
    )
    r = spectral_features(du[None], fs, 100.0, 200.0)
    assert r["lf_amplitude_m"][0] == pytest.approx(2e-13, rel=1e-8)
    assert r["peak_interval_Hz"][0] == pytest.approx(87.5)


def test_wrap_phase_range():
    x = np.linspace(-10, 10, 1001)
    w = wrap_phase(x)
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    np.testing.assert_allclose(np.exp(1j * w), np.exp(1j * x), atol=1e-12)
    assert wrap_phase(np.array(-np.pi)) == pytest.approx(np.pi)


@pytest.mark.parametrize(
    "name, values",
    [
        ("brush_density_per_m2", [10e12, 100e12, 300e12, 1000e12]),
        ("brush_stiffness_N_per_m", [0.001, 0.005, 0.01, 0.05]),
        ("brush_length_m", [0.5e-6, 1e-6, 2.4e-6, 4e-6]),
    ],
)
@pytest.mark.parametrize("route", ["steady", "exact"])
def test_force_and_hf_amplitude_rise_with_brush(name, values, route):
    """Paper Figs. 5–6 and §8: quasi-static force and HF peak amplitude rise with the brush."""
    cells = make_cells(*[dict(NORMAL, **{name: v}) for v in values])
    f = scene_features(FC, cells, route)
    assert np.all(np.diff(f["qs_force_N"]) > 0)
    assert np.all(np.diff(f["hf_amplitude_m"]) > 0)
    rel = load_scene("relaxation")
    fr = scene_features(rel, cells)
    for k in ("relax_force_initial_N", "relax_force_final_N", "qs_force_N"):
        assert np.all(np.diff(fr[k]) > 0), k


def test_cancerous_below_normal():
    cells = make_cells(NORMAL, cancer_params())
    for scene in (FC, load_scene("relaxation")):
        f = scene_features(scene, cells)
        for k in ("qs_force_N", "hf_amplitude_m", "relax_force_final_N"):
            if k in f:
                assert f[k][1] < f[k][0], k


def test_no_brush_is_sls_signal():
    """A cell without brush gives the signals of the plain SLS over l_v (Decision)."""
    nob = make_cells(dict(NORMAL, brush_density_per_m2=0.0))
    nob_len = make_cells(dict(NORMAL, brush_length_m=0.0))
    # the limit λE_b → ∞, l_b → 0 approached with a huge, very short brush
    near = make_cells(dict(NORMAL, brush_density_per_m2=1e30, brush_length_m=1e-15))
    for scene in (FC, load_scene("relaxation")):
        a, b, c = (scene_features(scene, x) for x in (nob, nob_len, near))
        for k in a:
            np.testing.assert_allclose(a[k], b[k], rtol=1e-14)
            np.testing.assert_allclose(a[k], c[k], rtol=1e-6, atol=1e-9 if "phase" in k else 0)


@pytest.fixture
def solver_calls(monkeypatch):
    """Count the calls of each solver route made by ``scene_features`` (spies on the
    route functions the features module calls)."""
    calls = Counter()
    for route, name in (
        ("exact", "exact_lti"),
        ("reference", "reference"),
        ("steady", "_steady_features"),
    ):
        fn = getattr(features_module, name)

        def spy(*a, _fn=fn, _route=route, **kw):
            calls[_route] += 1
            return _fn(*a, **kw)

        monkeypatch.setattr(features_module, name, spy)
    return calls


def test_relaxation_scene_builds_no_dynamic_system(reference_cells, solver_calls):
    dqm_beam.cache_clear()
    scene_features(load_scene("relaxation"), reference_cells)
    assert dqm_beam.cache_info().currsize == 0
    assert sum(solver_calls.values()) == 0


def test_steady_route_forms_no_time_series(reference_cells, solver_calls):
    scene_features(FC, reference_cells, "steady")
    assert solver_calls["steady"] == 1
    assert solver_calls["exact"] == solver_calls["reference"] == 0


@pytest.mark.parametrize("route", ["steady", "exact", "reference"])
def test_quasistatic_channels_run_no_dynamic_solver(reference_cells, route, solver_calls):
    import dataclasses

    qs_only = dataclasses.replace(FC, channels=("qs_force_N",))
    dqm_beam.cache_clear()
    f = scene_features(qs_only, reference_cells, route)
    assert list(f) == ["qs_force_N"]
    assert sum(solver_calls.values()) == 0
    assert dqm_beam.cache_info().currsize == 0


def test_sweep_features_named_per_frequency(reference_cells):
    sw = load_scene("sweep")
    f = scene_features(sw, reference_cells, "steady")
    assert "hf_amplitude_40Hz_m" in f and "hf_phase_240Hz_rad" in f
    assert len(f) == 1 + 2 * 6
    # the 100 Hz channel of the sweep is the force-clamp HF channel
    fc = scene_features(FC.with_protocol(band_Hz=200.0), reference_cells, "steady")
    sw_band = sw.with_protocol(band_Hz=480.0)
    f2 = scene_features(sw_band, reference_cells, "steady")
    np.testing.assert_allclose(f2["hf_amplitude_100Hz_m"], fc["hf_amplitude_m"], rtol=1e-12)
