"""MODEL.md §11: features, populations and maps flag cells indented beyond the limit."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from brushmap.cli import main
from brushmap.data.synthetic.maps import simulate_map
from brushmap.data.synthetic.population import make_population
from brushmap.forward.cantilever import beam_properties
from brushmap.scene import load_scene, scene_to_toml


def _deep(scene, step_m=3e-6):
    return replace(scene, protocol=replace(scene.protocol, step_m=step_m))


def test_population_carries_the_indentation_and_flags_the_deep_protocol():
    scene = load_scene("cervical")
    pop = make_population(scene, 300, 4, noisy=False)
    assert (pop["admissible"] == 1).all()
    # independent route: the series springs at t = T, Δd = z(T) − F(T)/k_c with the
    # features' own noise-free qs_force_N (a different code path: features, not admissible)
    k_c = beam_properties(scene.cantilever).spring_constant_N_per_m
    p = scene.protocol
    dd = p.step_m + p.velocity_m_per_s * p.record_s - pop["qs_force_N"] / k_c
    want = dd / (pop["brush_length_m"] + pop["cell_length_m"])
    np.testing.assert_allclose(pop["indentation_fraction"], want, rtol=1e-9)
    deep = make_population(_deep(scene), 300, 4, noisy=False)
    frac = deep["indentation_fraction"].to_numpy()
    assert ((frac > 0.2) == (deep["admissible"] == 0)).all()
    assert (deep["admissible"] == 0).all() and (frac > 0.2).all()
    assert any("max_indentation_fraction" in n for n in deep.attrs["notes"])


def test_a_map_has_the_flag_as_a_diagnostic_not_as_truth():
    scene = load_scene("cervical")
    ds = simulate_map(_deep(scene), (4, 5), 3)
    assert ds["admissible"].dims == ("y", "x") and (ds["admissible"].values == 0).all()
    assert "true_indentation_fraction" not in ds and "true_admissible" not in ds
    assert ds["indentation_fraction"].attrs["role"] == "diagnostic"


def test_features_cli_writes_the_flag(tmp_path):
    scene = _deep(load_scene("cervical"), 1e-6)
    sc = tmp_path / "s.toml"
    sc.write_text(scene_to_toml(scene))
    pop = make_population(scene, 20, 1, noisy=False)
    params = tmp_path / "p.csv"
    pop.drop(
        columns=[
            c
            for c in pop.columns
            if c in scene.features
            or c
            in (
                "indentation_fraction",
                "admissible",
                "brush_modulus_Pa",
                "effective_brush_modulus_Pa",
            )
        ]
    ).to_csv(params, index=False)
    out = tmp_path / "f.csv"
    argv = ["features", "--scene", str(sc), "--params", str(params), "--out", str(out)]
    assert main([*argv, "--quiet"]) == 0
    df = pd.read_csv(out)
    np.testing.assert_allclose(df["indentation_fraction"], pop["indentation_fraction"], rtol=1e-12)
    assert df["admissible"].tolist() == pop["admissible"].tolist()


@pytest.mark.parametrize("fraction", [0.05, 0.5])
def test_the_limit_is_the_scene_key(fraction):
    scene = load_scene("cervical")
    scene = replace(scene, cell=replace(scene.cell, max_indentation_fraction=fraction))
    pop = make_population(scene, 50, 2, noisy=False)
    assert ((pop["indentation_fraction"] <= fraction) == (pop["admissible"] == 1)).all()
