"""The how-to pages run (issue 22 §3): every >>> line of docs/howto_*.md executes and its
output is checked (doctest), so the code a contributor copies works."""

from __future__ import annotations

import doctest
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted((ROOT / "docs").glob("howto_*.md"))


def test_the_three_howto_pages_exist():
    assert [p.name for p in PAGES] == [
        "howto_afm_format.md",
        "howto_cell_law.md",
        "howto_classifier.md",
    ]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.stem)
def test_howto_runs(page):
    res = doctest.testfile(
        str(page),
        module_relative=False,
        optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE,
        verbose=False,
    )
    assert res.attempted >= 5
    assert res.failed == 0, f"{res.failed} of {res.attempted} examples of {page.name} failed"
