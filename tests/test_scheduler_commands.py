"""simulate-map and classify on a real LocalCluster give the sync run's result, bit for bit."""

from __future__ import annotations

import numpy as np
import xarray as xr

from brushmap.classify import mapping
from brushmap.cli import main
from brushmap.data.synthetic import population


def test_simulate_map_and_classify_identical_on_local_cluster(tmp_path, monkeypatch):
    monkeypatch.setitem(population.CHUNK_SIZE, "steady", 400)  # 4 chunks for 40x40
    monkeypatch.setattr(mapping, "CHUNK_ROWS", 500)
    maps = {}
    for sched in ("sync", "local"):
        out = tmp_path / f"map_{sched}.nc"
        assert (
            main(
                [
                    "simulate-map",
                    "--scene",
                    "cervical",
                    "--shape",
                    "40x40",
                    "--seed",
                    "2",
                    "--out",
                    str(out),
                    "--scheduler",
                    sched,
                    "--quiet",
                ]
            )
            == 0
        )
        maps[sched] = out
    with xr.open_dataset(maps["sync"]) as a, xr.open_dataset(maps["local"]) as b:
        xr.testing.assert_identical(a.load(), b.load())
    model = tmp_path / "m.skops"
    assert (
        main(
            [
                "train",
                "--scene",
                "cervical",
                "--seed",
                "1",
                "--out",
                str(model),
                "--n",
                "1000",
                "--candidates",
                "logistic-linear",
                "--folds",
                "3",
                "--quiet",
            ]
        )
        == 0
    )
    idx = {}
    for sched in ("sync", "local"):
        out = tmp_path / f"c_{sched}.nc"
        assert (
            main(
                [
                    "classify",
                    str(maps["sync"]),
                    "--model",
                    str(model),
                    "--out",
                    str(out),
                    "--scheduler",
                    sched,
                    "--quiet",
                ]
            )
            == 0
        )
        with xr.open_dataset(out) as ds:
            idx[sched] = ds["mapping_index"].values
    assert np.array_equal(idx["sync"], idx["local"], equal_nan=True)
