"""The field registry is the one place names, units and ranges are written (issue 16 §1)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from brushmap import fields, scene
from brushmap.data.output import schema
from brushmap.fields import FIELDS, lookup, parameter_names, unit_of


def test_scene_cell_keys_are_the_registry_parameters():
    names = [f.name for f in dataclasses.fields(scene.CellDefaults)]
    # the power law's keys (MODEL.md §12) are per-cell columns of power-law scenes only:
    # registered as derived, so that the SLS parameter columns stay as they were
    names = [n for n in names if n not in scene.POWER_LAW_KEYS]
    assert tuple(n for n in names if n in FIELDS) == parameter_names()
    assert scene.POPULATION_PARAMS == parameter_names()


@pytest.mark.parametrize("name", parameter_names())
def test_scene_ranges_are_the_registry_ranges(name):
    """A [cell] value the registry rejects is rejected by the scene parser, and back."""
    f = FIELDS[name]
    for bad in (f.hi * 10 if math.isfinite(f.hi) and f.hi > 0 else None, -1.0):
        if bad is None or not f.bad_mask([bad])[0]:
            continue
        with pytest.raises(scene.SceneError, match=rf"\[cell\.{name}\]"):
            scene.scene_from_dict({"cell": {name: bad}}, "t.toml")
    default = getattr(scene.CellDefaults(), name)
    if default is not None:
        assert not f.bad_mask([default])[0]


def test_schema_reexports_the_registry():
    assert schema.FIELDS is fields.FIELDS and schema.lookup is fields.lookup


def test_units_come_from_the_registry_not_the_suffix():
    assert unit_of("brush_stiffness_N_per_m") == "N/m"
    assert unit_of("alpha_per_s") == "1/s"
    assert unit_of("brush_density_per_m2") == "1/m2"
    assert unit_of("hf_amplitude_100Hz_m") == "m"
    assert unit_of("true_e0_Pa") == "Pa"
    with pytest.raises(KeyError, match="not a registered field"):
        unit_of("made_up_per_s")


def test_per_frequency_names_round_trip():
    a, p = fields.sweep_feature_names(0.5)
    assert (a, p) == ("hf_amplitude_0p5Hz_m", "hf_phase_0p5Hz_rad")
    assert lookup(a).kind == lookup(p).kind == "feature"
    assert lookup("hf_amplitude_100Hz_rad") is None
