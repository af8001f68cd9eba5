"""The public API (brushmap/__init__.py): light to import, each function documented with an
example that runs, and its results equal to what the CLI writes for the same inputs."""

from __future__ import annotations

import doctest
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

import brushmap
import brushmap.api
from brushmap.cli import main


def test_import_is_light_and_all_is_public():
    code = (
        "import sys, brushmap; heavy = [m for m in ('pymc', 'sklearn', 'dask', 'afmformats', "
        "'matplotlib') if m in sys.modules]; print(','.join(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
    for name in brushmap.__all__:
        obj = getattr(brushmap, name)
        assert obj is not None
    for name in brushmap.api.__all__:
        doc = getattr(brushmap.api, name).__doc__
        assert doc and len(doc.split()) > 15, name


def test_api_docstring_examples_run():
    res = doctest.testmod(brushmap.api, optionflags=doctest.ELLIPSIS)
    assert res.attempted >= 10 and res.failed == 0


def test_classify_is_package_and_function():
    import brushmap.classify.mapping as mapping  # the package keeps its submodules

    assert callable(brushmap.classify)
    assert mapping.classify_data is not None


def test_compute_features_equals_cli(tmp_path):
    params = pd.DataFrame(
        {
            "cell_id": [1, 2, 3],
            "brush_density_per_m2": [300e12, 180e12, 0.0],
            "brush_length_m": [2.4e-6, 2.6e-6, 2.4e-6],
        }
    )
    params.to_csv(tmp_path / "p.csv", index=False)
    assert (
        main(
            [
                "features",
                "--scene",
                "cervical",
                "--params",
                str(tmp_path / "p.csv"),
                "--out",
                str(tmp_path / "f.csv"),
                "--quiet",
                "--scheduler",
                "sync",
            ]
        )
        == 0
    )
    cli = pd.read_csv(tmp_path / "f.csv")
    api = brushmap.compute_features(params, "cervical")
    # the same table, column for column (the admissibility columns of MODEL.md §11 too)
    assert list(api.columns) == list(cli.columns)
    assert {"indentation_fraction", "admissible"} <= set(api.columns)
    for c in cli.columns:
        np.testing.assert_array_equal(api[c].to_numpy(), cli[c].to_numpy(), err_msg=c)


@pytest.mark.slow
def test_train_and_classify_equal_cli(tmp_path):
    scene = brushmap.load_scene("cervical")
    model = brushmap.train(scene, n=300, seed=3)
    model.save(tmp_path / "m.skops")
    m = brushmap.simulate_map(scene, (5, 6), seed=4)
    from brushmap.data.output.io import write_netcdf

    write_netcdf(m, tmp_path / "m.nc")
    assert (
        main(
            [
                "classify",
                str(tmp_path / "m.nc"),
                "--model",
                str(tmp_path / "m.skops"),
                "--out",
                str(tmp_path / "i.nc"),
                "--quiet",
            ]
        )
        == 0
    )
    import xarray as xr

    cli = xr.open_dataset(tmp_path / "i.nc")
    api = brushmap.classify(m, model)
    np.testing.assert_array_equal(api["mapping_index"].values, cli["mapping_index"].values)
    np.testing.assert_array_equal(api["in_domain"].values, cli["in_domain"].values)
    # a table in, a table out
    tab = brushmap.simulate_population(scene, 20, seed=5)
    out = brushmap.classify(tab, tmp_path / "m.skops")
    assert isinstance(out, pd.DataFrame) and out["mapping_index"].between(0, 1).all()
