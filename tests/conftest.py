"""Shared fixtures: the paper's reference cells and the shared AFM data folder."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

from brushmap.forward.cell import CellParams, double_brush

# CI is reproducible: the same examples every run (locally hypothesis explores afresh)
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

#: ../shared/data/afm relative to the repository root
AFM_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "afm"

NORMAL = dict(
    brush_density_per_m2=300e12,
    brush_stiffness_N_per_m=0.01,
    brush_length_m=2.4e-6,
    area_ratio=1e-4,
    cell_length_m=8e-6,
    e0_Pa=230.0,
    e1_Pa=210.0,
    alpha_per_s=0.125,
)


def cancer_params() -> dict:
    return dict(NORMAL, **double_brush(180e12, 2.6e-6, 640e12, 0.45e-6, 0.01))


def make_cells(*dicts: dict) -> CellParams:
    keys = set().union(*dicts)
    defaults = {"brush_stiffness_stage2_N_per_m": None, "critical_brush_strain": np.inf}
    cols = {}
    for k in keys:
        vals = []
        for d in dicts:
            v = d.get(k, defaults.get(k))
            if v is None:
                v = d["brush_stiffness_N_per_m"]
            vals.append(float(np.asarray(v)))
        cols[k] = np.array(vals)
    return CellParams.from_arrays(**cols)


@pytest.fixture
def reference_cells() -> CellParams:
    """normal, cancerous (double brush) and no-brush cells of the paper (§4.2)."""
    return make_cells(NORMAL, cancer_params(), dict(NORMAL, brush_density_per_m2=0.0))
