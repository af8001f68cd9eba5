"""One schema for tables and maps (brushmap.data.output.schema) and its use by params.py."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import xarray as xr

from brushmap.data.output.schema import (
    FIELDS,
    SchemaError,
    feature_names,
    lookup,
    validate_map,
    validate_table,
)
from brushmap.data.synthetic.maps import simulate_map
from brushmap.data.synthetic.params import PARAM_COLUMNS, ParamTableError, cell_params_from_table
from brushmap.data.synthetic.population import make_population
from brushmap.scene import load_scene, sweep_feature_names

AFM_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "afm"
MAP = AFM_DIR / "fmt-jpk-fd_map2x2_extracted.jpk-force-map"
SR = AFM_DIR / "fmt-jpk-sr_cell1-0008.jpk-force"
BAD = AFM_DIR / "fmt-jpk-fd_single_bad_2017-01-16_1.jpk-force"


@pytest.fixture(scope="module")
def pop() -> pd.DataFrame:
    return make_population(load_scene("cervical"), 50, seed=0)


@pytest.fixture(scope="module")
def sim() -> xr.Dataset:
    return simulate_map(load_scene("cervical"), (6, 5), seed=0)


def test_every_model_md_name_is_in_the_schema_with_its_unit() -> None:
    units = {
        "brush_density_per_m2": "1/m2",
        "brush_stiffness_N_per_m": "N/m",
        "brush_length_m": "m",
        "cell_length_m": "m",
        "area_ratio": "1",
        "e0_Pa": "Pa",
        "e1_Pa": "Pa",
        "alpha_per_s": "1/s",
        "qs_force_N": "N",
        "relax_force_initial_N": "N",
        "relax_force_final_N": "N",
        "relax_rate_per_s": "1/s",
        "hf_amplitude_m": "m",
        "hf_phase_rad": "rad",
        "lf_amplitude_m": "m",
        "peak_interval_Hz": "Hz",
        "brush_modulus_Pa": "Pa",
        "effective_brush_modulus_Pa": "Pa",
    }
    for name, unit in units.items():
        assert FIELDS[name].unit == unit, name
    assert all(FIELDS[n].kind == "feature" for n in ("qs_force_N", "hf_phase_rad"))
    assert FIELDS["e0_Pa"].kind == "parameter"


def test_params_ranges_come_from_the_schema() -> None:
    for name, (lo, hi, lo_open) in PARAM_COLUMNS.items():
        f = FIELDS[name]
        assert (f.lo, f.hi, f.lo_open, f.kind) == (lo, hi, lo_open, "parameter")


def test_patterns_sweep_and_truth() -> None:
    amp, phase = sweep_feature_names(62.5)
    assert lookup(amp).kind == "feature" and lookup(amp).unit == "m"
    assert lookup(phase).unit == "rad"
    t = lookup("true_e0_Pa")
    assert t.kind == "truth" and t.unit == "Pa"
    assert lookup("true_qs_force_N") is None  # features have no truth twin
    assert lookup("hf_amplitude_100Hz_rad") is None
    assert feature_names(["true_e0_Pa", "qs_force_N", "label", amp]) == ["qs_force_N", amp]


def test_population_table_is_valid(pop: pd.DataFrame) -> None:
    validate_table(pop, "pop.csv", kind="population")
    validate_table(pop, "pop.csv", kind="features")


def test_out_of_range_names_file_column_row_and_count(pop: pd.DataFrame) -> None:
    bad = pop.copy()
    bad.loc[[3, 7], "hf_amplitude_m"] = 0.5  # half a metre
    with pytest.raises(SchemaError) as e:
        validate_table(bad, "pop.csv", kind="population")
    msg = str(e.value)
    assert msg.startswith("pop.csv: column 'hf_amplitude_m', row 3: value 0.5 is out of range")
    assert "(2 bad rows in all)" in msg


def test_features_may_be_nan_parameters_may_not(pop: pd.DataFrame) -> None:
    f = pop.copy()
    f.loc[2, "qs_force_N"] = np.nan
    validate_table(f, "f.csv", kind="features")
    f.loc[4, "qs_force_N"] = np.inf
    with pytest.raises(SchemaError, match="'qs_force_N', row 4: value inf"):
        validate_table(f, "f.csv", kind="features")
    p = pop.copy()
    p.loc[5, "e0_Pa"] = np.nan
    with pytest.raises(SchemaError, match="'e0_Pa', row 5"):
        validate_table(p, "p.csv", kind="params")


def test_non_number_unknown_missing_and_duplicate(pop: pd.DataFrame) -> None:
    t = pop[["cell_id", "e0_Pa"]].astype({"e0_Pa": object}).copy()
    t.loc[1, "e0_Pa"] = "abc"
    with pytest.raises(SchemaError, match="t.csv: column 'e0_Pa', row 1: 'abc' is not a number"):
        validate_table(t, "t.csv", kind="params")
    with pytest.raises(SchemaError, match="unknown column 'foo'"):
        validate_table(pop.assign(foo=1.0), "t.csv")
    validate_table(pop.assign(foo=1.0), "t.csv", allow_extra=True)
    with pytest.raises(SchemaError, match="missing column 'label'"):
        validate_table(pop.drop(columns="label"), "t.csv", kind="population")
    with pytest.raises(SchemaError, match="no feature column"):
        validate_table(pop[["cell_id", "e0_Pa"]], "t.csv", kind="features")
    dup = pop.copy()
    dup.loc[9, "cell_id"] = 2
    with pytest.raises(SchemaError, match="'cell_id', row 9: duplicated id 2"):
        validate_table(dup, "t.csv", kind="population")
    with pytest.raises(SchemaError, match="no rows"):
        validate_table(pop.iloc[:0], "t.csv")


def test_phase_range_and_label_string(pop: pd.DataFrame) -> None:
    t = pop.copy()
    t.loc[0, "hf_phase_rad"] = 4.0
    with pytest.raises(SchemaError, match="hf_phase_rad"):
        validate_table(t, "t.csv")
    t = pop.copy()
    t.loc[6, "label"] = ""
    with pytest.raises(SchemaError, match="'label', row 6"):
        validate_table(t, "t.csv")


def test_params_validator_keeps_its_behaviour(tmp_path: Path) -> None:
    df = pd.DataFrame({"e0_Pa": [230.0, -1.0, -2.0], "critical_brush_strain": [np.inf] * 3})
    with pytest.raises(ParamTableError) as e:
        cell_params_from_table(df, src="cells.csv")
    assert "cells.csv: column 'e0_Pa', row 1: value -1.0 is out of range" in str(e.value)
    assert "(2 bad rows in all)" in str(e.value)
    assert isinstance(e.value, SchemaError) and isinstance(e.value, ValueError)
    ok = cell_params_from_table(df.iloc[:1], src="cells.csv")
    assert math.isinf(ok.critical_brush_strain[0])
    with pytest.raises(ParamTableError, match="critical_brush_strain"):
        cell_params_from_table(pd.DataFrame({"critical_brush_strain": [-np.inf]}), src="cells.csv")
    with pytest.raises(ParamTableError, match="'brush_length_m', row 0: 'x' is not a number"):
        cell_params_from_table(pd.DataFrame({"brush_length_m": ["x"]}), src="cells.csv")


def test_simulated_map_is_valid_and_errors_name_variable_and_pixel(sim: xr.Dataset) -> None:
    validate_map(sim, "m.nc")
    bad = sim.copy(deep=True)
    bad["qs_force_N"][4, 2] = 3.0
    with pytest.raises(SchemaError, match=r"m.nc: variable 'qs_force_N', pixel \(y=4, x=2\)"):
        validate_map(bad, "m.nc")
    bad = sim.copy(deep=True)
    bad["hf_amplitude_m"].attrs["units"] = "nm"
    with pytest.raises(SchemaError, match="units 'nm'; expected 'm'"):
        validate_map(bad, "m.nc")
    with pytest.raises(SchemaError, match="unknown variable 'junk'"):
        validate_map(sim.assign(junk=sim["qs_force_N"]), "m.nc")
    no_seed = sim.copy()
    no_seed.attrs = {k: v for k, v in sim.attrs.items() if k != "seed"}
    with pytest.raises(SchemaError, match="'seed'"):
        validate_map(no_seed, "m.nc")
    with pytest.raises(SchemaError, match="channel 'qs_force_N' is listed"):
        validate_map(sim.drop_vars("qs_force_N"), "m.nc")
    with pytest.raises(SchemaError, match="dimension 'y'"):
        validate_map(sim.rename({"y": "row"}), "m.nc")


def test_measured_maps_are_valid() -> None:
    missing = [p.name for p in (MAP, SR, BAD) if not p.is_file()]
    if missing:
        pytest.skip(f"real AFM sample file(s) not found in {AFM_DIR}: {', '.join(missing)}")
    from brushmap.data.afm.readers import read_measured_map

    for paths in ([MAP], [SR], [BAD], [SR, BAD]):
        ds = read_measured_map(paths)
        validate_map(ds, str(paths[0]))
