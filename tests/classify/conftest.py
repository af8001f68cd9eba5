"""Shared fixtures: one small trained model and held-out cells of the cervical scene."""

from __future__ import annotations

import numpy as np
import pytest

from brushmap.classify.model import TrainSettings, train_classifier, truth_from_table
from brushmap.classify.train import noise_floors
from brushmap.data.synthetic.population import make_population
from brushmap.scene import load_scene

TRAIN_SEED = 1
TEST_SEED = 777


@pytest.fixture(scope="session")
def scene():
    return load_scene("cervical")


def floors_of(channels, scene):
    return noise_floors(channels, scene.noise)


@pytest.fixture(scope="session")
def trained(scene):
    """Calibrated logistic-quadratic model on 4000 cells (all five channels)."""
    table = make_population(scene, 4000, TRAIN_SEED)
    ch = scene.features
    settings = TrainSettings(candidates=("logistic-quadratic",), cv_folds=3, seed=0)
    return train_classifier(
        table,
        truth_from_table(table),
        ch,
        floors_of(ch, scene),
        settings,
        meta={"scene": scene.name, "seed": TRAIN_SEED},
    )


@pytest.fixture(scope="session")
def held_out(scene):
    return make_population(scene, 20000, TEST_SEED)


def population_map(scene, ny: int, nx: int, seed: int):
    """A (y, x) map built from a population (truth as ``label`` and ``is_cancer``)."""
    import xarray as xr

    df = make_population(scene, ny * nx, seed)
    data = {}
    for c in scene.features:
        data[c] = (("y", "x"), df[c].to_numpy().reshape(ny, nx), {"units": c.rsplit("_", 1)[-1]})
    data["label"] = (("y", "x"), df["label"].to_numpy().astype(str).reshape(ny, nx))
    data["is_cancer"] = (
        ("y", "x"),
        (df["label"] == "cancer").to_numpy().astype(np.int8).reshape(ny, nx),
    )
    data["brush_density_per_m2"] = (
        ("y", "x"),
        df["brush_density_per_m2"].to_numpy().reshape(ny, nx),
    )
    return xr.Dataset(
        data,
        coords={
            "y": ("y", np.arange(ny) * 5e-6, {"units": "m"}),
            "x": ("x", np.arange(nx) * 5e-6, {"units": "m"}),
        },
        attrs={"scene": scene.name, "note": "test map"},
    )
